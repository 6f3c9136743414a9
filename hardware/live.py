"""The live backend: the UR5 (ur_rtde) and the Zaber stages (zaber_motion) as one machine.

Either device may be configured alone. Motion is refused with ``MotionNotAllowedError``
before anything is sent unless the operator allowed it when opening the backend, and every
target is validated for both devices before either moves, so a bad stage target never
leaves the arm moving on its own. ``stop`` always goes to both devices.
"""

from __future__ import annotations

import threading

from numpy.typing import ArrayLike

from hardware.base import BackendError, DeviceHealth, MachineState, MotionNotAllowedError
from hardware.config import LabConfig
from hardware.limits import check_joints, check_stage
from hardware.ur import URArm, read_calibration
from hardware.ur_calibration import UrCalibration
from hardware.zaber import ZaberStages


class LiveBackend:
    """UR5 + Zaber stages implementing :class:`hardware.base.Backend`.

    Also a :class:`hardware.base.Homeable` and a :class:`hardware.base.CalibrationSource`.

    Args:
        config: Lab configuration; ``ur_host`` and/or ``zaber`` must be set.
        allow_motion: Whether ``move_to``/``home_stages`` may command the devices.

    Raises:
        ValueError: Neither the arm nor the stages are configured.
    """

    def __init__(self, config: LabConfig, allow_motion: bool) -> None:
        if config.ur_host is None and config.zaber is None:
            raise ValueError(
                "no hardware configured: give --ur-host and/or --zaber, or set [ur] host / "
                f"[zaber] connection in the configuration ({config.source})"
            )
        self.config = config
        self.motion_allowed = allow_motion
        self.joint_limits_rad = config.joint_limits()
        self.stage_travel_m = config.stage_travel()
        self.arm = (
            URArm(
                config.ur_host,
                self.joint_limits_rad,
                allow_motion,
                frequency_hz=config.ur_frequency_hz,
                joint_speed_rad_s=config.joint_speed_rad_s,
                joint_acceleration_rad_s2=config.joint_acceleration_rad_s2,
                stale_after_s=config.ur_stale_after_s,
            )
            if config.ur_host is not None
            else None
        )
        self.stages = (
            ZaberStages(
                config.zaber,
                config.zaber_axes,
                config.microstep_m,
                self.stage_travel_m,
                allow_motion,
            )
            if config.zaber is not None
            else None
        )
        parts = [d.name for d in (self.arm, self.stages) if d is not None]
        self.name = "live: " + " + ".join(parts)

    def state(self) -> MachineState:
        """Return the latest fresh readings (rad, m); None for a device that is not live."""
        joints = self.arm.reading() if self.arm is not None else None
        stage = self.stages.reading() if self.stages is not None else None
        devices: list[DeviceHealth] = []
        if self.arm is not None:
            devices.append(self.arm.health())
        if self.stages is not None:
            devices.append(self.stages.health())
        return MachineState(
            joints_rad=None if joints is None else joints.joints_rad,
            stage_m=None if stage is None else stage.position_m.copy(),
            joints_time_s=None if joints is None else joints.time_s,
            stage_time_s=None if stage is None else stage.time_s,
            devices=tuple(devices),
        )

    def move_to(self, joints_rad: ArrayLike, stage_m: ArrayLike) -> None:
        """Start a bounded move of the arm (moveJ) and the stages (absolute moves).

        Both targets are validated first; a part for a device that is not configured is
        validated but not sent.

        Raises:
            MotionNotAllowedError: Motion was not allowed; nothing is sent to any device.
            ValueError: A target is NaN or outside the limits; nothing is sent.
            BackendError: A configured device is not ready or refused; both are stopped.
        """
        if not self.motion_allowed:
            raise MotionNotAllowedError(
                f"{self.name}: motion was not allowed when the backend was opened "
                "(start with motion enabled to move hardware)"
            )
        q = check_joints(joints_rad, self.joint_limits_rad)
        s = check_stage(stage_m, self.stage_travel_m)
        not_ready = []
        if self.arm is not None and not self.arm.motion_ready():
            not_ready.append(self.arm.health())
        if self.stages is not None:
            reading = self.stages.reading()
            if reading is None or not all(reading.homed):
                not_ready.append(self.stages.health())
        if not_ready:
            raise BackendError(
                "not moving: " + "; ".join(f"{h.name}: {h.message}" for h in not_ready)
            )
        try:
            if self.arm is not None:
                self.arm.move_to(q)
            if self.stages is not None:
                self.stages.move_to(s)
        except BackendError:
            self._stop_after_failure()
            raise

    def home_stages(self) -> None:
        """Home the three stages (explicit request; needs motion allowed)."""
        if not self.motion_allowed:
            raise MotionNotAllowedError(f"{self.name}: motion was not allowed; not homing")
        if self.stages is None:
            raise BackendError(f"{self.name}: no Zaber stages configured")
        self.stages.home()

    def stages_homed(self) -> bool | None:
        """Return whether every stage has its reference; None without a fresh reading."""
        reading = None if self.stages is None else self.stages.reading()
        return None if reading is None else all(reading.homed)

    def stop(self) -> None:
        """Send stop to the arm and the stages, both even if one fails.

        Raises:
            BackendError: A device could not be reached; the message names each one.
        """
        failures: list[str] = []

        def stop(device: URArm | ZaberStages) -> None:
            try:
                device.stop()
            except BackendError as exc:
                failures.append(str(exc))

        # Both at once: a slow answer from one device must not delay the other's stop.
        arm = None
        if self.arm is not None:
            arm = threading.Thread(target=stop, args=(self.arm,), name="augur-stop-arm")
            arm.start()
        if self.stages is not None:
            stop(self.stages)
        if arm is not None:
            arm.join()
        if failures:
            raise BackendError("stop not confirmed: " + "; ".join(sorted(failures)))

    def read_ur_calibration(self) -> UrCalibration:
        """Read the arm's calibrated DH parameters from its primary interface (port 30001).

        Raises:
            BackendError: No arm configured, or the controller did not send them.
        """
        if self.config.ur_host is None:
            raise BackendError(f"{self.name}: no UR arm configured")
        return read_calibration(self.config.ur_host)

    def close(self) -> None:
        """Close both devices' connections and threads."""
        for device in (self.arm, self.stages):
            if device is not None:
                device.close()

    def _stop_after_failure(self) -> None:
        try:
            self.stop()
        except BackendError:
            pass  # the caller is told about the original failure

    def __enter__(self) -> LiveBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
