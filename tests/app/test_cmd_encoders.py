"""``augur encoders``: recording from the simulated backend, analysis, propagation."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.formats.tracker import read_recording, write_recording
from app.workflows.encoders import record_joints
from hardware.base import BackendError, DeviceHealth, MachineState
from hardware.sim import SimulatedBackend
from kinematics.analysis import analyze
from kinematics.inputs import make_inputs
from kinematics.model import make_robot

SIGMA_RAD = np.array([1e-5, 2e-5, 3e-5, 1.5e-5, 2.5e-5, 5e-6])


def _synthetic(path: Path, n: int = 3000, seed: int = 40) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = (
        np.radians([10.0, -60.0, 80.0, -110.0, -90.0, 20.0])
        + rng.standard_normal((n, 6)) * SIGMA_RAD
    )
    write_recording(path, np.arange(n) / 125.0, q)
    return q


def test_record_from_the_simulation_then_refuse_to_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "rec.csv"
    assert main(["encoders", "record", "--seconds", "0.5", "--out", str(out), "--seed", "1"]) == 0
    err = capsys.readouterr().err
    assert "recording" in err and "wrote" in err
    recording = read_recording(out)
    # 125 Hz for 0.5 s: about 62 readings; scheduling jitter on a busy machine allowed.
    assert 30 <= recording.t_s.size <= 70
    assert recording.t_s[0] == 0.0 and np.all(np.diff(recording.t_s) > 0)
    before = out.read_bytes()
    assert main(["encoders", "record", "--seconds", "0.2", "--out", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(["encoders", "record", "--seconds", "0.2", "--out", str(out), "--force"]) == 0


def test_record_joints_reports_progress_and_a_silent_backend() -> None:
    with SimulatedBackend(seed=2) as backend:
        calls: list[tuple[float, float, int]] = []
        recording = record_joints(backend, 0.3, progress=lambda *a: calls.append(a))
    assert calls and calls[-1][2] == recording.t_s.size

    class Frozen:
        name = "frozen arm"
        motion_allowed = False

        def state(self) -> MachineState:
            health = (DeviceHealth("arm", True, 0.0, "ok"),)
            return MachineState(np.zeros(6), np.zeros(3), 1.0, 1.0, health)

        def move_to(self, joints_rad: np.ndarray, stage_m: np.ndarray) -> None: ...
        def stop(self) -> None: ...
        def close(self) -> None: ...

    start = time.monotonic()
    with pytest.raises(BackendError, match="no new joint reading"):
        record_joints(Frozen(), 5.0, stale_after_s=0.2)
    assert time.monotonic() - start < 2.0


def test_analyze_json_recovers_the_sigmas(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "rec.csv"
    _synthetic(path)
    assert main(["encoders", "analyze", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["samples"] == 3000
    for j, joint in enumerate(doc["joints"]):
        for key in ("mean_rad", "std_rad", "skewness", "excess_kurtosis", "normality_p"):
            assert key in joint
        # Four standard errors of a std estimate from 3000 normal readings.
        assert abs(joint["std_rad"] - SIGMA_RAD[j]) < 4 * SIGMA_RAD[j] / math.sqrt(2 * 2999)
        assert joint["normality_p"] > 1e-3
    np.testing.assert_allclose(
        doc["joint_sigma_deg"], np.degrees([j["std_rad"] for j in doc["joints"]])
    )
    assert doc["analyze_flags"].startswith("--joint-sigma-deg ")


def test_analyze_table_and_histograms(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "rec.csv"
    _synthetic(path, n=500)
    html = tmp_path / "hist.html"
    assert main(["encoders", "analyze", str(path), "--html", str(html)]) == 0
    out = capsys.readouterr().out
    assert "500 readings" in out and "normal p" in out and "--joint-sigma-deg" in out
    assert html.stat().st_size > 1000 and "fitted normal" in html.read_text()


def test_analyze_names_the_bad_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(
        "t_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad\n"
        "0,0,0,0,0,0,0\n0.008,0,0,oops,0,0,0\n0.016,0,0,0,0,0,0\n"
    )
    assert main(["encoders", "analyze", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert f"{path} line 3, column q3_rad: 'oops' is not a number" in err


def test_propagate_fitted_matches_analyze_with_those_sigmas(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "rec.csv"
    q = _synthetic(path)
    pose = [
        "--joints-deg",
        "10,-60,80,-110,-90,20",
        "--stage-mm",
        "10,20,30",
        "--stage-sigma-um",
        "3",
    ]
    assert main(["encoders", "propagate", str(path), "--method", "linear", "--json", *pose]) == 0
    doc = json.loads(capsys.readouterr().out)
    robot = make_robot("ur5")
    nominal = np.r_[np.radians([10.0, -60, 80, -110, -90, 20]), 0.01, 0.02, 0.03]
    std = np.r_[q.std(axis=0, ddof=1), 3e-6, 3e-6, 3e-6]
    reference = analyze(robot, make_inputs(nominal, std), "linear")
    # Same linear maths on the same sigmas: float64 rounding only.
    np.testing.assert_allclose(doc["std_m"], reference.std_m, rtol=1e-9)

    assert (
        main(
            [
                "encoders",
                "propagate",
                str(path),
                "--use",
                "empirical",
                "--method",
                "mc",
                "--samples",
                "40000",
                "--seed",
                "3",
                "--json",
                *pose,
            ]
        )
        == 0
    )
    empirical = json.loads(capsys.readouterr().out)
    # Resampled normal deviations: Monte Carlo std within a few standard errors of the
    # linear one (the model is linear at urad scale); 40000 trials give 0.35 % each.
    np.testing.assert_allclose(empirical["std_m"], reference.std_m, rtol=0.02)

    assert (
        main(
            ["encoders", "propagate", str(path), "--use", "empirical", "--method", "linear", *pose]
        )
        == 2
    )
    assert "needs --method mc" in capsys.readouterr().err


@pytest.mark.emulator
def test_record_from_the_emulated_ur_over_rtde(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--backend live`` through ur_rtde against the UR emulator on loopback."""
    pytest.importorskip("rtde_receive")
    from tests.hardware.emulator_process import start_ur_emulator

    ur = start_ur_emulator()
    try:
        out = tmp_path / "live.csv"
        argv = [
            "encoders",
            "record",
            "--backend",
            "live",
            "--ur-host",
            ur.host,
            "--zaber",
            "",
            "--seconds",
            "0.5",
            "--out",
            str(out),
        ]
        assert main(argv) == 0, capsys.readouterr().err
    finally:
        ur.kill()
    recording = read_recording(out)
    # The backend polls RTDE at 125 Hz; allow for its scheduling on a loaded machine.
    assert recording.t_s.size >= 25
    assert np.all(np.diff(recording.t_s) > 0)
    assert main(["encoders", "analyze", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["samples"] == recording.t_s.size
