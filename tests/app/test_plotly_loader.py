"""plotly.js reaches each page once, and runs there after the page's first statistics
(``app.dashboard.plotly_loader``).

What the server sends is read off a raw websocket client; what the page scripts do, in
every order the two senders can deliver them, is run on blank pages in headless Chromium
(skipped with the reason where it is missing), with a small stand-in for plotly.js that
counts its runs and marks what it draws (plotly's own set-up takes 1.5 s of a page). The
dashboard's own page, with plotly.js itself, is checked in ``test_browser_e2e.py``: its
first statistics come before plotly.js runs, and its figures are drawn.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from app.dashboard.client_fixes import PLOTLY_PURGE_GUARD_JS
from app.dashboard.plotly_loader import LOAD_JS, SHIM_JS, factory_js
from app.dashboard.rawclient import RawClient
from tests.app.conftest import BLANK_PAGES, drawn, simulated_dashboard
from tests.hardware.emulator_process import wait_for

PLOTLY_MARK = "* plotly.js v"
"""In the licence header of plotly.min.js, once per copy."""


def _index(messages: list[dict[str, Any]], found: Callable[[dict[str, Any]], bool]) -> int:
    return next(i for i, m in enumerate(messages) if found(m))


def _scripts(messages: list[dict[str, Any]]) -> list[str]:
    return [m["source"] for m in messages if m["type"] == "RunJavascriptMessage"]


def test_a_page_gets_plotly_js_once_after_the_stand_in_and_asked_for_after_its_statistics(
    tmp_path: Path,
) -> None:
    with simulated_dashboard(tmp_path, seed=3) as dash:
        with RawClient(dash.server.get_port(), keep=True) as raw:
            wait_for(lambda: len(dash.displays) == 1, 10.0, "the browser's display")
            (display,) = dash.displays.values()
            wait_for(lambda: drawn(display), 20.0, "the browser's first drawing")
            wait_for(
                lambda: LOAD_JS in _scripts(list(raw.messages)),
                10.0,
                "the page asked to run plotly.js",
            )
            messages = list(raw.messages)
    # viser sent plotly.js once for the shared GUI and once more for the browser's own
    # PDF figure: two runs of a 4.8 MB script on each page.
    copies = [s for s in _scripts(messages) if PLOTLY_MARK in s]
    assert len(copies) == 1
    (copy,) = copies
    assert "A.factory = function () {" in copy  # defined there, run when asked
    # A stand-in comes before any plot, so a plot that mounts first raises nothing.
    shim = _index(messages, lambda m: m.get("source") == SHIM_JS)
    assert shim < _index(messages, lambda m: m["type"] == "GuiPlotlyMessage")
    # The page is asked to run plotly.js after its statistics were sent (both go to this
    # browser alone, in order), not before them.
    stats = _index(
        messages,
        lambda m: m["type"] == "GuiUpdateMessage" and "Mean (mm)" in str(m.get("updates", {})),
    )
    assert stats < _index(messages, lambda m: m.get("source") == LOAD_JS)


# Sets ``window.Plotly`` at the end, as plotly.min.js does; counts its own runs.
FAKE_PLOTLY = """
window.__runs = (window.__runs || 0) + 1;
window.Plotly = {
  react(gd, data) { gd.classList.add("js-plotly-plot"); gd.dataset.points = data[0].y.length;
    return Promise.resolve(gd); },
  purge(gd) { gd.textContent = ""; return gd; },
};
"""
REAL = "window.Plotly !== undefined && window.Plotly.__augurShim === undefined"
TWO_PLOTS = """() => {
  for (const id of ["a", "b"]) {
    const div = document.createElement("div");
    div.id = id;
    document.body.appendChild(div);
  }
  window.Plotly.react(document.getElementById("a"), [{ y: [1, 3, 2] }], {}, {});
  window.Plotly.react(document.getElementById("b"), [{ y: [2, 1, 3] }], {}, {});
  window.Plotly.purge(document.getElementById("b"));
}"""


@pytest.mark.browser
@BLANK_PAGES
@pytest.mark.slow
def test_plots_made_before_plotly_js_are_drawn_once_it_runs_and_a_rerun_keeps_it(
    browser: Any,
) -> None:
    page = browser.new_page()
    try:
        page.goto("about:blank")
        page.evaluate(SHIM_JS)
        page.evaluate(PLOTLY_PURGE_GUARD_JS)  # the dashboard's guard, waiting for plotly
        page.evaluate(TWO_PLOTS)  # mounted before plotly.js: recorded, nothing raised
        page.evaluate(LOAD_JS)  # asked for before it arrived (the other sender was late)
        # Deferred to a later task (after a frame, when idle): not run inside this one.
        factory = factory_js(source=FAKE_PLOTLY)
        assert page.evaluate(factory + "\nwindow.Plotly.__augurShim") is True
        page.wait_for_function(f"{REAL} && document.getElementById('a').dataset.points === '3'")
        # The guard wrapped plotly.js before the recorded plot was drawn through it.
        assert page.evaluate("window.Plotly.__augurPurgeGuard === true")
        assert page.evaluate("document.getElementById('a').__augurPending !== undefined")
        # The plot purged before plotly.js ran is not drawn.
        assert not page.evaluate(
            "document.getElementById('b').classList.contains('js-plotly-plot')"
        )
        # A page that reconnects gets all three again and keeps the plotly.js it runs.
        page.evaluate("window.__first = window.Plotly")
        for script in (SHIM_JS, factory, LOAD_JS):
            page.evaluate(script)
        page.wait_for_timeout(300)
        assert page.evaluate("window.Plotly === window.__first && window.__runs === 1")
    finally:
        page.close()


@pytest.mark.browser
@BLANK_PAGES
@pytest.mark.slow
def test_plotly_js_runs_by_itself_on_a_page_that_never_asks(browser: Any) -> None:
    page = browser.new_page()
    try:
        page.goto("about:blank")
        page.evaluate(SHIM_JS)
        # Not at once (in the same task as it arrived).
        factory = factory_js(fallback_ms=300, source=FAKE_PLOTLY)
        assert page.evaluate(factory + "\nwindow.Plotly.__augurShim") is True
        page.wait_for_function(REAL, timeout=20_000)
    finally:
        page.close()
