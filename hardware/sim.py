"""A simulated augmented robot: UR5 joints and three X-LSM050A stages, no hardware.

The simulation holds a true pose that moves toward the commanded target at bounded speeds
and gives readings at ``rate_hz`` (from a background thread while it moves, drawn when
read at rest), with the errors a real machine shows:

- joints: Gaussian encoder noise of standard deviation ``joint_noise_sigma_rad`` on every
  sample, then quantisation to the 20-bit absolute encoder step 2*pi/2**20 rad (UR joints
  use 20-bit encoders; quantisation is always applied, noise can be set to 0);
- stages: a fixed, position-dependent accuracy error (an error map drawn once, standard
  deviation ``stage_accuracy_m``, linearly interpolated between 1 mm knots) plus a
  repeatability error drawn anew at the end of each move (standard deviation
  ``stage_repeatability_m``), the result quantised to the stage microstep.

Motion is always allowed: the simulation moves nothing real. Units are SI (rad, m, s).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.base import BackendError, DeviceHealth, MachineState, MotionNotAllowedError
from hardware.limits import (
    STAGE_TRAVEL_M,
    UR5_JOINT_LIMITS_RAD,
    as_limits,
    check_joints,
    check_stage,
)

# UR joints report 20-bit absolute encoder positions per revolution.
ENCODER_STEP_RAD = 2.0 * math.pi / 2**20
# X-LSM050A native microstep, 0.047625 um (Zaber X-LSM050A specifications).
MICROSTEP_M = 0.047625e-6
# Knot spacing of the simulated stage error map: a smooth map with millimetre-scale
# structure, like the periodic lead-screw and encoder errors of a real stage.
_ACCURACY_KNOT_SPACING_M = 1e-3


class SimulatedBackend:
    """Simulated UR5 + 3-axis Zaber stage implementing :class:`hardware.base.Backend`.

    Args:
        joint_limits_rad: Shape (6, 2), [lower, upper] per joint in rad; default +-2*pi.
        stage_travel_m: Shape (3, 2), [lower, upper] per stage axis in m; default
            [0, 0.0508] (X-LSM050A, 0 = home).
        joint_noise_sigma_rad: Standard deviation of the per-sample joint encoder noise, rad.
        stage_repeatability_m: Standard deviation of the per-move stage position error, m
            (default 2.5 um, the order of the X-LSM050A's stated repeatability).
        stage_accuracy_m: Standard deviation of the fixed position-dependent stage error, m
            (default 15 um, the order of the X-LSM050A's stated accuracy).
        rate_hz: Rate at which readings are produced, Hz (125 Hz as a UR CB3 streams).
        joint_speed_rad_s: Maximum joint speed of simulated moves, rad/s (UR5 joints allow
            up to 3.15 rad/s; 0.5 rad/s is a cautious lab speed).
        stage_speed_m_s: Maximum stage speed of simulated moves, m/s (X-LSM050A: at most
            0.104 m/s; 0.01 m/s is a modest default).
        seed: Seed of the random generator (or a ``np.random.Generator``), for repeatable
            runs.
        motion_allowed: Whether :meth:`move_to` is accepted. The simulation moves nothing
            real, so this defaults to True; False lets a GUI show its motion-disabled state.
        initial_joints_rad: Shape (6,), starting joint angles in rad; default all zero.
        initial_stage_m: Shape (3,), starting stage positions in m; default home (0).
    """

    def __init__(
        self,
        joint_limits_rad: ArrayLike | None = None,
        stage_travel_m: ArrayLike | None = None,
        *,
        joint_noise_sigma_rad: float = 1e-5,
        stage_repeatability_m: float = 2.5e-6,
        stage_accuracy_m: float = 15e-6,
        rate_hz: float = 125.0,
        joint_speed_rad_s: float = 0.5,
        stage_speed_m_s: float = 0.01,
        seed: int | np.random.Generator | None = None,
        motion_allowed: bool = True,
        initial_joints_rad: ArrayLike | None = None,
        initial_stage_m: ArrayLike | None = None,
    ) -> None:
        self.joint_limits_rad = as_limits(
            UR5_JOINT_LIMITS_RAD if joint_limits_rad is None else joint_limits_rad,
            6,
            "joint limits",
        )
        self.stage_travel_m = as_limits(
            STAGE_TRAVEL_M if stage_travel_m is None else stage_travel_m, 3, "stage travel"
        )
        for label, value, upper in (
            ("joint_noise_sigma_rad", joint_noise_sigma_rad, 0.1),
            ("stage_repeatability_m", stage_repeatability_m, 1e-3),
            ("stage_accuracy_m", stage_accuracy_m, 1e-3),
        ):
            # The upper bounds catch unit slips (mm or deg passed as m or rad).
            if not (math.isfinite(value) and 0.0 <= value <= upper):
                raise ValueError(f"{label} must be in [0, {upper}], got {value}")
        for label, value in (
            ("rate_hz", rate_hz),
            ("joint_speed_rad_s", joint_speed_rad_s),
            ("stage_speed_m_s", stage_speed_m_s),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{label} must be a positive finite number, got {value}")
        if not rate_hz <= 1000.0:
            raise ValueError(f"rate_hz must be in (0, 1000], got {rate_hz}")
        if not stage_speed_m_s <= 0.104:
            raise ValueError(
                f"stage_speed_m_s must be in (0, 0.104] (X-LSM050A maximum), got {stage_speed_m_s}"
            )
        if not joint_speed_rad_s <= 3.15:
            raise ValueError(
                f"joint_speed_rad_s must be in (0, 3.15] (UR5 maximum), got {joint_speed_rad_s}"
            )

        self.name = "simulated UR5 + 3x X-LSM050A"
        self.motion_allowed = motion_allowed
        self.joint_noise_sigma_rad = float(joint_noise_sigma_rad)
        self.stage_repeatability_m = float(stage_repeatability_m)
        self.stage_accuracy_m = float(stage_accuracy_m)
        self.rate_hz = float(rate_hz)
        self.joint_speed_rad_s = float(joint_speed_rad_s)
        self.stage_speed_m_s = float(stage_speed_m_s)
        self._rng = np.random.default_rng(seed)

        # One fixed error map per axis: values at knots spanning the travel.
        self._knots_m = [
            np.arange(lo, hi + _ACCURACY_KNOT_SPACING_M, _ACCURACY_KNOT_SPACING_M)
            for lo, hi in self.stage_travel_m
        ]
        self._knot_errors_m = [
            self._rng.normal(0.0, self.stage_accuracy_m, size=k.shape) for k in self._knots_m
        ]

        q0 = np.zeros(6) if initial_joints_rad is None else initial_joints_rad
        s0 = self.stage_travel_m[:, 0] if initial_stage_m is None else initial_stage_m
        self._lock = threading.Lock()
        # A reading at rest computes what the one before did, but for the noise: the stage
        # reading before rounding is kept for the true stage position and repeatability
        # draw it was made from (``_stage_reading``), and ``_step`` returns at once while
        # the targets it found reached are these very arrays (every command assigns new
        # ones).
        self._reached: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._stage_source: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._stage_before_rounding = np.zeros(3)
        self._joints_true = check_joints(q0, self.joint_limits_rad).copy()
        self._stage_true = check_stage(s0, self.stage_travel_m).copy()
        self._joints_target = self._joints_true.copy()
        self._stage_target = self._stage_true.copy()
        self._stage_repeat_m = self._draw_repeatability()
        self._state = self._sample(time.monotonic())
        # When the simulation last advanced: a move covers the time since then, from its
        # command on (a move commanded at rest never covers time from before it).
        self._last_step = time.monotonic()

        self._failure: str | None = None  # why the streaming thread ended, if it failed
        self._period_s = 1.0 / self.rate_hz
        self._closing = threading.Event()
        # Set by every command, and by close: the thread sleeps at rest until it is.
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="augur-sim", daemon=True)
        self._thread.start()

    # --- Backend interface ---------------------------------------------------------------

    def state(self) -> MachineState:
        """Return the latest reading (rad, m); never blocks on the simulation.

        While a move runs, the thread streams one reading a tick. At rest only the noise
        would change from tick to tick, so the thread sleeps and a reading is drawn here
        instead, when the last is a tick period old: the same readings to whoever reads
        them, without a thread waking ``rate_hz`` times a second for nobody (an idle
        simulation took 3.3 % of a core).
        """
        with self._lock:
            now = time.monotonic()
            if (
                self._failure is None
                and not self._closing.is_set()
                and not self._moving()
                and now - self._state_time_s() >= self._period_s
            ):
                self._state = self._sample(now)
            return self._state

    def move_to(self, joints_rad: ArrayLike, stage_m: ArrayLike) -> None:
        """Start a straight-line move in joint/stage space at the configured speeds.

        Args:
            joints_rad: Shape (6,), joint target in rad, inside ``joint_limits_rad``.
            stage_m: Shape (3,), stage target in m, inside ``stage_travel_m``.

        Raises:
            MotionNotAllowedError: Built with ``motion_allowed=False``.
            ValueError: A target is NaN or outside the limits; nothing moves then.
            BackendError: The simulation's thread has stopped (a fault of its own).
        """
        if not self.motion_allowed:
            raise MotionNotAllowedError(f"{self.name}: motion was not allowed")
        q = check_joints(joints_rad, self.joint_limits_rad)
        s = check_stage(stage_m, self.stage_travel_m)
        with self._lock:
            if self._failure is not None:
                raise BackendError(f"{self.name}: {self._failure}")
            if not self._moving():
                # At rest: the time since the last tick (long, after a stall of this
                # process) passed before the command and moves nothing.
                self._last_step = time.monotonic()
            self._joints_target = q.copy()
            self._stage_target = s.copy()
        self._wake.set()

    def stop(self) -> None:
        """Stop every axis where it is now."""
        with self._lock:
            self._joints_target = self._joints_true.copy()
            self._stage_target = self._stage_true.copy()

    def close(self) -> None:
        """Stop the streaming thread; safe to call more than once."""
        self._closing.set()
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    # --- simulation-only ------------------------------------------------------------------

    def set_pose(self, joints_rad: ArrayLike, stage_m: ArrayLike) -> None:
        """Put the simulated machine at a pose instantly (for the dashboard's sliders).

        Args:
            joints_rad: Shape (6,), joint angles in rad, inside ``joint_limits_rad``.
            stage_m: Shape (3,), stage positions in m, inside ``stage_travel_m``.

        Raises:
            ValueError: A value is NaN or outside the limits; the pose is left unchanged.
            BackendError: The simulation's thread has stopped (a fault of its own).
        """
        q = check_joints(joints_rad, self.joint_limits_rad)
        s = check_stage(stage_m, self.stage_travel_m)
        with self._lock:
            if self._failure is not None:
                raise BackendError(f"{self.name}: {self._failure}")
            self._joints_true = q.copy()
            self._joints_target = q.copy()
            if not np.array_equal(s, self._stage_true):
                self._stage_repeat_m = self._draw_repeatability()
            self._stage_true = s.copy()
            self._stage_target = s.copy()
            self._state = self._sample(time.monotonic())

    def true_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the error-free simulated (joints rad (6,), stage m (3,)) pose."""
        with self._lock:
            return self._joints_true.copy(), self._stage_true.copy()

    def is_moving(self) -> bool:
        """Return True while the simulated pose has not reached its target."""
        with self._lock:
            return self._moving()

    def _moving(self) -> bool:
        """Whether the pose has not reached its target (the caller holds the lock)."""
        return not (
            np.array_equal(self._joints_true, self._joints_target)
            and np.array_equal(self._stage_true, self._stage_target)
        )

    def stage_error_m(self, stage_m: ArrayLike) -> NDArray[np.float64]:
        """Return the fixed accuracy error (m) of the error map at stage positions (m).

        Args:
            stage_m: Shape (..., 3), stage positions in m.

        Returns:
            Shape (..., 3), the position-dependent part of the reported-minus-true error.
        """
        s = np.asarray(stage_m, dtype=np.float64)
        return np.stack(
            [np.interp(s[..., i], self._knots_m[i], self._knot_errors_m[i]) for i in range(3)],
            axis=-1,
        )

    def __enter__(self) -> SimulatedBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals ------------------------------------------------------------------------

    def _draw_repeatability(self) -> NDArray[np.float64]:
        return self._rng.normal(0.0, self.stage_repeatability_m, size=3)

    def _sample(self, now: float) -> MachineState:
        """Build one reading from the true pose; the caller holds the lock."""
        q = self._joints_true + self._rng.normal(0.0, self.joint_noise_sigma_rad, size=6)
        q = np.round(q / ENCODER_STEP_RAD) * ENCODER_STEP_RAD
        s = np.round(self._stage_reading() / MICROSTEP_M) * MICROSTEP_M
        health = (
            DeviceHealth("UR5 (simulated)", True, now, "simulated"),
            DeviceHealth("Zaber X-LSM050A x3 (simulated)", True, now, "simulated"),
        )
        return MachineState(q, s, now, now, health)

    def _stage_reading(self) -> NDArray[np.float64]:
        """The stage's reported position before rounding: true + error + repeatability."""
        if self._stage_source is None or (
            self._stage_source[0] is not self._stage_true
            or self._stage_source[1] is not self._stage_repeat_m
        ):
            self._stage_before_rounding = (
                self._stage_true + self.stage_error_m(self._stage_true) + self._stage_repeat_m
            )
            self._stage_source = (self._stage_true, self._stage_repeat_m)
        return self._stage_before_rounding

    def _step(self, dt: float) -> None:
        """Advance the true pose toward the target by one tick of ``dt`` s; holds the lock."""
        if self._reached is not None and (
            self._reached[0] is self._joints_target and self._reached[1] is self._stage_target
        ):
            return  # at rest: the branch below would copy the targets again, and draw nothing
        if dt <= 0.0:
            return  # no time has passed (a move commanded since the tick's clock reading)
        dq = self._joints_target - self._joints_true
        ds = self._stage_target - self._stage_true
        # Synchronised move (like moveJ): scale the whole step so that no axis exceeds its
        # speed, so every axis arrives together.
        needed = max(
            float(np.max(np.abs(dq))) / (self.joint_speed_rad_s * dt),
            float(np.max(np.abs(ds))) / (self.stage_speed_m_s * dt),
        )
        if needed <= 1.0:
            stage_moved = bool(np.any(ds != 0.0))
            self._joints_true = self._joints_target.copy()
            self._stage_true = self._stage_target.copy()
            if stage_moved:
                self._stage_repeat_m = self._draw_repeatability()
            self._reached = (self._joints_target, self._stage_target)
        else:
            self._joints_true = self._joints_true + dq / needed
            self._stage_true = self._stage_true + ds / needed

    def _run(self) -> None:
        try:
            self._stream()
        except Exception as exc:
            # Readings that stop must not look current: both devices are shown lost, with
            # why, and moves are refused (``move_to``). Raised again for the thread's hook.
            why = f"the simulation stopped: {type(exc).__name__}: {exc}"
            with self._lock:
                self._failure = why
                last = self._state
                self._state = MachineState(
                    None,
                    None,
                    last.joints_time_s,
                    last.stage_time_s,
                    tuple(DeviceHealth(d.name, False, d.last_update_s, why) for d in last.devices),
                )
            raise

    def _state_time_s(self) -> float:
        """When the latest reading was taken (the caller holds the lock)."""
        taken = self._state.joints_time_s
        return -math.inf if taken is None else taken

    def _stream(self) -> None:
        period = self._period_s
        next_tick = time.monotonic() + period
        while not self._closing.is_set():
            self._wake.clear()  # before the check: a command after it sets it again
            with self._lock:
                resting = not self._moving()
            if resting:
                # Nothing to advance: readings are drawn on demand (``state``) until a
                # command wakes the thread; its first tick comes a period after that.
                self._wake.wait()
                next_tick = time.monotonic() + period
                continue
            if self._closing.wait(max(0.0, next_tick - time.monotonic())):
                break
            with self._lock:
                # Read under the lock: a move commanded while this tick waited for it
                # sets ``_last_step`` later than a reading taken before.
                now = time.monotonic()
                self._step(now - self._last_step)
                self._state = self._sample(now)
                self._last_step = now
            # Fixed schedule, so the rate does not drift with the work per tick; after a
            # long stall, restart the schedule instead of bursting to catch up.
            next_tick += period
            if next_tick < now:
                next_tick = now + period
