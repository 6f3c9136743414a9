"""Validation of the first- and second-order results against Monte Carlo (JCGM 101 section 8)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from kinematics.montecarlo import tolerance
from kinematics.results import Validation
from kinematics.statistics import (
    COVERAGE,
    mahalanobis_squared,
    normal_quantile,
    standard_deviations,
)


def validate_first_order(
    y: NDArray[np.float64],
    cov_first: NDArray[np.float64],
    mc_positions: NDArray[np.float64],
    mc_symmetric: NDArray[np.float64],
    mc_std: NDArray[np.float64],
    k_first: float,
    floor_m: float,
    ndig: int = 2,
    p: float = COVERAGE,
) -> Validation:
    """Compare the first-order interval ``y -/+ U_p`` with the Monte Carlo one, per axis.

    JCGM 101 8.2: ``d_low = |y - U_p - y_low|`` and ``d_high = |y + U_p - y_high|`` with
    ``U_p = z_p u(y)`` (z_p the normal (1 + p)/2 quantile); the first-order result is
    validated where both are at most delta, the numerical tolerance of the Monte Carlo
    u(y) to ``ndig`` significant digits. An axis whose spread is below the numerical
    floor (both methods agree it is constant) passes with delta = nan.

    Args:
        y: Shape (3,), first-order estimate (the position at the nominal inputs), m.
        cov_first: Shape (3, 3), first-order covariance, m^2.
        mc_positions: Shape (M, 3), Monte Carlo positions.
        mc_symmetric: Shape (3, 2), Monte Carlo probabilistically symmetric interval.
        mc_std: Shape (3,), Monte Carlo standard deviations.
        k_first: Coverage factor of the first-order ellipsoid.
        floor_m: Numerical floor of the spread, m.
    """
    z = normal_quantile(0.5 + p / 2)
    u_first = standard_deviations(cov_first)
    interval = np.stack([y - z * u_first, y + z * u_first], axis=1)
    return validate_intervals(
        interval, y, cov_first, mc_positions, mc_symmetric, mc_std, k_first, floor_m, ndig
    )


def validate_intervals(
    interval: NDArray[np.float64],
    center: NDArray[np.float64],
    cov: NDArray[np.float64],
    mc_positions: NDArray[np.float64],
    mc_symmetric: NDArray[np.float64],
    mc_std: NDArray[np.float64],
    k: float,
    floor_m: float,
    ndig: int = 2,
    method: str = "linear",
) -> Validation:
    """Compare a method's 95 % intervals with the Monte Carlo ones, per axis (JCGM 101 8.2).

    ``d_low = |y_low - y_low,MC|`` and ``d_high = |y_high - y_high,MC|``, each within delta,
    the numerical tolerance of the Monte Carlo u(y) to ``ndig`` significant digits.

    Args:
        interval: Shape (3, 2), the method's interval per axis, m.
        center: Shape (3,), the method's estimate (centre of its ellipsoid), m.
        cov: Shape (3, 3), the method's covariance, m^2.
        mc_positions: Shape (M, 3), Monte Carlo positions.
        mc_symmetric: Shape (3, 2), Monte Carlo probabilistically symmetric interval.
        mc_std: Shape (3,), Monte Carlo standard deviations.
        k: Coverage factor of the method's ellipsoid.
        floor_m: Numerical floor of the spread, m.
        method: Name of the method checked, kept in the result.
    """
    u = standard_deviations(cov)
    d_low = np.abs(interval[:, 0] - mc_symmetric[:, 0])
    d_high = np.abs(interval[:, 1] - mc_symmetric[:, 1])
    delta = np.full(3, math.nan)
    passed = []
    for a in range(3):
        if mc_std[a] <= floor_m and u[a] <= floor_m:
            passed.append(True)
            continue
        delta[a] = tolerance(float(max(mc_std[a], u[a])), ndig)
        passed.append(bool(d_low[a] <= delta[a] and d_high[a] <= delta[a]))
    d2 = mahalanobis_squared(mc_positions, center, cov, floor_m)
    inside = float(np.mean(d2 <= k**2))
    return Validation(
        passed=all(passed),
        delta_m=delta,
        d_low_m=d_low,
        d_high_m=d_high,
        axis_passed=(passed[0], passed[1], passed[2]),
        mc_samples=int(mc_positions.shape[0]),
        fraction_inside_ellipsoid=inside,
        method=method,
    )
