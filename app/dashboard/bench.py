"""Server-side timing of the dashboard's update path (``augur bench --dashboard``).

Measures, on a real viser server with one raw websocket client as its browser, the time
from a slider change (the value set from Python runs the same ``on_update`` callbacks a
browser event does) until the worker has computed the new state and assigned the handles
that follow every result: scene nodes, statistics, summary. Reported as the median over
repeats, for the first-order method and for Monte Carlo at the dashboard's default sample
count. The figures follow once the results rest (``app.dashboard.debounce``, 0.3 s after
a lone result): their own cost, building and assigning them, is timed apart.
"""

from __future__ import annotations

import contextlib
import io
import statistics
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import viser

from app.dashboard.compute import DASHBOARD_SAMPLES
from app.dashboard.controls import DEFAULT_SETTINGS
from app.dashboard.lab import quiet_left_browsers
from app.dashboard.rawclient import RawClient


@contextlib.contextmanager
def quiet_viser() -> Iterator[None]:
    """Keep the servers that a bench starts and stops out of its printed table.

    viser prints a banner with its address when a server starts and a line when it stops,
    whatever its ``verbose`` says, and warns of each message queued to a client that has
    left (the benches' raw clients leave with messages on their way: the STOP bench's
    flood of report clicks): on the standard output (captured here and dropped) and as
    warnings (ignored here), between the bench's own rows. Errors are raised as before.
    """
    with (
        contextlib.redirect_stdout(io.StringIO()),
        warnings.catch_warnings(),
    ):
        quiet_left_browsers()  # inside catch_warnings: the filter ends with the block
        yield


def time_slider_updates(dashboard: object, repeats: int) -> list[float]:
    """Return ``repeats`` times (s) from moving slider q1 to every handle updated.

    Args:
        dashboard: An ``app.dashboard.app.Dashboard`` that has shown its first result.
        repeats: Number of slider moves (alternating between two nearby angles).
    """
    from app.dashboard.app import Dashboard
    from app.dashboard.handles import set_value

    assert isinstance(dashboard, Dashboard)
    slider = dashboard.controls.joints[0]
    base = float(slider.value)
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        set_value(slider, base + (0.5 if i % 2 == 0 else 0.0))
        if not dashboard.worker.wait_idle(60.0):  # computed and drawn, figures aside
            raise TimeoutError("the dashboard did not finish an update within 60 s")
        times.append(time.perf_counter() - start)
        if not dashboard.wait_idle(60.0):  # and the figures, before the next move
            raise TimeoutError("the dashboard did not draw its figures within 60 s")
    if dashboard.last_error:
        raise RuntimeError(f"the dashboard reported an error: {dashboard.last_error}")
    return times


def _figure_time(dashboard: object, repeats: int = 9) -> float:
    """Return the median seconds of drawing the held-back figures of the result shown.

    The browser's PDF figure and the budget figure: built and assigned (sent).
    """
    from app.dashboard.app import Dashboard

    assert isinstance(dashboard, Dashboard)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        dashboard._draw_held_figures()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_dashboard(repeats: int = 15) -> list[tuple[str, float]]:
    """Return (name, median seconds): a slider change to the numbers and scene, the figures.

    One line for the first-order method and one for Monte Carlo with
    ``DASHBOARD_SAMPLES`` trials (the first updates of each, JIT warm-up and first
    figure, are not counted), and one for the figures' own drawing.
    """
    from app.dashboard.app import Dashboard
    from hardware.sim import SimulatedBackend

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    backend = SimulatedBackend(seed=0)
    rows: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory() as reports:
        dashboard = Dashboard(server, backend, Path(reports), png_figures=False)
        # One browser (a raw websocket client): its own statistics, ellipsoid and PDF
        # figure are drawn with every result, as for a browser on the page.
        browser = RawClient(server.get_port())
        try:
            deadline = time.monotonic() + 30.0
            while not dashboard.displays and time.monotonic() < deadline:
                time.sleep(0.05)
            if not dashboard.displays:
                raise TimeoutError("the raw client did not get its display within 30 s")
            for label, settings in (
                ("linear", DEFAULT_SETTINGS.replace(method="linear")),
                (
                    f"mc {DASHBOARD_SAMPLES:,} trials",
                    DEFAULT_SETTINGS.replace(method="mc", samples=DASHBOARD_SAMPLES),
                ),
            ):
                dashboard.apply_settings(settings)
                time_slider_updates(dashboard, 2)  # warm-up: JIT, first figure
                times = time_slider_updates(dashboard, repeats)
                rows.append((f"{label}: slider to numbers and scene", statistics.median(times)))
            rows.append(("figures once the results rest (build + assign)", _figure_time(dashboard)))
        finally:
            browser.close()
            dashboard.close()
            server.stop()
            backend.close()
    return rows
