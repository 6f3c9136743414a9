"""In headless Chromium: the four PDF panels are on screen without scrolling at 1366 x 768
and at 1920 x 1080 (issue 11, item 7). Skipped where Chromium or playwright is missing."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.app.browser import CHROMIUM, CHROMIUM_ARGS, chromium_missing_reason
from tests.app.conftest import simulated_dashboard

REASON = chromium_missing_reason()
pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(REASON is not None, reason=f"browser test skipped: {REASON}"),
]
# The four panel titles and the four x-axis titles (the bottom of each panel) of the PDF
# figure, as page boxes [left, top, right, bottom] in CSS px.
BOXES = """() => {
  const boxes = (els) => els.map((e) => { const r = e.getBoundingClientRect();
    return [e.textContent, r.left, r.top, r.right, r.bottom]; });
  const titles = Array.from(document.querySelectorAll("text.annotation-text"))
    .filter((t) => /^[abcd]\\) PDF/.test(t.textContent));
  const svg = titles.length ? titles[0].closest(".js-plotly-plot") : null;
  const axes = svg ? Array.from(svg.querySelectorAll("text.xtitle, text.x2title, text.x3title, "
    + "text.x4title")) : [];
  return boxes(titles).concat(boxes(axes));
}"""


@pytest.fixture(scope="module")
def url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with simulated_dashboard(Path(tmp_path_factory.mktemp("reports")), seed=3) as dash:
        yield f"http://127.0.0.1:{dash.server.get_port()}"


@pytest.mark.parametrize("size", [(1366, 768), (1920, 1080)])
def test_the_four_pdfs_are_on_screen_without_scrolling(url: str, size: tuple[int, int]) -> None:
    from playwright.sync_api import sync_playwright

    width, height = size
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            page.wait_for_function(f"({BOXES})().length === 8", timeout=90_000)
            # The figure settles at the window's height: the same boxes 0.5 s apart.
            boxes, deadline = page.evaluate(BOXES), time.monotonic() + 60.0
            while time.monotonic() < deadline:
                page.wait_for_timeout(500)
                again = page.evaluate(BOXES)
                if again == boxes:
                    break
                boxes = again
        finally:
            browser.close()
    texts = [b[0] for b in boxes]
    assert sum(t.startswith(("a)", "b)", "c)", "d)")) for t in texts) == 4, texts
    for text, left, top, right, bottom in boxes:
        assert 0 <= left and right <= width and 0 <= top and bottom <= height, (
            f"{text!r} at ({left:.0f}, {top:.0f})-({right:.0f}, {bottom:.0f}) is outside "
            f"the {width} x {height} window"
        )
