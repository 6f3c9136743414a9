"""URArm through the real ur_rtde clients against the UR emulator (its own process).

Each test starts its own emulator on its own 127.0.0.x address (ur_rtde's ports are fixed).
"""

from __future__ import annotations

import math
import signal
import socket
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from hardware.base import BackendError, MotionNotAllowedError
from hardware.emulators.ur import calibration_from_deltas
from hardware.limits import UR5_JOINT_LIMITS_RAD
from hardware.ur import STALE_AFTER_S, JointReading, URArm, read_calibration
from tests.hardware.emulator_process import (
    UrEmulatorProcess,
    start_ur_emulator,
    unused_ur_host,
    wait_for,
)

# One worker for the module: its refusing arm is started once (tests/conftest.py).
pytestmark = [pytest.mark.emulator, pytest.mark.xdist_group("ur")]

# The emulator's starting pose, rad.
Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
# Joint values travel as float64 over RTDE, unchanged.
EXACT = 0.0


@pytest.fixture
def emulator() -> Iterator[UrEmulatorProcess]:
    process = start_ur_emulator()
    yield process
    process.kill()


@pytest.fixture(scope="module")
def refusing_arm() -> Iterator[tuple[UrEmulatorProcess, URArm]]:
    """One emulator and a motion-enabled arm on it, shared by tests where nothing moves."""
    process = start_ur_emulator()
    arm = _arm(process.host, allow_motion=True)
    try:
        assert arm.wait_connected(5.0), arm.health().message
        wait_for(arm.motion_ready, 5.0, "control script running")
        yield process, arm
    finally:
        arm.close()
        process.kill()


def _arm(host: str, allow_motion: bool, **kwargs: float) -> URArm:
    kwargs.setdefault("joint_speed_rad_s", 1.0)
    kwargs.setdefault("joint_acceleration_rad_s2", 8.0)
    return URArm(host, UR5_JOINT_LIMITS_RAD, allow_motion, **kwargs)


def _reading(arm: URArm) -> JointReading:
    reading = arm.reading()
    assert reading is not None, arm.health().message
    return reading


def _joints(arm: URArm) -> np.ndarray:
    reading = arm.reading()
    assert reading is not None, arm.health().message
    return reading.joints_rad


def test_reads_the_pose_and_follows_a_move(emulator: UrEmulatorProcess) -> None:
    arm = _arm(emulator.host, allow_motion=True)
    try:
        assert arm.wait_connected(5.0), arm.health().message
        np.testing.assert_allclose(_joints(arm), Q0, atol=EXACT)
        wait_for(arm.motion_ready, 5.0, "control script running")
        # The emulator's output reaches this process through a reader thread: its log
        # line may come a moment after the arm saw the script running.
        wait_for(
            lambda: emulator.events("script: ur_rtde control script running"),
            5.0,
            "the emulator's line on the control script",
        )
        assert arm.health().message.endswith("motion enabled")

        target = Q0 + np.array([0.3, -0.2, 0.1, 0.0, 0.25, -0.3])
        arm.move_to(target)
        seen = [_joints(arm)]
        wait_for(
            lambda: seen.append(_joints(arm)) or np.allclose(seen[-1], target, atol=1e-12),
            3.0,
            "arrival at the moveJ target",
        )
        # The readings followed the motion through intermediate poses along the line
        # (any reading strictly between the two ends: a loaded machine may poll a few
        # times only in the move's 0.3 s).
        middle = [q for q in seen if 1e-6 < abs(q[0] - Q0[0]) < 0.3 - 1e-6]
        assert middle, "no intermediate reading"
        progress = (middle[0] - Q0) / (target - Q0 + (target == Q0))
        np.testing.assert_allclose(progress[target != Q0], progress[0], rtol=1e-9)
        wait_for(lambda: emulator.events("rtde: movej"), 5.0, "the emulator's movej line")
        movej = emulator.events("rtde: movej")
        assert len(movej) == 1
        assert "v=1 a=8 async=True" in movej[0]
    finally:
        arm.close()


def test_stop_halts_a_move(emulator: UrEmulatorProcess) -> None:
    arm = _arm(emulator.host, allow_motion=True, joint_speed_rad_s=0.5)
    try:
        assert arm.wait_connected(5.0)
        wait_for(arm.motion_ready, 5.0, "control script running")
        arm.move_to(Q0 + 1.0)  # 2 s at 0.5 rad/s
        wait_for(lambda: abs(_joints(arm)[0] - Q0[0]) > 0.05, 2.0, "motion start")
        arm.stop()  # synchronous stopJ: returns once the controller reports standstill
        # Our reading lags the controller (two RTDE periods, more on a loaded machine): wait
        # for two successive samples that agree. An arm still moving never gives them.
        samples: list[JointReading] = []

        def standing() -> bool:
            reading = arm.reading()
            if reading is not None and (not samples or reading.time_s != samples[-1].time_s):
                samples.append(reading)
            return len(samples) > 1 and np.array_equal(*(r.joints_rad for r in samples[-2:]))

        wait_for(standing, 5.0, "two equal readings after the stop")
        halted = samples[-1].joints_rad
        time.sleep(0.2)
        np.testing.assert_array_equal(_joints(arm), halted)
        # Stopped well short of the target (0.05 rad in, 4 rad/s^2 deceleration).
        assert np.all(np.abs(halted - Q0) < 0.5)
        wait_for(lambda: emulator.events("rtde: stopj"), 5.0, "the emulator's stopj line")
    finally:
        arm.close()


def test_motion_refused_without_allow_motion_and_nothing_reaches_the_arm(
    emulator: UrEmulatorProcess,
) -> None:
    arm = _arm(emulator.host, allow_motion=False)
    try:
        assert arm.wait_connected(5.0)
        with pytest.raises(MotionNotAllowedError, match="not allowed"):
            arm.move_to(Q0 + 0.1)
        assert not arm.motion_ready()
        arm.stop()  # always works: the dashboard server's stop, no script needed
        wait_for(lambda: bool(emulator.events("dashboard: stop")), 2.0, "dashboard stop")
        np.testing.assert_allclose(_joints(arm), Q0, atol=EXACT)
        assert emulator.events("rtde: movej") == []
        assert emulator.events("script:") == []  # the control script was never uploaded
    finally:
        arm.close()


@pytest.mark.parametrize(
    ("target", "match"),
    [
        (Q0 + np.array([7.0, 0, 0, 0, 0, 0]), r"joint 1 target 7 rad .*\[-6\.28319, 6\.28319\]"),
        (np.array([0, 0, 0, 0, math.nan, 0]), r"joint 5 target is nan"),
        (np.zeros(5), r"shape \(6,\)"),
    ],
)
def test_out_of_range_targets_are_refused_before_sending(
    refusing_arm: tuple[UrEmulatorProcess, URArm], target: np.ndarray, match: str
) -> None:
    emulator, arm = refusing_arm
    assert arm.motion_ready()
    with pytest.raises(ValueError, match=match):
        arm.move_to(target)
    assert emulator.events("rtde: movej") == []


def test_narrow_lab_limits_are_enforced(emulator: UrEmulatorProcess) -> None:
    limits = np.array([[-0.5, 0.5], [-2, -1], [1, 2], [-2, -1], [-2, -1], [-0.5, 0.5]])
    arm = URArm(emulator.host, limits, True)
    try:
        assert arm.wait_connected(5.0)
        with pytest.raises(ValueError, match=r"joint 1 target 0\.6 rad .*\[-0\.5, 0\.5\] rad"):
            arm.move_to(Q0 + np.array([0.6, 0, 0, 0, 0, 0]))
    finally:
        arm.close()


@pytest.mark.slow
def test_connection_loss_is_shown_within_a_second_and_recovered(
    emulator: UrEmulatorProcess,
) -> None:
    arm = _arm(emulator.host, allow_motion=True)
    try:
        assert arm.wait_connected(5.0)
        wait_for(arm.motion_ready, 5.0, "control script running")
        emulator.kill()
        lost_after = wait_for(lambda: arm.reading() is None, 1.0, "loss shown")
        assert lost_after <= arm.stale_after_s + 0.1
        assert arm.stale_after_s == STALE_AFTER_S
        health = arm.health()
        assert not health.connected
        assert health.last_update_s is not None
        assert " s" in health.message  # the age of the last reading is shown
        with pytest.raises(BackendError):
            arm.move_to(Q0)

        emulator.start()
        wait_for(lambda: arm.reading() is not None, 8.0, "reconnection")
        assert arm.health().connected
        wait_for(arm.motion_ready, 8.0, "control script re-uploaded")
        arm.move_to(Q0 + 0.05)
        wait_for(lambda: np.allclose(_joints(arm), Q0 + 0.05, atol=1e-12), 3.0, "move")
    finally:
        arm.close()


def test_a_lab_set_silence_is_tolerated_and_then_shown(emulator: UrEmulatorProcess) -> None:
    """``stale_after_s`` moves the line between a pause of the controller and a lost arm.

    The emulator is frozen with SIGSTOP, as a controller that stops sending: 0.6 s (over
    the default 0.25 s) must leave the arm connected with fresh readings after; a freeze
    past the lab's 2 s must show the arm lost, not earlier.
    """
    assert emulator.proc is not None
    arm = _arm(emulator.host, allow_motion=False, stale_after_s=2.0)
    try:
        assert arm.stale_after_s == 2.0
        assert arm.wait_connected(5.0), arm.health().message
        emulator.proc.send_signal(signal.SIGSTOP)
        try:
            end = time.monotonic() + 0.6
            while time.monotonic() < end:
                assert arm.reading() is not None, arm.health().message
                time.sleep(0.01)
        finally:
            emulator.proc.send_signal(signal.SIGCONT)
        before = _reading(arm).time_s
        wait_for(lambda: _reading(arm).time_s > before, 5.0, "a new sample")
        assert arm.health().connected

        emulator.proc.send_signal(signal.SIGSTOP)
        try:
            lost_after = wait_for(lambda: arm.reading() is None, 8.0, "loss shown")
        finally:
            emulator.proc.send_signal(signal.SIGCONT)
        # The lab's 2 s, not the default 0.25 s (less a margin: the controller may have been
        # silent a little already when it was frozen).
        assert lost_after >= 1.5
    finally:
        arm.close()


def test_a_silence_shorter_than_three_samples_is_refused() -> None:
    with pytest.raises(ValueError, match=r"stale_after_s must be in \[0\.3, 5\] s .* got 0\.2"):
        URArm("127.0.0.1", UR5_JOINT_LIMITS_RAD, False, frequency_hz=10.0, stale_after_s=0.2)
    with pytest.raises(ValueError, match=r"got nan"):
        URArm("127.0.0.1", UR5_JOINT_LIMITS_RAD, False, stale_after_s=float("nan"))


def test_no_controller_at_the_address_is_a_clear_message() -> None:
    host = unused_ur_host()
    arm = _arm(host, allow_motion=True)
    try:
        wait_for(lambda: arm.health().message != "connecting; connecting", 2.0, "attempt")
        health = arm.health()
        assert not health.connected and arm.reading() is None
        assert f"nothing listens on {host}:30004 (connection refused)" in health.message
        with pytest.raises(BackendError):
            arm.move_to(Q0)
    finally:
        arm.close()
    with pytest.raises(BackendError, match=f"{host}:30001"):
        read_calibration(host, timeout_s=0.5)


@pytest.mark.parametrize("reply", [b"", b"HTTP/1.1 400 Bad Request\r\n\r\n"])
def test_a_port_30004_that_is_not_rtde_is_refused_without_hanging(reply: bytes) -> None:
    # ur_rtde's constructor would wait forever (holding the GIL) on such a port.
    host = unused_ur_host()
    server = socket.create_server((host, 30004))
    held: list[socket.socket] = []

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            held.append(conn)
            if reply:
                conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    arm = _arm(host, allow_motion=False)
    try:
        wait_for(lambda: arm.health().message != "connecting", 3.0, "attempt")
        assert "RTDE" in arm.health().message
        assert "not a UR" in arm.health().message or "not as a UR" in arm.health().message
        assert arm.reading() is None
    finally:
        arm.close()
        server.close()
        for conn in held:
            conn.close()


def test_calibration_is_read_from_the_primary_interface() -> None:
    deltas = {
        "--delta-theta": np.array([1e-4, -2e-4, 3e-4, -4e-4, 5e-4, -6e-4]),
        "--delta-a": np.array([0.0, 1e-4, -1e-4, 0.0, 0.0, 0.0]),
        # A calibrated UR5 can have d2/d3 of hundreds of metres: carried unchanged.
        "--delta-d": np.array([1e-4, 250.0, -250.0, 2e-4, -1e-4, 0.0]),
        "--delta-alpha": np.array([1e-5, 0.0, 0.0, -2e-5, 3e-5, 0.0]),
    }
    args = [s for k, v in deltas.items() for s in (k, ",".join(repr(float(x)) for x in v))]
    process = start_ur_emulator(args)
    try:
        cal = read_calibration(process.host)
    finally:
        process.kill()
    expected = calibration_from_deltas(*deltas.values())
    # float64 on the wire and repr() on the command line: exact round trip.
    for name in ("delta_theta", "a", "d", "alpha"):
        np.testing.assert_array_equal(getattr(cal, name), getattr(expected, name))
    assert cal.calibration_status == 1
