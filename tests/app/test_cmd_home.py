"""Homing the stages: ``augur home`` and the dashboard button, against the Zaber emulator.

Homing is motion. Without ``--allow-motion`` nothing may reach the chain from ``augur
home`` (it refuses before connecting), and no motion command from the dashboard; with it,
every axis is homed and the command waits for the reference.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import viser

from app.cli import main
from hardware.base import CalibrationSource, Homeable, MotionReporting, PoseSettable, TruePoseSource
from hardware.config import LabConfig, ZaberSpec
from hardware.emulators.zaber import ZaberChainEmulator
from hardware.live import LiveBackend
from hardware.sim import SimulatedBackend
from tests.app.conftest import plain_dashboard
from tests.hardware.emulator_process import wait_for


@pytest.fixture
def chain() -> Iterator[ZaberChainEmulator]:
    emulator = ZaberChainEmulator("127.0.0.1", 0, speed_m_s=0.05).start()
    yield emulator
    emulator.close()


def test_capabilities_are_declared_by_type() -> None:
    # The protocols are checked on the classes: what each backend offers is in its type.
    assert issubclass(SimulatedBackend, PoseSettable)
    assert issubclass(SimulatedBackend, TruePoseSource)
    assert issubclass(SimulatedBackend, MotionReporting)
    assert not issubclass(SimulatedBackend, Homeable)
    assert not issubclass(SimulatedBackend, CalibrationSource)
    assert issubclass(LiveBackend, Homeable)
    assert issubclass(LiveBackend, CalibrationSource)
    assert not issubclass(LiveBackend, PoseSettable)
    assert not issubclass(LiveBackend, TruePoseSource)


@pytest.mark.emulator
def test_home_without_allow_motion_sends_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    events: list[str] = []
    with ZaberChainEmulator("127.0.0.1", 0, on_event=events.append) as chain:
        status = main(["home", "--zaber", f"tcp://127.0.0.1:{chain.port}"])
        err = capsys.readouterr().err
        assert status == 2
        assert "give --allow-motion" in err and "nothing was sent" in err
        assert chain.requests == [] and events == []  # not even a connection


@pytest.mark.emulator
def test_home_with_allow_motion_homes_every_axis(
    chain: ZaberChainEmulator, capsys: pytest.CaptureFixture[str]
) -> None:
    assert all(not axis.homed for axis in chain.axes.values())
    status = main(
        ["home", "--zaber", f"tcp://127.0.0.1:{chain.port}", "--allow-motion", "--timeout", "10"]
    )
    out = capsys.readouterr().out
    assert status == 0, out
    assert "stages homed: x 0.0000 mm, y 0.0000 mm, z 0.0000 mm" in out
    homes = [(r.device, r.command) for r in chain.motion_requests()]
    assert homes == [(1, "home"), (2, "home"), (3, "home")]
    assert all(axis.homed for axis in chain.axes.values())


@pytest.mark.emulator
def test_home_needs_stages(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["home", "--allow-motion", "--ur-host", "127.0.0.1"]) == 2
    assert "no Zaber stages configured" in capsys.readouterr().err


@pytest.mark.emulator
@pytest.mark.parametrize("allow_motion", [False, True], ids=["read-only", "allow-motion"])
def test_dashboard_home_button(
    chain: ZaberChainEmulator, tmp_path: Path, allow_motion: bool
) -> None:
    config = LabConfig(zaber=ZaberSpec("tcp", "127.0.0.1", chain.port))
    backend = LiveBackend(config, allow_motion=allow_motion)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = plain_dashboard(server, backend, tmp_path, live=True, allow_motion=allow_motion)
    try:
        wait_for(lambda: backend.state().stage_m is not None, 5.0, "stages connected")
        # The button exists only with --allow-motion; the panel refuses a forged press too.
        assert (dash.machine.home_button is not None) == allow_motion
        dash.machine.home()
        if allow_motion:
            assert dash.machine.message == "homing the stages"
            wait_for(lambda: backend.stages_homed() is True, 5.0, "homed")
            assert [r.command for r in chain.motion_requests()] == ["home"] * 3
        else:
            assert "without --allow-motion" in dash.machine.message
            assert chain.motion_requests() == []
    finally:
        dash.close()
        server.stop()
        backend.close()
