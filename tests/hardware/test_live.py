"""LiveBackend (UR + Zaber), the backend factory and ``augur status`` on the emulators."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

import numpy as np
import pytest

from app.cli import status as cmd_status
from hardware.base import Backend, BackendError, MotionNotAllowedError
from hardware.config import LabConfig, ZaberSpec
from hardware.emulators.zaber import ZaberChainEmulator
from hardware.factory import open_backend
from hardware.live import LiveBackend
from hardware.sim import SimulatedBackend
from tests.hardware.emulator_process import (
    UrEmulatorProcess,
    stages_homed,
    start_ur_emulator,
    unused_ur_host,
    wait_for,
)

pytestmark = pytest.mark.emulator

Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])


@pytest.fixture
def ur() -> Iterator[UrEmulatorProcess]:
    process = start_ur_emulator()
    yield process
    process.kill()


@pytest.fixture
def chain() -> Iterator[ZaberChainEmulator]:
    emulator = ZaberChainEmulator("127.0.0.1", 0, speed_m_s=0.05).start()
    yield emulator
    emulator.close()


def _config(ur_host: str | None, zaber_port: int | None) -> LabConfig:
    return LabConfig(
        ur_host=ur_host,
        zaber=None if zaber_port is None else ZaberSpec("tcp", "127.0.0.1", zaber_port),
        joint_speed_rad_s=1.0,
        joint_acceleration_rad_s2=8.0,
    )


def _wait_healthy(backend: LiveBackend) -> None:
    wait_for(lambda: backend.state().healthy, 5.0, "both devices connected")


def test_without_allow_motion_nothing_moves_and_stop_reaches_both(
    ur: UrEmulatorProcess, chain: ZaberChainEmulator
) -> None:
    backend = open_backend("live", _config(ur.host, chain.port), allow_motion=False)
    try:
        assert isinstance(backend, LiveBackend) and isinstance(backend, Backend)
        assert backend.motion_allowed is False
        _wait_healthy(backend)
        with pytest.raises(MotionNotAllowedError):
            backend.move_to(Q0 + 0.1, np.array([0.01, 0.01, 0.01]))
        with pytest.raises(MotionNotAllowedError):
            backend.home_stages()
        backend.stop()
        wait_for(lambda: bool(ur.events("dashboard: stop")), 2.0, "UR stop")
        assert any(r.command == "stop" for r in chain.requests)
        assert ur.events("rtde: movej") == [] and ur.events("script:") == []
        assert chain.motion_requests() == []
        state = backend.state()
        np.testing.assert_array_equal(state.joints_rad, Q0)
        np.testing.assert_array_equal(state.stage_m, [0.0, 0.0, 0.0])
    finally:
        backend.close()


def test_moves_both_devices_when_allowed(ur: UrEmulatorProcess, chain: ZaberChainEmulator) -> None:
    with LiveBackend(_config(ur.host, chain.port), allow_motion=True) as backend:
        _wait_healthy(backend)
        wait_for(lambda: backend.arm is not None and backend.arm.motion_ready(), 5.0, "script")
        q, s = Q0 + 0.1, np.array([0.005, 0.01, 0.002])
        with pytest.raises(BackendError, match="not homed"):
            backend.move_to(q, s)
        assert ur.events("rtde: movej") == []  # nothing sent while a device was not ready
        backend.home_stages()
        wait_for(lambda: stages_homed(backend), 3.0, "homing")
        backend.move_to(q, s)

        def arrived() -> bool:
            state = backend.state()
            return (
                state.joints_rad is not None
                and state.stage_m is not None
                and np.allclose(state.joints_rad, q, atol=1e-12)
                and np.allclose(state.stage_m, s, atol=0.047625e-6 / 2)
            )

        wait_for(arrived, 3.0, "both devices at the target")
        with pytest.raises(ValueError, match="stage x target"):
            backend.move_to(q, np.array([0.06, 0.0, 0.0]))
        assert len(ur.events("rtde: movej")) == 1  # the refused target sent nothing


def test_one_device_alone_and_neither_configured(chain: ZaberChainEmulator) -> None:
    with LiveBackend(_config(None, chain.port), allow_motion=False) as backend:
        assert backend.arm is None
        wait_for(lambda: backend.state().stage_m is not None, 5.0, "stages")
        state = backend.state()
        assert state.joints_rad is None and len(state.devices) == 1
    with pytest.raises(ValueError, match="no hardware configured"):
        open_backend("live", LabConfig(), allow_motion=False)


def test_factory_opens_the_simulation_with_the_configured_limits() -> None:
    config = LabConfig(joint_limits_rad=((-1.0, 1.0),) * 6, stage_travel_m=((0.0, 0.02),) * 3)
    backend = open_backend("sim", config, allow_motion=False)
    try:
        assert isinstance(backend, SimulatedBackend)
        assert backend.motion_allowed  # the simulation moves nothing real
        with pytest.raises(ValueError, match=r"\[0, 0\.02\] m"):
            backend.move_to(np.zeros(6), np.array([0.03, 0.0, 0.0]))
    finally:
        backend.close()
    with pytest.raises(ValueError, match="'bogus' is not one of sim, live"):
        open_backend("bogus", config, allow_motion=False)


def _status(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="augur")
    cmd_status.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["status", *argv])
    return int(args.func(args))


def test_status_prints_each_device(
    ur: UrEmulatorProcess, chain: ZaberChainEmulator, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _status(["--ur-host", ur.host, "--zaber", f"tcp://127.0.0.1:{chain.port}"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"UR5 (RTDE {ur.host}): connected; robot running, safety normal"
    assert out[1] == "  joints: [0.000, -89.954, 89.954, -89.954, -89.954, 0.000] deg"
    assert out[2].startswith("  calibration: status 1, delta_theta [")
    assert out[3] == (f"Zaber stages (tcp://127.0.0.1:{chain.port}): connected; not homed: x, y, z")
    assert out[4] == "  stage: x 0.0000, y 0.0000, z 0.0000 mm"
    assert ur.events("rtde: movej") == [] and chain.motion_requests() == []


def test_status_exits_2_when_nothing_is_reachable(capsys: pytest.CaptureFixture[str]) -> None:
    host = unused_ur_host()
    assert _status(["--ur-host", host, "--zaber", "/dev/ttyAUGUR_NO_SUCH_PORT"]) == 2
    out = capsys.readouterr().err.splitlines()  # an unreachable device is an error: stderr
    assert out == [
        f"UR5 (RTDE {host}): NOT CONNECTED; {host}: RTDE: nothing listens on {host}:30004 "
        "(connection refused)",
        "Zaber stages (/dev/ttyAUGUR_NO_SUCH_PORT): NOT CONNECTED; cannot open "
        "/dev/ttyAUGUR_NO_SUCH_PORT: connection failed: Cannot open serial port: no such file "
        "or directory",
    ]
