"""Layout items of issue 11 (item 7) that the server decides: titles, units, wording."""

from __future__ import annotations

import re

from app.dashboard.app import Dashboard
from app.dashboard.figures import pdf_figure
from app.dashboard.tables import stats_markdown
from tests.app.conftest import LINEAR, settle


def test_panel_titles_sit_in_pixels_above_their_panels(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    shown = dashboard.shown
    assert shown is not None
    for columns in (1, 2):
        fig = pdf_figure(shown.computed.result, 0, columns=columns)
        title = next(a for a in fig.layout.annotations if a.text.startswith("a) PDF"))
        # At the top of the panel plus a fixed pixel offset, inside the top margin: a paper
        # offset (y1 + 0.02) grew with the figure height and clipped the title.
        assert title.y == fig.layout.yaxis.domain[1] and 0 < title.yshift < fig.layout.margin.t


def test_statistics_in_one_chosen_unit(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR)
    shown = dashboard.shown
    assert shown is not None
    result = shown.computed.result
    um = stats_markdown(result, "µm")
    mm = stats_markdown(result, "mm")
    std_um = float(re.search(r"\| \*\*x\*\* \| [^|]+ \| ([^|]+) \|", um).group(1))  # type: ignore[union-attr]
    std_mm = float(re.search(r"\| \*\*x\*\* \| [^|]+ \| ([^|]+) \|", mm).group(1))  # type: ignore[union-attr]
    assert std_um == float(f"{result.std_m[0] * 1e6:.4g}") and std_mm == float(
        f"{result.std_m[0] * 1e3:.4g}"
    )
    assert "std (mm)" in mm and "(µm)" not in mm.split("\n")[3]
    dashboard.stats_unit.value = "mm"
    try:
        assert "std (mm)" in dashboard.stats.content
    finally:
        dashboard.stats_unit.value = "µm"


def test_lotus_reports_grid_points_and_greys_out_samples(dashboard: Dashboard) -> None:
    only_q1 = LINEAR.replace(
        method="lotus", joint_sigma_deg=(0.1, 0, 0, 0, 0, 0), stage_sigma_um=(0.0, 0.0, 0.0)
    )
    settle(dashboard, only_q1)
    assert "20,001 grid points" in dashboard.summary.content
    assert "samples" not in dashboard.summary.content
    assert dashboard.controls.samples.disabled
    assert "the MC samples box does not apply" in dashboard.controls.method_note.content
    settle(dashboard, LINEAR.replace(method="mc", samples=20_000))
    assert not dashboard.controls.samples.disabled
    settle(dashboard, LINEAR)


def test_next_steps_plots_say_no_data_yet(dashboard: Dashboard) -> None:
    panel = dashboard.next_steps
    for plot in (panel.encoder_plot, panel.tracker_plot, panel.loop_plot):
        texts = [a.text for a in plot.figure.layout.annotations]
        if texts:  # a test before may have filled it; an untouched plot says so
            assert texts == ["no data yet"] or plot.figure.data
        assert not plot.figure.layout.xaxis.visible or plot.figure.data
