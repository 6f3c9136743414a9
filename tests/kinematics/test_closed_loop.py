"""The closed-loop PDF against sampling and against simulated loop runs (Clopper-Pearson)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from kinematics.chain import build_chain, end_jacobian
from kinematics.closed_loop import (
    LoopNoise,
    acceptance_radius_m,
    closed_loop_covariance,
    coverage,
    mapping_moments,
    simulate,
)
from kinematics.fine_positioning import approach_joints, stage_axes_base, stage_for_target
from kinematics.model import make_robot
from kinematics.tracker_compare import tracker_standard_uncertainty_m

TARGET = np.array([-0.5, -0.2, 0.3])
ARM_SIGMA = math.radians(0.05)


@pytest.fixture(scope="module")
def setup() -> tuple:
    robot = make_robot("ur5")
    q = approach_joints(robot, np.radians([0, -90, 90, -90, -90, 0]), np.full(3, 0.0254), TARGET)
    s0 = stage_for_target(robot, q, TARGET)
    chain = build_chain(robot)
    jac = end_jacobian(chain, chain.data(), np.r_[q, s0])[:, :6]
    return robot, q, jac


def test_mapping_moments_match_sampling(setup: tuple) -> None:
    _, _, jac = setup
    cq = np.diag(np.radians([0.05, 0.1, 0.08, 0.05, 0.2, 0.1]) ** 2)
    mean, cov = mapping_moments(jac, cq)
    rng = np.random.default_rng(0)
    dq = rng.multivariate_normal(np.zeros(6), cq, 400_000)
    sample = np.cross(dq @ jac[3:].T, dq @ jac[:3].T)
    # Monte Carlo standard errors: sd / sqrt(M) for the mean, ~sqrt(2 / M) relative for
    # the variances; 5 of them.
    sd = sample.std(axis=0)
    np.testing.assert_allclose(mean, sample.mean(axis=0), atol=5 * sd.max() / math.sqrt(4e5))
    np.testing.assert_allclose(cov, np.cov(sample.T), atol=5 * math.sqrt(2 / 4e5) * sd.max() ** 2)


def test_equation_one_and_the_truncated_second_moment(setup: tuple) -> None:
    robot, q, _ = setup
    a = stage_axes_base(robot, q)
    noise = LoopNoise(
        tracker_u_m=20e-6, readings=10, stage_repeatability_m=3e-6, registration_u_m=5e-6
    )
    expected = (25e-12 + 4e-10 / 10) * np.eye(3) + 2 * 9e-12 * a @ a.T
    np.testing.assert_allclose(closed_loop_covariance(a, noise), expected, rtol=1e-12, atol=1e-24)
    # The conditioned form against sampling: y = f0 + n', keep f0 where |y| <= t.
    rng = np.random.default_rng(1)
    f0_cov = expected - 25e-12 * np.eye(3)
    f0 = rng.multivariate_normal(np.zeros(3), f0_cov, 1_000_000)
    y = f0 + rng.normal(0.0, math.sqrt(4e-10 / 10), f0.shape)
    t = 15e-6
    kept = f0[np.linalg.norm(y, axis=1) <= t]
    predicted = closed_loop_covariance(a, noise, accept_radius_m=t) - 25e-12 * np.eye(3)
    np.testing.assert_allclose(np.diag(predicted), kept.var(axis=0), rtol=0.02)


def test_the_noise_floor_decides_the_acceptance_radius() -> None:
    noise = LoopNoise(tracker_u_m=20e-6, readings=10, stage_repeatability_m=3e-6)
    floor = math.sqrt(stats.chi2.ppf(0.95, 3) * (4e-10 / 10 + 9e-12))
    assert acceptance_radius_m(25e-6, noise) == 25e-6
    assert acceptance_radius_m(5e-6, noise) == pytest.approx(floor)


@pytest.mark.parametrize(
    ("tolerance_um", "registration_um"), [(25.0, 0.0), (5.0, 0.0), (25.0, 5.0)]
)
def test_predicted_ellipsoid_holds_95_percent_of_simulated_runs(
    setup: tuple, tolerance_um: float, registration_um: float
) -> None:
    """With the arm's unknown joint errors on: 2000 runs, Clopper-Pearson holds 0.95."""
    robot, q, jac = setup
    u = float(tracker_standard_uncertainty_m(2.8))
    noise = LoopNoise(
        tracker_u_m=u,
        readings=10,
        stage_repeatability_m=3e-6,
        registration_u_m=registration_um * 1e-6,
    )
    cq = np.eye(6) * ARM_SIGMA**2
    _, mapping = mapping_moments(jac, cq)
    tol = tolerance_um * 1e-6
    cov = closed_loop_covariance(
        stage_axes_base(robot, q), noise, mapping, acceptance_radius_m(tol, noise)
    )
    sim = simulate(
        robot,
        q,
        TARGET,
        noise,
        runs=2000,
        rng=np.random.default_rng(7),
        cov_joints=cq,
        tolerance_m=tol,
    )
    assert sim.converged.mean() > 0.98
    # The arm's errors are millimetres before the loop: the loop removed them.
    assert np.abs(sim.final_m).max() < 100e-6
    check = coverage(sim.final_m[sim.converged], cov)
    assert check.passed, check
