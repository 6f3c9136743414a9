"""``augur calibrate``: simulated pairs, the fit and its budget file, validation, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.formats.budget import BudgetEntry, UncertaintyBudget, budget_to_toml, read_budget
from app.formats.calibration import read_truth
from app.formats.tracker import FileFormatError, read_pairs, read_poses, write_pairs, write_poses
from app.workflows.calibrate import random_poses
from hardware.tracker import simulate_calibration_points
from kinematics.model import make_robot

# Parameters the default design identifies (the inseparable ones left out of the truth,
# so the fitted values can be compared with it directly).
IDENTIFIABLE = "theta2,theta3,theta4,theta5,a2,a3,d4,alpha2,beta2,mount_x,mount_y,mount_rz"


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("calib")
    args = ["calibrate", "simulate", "--out", str(folder / "pairs.csv")]
    args += ["--truth", str(folder / "truth.json"), "--count", "60", "--seed", "3"]
    assert main([*args, "--params", IDENTIFIABLE]) == 0
    return folder


def test_fit_recovers_the_truth_and_writes_a_budget(
    simulated: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    out = simulated / "calib.toml"
    assert (
        main(["calibrate", "fit", str(simulated / "pairs.csv"), "--out", str(out), "--json"]) == 0
    )
    doc = json.loads(capsys.readouterr().out)
    for key in ("parameters", "std", "correlation", "fixed", "condition_number"):
        assert key in doc
    assert doc["rms_after_m"] < doc["rms_before_m"] / 20
    assert doc["outliers"] == []
    fixed = {f["name"] for f in doc["fixed"]}
    assert {"theta1", "d1", "d2", "d3", "theta6"} <= fixed
    truth, _ = read_truth(simulated / "truth.json")
    for name, value in doc["parameters"].items():
        # Each within 4.5 standard uncertainties (24 parameters: P(any beyond) ~ 2e-4).
        assert abs(value - truth.get(name, 0.0)) < 4.5 * doc["std"][name], name
    budget = read_budget(out)
    assert budget.names == tuple(doc["parameters"])
    # The file holds 12 significant digits.
    np.testing.assert_allclose(
        [e.value for e in budget.entries], list(doc["parameters"].values()), rtol=1e-11
    )
    np.testing.assert_allclose(
        [e.sigma for e in budget.entries], list(doc["std"].values()), rtol=1e-11
    )
    names = list(budget.names)
    corr = np.eye(len(names))
    for a, b, r in budget.correlations:
        corr[names.index(a), names.index(b)] = corr[names.index(b), names.index(a)] = r
    np.testing.assert_allclose(corr, doc["correlation"]["matrix"], atol=1e-11)


def test_fit_report_names_what_it_fixed_and_each_pose(
    simulated: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(["calibrate", "fit", str(simulated / "pairs.csv"), "--params", "offsets"]) == 0
    text = capsys.readouterr().out
    assert "theta1: not separable from tracker_rz" in text
    assert "C60" in text and "outliers (normalised residual > 4)" in text


def test_validate_k_fold_and_held_out(simulated: Path, capsys: pytest.CaptureFixture[str]) -> None:
    budget = simulated / "calib-val.toml"
    pairs = str(simulated / "pairs.csv")
    assert main(["calibrate", "fit", pairs, "--out", str(budget)]) == 0
    capsys.readouterr()
    assert main(["calibrate", "validate", pairs, "--budget", str(budget), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["mode"] == "k-fold"
    assert doc["calibrated"]["consistent"]
    assert doc["nominal"]["fraction_inside_95"] < 0.3
    # Fresh poses of the same machine (the truth file's geometry and tracker), predicted
    # by the budget alone.
    fresh = simulated / "fresh.csv"
    values, transform = read_truth(simulated / "truth.json")
    robot = make_robot("ur5")
    rng = np.random.default_rng(5)
    poses = random_poses(robot, 40, rng)
    readings = simulate_calibration_points(robot, values, poses, rng, transform)
    write_pairs(fresh, readings.points_tracker_m, poses)
    capsys.readouterr()
    assert main(["calibrate", "validate", str(fresh), "--budget", str(budget), "--held-out"]) == 0
    text = capsys.readouterr().out
    assert "held-out" in text
    cal_line = next(line for line in text.splitlines() if line.startswith("calibrated "))
    nom_line = next(line for line in text.splitlines() if line.startswith("nominal "))
    assert "NOT consistent" in nom_line and "NOT" not in cal_line


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--params", "offset"], "unknown parameter set or name 'offset'"),
        (["--max-condition", "0.5"], "--max-condition must be a number > 1"),
        (["--tracker-mpe-um", "nan"], "--tracker-mpe-um must be in (0, 1000]"),
    ],
)
def test_bad_fit_flags_are_one_line(
    simulated: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    capsys.readouterr()
    assert main(["calibrate", "fit", str(simulated / "pairs.csv"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_a_pose_outside_the_limits_names_its_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pairs = tmp_path / "p.csv"
    rows = ["x_mm,y_mm,z_mm,q1_deg,q2_deg,q3_deg,q4_deg,q5_deg,q6_deg,sx_mm,sy_mm,sz_mm"]
    rows += [f"{i},{2 * i},{3 * i},0,0,{10 * i},0,0,0,1,1,1" for i in range(1, 12)]
    rows[5] = "5,10,15,0,0,200,0,0,0,1,1,1"
    pairs.write_text("\n".join(rows) + "\n")
    assert main(["calibrate", "fit", str(pairs)]) == 2
    err = capsys.readouterr().err
    assert "line 6" in err and "q3 = 200 deg" in err


def test_validate_refuses_bad_folds_and_budgets(
    simulated: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    budget = tmp_path / "b.toml"
    budget.write_text(budget_to_toml(UncertaintyBudget((BudgetEntry("q1", 1e-3),))))
    pairs = str(simulated / "pairs.csv")
    assert main(["calibrate", "validate", pairs, "--budget", str(budget)]) == 2
    assert "no model parameter" in capsys.readouterr().err
    budget.write_text("[inputs.a2]\nvalue_mm = 0.1\nsigma_deg = 1\n")
    assert main(["calibrate", "validate", pairs, "--budget", str(budget)]) == 2
    assert "'deg' is not a unit of a2" in capsys.readouterr().err
    budget.write_text(budget_to_toml(UncertaintyBudget((BudgetEntry("a2", 1e-5),))))
    assert main(["calibrate", "validate", pairs, "--budget", str(budget), "--folds", "1"]) == 2
    assert "--folds must be in [2, 60]" in capsys.readouterr().err


def test_pose_lists_round_trip(tmp_path: Path) -> None:
    poses = np.column_stack([np.radians(np.arange(24.0).reshape(4, 6)), np.full((4, 3), 0.01)])
    write_poses(tmp_path / "poses.csv", poses, ["A", "B", "C", "D"])
    back, rows = read_poses(tmp_path / "poses.csv")
    np.testing.assert_allclose(back, poses, rtol=1e-15)
    assert rows.ids == ("A", "B", "C", "D")
    with pytest.raises(FileFormatError, match="exists"):
        write_poses(tmp_path / "poses.csv", poses, ["A", "B", "C", "D"])


def test_collect_runs_a_pose_list_on_the_simulation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    steps = np.array([[0.0] * 6, [0.05, 0, 0, 0, 0, 0], [0.05, -0.05, 0.05, 0, 0.05, 0.1]])
    poses = np.column_stack([q0 + steps, np.full((3, 3), 0.01)])
    write_poses(tmp_path / "poses.csv", poses, ["A", "B", "C"])
    out, truth = tmp_path / "pairs.csv", tmp_path / "truth.json"
    args = ["calibrate", "collect", str(tmp_path / "poses.csv"), "--out", str(out)]
    assert main([*args, "--truth", str(truth), "--seed", "1", "--readings", "2"]) == 0
    pairs = read_pairs(out)
    assert pairs.ids == ("A", "B", "C")
    # The simulated readings: encoder noise (1e-5 rad) and the stage's accuracy map (15 um).
    np.testing.assert_allclose(pairs.inputs[:, :6], poses[:, :6], rtol=0, atol=1e-4)
    np.testing.assert_allclose(pairs.inputs[:, 6:], poses[:, 6:], rtol=0, atol=1e-4)
    assert read_truth(truth)[0]  # drawn and kept
    capsys.readouterr()
    assert (
        main(
            [
                "calibrate",
                "collect",
                str(tmp_path / "poses.csv"),
                "--out",
                "x.csv",
                "--backend",
                "live",
            ]
        )
        == 2
    )
    assert "pass --allow-motion" in capsys.readouterr().err


def test_plan_writes_a_pose_list_and_refuses_a_bad_floor(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "poses.csv"
    args = ["calibrate", "plan", "--count", "8", "--pool", "150", "--seed", "1"]
    assert main([*args, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "8 D-optimal poses" in text and "random feasible" in text
    poses, rows = read_poses(out)
    assert rows.ids is not None and sum(i.startswith("C") for i in rows.ids) == 8
    assert main([*args, "--out", str(tmp_path / "p2.csv"), "--floor-mm", "nan"]) == 2
    assert "--floor-mm must be in [-2000, 500] mm" in capsys.readouterr().err


def test_join_pairs_the_reached_poses_with_the_export_by_id(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.formats.tracker import write_measurements

    poses = np.column_stack([np.zeros((3, 6)), np.full((3, 3), 0.01)])
    write_poses(tmp_path / "reached.csv", poses, ["A", "B", "C"])
    points = np.arange(9.0).reshape(3, 3)
    write_measurements(tmp_path / "export.csv", points[::-1], ids=["C", "B", "A"])
    out = tmp_path / "pairs.csv"
    args = ["calibrate", "join", str(tmp_path / "reached.csv"), str(tmp_path / "export.csv")]
    assert main([*args, "--out", str(out)]) == 0
    pairs = read_pairs(out)
    np.testing.assert_allclose(pairs.points_tracker_m, points, rtol=1e-15)
    write_measurements(tmp_path / "short.csv", points[:2], ids=["A", "B"])
    args[3] = str(tmp_path / "short.csv")
    assert main([*args, "--out", str(tmp_path / "p2.csv")]) == 2
    assert "no point for 1 pose(s): C" in capsys.readouterr().err
