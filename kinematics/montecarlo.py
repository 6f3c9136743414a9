"""Monte Carlo propagation of distributions (JCGM 101), fixed M or adaptive (7.9).

Trials are drawn and pushed through the exact model in chunks of ``CHUNK`` trials.
Chunk k draws from its own generator, spawned as child k of the seed's
``SeedSequence``, so results depend on the seed only, not on how many threads ran (SFC64, numpy's
fastest bit generator, a chaotic generator with a guaranteed period of at least 2^64);
chunks run on worker threads (numpy's generators and the compiled chain release the
GIL).
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.batch import chain_constants, poses_chunk, positions_chunk
from kinematics.batch_full import full_constants, full_poses_chunk, needs_full_model
from kinematics.inputs import InputModel, fill_deviations
from kinematics.model import N_INPUTS, AugmentedRobot
from kinematics.parameters import indices
from kinematics.statistics import COVERAGE, symmetric_ranks

CHUNK = 1 << 16
# JCGM 101 7.2.2: M at least 100 / (1 - p) for a coverage probability p.
MIN_TRIALS = math.ceil(100 / (1 - COVERAGE))
# JCGM 101 7.9.2: batches of J = max(100 / (1 - p), 10^4) trials.
ADAPTIVE_BATCH = max(MIN_TRIALS, 10_000)
ADAPTIVE_MAX_TRIALS = 20_000_000


@dataclass(frozen=True)
class Draws:
    """Monte Carlo output.

    Attributes:
        positions_m: Shape (M, 3).
        rotvec_rad: Shape (M, 3), orientation errors about the nominal orientation, or None.
        seed: The integer seed that reproduces the draws.
    """

    positions_m: NDArray[np.float64]
    rotvec_rad: NDArray[np.float64] | None
    seed: int


def fresh_seed() -> int:
    """Return a seed from the operating system's entropy, small enough to print and retype."""
    return int(np.random.SeedSequence().generate_state(2, np.uint32).view(np.uint64)[0] >> 1)


def draw(
    robot: AugmentedRobot,
    inputs: InputModel,
    trials: int,
    seed: int | None,
    rot_ref: NDArray[np.float64] | None,
    first_child: int = 0,
) -> Draws:
    """Draw ``trials`` input samples and return the end-point positions (and orientations).

    Args:
        robot: The model.
        inputs: Input distributions.
        trials: Number of trials M >= 1.
        seed: Integer seed, or None for fresh entropy (the seed used is returned).
        rot_ref: Shape (3, 3), nominal end-point rotation; None skips the orientation.
        first_child: Index of the first spawned generator (adaptive batches continue
            the stream of one seed).
    """
    if trials < 1:
        raise ValueError(f"Monte Carlo needs at least 1 trial, got {trials}")
    if seed is None:
        seed = fresh_seed()
    n_chunks = (trials + CHUNK - 1) // CHUNK
    # Child k of the seed, built directly (what SeedSequence.spawn would return as its
    # k-th): spawning every earlier child again made adaptive batch h cost O(h).
    children = [np.random.SeedSequence(seed, spawn_key=(first_child + k,)) for k in range(n_chunks)]
    positions = np.empty((trials, 3))
    rotvec = None if rot_ref is None else np.empty((trials, 3))
    ref = None if rot_ref is None else np.ascontiguousarray(rot_ref)
    local = threading.local()
    # Beyond the pose (DH, mounting, stage, thermal parameters) only the full kernel knows
    # the model; the nine-input kernel stays the fast path for the pose alone.
    push = _full_push(robot, inputs, ref) if needs_full_model(robot, inputs.extended) else None
    consts = chain_constants(robot)

    def run(k: int) -> None:
        start = k * CHUNK
        stop = min(trials, start + CHUNK)
        buf = getattr(local, "buf", None)
        if buf is None or buf.shape[1] != stop - start:
            buf = np.zeros((inputs.size, stop - start))
            local.buf = buf
        fill_deviations(inputs, np.random.Generator(np.random.SFC64(children[k])), buf)
        rows = None if rotvec is None else rotvec[start:stop]
        if push is not None:
            push(buf, positions[start:stop], rows)
        elif rows is None:
            positions_chunk(
                inputs.nominal[:N_INPUTS], buf[:N_INPUTS], consts, positions[start:stop]
            )
        else:
            poses_chunk(
                inputs.nominal[:N_INPUTS], buf[:N_INPUTS], consts, ref, positions[start:stop], rows
            )

    workers = max(1, min(os.cpu_count() or 1, n_chunks))
    if workers == 1:
        for k in range(n_chunks):
            run(k)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(run, range(n_chunks)))
    return Draws(positions_m=positions, rotvec_rad=rotvec, seed=seed)


def _full_push(
    robot: AugmentedRobot, inputs: InputModel, ref: NDArray[np.float64] | None
) -> Callable[[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None], None]:
    """Return ``push(deviations (n, m), positions (m, 3), rotvec (m, 3) or None)``, full model."""
    consts = full_constants(robot, inputs.cte_per_k)
    base = inputs.parameter_vector()
    rows = indices(inputs.names).astype(np.int64)
    eye = np.eye(3) if ref is None else ref
    empty = np.empty((0, 3))

    def push(
        dev: NDArray[np.float64], out: NDArray[np.float64], rot: NDArray[np.float64] | None
    ) -> None:
        full_poses_chunk(
            base, rows, dev, consts, eye, out, empty if rot is None else rot, rot is not None
        )

    return push


def tolerance(u: float, ndig: int) -> float:
    """Return the numerical tolerance delta of u (JCGM 101 7.9.2).

    Write ``u = c x 10^l`` with c an integer of ``ndig`` significant digits; then
    ``delta = 1/2 x 10^l``.
    """
    if u <= 0.0 or not math.isfinite(u):
        raise ValueError(f"the tolerance needs a positive standard uncertainty, got {u}")
    l_exp = math.floor(math.log10(u)) - (ndig - 1)
    return 0.5 * 10.0**l_exp


def _batch_summary(positions: NDArray[np.float64], p: float) -> NDArray[np.float64]:
    """Return shape (4, 3): mean, standard deviation, y_low, y_high of one batch."""
    low, high = symmetric_ranks(positions.shape[0], p)
    ends = np.partition(positions, [low, high], axis=0)
    return np.vstack([positions.mean(axis=0), positions.std(axis=0, ddof=1), ends[low], ends[high]])


@dataclass(frozen=True)
class AdaptiveOutcome:
    """What the adaptive procedure did.

    Attributes:
        draws: All trials of all batches.
        batches: Number h of batches run.
        converged: Whether 2 s <= delta was met for every quantity before the cap.
        delta_m: Shape (3,), the tolerance per axis (nan where the spread is below the
            numerical floor and the axis was not tested).
    """

    draws: Draws
    batches: int
    converged: bool
    delta_m: NDArray[np.float64]


def adaptive(
    robot: AugmentedRobot,
    inputs: InputModel,
    ndig: int,
    seed: int | None,
    rot_ref: NDArray[np.float64] | None,
    floor_m: float,
    p: float = COVERAGE,
    max_trials: int = ADAPTIVE_MAX_TRIALS,
    progress: Callable[[int], None] | None = None,
) -> AdaptiveOutcome:
    """Run the adaptive Monte Carlo procedure of JCGM 101 7.9.

    Batches of J = 10^4 trials; after h >= 2 batches the standard deviations s of the h
    batch values of y, u(y), y_low and y_high (``s^2 = sum (v - mean)^2 / (h (h - 1))``)
    are compared with delta from u(y) of all trials to ``ndig`` significant digits; the
    procedure stops when ``2 s <= delta`` for all four on every axis whose spread is
    above the numerical floor ``floor_m``.
    """
    if ndig not in (1, 2):
        raise ValueError(f"ndig must be 1 or 2 significant digits, got {ndig}")
    if seed is None:
        seed = fresh_seed()
    batch_chunks = (ADAPTIVE_BATCH + CHUNK - 1) // CHUNK
    parts: list[Draws] = []
    summaries: list[NDArray[np.float64]] = []
    delta = np.full(3, np.nan)
    converged = False
    while True:
        batch = draw(
            robot, inputs, ADAPTIVE_BATCH, seed, rot_ref, first_child=len(parts) * batch_chunks
        )
        parts.append(batch)
        summaries.append(_batch_summary(batch.positions_m, p))
        h = len(parts)
        if progress is not None:
            progress(h * ADAPTIVE_BATCH)
        if h >= 2:
            values = np.stack(summaries)  # (h, 4, 3)
            s = values.std(axis=0, ddof=1) / math.sqrt(h)
            u_all = values[:, 1, :].mean(axis=0)
            ok = True
            for a in range(3):
                if u_all[a] <= floor_m:
                    continue
                delta[a] = tolerance(float(u_all[a]), ndig)
                ok = ok and bool(np.all(2.0 * s[:, a] <= delta[a]))
            if ok:
                converged = True
                break
        if (h + 1) * ADAPTIVE_BATCH > max_trials:
            break
    positions = np.concatenate([d.positions_m for d in parts])
    rot = None if rot_ref is None else np.concatenate([d.rotvec_rad for d in parts])  # type: ignore[misc]
    return AdaptiveOutcome(
        draws=Draws(positions_m=positions, rotvec_rad=rot, seed=seed),
        batches=len(parts),
        converged=converged,
        delta_m=delta,
    )
