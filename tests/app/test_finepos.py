"""Closed-loop fine positioning over the simulated backend and the simulated AT960."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.workflows.finepos import run_fine_positioning, wait_until_settled
from hardware.sim import SimulatedBackend
from hardware.tracker import DEFAULT_TRACKER2BASE, SimulatedTracker
from kinematics.chain import build_chain, end_pose
from kinematics.fine_positioning import approach_joints, stage_axes_base, stage_for_target
from kinematics.model import make_robot
from kinematics.registration import RigidTransform

TARGET_M = np.array([-0.6, -0.2, 0.3])
SEED_JOINTS = np.radians([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
MID = np.full(3, 0.0254)


def _setup(
    seed: int, arm_error_deg: float = 0.05, stage_start: np.ndarray = MID
) -> tuple[SimulatedBackend, SimulatedTracker, np.ndarray]:
    """A simulated machine already at the approach pose, and a tracker watching it.

    Starting at the approach pose keeps the test fast: only the stage's micrometre
    corrections move, each within one 8 ms tick of the simulation.
    """
    robot = make_robot()
    joints = approach_joints(robot, SEED_JOINTS, stage_start, TARGET_M)
    stage0 = stage_for_target(robot, joints, TARGET_M)
    backend = SimulatedBackend(
        seed=seed, initial_joints_rad=joints, initial_stage_m=stage0, stage_speed_m_s=0.1
    )
    rng = np.random.default_rng(seed)
    tracker = SimulatedTracker(
        robot,
        backend.true_pose,
        DEFAULT_TRACKER2BASE,
        realtime=False,
        seed=seed,
        joint_offset_rad=rng.normal(0.0, math.radians(arm_error_deg), 6),
    )
    return backend, tracker, joints


def _true_error_m(tracker: SimulatedTracker) -> float:
    truth_base = DEFAULT_TRACKER2BASE.apply(tracker.true_point_tracker_m())
    return float(np.linalg.norm(truth_base - TARGET_M))


def test_loop_reaches_its_tolerance_when_the_noise_allows() -> None:
    backend, tracker, joints = _setup(60)
    with backend:
        run = run_fine_positioning(
            backend,
            tracker,
            make_robot(),
            DEFAULT_TRACKER2BASE,
            TARGET_M,
            joints,
            tolerance_m=30e-6,
            readings=20,
        )
        true_error = _true_error_m(tracker)
    assert run.reason == "converged", run.message
    assert run.noise_floor_m < run.tolerance_m
    assert run.steps[0].error_norm_m > 200e-6  # the arm's joint errors: a real miss
    assert run.final_error_m <= 30e-6
    # The true end point: within the tolerance plus the measurement's own 95 % radius.
    assert true_error < run.tolerance_m + run.noise_floor_m
    # Every correction moved only the stage; the joints were held.
    held, _ = backend.true_pose()
    np.testing.assert_array_equal(held, joints)


def test_loop_stops_at_the_noise_floor_when_the_tolerance_is_too_tight() -> None:
    backend, tracker, joints = _setup(61)
    with backend:
        run = run_fine_positioning(
            backend,
            tracker,
            make_robot(),
            DEFAULT_TRACKER2BASE,
            TARGET_M,
            joints,
            tolerance_m=2e-6,
            readings=2,
        )
    assert run.reason == "noise-floor", run.message
    assert run.final_error_m <= run.noise_floor_m
    assert "cannot be confirmed" in run.message


def test_loop_stops_when_the_stage_runs_out_of_travel() -> None:
    # Aim with stage x at 50.6 mm of its 50.8 mm; a registration 1 mm off along stage x
    # makes the loop ask for more than the travel left.
    robot = make_robot()
    start = np.array([0.0506, 0.0254, 0.0254])
    backend, tracker, joints = _setup(62, arm_error_deg=0.0, stage_start=start)
    axis_x = stage_axes_base(robot, joints)[:, 0]
    wrong = RigidTransform(
        DEFAULT_TRACKER2BASE.rotation, DEFAULT_TRACKER2BASE.translation_m - 1e-3 * axis_x
    )
    with backend:
        run = run_fine_positioning(
            backend, tracker, robot, wrong, TARGET_M, joints, tolerance_m=30e-6, readings=5
        )
    assert run.reason == "travel", run.message
    assert "stage x" in run.message and "travel exhausted" in run.message


def test_loop_with_a_wrong_stage_mapping_does_not_claim_success() -> None:
    from kinematics.robots import StageConfig

    # The loop believes the stage is mounted turned 90 deg about the flange z axis (and
    # offset so that its first set-point is still mid-travel): its x and y corrections
    # go sideways, and e_next = (I - Rz(90)) e grows by sqrt(2) a step in x-y.
    turned = np.eye(4)
    turned[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    turned[:3, 3] = [0.0508, 0.0, 0.0]
    believed = make_robot("ur5", StageConfig(flange2stage=turned))
    backend, tracker, joints = _setup(63)
    with backend:
        run = run_fine_positioning(
            backend,
            tracker,
            believed,
            DEFAULT_TRACKER2BASE,
            TARGET_M,
            joints,
            tolerance_m=30e-6,
            readings=5,
        )
    assert run.reason in ("not-converging", "travel", "max-iterations"), run.message
    assert not run.converged


def test_a_target_out_of_reach_is_refused_before_moving() -> None:
    backend = SimulatedBackend(seed=64)
    tracker = SimulatedTracker(make_robot(), backend.true_pose, realtime=False)
    with backend:
        with pytest.raises(ValueError, match="out of the stage's reach"):
            run_fine_positioning(
                backend,
                tracker,
                make_robot(),
                DEFAULT_TRACKER2BASE,
                TARGET_M,
                SEED_JOINTS,
                tolerance_m=30e-6,
            )
        assert not backend.is_moving()


def test_simulated_tracker_noise_follows_the_mpe() -> None:
    robot = make_robot()
    chain = build_chain(robot)
    q = SEED_JOINTS
    s = MID
    truth_base = end_pose(chain, chain.new_data(), np.r_[q, s])[1]
    tracker = SimulatedTracker(robot, lambda: (q, s), realtime=False, seed=65)
    readings = tracker.measure(4000)
    truth = DEFAULT_TRACKER2BASE.inverse().apply(truth_base)
    distance = float(np.linalg.norm(truth))
    u = (15e-6 + 6e-6 * distance) / math.sqrt(3)
    # Four standard errors of a std estimate from 4000 readings.
    np.testing.assert_allclose(
        (readings.points_tracker_m - truth).std(axis=0), u, rtol=4 / math.sqrt(2 * 3999)
    )
    np.testing.assert_allclose(readings.distance_m, distance, rtol=1e-12)
    np.testing.assert_allclose(np.diff(readings.t_s), 0.1)  # 10 Hz


@pytest.mark.slow
def test_command_line_run_in_simulation(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    html = tmp_path / "conv.html"
    argv = [
        "finepos",
        "--target-mm=-600,-200,300",
        "--seed",
        "3",
        "--readings",
        "3",
        "--tolerance-um",
        "40",
        "--json",
        "--html",
        str(html),
    ]
    status = main(argv)
    said = capsys.readouterr()
    assert said.out.lstrip().startswith("{"), (status, said.out, said.err)
    doc = json.loads(said.out)
    assert status == (0 if doc["converged"] else 1)
    assert doc["reason"] in ("converged", "noise-floor")
    assert doc["steps"][0]["iteration"] == 0 and len(doc["steps"]) >= 2
    assert "Closed loop: " + doc["reason"] in html.read_text()


def test_command_line_refuses_bad_flags(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["finepos", "--target-mm", "1,2"]) == 2
    assert "--target-mm needs 3" in capsys.readouterr().err
    assert main(["finepos", "--target-mm=-600,-200,300", "--tolerance-um", "0"]) == 2
    assert "--tolerance-um must be in" in capsys.readouterr().err
    assert main(["finepos", "--target-mm=-600,-200,300", "--backend", "live"]) == 2
    assert "--allow-motion" in capsys.readouterr().err


def test_a_live_machine_is_settled_only_on_readings_taken_after_the_move() -> None:
    """A device read at its own rate (the stages every 50 ms) shows the same reading at
    several polls, and a small stage move starts within the 0.2 mm of "near": neither
    that reading polled again nor one from before the move may count as standing still."""
    from hardware.base import DeviceHealth, MachineState

    q = np.zeros(6)
    before, target = np.full(3, 0.025), np.full(3, 0.025) + 50e-6

    class Stages:
        """A live machine whose first polls return the reading from before the move."""

        name = "fake live"
        polls = 0
        repeated = 0.0

        def state(self) -> MachineState:
            # Polls 1-10: a reading from before the move; 11-20: one taken after it, before
            # the stage started, polled again; then new readings at the target.
            self.polls += 1
            if self.polls == 11:
                self.repeated = time.monotonic()
            old = self.polls <= 20
            taken = 0.0 if self.polls <= 10 else self.repeated if old else time.monotonic()
            return MachineState(
                q, before if old else target, taken, taken, (DeviceHealth("x", True, 0.0, ""),)
            )

    stages = Stages()
    wait_until_settled(stages, q, target, timeout_s=10.0)  # type: ignore[arg-type]
    assert stages.polls >= 20 + 4  # past the old reading, then 4 new ones (3 unchanged)


@pytest.mark.emulator
@pytest.mark.slow
def test_closed_loop_on_the_emulated_ur_and_zaber_chain() -> None:
    """The loop over the live backend, against the hardware emulators on loopback.

    The simulated tracker watches the reported pose plus fixed arm errors (the emulators
    have no error of their own); the loop must correct those errors with the stage.
    """
    pytest.importorskip("rtde_receive")
    from hardware.base import BackendError
    from hardware.tracker import backend_pose_source
    from tests.hardware.emulator_process import emulated_lab

    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    robot = make_robot()
    chain = build_chain(robot)
    target = end_pose(chain, chain.new_data(), np.r_[q0, MID])[1]
    with emulated_lab() as backend:
        rng = np.random.default_rng(66)
        tracker = SimulatedTracker(
            robot,
            backend_pose_source(backend),
            realtime=False,
            seed=66,
            joint_offset_rad=rng.normal(0.0, math.radians(0.05), 6),
        )
        try:
            run = run_fine_positioning(
                backend,
                tracker,
                robot,
                DEFAULT_TRACKER2BASE,
                target,
                q0,
                tolerance_m=30e-6,
                readings=20,
                settle_timeout_s=10.0,
            )
        except BackendError as exc:  # say which device, and why: the message does not
            devices = [(d.name, d.connected, d.message) for d in backend.state().devices]
            pytest.fail(f"{exc}; devices now: {devices}")
    assert run.reason == "converged", run.message
    assert run.steps[0].error_norm_m > 200e-6
    assert run.final_error_m <= 30e-6
