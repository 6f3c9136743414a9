"""Inverse kinematics against the forward model (pinocchio chain), known counts and errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinematics.chain import build_chain, end_pose, flange_pose
from kinematics.ik import (
    BRANCHES,
    POSITION_TOL_M,
    ROTATION_TOL_RAD,
    dh_frames,
    flange_for_end_point,
    flange_transform,
    is_ur_type,
    nearest_representative,
    solve,
    solve_batch,
)
from kinematics.model import AugmentedRobot
from kinematics.robots import DHTable, StageConfig, calibrated_dh, robot_dh


def perturbed_ur5(seed: int = 3) -> DHTable:
    """A UR5 with calibration-sized errors: 1 mm on lengths, 1 mrad on twists and zeros."""
    rng = np.random.default_rng(seed)
    return calibrated_dh(robot_dh("ur5"), *(rng.normal(0.0, 1e-3, 6) for _ in range(4)))


def away_from_singularities(dh: DHTable, q: np.ndarray) -> np.ndarray:
    """Return which joint vectors (N, 6) are at least 5 deg / 5 cm from a singularity.

    Within a few degrees of the wrist (sin q5 = 0), elbow (sin q3 = 0) or shoulder (wrist
    point on the d4 cylinder) singularity the solutions of a calibrated table merge in
    pairs; that is tested apart.
    """
    margin = np.sin(np.radians(5.0))
    p5 = dh_frames(dh, q)[:, 5, :3, 3]
    shoulder = np.hypot(p5[:, 0], p5[:, 1]) - abs(dh.d[3])
    return (
        (np.abs(np.sin(q[:, 4])) > margin) & (np.abs(np.sin(q[:, 2])) > margin) & (shoulder > 0.05)
    )


TABLES = {"ur5": robot_dh("ur5"), "ur5e": robot_dh("ur5e"), "perturbed ur5": perturbed_ur5()}


@pytest.mark.parametrize("name", list(TABLES))
def test_every_branch_reaches_the_pose(name: str) -> None:
    dh = TABLES[name]
    robot = AugmentedRobot(dh=dh)
    rng = np.random.default_rng(7)
    q = rng.uniform(-np.pi, np.pi, (300, 6))
    q = q[away_from_singularities(dh, q)][:100]
    poses = flange_transform(dh, q)
    sol = solve_batch(dh, poses)
    chain = build_chain(robot)
    data = chain.new_data()
    checked = 0
    for i in range(q.shape[0]):
        for b in np.flatnonzero(sol.in_limits[i]):
            # FK by the pinocchio chain, an implementation independent of ik's own.
            rot, pos = end_pose(chain, data, np.concatenate([sol.q[i, b], np.zeros(3)]))
            flange = data.oMf[chain.flange_frame]
            assert np.linalg.norm(flange.translation - poses[i, :3, 3]) < POSITION_TOL_M
            err = flange.rotation @ poses[i, :3, :3].T
            # The rotation angle from the rotation vector (arccos of the trace loses digits).
            assert Rotation.from_matrix(err).magnitude() < ROTATION_TOL_RAD
            checked += 1
        # The joints the pose came from are one of the solutions (mod 2 pi).
        diff = np.angle(np.exp(1j * (sol.q[i] - q[i])))
        assert np.nanmin(np.abs(diff).max(axis=-1)) < 1e-8
    assert checked > 4 * q.shape[0]


def test_exact_tables_are_solved_in_closed_form() -> None:
    assert is_ur_type(robot_dh("ur5")) and is_ur_type(robot_dh("ur5e"))
    assert not is_ur_type(perturbed_ur5())


def distinct(q: np.ndarray) -> int:
    """Return the number of distinct configurations (mod 2 pi) among rows of q (k, 6)."""
    kept: list[np.ndarray] = []
    for row in q:
        if not any(np.abs(np.angle(np.exp(1j * (row - k)))).max() < 1e-6 for k in kept):
            kept.append(row)
    return len(kept)


def test_known_solution_counts() -> None:
    dh = robot_dh("ur5")
    # A generic pose in the middle of the workspace: all eight branches, all distinct.
    generic = np.array([0.3, -1.2, 1.5, -0.8, 1.1, 0.4])
    sols = solve(dh, flange_transform(dh, generic))
    assert len(sols) == 8
    assert distinct(np.array([s.q_rad for s in sols])) == 8
    assert sorted(s.branch.index for s in sols) == list(range(8))
    # Arm stretched (q3 = 0): elbow up and down coincide, each branch with its elbow
    # partner (index ^ 1), so half as many distinct configurations as branches.
    stretched = np.array([0.3, -1.2, 0.0, -0.8, 1.1, 0.4])
    sols = solve(dh, flange_transform(dh, stretched))
    found = {s.branch.index: s.q_rad for s in sols}
    assert all(b ^ 1 in found for b in found)
    assert distinct(np.array(list(found.values()))) == len(found) // 2
    # Narrow joint limits drop the branches whose joints fall outside them.
    narrow = DHTable(
        name="ur5 narrow",
        d=dh.d,
        a=dh.a,
        alpha=dh.alpha,
        joint_limits_rad=np.array([[-1.0, 1.0]] + [[-np.pi, np.pi]] * 5),
    )
    sols = solve(narrow, flange_transform(narrow, generic))
    assert 1 <= len(sols) < 8
    assert all(-1.0 <= s.q_rad[0] <= 1.0 for s in sols)


def test_unreachable_pose_is_one_clear_error() -> None:
    dh = robot_dh("ur5")
    far = np.eye(4)
    far[:3, 3] = (2.0, 0.0, 0.3)
    with pytest.raises(ValueError, match=r"\(2000.0, 0.0, 300.0\) mm is unreachable.*out of reach"):
        solve(dh, far)
    # The wrist point inside the cylinder of radius d4 about the base axis.
    inside = np.eye(4)
    inside[:3, 3] = (0.0, 0.0, 0.4 + dh.d[5])
    inside[:3, :3] = np.diag([1.0, -1.0, -1.0])
    with pytest.raises(ValueError, match="unreachable"):
        solve(dh, inside)


def test_bad_poses_are_rejected_with_their_shape() -> None:
    dh = robot_dh("ur5")
    with pytest.raises(ValueError, match=r"shape \(N, 4, 4\)"):
        solve_batch(dh, np.eye(3))
    bent = np.eye(4)
    bent[0, 0] = 2.0
    with pytest.raises(ValueError, match="proper rotations"):
        solve_batch(dh, bent)
    nan = np.eye(4)
    nan[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        solve_batch(dh, nan)


def test_one_representative_per_branch_nearest_the_start() -> None:
    limits = np.tile([-2 * np.pi, 2 * np.pi], (6, 1))
    limits[2] = (-np.pi, np.pi)
    q = np.array([-0.5, 0.5, 1.0, 3.0, -3.0, 0.1])
    start = np.array([5.5, -5.5, 0.0, -2.0, 2.0, 0.0])
    rep = nearest_representative(q, start, limits)
    np.testing.assert_allclose(
        rep,
        [-0.5 + 2 * np.pi, 0.5 - 2 * np.pi, 1.0, 3.0 - 2 * np.pi, -3.0 + 2 * np.pi, 0.1],
        atol=1e-15,
    )
    # Only one turn fits inside +/- pi: the elbow keeps its angle whatever the start.
    assert nearest_representative(q, -start, limits)[2] == 1.0
    # No representative inside the limits: NaN, not a clamp.
    tight = limits.copy()
    tight[0] = (1.0, 2.0)
    # (-0.5 + 2 pi k never lands in [1, 2].)
    assert np.isnan(nearest_representative(q, start, tight)[0])
    # Through solve: the start decides which turn of q1 and q6 is returned.
    dh = robot_dh("ur5")
    generic = np.array([0.3, -1.2, 1.5, -0.8, 1.1, 0.4])
    pose = flange_transform(dh, generic)
    turn = -2 * np.pi * np.array([1, 0, 0, 0, 0, 1])
    near_zero = {s.branch.index: s.q_rad for s in solve(dh, pose)}
    turned = {s.branch.index: s.q_rad for s in solve(dh, pose, start=generic + turn)}
    assert near_zero.keys() == turned.keys()
    original = min(near_zero, key=lambda b: np.abs(near_zero[b] - generic).max())
    np.testing.assert_allclose(near_zero[original], generic, atol=1e-12)
    np.testing.assert_allclose(turned[original], generic + turn, atol=1e-12)


def test_branch_labels_are_distinct() -> None:
    labels = {b.label for b in BRANCHES}
    assert len(labels) == 8
    assert {b.short for b in BRANCHES} == {f"{s}-{e}-{w}" for s in "LR" for e in "UD" for w in "NF"}


def test_flange_pose_for_an_end_point_target() -> None:
    """The flange pose that puts the end point on a target, with a tilted mount."""
    mount = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    mount[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    mount[:3, 3] = (0.01, -0.02, 0.05)
    robot = AugmentedRobot(
        dh=robot_dh("ur5"),
        stage=StageConfig(flange2stage=mount, squareness_rad=[1e-3, -2e-3, 5e-4]),
    )
    chain = build_chain(robot)
    data = chain.new_data()
    rng = np.random.default_rng(5)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-3, 3, 6), rng.uniform(0, 0.0508, 3)])
        rot_e, p_e = end_pose(chain, data, x)
        want_rot, want_pos = flange_pose(robot, x[:6])
        got = flange_for_end_point(robot, p_e, rot_e, x[6:])
        np.testing.assert_allclose(got[:3, :3], want_rot, atol=1e-14)
        np.testing.assert_allclose(got[:3, 3], want_pos, atol=1e-14)
