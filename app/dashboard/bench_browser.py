"""Browser-side timing of the dashboard in headless Chromium (``augur bench --dashboard``).

What a user at a browser waits for, measured on a real viser server with the simulated
backend: page load to the first statistics, a typed joint value to the new numbers on
the page, and how long the page's main thread is blocked while a slider is dragged
(Long Tasks API, plus Chrome's performance trace through CDP naming what blocked).
Needs Debian's ``chromium`` and the ``playwright`` package; without them the figures
are skipped with the reason.
"""

from __future__ import annotations

import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from app.formats.units import M_TO_MM

CHROMIUM = "/usr/bin/chromium"
# The flags that make software WebGL (SwiftShader) work headless, without a GPU.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
# Long tasks of the page's main thread, recorded from the first script on.
_LONG_TASKS_JS = """
window.__augurLongTasks = [];
new PerformanceObserver((list) => {
  for (const e of list.getEntries()) window.__augurLongTasks.push([e.startTime, e.duration]);
}).observe({type: "longtask", buffered: true});
"""


def chromium_missing_reason() -> str | None:
    """Return why headless Chromium cannot run here, or None when it can."""
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        return f"no Chromium at {CHROMIUM} (apt-get install -y chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright Python package is not installed"
    return None


def joint_box(page: Any, label: str = "q1 (°)") -> Any:
    """Return the number box of the joint control labelled ``label``."""
    row = page.locator("div.mantine-Flex-root", has=page.get_by_text(label, exact=True))
    return row.locator("input.mantine-NumberInput-input").first


def mean_text(dashboard: Any) -> str:
    """Return the x mean as the statistics table prints it (``tables.stats_markdown``)."""
    return f"Mean (mm): x {dashboard.shown.computed.result.mean_m[0] * M_TO_MM:.4f}"


def wait_for_quiet_page(page: Any, quiet_s: float = 0.5, timeout_s: float = 30.0) -> None:
    """Wait until the page's main thread has had no long task for ``quiet_s``.

    Needs ``_LONG_TASKS_JS`` installed before the page loaded.
    """
    script = f"""(() => {{
      const ends = (window.__augurLongTasks || []).map(([t, d]) => t + d);
      return performance.now() - Math.max(0, ...ends) > {quiet_s * 1e3};
    }})()"""
    page.wait_for_function(script, timeout=timeout_s * 1000, polling=100)


def typed_change_seconds(page: Any, dashboard: Any, value: float, timeout_s: float = 60.0) -> float:
    """Type ``value`` into q1 and return seconds until the new mean is on the page.

    Timed from a settled page: the previous change's figures drawn (they follow once
    the results rest) and no long task on the page's main thread for half a second, as
    when a person types a value after looking at the last one.
    """
    dashboard.wait_idle(timeout_s)
    wait_for_quiet_page(page)
    start = time.perf_counter()
    box = joint_box(page)
    box.fill(f"{value:g}")
    box.press("Enter")
    deadline = start + timeout_s
    while time.perf_counter() < deadline:
        shown = dashboard.shown
        if shown is not None and shown.computed.settings.joints_deg[0] == value:
            break
        time.sleep(0.005)
    page.get_by_text(mean_text(dashboard)).first.wait_for(timeout=timeout_s * 1000)
    return time.perf_counter() - start


def long_tasks_during(page: Any, action: Any) -> list[float]:
    """Run ``action()`` and return the durations (s) of the page's long tasks meanwhile."""
    since = float(page.evaluate("performance.now()"))
    action()
    tasks = page.evaluate("window.__augurLongTasks")
    return [d / 1e3 for t, d in tasks if t + d >= since]


def drag_slider(page: Any, label: str = "q2 (°)", steps: int = 20) -> None:
    """Drag the thumb of slider ``label`` across a third of its track in ``steps`` moves."""
    row = page.locator("div.mantine-Flex-root", has=page.get_by_text(label, exact=True))
    thumb = row.locator(".mantine-Slider-thumb").first
    box = thumb.bounding_box()
    track = row.locator(".mantine-Slider-root").first.bounding_box()
    if box is None or track is None:
        raise RuntimeError(f"slider {label} is not laid out")
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for i in range(1, steps + 1):
        page.mouse.move(x + track["width"] / 3 * i / steps, y)
    page.mouse.up()


def blocking_events(trace: bytes, top: int = 4) -> list[tuple[str, float]]:
    """Return the trace event names with the most main-thread time (s), largest first.

    Counts complete events ("X") of the renderer's main thread ("CrRendererMain") at the
    top of their stack only (nested events are inside their parent's time).
    """
    events = json.loads(trace).get("traceEvents", [])
    main = {
        (e["pid"], e["tid"])
        for e in events
        if e.get("name") == "thread_name" and e.get("args", {}).get("name") == "CrRendererMain"
    }
    spans = sorted(
        (e["ts"], e["ts"] + e.get("dur", 0), e["name"])
        for e in events
        if e.get("ph") == "X" and (e.get("pid"), e.get("tid")) in main and e.get("dur", 0) > 0
    )
    totals: dict[str, float] = {}
    end = -1.0
    for start, stop, name in spans:
        if start >= end:  # a top-level span: not inside the previous one
            totals[name] = totals.get(name, 0.0) + (stop - start) / 1e6
            end = stop
    return sorted(totals.items(), key=lambda item: -item[1])[:top]


def bench_browser(repeats: int = 7) -> tuple[list[tuple[str, float]], list[str]]:
    """Return (name, seconds) figures of the dashboard in headless Chromium, and notes.

    Raises:
        RuntimeError: naming why Chromium cannot run (``chromium_missing_reason``).
    """
    reason = chromium_missing_reason()
    if reason is not None:
        raise RuntimeError(reason)
    from playwright.sync_api import sync_playwright

    from app.dashboard.access import Access
    from app.dashboard.lab import open_dashboard
    from hardware.sim import SimulatedBackend

    backend = SimulatedBackend(seed=0)
    try:
        with tempfile.TemporaryDirectory() as reports:
            # As ``augur serve`` serves it (the page with its head script), on loopback.
            server, dashboard = open_dashboard(
                "127.0.0.1", 0, Access(token=None), backend, Path(reports), png_figures=False
            )
            try:
                if not dashboard.wait_idle(60.0):
                    raise TimeoutError("the dashboard did not show its first result within 60 s")
                with sync_playwright() as p:
                    browser = p.chromium.launch(
                        executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
                    )
                    try:
                        return _measure(browser, server, dashboard, repeats)
                    finally:
                        browser.close()
            finally:
                dashboard.close()
                server.stop()
    finally:
        backend.close()


def _wait_for_light_rendering(console: list[str], timeout_s: float = 60.0) -> bool:
    """Return whether the page kept light rendering (a software renderer), once it said.

    The page's detection script (``scene.offer_light_rendering``) logs what it found.
    """
    from app.dashboard.scene import LIGHT_KEPT, renderer_line

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        said = renderer_line(console)
        if said is not None:
            return LIGHT_KEPT in said
        time.sleep(0.05)
    return False


def _measure(
    browser: Any, server: Any, dashboard: Any, repeats: int
) -> tuple[list[tuple[str, float]], list[str]]:
    page = browser.new_page(viewport={"width": 1920, "height": 1080})
    page.add_init_script(_LONG_TASKS_JS)
    console: list[str] = []
    page.on("console", lambda message: console.append(message.text))
    start = time.perf_counter()
    page.goto(f"http://127.0.0.1:{server.get_port()}")
    page.get_by_text(mean_text(dashboard)).first.wait_for(timeout=120_000)
    rows = [("page load to the first statistics", time.perf_counter() - start)]
    renderer = page.evaluate(
        "(() => { const gl = document.createElement('canvas').getContext('webgl2');"
        " const i = gl && gl.getExtension('WEBGL_debug_renderer_info');"
        " return i ? gl.getParameter(i.UNMASKED_RENDERER_WEBGL) : 'unknown'; })()"
    )
    light = _wait_for_light_rendering(console)
    base = float(dashboard.shown.computed.settings.joints_deg[0])
    typed = [
        typed_change_seconds(page, dashboard, base + (1.0 if i % 2 == 0 else 0.0))
        for i in range(repeats)
    ]
    rows.append((f"typed q1 to new numbers (median of {repeats})", statistics.median(typed)))
    browser.start_tracing(page=page, categories=["devtools.timeline"])

    def drag() -> None:
        drag_slider(page)
        dashboard.wait_idle(60.0)

    blocks = long_tasks_during(page, drag)
    trace = browser.stop_tracing()
    rows.append(("slider drag: longest main-thread block", max(blocks, default=0.0)))
    names = ", ".join(f"{name} {seconds * 1e3:.0f} ms" for name, seconds in blocking_events(trace))
    notes = [
        f"WebGL renderer: {renderer}; light 3-D rendering {'on' if light else 'off'}",
        f"main thread during the drag: {names}",
    ]
    page.close()
    return rows, notes
