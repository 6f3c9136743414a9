"""The machine panel on a live backend: read-only mirrored sliders, lost devices, STOP, motion."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from app.dashboard.app import Dashboard
from app.dashboard.machine import STALE_S, status_markdown
from hardware.base import Backend, DeviceHealth, MachineState, MotionNotAllowedError
from tests.app.conftest import LINEAR, plain_dashboard


class FakeLiveBackend:
    """A Backend whose readings the test sets; records stop and move calls."""

    name = "fake live UR5 + stages"

    def __init__(self, motion_allowed: bool) -> None:
        self.motion_allowed = motion_allowed
        self.stops = 0
        self.moves: list[tuple[np.ndarray, np.ndarray]] = []
        self._lock = threading.Lock()
        self.set_reading(
            np.radians([5.0, -60.0, 90.0, -120.0, -90.0, 0.0]), np.array([0.010, 0.020, 0.030])
        )

    def set_reading(
        self,
        joints_rad: np.ndarray | None,
        stage_m: np.ndarray | None,
        connected: bool = True,
        age_s: float = 0.0,
    ) -> None:
        now = time.monotonic() - age_s
        devices = (
            DeviceHealth("UR5 (fake)", connected, now, "ok" if connected else "no reply"),
            DeviceHealth("Zaber (fake)", True, now, "ok"),
        )
        with self._lock:
            self._state = MachineState(joints_rad, stage_m, now, now, devices)

    def state(self) -> MachineState:
        with self._lock:
            return self._state

    def move_to(self, joints_rad: np.ndarray, stage_m: np.ndarray) -> None:
        if not self.motion_allowed:
            raise MotionNotAllowedError("motion not allowed")
        self.moves.append((np.asarray(joints_rad), np.asarray(stage_m)))

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        pass


@pytest.fixture(params=[False, True], ids=["read-only", "allow-motion"])
def live(
    request: pytest.FixtureRequest, tmp_path: Path
) -> Iterator[tuple[Dashboard, FakeLiveBackend]]:
    backend = FakeLiveBackend(motion_allowed=request.param)
    assert isinstance(backend, Backend)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = plain_dashboard(server, backend, tmp_path, live=True, allow_motion=request.param)
    dash.machine.close()  # the test drives the polls itself
    yield dash, backend
    dash.close()
    server.stop()


def test_status_names_disconnected_and_stale_devices() -> None:
    now = time.monotonic()
    state = MachineState(
        None,
        None,
        None,
        None,
        (
            DeviceHealth("UR5", False, now - 1.0, "connection refused"),
            DeviceHealth("Zaber", True, now - 2 * STALE_S, "ok"),
            DeviceHealth("tracker", True, now, "ok"),
        ),
    )
    text = status_markdown(state, now, "live")
    assert "UR5: ✗ **disconnected** — connection refused" in text
    assert "Zaber: ⚠ **stale**" in text
    assert "tracker: ✓ ok" in text


def test_live_sliders_mirror_the_machine_and_a_lost_device_shows_at_once(
    live: tuple[Dashboard, FakeLiveBackend],
) -> None:
    dash, backend = live
    assert all(h.disabled for h in (*dash.controls.joints, *dash.controls.stage))
    dash.machine.poll_once()
    assert dash.wait_idle(30.0)
    assert dash.shown is not None
    np.testing.assert_allclose(
        dash.shown.computed.settings.joints_deg, [5.0, -60.0, 90.0, -120.0, -90.0, 0.0], atol=1e-9
    )
    np.testing.assert_allclose(dash.shown.computed.settings.stage_mm, [10.0, 20.0, 30.0])
    assert dash.controls.stage[2].value == pytest.approx(30.0)

    backend.set_reading(None, None, connected=False)
    dash.machine.poll_once()
    assert "disconnected" in dash.machine.status.content
    assert dash.machine.stop_button.visible  # STOP exists in every mode
    dash.machine.stop()
    assert backend.stops == 1
    dash.machine.poll_once()
    assert "STOP sent" in dash.machine.status.content


def test_motion_button_only_with_allow_motion(live: tuple[Dashboard, FakeLiveBackend]) -> None:
    dash, backend = live
    if not backend.motion_allowed:
        assert dash.machine.move_button is None and dash.machine.edit_target is None
        return
    assert dash.machine.edit_target is not None
    dash.machine.edit_target.value = True
    assert not any(h.disabled for h in dash.controls.joints)
    dash.controls.joints[0].value = 12.0
    dash.machine.move()
    joints, stage = backend.moves[-1]
    assert np.degrees(joints[0]) == pytest.approx(12.0)
    np.testing.assert_allclose(stage * 1e3, LINEAR.stage_mm)


class FakeCalibratedBackend(FakeLiveBackend):
    """A live backend that also publishes a UR calibration: theta offset on joint 1."""

    dtheta1 = 0.01

    def read_ur_calibration(self):
        from hardware.ur_calibration import UrCalibration
        from kinematics.robots import robot_dh

        nominal = robot_dh("ur5")
        return UrCalibration(
            delta_theta=np.array([self.dtheta1, 0, 0, 0, 0, 0.0]),
            a=nominal.a,
            d=nominal.d,
            alpha=nominal.alpha,
        )


def test_switching_between_simulation_and_live_and_the_controller_dh(tmp_path: Path) -> None:
    from hardware.sim import SimulatedBackend

    opened: list[str] = []
    closed: list[object] = []

    def opener(kind: str) -> Backend:
        opened.append(kind)
        backend = (
            FakeCalibratedBackend(motion_allowed=True)
            if kind == "live"
            else SimulatedBackend(seed=1)
        )
        real_close = backend.close

        def close(b: Backend = backend) -> None:
            closed.append(b)
            real_close()

        backend.close = close  # type: ignore[method-assign]
        return backend

    sim = opener("sim")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = plain_dashboard(
        server, sim, tmp_path, live=False, allow_motion=True, open_backend=opener
    )
    dash.machine.close()
    try:
        assert dash.machine.switch is not None and not dash.machine.move_button.visible
        assert not any(h.disabled for h in dash.controls.joints)
        dash.machine.switch.value = "live hardware"  # as a browser would
        assert opened == ["sim", "live"] and closed == [sim]
        assert dash.machine.live and dash.machine.move_button.visible
        assert all(h.disabled for h in dash.controls.joints)
        dash.machine.poll_once()
        assert dash.wait_idle(30.0) and dash.shown is not None
        nominal = np.array(dash.shown.computed.result.nominal_position_m)
        assert dash.shown.computed.result.robot == "ur5"
        # The controller's table: joint 1's theta offset turns the point about base z.
        dash.machine.dh.value = "controller calibration"
        assert dash.wait_idle(30.0)
        result = dash.shown.computed.result
        assert result.robot == "ur5 (controller calibration)"
        assert "controller calibration" in dash.summary.content
        c, s = np.cos(FakeCalibratedBackend.dtheta1), np.sin(FakeCalibratedBackend.dtheta1)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        np.testing.assert_allclose(result.nominal_position_m, rz @ nominal, atol=1e-12)
        # Back to the simulation: the live backend is stopped (motion was allowed), closed,
        # and the nominal table is used again.
        live_backend = dash.backend
        dash.machine.switch.value = "simulated"
        assert dash.wait_idle(30.0)
        assert live_backend.stops == 1 and closed[-1] is live_backend
        assert not dash.machine.live and dash.shown.computed.result.robot == "ur5"
        assert not any(h.disabled for h in dash.controls.joints)
    finally:
        dash.close()
        dash.backend.close()  # the simulation switched back to streams until closed
        server.stop()


def test_a_live_backend_that_cannot_open_is_shown_and_the_simulation_stays(
    tmp_path: Path,
) -> None:
    from hardware.base import BackendError
    from hardware.sim import SimulatedBackend

    def opener(kind: str) -> Backend:
        if kind == "live":
            raise BackendError("127.0.0.9: RTDE: connection refused")
        return SimulatedBackend(seed=1)

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    sim = opener("sim")
    dash = plain_dashboard(server, sim, tmp_path, open_backend=opener)
    dash.machine.close()
    try:
        dash.machine.switch.value = "live hardware"
        assert dash.backend is sim and not dash.machine.live
        assert dash.machine.switch.value == "simulated"
        dash.machine.poll_once()
        assert "cannot open the live backend" in dash.machine.status.content
        assert "connection refused" in dash.machine.status.content
    finally:
        dash.close()
        sim.close()  # the caller's, as in ``augur serve``: its thread streams until closed
        server.stop()


def test_a_live_arm_without_stages_mirrors_the_joints_only(tmp_path: Path) -> None:
    backend = FakeLiveBackend(motion_allowed=False)
    backend.set_reading(np.radians([7.0, -60.0, 90.0, -120.0, -90.0, 0.0]), None)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = plain_dashboard(server, backend, tmp_path, live=True)
    dash.machine.close()
    try:
        dash.machine.poll_once()
        assert dash.wait_idle(30.0) and dash.shown is not None
        assert dash.shown.computed.settings.joints_deg[0] == pytest.approx(7.0)
        assert dash.shown.computed.settings.stage_mm == LINEAR.stage_mm
    finally:
        dash.close()
        server.stop()


def test_a_simulation_that_stops_is_shown_lost_and_the_sliders_still_analyse(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hardware.sim import SimulatedBackend
    from tests.hardware.faults import stop_with_a_fault

    sim = SimulatedBackend(seed=3)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = plain_dashboard(server, sim, tmp_path, live=False)
    dash.machine.close()
    try:
        assert dash.wait_idle(30.0)
        stop_with_a_fault(sim, monkeypatch)
        dash.machine.poll_once()
        assert "**disconnected** — the simulation stopped: ZeroDivisionError" in (
            dash.machine.status.content
        )
        # The analysis is the model's, not the machine's: a slider change is still analysed.
        moved = LINEAR.replace(joints_deg=(12.0, -60.0, 90.0, -120.0, -90.0, 0.0))
        dash.apply_settings(moved)
        assert dash.wait_idle(30.0) and dash.shown is not None
        assert dash.shown.computed.settings.joints_deg[0] == 12.0
    finally:
        dash.close()
        sim.close()
        server.stop()
