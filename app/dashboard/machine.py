"""The machine panel: backend status per device, STOP, and the live pose mirror.

The panel talks only to the ``hardware.base.Backend`` interface. A poll thread reads
``backend.state()`` at ``POLL_HZ``: it refreshes the per-device status (a lost device is
shown on the next poll, within 1 / POLL_HZ s) and, on a live backend, hands the measured
pose to the dashboard, whose pose sliders are then read-only mirrors. Motion controls
exist only when the server was started with motion allowed; STOP is always there and
always calls ``backend.stop()``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np
import viser
from numpy.typing import NDArray

from app.dashboard.handles import set_value
from app.dashboard.safety import on_stop, run_stop
from hardware.base import Backend, BackendError, Homeable, MachineState, MotionNotAllowedError

_LOG = logging.getLogger(__name__)

POLL_HZ = 10.0
"""Status and live-pose refresh rate (Hz); the issue asks for at least 10 Hz."""
STALE_S = 0.5
"""A reading older than this (s) is shown as stale: the device stopped answering."""


def status_markdown(state: MachineState, now: float, backend_name: str) -> str:
    """Return one status line per device for ``state`` at ``time.monotonic()`` ``now``."""
    lines = [f"**{backend_name}**"]
    for device in state.devices:
        age = None if device.last_update_s is None else now - device.last_update_s
        if not device.connected:
            mark = f"✗ **disconnected** — {device.message}"
        elif age is None:
            mark = "… no reading yet"
        elif age > STALE_S:
            mark = f"⚠ **stale**: last reading {age:.1f} s ago — {device.message}"
        else:
            mark = f"✓ {device.message}"
        lines.append(f"- {device.name}: {mark}")
    return "\n".join(lines)


def one_line(exc: BaseException, limit: int = 300) -> str:
    """Return an exception's message on one line, at most ``limit`` characters."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"


BACKEND_LABELS = {"sim": "simulated", "live": "live hardware"}
DH_LABELS = {"nominal": "nominal DH table", "controller": "controller calibration"}


class MachinePanel:
    """Status, STOP, the backend switch and (live) pose mirroring for one backend.

    Args:
        gui: ``server.gui``; the panel is added where the caller is building.
        backend: The backend.
        live: True for hardware (sliders mirror the machine), False for the simulation.
        allow_motion: Show the motion button (live only; the backend also enforces it).
        on_pose: Called from the poll thread with (joints rad (6,) or None, stage m (3,) or
            None) of a live reading that differs from the previous one; None where that
            device is not configured or not read.
        target: Returns the pose (joints rad, stage m) the motion button moves to.
        on_switch: Called with ``"sim"`` or ``"live"`` when the user picks a backend; None
            when the server has no live hardware configured (no switch is shown).
        on_dh: Called with ``"nominal"`` or ``"controller"`` when the user picks the DH
            model (shown while live).
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        backend: Backend,
        live: bool,
        allow_motion: bool,
        on_pose: Callable[[NDArray[np.float64] | None, NDArray[np.float64] | None], None],
        target: Callable[[], tuple[NDArray[np.float64], NDArray[np.float64]]],
        on_switch: Callable[[str], None] | None = None,
        on_dh: Callable[[str], None] | None = None,
    ) -> None:
        self.backend = backend
        self.live = live
        self.allow_motion = allow_motion
        self._on_pose = on_pose
        self._target = target
        self._last_pose: tuple[bytes, bytes] | None = None
        self.stop_button = gui.add_button(
            "STOP",
            color="red",
            icon=viser.Icon.HAND_STOP,
            hint="stop every axis now (always available)",
        )
        self.status = gui.add_markdown("")
        self.switch: viser.GuiDropdownHandle[str] | None = None
        if on_switch is not None:
            self.switch = gui.add_dropdown(
                "backend",
                tuple(BACKEND_LABELS.values()),
                initial_value=BACKEND_LABELS["live" if live else "sim"],
                hint="simulated machine, or the UR5 and stages given on the command line",
            )
            self.switch.on_update(lambda _e: on_switch(self.selected_kind()))
        self.dh: viser.GuiDropdownHandle[str] | None = None
        if on_dh is not None:
            self.dh = gui.add_dropdown(
                "DH model",
                tuple(DH_LABELS.values()),
                initial_value=DH_LABELS["nominal"],
                hint="the nominal UR table, or the one the controller publishes (port 30001)",
            )
            self.dh.on_update(lambda _e: on_dh(self.selected_dh()))
        self.edit_target: viser.GuiCheckboxHandle | None = None
        self.move_button: viser.GuiButtonHandle | None = None
        self.home_button: viser.GuiButtonHandle | None = None
        if allow_motion:
            self.edit_target = gui.add_checkbox(
                "edit target pose",
                False,
                hint="unlock the pose sliders as a target; the display stops mirroring",
            )
            self.move_button = gui.add_button(
                "Move machine to slider pose", color="orange", icon=viser.Icon.PLAYER_PLAY
            )
            self.move_button.on_click(lambda _e: self.move())
            self.home_button = gui.add_button(
                "Home stages",
                color="orange",
                icon=viser.Icon.HOME,
                hint="drive every Zaber stage to its home sensor (end of travel)",
            )
            self.home_button.on_click(lambda _e: self.home())
        on_stop(self.stop_button, self.stop)  # never queued behind other callbacks
        self.message = ""
        self._stop_unconfirmed = False
        self._stop_retrying = False
        self._show_live_controls()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="augur-machine", daemon=True)

    def selected_kind(self) -> str:
        """Return the backend kind picked in the switch (``"sim"`` or ``"live"``)."""
        label = str(self.switch.value) if self.switch is not None else ""
        return "live" if label == BACKEND_LABELS["live"] else "sim"

    def selected_dh(self) -> str:
        """Return the DH model picked (``"nominal"`` or ``"controller"``)."""
        label = str(self.dh.value) if self.dh is not None else ""
        return "controller" if label == DH_LABELS["controller"] else "nominal"

    def _show_live_controls(self) -> None:
        for handle in (self.edit_target, self.move_button, self.home_button, self.dh):
            if handle is not None:
                handle.visible = self.live
        if not self.live and self.edit_target is not None:
            set_value(self.edit_target, False)

    def set_backend(self, backend: Backend, live: bool) -> None:
        """Show ``backend`` from now on (after a switch); the caller closes the old one."""
        self.backend = backend
        self.live = live
        self._last_pose = None
        self.message = f"switched to the {BACKEND_LABELS['live' if live else 'sim']} backend"
        if not live:
            self.show_dh("nominal")
        self._show_live_controls()

    def show_backend(self, kind: str) -> None:
        """Show ``kind`` (``"sim"`` or ``"live"``) in the switch, e.g. after a failed switch."""
        if self.switch is not None:
            set_value(self.switch, BACKEND_LABELS[kind])

    def show_dh(self, choice: str) -> None:
        """Show ``choice`` (``"nominal"`` or ``"controller"``) as the DH model in use."""
        if self.dh is not None:
            set_value(self.dh, DH_LABELS[choice])

    def start(self) -> None:
        """Start polling the backend."""
        self._thread.start()

    @property
    def mirroring(self) -> bool:
        """Return True when the pose sliders follow the machine (live, not editing a target)."""
        return self.live and not (self.edit_target is not None and self.edit_target.value)

    def stop(self) -> None:
        """Stop every axis (always allowed) and say whether it was confirmed.

        An unconfirmed stop is sent again as soon as every device answers again; the
        warning stays until a stop is confirmed.
        """
        try:
            self.backend.stop()
        except BackendError as exc:
            self._stop_unconfirmed = True
            self.message = f"**STOP NOT CONFIRMED**: {one_line(exc)}"
        else:
            retried = self._stop_unconfirmed
            self._stop_unconfirmed = False
            self.message = "STOP sent" + (" again: the devices answer again" if retried else "")

    def _retry_stop(self) -> None:
        try:
            self.stop()
        finally:
            self._stop_retrying = False

    def move(self) -> None:
        """Send the target pose to the backend; a refusal is shown in one line."""
        try:
            joints, stage = self._target()
            self.backend.move_to(joints, stage)
        except (ValueError, RuntimeError) as exc:
            self.message = f"**move refused**: {one_line(exc)}"
        else:
            self.message = "moving to the slider pose"

    def home(self) -> None:
        """Home the stages: only with motion allowed and on a backend that has stages."""
        backend = self.backend
        if not self.allow_motion:
            self.message = "**home refused**: the server was started without --allow-motion"
            return
        if not isinstance(backend, Homeable):
            self.message = f"**home refused**: {backend.name} has no stages to home"
            return
        try:
            backend.home_stages()
        except (MotionNotAllowedError, BackendError) as exc:
            self.message = f"**home refused**: {one_line(exc)}"
        else:
            self.message = "homing the stages"

    def poll_once(self) -> MachineState:
        """Read the backend once, refresh the status and forward a changed live pose."""
        backend = self.backend
        state = backend.state()
        text = status_markdown(state, time.monotonic(), backend.name)
        lost = [d.name for d in state.devices if not d.connected]
        if self.mirroring and lost:
            text += (
                f"\n\n⚠ **not read: {', '.join(lost)}**: the sliders and results show "
                "the last known pose of that device."
            )
        answering = bool(state.devices) and all(d.connected for d in state.devices)
        if self._stop_unconfirmed and answering and not self._stop_retrying:
            self._stop_retrying = True
            run_stop(self._retry_stop)
        if self.message:
            text += f"\n\n{self.message}"
        if self.status.content != text:
            self.status.content = text
        joints = state.joints_rad
        stage = state.stage_m
        if self.mirroring and (joints is not None or stage is not None):
            key = (
                b"" if joints is None else joints.tobytes(),
                b"" if stage is None else stage.tobytes(),
            )
            if key != self._last_pose:
                self._last_pose = key
                self._on_pose(joints, stage)
        return state

    def _run(self) -> None:
        period = 1.0 / POLL_HZ
        while not self._closing.wait(period):
            try:
                self.poll_once()
            except Exception:
                # Keep polling: STOP and the status line must survive one bad reading.
                _LOG.exception("reading the backend failed")

    def close(self) -> None:
        """Stop polling."""
        self._closing.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
