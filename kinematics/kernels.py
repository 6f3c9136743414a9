"""The compiled kernels of the sampling methods: whether they are cached, and loading them early.

numba compiles each kernel on its first call and caches the machine code on disk
(``cache=True``: in ``__pycache__`` next to the source, or numba's user cache where that
is read-only); a later process only loads it, a few milliseconds a kernel once numba's
own machinery is up (about 0.2 s). ``warm`` makes those first calls on a small problem so
that no user's first analysis pays for them: ``augur serve`` runs it before it prints
its address, the command line says in one line when it must compile, and the test suite
runs it once per session.
"""

from __future__ import annotations

import time

import numpy as np

from kinematics import batch, batch_full, sample_kernels


def dispatchers() -> list[object]:
    """Return every compiled kernel (numba dispatchers) that the sampling methods call."""
    return [
        batch.positions_chunk,
        batch.poses_chunk,
        batch.chunk_with_sums,
        batch.add_sums,
        batch_full.full_poses_chunk,
        batch._positions_kernel,
        sample_kernels._summary_kernel,
        sample_kernels._tail_pools,
        sample_kernels._block_sums,
        sample_kernels._block_central,
        sample_kernels._histogram_kernel,
        sample_kernels._quadratic_kernel,
        sample_kernels._minmax_kernel,
    ]


def load_monte_carlo() -> None:
    """Load the nine-input Monte Carlo kernels for the array types they always get.

    ``kinematics.montecarlo`` calls this when imported: numba's machinery and the cached
    machine code load then (about 0.3 s), so that the first ``draw`` runs as fast as the
    next. A kernel not in the cache is compiled here, once per machine.
    """
    from numba import types

    vec, mat = types.float64[::1], types.float64[:, ::1]
    batch.positions_chunk.compile((vec, mat, vec, mat))
    batch.chunk_with_sums.compile((vec, mat, vec, mat, vec, mat, mat, vec))
    batch.add_sums.compile((mat, mat, vec, vec))
    sample_kernels._summary_kernel.compile(
        (mat, vec, vec, vec, mat, vec, vec, types.float64, mat, mat, types.int64[::1])
    )


def cached() -> bool:
    """Return whether every kernel has machine code in numba's cache for this source.

    Reads numba's cache index (a private but long-stable part of numba); if that cannot
    be read, the kernels are taken as cached, so at worst a compile goes unannounced.
    """
    for kernel in dispatchers():
        try:
            if not kernel._cache._cache_file._load_index():  # type: ignore[attr-defined]
                return False
        except AttributeError:
            continue
    return True


def warm() -> float:
    """Load (or compile, once per machine) every kernel by a small analysis; return seconds."""
    from kinematics.analysis import analyze
    from kinematics.inputs import make_inputs
    from kinematics.model import INPUT_NAMES, make_robot
    from kinematics.montecarlo import draw

    start = time.perf_counter()
    robot = make_robot("ur5")
    nominal = np.radians([10.0, -80.0, 60.0, -30.0, 70.0, 20.0, 0.0, 0.0, 0.0])
    nominal[6:] = (0.01, 0.02, 0.03)
    inputs = make_inputs(nominal, [1e-3] * 6 + [1e-5] * 3)
    # Every kernel of mc and its validation, with the array layouts they see in use.
    analyze(robot, inputs, "mc", samples=5000, seed=0, validate=True)
    extended = make_inputs(
        np.append(nominal, 0.0), [1e-3] * 6 + [1e-5] * 4, names=(*INPUT_NAMES, "d2")
    )
    draw(robot, extended, 100, 0, np.eye(3))  # the full model's kernel
    positions = batch.batch_positions(robot, nominal[None, :] + np.zeros((64, 9)))
    batch.batch_deviated(robot, nominal, np.zeros((64, 9)), np.eye(3))
    sample_kernels.tails(positions, 3)
    sample_kernels.mean_and_central_moments(positions)
    sample_kernels.histograms(positions, positions.min(axis=0), positions.max(axis=0), 8)
    return time.perf_counter() - start
