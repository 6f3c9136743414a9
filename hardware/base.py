"""The one backend interface the dashboard and the command line talk to.

A backend reports the machine state (six UR joint angles, three stage positions, when
each was last read, and the health of each device) and, where the operator allowed it
when starting the server, accepts bounded motion commands and a stop.

Units are SI: joint angles in rad, stage positions in m, times in s from
``time.monotonic()``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from hardware.ur_calibration import UrCalibration


class MotionNotAllowedError(RuntimeError):
    """Raised when a motion command reaches a backend that was not allowed to move."""


class BackendError(RuntimeError):
    """Raised when a backend cannot reach or talk to its device; the message says which."""


def wait_for_reading(read: Callable[[], object | None], timeout_s: float) -> bool:
    """Poll ``read`` every 10 ms for up to ``timeout_s``; return whether it gave a reading."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if read() is not None:
            return True
        time.sleep(0.01)
    return read() is not None


# Reconnection backoff of every device poll thread: first retry soon, then no more often
# than every 2 s, so an unplugged device neither floods the network nor waits long.
BACKOFF_FIRST_S = 0.2
BACKOFF_MAX_S = 2.0


def poll_with_backoff(
    closing: threading.Event,
    connect: Callable[[], None],
    poll: Callable[[], str | None],
    drop: Callable[[str], None],
) -> None:
    """Run a device's connect-poll-reconnect loop until ``closing`` is set.

    The one loop behind every backend's poll thread. ``connect`` opens the device or
    raises ``BackendError``; ``poll`` reads until the connection is lost and returns why
    (None when closing); ``drop`` forgets the connection and records the reason shown to
    the user. A failed connect is retried after a backoff that doubles from
    ``BACKOFF_FIRST_S`` up to ``BACKOFF_MAX_S`` and starts again after a good connection.
    """
    backoff = BACKOFF_FIRST_S
    while not closing.is_set():
        try:
            connect()
        except BackendError as exc:
            drop(str(exc))
            closing.wait(backoff)
            backoff = min(2.0 * backoff, BACKOFF_MAX_S)
            continue
        backoff = BACKOFF_FIRST_S
        why = poll()
        if why is None:
            return
        drop(why)


@dataclass(frozen=True)
class DeviceHealth:
    """Health of one device behind a backend.

    Attributes:
        name: Device name shown to the user, e.g. ``"UR5 (RTDE 127.0.0.1)"``.
        connected: Whether the device answers now.
        last_update_s: ``time.monotonic()`` of the last good reading, None if never.
        message: Human-readable status or the last error.
    """

    name: str
    connected: bool
    last_update_s: float | None
    message: str


@dataclass(frozen=True)
class MachineState:
    """A snapshot of the augmented robot.

    Attributes:
        joints_rad: Shape (6,), UR joint angles in rad, None where the arm is not connected.
        stage_m: Shape (3,), stage x, y, z displacements in m, None where not connected.
        joints_time_s: ``time.monotonic()`` of the joint reading, None if never read.
        stage_time_s: ``time.monotonic()`` of the stage reading, None if never read.
        devices: Health of each device behind the backend.
    """

    joints_rad: NDArray[np.float64] | None
    stage_m: NDArray[np.float64] | None
    joints_time_s: float | None
    stage_time_s: float | None
    devices: tuple[DeviceHealth, ...]

    @property
    def healthy(self) -> bool:
        """Return True when every device is connected and both readings exist."""
        return (
            self.joints_rad is not None
            and self.stage_m is not None
            and all(d.connected for d in self.devices)
        )


@runtime_checkable
class Backend(Protocol):
    """What every backend (simulated, live UR + Zaber) offers.

    ``move_to`` and ``stop`` must be safe to call from any thread. ``move_to`` raises
    ``MotionNotAllowedError`` unless the backend was built with motion allowed, and
    ``ValueError`` for a target outside the joint limits or the stage travel; ``stop``
    always works, also when motion is not allowed.
    """

    name: str
    motion_allowed: bool

    def state(self) -> MachineState:
        """Return the latest machine state without blocking on the devices."""
        ...

    def move_to(self, joints_rad: NDArray[np.float64], stage_m: NDArray[np.float64]) -> None:
        """Start a bounded move to the given pose (rad, m)."""
        ...

    def stop(self) -> None:
        """Stop every axis now."""
        ...

    def close(self) -> None:
        """Release every connection and thread."""
        ...


# --- optional capabilities -----------------------------------------------------------------
# What only some backends offer, each as a small protocol checked with ``isinstance``: the
# caller asks "can this backend do X" of the type, never of an attribute name.


@runtime_checkable
class PoseSettable(Protocol):
    """A simulated machine that can be put at a pose instantly (the dashboard's sliders)."""

    def set_pose(self, joints_rad: ArrayLike, stage_m: ArrayLike) -> None:
        """Put the machine at joints (rad, (6,)) and stage (m, (3,)); ValueError if outside."""
        ...


@runtime_checkable
class TruePoseSource(Protocol):
    """A simulated machine that knows its error-free pose (what a tracker would observe)."""

    def true_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the error-free (joints rad (6,), stage m (3,))."""
        ...


@runtime_checkable
class MotionReporting(Protocol):
    """A backend that knows whether a commanded move is still in progress."""

    def is_moving(self) -> bool:
        """Return True while the machine has not reached its commanded target."""
        ...


@runtime_checkable
class CalibrationSource(Protocol):
    """A backend that can read the UR controller's calibrated DH parameters."""

    def read_ur_calibration(self) -> UrCalibration:
        """Return the controller's calibration; BackendError when it cannot be read."""
        ...


@runtime_checkable
class Homeable(Protocol):
    """A backend whose stages can be homed (referenced) on explicit request.

    ``home_stages`` raises ``MotionNotAllowedError`` unless motion was allowed, like
    ``move_to``: homing moves every stage to its end of travel.
    """

    def home_stages(self) -> None:
        """Start homing every stage; returns without waiting for the end."""
        ...

    def stages_homed(self) -> bool | None:
        """Return whether every stage has its reference now; None without a reading."""
        ...
