"""The UR5 arm through ur_rtde (RTDE receive/control) and its primary interface.

The only module that imports ``rtde_receive``/``rtde_control``. A poll thread reads the
joints through ``RTDEReceiveInterface`` with a small recipe, watches ``isConnected()`` and
the controller timestamp, and rebuilds the connection with backoff when it is lost. A
reading is returned only while it is fresh: ur_rtde keeps returning the last values after
a connection loss, so age is checked again on every :meth:`URArm.reading`. The age that
counts is the time the poll thread spent looking without seeing a new controller timestamp,
not the wall time since the last sample: a pause of this whole process (CPU starvation on a
loaded machine, the GIL held by a C extension for half a second) holds back the poll thread
as much as the caller, while the controller streams on.

ur_rtde's constructors block while holding the GIL; against an unreachable host that would
freeze every Python thread (the dashboard included) for the OS connect timeout. So each
port is first probed with a plain Python socket and a short timeout (for RTDE, a full
protocol-version handshake: ur_rtde also waits forever on a port that accepts but stays
silent), and ur_rtde is only asked to connect to a controller that answers.

Motion (``moveJ`` with bounded speed and acceleration, ``stopJ``) goes through
``RTDEControlInterface``, which uploads ur_rtde's control script; it is created only when
motion was allowed. Without it, :meth:`URArm.stop` uses the dashboard server's ``stop``.
"""

from __future__ import annotations

import ctypes
import socket
import struct
import threading
import time
from dataclasses import dataclass

import numpy as np
import rtde_control
import rtde_receive
from numpy.typing import ArrayLike, NDArray

from hardware.base import (
    BackendError,
    DeviceHealth,
    MotionNotAllowedError,
    poll_with_backoff,
    wait_for_reading,
)
from hardware.limits import RTDE_STALE_AFTER_MAX_S, as_limits, check_joints
from hardware.ur_calibration import (
    DASHBOARD_PORT,
    PRIMARY_PORT,
    RTDE_PORT,
    SCRIPT_PORT,
    CalibrationParseError,
    UrCalibration,
    find_calibration,
)
from hardware.ur_calibration import split_messages as split_primary_messages

# The receive recipe: only what augur needs (ur_rtde's default asks for ~55 variables).
RECIPE = ["timestamp", "actual_q", "actual_qd", "robot_mode", "safety_mode", "runtime_state"]
# A reading older than this is stale: 30 RTDE periods at 125 Hz, so a lost connection
# shows within a quarter of a second even when isConnected() has not noticed yet.
STALE_AFTER_S = 0.25
# A gap between two looks of the poll thread longer than this (or two poll periods) was a
# pause of this process, not silence of the controller: it counts as this long. On 2 busy
# cores the test suite saw such pauses of 0.2-0.8 s.
_LOOK_GAP_S = 0.05
# A poll thread that has not looked for this long (blocked, not paused with the whole
# process) no longer vouches for its last sample: the time since then counts in full.
_OVERDUE_S = 1.0
_PROBE_TIMEOUT_S = 0.5
_CONTROL_RETRY_S = 5.0
# stopJ deceleration: firm but not a hard stop (UR5 joints allow up to ~40 rad/s^2).
STOP_DECELERATION_RAD_S2 = 4.0
# ur_rtde's own bounds for moveJ (rtde_control_interface.h, ur-rtde 1.6.5).
_UR_JOINT_SPEED_MAX = 3.14
_UR_JOINT_ACC_MAX = 40.0
_ROBOT_MODES = {
    -1: "no controller",
    0: "disconnected",
    1: "confirm safety",
    2: "booting",
    3: "power off",
    4: "power on",
    5: "idle",
    6: "backdrive",
    7: "running",
}
_SAFETY_MODES = {
    1: "normal",
    2: "reduced",
    3: "protective stop",
    4: "recovery",
    5: "safeguard stop",
    6: "system emergency stop",
    7: "robot emergency stop",
    8: "violation",
    9: "fault",
}


def probe(host: str, port: int, timeout_s: float = _PROBE_TIMEOUT_S) -> str | None:
    """Return None if ``host:port`` accepts a TCP connection, else the reason in words."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except socket.gaierror as exc:
        return f"unknown host {host!r} ({exc.strerror})"
    except ConnectionRefusedError:
        return f"nothing listens on {host}:{port} (connection refused)"
    except TimeoutError:
        return f"{host}:{port} did not answer within {timeout_s:g} s (unreachable?)"
    except OSError as exc:
        return f"cannot reach {host}:{port}: {exc.strerror or exc}"


def probe_rtde(host: str, timeout_s: float = _PROBE_TIMEOUT_S) -> str | None:
    """Return None if ``host`` answers an RTDE protocol-version request, else why not.

    ur_rtde's constructor waits forever, holding the GIL, on a port that accepts but does
    not speak RTDE; this handshake in Python (with a timeout) keeps such a host from
    freezing the process.
    """
    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout_s) as conn:
            # RTDE_REQUEST_PROTOCOL_VERSION ('V'): uint16 size, uint8 type, uint16 version 2.
            conn.sendall(struct.pack(">HBH", 5, ord("V"), 2))
            header = b""
            while len(header) < 4:
                chunk = conn.recv(4 - len(header))
                if not chunk:
                    return f"{host}:{RTDE_PORT} closed the connection during the RTDE handshake"
                header += chunk
    except socket.gaierror as exc:
        return f"unknown host {host!r} ({exc.strerror})"
    except ConnectionRefusedError:
        return f"nothing listens on {host}:{RTDE_PORT} (connection refused)"
    except TimeoutError:
        return (
            f"{host}:{RTDE_PORT} did not answer the RTDE handshake within "
            f"{timeout_s:g} s (unreachable, or not a UR controller)"
        )
    except OSError as exc:
        return f"cannot reach {host}:{RTDE_PORT}: {exc.strerror or exc}"
    size, kind, accepted = struct.unpack(">HBB", header)
    if kind != ord("V") or size != 4:
        return f"{host}:{RTDE_PORT} answered, but not as a UR RTDE server"
    if not accepted:
        return f"{host}:{RTDE_PORT} refused RTDE protocol version 2 (controller too old?)"
    return None


def probe_dashboard(host: str, timeout_s: float = _PROBE_TIMEOUT_S) -> str | None:
    """Return None if ``host:29999`` greets as UR's dashboard server, else why not."""
    try:
        with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as conn:
            greeting = conn.makefile("rb").readline().decode(errors="replace")
    except TimeoutError:
        return f"{host}:{DASHBOARD_PORT} sent no dashboard greeting within {timeout_s:g} s"
    except OSError as exc:
        return probe(host, DASHBOARD_PORT, timeout_s) or f"{host}:{DASHBOARD_PORT}: {exc}"
    if "Universal Robots Dashboard Server" not in greeting:
        return f"{host}:{DASHBOARD_PORT} is not UR's dashboard server (greeting {greeting!r})"
    return None


def dashboard_command(host: str, command: str, timeout_s: float = 1.0) -> str:
    """Send one command to the dashboard server (29999) and return its one-line reply.

    Raises:
        BackendError: The server cannot be reached or does not answer in time.
    """
    try:
        with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as conn:
            reader = conn.makefile("rb")
            reader.readline()  # greeting: "Connected: Universal Robots Dashboard Server"
            conn.sendall(command.encode() + b"\n")
            reply = reader.readline().decode(errors="replace").strip()
    except OSError as exc:
        raise BackendError(
            f"UR dashboard {host}:{DASHBOARD_PORT}: {command!r} failed: {exc}"
        ) from exc
    if not reply:
        raise BackendError(f"UR dashboard {host}:{DASHBOARD_PORT}: no reply to {command!r}")
    return reply


def read_calibration(host: str, port: int = PRIMARY_PORT, timeout_s: float = 2.0) -> UrCalibration:
    """Read the controller's calibrated DH parameters from the primary interface.

    Raises:
        BackendError: Unreachable, no KinematicsInfo within ``timeout_s``, or garbled data.
    """
    deadline = time.monotonic() + timeout_s
    buffer = b""
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as conn:
            while time.monotonic() < deadline:
                conn.settimeout(max(0.01, deadline - time.monotonic()))
                chunk = conn.recv(65536)
                if not chunk:
                    raise BackendError(
                        f"UR primary interface {host}:{port} closed the "
                        "connection before sending the calibration"
                    )
                messages, buffer = split_primary_messages(buffer + chunk)
                for kind, body in messages:
                    cal = find_calibration(kind, body)
                    if cal is not None:
                        return cal
    except TimeoutError:
        pass  # reported below with the deadline
    except CalibrationParseError as exc:
        raise BackendError(f"UR primary interface {host}:{port}: {exc}") from exc
    except OSError as exc:
        raise BackendError(f"UR primary interface {host}:{port}: {exc}") from exc
    raise BackendError(
        f"UR primary interface {host}:{port}: no KinematicsInfo within {timeout_s:g} s"
    )


@dataclass(frozen=True)
class JointReading:
    """One fresh RTDE sample of the arm.

    Attributes:
        joints_rad: Shape (6,), actual joint angles, rad.
        time_s: ``time.monotonic()`` when the sample was taken from ur_rtde.
    """

    joints_rad: NDArray[np.float64]
    time_s: float


def _release(interface: object) -> None:
    """Disconnect a ur_rtde interface, then keep it for the life of the process.

    ur_rtde 1.6.5's destructors call ``disconnect()`` again, which ends with a fixed 0.5 s
    sleep (``rtde_receive_interface.cpp``, ``rtde_control_interface.cpp``), and pybind11
    runs a destructor with the GIL held: every thread of the process (the dashboard's STOP
    included) stood still for 0.5 s per interface, 1 s at each close or reconnection. The
    explicit ``disconnect()`` releases the GIL; after it the object holds no connection or
    thread, only a few kB, so it is never destroyed (one extra reference, never dropped:
    also not at interpreter exit, which would pay the sleeps there).
    """
    try:
        interface.disconnect()  # type: ignore[attr-defined]
    except RuntimeError:
        pass  # connection already gone; nothing left to release
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(interface))


class URArm:
    """The UR5's joints, polled through RTDE; bounded moveJ when motion is allowed.

    Args:
        host: Controller host name or IP.
        joint_limits_rad: Shape (6, 2), allowed [lower, upper] per joint, rad.
        allow_motion: Whether :meth:`move_to` may command anything (and whether ur_rtde's
            control script is uploaded at all).
        frequency_hz: RTDE receive rate, Hz.
        joint_speed_rad_s: moveJ joint speed, rad/s.
        joint_acceleration_rad_s2: moveJ joint acceleration, rad/s^2.
        stale_after_s: How long the controller may send nothing new before the arm shows
            as lost, s; None for ``STALE_AFTER_S`` (or three samples at a slow rate).
    """

    def __init__(
        self,
        host: str,
        joint_limits_rad: ArrayLike,
        allow_motion: bool,
        *,
        frequency_hz: float = 125.0,
        joint_speed_rad_s: float = 0.3,
        joint_acceleration_rad_s2: float = 1.0,
        stale_after_s: float | None = None,
    ) -> None:
        if not 0.0 < joint_speed_rad_s <= _UR_JOINT_SPEED_MAX:
            raise ValueError(
                f"joint_speed_rad_s must be in (0, {_UR_JOINT_SPEED_MAX}], got {joint_speed_rad_s}"
            )
        if not 0.0 < joint_acceleration_rad_s2 <= _UR_JOINT_ACC_MAX:
            raise ValueError(
                f"joint_acceleration_rad_s2 must be in (0, {_UR_JOINT_ACC_MAX}], "
                f"got {joint_acceleration_rad_s2}"
            )
        if not 1.0 <= frequency_hz <= 500.0:
            raise ValueError(f"frequency_hz must be in [1, 500], got {frequency_hz}")
        self.host = host
        self.joint_limits_rad = as_limits(joint_limits_rad, 6, "joint limits")
        self.allow_motion = allow_motion
        self.frequency_hz = float(frequency_hz)
        # Three missed samples at a slow rate, else STALE_AFTER_S, unless the lab set it.
        self.stale_after_s = max(STALE_AFTER_S, 3.0 / self.frequency_hz)
        if stale_after_s is not None:
            lowest = 3.0 / self.frequency_hz
            if not lowest <= stale_after_s <= RTDE_STALE_AFTER_MAX_S:
                raise ValueError(
                    f"stale_after_s must be in [{lowest:g}, {RTDE_STALE_AFTER_MAX_S:g}] s (three "
                    f"samples at {self.frequency_hz:g} Hz at least), got {stale_after_s}"
                )
            self.stale_after_s = float(stale_after_s)
        self.joint_speed_rad_s = float(joint_speed_rad_s)
        self.joint_acceleration_rad_s2 = float(joint_acceleration_rad_s2)
        self.name = f"UR5 (RTDE {host})"
        self._lock = threading.Lock()
        self._control_lock = threading.Lock()
        self._receiver: rtde_receive.RTDEReceiveInterface | None = None
        self._control: rtde_control.RTDEControlInterface | None = None
        self._q: NDArray[np.float64] | None = None
        self._q_time: float | None = None
        # The poll thread's last look at the stream, and how long it has looked since the
        # last new timestamp without seeing one (see _silence_s).
        self._looked = 0.0
        self._silent_s = 0.0
        self._connected = False
        self._message = "connecting"
        self._motion_message = "motion not allowed" if not allow_motion else "connecting"
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="augur-ur", daemon=True)
        self._thread.start()

    # --- public ---------------------------------------------------------------------------

    def reading(self) -> JointReading | None:
        """Return the latest sample if it is fresh, else None (never a stale value)."""
        with self._lock:
            if not self._connected or self._q is None or self._q_time is None:
                return None
            if self._silence_s(time.monotonic()) > self.stale_after_s:
                return None
            return JointReading(self._q.copy(), self._q_time)

    def health(self) -> DeviceHealth:
        """Return whether the arm streams fresh data now, when it last did, and why not."""
        with self._lock:
            now = time.monotonic()
            last = self._q_time
            age = None if last is None else now - last
            silence = self._silence_s(now)
            connected = self._connected and age is not None and silence <= self.stale_after_s
            if connected:
                message = self._message
            elif self._connected and age is not None:
                message = f"no new RTDE data for {silence:.1f} s"
            else:
                message = self._message
                if age is not None:
                    message = f"{message} (last reading {age:.1f} s ago)"
            if self.allow_motion:
                message = f"{message}; {self._motion_message}"
            return DeviceHealth(self.name, connected, last, message)

    def wait_connected(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` for a fresh reading; return whether one arrived."""
        return wait_for_reading(self.reading, timeout_s)

    def motion_ready(self) -> bool:
        """Return True when a moveJ could be sent now (control script running)."""
        with self._control_lock:
            return self._control is not None and self._control.isProgramRunning()

    def move_to(self, joints_rad: ArrayLike) -> None:
        """Start an asynchronous moveJ to ``joints_rad`` (rad) at the configured speed.

        Raises:
            MotionNotAllowedError: Motion was not allowed; nothing is sent.
            ValueError: NaN or outside the joint limits; nothing is sent.
            BackendError: Not connected, control script not running, or moveJ refused.
        """
        if not self.allow_motion:
            raise MotionNotAllowedError(f"{self.name}: motion was not allowed")
        q = check_joints(joints_rad, self.joint_limits_rad)
        if self.reading() is None:
            raise BackendError(f"{self.name}: no fresh joint reading; not moving")
        with self._control_lock:
            control = self._control
            if control is None or not control.isProgramRunning():
                raise BackendError(
                    f"{self.name}: control script not running ({self._motion_message}); not moving"
                )
            try:
                accepted = control.moveJ(
                    q.tolist(), self.joint_speed_rad_s, self.joint_acceleration_rad_s2, True
                )
            except RuntimeError as exc:
                raise BackendError(f"{self.name}: moveJ failed: {exc}") from exc
        if not accepted:
            raise BackendError(
                f"{self.name}: controller did not accept moveJ to {np.round(q, 6).tolist()} rad"
            )

    def stop(self) -> None:
        """Stop the arm: ``stopJ`` through ur_rtde, else the dashboard server's ``stop``.

        Raises:
            BackendError: Neither way reached the controller.
        """
        with self._control_lock:
            control = self._control
            if control is not None:
                try:
                    control.stopJ(STOP_DECELERATION_RAD_S2, False)
                    return
                except RuntimeError:
                    pass  # fall back to the dashboard, which needs no script
        reply = dashboard_command(self.host, "stop")
        if not reply.lower().startswith("stopped"):
            raise BackendError(f"{self.name}: dashboard stop answered {reply!r}")

    def close(self) -> None:
        """Stop polling; stop ur_rtde's script if it was uploaded; disconnect."""
        self._closing.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._drop("closed", stop_script=True)

    # --- internals ------------------------------------------------------------------------

    def _set(self, connected: bool, message: str) -> None:
        with self._lock:
            self._connected, self._message = connected, message

    def _silence_s(self, now: float) -> float:
        """Return how long the controller has sent nothing new, as the poll thread saw it.

        Called with ``_lock`` held. The poll thread adds up the time it looked without a new
        timestamp (a pause between two looks counts as at most ``_LOOK_GAP_S``), so neither
        a pause of the process nor a caller that runs before the poll thread after one
        makes a streaming controller look lost; a poll thread that stopped looking does
        once it is ``_OVERDUE_S`` late.
        """
        overdue = now - self._looked
        return self._silent_s + (overdue if overdue > _OVERDUE_S else 0.0)

    def _drop(self, message: str, stop_script: bool = False) -> None:
        """Forget both ur_rtde objects (disconnecting them if they still can)."""
        # Not connected from now on: the disconnects below take half a second.
        self._set(False, message)
        receiver, self._receiver = self._receiver, None
        # ur_rtde's disconnect() sleeps 0.5 s (without holding the GIL): run the receiver's
        # beside the control interface's instead of one after the other.
        closer = None
        if receiver is not None:
            closer = threading.Thread(target=_release, args=(receiver,), daemon=True)
            closer.start()
        del receiver  # the thread's reference is the last; _release keeps the object
        with self._control_lock:
            control, self._control = self._control, None
            if control is not None:
                try:
                    if stop_script and control.isConnected():
                        control.stopScript()
                except RuntimeError:
                    pass  # connection already gone; nothing to stop
                _release(control)
                del control
        if closer is not None:
            closer.join()

    def _connect(self) -> None:
        """Connect RTDE receive (and control when allowed); raises BackendError."""
        reason = probe_rtde(self.host)
        if reason is not None:
            raise BackendError(f"RTDE: {reason}")
        try:
            self._receiver = rtde_receive.RTDEReceiveInterface(self.host, self.frequency_hz, RECIPE)
        except RuntimeError as exc:
            raise BackendError(f"RTDE receive: {exc}") from exc
        if self.allow_motion:
            self._connect_control()

    def _connect_control(self) -> None:
        reason = probe_dashboard(self.host) or probe(self.host, SCRIPT_PORT)
        if reason is not None:
            self._motion_message = f"motion unavailable: {reason}"
            return
        try:
            control = rtde_control.RTDEControlInterface(self.host)
        except RuntimeError as exc:
            self._motion_message = f"motion unavailable: RTDE control: {exc}"
            return
        with self._control_lock:
            self._control = control
        self._motion_message = "motion enabled"

    def _poll(self, receiver: rtde_receive.RTDEReceiveInterface) -> str | None:
        """Poll until the connection is lost; return why (None when closing)."""
        # Poll on a fixed schedule at twice the stream rate: waiting a whole period after
        # each read fell behind the stream (119 of 125 Hz against the emulator) and
        # dropped samples an encoder recording needs.
        period = 0.5 / self.frequency_hz
        look_gap = max(_LOOK_GAP_S, 2.0 * period)
        last_stamp = None
        stamp_time = control_retry = next_poll = looked = time.monotonic()
        with self._lock:
            self._looked, self._silent_s = looked, 0.0
        while True:
            next_poll += period
            delay = next_poll - time.monotonic()
            if delay < -period:
                next_poll = time.monotonic()  # a pause (GC, load): resynchronise, no burst
                delay = 0.0
            if self._closing.wait(max(0.0, delay)):
                break
            if self.allow_motion and self._control is None and stamp_time > control_retry:
                # The control script failed to start earlier (e.g. robot in local mode):
                # retry now and then while the arm streams.
                control_retry = stamp_time + _CONTROL_RETRY_S
                self._connect_control()
            if not receiver.isConnected():
                return "RTDE connection lost"
            stamp = receiver.getTimestamp()
            now = time.monotonic()
            gap, looked = min(now - looked, look_gap), now
            if stamp == last_stamp:
                with self._lock:
                    self._looked = now
                    self._silent_s += gap
                    silent = self._silent_s
                if silent > self.stale_after_s:
                    return f"controller timestamp stopped at {stamp:.3f} s"
                continue
            last_stamp, stamp_time = stamp, now
            q = np.array(receiver.getActualQ(), dtype=np.float64)
            mode = receiver.getRobotMode()
            safety = receiver.getSafetyMode()
            message = (
                f"connected; robot {_ROBOT_MODES.get(mode, f'mode {mode}')}, "
                f"safety {_SAFETY_MODES.get(safety, f'mode {safety}')}"
            )
            with self._lock:
                self._q, self._q_time = q, now
                self._looked, self._silent_s = now, 0.0
                self._connected, self._message = True, message
        return None

    def _run(self) -> None:
        poll_with_backoff(
            self._closing,
            self._connect,
            self._poll_connected,
            lambda why: self._drop(f"{self.host}: {why}"),
        )

    def _poll_connected(self) -> str | None:
        assert self._receiver is not None
        try:
            return self._poll(self._receiver)
        except RuntimeError as exc:
            # ur_rtde raises RuntimeError for a missing recipe variable or a broken
            # connection: reconnect rather than let the poll thread die.
            return f"RTDE read failed: {exc}"
