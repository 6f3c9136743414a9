"""``augur tracker`` and its exchange files: strict readers, registration, comparison."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.cli import main
from app.formats.tracker import (
    FileFormatError,
    read_measurements,
    read_pairs,
    read_recording,
    read_transform,
    write_measurements,
    write_pairs,
    write_recording,
    write_transform,
)
from hardware.tracker import DEFAULT_TRACKER2BASE, simulate_measurements, simulate_pairs
from kinematics.inputs import make_inputs
from kinematics.model import make_robot
from kinematics.registration import RigidTransform

POSE = ["--joints-deg", "0,-90,90,-90,-90,0", "--stage-mm", "25,25,25"]
NOMINAL = np.r_[np.radians([0.0, -90, 90, -90, -90, 0]), 0.025, 0.025, 0.025]
JOINT_SIGMA_DEG = 0.002
STAGE_SIGMA_UM = 3.0
SIGMAS = ["--joint-sigma-deg", str(JOINT_SIGMA_DEG), "--stage-sigma-um", str(STAGE_SIGMA_UM)]


def _inputs(joint_sigma_deg: float = JOINT_SIGMA_DEG):  # type: ignore[no-untyped-def]
    std = np.r_[np.full(6, math.radians(joint_sigma_deg)), np.full(3, STAGE_SIGMA_UM * 1e-6)]
    return make_inputs(NOMINAL, std)


# --- exchange files -----------------------------------------------------------------------


def test_files_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(50)
    t = np.cumsum(rng.uniform(0.007, 0.009, 20))
    q = rng.normal(0, 1, (20, 6))
    write_recording(tmp_path / "r.csv", t, q)
    rec = read_recording(tmp_path / "r.csv")
    # repr() writes the shortest text that reads back to the same float: exact.
    np.testing.assert_array_equal(rec.t_s, t)
    np.testing.assert_array_equal(rec.q_rad, q)

    points = rng.normal(0, 3, (5, 3))
    write_measurements(tmp_path / "m.csv", points, ids=list("abcde"), t_s=np.arange(5.0))
    meas = read_measurements(tmp_path / "m.csv")
    # mm <-> m scaling: one rounding each way.
    np.testing.assert_allclose(meas.points_tracker_m, points, rtol=1e-15, atol=1e-18)
    assert meas.ids == tuple("abcde")
    assert meas.t_s is not None and meas.t_s.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]

    x = np.c_[rng.uniform(-3, 3, (4, 6)), rng.uniform(0, 0.05, (4, 3))]
    write_pairs(tmp_path / "p.csv", points[:4], x)
    pairs = read_pairs(tmp_path / "p.csv")
    np.testing.assert_allclose(pairs.inputs, x, rtol=1e-14, atol=1e-17)
    assert pairs.ids is None and pairs.lines == (2, 3, 4, 5)

    transform = RigidTransform(Rotation.random(random_state=1).as_matrix(), np.array([1.0, 2, 3]))
    write_transform(tmp_path / "t.json", transform)
    back = read_transform(tmp_path / "t.json")
    np.testing.assert_array_equal(back.matrix(), transform.matrix())
    with pytest.raises(FileFormatError, match="exists; pass --force"):
        write_transform(tmp_path / "t.json", transform)
    write_transform(tmp_path / "t.json", transform, force=True)


def test_comments_blank_lines_and_column_order_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text(
        "# exported by the tracker software\n\nz_mm, id, x_mm, y_mm\n3,P1,1,2\n\n6,P2,4,5\n"
    )
    meas = read_measurements(path)
    np.testing.assert_allclose(meas.points_tracker_m, [[1e-3, 2e-3, 3e-3], [4e-3, 5e-3, 6e-3]])
    assert meas.ids == ("P1", "P2") and meas.t_s is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file"),
        ("x_mm,y_mm,z_mm\n", "header but no data rows"),
        ("x_mm,y_mm\n1,2\n", "line 1: missing column(s) z_mm"),
        ("x_mm,y_mm,z_mm,w_mm\n1,2,3,4\n", "line 1: unknown column 'w_mm'"),
        ("x_mm,y_mm,z_mm,x_mm\n1,2,3,4\n", "line 1: column 'x_mm' appears twice"),
        ("x_mm,y_mm,z_mm\n1,2,3\n1,2\n", "line 3: expected 3 fields"),
        ("x_mm,y_mm,z_mm\n1,2,3\n1,abc,3\n", "line 3, column y_mm: 'abc' is not a number"),
        ("x_mm,y_mm,z_mm\n1,2,nan\n", "line 2, column z_mm: 'nan' is not a finite number"),
        ("id,x_mm,y_mm,z_mm\nA,1,2,3\nA,1,2,3\n", "line 3, column id: 'A' already used on line 2"),
        ("x_mm,y_mm,z_mm,t_s\n1,2,3,0.2\n1,2,3,0.1\n", "line 3, column t_s: 0.1 does not increase"),
    ],
)
def test_malformed_measurements_name_file_line_column_and_value(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "m.csv"
    path.write_text(text)
    with pytest.raises(FileFormatError) as info:
        read_measurements(path)
    assert str(path) in str(info.value)
    assert message in str(info.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{", "line 1, column 2: not valid JSON"),
        ("[1, 2]", "expected a JSON object"),
        ('{"rotation": [[1,0,0],[0,1,0],[0,0,1]]}', "missing key 'translation_m'"),
        ('{"rotation": [[1,0],[0,1]], "translation_m": [0,0,0]}', "rotation must be 3 rows"),
        ('{"rotation": [[1,0,0],[0,1,0],[0,0,2]], "translation_m": [0,0,0]}', "not orthonormal"),
        ('{"rotation": [[1,0,0],[0,1,0],[0,0,-1]], "translation_m": [0,0,0]}', "determinant"),
        ('{"rotation": "I", "translation_m": [0,0,0]}', "rotation must be 3 rows of 3"),
    ],
)
def test_malformed_transforms_are_refused(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "t.json"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=message):
        read_transform(path)


def test_missing_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tracker", "register", str(tmp_path / "nope.csv")]) == 2
    assert "nope.csv: no such file" in capsys.readouterr().err


# --- register -----------------------------------------------------------------------------


def _pairs_file(tmp_path: Path, count: int = 15, seed: int = 51) -> Path:
    poses, readings = simulate_pairs(make_robot(), _inputs(), count, np.random.default_rng(seed))
    path = tmp_path / "pairs.csv"
    write_pairs(path, readings.points_tracker_m, poses, ids=[f"P{i}" for i in range(count)])
    return path


def test_register_recovers_the_simulated_tracker_placement(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pairs = _pairs_file(tmp_path)
    out = tmp_path / "T.json"
    assert main(["tracker", "register", str(pairs), "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    rotation = np.array(doc["rotation"])
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
    angle = Rotation.from_matrix(rotation @ DEFAULT_TRACKER2BASE.rotation.T).magnitude()
    # Residual per pair: tracker u ~ 20 um plus the arm's 0.002 deg (~30 um) errors over a
    # ~0.3 m pattern of 15 points: the rotation is good to ~50 um / (0.3 m sqrt(15))
    # = 4e-5 rad; allow five times that.
    assert angle < 2e-4
    # At the pattern, 3 m from the tracker, the fitted and true transforms agree to the
    # noise level (the translation itself carries the rotation error times 3 m).
    readings = read_pairs(pairs).points_tracker_m
    fitted = RigidTransform(rotation, np.array(doc["translation_m"]))
    gap = np.linalg.norm(fitted.apply(readings) - DEFAULT_TRACKER2BASE.apply(readings), axis=1)
    assert gap.max() < 1e-4
    assert len(doc["residuals_m"]) == 15 and doc["rms_residual_m"] < 1e-4
    assert doc["rms_residual_m"] == pytest.approx(np.sqrt(np.mean(np.square(doc["residuals_m"]))))
    saved = read_transform(out)
    np.testing.assert_allclose(saved.rotation, rotation, rtol=0, atol=0)
    assert main(["tracker", "register", str(pairs), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    html = tmp_path / "residuals.html"
    assert main(["tracker", "register", str(pairs), "--html", str(html)]) == 0
    # The residual bars (registration_figure, tested on its own) in a standalone page.
    assert "|residual|" in html.read_text()
    assert main(["tracker", "register", str(pairs), "--html", str(html)]) == 2
    assert "exists" in capsys.readouterr().err


def test_register_refuses_too_few_or_collinear_points(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    x = np.tile(NOMINAL, (4, 1))
    line = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]])
    write_pairs(tmp_path / "two.csv", line[:2], x[:2])
    assert main(["tracker", "register", str(tmp_path / "two.csv")]) == 2
    assert "at least 3 non-collinear point pairs, got 2" in capsys.readouterr().err
    x[:, 6] = [0.0, 0.01, 0.02, 0.03]  # the stage x axis moves the end point along a line
    write_pairs(tmp_path / "line.csv", line, x)
    assert main(["tracker", "register", str(tmp_path / "line.csv")]) == 2
    assert "collinear" in capsys.readouterr().err


def test_register_names_the_line_of_a_pose_outside_the_limits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    x = np.tile(NOMINAL, (3, 1))
    x[1, 7] = 0.06  # 60 mm: beyond the 50.8 mm travel
    write_pairs(tmp_path / "p.csv", np.eye(3), x)
    assert main(["tracker", "register", str(tmp_path / "p.csv")]) == 2
    err = capsys.readouterr().err
    assert "p.csv line 3" in err and "sy = 60 mm" in err


# --- compare ------------------------------------------------------------------------------


def _measurements(
    tmp_path: Path, count: int, seed: int, joint_sigma_deg: float = JOINT_SIGMA_DEG
) -> Path:
    readings = simulate_measurements(
        make_robot(), _inputs(joint_sigma_deg), count, np.random.default_rng(seed)
    )
    path = tmp_path / "meas.csv"
    write_measurements(path, readings.points_tracker_m, t_s=readings.t_s)
    return path


def _compare(
    tmp_path: Path, meas: Path, sigmas: list[str], capsys: pytest.CaptureFixture[str]
) -> dict:  # type: ignore[type-arg]
    transform = tmp_path / "T.json"
    if not transform.exists():
        write_transform(transform, DEFAULT_TRACKER2BASE)
    argv = [
        "tracker",
        "compare",
        str(meas),
        "--transform",
        str(transform),
        "--method",
        "linear",
        "--json",
        *POSE,
        *sigmas,
    ]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)  # type: ignore[no-any-return]


def test_compare_finds_95_percent_inside_when_the_model_is_right(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    n = 1000
    doc = _compare(tmp_path, _measurements(tmp_path, n, 52), SIGMAS, capsys)
    for key in ("fraction_inside_95", "measured_mean_m", "measured_std_m", "predicted_std_m"):
        assert key in doc
    # Binomial tolerance: four standard errors of p = 0.95 with n points.
    assert abs(doc["fraction_inside_95"] - 0.95) < 4 * math.sqrt(0.95 * 0.05 / n)
    assert doc["consistent"] is True
    tracker = doc["tracker"]
    assert tracker["mpe_reading"] == "rectangular"
    assert tracker["standard_uncertainty_m"] == pytest.approx(
        (15e-6 + 6e-6 * tracker["distance_m"]) / math.sqrt(3), rel=1e-12
    )
    np.testing.assert_allclose(doc["std_ratio"], 1.0, atol=4 / math.sqrt(2 * (n - 1)))


def test_compare_finds_clearly_fewer_when_sigmas_are_underestimated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Joint errors of 0.01 deg (~0.1 mm at the end point) dominate the ~20 um tracker
    # noise; predicting a quarter of them shrinks the ellipsoid about threefold, leaving
    # roughly P(chi2_3 < 7.8 / 9) ~ 0.2 inside.
    meas = _measurements(tmp_path, 1000, 53, joint_sigma_deg=0.01)
    right = _compare(tmp_path, meas, ["--joint-sigma-deg", "0.01", "--stage-sigma-um", "3"], capsys)
    assert abs(right["fraction_inside_95"] - 0.95) < 4 * math.sqrt(0.95 * 0.05 / 1000)
    low = _compare(tmp_path, meas, ["--joint-sigma-deg", "0.0025", "--stage-sigma-um", "3"], capsys)
    assert low["fraction_inside_95"] < 0.5
    assert low["consistent"] is False
    assert min(low["std_ratio"]) > 2.0


def test_compare_writes_the_overlays(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    meas = _measurements(tmp_path, 100, 54)
    write_transform(tmp_path / "T.json", DEFAULT_TRACKER2BASE)
    html = tmp_path / "overlay.html"
    argv = [
        "tracker",
        "compare",
        str(meas),
        "--transform",
        str(tmp_path / "T.json"),
        "--method",
        "linear",
        "--html",
        str(html),
        *POSE,
        *SIGMAS,
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "inside the predicted 95 % ellipsoid" in out
    assert "predicted (model + tracker)" in html.read_text()


def test_simulate_commands_write_files_the_others_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pairs, meas, truth = tmp_path / "p.csv", tmp_path / "m.csv", tmp_path / "truth.json"
    assert (
        main(
            [
                "tracker",
                "simulate-pairs",
                "--out",
                str(pairs),
                "--count",
                "6",
                "--write-transform",
                str(truth),
                "--seed",
                "1",
                *POSE,
                *SIGMAS,
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "tracker",
                "simulate",
                "--out",
                str(meas),
                "--count",
                "20",
                "--seed",
                "2",
                *POSE,
                *SIGMAS,
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert read_pairs(pairs).inputs.shape == (6, 9)
    assert read_measurements(meas).points_tracker_m.shape == (20, 3)
    np.testing.assert_array_equal(read_transform(truth).matrix(), DEFAULT_TRACKER2BASE.matrix())
    assert main(["tracker", "simulate", "--out", str(meas), *POSE]) == 2
    assert "exists" in capsys.readouterr().err
