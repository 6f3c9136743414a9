"""End to end in headless Chromium: the page draws the robot, a typed joint value changes
the statistics, the report button writes the bundle with the browser's 3-D render, and a
browser that joins late sees the shared current state.

Skipped, with the reason, where Chromium or playwright is missing (CI installs both).
A first frame takes 13-19 s here (software WebGL), so this is one test doing it all.
"""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
import pytest
import viser

from app.dashboard.app import Dashboard
from app.dashboard.scene import LIGHT_KEPT, LIGHT_RENDERING_LABEL, renderer_line
from hardware.sim import SimulatedBackend
from tests.app.browser import (
    chromium,
    chromium_missing_reason,
    page_url,
    wait_for_stable_canvas,
)
from tests.app.conftest import LINEAR

REASON = chromium_missing_reason()
LIGHT_BOX_CHECKED = f"""(() => {{
  const label = Array.from(document.querySelectorAll("label"))
    .find((l) => l.textContent.trim() === "{LIGHT_RENDERING_LABEL}");
  const box = label && document.getElementById(label.htmlFor);
  return box ? box.checked : null;
}})()"""
pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(REASON is not None, reason=f"browser test skipped: {REASON}"),
]


def _wait_until(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_page_draws_the_robot_updates_statistics_and_saves_a_report(tmp_path: Path) -> None:
    from PIL import Image

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    backend = SimulatedBackend(seed=2)
    dash = Dashboard(server, backend, tmp_path, initial=LINEAR, png_figures=False)
    try:
        assert dash.wait_idle(60.0)
        with chromium() as browser:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            console: list[str] = []
            page.on("console", lambda message: console.append(message.text))
            page.goto(page_url(server.get_port()))
            shot = wait_for_stable_canvas(page, timeout_s=90.0)
            # Headless Chromium renders WebGL in software: the page's script finds it and
            # keeps the light rendering every browser starts with (no environment map,
            # no shadows).
            _wait_until(
                lambda: renderer_line(console) is not None, 30.0, "the page's WebGL renderer check"
            )
            said = renderer_line(console)
            assert said is not None and "SwiftShader" in said and LIGHT_KEPT in said, said
            assert page.evaluate(LIGHT_BOX_CHECKED) is True
            # The robot is drawn: hiding its meshes changes a good share of the canvas
            # (about 9 % of this view here; the grid and background stay).
            dash.scene.urdf.show_visual = False
            bare = wait_for_stable_canvas(page, timeout_s=30.0)
            dash.scene.urdf.show_visual = True
            with_arm = np.asarray(Image.open(io.BytesIO(shot)).convert("L"), dtype=np.int16)
            without = np.asarray(Image.open(io.BytesIO(bare)).convert("L"), dtype=np.int16)
            changed = float((np.abs(with_arm - without) > 30).mean())
            assert changed > 0.03, f"hiding the robot changed only {changed:.2%} of the view"

            assert dash.shown is not None
            before = dash.shown.computed.result.mean_m.copy()
            (display,) = dash.displays.values()  # this browser's statistics table
            stats_before = display.stats.content
            row = page.locator("div.mantine-Flex-root", has=page.get_by_text("q1 (°)", exact=True))
            box = row.locator("input.mantine-NumberInput-input").first
            box.fill("25")
            box.press("Enter")
            _wait_until(
                lambda: (
                    dash.shown is not None and dash.shown.computed.settings.joints_deg[0] == 25.0
                ),
                30.0,
                "the typed joint value to be analysed",
            )
            assert (dash.shown.computed.result.mean_m != before).any()
            # The statistics give positions in mm (4 decimals) on their own line.
            new_mean = f"{dash.shown.computed.result.mean_m[0] * 1e3:.4f}"
            page.get_by_text(new_mean).first.wait_for(timeout=15000)
            assert display.stats.content != stats_before

            # The plotly modebar offers the PNG download and no cloud button.
            titles = page.locator(".modebar-btn").evaluate_all(
                "els => els.map(e => e.getAttribute('data-title') || '')"
            )
            assert "Download plot as a PNG" in titles
            assert not [t for t in titles if "Chart Studio" in t or "cloud" in t.lower()]

            page.get_by_role("button", name="Save report bundle").click()
            page.get_by_text("Report saved").first.wait_for(timeout=60000)
            page.close()
            # A browser joining late sees the shared current state (no 3-D frame needed).
            late = browser.new_page(viewport={"width": 1280, "height": 800})
            late.goto(page_url(server.get_port()))
            late.get_by_text(new_mean).first.wait_for(timeout=30000)
            late_row = late.locator(
                "div.mantine-Flex-root", has=late.get_by_text("q1 (°)", exact=True)
            )
            assert late_row.locator("input.mantine-NumberInput-input").first.input_value() == "25"
            late.close()
        folders = list(tmp_path.glob("augur-report-*"))
        assert len(folders) == 1
        names = {p.name for p in folders[0].iterdir()}
        assert {
            "view.png",
            "pdfs.html",
            "budget.html",
            "stats.csv",
            "stats.json",
            "inputs.json",
            "command.txt",
        } <= names
        # The size the server asks for (``RENDER_SIZE``); the page draws it at its canvas's
        # density (half here, page_url) and scales it to that size.
        view = Image.open(folders[0] / "view.png")
        assert view.size == (1280, 960)
        levels = np.asarray(view.convert("L"), dtype=np.int16)
        assert int(levels.max()) - int(levels.min()) > 40, "the saved 3-D view is blank"
    finally:
        dash.close()
        server.stop()
        backend.close()
