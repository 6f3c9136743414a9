"""An emulated UR5 controller (CB3, PolyScope 3.15) for ur_rtde 1.6.5, on one address.

It serves, on the fixed UR ports of one (loopback) address:

- RTDE, TCP 30004, protocol version 2: ``V``/``v``/``O``/``I``/``S``/``P``/``U``; output
  recipes are answered with each variable's RTDE type (``NOT_FOUND`` for names it does not
  know, as a controller does) and streamed at the requested rate, at most 125 Hz;
- the dashboard server, TCP 29999: the greeting, ``PolyscopeVersion``, ``get serial
  number``, ``robotmode``, ``programState``, ``running``, ``is in remote control``,
  ``safetystatus``, ``stop``, ``quit``;
- the script port, TCP 30003: it accepts ur_rtde's uploaded control script and then plays
  ur_rtde's register handshake (this is ur_rtde's own protocol, written against ur-rtde
  1.6.5): output int register 0 is 1 when ready and 2 when a command is done, input int
  register 0 carries the command (1 moveJ, 33 stopL, 34 stopJ, 255 stop script), input
  double registers 0-5 the target, 6 the speed and 7 the acceleration, input int register
  1 the async flag, output int register 2 the async progress (negative = finished);
  bit 1 of ``robot_status_bits`` is set while that program runs;
- the primary interface, TCP 30001: a version message on connect, then ROBOT_STATE
  messages at 10 Hz with RobotModeData, JointData and KinematicsInfo (the calibrated DH
  parameters: nominal UR5 values plus configurable deltas).

The joints move toward moveJ targets at the commanded speed with the commanded
acceleration (one synchronised trapezoidal profile in joint space) and stop with the
commanded deceleration. A moveJ target outside +-2*pi stops the program, as a controller
raises a protective stop. Every command is printed as one ``ur-emulator:`` line, so a test
reading the output can check which motion commands arrived.

ur_rtde's constructors hold the GIL while they connect, so this emulator must run in a
different process from the client (``augur emulate ur`` or ``python -m hardware.emulators.ur``).
"""

from __future__ import annotations

import argparse
import math
import re
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from hardware.ur_calibration import (
    DASHBOARD_PORT,
    PRIMARY_PORT,
    RTDE_PORT,
    SCRIPT_PORT,
    UrCalibration,
    encode_kinematics_info,
)

# CB3 controller software 3.15.7: ur_rtde then streams at 125 Hz (e-Series would be 500).
CONTROLLER_VERSION = (3, 15, 7, 106331)
POLYSCOPE_VERSION = "URSoftware 3.15.7.106331 (Mar 04 2021)"
SERIAL_NUMBER = "2018300001"
MAX_RTDE_HZ = 125.0
PHYSICS_HZ = 500.0
PRIMARY_HZ = 10.0

# UR5 nominal DH parameters (Universal Robots, "DH parameters for calculations of forward
# and inverse kinematics"): a, d in m, alpha in rad; theta offsets are zero.
UR5_DH_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
UR5_DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
UR5_DH_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])
# Example factory calibration deltas of the size a real UR5 shows (tens of urad, sub-mm).
DEFAULT_DELTA_THETA = np.array([1.2e-5, -3.4e-4, 2.1e-4, 1.3e-4, -5.0e-5, 2.0e-5])
DEFAULT_DELTA_A = np.array([1.1e-5, 2.3e-4, -1.8e-4, 3.0e-5, -2.0e-5, 0.0])
DEFAULT_DELTA_D = np.array([-1.5e-4, 5.0e-5, -4.0e-5, 2.2e-4, -1.1e-4, 6.0e-5])
DEFAULT_DELTA_ALPHA = np.array([2.0e-5, -1.0e-4, 6.0e-5, -3.0e-5, 4.0e-5, 0.0])
JOINT_LIMIT_RAD = 2.0 * math.pi

# RTDE robot/safety/runtime codes (UR RTDE guide).
ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL = 1
JOINT_MODE_RUNNING = 253
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2

# ur_rtde script commands (input int register 0), ur-rtde 1.6.5.
CMD_NONE = 0
CMD_MOVEJ = 1
CMD_STOPL = 33
CMD_STOPJ = 34
CMD_STOP_SCRIPT = 255
_CMD_NAMES = {
    CMD_MOVEJ: "movej",
    CMD_STOPL: "stopl",
    CMD_STOPJ: "stopj",
    CMD_STOP_SCRIPT: "stop_script",
}

_TYPE_FORMATS = {
    "DOUBLE": "d",
    "UINT64": "Q",
    "UINT32": "I",
    "INT32": "i",
    "UINT8": "B",
    "BOOL": "?",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

# RTDE variable types (UR "Real-Time Data Exchange (RTDE) Guide"); registers by pattern below.
_OUTPUT_TYPES = {
    "timestamp": "DOUBLE",
    **{
        n: "VECTOR6D"
        for n in (
            "target_q",
            "target_qd",
            "target_qdd",
            "target_current",
            "target_moment",
            "actual_q",
            "actual_qd",
            "actual_current",
            "joint_control_output",
            "actual_TCP_pose",
            "actual_TCP_speed",
            "actual_TCP_force",
            "target_TCP_pose",
            "target_TCP_speed",
            "joint_temperatures",
            "actual_joint_voltage",
            "ft_raw_wrench",
            "payload_inertia",
            "actual_current_window",
            "actual_current_as_torque",
            "target_current_window",
            "external_force_torque",
        )
    },
    **{
        n: "DOUBLE"
        for n in (
            "actual_execution_time",
            "speed_scaling",
            "target_speed_fraction",
            "actual_momentum",
            "actual_main_voltage",
            "actual_robot_voltage",
            "actual_robot_current",
            "standard_analog_input0",
            "standard_analog_input1",
            "standard_analog_output0",
            "standard_analog_output1",
            "io_current",
            "euromap67_24V_voltage",
            "euromap67_24V_current",
            "tool_analog_input0",
            "tool_analog_input1",
            "tool_output_current",
            "tool_temperature",
            "tcp_force_scalar",
            "payload",
            "joint_position_deviation_ratio",
            "collision_detection_ratio",
            "speed_slider_fraction",
        )
    },
    **{
        n: "VECTOR3D"
        for n in (
            "actual_tool_accelerometer",
            "elbow_position",
            "elbow_velocity",
            "payload_cog",
            "tcp_offset",
        )
    },
    **{n: "UINT64" for n in ("actual_digital_input_bits", "actual_digital_output_bits")},
    **{
        n: "INT32"
        for n in (
            "robot_mode",
            "safety_mode",
            "safety_status",
            "tool_output_voltage",
            "time_scale_source",
        )
    },
    **{
        n: "UINT32"
        for n in (
            "runtime_state",
            "robot_status_bits",
            "safety_status_bits",
            "analog_io_types",
            "euromap67_input_bits",
            "euromap67_output_bits",
            "tool_mode",
            "tool_analog_input_types",
            "output_bit_registers0_to_31",
            "output_bit_registers32_to_63",
            "input_bit_registers0_to_31",
            "input_bit_registers32_to_63",
            "script_control_line",
            "speed_slider_mask",
        )
    },
    **{
        n: "UINT8"
        for n in ("tool_output_mode", "tool_digital_output0_mode", "tool_digital_output1_mode")
    },
    "joint_mode": "VECTOR6INT32",
}
_INPUT_TYPES = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    **{
        n: "UINT8"
        for n in (
            "standard_digital_output_mask",
            "standard_digital_output",
            "configurable_digital_output_mask",
            "configurable_digital_output",
            "tool_digital_output_mask",
            "tool_digital_output",
            "standard_analog_output_mask",
            "standard_analog_output_type",
        )
    },
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}
_REGISTER_RE = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")


def _register_type(name: str) -> str | None:
    m = _REGISTER_RE.match(name)
    if m is None:
        return None
    kind, number = m.group(2), int(m.group(3))
    if kind == "bit":
        return "BOOL" if 64 <= number <= 127 else None
    if not 0 <= number <= 47:
        return None
    return "INT32" if kind == "int" else "DOUBLE"


def output_type(name: str) -> str:
    """Return the RTDE type of an output variable, ``NOT_FOUND`` if unknown."""
    return _OUTPUT_TYPES.get(name) or _register_type(name) or "NOT_FOUND"


def input_type(name: str) -> str:
    """Return the RTDE type of an input variable, ``NOT_FOUND`` if not writable."""
    if name.startswith("output_"):
        return "NOT_FOUND"
    return _INPUT_TYPES.get(name) or _register_type(name) or "NOT_FOUND"


def _dh(a: float, d: float, alpha: float, theta: float) -> NDArray[np.float64]:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def tcp_pose(q: NDArray[np.float64], cal: UrCalibration) -> NDArray[np.float64]:
    """Return [x, y, z, rx, ry, rz] (m, axis-angle rad) of the flange for joints ``q``."""
    t = np.eye(4)
    for i in range(6):
        t = t @ _dh(cal.a[i], cal.d[i], cal.alpha[i], q[i] + cal.delta_theta[i])
    r = t[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0)))
    if angle < 1e-12:
        rotvec = np.zeros(3)
    elif math.pi - angle < 1e-6:
        # Near pi the antisymmetric part vanishes; take the axis from the diagonal.
        axis = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        axis[1] = math.copysign(axis[1], r[0, 1] + r[1, 0])
        axis[2] = math.copysign(axis[2], r[0, 2] + r[2, 0])
        rotvec = axis / np.linalg.norm(axis) * angle
    else:
        w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        rotvec = w / (2.0 * math.sin(angle)) * angle
    return np.concatenate([t[:3, 3], rotvec])


def calibration_from_deltas(
    delta_theta: NDArray[np.float64] = DEFAULT_DELTA_THETA,
    delta_a: NDArray[np.float64] = DEFAULT_DELTA_A,
    delta_d: NDArray[np.float64] = DEFAULT_DELTA_D,
    delta_alpha: NDArray[np.float64] = DEFAULT_DELTA_ALPHA,
) -> UrCalibration:
    """Return the calibrated DH the controller publishes: nominal UR5 plus the deltas."""
    return UrCalibration(
        np.asarray(delta_theta, dtype=float).copy(),
        UR5_DH_A + delta_a,
        UR5_DH_D + delta_d,
        UR5_DH_ALPHA + delta_alpha,
        checksums=(0x5EED0001, 0x5EED0002, 0x5EED0003, 0x5EED0004, 0x5EED0005, 0x5EED0006),
        calibration_status=1,
    )


class _Controller:
    """Joint motion, registers and ur_rtde's script handshake; every method holds the lock."""

    def __init__(self, cal: UrCalibration, q0: NDArray[np.float64], log: Callable[[str], None]):
        self.lock = threading.RLock()
        self.cal = cal
        self.log = log
        self.t0 = time.monotonic()
        self.q = q0.astype(float).copy()
        self.qd = np.zeros(6)
        self.path_speed = 0.0
        self.direction = np.zeros(6)
        self.target: NDArray[np.float64] | None = None
        self.speed = 1.0
        self.acc = 1.0
        self.decel: float | None = None
        self.program_running = False
        self.reg_offset = 0
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.bits: dict[str, int] = {}
        self.cmd_state = "idle"  # "ready", "executing", "done"
        self.pending_sync: int | None = None
        self.async_writes = 0
        self.async_ops = 0

    # --- motion ---------------------------------------------------------------------------

    def moving(self) -> bool:
        return self.target is not None or self.path_speed > 0.0

    def step(self, dt: float) -> None:
        """Advance the trapezoidal joint-space motion by ``dt`` s."""
        if self.decel is not None:
            self.path_speed = max(0.0, self.path_speed - self.decel * dt)
            self.q = self.q + self.direction * self.path_speed * dt
            if self.path_speed == 0.0:
                self.decel = None
        elif self.target is not None:
            delta = self.target - self.q
            dist = float(np.max(np.abs(delta)))
            if dist < 1e-12:
                self.q, self.target, self.path_speed = self.target.copy(), None, 0.0
            else:
                self.direction = delta / dist
                # Speed limit that still lets the move stop at the target with self.acc.
                limit = min(self.speed, math.sqrt(2.0 * self.acc * dist))
                self.path_speed = min(limit, self.path_speed + self.acc * dt)
                advance = self.path_speed * dt
                if advance >= dist:
                    self.q, self.target, self.path_speed = self.target.copy(), None, 0.0
                else:
                    self.q = self.q + self.direction * advance
        self.qd = self.direction * self.path_speed
        if not self.moving():
            self.qd = np.zeros(6)
        self._advance_program()

    def stop_motion(self, decel: float) -> None:
        self.target = None
        if self.path_speed > 0.0:
            self.decel = max(decel, 1e-3)

    # --- ur_rtde script -------------------------------------------------------------------

    def start_program(self, script: str) -> None:
        m = re.search(r"reg_offset_int\s*=\s*(\d+)", script)
        self.reg_offset = int(m.group(1)) if m else 0
        self.program_running = True
        self.cmd_state = "ready"
        self.pending_sync = None
        self._write_out_int(0, 1)
        self._write_async_progress(-1)
        self.log(
            f"script: ur_rtde control script running ({len(script)} bytes, "
            f"register offset {self.reg_offset})"
        )

    def stop_program(self, why: str) -> None:
        if self.program_running:
            self.log(f"program stopped: {why}")
        self.program_running = False
        self.cmd_state = "idle"
        self.pending_sync = None
        self._write_out_int(0, 0)
        self.stop_motion(decel=3.0)

    def _write_async_progress(self, value: int) -> None:
        """Write output int register 2 as ur_rtde's script does.

        Bits 24-30 count async operations, bits 16-23 count writes, bit 15 is set while
        an operation runs and bits 0-14 hold its progress; a negative ``value`` means
        finished (bit 15 clear).
        """
        self.async_writes = (self.async_writes + 1) % 128
        if value == 0:
            self.async_ops = (self.async_ops + 1) % 128
        reg = self.async_writes * 65536 + self.async_ops * 16777216
        if value >= 0:
            reg += (value & 0x7FFF) + 32768
        self._write_out_int(2, reg)

    def _write_out_int(self, i: int, value: int) -> None:
        self.out_int[i + self.reg_offset] = value

    def _in_int(self, i: int) -> int:
        return self.in_int[i + self.reg_offset]

    def _in_double(self, i: int) -> float:
        return self.in_double[i + self.reg_offset]

    def _advance_program(self) -> None:
        if not self.program_running:
            return
        cmd = self._in_int(0)
        if self.cmd_state == "done" and cmd == CMD_NONE:
            self.cmd_state = "ready"
            self._write_out_int(0, 1)
        elif self.cmd_state == "ready" and cmd != CMD_NONE:
            self._execute(cmd)
        elif self.cmd_state == "executing" and not self.moving():
            self.cmd_state = "done"
            self._write_out_int(0, 2)
        if self.pending_sync is not None and not self.moving():
            self.pending_sync = None
            self._write_async_progress(-1)

    def _execute(self, cmd: int) -> None:
        name = _CMD_NAMES.get(cmd, f"command {cmd}")
        asynchronous = self._in_int(1) == 1
        self._write_out_int(0, 0)
        if cmd == CMD_MOVEJ:
            q = np.array([self._in_double(i) for i in range(6)])
            v, a = self._in_double(6), self._in_double(7)
            self.log(
                f"rtde: movej q={np.round(q, 6).tolist()} v={v:g} a={a:g} async={asynchronous}"
            )
            if not (np.all(np.isfinite(q)) and np.all(np.abs(q) <= JOINT_LIMIT_RAD)):
                self.stop_program(
                    f"protective stop: movej target {q.tolist()} outside the joint limits"
                )
                return
            if not (0.0 < v <= 3.15 and 0.0 < a <= 40.0):
                self.stop_program(f"movej speed {v} or acceleration {a} out of range")
                return
            self.target, self.speed, self.acc, self.decel = q, v, a, None
            if asynchronous:
                self._write_async_progress(0)
                self.pending_sync = cmd
                self.cmd_state = "done"
                self._write_out_int(0, 2)
            else:
                self.cmd_state = "executing"
        elif cmd in (CMD_STOPJ, CMD_STOPL):
            decel = self._in_double(0)
            self.log(f"rtde: {name} deceleration={decel:g} async={asynchronous}")
            self.stop_motion(decel if decel > 0 else 2.0)
            self.cmd_state = "done" if asynchronous else "executing"
            if asynchronous:
                self._write_out_int(0, 2)
        elif cmd == CMD_STOP_SCRIPT:
            self.log("rtde: stop_script")
            self.stop_program("stop script requested")
        else:
            self.log(f"rtde: {name} not emulated; acknowledged without effect")
            self.cmd_state = "done"
            self._write_out_int(0, 2)

    # --- RTDE values ----------------------------------------------------------------------

    def value(self, name: str) -> object:
        """Return the current value of an RTDE output variable."""
        if name in _CONSTANT_OUTPUTS:
            return _CONSTANT_OUTPUTS[name]
        dynamic = _DYNAMIC_OUTPUTS.get(name)
        if dynamic is not None:
            return dynamic(self)
        m = _REGISTER_RE.match(name)
        if m is not None:
            direction, reg_kind, number = m.group(1), m.group(2), int(m.group(3))
            if reg_kind == "int":
                return (self.out_int if direction == "output" else self.in_int)[number]
            if reg_kind == "double":
                return (self.out_double if direction == "output" else self.in_double)[number]
            return bool(self.bits.get(name, 0))
        return _zero(output_type(name))

    def write_input(self, name: str, value: object) -> None:
        m = _REGISTER_RE.match(name)
        if m is None:
            return  # I/O outputs, speed slider, ...: accepted, nothing to emulate
        direction, reg_kind, number = m.group(1), m.group(2), int(m.group(3))
        if direction != "input":
            return
        if reg_kind == "int":
            self.in_int[number] = int(value)  # type: ignore[call-overload]
        elif reg_kind == "double":
            self.in_double[number] = float(value)  # type: ignore[arg-type]
        else:
            self.bits[name] = int(bool(value))


# RTDE outputs with a fixed value in this emulator: a running robot in normal safety mode.
_CONSTANT_OUTPUTS: dict[str, object] = {
    "robot_mode": ROBOT_MODE_RUNNING,
    "safety_mode": SAFETY_MODE_NORMAL,
    "safety_status": SAFETY_MODE_NORMAL,
    "joint_mode": (JOINT_MODE_RUNNING,) * 6,
    "safety_status_bits": 1,  # bit 0: normal mode
    "speed_scaling": 1.0,
    "target_speed_fraction": 1.0,
    "speed_slider_fraction": 1.0,
}
# RTDE outputs computed from the controller's state.
_DYNAMIC_OUTPUTS: dict[str, Callable[[_Controller], object]] = {
    "timestamp": lambda c: time.monotonic() - c.t0,
    "actual_q": lambda c: tuple(c.q),
    "target_q": lambda c: tuple(c.q),
    "actual_qd": lambda c: tuple(c.qd),
    "target_qd": lambda c: tuple(c.qd),
    "actual_TCP_pose": lambda c: tuple(tcp_pose(c.q, c.cal)),
    "target_TCP_pose": lambda c: tuple(tcp_pose(c.q, c.cal)),
    # bit 0 power on, bit 1 program running.
    "robot_status_bits": lambda c: 1 | (2 if c.program_running else 0),
    "runtime_state": lambda c: RUNTIME_PLAYING if c.program_running else RUNTIME_STOPPED,
}


# Dashboard server commands with a fixed answer in this emulator.
_DASHBOARD_FIXED = {
    "PolyscopeVersion": POLYSCOPE_VERSION,
    "get serial number": SERIAL_NUMBER,
    "robotmode": "Robotmode: RUNNING",
    "is in remote control": "true",
    "safetystatus": "Safetystatus: NORMAL",
    "safetymode": "Safetymode: NORMAL",
    "quit": "Disconnected",
}


def _zero(kind: str) -> object:
    fmt = _TYPE_FORMATS[kind]
    count = int(fmt[:-1]) if len(fmt) > 1 else 1
    zero: object = False if fmt[-1] == "?" else 0.0 if fmt[-1] == "d" else 0
    return (zero,) * count if count > 1 else zero


def _pack(kind: str, value: object) -> bytes:
    fmt = ">" + _TYPE_FORMATS[kind]
    return struct.pack(fmt, *value) if isinstance(value, tuple) else struct.pack(fmt, value)


# --- servers --------------------------------------------------------------------------------


def _listen(host: str, port: int) -> socket.socket:
    # SO_REUSEADDR (set by create_server on POSIX) lets a restarted emulator take the
    # ports at once, which the reconnection tests rely on.
    return socket.create_server((host, port))


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise ConnectionError("peer closed")
        data += chunk
    return data


class _RtdeSession:
    """One RTDE client: its recipes, its data stream and one handler per package type."""

    def __init__(
        self,
        conn: socket.socket,
        controller: _Controller,
        log: Callable[[str], None],
        closing: threading.Event,
    ) -> None:
        self.conn, self.controller, self.log, self.closing = conn, controller, log, closing
        self.send_lock = threading.Lock()
        self.outputs: dict[int, tuple[list[str], list[str], float]] = {}
        self.inputs: dict[int, tuple[list[str], list[str]]] = {}
        self.streaming = threading.Event()
        self.gone = threading.Event()
        self.handlers: dict[int, Callable[[bytes], None]] = {
            ord("V"): self._version,
            ord("v"): lambda _p: self.send(b"v", struct.pack(">4I", *CONTROLLER_VERSION)),
            ord("O"): self._setup_outputs,
            ord("I"): self._setup_inputs,
            ord("S"): self._start,
            ord("P"): self._pause,
            ord("U"): self._data,
            ord("M"): lambda _p: None,  # client text message: nothing to answer
        }

    def serve(self) -> None:
        self.log("rtde: client connected")
        try:
            while not self.closing.is_set():
                size, kind = struct.unpack(">HB", _recv_exact(self.conn, 3))
                payload = _recv_exact(self.conn, size - 3)
                handler = self.handlers.get(kind)
                if handler is None:
                    self.log(f"rtde: unknown package type {kind} ignored")
                else:
                    handler(payload)
        finally:
            self.gone.set()
            self.log("rtde: client disconnected")

    def send(self, kind: bytes, payload: bytes) -> None:
        with self.send_lock:
            self.conn.sendall(struct.pack(">HB", 3 + len(payload), kind[0]) + payload)

    def _version(self, payload: bytes) -> None:
        (version,) = struct.unpack(">H", payload)
        self.send(b"V", struct.pack(">B", 1 if version in (1, 2) else 0))

    def _setup_outputs(self, payload: bytes) -> None:
        (freq,) = struct.unpack(">d", payload[:8])
        # ur_rtde ends the list with a comma: drop empty names.
        names = [n for n in payload[8:].decode().split(",") if n]
        types = [output_type(n) for n in names]
        unknown = [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"]
        rid = 0 if unknown else len(self.outputs) + 1
        if rid:
            self.outputs[rid] = (names, types, freq)
        self.log(
            f"rtde: output recipe {rid}: {len(names)} variables at {freq:g} Hz"
            + (f" (unknown: {unknown})" if unknown else "")
        )
        self.send(b"O", bytes([rid]) + ",".join(types).encode())

    def _setup_inputs(self, payload: bytes) -> None:
        names = [n for n in payload.decode().split(",") if n]
        types = [input_type(n) for n in names]
        rid = 0 if "NOT_FOUND" in types else len(self.inputs) + 1
        if rid:
            self.inputs[rid] = (names, types)
        self.send(b"I", bytes([rid]) + ",".join(types).encode())

    def _start(self, _payload: bytes) -> None:
        self.send(b"S", b"\x01")
        if not self.streaming.is_set():
            self.streaming.set()
            threading.Thread(target=self._stream, daemon=True).start()

    def _pause(self, _payload: bytes) -> None:
        self.streaming.clear()
        self.send(b"P", b"\x01")

    def _data(self, payload: bytes) -> None:
        rid = payload[0]
        if rid not in self.inputs:
            self.log(f"rtde: data for unknown input recipe {rid} ignored")
            return
        names, types = self.inputs[rid]
        fmt = ">" + "".join(_TYPE_FORMATS[t] for t in types)
        flat = list(struct.unpack(fmt, payload[1:]))
        with self.controller.lock:
            for n, t in zip(names, types, strict=True):
                fmt_t = _TYPE_FORMATS[t]
                count = int(fmt_t[:-1]) if len(fmt_t) > 1 else 1
                value, flat = (flat[0] if count == 1 else tuple(flat[:count]), flat[count:])
                self.controller.write_input(n, value)
            self.controller.step(0.0)

    def _stream(self) -> None:
        # Lowest common rate of the recipes, capped at the CB3's 125 Hz.
        rate = min([MAX_RTDE_HZ, *[f for _, _, f in self.outputs.values() if f > 0]])
        period = 1.0 / rate
        next_t = time.monotonic()
        while self.streaming.is_set() and not self.gone.is_set() and not self.closing.is_set():
            with self.controller.lock:
                packets = [
                    bytes([rid])
                    + b"".join(
                        _pack(t, self.controller.value(n))
                        for n, t in zip(names, types, strict=True)
                    )
                    for rid, (names, types, _) in self.outputs.items()
                ]
            try:
                for p in packets:
                    self.send(b"U", p)
            except OSError:
                return
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))


class UrControllerEmulator:
    """The four UR servers on one address, sharing one emulated controller.

    Args:
        host: Address to serve on; all four ports are fixed by UR (tests use 127.0.0.x).
        calibration: Published calibrated DH; default nominal UR5 plus example deltas.
        initial_q: Shape (6,), starting joint angles, rad.
        log: Called with one line per event.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        calibration: UrCalibration | None = None,
        initial_q: NDArray[np.float64] | None = None,
        log: Callable[[str], None] = print,
    ) -> None:
        self.host = host
        self.calibration = calibration or calibration_from_deltas()
        q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]) if initial_q is None else initial_q
        self.controller = _Controller(self.calibration, np.asarray(q0, dtype=float), log)
        self.log = log
        self._closing = threading.Event()
        self._sockets = [
            (_listen(host, RTDE_PORT), self._serve_rtde),
            (_listen(host, DASHBOARD_PORT), self._serve_dashboard),
            (_listen(host, SCRIPT_PORT), self._serve_script),
            (_listen(host, PRIMARY_PORT), self._serve_primary),
        ]
        self._threads: list[threading.Thread] = []

    def start(self) -> UrControllerEmulator:
        """Start the physics loop and the four servers; return self."""
        self._spawn(self._physics)
        for sock, handler in self._sockets:
            self._spawn(self._accept, sock, handler)
        return self

    def close(self) -> None:
        """Stop serving (clients see the connections drop)."""
        self._closing.set()
        for sock, _ in self._sockets:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass  # never connected: nothing to shut down
            sock.close()

    def _spawn(self, fn: Callable[..., None], *args: object) -> None:
        thread = threading.Thread(target=fn, args=args, daemon=True)
        thread.start()
        self._threads.append(thread)

    def _accept(self, sock: socket.socket, handler: Callable[[socket.socket], None]) -> None:
        while not self._closing.is_set():
            try:
                conn, _ = sock.accept()
            except OSError:
                return  # listening socket closed
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._spawn(self._guard, handler, conn)

    def _guard(self, handler: Callable[[socket.socket], None], conn: socket.socket) -> None:
        """Run one connection handler; a client hanging up ends only that connection."""
        with conn:
            try:
                handler(conn)
            except (ConnectionError, TimeoutError):
                pass  # client went away; the controller keeps running
            except OSError as exc:
                self.log(f"connection error: {exc}")

    def _physics(self) -> None:
        period = 1.0 / PHYSICS_HZ
        last = time.monotonic()
        while not self._closing.wait(period):
            now = time.monotonic()
            with self.controller.lock:
                self.controller.step(now - last)
            last = now

    # --- RTDE -----------------------------------------------------------------------------

    def _serve_rtde(self, conn: socket.socket) -> None:
        _RtdeSession(conn, self.controller, self.log, self._closing).serve()

    # --- dashboard ------------------------------------------------------------------------

    def _serve_dashboard(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buffer = b""
        while not self._closing.is_set():
            chunk = conn.recv(1024)
            if not chunk:
                return
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                command = line.decode(errors="replace").strip()
                reply = self._dashboard_reply(command)
                conn.sendall(reply.encode() + b"\n")
                if command == "quit":
                    return

    def _dashboard_reply(self, command: str) -> str:
        c = self.controller
        with c.lock:
            if command in _DASHBOARD_FIXED:
                return _DASHBOARD_FIXED[command]
            if command == "programState":
                return "PLAYING rtde_control" if c.program_running else "STOPPED <unnamed>"
            if command == "running":
                return f"Program running: {'true' if c.program_running else 'false'}"
            if command == "stop":
                self.log("dashboard: stop")
                c.stop_program("dashboard stop")
                return "Stopped"
        return f"could not understand: '{command}'"

    # --- script port ----------------------------------------------------------------------

    def _serve_script(self, conn: socket.socket) -> None:
        conn.settimeout(0.05)
        buffer = b""
        while not self._closing.is_set():
            try:
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buffer += chunk
                continue
            except TimeoutError:
                pass
            if buffer:
                # A quiet 50 ms after data: the upload is complete.
                self._run_script(buffer.decode(errors="replace"))
                buffer = b""

    def _run_script(self, script: str) -> None:
        c = self.controller
        with c.lock:
            if "read_input_integer_reg" in script and "def " in script:
                c.start_program(script)
                return
            m = re.fullmatch(r"\s*stop[jl]\(\s*([0-9.eE+-]+)\s*\)\s*", script)
            if m:
                self.log(f"script: {script.strip()}")
                c.stop_program("script stop")
                c.stop_motion(float(m.group(1)))
                return
        self.log(
            f"script: {len(script)} bytes ignored (only ur_rtde's control script and "
            "stopj/stopl are emulated)"
        )

    # --- primary interface ----------------------------------------------------------------

    def _serve_primary(self, conn: socket.socket) -> None:
        self.log("primary: client connected")
        project = b"URControl"
        version = (
            struct.pack(">QbB", 0, -1, 3)
            + bytes([len(project)])
            + project
            + struct.pack(
                ">BBii",
                CONTROLLER_VERSION[0],
                CONTROLLER_VERSION[1],
                CONTROLLER_VERSION[2],
                CONTROLLER_VERSION[3],
            )
            + b"04-03-2021, 10:00:00"
        )
        conn.sendall(struct.pack(">iB", 5 + len(version), 20) + version)
        kin = encode_kinematics_info(self.calibration)
        while not self._closing.wait(1.0 / PRIMARY_HZ):
            with self.controller.lock:
                c = self.controller
                # RobotModeData (CB3 3.10+): timestamp, connected, enabled, power on,
                # e-stopped, protective stop, program running, paused, robot mode,
                # control mode, target speed fraction, speed scaling, fraction limit, reserved.
                mode = struct.pack(
                    ">Q???????BBdddB",
                    int((time.monotonic() - c.t0) * 1e6),
                    True,
                    True,
                    True,
                    False,
                    False,
                    c.program_running,
                    False,
                    ROBOT_MODE_RUNNING,
                    0,
                    1.0,
                    1.0,
                    1.0,
                    0,
                )
                joints = b"".join(
                    struct.pack(
                        ">dddffffB",
                        c.q[i],
                        c.q[i],
                        c.qd[i],
                        0.0,
                        48.0,
                        30.0,
                        30.0,
                        JOINT_MODE_RUNNING,
                    )
                    for i in range(6)
                )
            body = (
                struct.pack(">iB", 5 + len(mode), 0)
                + mode
                + struct.pack(">iB", 5 + len(joints), 1)
                + joints
                + kin
            )
            conn.sendall(struct.pack(">iB", 5 + len(body), 16) + body)


def _six(text: str, what: str) -> NDArray[np.float64]:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError as exc:
        raise ValueError(f"{what} must be 6 comma-separated numbers, got {text!r}") from exc
    if values.shape != (6,) or not np.all(np.isfinite(values)):
        raise ValueError(f"{what} must be 6 finite comma-separated numbers, got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``augur emulate ur`` options to ``parser``."""
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (ports 29999, 30001, 30003, 30004 are fixed)",
    )
    parser.add_argument(
        "--delta-theta",
        metavar="RAD,x6",
        help="calibration joint offsets, rad (default: example deltas)",
    )
    parser.add_argument("--delta-a", metavar="M,x6", help="calibration deltas of DH a, m")
    parser.add_argument("--delta-d", metavar="M,x6", help="calibration deltas of DH d, m")
    parser.add_argument(
        "--delta-alpha", metavar="RAD,x6", help="calibration deltas of DH alpha, rad"
    )
    parser.add_argument("--initial-q", metavar="RAD,x6", help="starting joint angles, rad")


def run(args: argparse.Namespace) -> int:
    """Serve the emulated controller until Ctrl-C."""

    def given(text: str | None, what: str, default: NDArray[np.float64]) -> NDArray[np.float64]:
        return default if text is None else _six(text, what)

    cal = calibration_from_deltas(
        given(args.delta_theta, "--delta-theta", DEFAULT_DELTA_THETA),
        given(args.delta_a, "--delta-a", DEFAULT_DELTA_A),
        given(args.delta_d, "--delta-d", DEFAULT_DELTA_D),
        given(args.delta_alpha, "--delta-alpha", DEFAULT_DELTA_ALPHA),
    )
    q0 = None if args.initial_q is None else _six(args.initial_q, "--initial-q")
    if q0 is not None and np.any(np.abs(q0) > JOINT_LIMIT_RAD):
        raise ValueError(f"--initial-q {q0.tolist()} is outside [-2*pi, 2*pi] rad")

    def log(text: str) -> None:
        print(f"ur-emulator: {text}", flush=True)

    try:
        emulator = UrControllerEmulator(args.host, cal, q0, log).start()
    except OSError as exc:
        raise ValueError(f"cannot serve on {args.host}: {exc}") from exc
    log(
        f"UR5 (CB3 {'.'.join(map(str, CONTROLLER_VERSION))}) on {args.host}: RTDE "
        f"{RTDE_PORT}, dashboard {DASHBOARD_PORT}, script {SCRIPT_PORT}, primary "
        f"{PRIMARY_PORT}; Ctrl-C stops"
    )
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        log("stopped")
    finally:
        emulator.close()
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(
        prog="python -m hardware.emulators.ur", description="Emulated UR5 controller for ur_rtde"
    )
    add_arguments(_parser)
    try:
        sys.exit(run(_parser.parse_args()))
    except KeyboardInterrupt:
        sys.exit(0)
