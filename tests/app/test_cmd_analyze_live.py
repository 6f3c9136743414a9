"""``augur analyze --backend live`` against the UR emulator (its own process, loopback)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.cli import main
from tests.hardware.emulator_process import start_ur_emulator, unused_ur_host

pytestmark = pytest.mark.emulator

Q0 = np.array([0.3, -1.2, 1.4, -0.6, 1.1, 0.2])
DTHETA1 = 0.01


@pytest.fixture(scope="module")
def controller():
    process = start_ur_emulator(
        [
            "--initial-q",
            ",".join(repr(float(v)) for v in Q0),
            "--delta-theta",
            f"{DTHETA1!r},0,0,0,0,0",
            "--delta-a",
            "0,0,0,0,0,0",
            "--delta-d",
            "0,0,0,0,0,0",
            "--delta-alpha",
            "0,0,0,0,0,0",
        ]
    )
    yield process
    process.kill()


def analyze_live(capsys, host: str, *extra: str) -> dict:
    code = main(
        [
            "analyze",
            "--backend",
            "live",
            "--ur-host",
            host,
            "--zaber",
            "",
            "--method",
            "linear",
            "--json",
            *extra,
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


def test_analyzes_at_the_pose_the_arm_reports(controller, capsys) -> None:
    out = analyze_live(capsys, controller.host)
    # Joint angles travel as float64 over RTDE; the rad -> deg -> rad of the settings
    # costs at most a few ulp.
    np.testing.assert_allclose(out["inputs"]["nominal"][:6], Q0, rtol=0, atol=1e-15)
    assert out["dh"]["name"] == "ur5"
    # Read-only: the emulator saw no motion command and no script upload.
    assert not controller.events("rtde: movej") and not controller.events("script")


def test_controller_dh_uses_the_published_calibration(controller, capsys) -> None:
    nominal = analyze_live(capsys, controller.host)
    calibrated = analyze_live(capsys, controller.host, "--controller-dh")
    assert calibrated["dh"]["name"] == "ur5 (controller calibration)"
    # A theta offset on joint 1 turns the whole arm about the base z axis.
    c, s = math.cos(DTHETA1), math.sin(DTHETA1)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(
        calibrated["nominal_position_m"], rz @ np.array(nominal["nominal_position_m"]), atol=1e-12
    )


def test_unreachable_controller_is_one_line(capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    # Nothing listens there: the first connect is refused at once, so 1 s of the 5 s a
    # user gets is plenty to have the reason to show.
    monkeypatch.setattr("app.cli.analyze.LIVE_TIMEOUT_S", 1.0)
    host = unused_ur_host()
    assert main(["analyze", "--backend", "live", "--ur-host", host, "--method", "linear"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and host in err
