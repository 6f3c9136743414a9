"""The Plan tab: server side on the shared dashboard, and end to end in headless Chromium."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
import viser

from app.dashboard.app import Dashboard
from app.dashboard.plan_panel import candidates_markdown, rank_color
from hardware.sim import SimulatedBackend
from tests.app.browser import CANVAS, LOW_DPR, chromium, chromium_missing_reason, page_url
from tests.app.conftest import LINEAR

REASON = chromium_missing_reason()


def _wait_until(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_rank_colours_go_from_green_to_red() -> None:
    best, worst = rank_color(0, 8), rank_color(7, 8)
    assert best[1] > best[0] and worst[0] > worst[1]


def test_find_then_use_sets_the_pose(dashboard: Dashboard) -> None:
    panel = dashboard.plan
    panel.target[0].value, panel.target[1].value, panel.target[2].value = -500.0, -200.0, 300.0
    panel._plan_job()
    result = panel.result
    assert result is not None and len(result.candidates) >= 4
    assert "candidates" in panel.table.content and "| 1 |" in panel.table.content
    assert candidates_markdown(result) == panel.table.content
    # Ghost arms for every candidate, the best drawn in green.
    visible = [g for g in panel._ghosts if g.visible]
    assert len(visible) == min(8, len(result.candidates))
    panel.choice.value = panel.choice.options[1]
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


@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.skipif(REASON is not None, reason=f"browser test skipped: {REASON}")
def test_in_the_browser_a_reachable_target_gives_candidates_and_use_moves_the_pose(
    tmp_path: Path,
) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    backend = SimulatedBackend(seed=3)
    dash = Dashboard(server, backend, tmp_path, initial=LINEAR, png_figures=False)
    # Screenshots for a person to look at (AUGUR_SHOTS=folder); nothing checks them.
    shots = os.environ.get("AUGUR_SHOTS")
    try:
        assert dash.wait_idle(60.0)
        before = dash.shown.computed.result.std_m.copy()
        with chromium() as browser:
            # The screenshots at the sizes a person looks at; else a smaller page, its
            # 3-D view at half density (nothing here looks at it: the CPU it costs).
            width, height, dpr = (1920, 1080, None) if shots else (1280, 800, LOW_DPR)
            page = browser.new_page(viewport={"width": width, "height": height})
            # Software WebGL on a loaded machine: a screenshot can take most of a minute.
            page.set_default_timeout(180_000)
            page.goto(page_url(server.get_port(), dpr=dpr))
            page.wait_for_selector(CANVAS)
            # The tab strip keeps re-laying out while the 3-D view loads: playwright never
            # finds the tab "stable", so the click is forced (it is still a real click).
            page.get_by_role("tab", name="Plan").click(force=True)
            page.get_by_role("button", name="Find configurations").click()
            page.get_by_text("candidates for").first.wait_for(timeout=120_000)
            assert dash.plan.result is not None
            best = dash.plan.result.candidates[0]
            page.get_by_role("button", name="Use", exact=True).click()
            _wait_until(
                lambda: (
                    dash.shown is not None
                    and np.allclose(
                        dash.shown.computed.settings.joints_deg, best.joints_deg, atol=1e-5
                    )
                ),
                60.0,
                "the candidate's pose to be analysed",
            )
            after = dash.shown.computed.result
            assert not np.allclose(after.std_m, before)
            np.testing.assert_allclose(
                after.nominal_position_m, dash.plan.result.target_m, atol=1e-8
            )
            page.get_by_text(f"{after.mean_m[0] * 1e3:.4f}").first.wait_for(timeout=30_000)  # mm
            if shots:
                page.screenshot(path=str(Path(shots) / "plan-1920x1080.png"))
                page.set_viewport_size({"width": 1366, "height": 768})
                page.wait_for_timeout(2000)
                page.screenshot(path=str(Path(shots) / "plan-1366x768.png"))
    finally:
        dash.close()
        server.stop()
        backend.close()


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
