"""Calibration workflow: planned poses feasible and routed without collision, the pose list
run on the simulated machine, bad routes refused before anything moves."""

from __future__ import annotations

import numpy as np
import pytest

from app.workflows import calibrate as wf
from hardware.base import MotionNotAllowedError
from hardware.sim import ENCODER_STEP_RAD, MICROSTEP_M, SimulatedBackend
from hardware.tracker import DEFAULT_TRACKER2BASE, SimulatedTracker, backend_pose_source
from kinematics import calibration as cal
from kinematics.model import check_inputs, make_robot
from kinematics.parameters import apply_deviations

ROBOT = make_robot("ur5")
# One worker for the module: its pose plan (3-4 s of CPU) is made once (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("calibrate_workflow")


@pytest.fixture(scope="module")
def checker():  # type: ignore[no-untyped-def]
    return wf.collision_checker(ROBOT, 0.0)


@pytest.fixture(scope="module")
def plan() -> wf.PosePlan:
    return wf.plan_poses(ROBOT, 12, np.random.default_rng(2), pool=300)


def test_planned_poses_are_feasible_and_every_leg_is_clear(plan, checker) -> None:  # type: ignore[no-untyped-def]
    assert sum(name.startswith("C") for name in plan.ids) == 12
    assert plan.blocked_legs == ()
    for x in plan.poses:
        check_inputs(ROBOT, x)
        assert checker.clear(x)
    for a, b in zip(plan.poses[:-1], plan.poses[1:], strict=True):
        assert wf.segment_collision(checker, a, b) is None


def test_planned_poses_identify_better_than_random_ones(plan) -> None:  # type: ignore[no-untyped-def]
    chosen, random = plan.identifiability, plan.baseline
    assert chosen.free == random.free
    assert chosen.observability_index > random.observability_index
    assert chosen.condition_number < random.condition_number


def test_a_pose_in_collision_or_a_colliding_leg_is_refused(plan, checker) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    candidates = wf.random_poses(ROBOT, 200, rng)
    bad = next(x for x in candidates if not checker.clear(x))
    poses = np.vstack([plan.poses[:2], bad])
    with pytest.raises(ValueError, match="pose C3 is in collision"):
        wf.check_route(ROBOT, checker, plan.poses[0], poses, ("C1", "C2", "C3"))
    # Two clear poses whose straight move passes through a collision.
    clear = [x for x in candidates if checker.clear(x)]
    a, b = next(
        (a, b) for a in clear for b in clear if wf.segment_collision(checker, a, b) is not None
    )
    with pytest.raises(ValueError, match="straight joint move from A to B collides"):
        wf.check_route(ROBOT, checker, a, np.vstack([a, b]), ("A", "B"))


@pytest.mark.slow
def test_the_pose_list_runs_on_the_simulation_and_gives_pairs_that_fit(plan) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(3)
    free = ("theta2", "theta3", "a2", "a3", "mount_x", "mount_y")
    truth = {n: float(rng.normal(0, 5e-4)) for n in free}
    backend = SimulatedBackend(
        seed=1,
        joint_speed_rad_s=3.15,
        stage_speed_m_s=0.104,
        stage_accuracy_m=0.0,
        stage_repeatability_m=0.0,
        joint_noise_sigma_rad=0.0,
    )
    try:
        backend.set_pose(plan.poses[0, :6], plan.poses[0, 6:])
        tracker = SimulatedTracker(
            apply_deviations(ROBOT, truth),
            backend_pose_source(backend),
            DEFAULT_TRACKER2BASE,
            realtime=False,
            seed=4,
        )
        poses, ids = plan.poses[:5], plan.ids[:5]
        seen: list[str] = []
        run = wf.collect(
            backend, poses, ids, tracker=tracker, readings=4, on_pose=lambda i, n, k: seen.append(k)
        )
    finally:
        backend.close()
    assert seen == list(ids)
    # Noise-free readings here: the machine stands where it was sent, read to half an
    # encoder count (20 bit) and half a microstep.
    np.testing.assert_allclose(run.reached[:, :6], poses[:, :6], rtol=0, atol=ENCODER_STEP_RAD / 2)
    np.testing.assert_allclose(run.reached[:, 6:], poses[:, 6:], rtol=0, atol=MICROSTEP_M / 2)
    assert run.points_tracker_m is not None
    expected = DEFAULT_TRACKER2BASE.inverse().apply(
        cal.params.end_position(ROBOT, cal.model_vectors(poses, free, list(truth.values())))
    )
    # Mean of 4 readings with u ~ 18 um each: 9 um per coordinate; 6 of them.
    assert np.abs(run.points_tracker_m - expected).max() < 6 * 9e-6


def test_a_failed_move_stops_the_machine(plan) -> None:  # type: ignore[no-untyped-def]
    backend = SimulatedBackend(seed=1, motion_allowed=False)
    stops: list[bool] = []
    original = backend.stop
    backend.stop = lambda: (stops.append(True), original())[1]  # type: ignore[method-assign]
    try:
        with pytest.raises(MotionNotAllowedError):
            wf.collect(backend, plan.poses[:2], plan.ids[:2])
    finally:
        backend.close()
    assert stops


def test_join_names_the_poses_the_export_lacks() -> None:
    reached = np.zeros((3, 9))
    points, poses, ids = wf.join_export(
        ("A", "B", "C"), reached, ("C", "A", "B"), np.arange(9.0).reshape(3, 3)
    )
    np.testing.assert_array_equal(points[0], [3.0, 4.0, 5.0])
    with pytest.raises(ValueError, match="no point for 1 pose"):
        wf.join_export(("A", "B", "D"), reached, ("C", "A", "B"), np.zeros((3, 3)))


@pytest.mark.slow
@pytest.mark.emulator
def test_the_pose_list_runs_on_the_emulated_ur_and_zaber_chain(checker) -> None:  # type: ignore[no-untyped-def]
    """collect over the live backend, against the hardware emulators on loopback."""
    pytest.importorskip("rtde_receive")
    from tests.hardware.emulator_process import emulated_lab

    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    poses = np.array(
        [
            np.r_[q0 + [0.05, 0.0, 0.0, 0.0, 0.0, 0.0], 0.002, 0.004, 0.006],
            np.r_[q0 + [0.0, -0.05, 0.05, 0.0, 0.05, 0.1], 0.006, 0.002, 0.004],
        ]
    )
    with emulated_lab() as backend:
        state = backend.state()
        start = np.r_[state.joints_rad, state.stage_m]
        wf.check_route(ROBOT, checker, start, poses, ("A", "B"))
        run = wf.collect(backend, poses, ("A", "B"))
    assert run.points_tracker_m is None  # live: the tracker's export comes separately
    # The readings at each stop: the emulated arm reaches its target to its encoder
    # resolution, the stages to a microstep (loose bounds, 1e-4 rad and 1 um).
    np.testing.assert_allclose(run.reached[:, :6], poses[:, :6], rtol=0, atol=1e-4)
    np.testing.assert_allclose(run.reached[:, 6:], poses[:, 6:], rtol=0, atol=1e-6)
