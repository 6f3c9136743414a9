"""Figures and tables of a result: valid plotly, densities in the plotted units, budget."""

from __future__ import annotations

import csv
import io

import numpy as np
import plotly.graph_objects as go
import pytest

from app.dashboard.compute import robot_model
from app.dashboard.figures import (
    budget_figure,
    first_order_pdfs,
    input_pdf_curve,
    panel_domains,
    pdf_figure,
)
from app.dashboard.tables import stats_markdown, summary_markdown
from app.formats.budget import budget_from_flags
from app.formats.request import PAPER_TABLE2
from app.formats.results import stats_csv
from kinematics.analysis import analyze
from kinematics.results import UncertaintyResult
from tests.app.conftest import LINEAR


def _results(settings=LINEAR, method="linear") -> tuple[UncertaintyResult, UncertaintyResult]:  # type: ignore[no-untyped-def]
    robot = robot_model(settings.robot)
    inputs = settings.to_inputs(robot)
    first = analyze(robot, inputs, "linear")
    result = first if method == "linear" else analyze(robot, inputs, method, samples=20_000, seed=3)
    return result, first


def test_the_overlay_is_the_linear_result_from_the_first_order_every_result_carries() -> None:
    result, first = _results(method="mc")
    overlay = first_order_pdfs(result)
    assert overlay is not None and first_order_pdfs(first) is None
    for k in range(3):  # the same first order, so the same Gaussian to float64 rounding
        np.testing.assert_allclose(overlay[k].grid_m, first.pdfs[k].grid_m, rtol=0, atol=1e-15)
        np.testing.assert_allclose(
            overlay[k].density_per_m, first.pdfs[k].density_per_m, rtol=1e-12
        )


def _area(fig: go.Figure, name: str, axis: str) -> float:
    trace = next(t for t in fig.data if t.name == name and t.xaxis == axis)
    x, y = np.asarray(trace.x, float), np.asarray(trace.y, float)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


@pytest.mark.parametrize("columns", [1, 2, 4])
def test_panel_domains_are_valid_and_disjoint(columns: int) -> None:
    domains = panel_domains(columns)
    for x0, x1, y0, y1 in domains:
        assert 0.0 <= x0 < x1 <= 1.0 and 0.0 <= y0 < y1 <= 1.0
    for i in range(4):
        for j in range(i + 1, 4):
            a, b = domains[i], domains[j]
            assert a[1] <= b[0] or b[1] <= a[0] or a[3] <= b[2] or b[3] <= a[2]


@pytest.mark.parametrize("method", ["linear", "mc"])
def test_pdf_figure_is_valid_plotly_with_unit_area_densities(method: str) -> None:
    result, first = _results(method=method)
    fig = pdf_figure(result, input_index=1, columns=2)
    go.Figure(fig.to_plotly_json())  # full validation: raises on any invalid property
    # Densities per um over um (per deg over deg for the input) integrate to one; the
    # Gaussian curves span +/-4 sigma or more and the histogram its sample range, so the
    # trapezoid areas are within 1e-3 of one (the tails beyond 4 sigma hold 6e-5).
    assert _area(fig, "input q2 (normal)", "x") == pytest.approx(1.0, abs=1e-3)
    for axis in ("x2", "x3", "x4"):
        name = "first-order Gaussian" if method != "linear" else "first order (GUM)"
        assert _area(fig, name, axis) == pytest.approx(1.0, abs=2e-3)


def test_input_pdf_curve_in_degrees_and_micrometres() -> None:
    robot = robot_model("ur5")
    inputs = LINEAR.replace(joint_dist="uniform").to_inputs(robot)
    x, y = input_pdf_curve(inputs, 0)
    half_deg = np.sqrt(3.0) * LINEAR.joint_sigma_deg[0]
    assert y.max() == pytest.approx(1.0 / (2.0 * half_deg), rel=1e-12)
    xs, ys = input_pdf_curve(inputs, 6)
    peak = 1.0 / (np.sqrt(2.0 * np.pi) * LINEAR.stage_sigma_um[0])
    assert ys.max() == pytest.approx(peak, rel=1e-3) and abs(xs).max() > 4 * 15.0


def test_exact_input_and_degenerate_axis_are_annotated_not_plotted() -> None:
    result, _ = _results(PAPER_TABLE2, "lotus")
    fig = pdf_figure(result, input_index=3)
    notes = " ".join(a.text for a in fig.layout.annotations)
    assert "q4 is exact" in notes
    assert "numerical floor" in notes  # z of Table 2: no spread, moments undefined
    go.Figure(fig.to_plotly_json())
    (spike,) = [t for t in fig.data if t.xaxis == "x4"]  # a point mass, not a density
    assert list(spike.x) == [0.0, 0.0]
    assert "undefined" in stats_markdown(result)


def test_budget_bars_are_shares_in_percent_summing_to_100() -> None:
    _, first = _results()
    fig = budget_figure(first.budget)
    go.Figure(fig.to_plotly_json())
    groups = [t for t in fig.data if t.xaxis == "x"]
    assert {t.name for t in groups} == {"encoders", "stage"}
    # rows x, y, z, total: the groups' shares stack to 100 % (no correlation here)
    total = np.sum([np.asarray(t.x, float) for t in groups], axis=0)
    np.testing.assert_allclose(total, 100.0, rtol=1e-9)
    with pytest.raises(ValueError, match="no budget"):
        budget_figure(None)


def test_budget_pareto_shows_the_top_ten_sources_and_their_cumulative_share() -> None:
    settings = LINEAR.replace(
        flag_budget=budget_from_flags(
            [f"d{i}=0.05mm" for i in range(1, 7)] + ["dT=1K", "mount_rx=1mrad", "a2=0.1mm"], []
        )
    )
    _, first = _results(settings)
    fig = budget_figure(first.budget)
    go.Figure(fig.to_plotly_json())
    bars = next(t for t in fig.data if t.type == "bar" and t.xaxis == "x2")
    line = next(t for t in fig.data if t.type == "scatter" and t.xaxis == "x2")
    budget = first.budget
    assert budget is not None
    top = [budget.input_names[j] for j in budget.ranked()[:10]]
    assert list(bars.x) == top and len(top) == 10
    values = np.asarray(bars.y, float)
    assert np.all(np.diff(values) <= 0)
    np.testing.assert_allclose(np.asarray(line.y, float), np.cumsum(values))
    np.testing.assert_allclose(values, 100 * budget.total_shares[list(budget.ranked()[:10])])
    groups = {t.name for t in fig.data if t.xaxis == "x"}
    assert groups == {"encoders", "stage", "geometry", "mounting", "thermal"}


def test_stats_csv_round_trips_the_numbers() -> None:
    result, _ = _results()
    rows = list(csv.DictReader(io.StringIO(stats_csv(result))))
    np.testing.assert_array_equal([float(r["mean_m"]) for r in rows], result.mean_m)
    np.testing.assert_array_equal([float(r["std_m"]) for r in rows], result.std_m)
    text = summary_markdown(result, 25.0)
    assert "×25" in text and "semi-axes" in text
