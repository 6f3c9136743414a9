"""The summary pass over a Monte Carlo sample: histogram and order-statistic candidates at once.

Its kernel (``sample_kernels._summary_kernel``) comes from ``kinematics.kernels``:
compiled ahead of time where that could be built, else numba's JIT, so that this module
imports no JIT compiler itself.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics import kernels
from kinematics.hugepages import huge_array


@dataclass(frozen=True)
class Pools:
    """What ``summary_pass`` gathered.

    Attributes:
        counts: Shape (3, bins), histogram counts of each axis on its [low, high].
        low, high: Per axis, every value at or below (at or above) the axis' cut, sorted;
            None where the pool outgrew its room.
        d2: Every squared distance at or above its cut, sorted; None if it outgrew.
    """

    counts: NDArray[np.float64]
    low: tuple[NDArray[np.float64] | None, ...]
    high: tuple[NDArray[np.float64] | None, ...]
    d2: NDArray[np.float64] | None


def summary_pass(
    values: NDArray[np.float64],
    ranges: tuple[NDArray[np.float64], NDArray[np.float64]],
    bins: int,
    center: NDArray[np.float64],
    whiten: NDArray[np.float64],
    cuts: tuple[NDArray[np.float64], NDArray[np.float64], float],
    room: int,
    threads: int = 2,
) -> Pools:
    """Histogram ``values`` (N, 3) and gather the candidates of its order statistics at once.

    One pass, split over ``threads`` row ranges (the counts add and the pools are sorted,
    so the result does not depend on the split).

    Args:
        values: Shape (N, 3), finite.
        ranges: Per-axis (minimum (3,), maximum (3,)) of ``values``.
        bins: Histogram bins.
        center, whiten: The squared distance of v is ``|whiten (v - center)|^2``
            (whiten (r, 3)).
        cuts: (low (3,), high (3,), d2): pool values at or beyond these.
        room: Room of each pool per thread.
        threads: Row ranges run at once (the kernel releases the GIL).
    """
    vals = np.ascontiguousarray(values, dtype=np.float64)
    n = vals.shape[0]
    low = np.ascontiguousarray(ranges[0], np.float64)
    width = (np.asarray(ranges[1], np.float64) - low) / bins
    wht = np.ascontiguousarray(whiten, np.float64)
    ctr = np.ascontiguousarray(center, np.float64)
    cut_low = np.ascontiguousarray(cuts[0], np.float64)
    cut_high = np.ascontiguousarray(cuts[1], np.float64)
    parts = max(1, min(threads, n // 4096))
    bounds = np.linspace(0, n, parts + 1).astype(np.int64)
    counts = np.zeros((parts, 3, bins))
    pools = huge_array((parts, 7, room))
    sizes = np.zeros((parts, 7), dtype=np.int64)

    summary_kernel = kernels.monte_carlo().summary_kernel

    def run(j: int) -> None:
        rows = vals[bounds[j] : bounds[j + 1]]
        summary_kernel(
            rows, low, width, ctr, wht, cut_low, cut_high, cuts[2], counts[j], pools[j], sizes[j]
        )

    if parts == 1:
        run(0)
    else:
        with ThreadPoolExecutor(max_workers=parts) as pool:
            list(pool.map(run, range(parts)))
    gathered: list[NDArray[np.float64] | None] = []
    for row in range(7):
        if np.any(sizes[:, row] > room):
            gathered.append(None)
            continue
        # Sorted where it is joined: a copy less to allocate, and to fault in on a
        # process's first run (see docs/speed.md).
        joined = np.concatenate([pools[j, row, : sizes[j, row]] for j in range(parts)])
        joined.sort()
        gathered.append(joined)
    return Pools(
        counts=counts.sum(axis=0),
        low=tuple(gathered[0:3]),
        high=tuple(gathered[3:6]),
        d2=gathered[6],
    )
