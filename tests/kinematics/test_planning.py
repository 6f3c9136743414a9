"""The planner against independent references: the pinocchio chain, random configurations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.formats.robot_geometry import load_collision_model, load_stage_geometry
from kinematics.chain import build_chain, end_jacobian, end_pose
from kinematics.collision import CollisionChecker
from kinematics.ik import flange_for_end_point, solve_batch
from kinematics.model import AugmentedRobot, make_robot
from kinematics.planning import (
    K95_3D,
    PlanSpec,
    covariances,
    end_point_jacobians,
    evaluate,
    grid_points,
    make_objective,
    objective_values,
    search,
    singularity_distances_deg,
    vertical_rotation,
)
from kinematics.robots import StageConfig, robot_dh

SIGMA = np.diag(np.r_[np.radians([0.1] * 6) ** 2, [15e-6**2] * 3])
TARGET = np.array([-0.5, -0.2, 0.3])


@pytest.fixture(scope="module")
def checker() -> CollisionChecker:
    return CollisionChecker(load_collision_model(make_robot("ur5"), load_stage_geometry()))


def test_batched_jacobians_match_pinocchio() -> None:
    mount = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    mount[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    mount[:3, 3] = (0.01, -0.02, 0.05)
    robot = AugmentedRobot(
        dh=robot_dh("ur5e"), stage=StageConfig(flange2stage=mount, squareness_rad=[1e-3, 0, 2e-3])
    )
    chain = build_chain(robot)
    rng = np.random.default_rng(4)
    x = np.c_[rng.uniform(-3, 3, (20, 6)), rng.uniform(0, 0.05, (20, 3))]
    # Both the serial (few) and the parallel (many) kernel.
    for xs in (x, np.repeat(x, 300, axis=0)):
        p, jac = end_point_jacobians(robot, xs)
        for i in range(0, xs.shape[0], 300):
            _, p_ref = end_pose(chain, chain.data(), xs[i])
            np.testing.assert_allclose(p[i], p_ref, atol=1e-14)
            np.testing.assert_allclose(
                jac[i], end_jacobian(chain, chain.data(), xs[i])[:3], atol=1e-14
            )


def test_objectives_have_their_closed_forms() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(3, 3)) * 1e-4
    cov = a @ a.T
    vals = np.linalg.eigvalsh(cov)
    assert objective_values(make_objective("trace"), cov) == pytest.approx(np.sqrt(vals.sum()))
    assert objective_values(make_objective("max-axis"), cov) == pytest.approx(
        K95_3D * np.sqrt(vals[-1])
    )
    assert objective_values(make_objective("volume"), cov) == pytest.approx(
        4 / 3 * np.pi * np.prod(K95_3D * np.sqrt(vals))
    )
    d = np.array([1.0, 2.0, -2.0])
    assert objective_values(make_objective("direction", d), cov) == pytest.approx(
        np.sqrt(d @ cov @ d) / 3.0
    )
    # KL divergence: zero for the target itself, and against scipy's entropy of a sample.
    target = make_objective("target", [1e-4, 2e-4, 3e-4])
    assert objective_values(target, np.diag([1e-8, 4e-8, 9e-8])) == pytest.approx(0.0, abs=1e-12)
    s = np.diag([1e-8, 4e-8, 9e-8])
    kl = 0.5 * (
        np.trace(np.linalg.solve(s, cov)) - 3 + np.log(np.linalg.det(s) / np.linalg.det(cov))
    )
    assert objective_values(target, cov) == pytest.approx(kl)
    assert objective_values(target, np.zeros((3, 3))) == np.inf


def test_bad_objectives_are_one_clear_error() -> None:
    with pytest.raises(ValueError, match="unknown; valid: trace"):
        make_objective("smallest")
    with pytest.raises(ValueError, match="no direction"):
        make_objective("direction", [0, 0, 0])
    with pytest.raises(ValueError, match="must all be > 0"):
        make_objective("target", [1e-6, 0, 1e-6])


def _random_reaching(spec: PlanSpec, checker: CollisionChecker, n: int, seed: int) -> np.ndarray:
    """Return n random feasible configurations (9,) that reach spec's target."""
    rng = np.random.default_rng(seed)
    found: list[np.ndarray] = []
    travel = spec.robot.stage.travel_m
    while len(found) < n:
        s = rng.uniform(travel[:, 0], travel[:, 1], (200, 3))
        poses = flange_for_end_point(spec.robot, spec.target_m, spec.base2stage_rot, s)
        sol = solve_batch(spec.robot.dh, poses)
        for i, b in zip(*np.nonzero(sol.in_limits), strict=True):
            x = np.concatenate([sol.q[i, b], s[i]])
            if checker.clear(x):
                found.append(x)
    return np.array(found[:n])


def test_best_trace_beats_1000_random_feasible_configurations(checker: CollisionChecker) -> None:
    spec = PlanSpec(
        robot=make_robot("ur5"),
        target_m=TARGET,
        base2stage_rot=vertical_rotation(0.3),
        free_yaw=False,
        cov_x=SIGMA,
        objective=make_objective("trace"),
    )
    out = search(spec, checker)
    best = out.candidates[0]
    assert best.feasible
    rand = _random_reaching(spec, checker, 1000, seed=3)
    # Their trace by the pinocchio chain, independent of the batched kernel.
    chain = build_chain(spec.robot)
    traces = [
        np.sqrt(
            np.trace(
                end_jacobian(chain, chain.data(), x)[:3]
                @ SIGMA
                @ end_jacobian(chain, chain.data(), x)[:3].T
            )
        )
        for x in rand
    ]
    # Every random one reaches the target exactly.
    for x in rand[:20]:
        np.testing.assert_allclose(end_pose(chain, chain.data(), x)[1], TARGET, atol=1e-9)
    assert best.objective <= min(traces) * (1 + 1e-9)
    # The best reaches the target too, inside the limits.
    np.testing.assert_allclose(end_pose(chain, chain.data(), best.x)[1], TARGET, atol=1e-9)
    # The worst feasible grid configuration is no better than the best.
    assert out.worst is not None and out.worst.objective >= best.objective


def test_candidates_are_one_per_branch_and_feasible_ones_clear(checker: CollisionChecker) -> None:
    spec = PlanSpec(
        robot=make_robot("ur5"),
        target_m=TARGET,
        base2stage_rot=vertical_rotation(0.0),
        free_yaw=True,
        cov_x=SIGMA,
        objective=make_objective("max-axis"),
        yaw_grid=8,
    )
    out = search(spec, checker)
    branches = [c.branch.index for c in out.candidates]
    assert len(branches) == len(set(branches)) >= 4
    for c in out.candidates:
        assert c.feasible == checker.clear(c.x)
        assert spec.robot.stage.travel_m[:, 0].min() <= c.x[6:].min()
        assert c.x[6:].max() <= spec.robot.stage.travel_m[:, 1].max()
    feasible = [c.objective for c in out.candidates if c.feasible]
    assert feasible == sorted(feasible)


def test_singularity_distances() -> None:
    robot = make_robot("ur5")
    q = np.radians([30.0, -40.0, 0.5, -50.0, -0.8, 10.0])
    dist = singularity_distances_deg(robot, q)
    assert dist[0] == pytest.approx(0.8) and dist[1] == pytest.approx(0.5)
    q_flip = np.radians([30.0, -40.0, 179.5, -50.0, 181.0, 10.0])
    assert singularity_distances_deg(robot, q_flip)[:2] == pytest.approx([1.0, 0.5])


def test_a_near_singular_configuration_is_flagged_and_beaten(checker: CollisionChecker) -> None:
    """A target reached with the elbow 0.5 deg from stretched: flagged, and the best is better.

    With every joint equally uncertain the position spread barely depends on the elbow
    angle at a given point (every branch that reaches it has nearly the same lever arms):
    the near-singular pose is 1.4 % worse than the best here, which is 16 deg from the
    elbow singularity. The known answer is the flag and the ordering, with a margin of
    1 %, four orders of magnitude above the search's tolerance.
    """
    robot = make_robot("ur5")
    chain = build_chain(robot)
    x_sing = np.r_[np.radians([30.0, -20.0, 0.5, -70.0, -90.0, 0.0]), 0.0254, 0.0254, 0.0254]
    rot, target = end_pose(chain, chain.data(), x_sing)
    assert checker.clear(x_sing)
    spec = PlanSpec(
        robot=robot,
        target_m=target,
        base2stage_rot=vertical_rotation(0.0),
        free_yaw=True,
        cov_x=SIGMA,
        objective=make_objective("trace"),
        start_q=x_sing[:6],
        yaw_grid=8,
    )
    out = search(spec, checker)
    best = out.candidates[0]
    _, jac = end_point_jacobians(robot, x_sing[None])
    singular_value = objective_values(spec.objective, covariances(jac, SIGMA))[0]
    assert singularity_distances_deg(robot, x_sing[:6])[1] < 1.0
    assert not best.near_singular
    assert singular_value > 1.01 * best.objective


def _budget_spec(extra: str, sigma: float) -> tuple[PlanSpec, PlanSpec]:
    """Return the trace problem at TARGET without and with one uncertain budget input."""
    from kinematics.inputs import make_inputs
    from kinematics.model import INPUT_NAMES
    from kinematics.planning import budget_terms

    std = np.r_[np.sqrt(np.diag(SIGMA)), sigma]
    inputs = make_inputs(np.zeros(10), std, names=(*INPUT_NAMES, extra))
    plain = PlanSpec(
        robot=make_robot("ur5"),
        target_m=TARGET,
        base2stage_rot=vertical_rotation(0.0),
        free_yaw=False,
        cov_x=SIGMA,
        objective=make_objective("trace"),
    )
    return plain, dataclasses.replace(plain, budget=budget_terms(inputs))


def test_a_budget_input_adds_its_own_first_order_term() -> None:
    """d1 moves the end point along base z: + sigma^2 on C_zz at every pose, nothing else.
    mount_rx turns the stage about flange x through the stage origin: + sigma^2 v v^T with
    v = (R_f e_x) x (R_s U s), R_f and R_s from pinocchio's chain."""
    plain, with_d1 = _budget_spec("d1", 1e-4)
    points = grid_points(plain)
    base, d1 = evaluate(plain, points), evaluate(with_d1, points)
    ok = np.isfinite(base.objective)
    assert ok.sum() > 100
    expected = base.cov_m2[ok] + np.diag([0.0, 0.0, 1e-8])
    np.testing.assert_allclose(d1.cov_m2[ok], expected, rtol=0, atol=1e-18)

    sigma = np.radians(0.5)
    _, with_rx = _budget_spec("mount_rx", sigma)
    rx = evaluate(with_rx, points)
    robot, chain = plain.robot, build_chain(plain.robot)
    np.testing.assert_array_equal(rx.x, base.x)
    for row, b in np.argwhere(ok)[::37]:
        x = base.x[row, b]
        rot_s, _ = end_pose(chain, chain.data(), x)
        rot_f = rot_s @ robot.stage.flange2stage[:3, :3].T
        v = np.cross(rot_f[:, 0], rot_s @ robot.stage.axes_stage() @ x[6:])
        expected = base.cov_m2[row, b] + sigma**2 * np.outer(v, v)
        np.testing.assert_allclose(rx.cov_m2[row, b], expected, rtol=0, atol=1e-18)


def test_a_mount_rotation_budget_changes_the_best_stage_point() -> None:
    """A rotation about the stage's x axis has no lever on stage x: with a large mount_rx
    the best configuration moves to sy = sz = 0, where mount_rx adds nothing."""
    plain, with_rx = _budget_spec("mount_rx", np.radians(1.0))
    best_plain = search(plain).candidates[0]
    best_rx = search(with_rx).candidates[0]
    assert np.any(np.abs(best_plain.x[7:]) > 1e-3)
    np.testing.assert_allclose(best_rx.x[7:], 0.0, atol=1e-9)
    # At its pick the budget costs nothing; the budget-blind pick costs more under it.
    assert best_rx.objective == pytest.approx(
        float(evaluate(plain, best_rx.point[None]).objective[0, best_rx.branch.index]), rel=1e-9
    )
    blind = evaluate(with_rx, best_plain.point[None]).objective[0, best_plain.branch.index]
    assert blind > 1.1 * best_rx.objective
