"""The report bundle as a lab user gets it: PNG figures, report.html, report.pdf (issue 11, 1-2)."""

from __future__ import annotations

import math
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.dashboard.app import REPORT_PDF_SIZE, Dashboard
from app.dashboard.compute import robot_model
from app.formats.export import PNG_SCALE, Export, missing_reason, write_pngs
from app.formats.report_page import sensitivity_rows
from kinematics.chain import forward_pose
from tests.app.conftest import LINEAR, settle

needs_chromium = pytest.mark.skipif(
    missing_reason() is not None, reason=f"static export unavailable: {missing_reason()}"
)


def test_sensitivity_coefficients_are_finite_differences_of_the_model(
    dashboard: Dashboard,
) -> None:
    settle(dashboard, LINEAR)
    shown = dashboard.shown
    assert shown is not None
    settings, result = shown.computed.settings, shown.computed.result
    robot = robot_model(settings.robot)
    x = settings.to_inputs(robot).nominal
    rows = dict((name, cells) for name, _, cells in sensitivity_rows(settings, result))
    # Central differences, h = 1e-6 rad / 1e-9 m: truncation ~h^2 * p''' ~ 1e-12, far below.
    for j, name, h, per in ((1, "q2", 1e-6, math.pi / 180 * 1e6), (7, "sy", 1e-9, 1.0)):
        step = np.zeros(9)
        step[j] = h
        dp = (forward_pose(robot, x + step)[1] - forward_pose(robot, x - step)[1]) / (2 * h)
        for a in range(3):
            assert rows[name][a][0] == pytest.approx(dp[a] * per, rel=1e-6, abs=1e-6)
    # Shares of each axis sum to one, and contributions combine to the first-order std.
    std_um = np.sqrt(np.diag(result.first_order.covariance_m2)) * 1e6
    for a in range(3):
        assert sum(cells[a][2] for cells in rows.values()) == pytest.approx(1.0)
        combined = math.sqrt(sum(cells[a][1] ** 2 for cells in rows.values()))
        assert combined == pytest.approx(std_um[a], rel=1e-9)


def test_without_chromium_every_skipped_file_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import plotly.graph_objects as go

    monkeypatch.setattr("app.formats.export.chrome_path", lambda: None)
    out = write_pngs({"pdfs": go.Figure(), "budget": go.Figure()}, tmp_path)
    assert out == Export(
        (),
        tuple(
            f"{n}.png skipped: no Chrome or Chromium found (install chromium, e.g. "
            "apt-get install chromium)"
            for n in ("pdfs", "budget")
        ),
    )


def test_the_exports_drive_the_headless_shell_unless_browser_path_names_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from app.formats import export

    def executable(name: str) -> Path:
        path = tmp_path / name
        path.write_text("#!/bin/sh\n")
        path.chmod(0o755)
        return path

    shell, chosen = executable("chromium-headless-shell"), executable("my-chrome")
    monkeypatch.setenv("PATH", f"{tmp_path}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.delenv("BROWSER_PATH", raising=False)
    assert export.chrome_path() == str(shell)
    monkeypatch.setenv("BROWSER_PATH", str(chosen))  # kaleido's own variable, kept
    assert export.chrome_path() == str(chosen)


@needs_chromium
@pytest.mark.slow
def test_bundle_has_report_layout_pngs_a_report_page_and_its_pdf(
    dashboard: Dashboard, monkeypatch: pytest.MonkeyPatch
) -> None:
    import kaleido

    # The page kaleido renders the figures in, as it writes it for this export.
    pages: list[str] = []
    generate = kaleido.PageGenerator.generate_index
    monkeypatch.setattr(
        kaleido.PageGenerator,
        "generate_index",
        lambda self: pages.append(generate(self)) or pages[-1],
    )
    settle(dashboard, LINEAR)
    dashboard.png_figures = True
    try:
        start = time.perf_counter()
        bundle = dashboard.save_report_for(None)
        elapsed = time.perf_counter() - start
    finally:
        dashboard.png_figures = False
    assert bundle is not None
    names = set(bundle.files)
    assert {"pdfs.png", "budget.png", "report.html", "report.pdf"} <= names, bundle.notes
    with Image.open(bundle.folder / "pdfs.png") as image:
        # The paper's 2 x 2 layout at the report size, not the side panel's 1-column strip.
        assert image.size == (REPORT_PDF_SIZE[0] * PNG_SCALE, REPORT_PDF_SIZE[1] * PNG_SCALE)
    pdf = (bundle.folder / "report.pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    # Every page A4 (210 x 297 mm = 595.3 x 841.9 pt), not Chromium's default Letter.
    boxes = re.findall(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", pdf)
    assert boxes and all(
        abs(float(w) - 595.3) < 1.0 and abs(float(h) - 841.9) < 1.0 for w, h in boxes
    ), boxes
    page = (bundle.folder / "report.html").read_text()
    assert "<title>augur report" in page and "Uncertainty budget with sensitivity" in page
    assert re.search(r"<td class=l>q1</td><td>0 deg</td><td>0.1 deg</td>", page)
    assert '<img src="pdfs.png"' in page and "joints (0, -60, 90, -120, -90, 0) deg" in page
    notes = " ".join(bundle.notes)
    assert "png" not in notes.replace("view.png", "")  # only the browser-less view is skipped
    # Its scripts are files on this machine (plotly.js from plotly's package): no MathJax
    # from a CDN, kaleido's default, which would reach off the lab network at every export.
    (page_html,) = pages
    scripts = re.findall(r'<script src="([^"]+)"', page_html)
    assert scripts and all(src.startswith("file://") for src in scripts), scripts
    print(f"bundle with PNGs and PDF in {elapsed:.1f} s")


def test_figure_pages_have_a_title_and_the_inputs_caption(dashboard: Dashboard) -> None:
    from html.parser import HTMLParser

    from app.formats.report import FIGURE_TITLES
    from app.formats.report_page import inputs_caption

    class Page(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.tags: list[str] = []
            self.text: dict[str, str] = {}

        def handle_starttag(self, tag: str, attrs: object) -> None:
            self.tags.append(tag)

        def handle_endtag(self, tag: str) -> None:
            self.tags.pop()

        def handle_data(self, data: str) -> None:
            if self.tags and data.strip():
                tag = self.tags[-1]
                self.text[tag] = self.text.get(tag, "") + data

    settle(dashboard, LINEAR)
    bundle = dashboard.save_report_for(None)
    assert bundle is not None and dashboard.shown is not None
    result = dashboard.shown.computed.result
    caption = inputs_caption(LINEAR, result.robot)
    for stem in ("pdfs", "budget"):
        page = Page()
        page.feed((bundle.folder / f"{stem}.html").read_text(encoding="utf-8"))
        assert page.text.get("title") == f"augur: {FIGURE_TITLES[stem]}"
        assert caption in page.text.get("p", ""), stem
