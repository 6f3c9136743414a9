"""The compiled reductions against numpy's own statistics."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics import sample_kernels


@pytest.mark.parametrize("n", [1, 7, 1000, 100_003])
def test_moments_match_numpy(n: int) -> None:
    rng = np.random.default_rng(n)
    # A large offset with a small spread, as positions are: the shifted origin keeps digits.
    v = np.array([-0.53, -0.25, 0.67]) + rng.normal(0, 1e-3, (n, 3)) @ rng.normal(size=(3, 3))
    mean, co, s3, s4 = sample_kernels.mean_and_central_moments(v)
    # numpy sums the raw values (~0.7) pairwise, these kernels the deviations: both are
    # good to a few hundred ulp of 0.7 for 1e5 values.
    np.testing.assert_allclose(mean, v.mean(axis=0), rtol=0, atol=1e-13)
    dev = v - v.mean(axis=0)
    scale = float(np.abs(dev).max()) or 1.0
    # Sums of n products: rounding grows like sqrt(n) eps relative to the largest term.
    tol = 1e-12 * n
    np.testing.assert_allclose(co, dev.T @ dev, rtol=0, atol=tol * scale**2)
    np.testing.assert_allclose(s3, (dev**3).sum(axis=0), rtol=0, atol=tol * scale**3)
    np.testing.assert_allclose(s4, (dev**4).sum(axis=0), rtol=0, atol=tol * scale**4)


def test_histograms_match_numpy() -> None:
    rng = np.random.default_rng(1)
    v = rng.normal(size=(54_321, 3))
    low, high = sample_kernels.column_ranges(v)
    np.testing.assert_array_equal(low, v.min(axis=0))
    np.testing.assert_array_equal(high, v.max(axis=0))
    counts = sample_kernels.histograms(v, low, high, 37)
    for a in range(3):
        ref, _ = np.histogram(v[:, a], bins=37, range=(low[a], high[a]))
        # Bin index by (v - low) / width may differ from numpy's edge search by one bin
        # for a value within an ulp of an edge; none lands there with this seed.
        np.testing.assert_array_equal(counts[a], ref)


def test_squared_norms_match_numpy() -> None:
    rng = np.random.default_rng(2)
    v = rng.normal(size=(1000, 3))
    center = np.array([0.1, -0.2, 0.3])
    t = rng.normal(size=(2, 3))
    ref = np.sum(((v - center) @ t.T) ** 2, axis=1)
    np.testing.assert_allclose(sample_kernels.squared_norms(v, center, t), ref, rtol=1e-13)


def _sample(kind: str, n: int) -> np.ndarray:
    """End-point-like samples: an offset of ~0.5 m and spreads of ~1e-4 m, of several shapes."""
    rng = np.random.default_rng(3)
    z = rng.normal(size=(n, 3))
    if kind == "skewed":
        z[:, 1] = z[:, 1] ** 2  # chi-square: where first order collapses
    elif kind == "uniform":
        z = rng.uniform(-1, 1, (n, 3))
    elif kind == "discrete":
        z = rng.integers(0, 5, (n, 3)).astype(float)  # resampled recordings repeat values
    elif kind == "flat":
        z[:, 2] = 0.0  # one axis without spread: a rank-2 covariance
    return np.array([0.4, -0.2, 0.6]) + 1e-4 * z @ np.array(
        [[1.0, 0.2, 0.0], [0.0, 1.0, 0.3], [0.0, 0.0, 1.0]]
    )


def _sums_of(v: np.ndarray, origin: np.ndarray) -> sample_kernels.PowerSums:
    d = v - origin
    return sample_kernels.PowerSums(
        count=v.shape[0],
        origin=origin,
        s1=d.sum(axis=0),
        s2=d.T @ d,
        s3=(d**3).sum(axis=0),
        s4=(d**4).sum(axis=0),
        low=v.min(axis=0),
        high=v.max(axis=0),
    )


@pytest.mark.parametrize("kind", ["normal", "skewed", "uniform", "discrete", "flat"])
@pytest.mark.parametrize("n", [200, 100_000])
def test_one_pass_summary_equals_the_exact_statistics(kind: str, n: int) -> None:
    from kinematics import statistics

    v = _sample(kind, n)
    sums = _sums_of(v, v.mean(axis=0) + 1e-6)
    floor = statistics.numerical_floor_m(v[0])
    out = statistics.sample_summary(v, sums, floor)
    mom = statistics.moments(v, floor)
    # Order statistics are moved, never computed: they must be equal, not close.
    sym, short = statistics.sample_intervals(v)
    lo, hi = statistics.symmetric_ranks(n)
    np.testing.assert_array_equal(out.symmetric, np.sort(v, axis=0)[[lo, hi]].T)
    np.testing.assert_array_equal(out.symmetric, sym)
    np.testing.assert_array_equal(out.shortest, short)
    d2 = statistics.mahalanobis_squared(v, out.moments.mean, out.moments.covariance, floor)
    assert out.ellipsoid.k == statistics.sample_k(d2)
    ref_pdfs = statistics.histogram_pdfs(v, floor)
    for got, ref in zip(out.pdfs, ref_pdfs, strict=True):
        np.testing.assert_array_equal(got.density_per_m, ref.density_per_m)
    # Moments from the sums against the two-pass kernels: rounding only.
    np.testing.assert_allclose(out.moments.mean, mom.mean, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out.moments.covariance, mom.covariance, rtol=1e-9, atol=1e-22)
    for got, ref in zip(out.moments.skewness, mom.skewness, strict=True):
        assert (got is None) == (ref is None)
        assert got is None or got == pytest.approx(ref, rel=1e-7, abs=1e-9)


@pytest.mark.parametrize("n", [1, 10, 12_345])
def test_tails_are_the_sorted_extremes(n: int) -> None:
    v = _sample("discrete", n)
    count = max(1, n // 20)
    low, high = sample_kernels.tails(v, count)
    ordered = np.sort(v, axis=0)
    np.testing.assert_array_equal(low, ordered[:count].T)
    np.testing.assert_array_equal(high, ordered[n - count :].T)
