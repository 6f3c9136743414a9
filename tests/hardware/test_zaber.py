"""ZaberStages through the real zaber_motion client against the chain emulator on loopback.

The emulator runs as a thread of the test process (zaber_motion's calls release the GIL);
each test gets its own OS-assigned port.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from hardware.base import BackendError, MotionNotAllowedError
from hardware.config import AxisAddress, ZaberSpec
from hardware.emulators.zaber import ZaberChainEmulator, lrc_checksum
from hardware.limits import STAGE_TRAVEL_M
from hardware.zaber import ZaberStages
from tests.hardware.emulator_process import wait_for

pytestmark = pytest.mark.emulator

MICROSTEP_M = 0.047625e-6
AXES = (AxisAddress(1, 1), AxisAddress(2, 1), AxisAddress(3, 1))


@pytest.fixture
def chain() -> Iterator[ZaberChainEmulator]:
    emulator = ZaberChainEmulator("127.0.0.1", 0, speed_m_s=0.05).start()
    yield emulator
    emulator.close()


def _stages(port: int, allow_motion: bool, axes=AXES) -> ZaberStages:
    return ZaberStages(
        ZaberSpec("tcp", "127.0.0.1", port), axes, MICROSTEP_M, STAGE_TRAVEL_M, allow_motion
    )


def test_reads_positions_homes_on_request_and_moves(chain: ZaberChainEmulator) -> None:
    stages = _stages(chain.port, allow_motion=True)
    try:
        assert stages.wait_connected(5.0)
        reading = stages.reading()
        assert reading is not None
        np.testing.assert_array_equal(reading.position_m, [0.0, 0.0, 0.0])
        assert reading.homed == (False, False, False)
        assert "not homed: x, y, z" in stages.health().message
        # Nothing homes by itself, and an absolute move before homing is refused here.
        with pytest.raises(BackendError, match="not homed"):
            stages.move_to([0.01, 0.01, 0.01])
        assert chain.motion_requests() == []

        stages.home()
        wait_for(lambda: (r := stages.reading()) is not None and all(r.homed), 3.0, "homing")
        target = np.array([0.010, 0.0203, 0.0051])
        stages.move_to(target)
        wait_for(lambda: (r := stages.reading()) is not None and r.busy[1], 1.0, "BUSY")
        wait_for(lambda: (r := stages.reading()) is not None and not any(r.busy), 3.0, "arrival")
        reading = stages.reading()
        assert reading is not None
        # Targets are rounded to whole microsteps: within half a microstep of the target.
        np.testing.assert_allclose(reading.position_m, target, atol=MICROSTEP_M / 2)
        for device, value in zip((1, 2, 3), target, strict=True):
            assert chain.position_m(device) == pytest.approx(value, abs=MICROSTEP_M / 2)
        moves = [r.command for r in chain.motion_requests() if r.command.startswith("move")]
        assert moves == [f"move abs {round(v / MICROSTEP_M)}" for v in target]
    finally:
        stages.close()


def test_stop_halts_a_move(chain: ZaberChainEmulator) -> None:
    for axis in chain.axes.values():
        axis.homed = True
    stages = _stages(chain.port, allow_motion=True)
    try:
        assert stages.wait_connected(5.0)
        stages.move_to([0.05, 0.05, 0.05])  # 1 s at 50 mm/s
        time.sleep(0.2)
        stages.stop()
        halted = chain.position_m(1)
        time.sleep(0.2)
        assert chain.position_m(1) == halted
        assert 0.0 < halted < 0.04
        assert any(r.command == "stop" and r.device == 0 for r in chain.requests)
    finally:
        stages.close()


def test_motion_is_refused_without_allow_motion(chain: ZaberChainEmulator) -> None:
    stages = _stages(chain.port, allow_motion=False)
    try:
        assert stages.wait_connected(5.0)
        with pytest.raises(MotionNotAllowedError):
            stages.move_to([0.01, 0.01, 0.01])
        with pytest.raises(MotionNotAllowedError):
            stages.home()
        stages.stop()  # stop is always allowed
        time.sleep(0.1)
        assert chain.motion_requests() == []
        assert any(r.command == "stop" for r in chain.requests)
    finally:
        stages.close()


@pytest.mark.parametrize(
    ("target", "match"),
    [
        ([0.01, 0.051, 0.01], r"stage y target 0\.051 m \(51\.0000 mm\) .*50\.8000\] mm"),
        ([-1e-6, 0.0, 0.0], r"stage x target -1e-06 m"),
        ([0.0, 0.0, math.nan], r"stage z target is nan"),
    ],
)
def test_out_of_range_targets_are_refused_before_sending(
    chain: ZaberChainEmulator, target: list[float], match: str
) -> None:
    for axis in chain.axes.values():
        axis.homed = True
    stages = _stages(chain.port, allow_motion=True)
    try:
        assert stages.wait_connected(5.0)
        with pytest.raises(ValueError, match=match):
            stages.move_to(target)
        assert chain.motion_requests() == []
    finally:
        stages.close()


def test_device_refusal_is_reported_and_stops_every_axis() -> None:
    # A chain whose axes travel only 10 mm: the configured 50.8 mm travel lets the target
    # through, the device refuses it with BADDATA, and the backend stops everything.
    emulator = ZaberChainEmulator("127.0.0.1", 0, travel_m=0.01, homed=True).start()
    stages = _stages(emulator.port, allow_motion=True)
    try:
        assert stages.wait_connected(5.0)
        with pytest.raises(BackendError, match=r"move stage x .* BADDATA"):
            stages.move_to([0.02, 0.0, 0.0])
        time.sleep(0.05)
        assert any(r.command == "stop" for r in emulator.requests)
    finally:
        stages.close()
        emulator.close()


def test_an_unlisted_library_exception_becomes_backend_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # DeviceNotIdentifiedException (what a Units call raises offline) is in no row of the
    # table: it must still arrive as one BackendError naming it, and the refused move must
    # still stop every axis.
    from zaber_motion import exceptions as zm_exc
    from zaber_motion.ascii import Axis

    import hardware.zaber as zaber

    unlisted = zm_exc.DeviceNotIdentifiedException
    assert not any(issubclass(unlisted, kind) for kind, _ in zaber._FAILURES)

    def refuse(self: Axis, *args: object, **kwargs: object) -> None:
        raise unlisted("device 1 is not identified")

    monkeypatch.setattr(Axis, "move_absolute", refuse)
    emulator = ZaberChainEmulator("127.0.0.1", 0, homed=True).start()
    stages = _stages(emulator.port, allow_motion=True)
    try:
        assert stages.wait_connected(5.0)
        with pytest.raises(BackendError) as info:
            stages.move_to([0.01, 0.0, 0.0])
        assert str(info.value) == (
            f"{stages.name}: move stage x to 209974 microsteps (10.0000 mm): "
            "DeviceNotIdentifiedException: device 1 is not identified"
        )
        assert isinstance(info.value.__cause__, unlisted)
        wait_for(lambda: any(r.command == "stop" for r in emulator.requests), 1.0, "stop")
    finally:
        stages.close()
        emulator.close()


def test_connection_loss_is_shown_and_recovered(chain: ZaberChainEmulator) -> None:
    stages = _stages(chain.port, allow_motion=False)
    try:
        assert stages.wait_connected(5.0)
        chain.close()
        lost_after = wait_for(lambda: stages.reading() is None, 1.0, "loss detection")
        assert lost_after < 1.0
        health = stages.health()
        assert not health.connected
        assert health.last_update_s is not None
        assert "last reading" in health.message
        with pytest.raises(BackendError, match="not connected"):
            stages.stop()
        revived = ZaberChainEmulator("127.0.0.1", chain.port).start()
        try:
            wait_for(lambda: stages.reading() is not None, 5.0, "reconnection")
            assert stages.health().connected
        finally:
            revived.close()
    finally:
        stages.close()


def test_a_chain_that_stops_answering_is_shown_disconnected(chain: ZaberChainEmulator) -> None:
    stages = _stages(chain.port, allow_motion=False)
    try:
        assert stages.wait_connected(5.0)
        chain.frozen.set()
        # One request timeout (0.5 s) or the staleness limit, whichever comes first.
        lost_after = wait_for(lambda: stages.reading() is None, 1.0, "silence detected")
        assert lost_after < 1.0
        assert not stages.health().connected
        chain.frozen.clear()
        wait_for(lambda: stages.reading() is not None, 5.0, "recovery")
    finally:
        stages.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        (ZaberSpec("tcp", "127.0.0.1", None), r"connection refused"),
        (ZaberSpec("serial", "/dev/ttyAUGUR_NO_SUCH_PORT"), r"no such file or directory"),
    ],
)
def test_wrong_addresses_give_a_clear_message(spec: ZaberSpec, match: str) -> None:
    if spec.kind == "tcp":
        spec = ZaberSpec("tcp", "127.0.0.1", _free_port())
    stages = ZaberStages(spec, AXES, MICROSTEP_M, STAGE_TRAVEL_M, allow_motion=False)
    try:
        wait_for(lambda: stages.health().message != "connecting", 2.0, "first attempt")
        health = stages.health()
        assert not health.connected
        assert stages.reading() is None
        assert str(spec) in health.message
        assert match in health.message
    finally:
        stages.close()


def test_axis_missing_from_the_chain_is_named(chain: ZaberChainEmulator) -> None:
    axes = (AxisAddress(1, 1), AxisAddress(2, 1), AxisAddress(5, 1))
    stages = _stages(chain.port, allow_motion=False, axes=axes)
    try:
        wait_for(lambda: stages.health().message != "connecting", 3.0, "first attempt")
        assert "stage z (device 5) not on the chain" in stages.health().message
        assert "found devices [1, 2, 3]" in stages.health().message
    finally:
        stages.close()


# --- the emulator's wire format, checked byte by byte ------------------------------------


def _exchange(port: int, lines: list[str]) -> list[str]:
    with socket.create_connection(("127.0.0.1", port), timeout=2.0) as conn:
        reader = conn.makefile("r", encoding="ascii", newline="\r\n")
        replies = []
        for line in lines:
            conn.sendall(line.encode("ascii") + b"\n")
            expected = 3 if line.startswith("/0 ") else 1
            replies.extend(reader.readline().strip() for _ in range(expected))
        return replies


def _cmd(body: str) -> str:
    return f"/{body}:{lrc_checksum(body)}"


def test_emulator_speaks_the_zaber_ascii_wire_format(chain: ZaberChainEmulator) -> None:
    replies = _exchange(
        chain.port,
        [
            _cmd("0 0 07"),
            _cmd("2 1 08 get pos"),
            "/2 1 09 get pos:00",
            _cmd("1 1 10 fly away"),
            _cmd("1 1 11 move abs 100"),
            _cmd("3 0 12 home"),
            _cmd("3 0 13 move abs 2000000"),
            _cmd("3 1 14 get comm.packet.size.max"),
            _cmd("3 2 15 get pos"),
        ],
    )
    assert replies[:3] == [
        "@01 0 07 OK IDLE WR 0",
        "@02 0 07 OK IDLE WR 0",
        "@03 0 07 OK IDLE WR 0",
    ]
    assert replies[3] == "@02 1 08 OK IDLE WR 0"
    assert replies[4] == "@02 1 09 RJ IDLE WR BADCOMMAND"  # wrong checksum
    assert replies[5] == "@01 1 10 RJ IDLE WR BADCOMMAND"
    assert replies[6] == "@01 1 11 RJ IDLE WR BADDATA"  # not homed yet
    assert replies[7] == "@03 0 12 OK BUSY WR 0"
    assert replies[8] == "@03 0 13 RJ BUSY WR BADDATA"  # beyond 50.8 mm
    assert replies[9] == "@03 1 14 OK BUSY WR 80"
    assert replies[10] == "@03 2 15 RJ BUSY WR BADAXIS"
