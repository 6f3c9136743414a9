"""Zaber X-LSM050A stages (x, y, z) through ``zaber_motion``, over serial or TCP.

The only module that imports ``zaber_motion``. Works without Zaber's online device
database: devices are detected with ``identify_devices=False`` and every position is
exchanged in native units (microsteps), converted here with the configured microstep size.
Calls that need identification (anything taking ``Units.*``) are avoided on purpose: they
fail offline and a Go panic inside the library would abort the whole process.

A poll thread reads the three positions (one ``get pos`` round trip per axis, whose reply
also carries the BUSY/IDLE status and the warning flag), detects a lost connection and
reconnects with backoff. Homing happens only on an explicit :meth:`ZaberStages.home`.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from zaber_motion import exceptions as zm_exc
from zaber_motion.ascii import Connection, Device, Response

from hardware.base import (
    BackendError,
    DeviceHealth,
    MotionNotAllowedError,
    poll_with_backoff,
    wait_for_reading,
)
from hardware.config import AxisAddress, ZaberSpec
from hardware.limits import STAGE_AXES, as_limits, check_stage

# Requests time out after this long, so a silent chain is reported within a second.
_REQUEST_TIMEOUT_MS = 500
_DETECT_TIMEOUT_MS = 250
# Poll period: 20 Hz is plenty for a display and keeps the chain mostly idle.
_POLL_PERIOD_S = 0.05
# A reading older than this is stale: ten missed polls, or one request timeout plus margin.
STALE_AFTER_S = 0.75

T = TypeVar("T")


@dataclass(frozen=True)
class StageReading:
    """One poll of the three axes.

    Attributes:
        position_m: Shape (3,), x, y, z positions in m (native microsteps * microstep).
        busy: Per axis, whether it reported BUSY.
        homed: Per axis, whether it has a reference position (no ``WR`` warning).
        time_s: ``time.monotonic()`` when the poll completed.
    """

    position_m: NDArray[np.float64]
    busy: tuple[bool, bool, bool]
    homed: tuple[bool, bool, bool]
    time_s: float


def _describe(exc: zm_exc.MotionLibException) -> str:
    """Return the library message of ``exc`` on one line, without the class name."""
    text = " ".join(str(exc).split())
    prefix = f"{type(exc).__name__}: "
    return text[len(prefix) :] if text.startswith(prefix) else text


# The one table from zaber-motion's exceptions to what the user is told, most specific
# first (BadData and BadCommand are CommandFailed; SerialPortBusy is ConnectionFailed).
# An exception not listed is still reported, with its class name: see ``failure``.
_FAILURES: tuple[tuple[type[zm_exc.MotionLibException], str], ...] = (
    (zm_exc.BadDataException, "device refused the value (BADDATA)"),
    (zm_exc.BadCommandException, "device refused the command (BADCOMMAND)"),
    (zm_exc.CommandFailedException, "device rejected the command"),
    (zm_exc.RequestTimeoutException, "no answer from the chain"),
    (zm_exc.SerialPortBusyException, "serial port is busy"),
    (zm_exc.ConnectionClosedException, "connection closed"),
    (zm_exc.ConnectionFailedException, "connection failed"),
    (zm_exc.NoDeviceFoundException, "no Zaber device answered"),
    (zm_exc.InvalidResponseException, "garbled reply"),
    (zm_exc.OsFailedException, "the operating system refused"),
)


def failure(exc: zm_exc.MotionLibException) -> str:
    """Return one line saying what ``exc`` means, with the library's own message."""
    for kind, meaning in _FAILURES:
        if isinstance(exc, kind):
            return f"{meaning}: {_describe(exc)}"
    return f"{type(exc).__name__}: {_describe(exc)}"


class ZaberStages:
    """Three stage axes on a Zaber chain, polled in the background.

    Args:
        spec: Serial port or TCP address of the chain.
        axes: Chain address of stage x, y, z.
        microstep_m: Length of one native unit, m (X-LSM050A: 0.047625e-6).
        travel_m: Shape (3, 2), allowed [lower, upper] per axis, m.
        allow_motion: Whether :meth:`move_to` and :meth:`home` may send anything.
    """

    def __init__(
        self,
        spec: ZaberSpec,
        axes: tuple[AxisAddress, AxisAddress, AxisAddress],
        microstep_m: float,
        travel_m: ArrayLike,
        allow_motion: bool,
    ) -> None:
        if not 0.0 < microstep_m < 1e-3:
            raise ValueError(f"microstep_m must be in (0, 1e-3) m, got {microstep_m}")
        self.spec = spec
        self.axes = axes
        self.microstep_m = float(microstep_m)
        self.travel_m = as_limits(travel_m, 3, "stage travel")
        self.allow_motion = allow_motion
        self.name = f"Zaber stages ({spec})"
        self._lock = threading.Lock()
        self._connection: Connection | None = None
        self._devices: dict[int, Device] = {}
        self._reading: StageReading | None = None
        self._connected = False
        self._message = "connecting"
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="augur-zaber", daemon=True)
        self._thread.start()

    # --- public ---------------------------------------------------------------------------

    def reading(self) -> StageReading | None:
        """Return the latest poll if connected and fresh, else None (never a stale value)."""
        with self._lock:
            reading = self._reading if self._connected else None
        if reading is None or time.monotonic() - reading.time_s > STALE_AFTER_S:
            return None
        return reading

    def health(self) -> DeviceHealth:
        """Return whether the chain answers now, when it last did, and why not."""
        with self._lock:
            last = self._reading.time_s if self._reading is not None else None
            connected, message = self._connected, self._message
        age = None if last is None else time.monotonic() - last
        if connected and age is not None and age > STALE_AFTER_S:
            connected, message = False, f"no position reading for {age:.1f} s"
        elif not connected and age is not None:
            message = f"{message} (last reading {age:.1f} s ago)"
        return DeviceHealth(self.name, connected, last, message)

    def wait_connected(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` for the first reading; return whether one arrived."""
        return wait_for_reading(self.reading, timeout_s)

    def move_to(self, stage_m: ArrayLike) -> None:
        """Start absolute moves of x, y, z to ``stage_m`` (m); returns without waiting.

        Raises:
            MotionNotAllowedError: Motion was not allowed when the backend was opened;
                nothing is sent.
            ValueError: A target is NaN or outside the travel; nothing is sent.
            BackendError: The chain is not connected, an axis is not homed, or a device
                refused the move (every axis is then stopped).
        """
        if not self.allow_motion:
            raise MotionNotAllowedError(
                f"{self.name}: motion was not allowed (start with motion enabled to move)"
            )
        target = check_stage(stage_m, self.travel_m)
        steps = [round(float(v) / self.microstep_m) for v in target]
        reading = self.reading()
        if reading is None:
            raise BackendError(f"{self.name}: not connected; cannot move")
        unhomed = [a for a, h in zip(STAGE_AXES, reading.homed, strict=True) if not h]
        if unhomed:
            raise BackendError(
                f"{self.name}: stage {', '.join(unhomed)} not homed (WR warning); "
                "home the stages before an absolute move"
            )
        for name, address, n in zip(STAGE_AXES, self.axes, steps, strict=True):
            axis = self._device(address.device).get_axis(address.axis)
            self._call(
                f"move stage {name} to {n} microsteps ({n * self.microstep_m * 1e3:.4f} mm)",
                functools.partial(axis.move_absolute, n, wait_until_idle=False),
                stop_on_error=True,
            )

    def home(self) -> None:
        """Start homing x, y, z (explicit request only); returns without waiting.

        Raises:
            MotionNotAllowedError: Motion was not allowed; nothing is sent.
            BackendError: The chain is not connected or a device refused.
        """
        if not self.allow_motion:
            raise MotionNotAllowedError(f"{self.name}: motion was not allowed; not homing")
        for name, address in zip(STAGE_AXES, self.axes, strict=True):
            axis = self._device(address.device).get_axis(address.axis)
            self._call(
                f"home stage {name}",
                functools.partial(axis.home, wait_until_idle=False),
                stop_on_error=True,
            )

    def stop(self) -> None:
        """Stop every device on the chain now, then confirm it axis by axis (always allowed).

        A broadcast ``stop`` that waits for no reply reaches every device at once; then each
        stage axis is sent its own ``stop``, whose reply confirms it. (``stop_all`` would
        wait a whole request timeout, 0.5 s, collecting broadcast replies.)

        Raises:
            BackendError: The chain is not connected or an axis did not confirm the stop.
        """
        with self._lock:
            connection = self._connection
        if connection is None:
            raise BackendError(f"{self.name}: not connected; stop not sent")
        self._call("stop all axes", lambda: connection.generic_command_no_response("stop"))
        for name, address in zip(STAGE_AXES, self.axes, strict=True):
            self._call(
                f"stop stage {name}",
                functools.partial(
                    connection.generic_command, "stop", device=address.device, axis=address.axis
                ),
            )

    def close(self) -> None:
        """Stop polling and close the connection; safe to call more than once."""
        self._closing.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=3.0)
        self._disconnect("closed")

    # --- internals ------------------------------------------------------------------------

    def _device(self, address: int) -> Device:
        with self._lock:
            device = self._devices.get(address)
        if device is None:
            raise BackendError(f"{self.name}: not connected (device {address} unknown)")
        return device

    def _call(self, what: str, fn: Callable[[], T], stop_on_error: bool = False) -> T:
        """Run one library call, turning every library exception into a clear BackendError."""
        try:
            return fn()
        except zm_exc.MotionLibException as exc:
            if stop_on_error:
                self._stop_quietly()
            raise BackendError(f"{self.name}: {what}: {failure(exc)}") from exc

    def _stop_quietly(self) -> None:
        """Best-effort stop after a refused move, so no axis is left half-commanded."""
        try:
            self.stop()
        except BackendError:
            pass  # the original failure is what the caller is told about

    def _connect(self) -> None:
        """Open the chain and detect devices; raises BackendError with the reason."""
        spec = self.spec
        try:
            if spec.kind == "tcp":
                assert spec.port is not None
                connection = Connection.open_tcp(spec.target, spec.port)
            else:
                connection = Connection.open_serial_port(spec.target)
        except zm_exc.MotionLibException as exc:
            raise BackendError(f"cannot open {spec}: {failure(exc)}") from exc
        try:
            # Detection waits one timeout for broadcast replies; devices on the chain
            # answer within milliseconds, so a shorter wait keeps (re)connection quick.
            connection.default_request_timeout = _DETECT_TIMEOUT_MS
            found = connection.detect_devices(identify_devices=False)
            connection.default_request_timeout = _REQUEST_TIMEOUT_MS
        except zm_exc.MotionLibException as exc:
            _close_quietly(connection)
            raise BackendError(f"{spec}: {failure(exc)}") from exc
        devices = {d.device_address: d for d in found}
        missing = [
            f"stage {n} (device {a.device})"
            for n, a in zip(STAGE_AXES, self.axes, strict=True)
            if a.device not in devices
        ]
        if missing:
            connection.close()
            raise BackendError(
                f"{', '.join(missing)} not on the chain at {spec}; found devices "
                f"{sorted(devices) or 'none'} (check [zaber.axes] in the configuration)"
            )
        with self._lock:
            self._connection, self._devices = connection, devices

    def _disconnect(self, message: str) -> None:
        with self._lock:
            connection, self._connection, self._devices = self._connection, None, {}
            self._connected = False
            self._message = message
        if connection is not None:
            _close_quietly(connection)

    def _poll_once(self) -> StageReading:
        positions, busy, homed = [], [], []
        with self._lock:
            connection = self._connection
        if connection is None:
            raise BackendError("not connected")
        for address in self.axes:
            reply: Response = connection.generic_command(
                "get pos", device=address.device, axis=address.axis
            )
            positions.append(float(reply.data) * self.microstep_m)
            busy.append(reply.status == "BUSY")
            # The reply shows only the highest-priority warning; WR (no reference) outranks
            # NI (interrupted move), so a WR-free reply means the axis is homed.
            homed.append(reply.warning_flag != "WR")
        return StageReading(
            np.array(positions),
            (busy[0], busy[1], busy[2]),
            (homed[0], homed[1], homed[2]),
            time.monotonic(),
        )

    def _run(self) -> None:
        poll_with_backoff(self._closing, self._connect, self._poll, self._disconnect)

    def _poll(self) -> str | None:
        """Poll until the chain fails; return why (None when closing)."""
        while not self._closing.is_set():
            try:
                reading = self._poll_once()
            except zm_exc.MotionLibException as exc:
                # Any library failure: reconnect rather than let the poll die.
                return f"{self.spec}: {failure(exc)}"
            except ValueError as exc:
                return f"{self.spec}: position reply is not a number: {exc}"
            except BackendError as exc:
                return f"{self.spec}: {exc}"
            unhomed = [a for a, h in zip(STAGE_AXES, reading.homed, strict=True) if not h]
            with self._lock:
                self._reading = reading
                self._connected = True
                self._message = "connected" + (
                    f"; not homed: {', '.join(unhomed)}" if unhomed else ""
                )
            self._closing.wait(_POLL_PERIOD_S)
        return None


def _close_quietly(connection: Connection) -> None:
    try:
        connection.close()
    except zm_exc.MotionLibException:
        pass  # already closed by the other side: nothing left to release
