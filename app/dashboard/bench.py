"""Server-side timing of the dashboard's update path (``augur bench --dashboard``).

Measures, on a real viser server without a browser, the time from a slider change (the
value set from Python runs the same ``on_update`` callbacks a browser event does) until
the worker has computed the new state and assigned every handle: scene nodes, statistics,
both figures. Reported as the median over repeats, for the first-order method and for
Monte Carlo at the dashboard's default sample count.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import viser

from app.dashboard.compute import DASHBOARD_SAMPLES
from app.dashboard.controls import DEFAULT_SETTINGS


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
        if not dashboard.wait_idle(60.0):
            raise TimeoutError("the dashboard did not finish an update within 60 s")
        times.append(time.perf_counter() - start)
    if dashboard.last_error:
        raise RuntimeError(f"the dashboard reported an error: {dashboard.last_error}")
    return times


def bench_dashboard(repeats: int = 15) -> list[tuple[str, float]]:
    """Return (name, median seconds) of a slider change to all handles updated.

    One line for the first-order method and one for Monte Carlo with
    ``DASHBOARD_SAMPLES`` trials; the first update of each (JIT warm-up) is not counted.
    """
    from app.dashboard.app import Dashboard
    from hardware.sim import SimulatedBackend

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    backend = SimulatedBackend(seed=0)
    rows: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory() as reports:
        dashboard = Dashboard(server, backend, Path(reports), png_figures=False)
        try:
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
                rows.append((f"{label}: slider to handles (median)", statistics.median(times)))
        finally:
            dashboard.close()
            server.stop()
            backend.close()
    return rows
