"""Calibration: derivatives against finite differences, known dependencies fixed, truth
recovered within the stated uncertainty, coverage on held-out poses, D-optimal poses."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hardware.tracker import DEFAULT_TRACKER2BASE, draw_true_geometry, simulate_calibration_points
from kinematics import calibration as cal
from kinematics.model import make_robot
from kinematics.statistics import chi2_k
from kinematics.tracker_compare import tracker_standard_uncertainty_m

ROBOT = make_robot("ur5")
FULL = cal.parameter_set(["offsets", "geometry", "mounting"])
# Link 6's DH parameters duplicate the mounting, d2 and d3 lie along the parallel axes
# 2-3-4 with d4, and the tracker's pose absorbs theta1 and d1 (module docstring).
INSEPARABLE = {"theta1", "d1", "d2", "d3", "theta6", "d6", "a6", "alpha6"}


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """Poses spread over the joint space and the stage travel."""
    lim = ROBOT.limits
    poses = rng.uniform(lim[:, 0], lim[:, 1], (n, 9))
    poses[:, :6] = rng.uniform(-math.pi, math.pi, (n, 6))
    return poses


def _data(
    rng: np.random.Generator, n: int, truth: dict[str, float], noise: float = 1.0
) -> cal.CalibrationData:
    poses = _poses(rng, n)
    readings = simulate_calibration_points(ROBOT, truth, poses, rng, noise_scale=noise)
    u = tracker_standard_uncertainty_m(readings.distance_m)
    return cal.CalibrationData(
        poses, readings.points_tracker_m, u, tuple(f"P{i + 1}" for i in range(n))
    )


def _free_names(rng: np.random.Generator) -> tuple[str, ...]:
    data = _data(rng, 40, {})
    return cal.fit_calibration(ROBOT, data, FULL).names


def test_rotation_vector_maps_match_scipy_and_finite_differences() -> None:
    rng = np.random.default_rng(3)
    for w in (rng.normal(0, 0.3, 3), np.array([1e-10, -2e-10, 0.0])):
        np.testing.assert_allclose(
            cal.rotation_exp(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-14
        )
        jl = cal.rotation_left_jacobian(w)
        h = 1e-6
        for k in range(3):
            step = np.zeros(3)
            step[k] = h
            # exp(w + dw) exp(w)^T = exp(J dw): the rotation vector of that product is J dw.
            delta = cal.rotation_exp(w + step) @ cal.rotation_exp(w).T
            numeric = Rotation.from_matrix(delta).as_rotvec() / h
            # Forward difference: O(h) truncation, 1e-6 relative.
            np.testing.assert_allclose(numeric, jl[:, k], atol=1e-5)


def test_residual_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(4)
    truth = draw_true_geometry(FULL, rng)
    data = _data(rng, 6, truth)
    start = DEFAULT_TRACKER2BASE
    problem = cal._Problem(ROBOT, data, FULL, start, 23e-6)
    z = np.concatenate([list(truth.values()), rng.normal(0, 1e-3, 6)])
    analytic = problem.jacobian(z)
    h = 1e-7
    numeric = np.empty_like(analytic)
    for j in range(z.size):
        step = np.zeros(z.size)
        step[j] = h
        numeric[:, j] = (problem.residuals(z + step) - problem.residuals(z - step)) / (2 * h)
    # Central differences, O(h^2) truncation; rounding ~1e-16 * |r| / h with |r| ~ 1e5
    # (weighted by 1/u ~ 1e5 per m) gives ~1e-4 absolute on entries up to ~1e5.
    np.testing.assert_allclose(numeric, analytic, rtol=1e-6, atol=1e-3)


def test_a_column_that_is_a_sum_of_others_is_fixed_and_its_partners_named() -> None:
    rng = np.random.default_rng(5)
    a = rng.normal(size=(30, 4))
    jac = np.column_stack([a, a[:, 0] + 2 * a[:, 1], np.zeros(30)])
    names = ("p1", "p2", "p3", "p4", "p5", "p6")
    ident = cal.analyse_identifiability(jac, names)
    fixed = {f.name: f.reason for f in ident.fixed}
    # Taken from the last name: p6 moves nothing; p5, p4, p3, p2 are independent; p1 is
    # p5 - 2 p2 and is fixed, naming those two.
    assert set(fixed) == {"p6", "p1"}
    assert "does not move" in fixed["p6"]
    assert "p5" in fixed["p1"] and "p2" in fixed["p1"] and "p3" not in fixed["p1"]
    assert ident.free == ("p2", "p3", "p4", "p5")
    assert ident.condition_number < 1e3
    assert len(ident.singular_values) == 4


def test_the_known_inseparable_parameters_are_fixed_with_reasons() -> None:
    rng = np.random.default_rng(6)
    fit = cal.fit_calibration(ROBOT, _data(rng, 40, {}), FULL)
    fixed = {f.name: f.reason for f in fit.identifiability.fixed}
    assert set(fixed) == INSEPARABLE
    assert "tracker_rz" in fixed["theta1"] and "tracker_z" in fixed["d1"]
    assert "d4" in fixed["d2"] and "d4" in fixed["d3"] and "mount_rz" in fixed["theta6"]
    assert "mount_z" in fixed["d6"] and "mount_x" in fixed["a6"]
    # Before fixing, those directions are singular to rounding (unit columns: ~1e-15).
    assert fit.identifiability.singular_values_all[-1] < 1e-12
    assert fit.identifiability.condition_number < cal.DEFAULT_MAX_CONDITION


def test_a_stage_that_never_moves_leaves_its_parameters_unidentified() -> None:
    rng = np.random.default_rng(7)
    data = _data(rng, 30, {})
    still = cal.CalibrationData(
        np.column_stack([data.poses[:, :6], np.zeros((30, 3))]),
        data.points_tracker_m,
        data.u_m,
        data.ids,
    )
    ident = cal.fit_calibration(ROBOT, still, cal.parameter_set(["stage"])).identifiability
    assert {f.name for f in ident.fixed} == set(cal.PARAMETER_SETS["stage"])
    assert all("does not move" in f.reason for f in ident.fixed)


def test_noise_free_points_give_the_truth_to_rounding() -> None:
    rng = np.random.default_rng(8)
    free = _free_names(rng)
    truth = draw_true_geometry(free, rng)
    fit = cal.fit_calibration(ROBOT, _data(rng, 40, truth, noise=0.0), FULL)
    assert fit.names == free
    # Float64 on metre-scale chains: 1e-12 m in position, the solver stops at xtol 1e-12.
    np.testing.assert_allclose(fit.values, [truth[n] for n in free], atol=1e-9)
    assert fit.rms_after_m < 1e-9
    assert fit.rms_before_m > 1e-4


@pytest.mark.slow
def test_true_values_lie_in_the_95_region_in_at_least_90_of_100_trials() -> None:
    rng = np.random.default_rng(9)
    free = _free_names(rng)
    k2 = chi2_k(0.95, len(free)) ** 2
    inside = 0
    for seed in range(100):
        trial = np.random.default_rng(1000 + seed)
        truth = draw_true_geometry(free, trial)
        fit = cal.fit_calibration(ROBOT, _data(trial, 40, truth), FULL)
        assert fit.names == free
        dev = fit.values - np.array([truth[n] for n in free])
        cov = fit.covariance[: len(free), : len(free)]
        inside += int(dev @ np.linalg.solve(cov, dev) <= k2)
    # 95 expected; 90 is 2.3 binomial standard deviations below.
    assert inside >= 90


def test_residuals_after_the_fit_are_the_tracker_noise() -> None:
    rng = np.random.default_rng(10)
    free = _free_names(rng)
    data = _data(rng, 120, draw_true_geometry(free, rng))
    fit = cal.fit_calibration(ROBOT, data, FULL)
    # The variance factor estimates 1 with dof = 3N - k - 6: relative standard error
    # 1 / sqrt(2 dof) (6 %); four of them.
    assert fit.variance_factor == pytest.approx(1.0, abs=4 / math.sqrt(2 * fit.dof))
    expected_rms = math.sqrt(3 * np.mean(data.u_m**2) * fit.dof / (3 * data.count))
    assert fit.rms_after_m == pytest.approx(expected_rms, rel=4 / math.sqrt(2 * fit.dof))
    assert fit.rms_before_m > 20 * fit.rms_after_m
    assert fit.outliers == ()


def test_a_blunder_is_named_as_an_outlier() -> None:
    rng = np.random.default_rng(11)
    free = _free_names(rng)
    data = _data(rng, 50, draw_true_geometry(free, rng))
    points = data.points_tracker_m.copy()
    points[17] += [0.0, 0.3e-3, 0.0]  # the tracker locked onto a wrong reflection
    blunder = cal.CalibrationData(data.poses, points, data.u_m, data.ids)
    fit = cal.fit_calibration(ROBOT, blunder, FULL)
    assert fit.outliers == (17,)
    assert np.abs(fit.normalised_residuals[17]).max() > cal.OUTLIER_THRESHOLD


@pytest.mark.slow
def test_held_out_coverage_is_95_percent_after_calibration_and_far_below_before() -> None:
    rng = np.random.default_rng(12)
    free = _free_names(rng)
    data = _data(rng, 200, draw_true_geometry(free, rng))
    cv = cal.cross_validate(ROBOT, data, FULL, 5, np.random.default_rng(0))
    low, high = cv.calibrated.fraction_interval_95
    assert low <= 0.95 <= high
    assert cv.nominal.fraction_inside_95 < 0.2
    assert all(set(f) == INSEPARABLE for f in cv.fixed)


def test_d_optimal_selection_beats_random_and_finds_the_small_optimum() -> None:
    rng = np.random.default_rng(13)
    blocks = rng.normal(size=(9, 3, 4)) * rng.uniform(0.1, 2.0, (9, 1, 1))
    chosen = cal.d_optimal_poses(blocks, 3, np.random.default_rng(0))
    info = np.einsum("cri,crj->cij", blocks, blocks)

    def logdet(idx: tuple[int, ...] | np.ndarray) -> float:
        return float(np.linalg.slogdet(info[list(idx)].sum(0))[1])

    best = max(logdet(c) for c in itertools.combinations(range(9), 3))
    # Exhaustive search over the 84 triples is the reference; exchange reaches it here.
    assert logdet(chosen) == pytest.approx(best, abs=1e-9)
    assert len(set(chosen.tolist())) == 3


def test_bad_input_is_refused_with_the_value() -> None:
    with pytest.raises(ValueError, match="unknown parameter set or name 'offset'"):
        cal.parameter_set(["offset"])
    with pytest.raises(ValueError, match="q1"):
        cal.parameter_set(["q1"])
    rng = np.random.default_rng(14)
    data = _data(rng, 5, {})
    with pytest.raises(ValueError, match="measure at least"):
        cal.fit_calibration(ROBOT, data, FULL)
    with pytest.raises(ValueError, match="u_m must be positive"):
        cal.CalibrationData(data.poses, data.points_tracker_m, -data.u_m, data.ids)


def test_a_calibration_predicts_fresh_poses_of_the_same_machine() -> None:
    rng = np.random.default_rng(15)
    free = _free_names(rng)
    truth = draw_true_geometry(free, rng)
    fit = cal.fit_calibration(ROBOT, _data(rng, 60, truth), FULL)
    fresh = _data(rng, 80, truth)
    k = len(fit.names)
    calibrated = cal.held_out_coverage(ROBOT, fresh, fit.names, fit.values, fit.covariance[:k, :k])
    nominal = cal.held_out_coverage(ROBOT, fresh, (), np.zeros(0), np.zeros((0, 0)))
    low, high = calibrated.fraction_interval_95
    assert low <= 0.95 <= high
    assert nominal.fraction_inside_95 < 0.2
