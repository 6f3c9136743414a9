"""The Plan tab, server side on the shared dashboard (its check in headless Chromium is on
the page shared by the browser checks, ``test_browser_e2e.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from app.dashboard.app import Dashboard
from app.dashboard.plan_panel import candidates_markdown, rank_color


def test_rank_colours_go_from_green_to_red() -> None:
    best, worst = rank_color(0, 8), rank_color(7, 8)
    assert best[1] > best[0] and worst[0] > worst[1]


def test_find_then_use_sets_the_pose(dashboard: Dashboard, monkeypatch: pytest.MonkeyPatch) -> None:
    from app.dashboard import plan_panel

    built: list[object] = []
    figure = plan_panel.pdf_comparison_figure
    monkeypatch.setattr(
        plan_panel, "pdf_comparison_figure", lambda *a: built.append(a) or figure(*a)
    )
    panel = dashboard.plan
    panel.target[0].value, panel.target[1].value, panel.target[2].value = -500.0, -200.0, 300.0
    panel._plan_job()
    result = panel.result
    assert result is not None and len(result.candidates) >= 4
    # The first candidate's open- and closed-loop PDFs, built once (the new options list
    # also selects it).
    assert len(built) == 1
    assert "candidates" in panel.table.content and "| 1 |" in panel.table.content
    assert candidates_markdown(result) == panel.table.content
    # Ghost arms for every candidate, the best drawn in green.
    visible = [g for g in panel._ghosts if g.visible]
    assert len(visible) == min(8, len(result.candidates))
    panel.choice.value = panel.choice.options[1]
    assert len(built) == 2  # the second candidate's
    panel.use_selected()
    assert dashboard.wait_idle(60.0)
    shown = dashboard.shown.computed
    np.testing.assert_allclose(
        shown.settings.joints_deg, result.candidates[1].joints_deg, atol=1e-5
    )
    # The dashboard's end point is the target, and the chosen candidate's ghost arm ends
    # at the end point the scene draws.
    np.testing.assert_allclose(shown.result.nominal_position_m, result.target_m, atol=1e-8)
    np.testing.assert_allclose(
        panel._ghosts[1].points[-1, 1], dashboard.scene.end_marker.position, atol=1e-6
    )
    assert panel.pdf_plot.figure is not None


def test_a_bad_vector_is_one_message(dashboard: Dashboard) -> None:
    panel = dashboard.plan
    panel.objective.value = "direction"
    panel.vector.value = "1,2"
    with pytest.raises(ValueError, match="not three numbers"):
        panel.request()
    panel.objective.value = "trace"


def test_use_on_a_watched_live_machine_moves_nothing(dashboard: Dashboard) -> None:
    """Live without --allow-motion: no edit switch, the pose stays; with it: the switch."""
    from types import SimpleNamespace

    panel = dashboard.plan
    if panel.result is None:
        panel._plan_job()
    saved = panel.machine
    try:
        before = dashboard.shown.computed.settings
        panel.machine = SimpleNamespace(live=True, edit_target=None)  # type: ignore[assignment]
        panel.use_selected()
        assert "nothing moves" in panel.status.content
        assert dashboard.wait_idle(30.0)
        assert dashboard.shown.computed.settings == before
        switch = SimpleNamespace(value=False)
        panel.machine = SimpleNamespace(live=True, edit_target=switch)  # type: ignore[assignment]
        panel.use_selected()
        assert switch.value is True and "Move machine to slider pose" in panel.status.content
    finally:
        panel.machine = saved
