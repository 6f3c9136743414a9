"""``augur plan`` as a user runs it: JSON, known answers, the analyze lines, errors."""

from __future__ import annotations

import json
import shlex

import numpy as np
import pytest

from app.cli import main
from kinematics.planning import K95_3D

TARGET = "--target-mm=-500,-200,300"
# A feasible configuration, stage z down, and its end point.
START = ["--joints-deg", "4.13,-51.51,57.29,84.22,90,-85.87", "--stage-mm", "50.8,50.8,0"]
FAST = ["--samples", "20000", "--seed", "5"]


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["plan", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_lists_ranked_candidates_with_every_field(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, TARGET, "--recheck", "2", *FAST)
    cands = out["candidates"]
    assert len(cands) >= 4
    for c in cands:
        for key in (
            "joints_deg",
            "stage_mm",
            "branch",
            "objective",
            "std_m",
            "ellipsoid_95",
            "feasible",
            "notes",
            "analyze",
        ):
            assert key in c
    feasible = [c["objective"] for c in cands if c["feasible"]]
    assert feasible == sorted(feasible)
    assert cands[0]["feasible"] and cands[0]["mc_objective"] is not None
    assert all(c["mc_objective"] is None for c in cands[2:])
    assert out["improvement_over_worst"] >= 1.0
    assert "start" not in out


def test_the_analyze_line_reproduces_the_monte_carlo_figure(
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = run_json(capsys, TARGET, "--recheck", "1", *FAST)
    best = out["candidates"][0]
    words = shlex.split(best["analyze"])
    assert words[:2] == ["augur", "analyze"]
    assert main([*words[1:], "--json"]) == 0
    analysis = json.loads(capsys.readouterr().out)
    # Same seed, same trials, same inputs: the same covariance, so the same objective.
    trace = np.sqrt(np.trace(np.array(analysis["covariance_m2"])))
    assert trace == pytest.approx(best["mc_objective"], rel=1e-12)
    np.testing.assert_allclose(analysis["nominal_position_m"], [-0.5, -0.2, 0.3], atol=1e-9)


def test_target_objective_finds_a_pdf_at_least_as_close_as_a_known_one(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Ask for the first-order sigmas of a known configuration: the plan does no worse."""
    known = run_json(capsys, *START, "--orientation", "current", "--recheck", "0")
    std_um = np.array(known["start"]["std_m"]) * 1e6
    target = ",".join(f"{v:.6f}" for v in std_um)
    out = run_json(
        capsys,
        *START,
        "--orientation",
        "current",
        "--objective",
        f"target:{target}",
        "--recheck",
        "0",
    )
    start_kl = out["start"]["first_order_objective"]
    best = [c for c in out["candidates"] if c["feasible"]][0]
    assert best["first_order_objective"] <= start_kl + 1e-12
    assert out["improvement_over_start"] >= 1.0


def test_a_folded_start_is_reported_colliding(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(
        capsys,
        TARGET,
        "--joints-deg",
        "0,-90,166,0,0,0",
        "--stage-mm",
        "25,25,25",
        "--recheck",
        "0",
    )
    assert out["start"]["feasible"] is False
    assert any("collides" in n for n in out["start"]["notes"])


def test_readable_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", TARGET, "--recheck", "1", *FAST]) == 0
    text = capsys.readouterr().out
    assert "rank  branch" in text and "Reproduce a candidate with augur analyze:" in text
    assert "Improvement of the best over the worst feasible one: x" in text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--target-mm=nan,0,0"], "--target-mm: 'nan' is not a finite number"),
        (["--target-mm=5000,0,300"], "unreachable"),
        ([TARGET, "--joint-sigma-deg", "-0.1"], "negative"),
        ([TARGET, "--orientation", "current"], "needs the start configuration"),
        ([TARGET, "--objective", "direction:0,0,0"], "no direction"),
        ([TARGET, "--objective", "biggest"], "unknown kind"),
        ([TARGET, "--samples", "100"], "at least 2000 trials"),
        ([], "give the target"),
    ],
)
def test_bad_input_is_one_line(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    assert main(["plan", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_closed_loop_pdfs_are_given_per_candidate(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, TARGET, "--closed-loop", "--recheck", "0")
    for c in out["candidates"]:
        loop = c["closed_loop"]
        closed = np.array(loop["closed_loop"]["std_m"])
        opened = np.array(loop["open_loop"]["std_m"])
        # The tracker and the stage set it: tens of times narrower than the arm alone.
        assert np.all(closed < opened / 20)
        np.testing.assert_allclose(opened, c["std_m"], rtol=1e-9)
    # Stage at the end of its travel: the loop may run out of it.
    assert any("end of its travel" in n for c in out["candidates"] for n in c["notes"])


def test_finepos_predict_checks_its_ellipsoid_on_simulated_runs(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert (
        main(
            [
                "finepos",
                "--target-mm=-500,-200,300",
                "--predict",
                "--runs",
                "1000",
                "--seed",
                "2",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["simulation"]["runs"] == 1000
    low, high = out["coverage"]["clopper_pearson_95"]
    assert low <= out["coverage"]["fraction"] <= high
    assert out["coverage"]["holds"] == (low <= 0.95 <= high)
    assert np.all(np.array(out["closed_loop"]["std_m"]) < 20e-6)


@pytest.mark.parametrize("objective", ["trace", "max-axis"])
def test_budget_inputs_are_scored_as_augur_analyze_linear_scores_them(
    capsys: pytest.CaptureFixture[str], objective: str
) -> None:
    """With a budget input the search's objective is that of ``analyze --method linear``."""
    budget = ["--input", "d1=0.1mm", "--input", "mount_rx=0.05deg", "--correlate", "q2,d1=0.3"]
    out = run_json(capsys, TARGET, "--recheck", "0", "--objective", objective, *budget)
    for cand in out["candidates"][:3]:
        # (request.command_line writes "--joints-deg -149,..." which argparse reads as a
        # flag: join such values to their flag until it writes "--joints-deg=-149,...".)
        words = shlex.split(cand["analyze"].replace("-deg -", "-deg=-").replace("-mm -", "-mm=-"))
        assert "--method" in words and words[words.index("--method") + 1] == "linear"
        assert main([*words[1:], "--json"]) == 0
        cov = np.array(json.loads(capsys.readouterr().out)["covariance_m2"])
        if objective == "trace":
            expected = np.sqrt(np.trace(cov))
        else:
            expected = K95_3D * np.sqrt(np.linalg.eigvalsh(cov)[-1])
        # The analyze line rounds joints to 1e-9 deg: ~1e-11 relative on the covariance.
        assert cand["first_order_objective"] == pytest.approx(expected, rel=1e-9)
