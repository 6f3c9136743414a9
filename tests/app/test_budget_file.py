"""The budget file and flags: units, round trips, the example asset, errors in one line."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.formats.budget import (
    BudgetEntry,
    UncertaintyBudget,
    budget_from_estimate,
    budget_from_flags,
    budget_from_text,
    budget_to_toml,
    pairs_from_text,
    pairs_to_text,
    parse_correlate_flag,
    parse_input_flag,
    read_budget,
)
from app.formats.request import AnalysisSettings
from kinematics.parameters import ENCODER_COUNT_RAD, PARAMETER_NAMES

EXAMPLE = Path(__file__).resolve().parents[2] / "assets" / "budget.example.toml"
POSE = ["--joints-deg", "10,-80,60,-30,70,20", "--stage-mm", "10,20,30"]


@pytest.mark.parametrize(
    ("text", "name", "sigma", "dist"),
    [
        ("d1=0.1mm", "d1", 1e-4, "normal"),
        ("theta2=0.01deg:uniform", "theta2", math.radians(0.01), "uniform"),
        ("dT=1K:arcsine", "dT", 1.0, "arcsine"),
        ("dT=2", "dT", 2.0, "normal"),
        ("scale_x=20", "scale_x", 20e-6, "normal"),
        ("square_xy=3arcsec:triangular", "square_xy", math.radians(3 / 3600), "triangular"),
        ("quant4=0.5", "quant4", 0.5 * ENCODER_COUNT_RAD, "uniform"),
        ("mount_rz=1.5e2urad", "mount_rz", 150e-6, "normal"),
        ("sx=.5um", "sx", 0.5e-6, "normal"),
    ],
)
def test_input_flag_in_every_unit(text: str, name: str, sigma: float, dist: str) -> None:
    entry = parse_input_flag(text)
    assert entry.name == name and entry.distribution == dist
    assert entry.sigma == pytest.approx(sigma, rel=1e-15)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("d7=1mm", "unknown input 'd7'"),
        ("d1=1deg", "deg is not a unit of a length; valid units: m, mm, um"),
        ("d1=1", r"give a unit \(m, mm, um\)"),
        ("theta1=1furlong", "unknown unit 'furlong'"),
        ("d1=-1mm", "must be finite and >= 0"),
        ("d1=1mm:cauchy", "distribution 'cauchy' is unknown"),
        ("d1 0.1mm", "expected NAME=SIGMA"),
    ],
)
def test_bad_input_flags_name_the_problem(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_input_flag(text)


def test_correlate_flag() -> None:
    assert parse_correlate_flag("theta3,theta2=-0.4") == ("theta2", "theta3", -0.4)
    with pytest.raises(ValueError, match=r"must be in \[-1, 1\]"):
        parse_correlate_flag("a2,a3=1.5")
    with pytest.raises(ValueError, match="with itself"):
        parse_correlate_flag("a2,a2=0.5")


def test_the_correlations_text_reads_back_what_it_writes() -> None:
    pairs = pairs_from_text(" theta3,theta2=-0.5;\n a2,a3=0.125 ;; ")
    assert pairs == (("theta2", "theta3", -0.5), ("a2", "a3", 0.125))
    assert pairs_from_text(pairs_to_text(pairs)) == pairs
    assert pairs_from_text("") == () and pairs_to_text(()) == ""
    with pytest.raises(ValueError, match=r"'a2 a3 0.1': expected NAME1,NAME2=R"):
        pairs_from_text("theta2,theta3=0.1; a2 a3 0.1")
    with pytest.raises(ValueError, match="unknown input 'zz'"):
        pairs_from_text("zz,a3=0.1")


def test_a_pair_given_twice_is_refused_and_a_later_source_overrides() -> None:
    """Flags or a file naming one pair twice (in either order) are a slip: which value was
    meant? Another source (flags over a file) overrides, through ``merged``."""
    sigmas = ["theta2=0.01deg", "theta3=0.01deg"]
    with pytest.raises(ValueError, match=r"theta2,theta3 is given twice \(0.4 and 0.5\)"):
        budget_from_flags(sigmas, ["theta2,theta3=0.4", "theta3,theta2=0.5"])
    with pytest.raises(ValueError, match="given twice"):
        budget_from_flags(sigmas, ["theta2,theta3=0.4", "theta2,theta3=0.4"])
    from_file = budget_from_flags(sigmas, ["theta2,theta3=0.4"])
    override = budget_from_flags([], ["theta3,theta2=0.5"])
    assert from_file.merged(override).correlations == (("theta2", "theta3", 0.5),)


def test_example_budget_names_every_input_with_its_source() -> None:
    budget = read_budget(EXAMPLE)
    assert budget.names == PARAMETER_NAMES
    assert all(e.sigma > 0 for e in budget.entries)
    text = EXAMPLE.read_text()
    # every table has its source in a comment beside it
    tables = re.findall(r"^\[inputs\.(\w+)\](.*)$", text, flags=re.M)
    assert len(tables) == len(PARAMETER_NAMES)
    assert all(comment.strip().startswith("#") and len(comment) > 20 for _, comment in tables)
    assert budget.correlations == (("theta2", "theta3", -0.5),)


def test_toml_round_trip_with_values_pairs_and_matrix() -> None:
    budget = UncertaintyBudget(
        (
            BudgetEntry("d1", 1e-4, value=5e-5, unit="mm", source='a "quoted" note'),
            BudgetEntry("theta2", 2e-5, unit="urad", distribution="triangular"),
            BudgetEntry("dT", 1.5, distribution="arcsine"),
        ),
        (("theta2", "d1", 0.3),),
        cte_per_k=12e-6,
    )
    for matrix in (False, True):
        back = budget_from_text(budget_to_toml(budget, matrix=matrix, header="fit of 2026"))
        assert back.names == budget.names and back.cte_per_k == budget.cte_per_k
        assert back.correlations == budget.correlations
        for a, b in zip(back.entries, budget.entries, strict=True):
            assert a.unit == b.unit and a.distribution == b.distribution
            assert a.source == b.source
            assert a.sigma == pytest.approx(b.sigma, rel=1e-12)
            assert a.value == pytest.approx(b.value, rel=1e-12)


def test_budget_from_estimate_keeps_values_sigmas_and_correlations() -> None:
    names = ["theta2", "a2", "d4"]
    std = np.array([1e-4, 2e-4, 3e-4])
    corr = np.array([[1, 0.2, 0], [0.2, 1, -0.6], [0, -0.6, 1]])
    budget = budget_from_estimate(names, [1e-4, -2e-4, 0], corr * np.outer(std, std))
    for name, u, value in zip(names, std, [1e-4, -2e-4, 0], strict=True):
        entry = budget.entry(name)
        assert entry is not None and entry.distribution == "normal"
        assert entry.sigma == pytest.approx(u, rel=1e-12) and entry.value == value
    # pairs in the order of PARAMETER_NAMES (theta, d, a): exact zeros left out
    assert budget.correlations == (
        ("theta2", "a2", pytest.approx(0.2)),
        ("d4", "a2", pytest.approx(-0.6)),
    )


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[inputs.d9]\nsigma_um = 1", r"\[inputs.d9\]: unknown input 'd9'"),
        ("[inputs.d1]\nsigma_deg = 1", "deg' is not a unit of d1; valid: m, mm, um"),
        ("[inputs.d1]\nsigma_um = 1\nsigma_mm = 1", "sigma is given twice"),
        ("[inputs.d1]\nsigma = 1", "unknown key 'sigma'"),
        ("[inputs.d1]\nsigma_um = 'a'", "is not a finite number"),
        ("[inputs.d1]\nsigma_um = -3", "must be finite and >= 0"),
        ("[inputs.d1]\nsigma_um = 3\ndistribution = 'poisson'", "distribution 'poisson'"),
        ("[inputs.d1]\ndistribution = 'normal'", "give sigma_<unit>"),
        ("[inpts.d1]\nsigma_um = 3", "unknown table or key 'inpts'"),
        ("[inputs.d1\nsigma_um = 3", "is not valid TOML"),
        ("cte_per_k = 0.5", r"cte_per_k is 0.5; it must be in \[0, 1e-3\)"),
        ("[correlation]\n'a1' = 0.5", 'must be "NAME1,NAME2"'),
        (
            "[correlation_matrix]\nnames = ['a2', 'a3']\nmatrix = [[1, 2], [2, 1]]",
            r"must be in \[-1, 1\]",
        ),
        (
            "[correlation_matrix]\nnames = ['a2', 'a3']\nmatrix = [[1, 0.5], [0.4, 1]]",
            "symmetric with ones on its diagonal",
        ),
    ],
)
def test_bad_files_fail_in_one_line_naming_the_place(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match) as info:
        budget_from_text(text, "lab.toml")
    assert "\n" not in str(info.value) and "lab.toml" in str(info.value)


def test_non_psd_correlations_are_refused_with_the_eigenvalue() -> None:
    text = (
        "[inputs.a2]\nsigma_um = 1\n[inputs.a3]\nsigma_um = 1\n[inputs.d4]\nsigma_um = 1\n"
        '[correlation]\n"a2,a3" = 0.9\n"a2,d4" = 0.9\n"a3,d4" = -0.9\n'
    )
    settings = AnalysisSettings(file_budget=budget_from_text(text))
    with pytest.raises(ValueError, match="not positive semi-definite .smallest eigenvalue -0.8"):
        settings.to_inputs()


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--input", "d7=1mm"], "unknown input 'd7'"),
        (["--input", "d1=1deg"], "not a unit of a length"),
        (
            ["--input", "a2=1um", "--input", "a3=1um", "--input", "d4=1um"]
            + ["--correlate", "a2,a3=0.9", "--correlate", "a2,d4=0.9", "--correlate", "a3,d4=-0.9"],
            "not positive semi-definite",
        ),
        (["--budget", "/nonexistent/b.toml"], "cannot read budget file"),
        (["--correlate", "d1,d2=0.5"], "d1 is not in the budget"),
        (["--group-scale", "optics=2"], "unknown group 'optics'"),
        (["--group-scale", "geometry=11"], r"must be in \[0, 10\]"),
    ],
)
def test_cli_budget_errors_exit_2_in_one_line(
    capsys: pytest.CaptureFixture[str], args: list[str], match: str
) -> None:
    assert main(["analyze", "--method", "linear", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.search(match, err), err


def test_cli_budget_file_json_lists_every_input_and_both_budgets(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["analyze", "--json", "--method", "linear", "--budget", str(EXAMPLE), *POSE]
    assert main([*args, "--input", "d1=0.3mm:uniform"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["inputs"]["budget"]
    assert [r["name"] for r in rows] == list(PARAMETER_NAMES)
    d1 = next(r for r in rows if r["name"] == "d1")
    # the flag wins over the file, in the unit it was typed in
    assert d1 == {
        "name": "d1",
        "group": "geometry",
        "unit": "mm",
        "value": 0.0,
        "sigma": pytest.approx(0.3),
        "distribution": "uniform",
        "source": "command line",
    }
    ub = out["uncertainty_budget"]
    assert list(ub["by_input"])[0] in PARAMETER_NAMES and len(ub["by_input"]) == 54
    totals = [v["shares"]["total"] for v in ub["by_input"].values()]
    assert totals == sorted(totals, reverse=True)
    assert set(ub["by_group"]) == {"encoders", "geometry", "stage", "mounting", "thermal"}
    for axis in "xyz":
        s = sum(v["shares"][axis] for v in ub["by_input"].values()) + ub["correlation"][axis]
        assert s == pytest.approx(1.0, rel=1e-9)
    assert "--budget" in out["command"] and "--input d1=0.3mm:uniform" in out["command"]


def test_cli_text_budget_and_group_scale(capsys: pytest.CaptureFixture[str]) -> None:
    base = ["analyze", "--method", "linear", "--joint-sigma-deg", "0", "--stage-sigma-um", "0"]
    assert main([*base, *POSE, "--input", "d1=0.1mm", "--input", "a2=0.1mm"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"^d1\s+geometry\s+0.1 mm", text, flags=re.M)
    assert re.search(r"^geometry\s+100.00\s+100.00\s+100.00\s+100.00", text, flags=re.M)
    assert main([*base, *POSE, "--input", "d1=0.1mm", "--group-scale", "geometry=3"]) == 0
    text = capsys.readouterr().out
    z = re.search(r"^z\s+\S+\s+\S+\s+(\S+)", text, flags=re.M)
    assert z is not None and float(z.group(1)) == pytest.approx(300.0)
    assert "--group-scale geometry=3" in text
