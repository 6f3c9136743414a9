"""An emulated Zaber ASCII daisy chain of X-LSM050A-like stages, served over TCP.

Zaber devices speak the same ASCII protocol over RS-232 and TCP, so ``zaber_motion``'s
``Connection.open_tcp(host, port)`` talks to this emulator exactly as ``open_serial_port``
talks to a real chain. It implements what augur's Zaber backend relies on:

- requests ``/D A NN command:CS`` (device, axis, message id, optional LRC checksum) and
  replies ``@0D A NN OK|RJ IDLE|BUSY FLAG DATA`` echoing the message id;
- device 0 broadcasts (every device answers, in address order);
- ``home``, ``move abs N``, ``move rel N``, ``move min``, ``move max``, ``stop``,
  ``estop``, the empty status poll (BUSY while moving), ``get``/``set`` of a few
  settings (``pos``, ``comm.packet.size.max``, ``limit.min``/``limit.max``, ``maxspeed``,
  ``system.axiscount``, ``deviceid``, ``comm.alert``), ``warnings`` (``warnings clear``),
  and ``!0D 1 IDLE --`` alerts when a move ends with ``comm.alert`` set;
- out-of-range targets are refused with ``RJ ... BADDATA`` and unknown commands with
  ``RJ IDLE -- BADCOMMAND``, as a real device does; a bad checksum is refused with
  ``BADCOMMAND`` too.

Emulator choices (not claims about real firmware): an axis starts un-homed with the ``WR``
(no reference position) warning and refuses ``move`` commands with ``BADDATA`` until it
has been homed, so a client that forgets to home is caught; moves run at constant speed
(no acceleration ramp); positions are in native microsteps (0.047625 um by default).

Every request is recorded in :attr:`ZaberChainEmulator.requests`, so tests can check that
no motion command reached the chain.
"""

from __future__ import annotations

import argparse
import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

# X-LSM050A: 50.8 mm travel, 0.047625 um microstep -> 1,066,667 microsteps of travel.
DEFAULT_MICROSTEP_M = 0.047625e-6
DEFAULT_TRAVEL_M = 0.0508
# Zaber's native speed unit is microsteps per 1/1.6384 s (device data rate 16384 Hz / 10^4).
_NATIVE_SPEED_PER_STEP_S = 1.6384
# A real X-LSM050A reaches 104 mm/s; emulate a modest default speed so moves take a
# visible but short time (a 10 mm move takes 0.5 s).
DEFAULT_SPEED_M_S = 0.02
DEFAULT_HOMING_SPEED_M_S = 0.05
_MIN_HOMING_S = 0.1
# Commands that make an axis move; used to check "no motion reached the device".
MOTION_COMMANDS = ("home", "move")
# Zaber's device ID for the X-LSM050A (reported by `get deviceid`).
_XLSM050A_DEVICE_ID = 50081


def lrc_checksum(body: str) -> str:
    """Return the two-hex-digit LRC checksum Zaber appends after ``:`` (of text after ``/``)."""
    return f"{(256 - sum(body.encode('ascii')) % 256) % 256:02X}"


@dataclass(frozen=True)
class Request:
    """One request as received: target device/axis, message id and command text."""

    device: int
    axis: int
    message_id: int | None
    command: str

    @property
    def is_motion(self) -> bool:
        """Return True if this command moves an axis."""
        word = self.command.split(" ", 1)[0]
        return word in MOTION_COMMANDS


class _Axis:
    """One emulated linear axis; positions in microsteps, motion computed from time."""

    def __init__(self, travel_steps: int, speed_steps_s: float, homed: bool) -> None:
        self.travel_steps = travel_steps
        self.speed_steps_s = speed_steps_s
        self.homed = homed
        self._start = 0.0
        self._target = 0.0
        self._t0 = 0.0
        self._speed = speed_steps_s
        self._homing = False
        self._busy_until = 0.0
        self.interrupted = False

    def position(self, now: float) -> float:
        dist = self._target - self._start
        travelled = self._speed * (now - self._t0)
        if travelled >= abs(dist):
            if self._homing and now >= self._busy_until:
                self.homed, self._homing = True, False
            return self._target
        return self._start + math.copysign(travelled, dist)

    def busy(self, now: float) -> bool:
        return self.position(now) != self._target or now < self._busy_until

    def move_to(self, target: float, now: float, speed: float | None = None) -> None:
        self._start = self.position(now)
        self._target = float(target)
        self._t0 = now
        self._speed = speed or self.speed_steps_s
        self.interrupted = False

    def home(self, now: float, homing_speed: float) -> None:
        self.move_to(0.0, now, homing_speed)
        self._homing = True
        # Homing always seeks the home sensor, even from a reported 0 (after power-up the
        # reported position says nothing about where the carriage is).
        self._busy_until = now + _MIN_HOMING_S

    def stop(self, now: float) -> None:
        if self.busy(now):
            self.interrupted = True
        here = self.position(now)
        self._start = self._target = here
        self._homing = False
        self._busy_until = 0.0

    def warning(self) -> str:
        if not self.homed:
            return "WR"
        return "NI" if self.interrupted else "--"


class ZaberChainEmulator:
    """A TCP server emulating a chain of single-axis X-LSM050A-like devices.

    Args:
        host: Address to listen on (tests use loopback only).
        port: TCP port; 0 asks the OS for a free one (read :attr:`port` after start).
        n_devices: Number of devices on the chain, addresses 1..n_devices.
        microstep_m: Length of one microstep, m.
        travel_m: Travel of each axis, m (0 = home).
        speed_m_s: Speed of ``move`` commands, m/s.
        homed: Start with every axis homed (default False: ``WR`` until ``home``).
        on_event: Called with a one-line description of each request and connection.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        n_devices: int = 3,
        microstep_m: float = DEFAULT_MICROSTEP_M,
        travel_m: float = DEFAULT_TRAVEL_M,
        speed_m_s: float = DEFAULT_SPEED_M_S,
        homed: bool = False,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        if not 1 <= n_devices <= 99:
            raise ValueError(f"n_devices must be in 1-99, got {n_devices}")
        for label, value in (
            ("microstep_m", microstep_m),
            ("travel_m", travel_m),
            ("speed_m_s", speed_m_s),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{label} must be positive, got {value}")
        self.host = host
        self.microstep_m = microstep_m
        travel_steps = round(travel_m / microstep_m)
        self._speed_steps_s = speed_m_s / microstep_m
        self._homing_speed = DEFAULT_HOMING_SPEED_M_S / microstep_m
        self.axes = {
            d: _Axis(travel_steps, self._speed_steps_s, homed) for d in range(1, n_devices + 1)
        }
        self._alerts = dict.fromkeys(self.axes, False)
        self.requests: list[Request] = []
        self._on_event = on_event
        self._lock = threading.RLock()
        # create_server sets SO_REUSEADDR on POSIX, so a restarted emulator can take the
        # same port at once (a test of reconnection relies on that).
        self._sock = socket.create_server((host, port))
        self.port: int = self._sock.getsockname()[1]
        self._clients: list[socket.socket] = []
        self._closing = threading.Event()
        # Set to make the chain stop answering while connections stay open (a hung
        # adapter or a cable pulled from a serial-to-Ethernet converter).
        self.frozen = threading.Event()
        self._thread: threading.Thread | None = None

    # --- lifecycle ------------------------------------------------------------------------

    def start(self) -> ZaberChainEmulator:
        """Start accepting connections in a background thread; return self."""
        self._thread = threading.Thread(target=self._accept_loop, name="zaber-emu", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and drop every client connection (as if the chain lost power)."""
        self._closing.set()
        # shutdown() wakes accept() and every recv() at once, so clients see the loss now.
        for s in [self._sock, *self._clients]:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass  # already disconnected by the peer
            s.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def __enter__(self) -> ZaberChainEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def motion_requests(self) -> list[Request]:
        """Return every request received so far that would move an axis."""
        with self._lock:
            return [r for r in self.requests if r.is_motion]

    def position_m(self, device: int) -> float:
        """Return the true position of ``device``'s axis, m."""
        with self._lock:
            return self.axes[device].position(time.monotonic()) * self.microstep_m

    # --- serving --------------------------------------------------------------------------

    def _event(self, text: str) -> None:
        if self._on_event is not None:
            self._on_event(text)

    def _accept_loop(self) -> None:
        while not self._closing.is_set():
            try:
                conn, addr = self._sock.accept()
            except OSError:
                return  # listening socket closed by close()
            self._clients.append(conn)
            self._event(f"client connected from {addr[0]}:{addr[1]}")
            threading.Thread(
                target=self._serve, args=(conn,), name="zaber-emu-client", daemon=True
            ).start()

    def _serve(self, conn: socket.socket) -> None:
        buffer = b""
        finished_alerted: set[int] = set()
        conn.settimeout(0.01)
        with conn:
            while not self._closing.is_set():
                try:
                    chunk = conn.recv(4096)
                    if not chunk:
                        break
                    buffer += chunk
                except TimeoutError:
                    pass
                except OSError:
                    break
                lines = buffer.split(b"\n")
                buffer = lines.pop()
                out: list[str] = []
                if self.frozen.is_set():
                    continue  # a hung chain: read requests, answer nothing
                for raw in lines:
                    out.extend(self._handle_line(raw.decode("ascii", "replace").strip()))
                out.extend(self._alerts_due(finished_alerted))
                if out:
                    try:
                        conn.sendall("".join(f"{line}\r\n" for line in out).encode("ascii"))
                    except OSError:
                        break
        self._event("client disconnected")

    def _alerts_due(self, moving: set[int]) -> list[str]:
        """Return alerts for axes whose move ended; ``moving`` tracks axes seen busy."""
        now = time.monotonic()
        out = []
        with self._lock:
            for d, axis in self.axes.items():
                if axis.busy(now):
                    moving.add(d)
                elif d in moving:
                    moving.discard(d)
                    if self._alerts[d]:
                        out.append(f"!{d:02d} 1 IDLE {axis.warning()}")
        return out

    def _handle_line(self, line: str) -> list[str]:
        if not line.startswith("/"):
            return []  # real devices ignore anything that is not a command
        body = line[1:]
        checksum_ok = True
        if ":" in body:
            body, cs = body.rsplit(":", 1)
            checksum_ok = cs.strip().upper() == lrc_checksum(body)
        tokens = body.split()
        numbers: list[int] = []
        while tokens and tokens[0].isdigit() and len(numbers) < 3:
            numbers.append(int(tokens.pop(0)))
        device = numbers[0] if numbers else 0
        axis = numbers[1] if len(numbers) > 1 else 0
        message_id = numbers[2] if len(numbers) > 2 else None
        command = " ".join(tokens)
        request = Request(device, axis, message_id, command)
        with self._lock:
            self.requests.append(request)
        self._event(f"request {line!r}")
        targets = sorted(self.axes) if device == 0 else [device] if device in self.axes else []
        replies = []
        for d in targets:
            if not checksum_ok:
                flag, data = "RJ", "BADCOMMAND"
            else:
                flag, data = self._execute(d, axis, command)
            with self._lock:
                status = "BUSY" if self.axes[d].busy(time.monotonic()) else "IDLE"
                warn = self.axes[d].warning()
            ident = f" {message_id:02d}" if message_id is not None else ""
            replies.append(f"@{d:02d} {axis}{ident} {flag} {status} {warn} {data}")
        return replies

    def _execute(self, device: int, axis_number: int, command: str) -> tuple[str, str]:
        """Run one command on one device; return (reply flag, reply data)."""
        if axis_number not in (0, 1):
            return "RJ", "BADAXIS"
        words = command.split()
        now = time.monotonic()
        with self._lock:
            axis = self.axes[device]
            if not words:
                return "OK", "0"
            word, args = words[0], words[1:]
            if word == "home" and not args:
                axis.home(now, self._homing_speed)
                return "OK", "0"
            if word in ("stop", "estop") and not args:
                axis.stop(now)
                return "OK", "0"
            if word == "move":
                return self._move(axis, args, now)
            if word == "get" and len(args) == 1:
                value = self._get(device, axis, args[0], now)
                return ("OK", value) if value is not None else ("RJ", "BADCOMMAND")
            if word == "set" and len(args) == 2:
                return self._set(device, args[0], args[1])
            if word == "warnings" and args in ([], ["clear"]):
                flags = [f for f in ("WR", "NI") if axis.warning() == f]
                if args == ["clear"]:
                    axis.interrupted = False
                return "OK", " ".join([f"{len(flags):02d}", *flags])
            return "RJ", "BADCOMMAND"

    def _move(self, axis: _Axis, args: list[str], now: float) -> tuple[str, str]:
        if len(args) == 1 and args[0] in ("min", "max"):
            target = 0 if args[0] == "min" else axis.travel_steps
        elif len(args) == 2 and args[0] in ("abs", "rel"):
            try:
                value = int(args[1])
            except ValueError:
                return "RJ", "BADDATA"
            target = value if args[0] == "abs" else round(axis.position(now)) + value
        else:
            return "RJ", "BADCOMMAND"
        if not axis.homed or not 0 <= target <= axis.travel_steps:
            return "RJ", "BADDATA"
        axis.move_to(target, now)
        return "OK", "0"

    def _get(self, device: int, axis: _Axis, name: str, now: float) -> str | None:
        values = {
            "pos": str(round(axis.position(now))),
            "comm.packet.size.max": "80",
            "limit.min": "0",
            "limit.max": str(axis.travel_steps),
            "maxspeed": str(round(axis.speed_steps_s * _NATIVE_SPEED_PER_STEP_S)),
            "system.axiscount": "1",
            "deviceid": str(_XLSM050A_DEVICE_ID),
            "comm.alert": "1" if self._alerts[device] else "0",
        }
        return values.get(name)

    def _set(self, device: int, name: str, value: str) -> tuple[str, str]:
        if name == "comm.alert" and value in ("0", "1"):
            self._alerts[device] = value == "1"
            return "OK", "0"
        if name == "comm.alert":
            return "RJ", "BADDATA"
        return "RJ", "BADCOMMAND"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``augur emulate zaber`` options to ``parser``."""
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument(
        "--port",
        type=int,
        default=55550,
        help="TCP port (default 55550, Zaber's chain port; 0 = any free)",
    )
    parser.add_argument("--devices", type=int, default=3, help="devices on the chain (1-99)")
    parser.add_argument("--homed", action="store_true", help="start with every axis homed")


def run(args: argparse.Namespace) -> int:
    """Serve the emulated chain until Ctrl-C; print what is served and every request."""
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port {args.port} is outside 0-65535")
    emulator = ZaberChainEmulator(
        args.host,
        args.port,
        n_devices=args.devices,
        homed=args.homed,
        on_event=lambda text: print(f"zaber-emulator: {text}", flush=True),
    )
    with emulator:
        print(
            f"zaber-emulator: {args.devices} X-LSM050A-like axes (devices 1-{args.devices}, "
            f"{DEFAULT_TRAVEL_M * 1e3:.1f} mm travel, {DEFAULT_MICROSTEP_M * 1e6} um/step) "
            f"on tcp://{args.host}:{emulator.port}; Ctrl-C stops",
            flush=True,
        )
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            print("zaber-emulator: stopped", flush=True)
    return 0


if __name__ == "__main__":
    import sys

    _parser = argparse.ArgumentParser(
        prog="python -m hardware.emulators.zaber",
        description="Emulated Zaber ASCII daisy chain over TCP",
    )
    add_arguments(_parser)
    try:
        sys.exit(run(_parser.parse_args()))
    except KeyboardInterrupt:
        sys.exit(0)
