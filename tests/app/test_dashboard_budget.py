"""The σ tab's budget: group folders and scales, the budget-file upload, figure and report."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from app.dashboard.app import Dashboard
from app.dashboard.budget_panel import extra_names
from app.formats.budget import budget_from_text as read_budget_text
from app.formats.budget import budget_to_toml, pairs_from_text, read_budget
from kinematics.parameters import GROUPS, PARAMETER_NAMES
from tests.app.conftest import LINEAR, settle

EXAMPLE = Path(__file__).resolve().parents[2] / "assets" / "budget.example.toml"


@dataclass
class Uploaded:
    """What viser hands an upload callback (``event.target.value``)."""

    name: str
    content: bytes


def test_every_input_has_a_box_in_its_group_folder(dashboard: Dashboard) -> None:
    panel = dashboard.controls.budget
    assert set(panel.scale) == set(GROUPS)
    assert sorted(panel.sigma) == sorted(n for g in GROUPS for n in extra_names(g))
    assert len(panel.sigma) == len(PARAMETER_NAMES) - 9


def test_loading_the_example_budget_analyses_every_input(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    version = dashboard.load_budget(Uploaded("budget.example.toml", EXAMPLE.read_bytes()))
    assert version is not None and dashboard.wait_idle(60.0)
    shown = dashboard.shown
    assert shown is not None
    inputs = shown.computed.result.inputs
    assert inputs.names == PARAMETER_NAMES and inputs.uncertain.size == 54
    # The file's sigmas are what was analysed, pose inputs included (3 um stage).
    file = read_budget(EXAMPLE)
    for entry in file.entries:
        assert inputs.std[inputs.names.index(entry.name)] == pytest.approx(entry.sigma, rel=1e-9)
    assert "Loaded **budget.example.toml**: 54 inputs, 1 correlation" in (
        dashboard.controls.budget.status.content
    )
    budget = shown.computed.result.budget
    assert budget is not None and len(budget.input_names) == 54
    # A group scale multiplies its group, pose inputs included.
    dashboard.controls.budget.scale["stage"].value = 2.0
    assert dashboard.wait_idle(60.0)
    scaled = dashboard.shown
    assert scaled is not None
    std = scaled.computed.result.inputs.std
    for name in ("sx", "square_xy", "scale_z"):
        i = PARAMETER_NAMES.index(name)
        assert std[i] == pytest.approx(2 * inputs.std[i], rel=1e-12)
    assert std[PARAMETER_NAMES.index("d1")] == inputs.std[PARAMETER_NAMES.index("d1")]
    settle(dashboard, LINEAR)


def test_a_bad_budget_file_shows_its_error_in_the_panel(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    shown = dashboard.shown
    bad = b"[inputs.d1]\nsigma_deg = 1\n"
    assert dashboard.load_budget(Uploaded("lab.toml", bad)) is None
    status = dashboard.controls.budget.status.content
    assert "not loaded" in status and "lab.toml" in status and "not a unit of d1" in status
    assert dashboard.shown is shown  # nothing recomputed
    assert dashboard.load_budget(Uploaded("x.bin", b"\xff\xfe")) is None
    assert "not UTF-8" in dashboard.controls.budget.status.content


def test_a_bad_box_is_refused_with_its_name(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    shown = dashboard.shown
    dashboard.controls.budget.sigma["d2"].value = -1.0
    assert dashboard.wait_idle(30.0)
    assert dashboard.shown is shown
    assert dashboard.last_error is not None and "σ d2 (µm) is -1" in dashboard.last_error
    settle(dashboard, LINEAR)


def test_the_report_bundle_records_the_whole_budget(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    dashboard.controls.budget.sigma["d1"].value = 100.0  # um
    dashboard.controls.budget.scale["geometry"].value = 3.0
    assert dashboard.wait_idle(60.0)
    bundle = dashboard.save_report_for(None)
    assert bundle is not None and "budget.toml" in bundle.files
    written = read_budget(bundle.folder / "budget.toml")
    d1 = written.entry("d1")
    assert d1 is not None and d1.sigma == pytest.approx(300e-6)  # the scale applied
    assert written.entry("q1") is not None
    inputs = json.loads((bundle.folder / "inputs.json").read_text())
    assert "--budget budget.toml" in inputs["command"]
    assert {row["name"] for row in inputs["budget"]} >= {"q1", "d1"}
    stats = json.loads((bundle.folder / "stats.json").read_text())
    by_input = stats["result"]["uncertainty_budget"]["by_input"]
    assert np.isclose(sum(v["shares"]["total"] for v in by_input.values()), 1.0)
    settle(dashboard, LINEAR)


def test_typed_correlations_are_analysed_once_applied(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    panel = dashboard.controls.budget
    panel.sigma["theta2"].value = 100.0  # urad
    panel.sigma["theta3"].value = 200.0
    assert dashboard.wait_idle(60.0)
    before = dashboard.shown
    # The browser sends the box at each keystroke: typing alone analyses nothing.
    panel.pairs.value = "theta3,theta2=0."
    assert dashboard.wait_idle(30.0) and dashboard.shown is before
    panel.pairs.value = "theta3,theta2=0.4; d2,d3=-0.25"
    dashboard.apply_correlations()
    assert dashboard.wait_idle(60.0)
    # d2 and d3 have no sigma: refused, saying so, and the box is put back.
    assert dashboard.last_error is not None and "d2 is not in the budget" in dashboard.last_error
    assert dashboard.shown is before and panel.pairs.value == ""
    panel.sigma["d2"].value = 50.0  # um
    panel.sigma["d3"].value = 50.0
    assert dashboard.wait_idle(60.0)
    panel.pairs.value = "theta3,theta2=0.4; d2,d3=-0.25"
    assert dashboard.apply_correlations() is not None
    assert dashboard.wait_idle(60.0)
    assert "Correlations applied: 2 pair(s)" in panel.status.content
    shown = dashboard.shown
    assert shown is not None
    inputs = shown.computed.result.inputs
    assert inputs.covariance is not None
    i, j = inputs.names.index("theta2"), inputs.names.index("theta3")
    # The covariance analysed: r * u_i * u_j in SI units, exactly as typed.
    assert inputs.covariance[i, j] == pytest.approx(0.4 * 100e-6 * 200e-6, rel=1e-12)
    k, m = inputs.names.index("d2"), inputs.names.index("d3")
    assert inputs.covariance[k, m] == pytest.approx(-0.25 * 50e-6 * 50e-6, rel=1e-12)
    # What the reproduce line's budget.toml (and the report bundle) will hold.
    pairs = (("theta2", "theta3", 0.4), ("d2", "d3", -0.25))
    assert shown.computed.settings.budget.correlations == pairs
    assert read_budget_text(budget_to_toml(shown.computed.settings.budget)).correlations == pairs
    # A bad pair is not applied: the panel says why, the box keeps it for mending, and
    # nothing is recomputed; another input's change still analyses the applied pairs.
    panel.pairs.value = "theta2,theta3=1.5"
    assert dashboard.apply_correlations() is None
    assert "correlations not applied" in panel.status.content
    assert "[-1, 1]" in panel.status.content and panel.pairs.value == "theta2,theta3=1.5"
    panel.pairs.value = "theta2 theta3 0.4"
    assert dashboard.apply_correlations() is None
    assert "expected NAME1,NAME2=R" in panel.status.content
    assert dashboard.wait_idle(30.0) and dashboard.shown is shown
    panel.sigma["d2"].value = 60.0
    assert dashboard.wait_idle(60.0)
    assert (
        dashboard.shown is not None
        and dashboard.shown.computed.settings.budget.correlations == pairs
    )
    settle(dashboard, LINEAR)
    assert panel.pairs.value == "" and panel.applied == ()  # the settings shown put it back


def test_a_loaded_budget_fills_the_correlations_box(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    assert dashboard.load_budget(Uploaded("budget.example.toml", EXAMPLE.read_bytes()))
    assert dashboard.wait_idle(60.0)
    file = read_budget(EXAMPLE)
    assert file.correlations  # the example has one
    assert pairs_from_text(dashboard.controls.budget.pairs.value) == file.correlations
    settle(dashboard, LINEAR)
