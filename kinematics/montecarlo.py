"""Monte Carlo propagation of distributions (JCGM 101), fixed M or adaptive (7.9).

Trials are drawn and pushed through the exact model in chunks of ``CHUNK`` trials.
Chunk k draws from its own generator, spawned as child k of the seed's
``SeedSequence``, so results depend on the seed only, not on how many threads ran (SFC64, numpy's
fastest bit generator, a chaotic generator with a guaranteed period of at least 2^64);
chunks run on worker threads (numpy's generators and the compiled chain release the
GIL). The same pass over a chunk that computes its positions adds up the power sums of
the moments (JCGM 101 7.6), the range and the orientation's sums; chunk sums are added
in chunk order, so they too are independent of the thread count.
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

from kinematics import kernels
from kinematics.hugepages import huge_array
from kinematics.inputs import InputModel, fill_deviations
from kinematics.kernel_layout import (
    N_SUMS,
    SUM_HIGH,
    SUM_LOW,
    SUM_R1,
    SUM_R2,
    PowerSums,
    chain_constants,
    full_constants,
    needs_full_model,
)
from kinematics.model import N_INPUTS, AugmentedRobot
from kinematics.parameters import indices
from kinematics.statistics import COVERAGE, symmetric_ranks

CHUNK = 1 << 16
# The compiled kernels load with this module (the ahead-of-time module, else numba's cache),
# not inside a first call.
_KERNELS = kernels.monte_carlo()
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
        rotvec_rad: Shape (M, 3), orientation errors about the nominal orientation, where
            asked for (``keep_rotvec``), else None.
        seed: The integer seed that reproduces the draws.
        sums: Power sums and range of ``positions_m`` (one pass, about the nominal point).
        orientation_sums: Shape (2, 3), sums of the orientation errors w and of w^2
            (rad, rad^2), or None without a reference orientation.
    """

    positions_m: NDArray[np.float64]
    rotvec_rad: NDArray[np.float64] | None
    seed: int
    sums: PowerSums
    orientation_sums: NDArray[np.float64] | None = None

    def orientation_std_rad(self) -> NDArray[np.float64] | None:
        """Return shape (3,): standard deviations of the orientation errors (divisor M - 1)."""
        if self.orientation_sums is None:
            return None
        m = self.positions_m.shape[0]
        s1, s2 = self.orientation_sums
        return np.sqrt(np.clip((s2 - s1 * s1 / m) / (m - 1), 0.0, None))


def fresh_seed() -> int:
    """Return a seed from the operating system's entropy, small enough to print and retype."""
    return int(np.random.SeedSequence().generate_state(2, np.uint32).view(np.uint64)[0] >> 1)


def _power_sums(
    chunk_sums: NDArray[np.float64], count: int, origin: NDArray[np.float64]
) -> PowerSums:
    """Add the chunks' sums (k, 30) in chunk order (the result is thread-count independent)."""
    total = np.zeros(N_SUMS)
    for row in chunk_sums:
        total += row
    return PowerSums(
        count=count,
        origin=origin,
        s1=total[0:3].copy(),
        s2=total[3:12].reshape(3, 3).copy(),
        s3=total[12:15].copy(),
        s4=total[15:18].copy(),
        low=chunk_sums[:, SUM_LOW : SUM_LOW + 3].min(axis=0),
        high=chunk_sums[:, SUM_HIGH : SUM_HIGH + 3].max(axis=0),
    )


def draw(
    robot: AugmentedRobot,
    inputs: InputModel,
    trials: int,
    seed: int | None,
    rot_ref: NDArray[np.float64] | None,
    first_child: int = 0,
    *,
    keep_rotvec: bool = False,
    threads: int | None = None,
) -> Draws:
    """Draw ``trials`` input samples; return the end-point positions and their sums.

    Args:
        robot: The model.
        inputs: Input distributions.
        trials: Number of trials M >= 1.
        seed: Integer seed, or None for fresh entropy (the seed used is returned).
        rot_ref: Shape (3, 3), nominal end-point rotation; None skips the orientation.
        first_child: Index of the first spawned generator (adaptive batches continue
            the stream of one seed).
        keep_rotvec: Also return every orientation error (M, 3), not only their sums.
        threads: Worker threads (default: one per core); the result does not depend on it.
    """
    if trials < 1:
        raise ValueError(f"Monte Carlo needs at least 1 trial, got {trials}")
    if seed is None:
        seed = fresh_seed()
    n_chunks = (trials + CHUNK - 1) // CHUNK
    # Child k of the seed, built directly (what SeedSequence.spawn would return as its
    # k-th): spawning every earlier child again made adaptive batch h cost O(h).
    children = [np.random.SeedSequence(seed, spawn_key=(first_child + k,)) for k in range(n_chunks)]
    positions = huge_array((trials, 3))
    rotvec = np.empty((trials if keep_rotvec and rot_ref is not None else 0, 3))
    ref = np.zeros((0, 3)) if rot_ref is None else np.ascontiguousarray(rot_ref, np.float64)
    chunk_sums = np.zeros((n_chunks, N_SUMS))
    chunk_sums[:, SUM_LOW : SUM_LOW + 3] = np.inf
    chunk_sums[:, SUM_HIGH : SUM_HIGH + 3] = -np.inf
    local = threading.local()
    # Beyond the pose (DH, mounting, stage, thermal parameters) only the full kernel knows
    # the model; the nine-input kernel stays the fast path for the pose alone.
    full = needs_full_model(robot, inputs.extended)
    push = _full_push(robot, inputs, None if rot_ref is None else ref) if full else None
    consts = chain_constants(robot)
    nominal = np.ascontiguousarray(inputs.nominal[:N_INPUTS], np.float64)
    origin = _nominal_position(inputs, nominal, consts, push)

    def buffer(name: str, shape: tuple[int, int]) -> NDArray[np.float64]:
        """Return this thread's scratch array ``name`` of ``shape`` (kept between chunks)."""
        buf = getattr(local, name, None)
        if buf is None or buf.shape != shape:
            buf = huge_array(shape, zero=True)
            setattr(local, name, buf)
        return buf

    def run(k: int) -> None:
        start = k * CHUNK
        stop = min(trials, start + CHUNK)
        buf = buffer("buf", (inputs.size, stop - start))
        fill_deviations(inputs, np.random.Generator(np.random.SFC64(children[k])), buf)
        rows = rotvec[start:stop] if rotvec.shape[0] else rotvec
        out = positions[start:stop]
        if push is None:
            _KERNELS.chunk_with_sums(
                nominal, buf[:N_INPUTS], consts, ref, origin, out, rows, chunk_sums[k]
            )
            return
        # The full model: positions (and orientations) first, then their sums.
        if rot_ref is not None and not rows.shape[0]:
            rows = buffer("rot", (stop - start, 3))
        push(buf, out, rows if rot_ref is not None else None)
        _KERNELS.add_sums(out, rows, origin, chunk_sums[k])

    _run_chunks(run, n_chunks, threads)
    orientation = None
    if rot_ref is not None:
        orientation = np.stack(
            [
                chunk_sums[:, SUM_R1 : SUM_R1 + 3].sum(axis=0),
                chunk_sums[:, SUM_R2 : SUM_R2 + 3].sum(axis=0),
            ]
        )
    return Draws(
        positions_m=positions,
        rotvec_rad=rotvec if rotvec.shape[0] else None,
        seed=seed,
        sums=_power_sums(chunk_sums, trials, origin),
        orientation_sums=orientation,
    )


def _run_chunks(run: Callable[[int], None], n_chunks: int, threads: int | None) -> None:
    """Run ``run(k)`` for every chunk k, on one worker thread per core (or ``threads``)."""
    workers = max(1, min(threads or os.cpu_count() or 1, n_chunks))
    if workers == 1:
        for k in range(n_chunks):
            run(k)
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(run, range(n_chunks)))


def _nominal_position(
    inputs: InputModel,
    nominal: NDArray[np.float64],
    consts: NDArray[np.float64],
    push: Callable[..., None] | None,
) -> NDArray[np.float64]:
    """Return shape (3,): the end point at the nominal inputs, by the kernel that draws."""
    out = np.empty((1, 3))
    if push is None:
        _KERNELS.positions_chunk(nominal, np.zeros((N_INPUTS, 1)), consts, out)
    else:
        push(np.zeros((inputs.size, 1)), out, None)
    return out[0]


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
        _KERNELS.full_poses_chunk(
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
    return AdaptiveOutcome(
        draws=_concatenate(parts, seed),
        batches=len(parts),
        converged=converged,
        delta_m=delta,
    )


def _concatenate(parts: list[Draws], seed: int) -> Draws:
    """Return the draws of all batches as one (the sums share the nominal origin)."""
    first = parts[0].sums
    sums = PowerSums(
        count=sum(d.sums.count for d in parts),
        origin=first.origin,
        s1=np.sum([d.sums.s1 for d in parts], axis=0),
        s2=np.sum([d.sums.s2 for d in parts], axis=0),
        s3=np.sum([d.sums.s3 for d in parts], axis=0),
        s4=np.sum([d.sums.s4 for d in parts], axis=0),
        low=np.min([d.sums.low for d in parts], axis=0),
        high=np.max([d.sums.high for d in parts], axis=0),
    )
    rot = [d.rotvec_rad for d in parts if d.rotvec_rad is not None]
    orient = [d.orientation_sums for d in parts if d.orientation_sums is not None]
    return Draws(
        positions_m=np.concatenate([d.positions_m for d in parts]),
        rotvec_rad=np.concatenate(rot) if len(rot) == len(parts) else None,
        seed=seed,
        sums=sums,
        orientation_sums=np.sum(orient, axis=0) if len(orient) == len(parts) else None,
    )
