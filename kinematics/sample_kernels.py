"""Compiled one-pass reductions over large samples (Monte Carlo positions), float64 exact.

numpy would take one pass over the data per statistic and allocate temporaries of the
sample's size for each; these loops take one or two passes in all and run on every core.
Blocks are reduced separately and then summed, so results do not depend on the number of
threads. Tested against numpy's own statistics.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from kinematics import jit_cache
from kinematics.kernel_layout import PowerSums  # noqa: F401  (re-exported: its home was here)
from kinematics.summary_pass import Pools, summary_pass  # noqa: F401  (re-exported)

jit_cache.numba_loaded()  # a command hears of a kernel compiled (``noting_compiles``)

_BLOCKS = 64


@numba.njit(cache=True, parallel=True)
def _block_sums(values, origin, blocks):  # type: ignore[no-untyped-def]
    n, d = values.shape
    out = np.zeros((blocks, d))
    size = (n + blocks - 1) // blocks
    for b in numba.prange(blocks):
        for s in range(b * size, min(n, (b + 1) * size)):
            for a in range(d):
                out[b, a] += values[s, a] - origin[a]
    return out


@numba.njit(cache=True, parallel=True)
def _block_central(values, mean, blocks):  # type: ignore[no-untyped-def]
    n, d = values.shape
    # Per block: cross products d_a d_b (d x d), then sums of d^3 and d^4 per axis.
    out = np.zeros((blocks, d * d + 2 * d))
    size = (n + blocks - 1) // blocks
    for b in numba.prange(blocks):
        for s in range(b * size, min(n, (b + 1) * size)):
            for a in range(d):
                da = values[s, a] - mean[a]
                for c in range(d):
                    out[b, a * d + c] += da * (values[s, c] - mean[c])
                da2 = da * da
                out[b, d * d + a] += da2 * da
                out[b, d * d + d + a] += da2 * da2
    return out


def mean_and_central_moments(
    values: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return mean (d,), co-moment sums (d, d), third and fourth central sums (d,) of (N, d).

    Two passes: the mean (about the first value, to keep digits), then sums of products
    of deviations from it. Divide by N (or N - 1) to get moments.
    """
    vals = np.ascontiguousarray(values, dtype=np.float64)
    n, d = vals.shape
    origin = vals[0].copy()
    mean = origin + _block_sums(vals, origin, _BLOCKS).sum(axis=0) / n
    sums = _block_central(vals, mean, _BLOCKS).sum(axis=0)
    return mean, sums[: d * d].reshape(d, d), sums[d * d : d * d + d], sums[d * d + d :]


@numba.njit(cache=True, parallel=True)
def _histogram_kernel(values, low, width, bins, blocks):  # type: ignore[no-untyped-def]
    n, d = values.shape
    out = np.zeros((blocks, d, bins))
    size = (n + blocks - 1) // blocks
    for b in numba.prange(blocks):
        for s in range(b * size, min(n, (b + 1) * size)):
            for a in range(d):
                if width[a] <= 0.0:
                    continue
                k = int((values[s, a] - low[a]) / width[a])
                if k >= bins:
                    k = bins - 1  # the maximum falls on the last edge
                if k < 0:
                    k = 0
                out[b, a, k] += 1.0
    return out


def histograms(
    values: NDArray[np.float64], low: NDArray[np.float64], high: NDArray[np.float64], bins: int
) -> NDArray[np.float64]:
    """Return counts (d, bins) of each column of ``values`` (N, d) on [low, high] in equal bins.

    Like ``np.histogram`` with ``range=(low, high)``: the last bin includes its right edge.
    """
    vals = np.ascontiguousarray(values, dtype=np.float64)
    width = (np.asarray(high, np.float64) - np.asarray(low, np.float64)) / bins
    return _histogram_kernel(vals, np.asarray(low, np.float64), width, bins, _BLOCKS).sum(axis=0)


@numba.njit(cache=True, parallel=True)
def _quadratic_kernel(values, center, transform, out):  # type: ignore[no-untyped-def]
    n, d = values.shape
    r = transform.shape[0]
    for s in numba.prange(n):
        total = 0.0
        for i in range(r):
            acc = 0.0
            for a in range(d):
                acc += transform[i, a] * (values[s, a] - center[a])
            total += acc * acc
        out[s] = total


def squared_norms(
    values: NDArray[np.float64], center: NDArray[np.float64], transform: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Return ``|transform (v - center)|^2`` for every row v of ``values`` (N, d); shape (N,)."""
    vals = np.ascontiguousarray(values, dtype=np.float64)
    out = np.empty(vals.shape[0])
    _quadratic_kernel(
        vals,
        np.ascontiguousarray(center, np.float64),
        np.ascontiguousarray(transform, np.float64),
        out,
    )
    return out


@numba.njit(cache=True, parallel=True)
def _minmax_kernel(values, blocks):  # type: ignore[no-untyped-def]
    n, d = values.shape
    low = np.empty((blocks, d))
    high = np.empty((blocks, d))
    size = (n + blocks - 1) // blocks
    for b in numba.prange(blocks):
        for a in range(d):
            low[b, a] = np.inf
            high[b, a] = -np.inf
        for s in range(b * size, min(n, (b + 1) * size)):
            for a in range(d):
                v = values[s, a]
                if v < low[b, a]:
                    low[b, a] = v
                if v > high[b, a]:
                    high[b, a] = v
    return low, high


def column_ranges(values: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (min (d,), max (d,)) of each column of ``values`` (N, d)."""
    low, high = _minmax_kernel(np.ascontiguousarray(values, dtype=np.float64), _BLOCKS)
    return low.min(axis=0), high.max(axis=0)


# Bins of the counting pass that brackets the tails (``tails``): the tail of 5 % of 1e6
# values then lies in a few bins beyond its cut, so the values gathered and sorted are
# barely more than the tail itself.
_TAIL_BINS = 4096


@numba.njit(cache=True, nogil=True)
def _tail_cuts(counts, count):  # type: ignore[no-untyped-def]
    """Return (cut_low, ends_low, cut_high, ends_high) of per-column bin counts (d, bins).

    cut_low[a] is the first bin where at least ``count`` values of column a lie at or
    below it, cut_high[a] the last one with ``count`` at or above it; ``ends`` (d + 1,)
    are where each column's pool ends when the pools are laid one after the other.
    """
    d, bins = counts.shape
    cut_low = np.zeros(d, dtype=np.int64)
    cut_high = np.full(d, bins - 1, dtype=np.int64)
    ends_low = np.zeros(d + 1, dtype=np.int64)
    ends_high = np.zeros(d + 1, dtype=np.int64)
    for a in range(d):
        total = counts[a, 0]
        while total < count:
            cut_low[a] += 1
            total += counts[a, cut_low[a]]
        ends_low[a + 1] = ends_low[a] + total
        total = counts[a, bins - 1]
        while total < count:
            cut_high[a] -= 1
            total += counts[a, cut_high[a]]
        ends_high[a + 1] = ends_high[a] + total
    return cut_low, ends_low, cut_high, ends_high


@numba.njit(cache=True, nogil=True)
def _tail_pools(values, count, lows, highs):  # type: ignore[no-untyped-def]
    """Return (pool_low, ends_low, pool_high, ends_high): candidates for each column's tails.

    Counts on ``_TAIL_BINS`` equal bins of [lows[a], highs[a]] find the bin where the
    lowest ``count`` values of column a end and the one where the highest begin; every
    value up to (from) that bin goes to the pool, column after column (``ends`` marks
    where each column's pool ends). The bin index is monotone in the value, so each pool
    holds its tail, plus the rest of the cut bin. Two passes over the rows.
    """
    n, d = values.shape
    bins = _TAIL_BINS
    scale = np.empty(d)
    for a in range(d):
        width = (highs[a] - lows[a]) / bins
        scale[a] = 1.0 / width if width > 0.0 else 0.0
    counts = np.zeros((d, bins), dtype=np.int64)
    for s in range(n):
        for a in range(d):
            counts[a, max(0, min(bins - 1, int((values[s, a] - lows[a]) * scale[a])))] += 1
    cut_low, ends_low, cut_high, ends_high = _tail_cuts(counts, count)
    pool_low = np.empty(ends_low[d])
    pool_high = np.empty(ends_high[d])
    fill_low = ends_low[:d].copy()
    fill_high = ends_high[:d].copy()
    for s in range(n):
        for a in range(d):
            v = values[s, a]
            b = max(0, min(bins - 1, int((v - lows[a]) * scale[a])))
            if b <= cut_low[a]:
                pool_low[fill_low[a]] = v
                fill_low[a] += 1
            if b >= cut_high[a]:
                pool_high[fill_high[a]] = v
                fill_high[a] += 1
    return pool_low, ends_low, pool_high, ends_high


def tails(
    values: NDArray[np.float64],
    count: int,
    ranges: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the ``count`` smallest and largest values of each column, sorted, (d, count) each.

    Selection by counting instead of sorting all N values (or numpy's partition, which
    copies each column): only the candidates of the tails are sorted. Equal to
    ``np.sort(values, axis=0)[:count].T`` and ``[-count:].T`` exactly, as only whole
    values are moved.

    Args:
        values: Shape (N, d), finite.
        count: 1 <= count <= N.
        ranges: The columns' (minimum (d,), maximum (d,)) if known (saves a pass).
    """
    vals = np.ascontiguousarray(values, dtype=np.float64)
    n, d = vals.shape
    if not 1 <= count <= n:
        raise ValueError(f"count must be in [1, {n}], got {count}")
    lows, highs = column_ranges(vals) if ranges is None else ranges
    pool_low, ends_low, pool_high, ends_high = _tail_pools(
        vals, count, np.asarray(lows, np.float64), np.asarray(highs, np.float64)
    )
    low = np.empty((d, count))
    high = np.empty((d, count))
    for a in range(d):
        low[a] = np.sort(pool_low[ends_low[a] : ends_low[a + 1]])[:count]
        high[a] = np.sort(pool_high[ends_high[a] : ends_high[a + 1]])[-count:]
    return low, high


@numba.njit(cache=True, nogil=True)
def _summary_kernel(  # type: ignore[no-untyped-def]
    values, low, width, center, whiten, cut_low, cut_high, cut_d2, counts, pools, sizes
):
    """One pass over rows ``values`` (n, 3): histogram counts, tail and distance pools.

    counts (3, bins) gets the rows' bins on [low, low + bins width] (as
    ``_histogram_kernel``). pools (7, cap) receive, per axis, the values <= cut_low (rows
    0-2) and >= cut_high (rows 3-5), and the squared distances |whiten (v - center)|^2
    >= cut_d2 (row 6); sizes (7,) counts every candidate, also those beyond cap (then the
    pool is incomplete and the caller falls back to an exact selection).
    """
    n = values.shape[0]
    cap = pools.shape[1]
    for s in range(n):
        for a in range(3):
            v = values[s, a]
            _count_bin(counts, a, v, low[a], width[a])
            if v <= cut_low[a]:
                _pool(pools, sizes, a, v, cap)
            if v >= cut_high[a]:
                _pool(pools, sizes, 3 + a, v, cap)
        total = _squared_distance(values, s, center, whiten)
        if total >= cut_d2:
            _pool(pools, sizes, 6, total, cap)


@numba.njit(cache=True)
def _count_bin(counts, a, v, low, width):  # type: ignore[no-untyped-def]
    """Add v to bin ``int((v - low) / width)`` of row a of ``counts`` (as ``_histogram_kernel``)."""
    if width > 0.0:
        bins = counts.shape[1]
        counts[a, min(bins - 1, max(0, int((v - low) / width)))] += 1.0


@numba.njit(cache=True)
def _pool(pools, sizes, row, v, cap):  # type: ignore[no-untyped-def]
    """Put v into pool ``row`` if there is room; count it either way."""
    if sizes[row] < cap:
        pools[row, sizes[row]] = v
    sizes[row] += 1


@numba.njit(cache=True)
def _squared_distance(values, s, center, whiten):  # type: ignore[no-untyped-def]
    """Return ``|whiten (values[s] - center)|^2``."""
    total = 0.0
    for i in range(whiten.shape[0]):
        acc = 0.0
        for a in range(3):
            acc += whiten[i, a] * (values[s, a] - center[a])
        total += acc * acc
    return total
