"""Measured points against predicted ellipsoids: coverage when right, shortfall when not."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from kinematics.tracker_compare import (
    K2_95_3D,
    compare_measurements,
    ellipsoid_from_covariance,
    tracker_mpe_m,
    tracker_standard_uncertainty_m,
)

MEAN_M = np.array([-0.792, -0.2165, 0.0195])
# A model covariance like the paper's case widened to 3-D: 0.4 mm, 1.4 mm and 60 um.
_L = np.array([[3.8e-4, 0.0, 0.0], [2.0e-4, 1.4e-3, 0.0], [1e-5, -2e-5, 6e-5]])
COV_MODEL = _L @ _L.T
U_TRACKER = float(tracker_standard_uncertainty_m(2.8))
COV_TRACKER = U_TRACKER**2 * np.eye(3)
N = 2000
# Binomial tolerance on the share inside: four standard errors of p = 0.95 with N points.
BINOMIAL_TOL = 4 * math.sqrt(0.95 * 0.05 / N)


def _measure(rng: np.random.Generator, cov_true: np.ndarray) -> np.ndarray:
    truth = rng.multivariate_normal(MEAN_M, cov_true, N)
    return truth + rng.normal(0.0, U_TRACKER, (N, 3))


def test_mpe_and_its_standard_uncertainty() -> None:
    # AT960: 15 um + 6 um/m; at the paper's 2.8 m that is 31.8 um.
    assert tracker_mpe_m(2.8) == pytest.approx(31.8e-6, rel=1e-12)
    assert tracker_standard_uncertainty_m(2.8) == pytest.approx(31.8e-6 / math.sqrt(3), rel=1e-12)
    assert tracker_standard_uncertainty_m(2.8, reading="k2") == pytest.approx(15.9e-6, rel=1e-12)
    np.testing.assert_allclose(tracker_mpe_m(np.array([0.0, 10.0])), [15e-6, 75e-6])
    with pytest.raises(ValueError, match="distance"):
        tracker_mpe_m(-1.0)
    with pytest.raises(ValueError, match="reading 'typical'"):
        tracker_standard_uncertainty_m(1.0, reading="typical")


def test_about_95_percent_inside_when_the_model_is_right() -> None:
    rng = np.random.default_rng(20)
    points = _measure(rng, COV_MODEL)
    result = compare_measurements(points, MEAN_M, COV_MODEL, COV_TRACKER)
    assert abs(result.fraction_inside_95 - 0.95) < BINOMIAL_TOL
    assert result.consistent
    np.testing.assert_allclose(result.measured_mean_m, points.mean(0), rtol=1e-14)
    np.testing.assert_allclose(result.measured_std_m, points.std(0, ddof=1), rtol=1e-12)
    np.testing.assert_allclose(result.predicted_std_m, np.sqrt(np.diag(COV_MODEL)), rtol=1e-14)
    combined = np.sqrt(np.diag(COV_MODEL) + U_TRACKER**2)
    np.testing.assert_allclose(result.combined_std_m, combined, rtol=1e-14)
    # Std ratio near 1: a sample std of N points is good to 1 / sqrt(2 (N - 1)).
    np.testing.assert_allclose(result.std_ratio, 1.0, atol=4 / math.sqrt(2 * (N - 1)))
    # The squared Mahalanobis distances follow chi2_3.
    assert sps.kstest(result.mahalanobis_sq, "chi2", args=(3,)).pvalue > 1e-3
    assert result.k_95 == pytest.approx(2.7955, abs=1e-4)


def test_clearly_fewer_inside_when_sigmas_are_underestimated() -> None:
    rng = np.random.default_rng(21)
    points = _measure(rng, COV_MODEL)
    # Predicting a third of the true sigmas: the distances grow about 2.7-fold, so only
    # P(chi2_3 < 7.81 / 7.3) ~ 0.2 of the points stay inside.
    result = compare_measurements(points, MEAN_M, COV_MODEL / 9.0, COV_TRACKER)
    assert result.fraction_inside_95 < 0.5
    assert not result.consistent
    assert np.all(result.std_ratio > 2.0)


def test_a_shifted_mean_is_reported() -> None:
    rng = np.random.default_rng(22)
    offset = np.array([5e-4, 0.0, 0.0])
    points = _measure(rng, COV_MODEL) + offset
    result = compare_measurements(points, MEAN_M, COV_MODEL, COV_TRACKER)
    standard_error = np.sqrt(np.diag(COV_MODEL) + U_TRACKER**2) / math.sqrt(N)
    np.testing.assert_array_less(np.abs(result.mean_offset_m - offset), 4 * standard_error)
    assert result.mean_offset_mahalanobis > 1.0


def test_tracker_uncertainty_regularises_a_flat_model() -> None:
    # The paper's case: the model has no spread along z at all.
    flat = np.diag([3.8e-4**2, 1.4e-3**2, 0.0])
    rng = np.random.default_rng(23)
    points = MEAN_M + rng.normal(0, 1, (500, 3)) * np.sqrt(np.diag(flat) + U_TRACKER**2)
    result = compare_measurements(points, MEAN_M, flat, COV_TRACKER)
    assert abs(result.fraction_inside_95 - 0.95) < 4 * math.sqrt(0.95 * 0.05 / 500)
    with pytest.raises(ValueError, match="singular"):
        compare_measurements(points, MEAN_M, flat, np.zeros((3, 3)))


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        compare_measurements(np.zeros((1, 3)), MEAN_M, COV_MODEL, COV_TRACKER)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        compare_measurements(np.zeros((5, 2)), MEAN_M, COV_MODEL, COV_TRACKER)
    with pytest.raises(ValueError, match="symmetric"):
        compare_measurements(np.zeros((5, 3)), MEAN_M, np.triu(np.ones((3, 3))), COV_TRACKER)


def test_chi_square_constant() -> None:
    assert K2_95_3D == pytest.approx(7.8147, abs=1e-4)


def test_ellipsoid_from_covariance_axes_and_surface() -> None:
    rng = np.random.default_rng(24)
    a = rng.normal(0, 1e-4, (3, 3))
    cov = a @ a.T
    ell = ellipsoid_from_covariance(MEAN_M, cov)
    assert np.linalg.det(ell.axes) == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(ell.semi_axes_m) <= 0.0)  # largest first
    assert ell.k == pytest.approx(math.sqrt(K2_95_3D), rel=1e-14)
    # The end of each semi-axis lies on the surface (y - c)^T U^-1 (y - c) = k^2.
    inv = np.linalg.inv(cov)
    for i in range(3):
        d = ell.semi_axes_m[i] * ell.axes[:, i]
        assert d @ inv @ d == pytest.approx(K2_95_3D, rel=1e-9)
    flat = ellipsoid_from_covariance(MEAN_M, np.diag([4.0, 1.0, 0.0]))
    np.testing.assert_allclose(flat.semi_axes_m, ell.k * np.array([2.0, 1.0, 0.0]))
