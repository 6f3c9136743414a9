"""The simulated backend, tested directly through the Backend interface."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from hardware.base import Backend, BackendError, MachineState
from hardware.sim import ENCODER_STEP_RAD, MICROSTEP_M, SimulatedBackend
from tests.hardware.faults import stop_with_a_fault

Q_HOME = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])


def _distinct_readings(backend: SimulatedBackend, n: int, timeout_s: float) -> list[MachineState]:
    """Collect ``n`` readings with distinct timestamps (each a fresh noise draw)."""
    readings: list[MachineState] = []
    deadline = time.monotonic() + timeout_s
    while len(readings) < n and time.monotonic() < deadline:
        state = backend.state()
        if not readings or state.joints_time_s != readings[-1].joints_time_s:
            readings.append(state)
        time.sleep(0.0002)
    assert len(readings) == n, f"only {len(readings)} readings in {timeout_s} s"
    return readings


def test_is_a_backend_and_reports_both_devices_healthy() -> None:
    with SimulatedBackend(seed=0) as sim:
        assert isinstance(sim, Backend)
        assert sim.motion_allowed is True
        state = sim.state()
        assert state.healthy
        assert [d.connected for d in state.devices] == [True, True]


def test_joint_noise_matches_configured_sigma() -> None:
    sigma = 1e-4
    with SimulatedBackend(
        joint_noise_sigma_rad=sigma, rate_hz=1000.0, seed=1, initial_joints_rad=Q_HOME
    ) as sim:
        readings = _distinct_readings(sim, 400, timeout_s=10.0)
    errors = np.array([r.joints_rad for r in readings]) - Q_HOME
    n = errors.size
    # The sample standard deviation of n normal draws has relative standard error
    # 1/sqrt(2(n-1)) (~1.4 % for n = 2400); allow 5 standard errors. Quantisation adds
    # step^2/12 of variance, (6e-6)^2/12 against sigma^2 = 1e-8: negligible.
    rel_se = 1.0 / math.sqrt(2.0 * (n - 1))
    assert abs(errors.std(ddof=1) / sigma - 1.0) < 5.0 * rel_se
    # The mean of n draws has standard error sigma/sqrt(n).
    assert abs(errors.mean()) < 5.0 * sigma / math.sqrt(n)


def test_joint_readings_are_quantised_to_the_20_bit_encoder_step() -> None:
    q = np.array([0.123456789, -1.0, 2.5, -3.0, 0.7, 1e-3])
    with SimulatedBackend(joint_noise_sigma_rad=0.0, seed=2, initial_joints_rad=q) as sim:
        reading = sim.state().joints_rad
    assert reading is not None
    steps = reading / ENCODER_STEP_RAD
    # Multiples of the step up to float64 rounding of step * k (k < 2^21, ~1e-9 of a step).
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.all(np.abs(reading - q) <= ENCODER_STEP_RAD / 2 + 1e-15)
    assert not np.array_equal(reading, q)  # q was chosen off the encoder grid


def test_stage_repeatability_is_a_fresh_draw_per_move() -> None:
    sigma = 5e-6
    a, b = np.array([0.01, 0.02, 0.03]), np.array([0.02, 0.01, 0.04])
    with SimulatedBackend(stage_repeatability_m=sigma, stage_accuracy_m=0.0, seed=3) as sim:
        visits = []
        for _ in range(600):
            sim.set_pose(Q_HOME, b)
            sim.set_pose(Q_HOME, a)
            visits.append(sim.state().stage_m)
    errors = np.array(visits) - a
    n = errors.size
    # Same estimator bound as for the joints; the 0.048 um microstep rounding adds
    # (4.8e-8)^2/12 of variance against sigma^2 = 2.5e-11: negligible.
    assert abs(errors.std(ddof=1) / sigma - 1.0) < 5.0 / math.sqrt(2.0 * (n - 1))


def test_stage_accuracy_is_a_fixed_error_of_the_position() -> None:
    sigma = 15e-6
    with SimulatedBackend(stage_repeatability_m=0.0, stage_accuracy_m=sigma, seed=4) as sim:
        s = np.array([0.0123, 0.0311, 0.0007])
        sim.set_pose(Q_HOME, s)
        first = sim.state().stage_m
        sim.set_pose(Q_HOME, np.array([0.03, 0.03, 0.03]))
        sim.set_pose(Q_HOME, s)
        again = sim.state().stage_m
        assert first is not None and again is not None
        # Same position, same error (up to the microstep rounding of the reading).
        np.testing.assert_allclose(first, again, atol=MICROSTEP_M)
        np.testing.assert_allclose(first - s, sim.stage_error_m(s), atol=MICROSTEP_M)
        # Over the travel, the error map has the configured spread: its 51 x 3 knots are
        # N(0, sigma) draws; allow 5 standard errors of the sample standard deviation.
        grid = np.linspace(0.0, 0.05, 51)[:, None].repeat(3, axis=1)
        errors = sim.stage_error_m(grid)
        assert abs(errors.std() / sigma - 1.0) < 5.0 / math.sqrt(2.0 * (errors.size - 1))


@pytest.mark.parametrize(
    ("joints", "stage", "match"),
    [
        ([0, 0, 0, 0, 0, 7.0], [0, 0, 0], r"joint 6 target 7 rad .* outside .*-6\.28319, 6\.28319"),
        ([0, 0, math.nan, 0, 0, 0], [0, 0, 0], r"joint 3 target is nan"),
        ([0] * 6, [0, 0.06, 0], r"stage y target 0\.06 m \(60\.0000 mm\) .* \[0, 0\.0508\] m"),
        ([0] * 6, [-1e-3, 0, 0], r"stage x target -0\.001 m"),
        ([0] * 6, [0, 0, math.inf], r"stage z target is inf"),
        ([0] * 5, [0, 0, 0], r"shape \(6,\)"),
    ],
)
def test_bad_targets_are_refused_and_nothing_moves(joints, stage, match) -> None:
    with SimulatedBackend(seed=5, initial_joints_rad=Q_HOME) as sim:
        before = sim.true_pose()
        with pytest.raises(ValueError, match=match):
            sim.move_to(np.array(joints, dtype=float), np.array(stage, dtype=float))
        with pytest.raises(ValueError, match=match):
            sim.set_pose(np.array(joints, dtype=float), np.array(stage, dtype=float))
        time.sleep(0.02)
        after = sim.true_pose()
        assert not sim.is_moving()
        np.testing.assert_array_equal(before[0], after[0])
        np.testing.assert_array_equal(before[1], after[1])


def test_narrower_limits_are_enforced() -> None:
    limits = np.array([[-1.0, 1.0]] * 6)
    with SimulatedBackend(joint_limits_rad=limits, seed=6) as sim:
        with pytest.raises(ValueError, match=r"joint 1 target 1\.5 rad .* \[-1, 1\] rad"):
            sim.move_to(np.array([1.5, 0, 0, 0, 0, 0]), np.zeros(3))


def test_moves_at_bounded_speed_and_arrives() -> None:
    speed = 1.0
    target_q = Q_HOME + 0.2
    target_s = np.array([0.002, 0.0, 0.001])
    with SimulatedBackend(
        joint_noise_sigma_rad=0.0,
        stage_repeatability_m=0.0,
        stage_accuracy_m=0.0,
        joint_speed_rad_s=speed,
        stage_speed_m_s=0.01,
        seed=7,
        initial_joints_rad=Q_HOME,
    ) as sim:
        start = time.monotonic()
        sim.move_to(target_q, target_s)
        while sim.is_moving():
            q, _ = sim.true_pose()
            elapsed = time.monotonic() - start
            # No joint may run ahead of the speed limit (one tick of slack at 125 Hz).
            assert np.max(np.abs(q - Q_HOME)) <= speed * (elapsed + 2 / 125) + 1e-12
            assert elapsed < 2.0, "move did not finish"
            time.sleep(0.005)
        # 0.2 rad at 1 rad/s and 2 mm at 10 mm/s: both take at least 0.2 s.
        assert time.monotonic() - start >= 0.2 - 1e-3
        q, s = sim.true_pose()
        np.testing.assert_array_equal(q, target_q)
        np.testing.assert_array_equal(s, target_s)


def test_a_move_commanded_at_rest_covers_no_time_from_before_it() -> None:
    """At one reading a second, a move commanded 0.6 s after a reading: the next reading
    advances it by the time since the command, not since the reading before it (which,
    after a stall of the process, let a move run ahead of its speed limit)."""
    speed = 0.1
    with SimulatedBackend(
        joint_noise_sigma_rad=0.0,
        joint_speed_rad_s=speed,
        seed=7,
        initial_joints_rad=Q_HOME,
        rate_hz=1.0,
    ) as sim:
        first = sim.state().joints_time_s
        while sim.state().joints_time_s == first:
            time.sleep(0.01)
        time.sleep(0.6)
        commanded = time.monotonic()
        sim.move_to(Q_HOME + 0.2, sim.true_pose()[1])
        moved = 0.0
        while moved == 0.0:
            time.sleep(0.01)
            moved = float(np.max(np.abs(sim.true_pose()[0] - Q_HOME)))
        elapsed = time.monotonic() - commanded
        # Covering the whole second since the last reading would move 0.1 rad.
        assert moved <= speed * elapsed + 1e-12, (moved, elapsed)


def test_at_rest_readings_are_drawn_when_read_and_a_move_streams_again() -> None:
    """At rest nothing draws readings nobody reads (an idle dashboard's simulation woke
    125 times a second for it); read, they are fresh draws at most one a tick period."""
    rate = 200.0
    with SimulatedBackend(seed=11, initial_joints_rad=Q_HOME, rate_hz=rate) as sim:
        draws = []
        sample = sim._sample
        sim._sample = lambda now: draws.append(now) or sample(now)  # type: ignore[method-assign]
        time.sleep(0.3)
        assert draws == []  # 60 ticks' time, nobody reading
        readings = _distinct_readings(sim, 20, timeout_s=10.0)
        times = np.array([r.joints_time_s for r in readings])
        assert np.diff(times).min() >= 1.0 / rate
        assert len({tuple(r.joints_rad) for r in readings}) > 1  # fresh noise
        # A move streams one reading a tick without anybody reading, until it arrives
        # (0.25 rad at 0.5 rad/s: 0.5 s, 100 ticks; a stall of the thread merges some).
        del draws[:]
        sim.move_to(Q_HOME + 0.25, sim.true_pose()[1])
        deadline = time.monotonic() + 30.0
        while sim.is_moving() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not sim.is_moving() and len(draws) >= 10


def test_a_tick_with_no_time_since_the_move_command_moves_nothing_and_the_stream_goes_on() -> None:
    """A move commanded while a tick waited for the lock leaves it no time to cover: that
    tick divided by zero, which ended the simulation's thread, and with it every reading
    and move (found under a profiler, where a test's move then never finished)."""
    with SimulatedBackend(seed=9, initial_joints_rad=Q_HOME, rate_hz=1000.0) as sim:
        sim.move_to(Q_HOME + 0.1, np.array([0.01, 0.02, 0.03]))
        with sim._lock:
            before = sim._joints_true.copy(), sim._stage_true.copy()
            sim._step(0.0)  # what the tick ran once the command had released the lock
            np.testing.assert_array_equal(sim._joints_true, before[0])
            np.testing.assert_array_equal(sim._stage_true, before[1])
        # The stream goes on, and so does the move.
        _distinct_readings(sim, 5, timeout_s=10.0)
        deadline = time.monotonic() + 30.0
        while sim.is_moving() and time.monotonic() < deadline:
            time.sleep(0.01)
        np.testing.assert_array_equal(sim.true_pose()[0], Q_HOME + 0.1)


def test_a_simulation_whose_thread_fails_shows_both_devices_lost_and_refuses_moves(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Readings that stop must not look current (as a live device's would be shown lost)."""
    with SimulatedBackend(seed=10, initial_joints_rad=Q_HOME) as sim:
        assert sim.state().healthy
        stop_with_a_fault(sim, monkeypatch)
        state = sim.state()
        assert not state.healthy and state.joints_rad is None and state.stage_m is None
        for device in state.devices:
            assert not device.connected
            assert (
                device.message
                == "the simulation stopped: ZeroDivisionError: float division by zero"
            )
        with pytest.raises(BackendError, match="the simulation stopped: ZeroDivisionError"):
            sim.move_to(Q_HOME, np.zeros(3))
        with pytest.raises(BackendError, match="the simulation stopped"):
            sim.set_pose(Q_HOME, np.zeros(3))


def test_stop_halts_where_the_machine_is() -> None:
    with SimulatedBackend(joint_speed_rad_s=0.5, seed=8, initial_joints_rad=Q_HOME) as sim:
        sim.move_to(Q_HOME + 1.0, np.array([0.04, 0.04, 0.04]))
        time.sleep(0.1)
        sim.stop()
        assert not sim.is_moving()
        halted = sim.true_pose()
        time.sleep(0.1)
        after = sim.true_pose()
        np.testing.assert_array_equal(halted[0], after[0])
        assert np.all(np.abs(after[0] - Q_HOME) < 0.5)  # stopped well short of +1 rad


def test_close_is_idempotent_and_state_still_answers() -> None:
    sim = SimulatedBackend(seed=9)
    sim.close()
    sim.close()
    assert sim.state().joints_rad is not None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"joint_noise_sigma_rad": -1.0}, "joint_noise_sigma_rad must be in"),
        ({"stage_accuracy_m": 15.0}, r"stage_accuracy_m must be in \[0, 0\.001\]"),
        ({"rate_hz": 0.0}, "rate_hz must be a positive"),
        ({"stage_speed_m_s": 0.5}, r"0\.104"),
        ({"joint_limits_rad": np.zeros((6, 3))}, r"shape \(6, 2\)"),
        ({"stage_travel_m": [[0, 1], [0, 1], [1, 0]]}, "row 2 must have lower < upper"),
    ],
)
def test_bad_construction_arguments_are_refused(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        SimulatedBackend(**kwargs)


def test_motion_can_be_disabled_for_gui_testing() -> None:
    from hardware.base import MotionNotAllowedError

    with SimulatedBackend(seed=np.random.default_rng(10), motion_allowed=False) as sim:
        assert sim.motion_allowed is False
        with pytest.raises(MotionNotAllowedError):
            sim.move_to(np.zeros(6), np.zeros(3))
        sim.stop()  # always works
        sim.set_pose(Q_HOME, np.zeros(3))  # direct pose control stays available
