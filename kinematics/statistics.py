"""Summary statistics of position distributions: moments, coverage intervals, ellipsoids, PDFs.

Shared by every method. Sample statistics follow JCGM 101 (standard deviation with
divisor M - 1, coverage intervals from order statistics, 7.7), the ellipsoid JCGM 102
(7.7: ``(y - c)^T U^-1 (y - c) <= k^2``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from statistics import NormalDist  # the standard library's, not this module
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from kinematics.results import AxisPdf, Ellipsoid

if TYPE_CHECKING:
    from kinematics.kernel_layout import PowerSums

COVERAGE = 0.95
# Rounding noise of a position computed through the chain is a few ulp of the arm's
# reach; spreads below this many ulp are numerical artefacts, not distributions (the
# paper's z-skewness of 1 divides such noise by itself).
FLOOR_ULPS = 1024.0
_EPS = float(np.finfo(np.float64).eps)


def numerical_floor_m(nominal_m: NDArray[np.float64]) -> float:
    """Return the smallest standard deviation (m) that is not rounding noise at ``nominal_m``."""
    reach = math.sqrt(float(np.dot(nominal_m, nominal_m)))  # np.linalg.norm's sum, without its call
    return FLOOR_ULPS * _EPS * max(1.0, reach)


def standard_deviations(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the square roots of a covariance's diagonal (of each of a stack's, last axes).

    A variance that is zero in exact arithmetic can come out a few ulp below it, from a
    product such as ``J cov J^T``; it is read as 0, not as NaN.
    """
    return np.sqrt(np.maximum(np.diagonal(cov, axis1=-2, axis2=-1), 0.0))


def undefined_reason(std_m: float, floor_m: float) -> str | None:
    """Return why the higher moments of an axis are undefined, or None when they are defined."""
    if std_m <= floor_m:
        return (
            f"spread {std_m:.3g} m is below the numerical floor {floor_m:.3g} m: "
            "skewness and kurtosis would divide rounding noise by rounding noise"
        )
    return None


@dataclass(frozen=True)
class Moments:
    """Moments of a 3-D sample or discrete distribution.

    Attributes:
        mean: Shape (3,), m.
        covariance: Shape (3, 3), m^2.
        skewness: Three values, None where undefined.
        excess_kurtosis: Three values, None where undefined.
        notes: Three entries, None or the reason a moment is undefined.
    """

    mean: NDArray[np.float64]
    covariance: NDArray[np.float64]
    skewness: tuple[float | None, float | None, float | None]
    excess_kurtosis: tuple[float | None, float | None, float | None]
    notes: tuple[str | None, str | None, str | None]


def moments(
    values: NDArray[np.float64],
    floor_m: float,
    weights: NDArray[np.float64] | None = None,
) -> Moments:
    """Return mean, covariance, skewness and excess kurtosis of ``values`` (N, 3).

    Without weights the covariance has divisor N - 1 (JCGM 101 7.6); with weights
    (a discrete distribution summing to one, the lotus method) the moments are exact.
    Moments are taken about a shifted origin (the first value) to keep digits.
    """
    if weights is None:
        n = values.shape[0]
        from kinematics import sample_kernels  # numba: only where samples are reduced

        mean, co, s3, s4 = sample_kernels.mean_and_central_moments(values)
        cov = co / (n - 1)
        m2 = np.diag(co) / n
        m3 = s3 / n
        m4 = s4 / n
    else:
        origin = values[0]
        centred = values - origin
        w = weights / weights.sum()
        shift = w @ centred
        mean = origin + shift
        dev = centred - shift
        cov = (dev * w[:, None]).T @ dev
        m2 = w @ (dev * dev)
        m3 = w @ (dev * dev * dev)
        m4 = w @ (dev * dev * dev * dev)
    return _shape(mean, cov, m2, m3, m4, floor_m)


def moments_from_sums(sums: PowerSums, floor_m: float) -> Moments:
    """Return what ``moments`` returns for the sample whose power sums are ``sums``.

    The same statistics (JCGM 101 7.6, covariance with divisor N - 1), computed from the
    sums one pass over the sample left instead of two further passes over it.
    """
    n = sums.count
    mean, co, s3, s4 = sums.central()
    return _shape(mean, co / (n - 1), np.diag(co) / n, s3 / n, s4 / n, floor_m)


def _shape(
    mean: NDArray[np.float64],
    cov: NDArray[np.float64],
    m2: NDArray[np.float64],
    m3: NDArray[np.float64],
    m4: NDArray[np.float64],
    floor_m: float,
) -> Moments:
    std = np.sqrt(np.diag(cov))
    skew: list[float | None] = []
    kurt: list[float | None] = []
    notes: list[str | None] = []
    for a in range(3):
        reason = undefined_reason(float(std[a]), floor_m)
        notes.append(reason)
        if reason is None:
            skew.append(float(m3[a] / m2[a] ** 1.5))
            kurt.append(float(m4[a] / m2[a] ** 2 - 3.0))
        else:
            skew.append(None)
            kurt.append(None)
    return Moments(
        mean=mean,
        covariance=cov,
        skewness=(skew[0], skew[1], skew[2]),
        excess_kurtosis=(kurt[0], kurt[1], kurt[2]),
        notes=(notes[0], notes[1], notes[2]),
    )


def symmetric_ranks(m: int, p: float = COVERAGE) -> tuple[int, int]:
    """Return 0-based ranks (low, high) of the probabilistically symmetric interval ends.

    JCGM 101 7.7.2: ``q = pM`` rounded to the nearest integer, ``r = (M - q) / 2`` if that
    is an integer, else ``(M - q + 1) / 2``; the interval is ``[y_(r), y_(r+q)]`` in
    1-based order statistics.
    """
    q = int(p * m + 0.5)
    if m - q < 1:
        raise ValueError(f"{m} trials are too few for a {p:.0%} coverage interval")
    r = math.ceil((m - q) / 2)
    return r - 1, r - 1 + q


def sample_intervals(
    values: NDArray[np.float64],
    p: float = COVERAGE,
    ranges: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return probabilistically symmetric and shortest coverage intervals, each (3, 2).

    JCGM 101 7.7: with the M values sorted, the symmetric interval is given by
    ``symmetric_ranks``; the shortest is the ``[y_(r), y_(r+q)]`` of least length over
    ``r = 1 .. M - q``. Only the two tails, the M - q lowest and the M - q highest
    values, hold an end of either interval; they are selected (``sample_kernels.tails``)
    and sorted, the rest is never ordered.

    Args:
        values: Shape (M, 3).
        p: Coverage probability.
        ranges: Per-axis (minimum, maximum) of ``values`` when already known.
    """
    from kinematics import sample_kernels

    m = values.shape[0]
    low, high = symmetric_ranks(m, p)
    q = high - low
    low_tail, high_tail = sample_kernels.tails(values, m - q, ranges)  # ranks 0.., q..
    return _intervals_of_tails(low_tail, high_tail, low)


def _intervals_of_tails(
    low_tail: NDArray[np.float64], high_tail: NDArray[np.float64], low_rank: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (symmetric, shortest) intervals (3, 2) from the sorted tails (3, M - q) each."""
    symmetric = np.column_stack([low_tail[:, low_rank], high_tail[:, low_rank]])
    best = np.argmin(high_tail - low_tail, axis=1)
    rows = np.arange(low_tail.shape[0])
    shortest = np.column_stack([low_tail[rows, best], high_tail[rows, best]])
    return symmetric, shortest


def weighted_intervals(
    values: NDArray[np.float64], weights: NDArray[np.float64], p: float = COVERAGE
) -> NDArray[np.float64]:
    """Return shape (3, 2): symmetric coverage intervals of a discrete distribution.

    The ends are the (1 - p)/2 and (1 + p)/2 quantiles of the weighted empirical CDF,
    interpolated linearly between support points.
    """
    out = np.empty((3, 2))
    w = weights / weights.sum()
    for a in range(3):
        order = np.argsort(values[:, a], kind="stable")
        v = values[order, a]
        cdf = np.cumsum(w[order]) - 0.5 * w[order]
        out[a] = np.interp([(1 - p) / 2, (1 + p) / 2], cdf, v)
    return out


def gaussian_intervals(
    mean: NDArray[np.float64], std: NDArray[np.float64], p: float = COVERAGE
) -> NDArray[np.float64]:
    """Return shape (3, 2): ``mean -/+ z std`` with z the normal (1 + p)/2 quantile."""
    z = Z95 if p == COVERAGE else normal_quantile(0.5 + p / 2)
    return np.column_stack([mean - z * std, mean + z * std])


def _eig_desc(cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))  # ascending: reversed, largest first
    return np.maximum(vals[::-1], 0.0), vecs[:, ::-1]


def _supported(vals: NDArray[np.float64], floor_m: float) -> NDArray[np.bool_]:
    """Return which eigenvalues (descending) are real spread, not rounding.

    A direction counts when its spread exceeds the numerical floor and its eigenvalue
    exceeds 64 eps of the largest one: eigh resolves eigenvalues only to about
    eps * max, so a rank-1 covariance shows spurious ones at that level.
    """
    return (np.sqrt(vals) > floor_m) & (vals > 64.0 * _EPS * vals[0])


def covariance_rank(cov: NDArray[np.float64], floor_m: float) -> int:
    """Return the number of covariance directions whose spread is not rounding noise."""
    return _rank(_eig_desc(cov)[0], floor_m)


def _rank(vals: NDArray[np.float64], floor_m: float) -> int:
    """Return how many of the eigenvalues ``vals`` (descending) are real spread."""
    return int(np.count_nonzero(_supported(vals, floor_m)))


def normal_quantile(p: float) -> float:
    """Return the standard normal quantile of probability ``p`` in (0, 1).

    The standard library's (Wichura's algorithm AS 241, accurate to about 1e-16), so a
    first-order analysis needs no scipy.stats import (about 0.5 s of start-up).
    """
    return NormalDist().inv_cdf(p)


def clopper_pearson(successes: int, trials: int, level: float = COVERAGE) -> tuple[float, float]:
    """Return the exact (Clopper-Pearson) two-sided interval of a binomial proportion.

    ``[B(a/2; k, n - k + 1), B(1 - a/2; k + 1, n - k)]`` with ``B`` the beta quantile and
    ``a = 1 - level`` (Clopper and Pearson, Biometrika 26, 1934). The quantile is
    scipy.special's inverse of the regularised incomplete beta function, which is what
    ``scipy.stats.beta.ppf`` computes (equal bit for bit over n = 1 to 1e5 on scipy 1.17),
    without scipy.stats' import (0.6 s, at the dashboard's first tracker comparison).

    Raises:
        ValueError: Unless 0 <= successes <= trials and trials >= 1.
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, got {successes}/{trials}")
    from scipy.special import betaincinv

    alpha = 1.0 - level
    k, n = successes, trials
    low = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, alpha / 2))
    high = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - alpha / 2))
    return low, high


MIN_NORMALITY_SAMPLES = 20
"""Fewest readings ``dagostino_pearson`` takes: below 20 the normal approximation of its
kurtosis statistic does not hold (D'Agostino, Belanger and D'Agostino 1990)."""


def _central_moments(x: NDArray[np.float64]) -> tuple[int, float, float, float]:
    """Return (n, m2, m3, m4): the sample's biased central moments (divisor n)."""
    d = x - x.mean()
    d2 = d * d
    return x.size, float(d2.mean()), float((d2 * d).mean()), float((d2 * d2).mean())


def sample_skewness(x: NDArray[np.float64]) -> float:
    """Return the adjusted Fisher-Pearson skewness G1 of a sample that is not constant:
    ``g1 sqrt(n (n - 1)) / (n - 2)`` with ``g1 = m3 / m2^1.5`` (``g1`` itself for n <= 2,
    where no adjustment exists), as ``scipy.stats.skew(x, bias=False)``."""
    n, m2, m3, _ = _central_moments(x)
    g1 = m3 / m2**1.5
    return g1 * math.sqrt(n * (n - 1.0)) / (n - 2.0) if n > 2 else g1


def sample_excess_kurtosis(x: NDArray[np.float64]) -> float:
    """Return the adjusted excess kurtosis G2 of a sample that is not constant:
    ``((n + 1) g2 + 6) (n - 1) / ((n - 2) (n - 3))`` with ``g2 = m4 / m2^2 - 3`` (``g2``
    itself for n <= 3, where no adjustment exists), as
    ``scipy.stats.kurtosis(x, fisher=True, bias=False)``."""
    n, m2, _, m4 = _central_moments(x)
    g2 = m4 / (m2 * m2) - 3.0
    return ((n + 1.0) * g2 + 6.0) * (n - 1.0) / ((n - 2.0) * (n - 3.0)) if n > 3 else g2


def dagostino_pearson(x: NDArray[np.float64]) -> tuple[float, float]:
    """Return (K^2, p) of D'Agostino and Pearson's omnibus test of normality, for a sample
    that is not constant.

    ``K^2 = Z(b1)^2 + Z(b2)^2``, the normalised skewness (D'Agostino 1970) and kurtosis
    (Anscombe and Glynn 1983) of the sample, is chi-square with 2 degrees of freedom
    under normality: ``p = exp(-K^2 / 2)``. The formulas of D'Agostino, Belanger and
    D'Agostino (The American Statistician 44, 1990), which ``scipy.stats.normaltest``
    implements (but for a sample of exactly no skewness, ``z_skew`` below); here without
    scipy.stats' import (about 0.6 s, at the dashboard's first encoder recording).

    Raises:
        ValueError: For fewer than ``MIN_NORMALITY_SAMPLES`` readings.
    """
    n, m2, m3, m4 = _central_moments(x)
    if n < MIN_NORMALITY_SAMPLES:
        raise ValueError(
            f"the normality test needs at least {MIN_NORMALITY_SAMPLES} readings, got {n}"
        )
    # Skewness: sqrt(b1) = m3 / m2^1.5 transformed to a standard normal (Johnson S_U).
    y = m3 / m2**1.5 * math.sqrt((n + 1.0) * (n + 3.0) / (6.0 * (n - 2.0)))
    beta2 = (
        3.0
        * (n * n + 27.0 * n - 70.0)
        * (n + 1.0)
        * (n + 3.0)
        / ((n - 2.0) * (n + 5.0) * (n + 7.0) * (n + 9.0))
    )
    w2 = -1.0 + math.sqrt(2.0 * (beta2 - 1.0))
    delta = 1.0 / math.sqrt(0.5 * math.log(w2))
    alpha = math.sqrt(2.0 / (w2 - 1.0))
    # scipy.stats.skewtest takes y = 1 where y = 0, so that a sample of no skewness at all
    # (symmetric quantised readings) gets a skewness statistic above zero: here it is 0.
    z_skew = delta * math.asinh(y / alpha)
    # Kurtosis: b2 = m4 / m2^2 standardised, then Anscombe and Glynn's cube-root transform.
    b2 = m4 / (m2 * m2)
    mean_b2 = 3.0 * (n - 1.0) / (n + 1.0)
    var_b2 = 24.0 * n * (n - 2.0) * (n - 3.0) / ((n + 1.0) ** 2 * (n + 3.0) * (n + 5.0))
    u = (b2 - mean_b2) / math.sqrt(var_b2)
    root_beta1 = (
        6.0
        * (n * n - 5.0 * n + 2.0)
        / ((n + 7.0) * (n + 9.0))
        * math.sqrt(6.0 * (n + 3.0) * (n + 5.0) / (n * (n - 2.0) * (n - 3.0)))
    )
    a = 6.0 + 8.0 / root_beta1 * (2.0 / root_beta1 + math.sqrt(1.0 + 4.0 / root_beta1**2))
    denominator = 1.0 + u * math.sqrt(2.0 / (a - 4.0))
    if denominator == 0.0:
        return math.nan, math.nan
    term = math.copysign(abs((1.0 - 2.0 / a) / denominator) ** (1.0 / 3.0), denominator)
    z_kurt = (1.0 - 2.0 / (9.0 * a) - term) / math.sqrt(2.0 / (9.0 * a))
    k2 = z_skew * z_skew + z_kurt * z_kurt
    return k2, math.exp(-0.5 * k2)


def _chi3_quantile(p: float) -> float:
    """Return k with P(chi_3 <= k) = p: Newton on the closed-form chi CDF for 3 dof.

    ``F(k) = erf(k / sqrt 2) - sqrt(2 / pi) k exp(-k^2 / 2)``, density
    ``sqrt(2 / pi) k^2 exp(-k^2 / 2)``; from the normal quantile's start it converges to
    rounding in a few steps.
    """
    c = math.sqrt(2.0 / math.pi)
    k = max(normal_quantile(0.5 + p / 2), 1e-3) + 1.0
    for _ in range(50):
        gauss = math.exp(-0.5 * k * k)
        step = (math.erf(k / math.sqrt(2.0)) - c * k * gauss - p) / (c * k * k * gauss)
        k -= step
        if abs(step) <= 4.0 * math.ulp(k):
            break
    return k


def _chi_quantile(p: float, dof: int) -> float:
    """Return k with k^2 the chi-square quantile p; closed forms for 1 to 3 dof, else scipy."""
    if dof == 1:
        return normal_quantile(0.5 + p / 2)
    if dof == 2:
        return math.sqrt(-2.0 * math.log1p(-p))
    if dof == 3:
        return _chi3_quantile(p)
    from scipy import stats  # only for more than three degrees of freedom

    return math.sqrt(float(stats.chi2.ppf(p, dof)))


# k for the default coverage, by degrees of freedom, computed once.
_K95 = {dof: _chi_quantile(COVERAGE, dof) for dof in (1, 2, 3)}
Z95 = normal_quantile(0.5 + COVERAGE / 2)


def chi2_k(p: float, dof: int) -> float:
    """Return k with k^2 the chi-square quantile p for ``dof`` degrees of freedom (JCGM 102 7.7)."""
    dof = max(dof, 1)
    if p == COVERAGE and dof in _K95:
        return _K95[dof]
    return _chi_quantile(p, dof)


def proper_rotation(axes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``axes`` (3, 3, orthonormal columns) as a proper rotation (det +1).

    An eigenvector basis may come out as a reflection; flipping the sign of the last
    column makes it a rotation and leaves the ellipsoid it spans unchanged (symmetric).
    """
    out = np.array(axes, dtype=np.float64)
    (a, b, c), (d, e, f), (g, h, i) = out.tolist()  # a 3x3 determinant, without LAPACK's call
    if a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) < 0.0:
        out[:, -1] = -out[:, -1]
    return out


def ellipsoid(
    center: NDArray[np.float64], cov: NDArray[np.float64], k: float, p: float = COVERAGE
) -> Ellipsoid:
    """Return the coverage ellipsoid ``(y - center)^T cov^-1 (y - center) <= k^2`` (JCGM 102).

    Semi-axes are ``k sqrt(lambda_i)`` along the eigenvectors of ``cov``, largest first;
    the axes form a proper rotation. This is the one ellipsoid builder: analysis,
    tracker comparison and the dashboard all use it.
    """
    return _ellipsoid_of(center, *_eig_desc(cov), k, p)


def _ellipsoid_of(
    center: NDArray[np.float64],
    vals: NDArray[np.float64],
    vecs: NDArray[np.float64],
    k: float,
    p: float,
) -> Ellipsoid:
    """Return ``ellipsoid``'s result from the covariance's eigenvalues and eigenvectors
    (``_eig_desc``)."""
    return Ellipsoid(
        center_m=np.array(center, dtype=np.float64),
        semi_axes_m=k * np.sqrt(vals),
        axes=proper_rotation(vecs),
        k=k,
        coverage=p,
    )


def chi2_ellipsoid(
    center: NDArray[np.float64], cov: NDArray[np.float64], floor_m: float, p: float = COVERAGE
) -> tuple[Ellipsoid, int]:
    """Return the analytic coverage ellipsoid and the covariance rank it was built on.

    k^2 is the chi-square quantile for as many degrees of freedom as the covariance has
    real directions (JCGM 102 7.7 for a Gaussian output; a rank-deficient covariance
    spans an ellipse or a segment).
    """
    vals, vecs = _eig_desc(cov)  # once, for the rank and the axes
    rank = _rank(vals, floor_m)
    return _ellipsoid_of(center, vals, vecs, chi2_k(p, rank), p), rank


def mahalanobis_squared(
    values: NDArray[np.float64],
    center: NDArray[np.float64],
    cov: NDArray[np.float64],
    floor_m: float,
) -> NDArray[np.float64]:
    """Return shape (N,): squared Mahalanobis distances of ``values`` (N, 3).

    Directions whose spread is below the numerical floor are left out (a pseudo-inverse
    on the supported subspace), as a singular covariance has no inverse.
    """
    vals, vecs = _eig_desc(cov)
    keep = _supported(vals, floor_m)
    whiten = vecs[:, keep].T / np.sqrt(vals[keep])[:, None]
    from kinematics import sample_kernels

    return sample_kernels.squared_norms(values, center, whiten)


def sample_k(d2: NDArray[np.float64], p: float = COVERAGE) -> float:
    """Return k from sorted Mahalanobis distances: the ceil(pM)-th value (JCGM 102 7.7.2)."""
    m = d2.shape[0]
    rank = min(m, math.ceil(p * m)) - 1
    return float(math.sqrt(np.partition(d2, rank)[rank]))


@functools.lru_cache(maxsize=8)
def _standard_normal_grid(n: int, span: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the standard normal density on ``n`` points over ``-span..span``, read-only
    (each first-order result scales the same grid)."""
    unit = np.linspace(-span, span, n)
    dens_unit = np.exp(-0.5 * unit**2) / math.sqrt(2 * math.pi)
    unit.flags.writeable = dens_unit.flags.writeable = False
    return unit, dens_unit


def gaussian_pdfs(
    mean: NDArray[np.float64], std: NDArray[np.float64], n: int = 201, span: float = 5.0
) -> tuple[AxisPdf, AxisPdf, AxisPdf]:
    """Return normal PDFs of each axis on ``mean +/- span std`` (a point mass: one spike)."""
    unit, dens_unit = _standard_normal_grid(n, span)
    pdfs = []
    for a in range(3):
        s = float(std[a])
        if s > 0.0:
            pdfs.append(
                AxisPdf(grid_m=mean[a] + s * unit, density_per_m=dens_unit / s, kind="gaussian")
            )
        else:
            pdfs.append(
                AxisPdf(
                    grid_m=np.array([mean[a]]), density_per_m=np.array([np.inf]), kind="gaussian"
                )
            )
    return pdfs[0], pdfs[1], pdfs[2]


def histogram_pdfs(
    values: NDArray[np.float64],
    floor_m: float,
    weights: NDArray[np.float64] | None = None,
    bins: int = 101,
    kind: str = "histogram",
    ranges: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> tuple[AxisPdf, AxisPdf, AxisPdf]:
    """Return per-axis densities (1/m) on ``bins`` equal bins, normalised to integrate to 1.

    For a discrete distribution (the lotus method) this is eq. 9 of the paper read as
    intended: the density of a bin is the sum of the input weights over its preimage,
    divided by the bin width. An axis whose spread is below the numerical floor is a
    point mass, returned as a single grid point with infinite density.
    """
    from kinematics import sample_kernels

    lows, highs = sample_kernels.column_ranges(values) if ranges is None else ranges
    if weights is None:
        return _pdfs_from_counts(
            lows, highs, sample_kernels.histograms(values, lows, highs, bins), floor_m, kind
        )
    pdfs = []
    for a in range(3):
        low, high = float(lows[a]), float(highs[a])
        if high - low <= floor_m:
            pdfs.append(_point_mass(low, high, kind))
            continue
        edges = np.linspace(low, high, bins + 1)
        dens, _ = np.histogram(values[:, a], bins=edges, weights=weights, density=True)
        pdfs.append(AxisPdf(grid_m=0.5 * (edges[1:] + edges[:-1]), density_per_m=dens, kind=kind))
    return pdfs[0], pdfs[1], pdfs[2]


# Where the four-term Cornish-Fisher expansion below is trusted. Against the exact
# quantiles of two families that bracket the shapes met here, the gamma (skewed) and
# Student's t (heavy-tailed), its 2.5 % and 97.5 % quantiles stay within 0.04 standard
# deviations while |skewness| <= 1 (gamma k = 4: 0.012) and |excess kurtosis| <= 1
# (t, 10 degrees of freedom: 0.036); at skewness 2.2, excess kurtosis 7.5 (gamma k = 0.8)
# the error is 0.2 standard deviations, at excess kurtosis 6 (t, 5 dof) 0.38.
CORNISH_FISHER_MAX_SKEWNESS = 1.0
CORNISH_FISHER_MAX_EXCESS_KURTOSIS = 1.0


def cornish_fisher_outside(
    skewness: NDArray[np.float64], excess_kurtosis: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Return shape (3,): True on the axes whose shape is beyond where the expansion holds.

    Undefined (nan) shapes are not flagged: the intervals then are Gaussian.
    """
    g1 = np.nan_to_num(np.asarray(skewness, dtype=np.float64))
    g2 = np.nan_to_num(np.asarray(excess_kurtosis, dtype=np.float64))
    return (np.abs(g1) > CORNISH_FISHER_MAX_SKEWNESS) | (
        np.abs(g2) > CORNISH_FISHER_MAX_EXCESS_KURTOSIS
    )


def _point_mass(low: float, high: float, kind: str) -> AxisPdf:
    return AxisPdf(
        grid_m=np.array([0.5 * (low + high)]), density_per_m=np.array([np.inf]), kind=kind
    )


def _pdfs_from_counts(
    lows: NDArray[np.float64],
    highs: NDArray[np.float64],
    counts: NDArray[np.float64],
    floor_m: float,
    kind: str = "histogram",
) -> tuple[AxisPdf, AxisPdf, AxisPdf]:
    """Return the densities of histogram ``counts`` (3, bins) on equal bins of [low, high]."""
    pdfs = []
    for a in range(3):
        low, high = float(lows[a]), float(highs[a])
        if high - low <= floor_m:
            pdfs.append(_point_mass(low, high, kind))
            continue
        edges = np.linspace(low, high, counts.shape[1] + 1)
        dens = counts[a] / (counts[a].sum() * np.diff(edges))
        pdfs.append(AxisPdf(grid_m=0.5 * (edges[1:] + edges[:-1]), density_per_m=dens, kind=kind))
    return pdfs[0], pdfs[1], pdfs[2]


@dataclass(frozen=True)
class SampleSummary:
    """The JCGM 101 statistics of a Monte Carlo sample of end points.

    Attributes:
        moments: Mean, covariance, shape (7.6).
        symmetric, shortest: Shape (3, 2), the 95 % coverage intervals (7.7).
        ellipsoid: The sample coverage ellipsoid (JCGM 102 7.7.2).
        pdfs: Histogram densities of each axis.
    """

    moments: Moments
    symmetric: NDArray[np.float64]
    shortest: NDArray[np.float64]
    ellipsoid: Ellipsoid
    pdfs: tuple[AxisPdf, AxisPdf, AxisPdf]


# The pools gather beyond a guess of the quantiles that bound them, taken this many times
# further out in probability (so a guess that is somewhat off still holds them).
_POOL_MARGIN = 1.6


def sample_summary(
    values: NDArray[np.float64],
    sums: PowerSums,
    floor_m: float,
    bins: int = 101,
    p: float = COVERAGE,
) -> SampleSummary:
    """Return moments, coverage intervals, ellipsoid and PDFs of ``values`` (M, 3).

    The same statistics as ``moments_from_sums``, ``sample_intervals``,
    ``mahalanobis_squared`` with ``sample_k`` and ``histogram_pdfs``, from one further pass
    over the sample: the order statistics needed (the M - q lowest and highest values per
    axis, the distances from rank ceil(pM) on) are gathered beyond a guess of where they
    lie, from the moments (Cornish-Fisher), and sorted; where a guess does not hold them
    the exact selection runs instead, so the result never depends on the guess.
    """
    from kinematics.summary_pass import summary_pass  # the compiled kernel, AOT or JIT

    m = values.shape[0]
    mom = moments_from_sums(sums, floor_m)
    ranges = (sums.low, sums.high)
    lo_rank, hi_rank = symmetric_ranks(m, p)
    need = m - (hi_rank - lo_rank)
    vals, vecs = _eig_desc(mom.covariance)
    keep = _supported(vals, floor_m)
    whiten = vecs[:, keep].T / np.sqrt(vals[keep])[:, None]
    k_rank = min(m, math.ceil(p * m)) - 1
    tail_p = min(0.5, _POOL_MARGIN * need / m)
    guess = cornish_fisher_intervals(
        mom.mean,
        np.sqrt(np.diag(mom.covariance)),
        np.array([np.nan if g is None else g for g in mom.skewness]),
        np.array([np.nan if g is None else g for g in mom.excess_kurtosis]),
        p=1.0 - 2.0 * tail_p,
    )
    cut_d2 = chi2_k(max(0.0, 1.0 - _POOL_MARGIN * (m - k_rank) / m), int(keep.sum())) ** 2
    room = max(4096, int(2.0 * _POOL_MARGIN * need))
    pools = summary_pass(
        values, ranges, bins, mom.mean, whiten, (guess[:, 0], guess[:, 1], cut_d2), room
    )
    if all(t is not None and t.size >= need for t in pools.low + pools.high):
        low_tail = np.stack([t[:need] for t in pools.low])  # type: ignore[index]
        high_tail = np.stack([t[-need:] for t in pools.high])  # type: ignore[index]
        symmetric, shortest = _intervals_of_tails(low_tail, high_tail, lo_rank)
    else:
        symmetric, shortest = sample_intervals(values, p, ranges)
    top = m - k_rank
    if pools.d2 is not None and pools.d2.size >= top and keep.any():
        k = math.sqrt(float(pools.d2[pools.d2.size - top]))
    else:
        k = sample_k(mahalanobis_squared(values, mom.mean, mom.covariance, floor_m), p)
    return SampleSummary(
        moments=mom,
        symmetric=symmetric,
        shortest=shortest,
        ellipsoid=ellipsoid(mom.mean, mom.covariance, k, p),
        pdfs=_pdfs_from_counts(sums.low, sums.high, pools.counts, floor_m),
    )


def cornish_fisher_intervals(
    mean: NDArray[np.float64],
    std: NDArray[np.float64],
    skewness: NDArray[np.float64],
    excess_kurtosis: NDArray[np.float64],
    p: float = COVERAGE,
) -> NDArray[np.float64]:
    """Return shape (3, 2): intervals from the Cornish-Fisher expansion of the quantiles.

    ``w = z + (z^2 - 1) g1 / 6 + (z^3 - 3 z) g2 / 24 - (2 z^3 - 5 z) g1^2 / 36`` for the
    normal quantiles z of (1 -/+ p)/2; where a shape is undefined (nan) it is taken as 0.
    """
    g1 = np.nan_to_num(skewness)
    g2 = np.nan_to_num(excess_kurtosis)
    out = np.empty((3, 2))
    for j, zq in enumerate((normal_quantile(0.5 - p / 2), normal_quantile(0.5 + p / 2))):
        w = (
            zq
            + (zq**2 - 1) * g1 / 6
            + (zq**3 - 3 * zq) * g2 / 24
            - (2 * zq**3 - 5 * zq) * g1**2 / 36
        )
        out[:, j] = mean + w * std
    return out


def weighted_k(d2: NDArray[np.float64], weights: NDArray[np.float64], p: float = COVERAGE) -> float:
    """Return k of a discrete distribution: the smallest distance whose weight below reaches p."""
    order = np.argsort(d2)
    cum = np.cumsum(weights[order]) / weights.sum()
    pos = min(int(np.searchsorted(cum, p)), d2.size - 1)
    return float(math.sqrt(d2[order][pos]))
