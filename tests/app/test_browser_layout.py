"""In headless Chromium: a browser that joins late sees the shared current state, and the
four PDF panels are on screen without scrolling at 1366 x 768 and at 1920 x 1080 (issue 11,
item 7), all on one page (``late``). Skipped where Chromium or playwright is missing."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from app.dashboard.app import Dashboard
from app.dashboard.display import BrowserDisplay, pdf_aspect
from tests.app.browser import CANVAS, chromium, chromium_missing_reason, page_url
from tests.app.conftest import simulated_dashboard
from tests.hardware.emulator_process import wait_for

REASON = chromium_missing_reason()
pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.xdist_group("browser_layout"),
    pytest.mark.skipif(REASON is not None, reason=f"browser test skipped: {REASON}"),
]
# What the page shows: its window's height in CSS px (which its script reports for the
# server to size the PDF figure to), its canvas's pixel height (what it reports as its
# camera's image_height, the server's fallback), the PDF figure's height over
# width as last drawn (viser draws a plot at its panel's width times the aspect the server
# gave it), and the figure's four panel titles and four x-axis titles (the bottom of each
# panel) as page boxes [text, left, top, right, bottom] in CSS px.
PAGE = f"""() => {{
  const canvas = document.querySelector({CANVAS!r});
  const boxes = (els) => els.map((e) => {{ const r = e.getBoundingClientRect();
    return [e.textContent, r.left, r.top, r.right, r.bottom]; }});
  const titles = Array.from(document.querySelectorAll("text.annotation-text"))
    .filter((t) => /^[abcd]\\) PDF/.test(t.textContent));
  const plot = titles.length ? titles[0].closest(".js-plotly-plot") : null;
  const axes = plot ? Array.from(plot.querySelectorAll("text.xtitle, text.x2title, "
    + "text.x3title, text.x4title")) : [];
  const drawn = plot && plot.layout && plot.layout.width
    ? plot.layout.height / plot.layout.width : null;
  return [window.innerHeight, canvas ? canvas.height : null, drawn,
    boxes(titles).concat(boxes(axes))];
}}"""
# The page's own density, what a user gets: under software WebGL (here) light rendering
# fixes it at LIGHT_PIXEL_RATIO of the screen's (no adaptive density, which would re-size
# the canvas's pixels on a slow page). The layout is in CSS pixels either way.
DPR = None
STABLE_S = 0.5
SIZES = [(1366, 768), (1920, 1080)]


@pytest.fixture(scope="module")
def dash(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dashboard]:
    reports = Path(tmp_path_factory.mktemp("reports"))
    with simulated_dashboard(reports, seed=3, served=True) as dashboard:
        yield dashboard


@dataclass
class Late:
    """A page that joined after another client had changed the pose, and its display."""

    page: Any
    display: BrowserDisplay
    mean_text: str  # the statistics' first mean coordinate (mm) when it joined


@pytest.fixture(scope="module")
def late(dash: Dashboard) -> Iterator[Late]:
    """One page for every check here, opened once another client has set q1 to 25°.

    The change comes over the websocket as the browser's number box sends it (a
    ``GuiUpdateMessage``, ``RawClient``), from a client that has left when the page
    joins. A page load is most of a browser test's cost (about 13 CPU-seconds of
    Chromium): the layout at both sizes is checked on this same page (see
    ``test_the_four_pdfs_are_on_screen_without_scrolling``).
    """
    from app.dashboard.rawclient import RawClient

    # Not the pose already, nor its numbers: else the page would show them anyway.
    assert dash.shown is not None and dash.shown.computed.settings.joints_deg[0] != 25.0
    mean_before = f"{dash.shown.computed.result.mean_m[0] * 1e3:.4f}"
    with RawClient(dash.server.get_port()) as other:
        other.update(dash.controls.joints[0], value=25.0)
        wait_for(
            lambda: dash.shown is not None and dash.shown.computed.settings.joints_deg[0] == 25.0,
            60.0,
            "the other client's joint value to be analysed",
        )
        assert dash.wait_idle(60.0)
    wait_for(lambda: not dash.server.get_clients(), 30.0, "the other client to leave")
    mean_text = f"{dash.shown.computed.result.mean_m[0] * 1e3:.4f}"
    assert mean_text != mean_before
    before = set(dash.displays)
    with chromium() as browser:
        width, height = SIZES[0]
        page = browser.new_page(viewport={"width": width, "height": height})
        page.set_default_timeout(120_000)  # software WebGL on a loaded machine is slow
        try:
            page.goto(page_url(dash.server.get_port(), dpr=DPR))
            wait_for(lambda: set(dash.displays) - before, 90.0, "the browser's display")
            (client_id,) = set(dash.displays) - before
            yield Late(page, dash.displays[client_id], mean_text)
        finally:
            page.close()


def _fitted_boxes(page: Any, dash: Dashboard, display: BrowserDisplay) -> list[Any]:
    """Return the figure's boxes once the page shows the figure fitted to its window.

    The page reports its window's height (CSS px, into its display's window-height box)
    and its canvas size with its camera, the server refits the figure to the window
    (``BrowserDisplay.fit_to_window``) and sends it, the page draws it: until then the
    boxes are those of a figure for another height. Then they move for a while more
    (plotly's automatic margins redraw it): they are taken once unchanged for ``STABLE_S``.
    The box must hold the window's height: a page at 2 device pixels per CSS pixel
    reports a canvas twice as high, which the server must not size the figure to.
    """
    deadline = time.monotonic() + 90.0
    boxes: list[Any] = []
    while time.monotonic() < deadline:
        window_height, canvas_height, drawn, again = page.evaluate(PAGE)
        aspect = pdf_aspect(window_height)
        fitted = (
            display.window_height.value == window_height
            and display.client.camera.image_height == canvas_height
            and abs(float(display.pdf_plot.aspect) - aspect) < 1e-3
            and dash.wait_idle(0.0)
            and drawn is not None
            and abs(drawn - aspect) < 1e-3
            and len(again) == 8
        )
        if fitted and again == boxes:
            return boxes
        boxes = again if fitted else []
        page.wait_for_timeout(STABLE_S * 1000)
    raise AssertionError(f"the PDF figure did not settle at the window's height: {boxes}")


def test_a_browser_joining_late_sees_the_current_state(late: Late) -> None:
    page = late.page
    # The statistics (mm, 4 decimals) and the number box of the pose the other client set.
    page.get_by_text(late.mean_text).first.wait_for(timeout=60_000)
    row = page.locator("div.mantine-Flex-root", has=page.get_by_text("q1 (°)", exact=True))
    assert row.locator("input.mantine-NumberInput-input").first.input_value() == "25"


@pytest.mark.parametrize("size", SIZES)
def test_the_four_pdfs_are_on_screen_without_scrolling(
    dash: Dashboard, late: Late, size: tuple[int, int]
) -> None:
    """On the module's one page, its window set to ``size``.

    A window resized to a size is laid out as one opened at it: the panel is CSS, the
    canvas follows the window, and the browser reports the canvas's new height with its
    camera, from which the server refits the PDF figure (``_fitted_boxes`` waits for that
    refit and for the page to draw it, whichever size came first). Measured here: the
    eight boxes of a page opened at 1920 x 1080 and of one opened at 1366 x 768 and then
    resized to it agree to 0.1 px, and likewise the other way round. One page instead of
    one per size saves a page load (about 13 CPU-seconds of Chromium).
    """
    width, height = size
    page = late.page
    page.set_viewport_size({"width": width, "height": height})
    boxes = _fitted_boxes(page, dash, late.display)
    texts = [b[0] for b in boxes]
    assert sum(t.startswith(("a)", "b)", "c)", "d)")) for t in texts) == 4, texts
    for text, left, top, right, bottom in boxes:
        assert 0 <= left and right <= width and 0 <= top and bottom <= height, (
            f"{text!r} at ({left:.0f}, {top:.0f})-({right:.0f}, {bottom:.0f}) is outside "
            f"the {width} x {height} window"
        )
