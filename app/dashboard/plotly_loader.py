"""plotly.js in each browser once, and after its first statistics are on the page.

viser sends plotly.js (4.8 MB) as a page script the first time a ``GuiApi`` adds a
plot: once for the shared GUI (replayed to every browser that joins) and once more for
each browser's own GUI (its PDF figure), so a page ran it twice. The first run costs the
page's main thread about 1.5 s (plotly's own set-up, measured in headless Chromium
here), and it came in front of the first statistics: a page load to the first numbers
took 5-7 s, of which 2-2.7 s were plotly (measured with a page whose plotly was a
stub).

Here viser is told that its plotly.js is sent (``_setup_plotly_js``, its own flag) and
the page gets it this way instead:

- ``SHIM_JS``, on the shared GUI before its first plot and on each browser's GUI before
  its own: a stand-in ``window.Plotly`` that records each plot's latest
  ``Plotly.react`` call (and forgets a purged one), so a plot that mounts before
  plotly.js has run draws nothing yet and raises nothing.
- ``factory_js()``, once, on the shared GUI (so every browser gets it once): plotly.js
  wrapped in a function that is not called yet. Defining it costs the page about 0.2 s
  (parsing), not 1.5 s.
- ``LOAD_JS``, to each browser after its first statistics were sent: run the function
  in a task of its own (after the statistics' page update), dispatch ``READY_EVENT``,
  then redraw each recorded plot with the real plotly. The factory also runs by itself
  5 s after it arrived, so a page whose statistics never come (a failed first analysis)
  still gets its figures.

The three arrive in any order (the shared and the per-browser messages are sent by two
tasks of viser's), and each part waits for the others; a page that reconnects and gets
them again keeps the plotly.js it has.
"""

from __future__ import annotations

from pathlib import Path

import viser

from app.dashboard import page_js

FALLBACK_MS = 5000
"""Run plotly.js this long after it arrived, if no statistics have asked for it."""
IDLE_MS = 1000
"""Once asked, run plotly.js when the page is idle, and at the latest this much later."""
READY_EVENT = "augur-plotly-ready"
"""Dispatched on ``window`` as soon as plotly.js has run, before any plot is drawn."""

_STATE_JS = """
const A = window.__augurPlotly || (window.__augurPlotly = {
  pending: new Map(), factory: null, done: false, timer: null,
});
if (!window.Plotly) {
  window.Plotly = {
    __augurShim: true,
    react(gd, ...args) { A.pending.set(gd, args); return Promise.resolve(gd); },
    newPlot(gd, ...args) { A.pending.set(gd, args); return Promise.resolve(gd); },
    purge(gd) { A.pending.delete(gd); return gd; },
  };
}
A.run = A.run || (() => {
  if (A.done || A.factory === null) return;
  A.done = true;
  clearTimeout(A.timer);
  const factory = A.factory;
  A.factory = null;
  try {
    factory();
  } catch (error) {
    console.error("augur: plotly.js failed to start", error);
    return;
  }
  // Its guards (client_fixes) wrap it now, before the recorded plots are drawn.
  window.dispatchEvent(new Event("READY_EVENT"));
  // One plot a task: the page paints (and answers input) between them.
  const next = () => {
    const first = A.pending.entries().next();
    if (first.done) return;
    const [gd, args] = first.value;
    A.pending.delete(gd);
    if (gd.isConnected) window.Plotly.react(gd, ...args);
    setTimeout(next, 0);
  };
  next();
});
A.later = A.later || ((ms) => {
  if (A.done) return;
  clearTimeout(A.timer);
  A.timer = setTimeout(A.run, ms);
});
A.afterPaint = A.afterPaint || (() => {
  // After the next frame (the statistics painted), when the page is idle, within 1 s.
  requestAnimationFrame(() => {
    if (window.requestIdleCallback) requestIdleCallback(A.run, { timeout: IDLE_MS });
    else setTimeout(A.run, 50);
  });
});
""".replace("IDLE_MS", str(IDLE_MS)).replace("READY_EVENT", READY_EVENT)

SHIM_JS = "(() => {" + _STATE_JS + "})();"
"""Make a stand-in ``window.Plotly`` (unless the page has plotly.js already)."""

LOAD_JS = "(() => {" + _STATE_JS + "A.wanted = true; if (A.factory) A.afterPaint();\n})();"
"""Ask for plotly.js to run now (in a task of its own): this page's statistics are sent."""


def factory_js(fallback_ms: int = FALLBACK_MS, source: str | None = None) -> str:
    """Return the page script that defines (not runs) plotly's own plotly.min.js.

    Args:
        fallback_ms: Run it this long after it arrived if ``LOAD_JS`` has not come.
        source: Another script to define instead (one that sets ``window.Plotly``).
    """
    if source is None:
        import plotly

        package = Path(plotly.__file__).parent / "package_data"
        source = (package / "plotly.min.js").read_text(encoding="utf-8")
    return (
        "(() => {"
        + _STATE_JS
        + "if (A.done) return;\nA.factory = function () {\n"
        + source
        + "\n};\nif (A.wanted) A.afterPaint(); else A.later("
        + str(int(fallback_ms))
        + ");\n})();"
    )


def install(server: viser.ViserServer) -> None:
    """Send the stand-in and the deferred plotly.js to every browser; before any plot."""
    gui = server.gui
    if gui._setup_plotly_js:
        raise RuntimeError("plotly_loader.install must come before the first shared plot")
    gui._setup_plotly_js = True  # viser: do not send plotly.js yourself
    page_js.run(gui, SHIM_JS)
    page_js.run(gui, factory_js())


def prepare(client: viser.ClientHandle) -> None:
    """Give ``client`` the stand-in before its own plots, and keep viser's copy away."""
    client.gui._setup_plotly_js = True
    page_js.run(client.gui, SHIM_JS)


def load(client: viser.ClientHandle) -> None:
    """Have ``client``'s page run plotly.js now (its first statistics are sent)."""
    page_js.run(client.gui, LOAD_JS)
