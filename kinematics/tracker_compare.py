"""Compare repeated laser-tracker measurements at one pose with the predicted position PDF.

The prediction is the model's mean ``y_hat`` and covariance ``U_model`` of the stage end
point (DH base frame). What the tracker reports also carries the tracker's own error, so
the comparison is made against ``U = U_model + U_tracker`` (JCGM 100 5.1.2: independent
contributions add in variance), and a measured point ``m`` lies inside the predicted 95 %
region when ``(m - y_hat)^T U^-1 (m - y_hat) <= chi2_3(0.95)`` (JCGM 102 7.7; the
ellipsoid assumes a Gaussian, as the first-order region does).

The tracker's uncertainty comes from its maximum permissible error (Leica AT960,
ISO 10360-10): ``MPE(d) = 15 um + 6 um/m * d`` at distance ``d``. An MPE is a bound, not a
standard deviation. With nothing else known about the error inside the bound, JCGM 100
4.3.7 gives a rectangular distribution of half-width MPE on each coordinate, hence
``u_T = MPE(d) / sqrt(3)`` and ``U_tracker = u_T^2 I``. This is conservative against the
alternative readings: a k = 2 expanded uncertainty (``u = MPE / 2``) and the vendor's
"typical is half the MPE" (``u = MPE / 4``); a smaller ``u_T`` can be passed where a
calibration certificate supports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics import statistics
from kinematics.results import Ellipsoid
from kinematics.statistics import clopper_pearson

# Leica AT960 3-D point MPE (vendor data sheet, ISO 10360-10): 15 um + 6 um/m.
AT960_MPE_CONSTANT_M = 15e-6
AT960_MPE_PER_M = 6e-6
# chi2_3(0.95) = 7.8147, k = 2.7955 (JCGM 102 7.7).
K2_95_3D = statistics.chi2_k(0.95, 3) ** 2
MPE_READINGS: tuple[str, ...] = ("rectangular", "k2")
MIN_MEASUREMENTS = 2


def tracker_mpe_m(
    distance_m: ArrayLike,
    constant_m: float = AT960_MPE_CONSTANT_M,
    per_m: float = AT960_MPE_PER_M,
) -> NDArray[np.float64]:
    """Return the tracker's 3-D point MPE ``constant_m + per_m * d`` (m) at distances (m).

    Args:
        distance_m: Shape (...), distances from the tracker to the target (m), >= 0.
        constant_m: Constant term (m); 15e-6 for an AT960.
        per_m: Distance-proportional term (m per m); 6e-6 for an AT960.

    Raises:
        ValueError: A negative or non-finite distance or term.
    """
    d = np.asarray(distance_m, dtype=np.float64)
    if not np.all(np.isfinite(d)) or np.any(d < 0.0):
        raise ValueError(f"tracker distance must be finite and >= 0 m, got {d.tolist()}")
    for name, value in (("constant_m", constant_m), ("per_m", per_m)):
        if not (math.isfinite(value) and 0.0 <= value <= 1e-3):
            raise ValueError(f"tracker MPE {name} must be in [0, 1e-3] m, got {value}")
    return constant_m + per_m * d


def tracker_standard_uncertainty_m(
    distance_m: ArrayLike,
    constant_m: float = AT960_MPE_CONSTANT_M,
    per_m: float = AT960_MPE_PER_M,
    reading: str = "rectangular",
) -> NDArray[np.float64]:
    """Return the per-coordinate standard uncertainty (m) the MPE implies at distances (m).

    Args:
        distance_m: Shape (...), tracker-to-target distances (m).
        constant_m: MPE constant term (m).
        per_m: MPE distance term (m per m).
        reading: ``"rectangular"``: ``MPE / sqrt(3)`` (JCGM 100 4.3.7, the default);
            ``"k2"``: the MPE read as an expanded uncertainty with k = 2, ``MPE / 2``.

    Raises:
        ValueError: Unknown ``reading`` or bad MPE arguments.
    """
    if reading not in MPE_READINGS:
        raise ValueError(f"MPE reading {reading!r} is unknown; valid: {', '.join(MPE_READINGS)}")
    mpe = tracker_mpe_m(distance_m, constant_m, per_m)
    return mpe / (math.sqrt(3.0) if reading == "rectangular" else 2.0)


@dataclass(frozen=True)
class TrackerComparison:
    """Measured points at one pose against the predicted PDF, in the DH base frame.

    Attributes:
        measurements: Number of measured points N.
        measured_mean_m: Shape (3,), mean of the measured points (m).
        measured_covariance_m2: Shape (3, 3), their covariance, divisor N - 1 (m^2).
        measured_std_m: Shape (3,), per-axis standard deviation (m).
        predicted_mean_m: Shape (3,), the model's mean (m).
        predicted_covariance_m2: Shape (3, 3), the model's covariance ``U_model`` (m^2).
        predicted_std_m: Shape (3,), per-axis model standard deviation (m).
        tracker_covariance_m2: Shape (3, 3), ``U_tracker`` (m^2).
        combined_covariance_m2: Shape (3, 3), ``U_model + U_tracker`` (m^2).
        combined_std_m: Shape (3,), per-axis standard deviation of the combination (m).
        mean_offset_m: Shape (3,), ``measured_mean - predicted_mean`` (m).
        mean_offset_mahalanobis: ``sqrt(d^T U^-1 d)`` of that offset with the combined
            covariance: how many "sigmas" the measured centre is from the prediction.
        mahalanobis_sq: Shape (N,), squared Mahalanobis distance of each point.
        inside_95: Shape (N,), bool, each point inside the 95 % ellipsoid.
        fraction_inside_95: Share of points inside.
        fraction_interval_95: Clopper-Pearson 95 % interval of that share.
        consistent: Whether 0.95 lies inside that interval (independent points assumed;
            repeated readings at 10 Hz are often correlated, making the interval narrow).
        std_ratio: Shape (3,), ``measured_std / combined_std`` per axis (1 when the
            model and tracker explain the spread).
        k_95: Coverage factor of the ellipsoid, ``sqrt(chi2_3(0.95))``.
    """

    measurements: int
    measured_mean_m: NDArray[np.float64]
    measured_covariance_m2: NDArray[np.float64]
    measured_std_m: NDArray[np.float64]
    predicted_mean_m: NDArray[np.float64]
    predicted_covariance_m2: NDArray[np.float64]
    predicted_std_m: NDArray[np.float64]
    tracker_covariance_m2: NDArray[np.float64]
    combined_covariance_m2: NDArray[np.float64]
    combined_std_m: NDArray[np.float64]
    mean_offset_m: NDArray[np.float64]
    mean_offset_mahalanobis: float
    mahalanobis_sq: NDArray[np.float64]
    inside_95: NDArray[np.bool_]
    fraction_inside_95: float
    fraction_interval_95: tuple[float, float]
    consistent: bool
    std_ratio: NDArray[np.float64]
    k_95: float


def _check_cov(name: str, cov: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(cov, dtype=np.float64)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite (3, 3) matrix, got shape {arr.shape}")
    if not np.allclose(arr, arr.T, rtol=1e-9, atol=1e-30):
        raise ValueError(f"{name} must be symmetric")
    return 0.5 * (arr + arr.T)


def compare_measurements(
    points_base_m: ArrayLike,
    predicted_mean_m: ArrayLike,
    predicted_covariance_m2: ArrayLike,
    tracker_covariance_m2: ArrayLike,
) -> TrackerComparison:
    """Return how measured points (base frame) agree with the predicted PDF.

    Args:
        points_base_m: Shape (N, 3), measured points already mapped into the DH base
            frame (m), N >= 2.
        predicted_mean_m: Shape (3,), the model's mean position (m).
        predicted_covariance_m2: Shape (3, 3), the model's covariance (m^2).
        tracker_covariance_m2: Shape (3, 3), the tracker's covariance (m^2), e.g.
            ``u_T^2 I`` from :func:`tracker_standard_uncertainty_m`.

    Raises:
        ValueError: Bad shapes, non-finite values, fewer than 2 points, or a combined
            covariance that is singular (a zero tracker uncertainty with a model that
            does not spread in every direction).
    """
    pts = np.asarray(points_base_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_base_m must have shape (N, 3), got {pts.shape}")
    if pts.shape[0] < MIN_MEASUREMENTS:
        raise ValueError(
            f"a comparison needs at least {MIN_MEASUREMENTS} measured points, got {pts.shape[0]}"
        )
    if not np.all(np.isfinite(pts)):
        raise ValueError("measured points must be finite")
    mean = np.asarray(predicted_mean_m, dtype=np.float64)
    if mean.shape != (3,) or not np.all(np.isfinite(mean)):
        raise ValueError(f"predicted_mean_m must be a finite (3,) vector, got shape {mean.shape}")
    cov_model = _check_cov("predicted_covariance_m2", predicted_covariance_m2)
    cov_tracker = _check_cov("tracker_covariance_m2", tracker_covariance_m2)
    cov = cov_model + cov_tracker
    eig = np.linalg.eigvalsh(cov)
    # Relative floor: below 1e-12 of the largest eigenvalue the inverse is rounding noise.
    if eig[0] <= 1e-12 * max(float(eig[-1]), 1e-300):
        raise ValueError(
            "the combined covariance (model + tracker) is singular (eigenvalues "
            f"{', '.join(f'{e:.3g}' for e in eig)} m^2); include the tracker's uncertainty"
        )
    cov_inv = np.linalg.inv(cov)
    n = pts.shape[0]
    measured_mean = pts.mean(axis=0)
    measured_cov = np.cov(pts, rowvar=False, ddof=1)
    dev = pts - mean
    d2 = np.einsum("ni,ij,nj->n", dev, cov_inv, dev)
    inside = d2 <= K2_95_3D
    k = int(inside.sum())
    interval = clopper_pearson(k, n)
    offset = measured_mean - mean
    combined_std = np.sqrt(np.diag(cov))
    measured_std = np.sqrt(np.diag(measured_cov))
    return TrackerComparison(
        measurements=n,
        measured_mean_m=measured_mean,
        measured_covariance_m2=measured_cov,
        measured_std_m=measured_std,
        predicted_mean_m=mean,
        predicted_covariance_m2=cov_model,
        predicted_std_m=statistics.standard_deviations(cov_model),
        tracker_covariance_m2=cov_tracker,
        combined_covariance_m2=cov,
        combined_std_m=combined_std,
        mean_offset_m=offset,
        mean_offset_mahalanobis=float(np.sqrt(offset @ cov_inv @ offset)),
        mahalanobis_sq=d2,
        inside_95=inside,
        fraction_inside_95=k / n,
        fraction_interval_95=interval,
        consistent=interval[0] <= 0.95 <= interval[1],
        std_ratio=measured_std / combined_std,
        k_95=math.sqrt(K2_95_3D),
    )


def ellipsoid_from_covariance(
    center_m: ArrayLike, covariance_m2: ArrayLike, coverage: float = 0.95
) -> Ellipsoid:
    """Return the Gaussian coverage ellipsoid ``(y - c)^T U^-1 (y - c) <= chi2_3(p)``.

    Args:
        center_m: Shape (3,), centre (m).
        covariance_m2: Shape (3, 3), symmetric positive semi-definite covariance (m^2).
        coverage: Coverage probability p in (0, 1).

    Semi-axes are ``k sqrt(lambda_i)`` along the eigenvectors of ``U``, largest first,
    with ``k = sqrt(chi2_3(p))`` (JCGM 102 7.7); the axes form a proper rotation.
    """
    if not 0.0 < coverage < 1.0:
        raise ValueError(f"coverage must be in (0, 1), got {coverage}")
    center = np.asarray(center_m, dtype=np.float64)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center_m must be a finite (3,) vector, got shape {center.shape}")
    cov = _check_cov("covariance_m2", covariance_m2)
    return statistics.ellipsoid(center, cov, statistics.chi2_k(coverage, 3), coverage)
