"""A dashboard on a real viser server (127.0.0.1, port 0) with the simulated backend."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import viser

from app.dashboard.access import Access
from app.dashboard.app import Dashboard
from app.dashboard.controls import DEFAULT_SETTINGS
from app.dashboard.display import BrowserDisplay
from app.dashboard.lab import open_dashboard
from app.formats.request import AnalysisSettings
from hardware.base import Backend
from hardware.sim import SimulatedBackend

# Linear: deterministic and fast, so tests can compare numbers exactly.
LINEAR = DEFAULT_SETTINGS.replace(method="linear")
ONE_AT_A_TIME = 0.0
"""``Dashboard(stream_gap_s=...)`` for tests that make a change and wait for its result
before the next: each result's figures are drawn ``FIGURE_DELAY_S`` after it. At a test's
pace (a result every few tenths of a second) the dashboard took them for a stream, whose
figures wait twice the gap, up to 1.5 s, after every change: 30 s instead of 17 s for the
dashboard's non-browser tests. The stream rule is tested in ``test_debounce.py``; pages
in a browser (``served``) get it as users do."""


def plain_dashboard(
    server: viser.ViserServer, backend: Backend, reports: Path, **options: Any
) -> Dashboard:
    """A ``Dashboard`` as the tests without a browser build it: ``LINEAR``, no PNG figures,
    every result alone (``ONE_AT_A_TIME``); ``options`` go to ``Dashboard`` as well."""
    settings: dict[str, Any] = {
        "initial": LINEAR,
        "png_figures": False,
        "stream_gap_s": ONE_AT_A_TIME,
        "figure_delay_s": 0.0,
    }
    return Dashboard(server, backend, reports, **{**settings, **options})


@contextmanager
def simulated_dashboard(reports: Path, seed: int, served: bool = False) -> Iterator[Dashboard]:
    """A dashboard on 127.0.0.1 (port 0) with the simulated backend, first result shown.

    Args:
        served: As ``augur serve`` serves it (``open_dashboard``: the access rule, the
            message gate and the page's head script), for a browser; else a plain server.
    """
    backend = SimulatedBackend(seed=seed)
    if served:
        server, dash = open_dashboard(
            "127.0.0.1", 0, Access(token=None), backend, reports, initial=LINEAR, png_figures=False
        )
    else:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        dash = plain_dashboard(server, backend, reports)
    try:
        assert dash.wait_idle(60.0)
        yield dash
    finally:
        dash.close()
        server.stop()
        backend.close()


@pytest.fixture(scope="session")
def dashboard(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dashboard]:
    with simulated_dashboard(tmp_path_factory.mktemp("reports"), seed=1) as dash:
        yield dash


def drawn(display: BrowserDisplay) -> bool:
    """Whether ``display``'s drawing is complete: statistics, then its PDF figure, come last.

    ``Dashboard`` lists a new browser's display before its first drawing ends, and the
    statistics text is set before the figure: waiting for the text alone races the figure.
    """
    return "std" in display.stats.content and bool(display.pdf_plot.figure.layout.annotations)


def settle(dash: Dashboard, settings: AnalysisSettings) -> None:
    """Put ``settings`` on the dashboard and wait until it is shown."""
    dash.apply_settings(settings)
    assert dash.wait_idle(60.0)
    assert dash.shown is not None and dash.shown.computed.settings == settings


@pytest.fixture
def display(dashboard: Dashboard) -> Iterator[BrowserDisplay]:
    """One browser (a raw websocket client) on the session dashboard: its display settings."""
    from app.dashboard.rawclient import RawClient
    from tests.hardware.emulator_process import wait_for

    before = set(dashboard.displays)
    with RawClient(dashboard.server.get_port()):
        wait_for(lambda: set(dashboard.displays) - before, 10.0, "the browser's display")
        (client_id,) = set(dashboard.displays) - before
        one = dashboard.displays[client_id]
        wait_for(lambda: drawn(one), 10.0, "the browser's first drawing")
        yield one


BLANK_PAGES = pytest.mark.xdist_group("blank_pages")
"""The mark of the tests that take the ``browser`` fixture: on one xdist worker, in a row,
so that they share one Chromium (a launch is about 1.9 CPU-s of the browser and
playwright's driver; with the tests spread, each worker that ran one launched its own,
per module)."""

_BROWSER: dict[str, Any] = {}
"""The open ``browser`` and the context that closes it, while tests that take it follow
each other (``pytest_runtest_teardown``)."""


@pytest.fixture
def browser() -> Any:
    """Headless Chromium for blank pages, shared by the tests that take it while they come
    one after another (``BLANK_PAGES``), closed after the last; skipped, saying why, where
    missing.

    Not kept to the worker's end: ``tests.app.browser.chromium`` explains why."""
    from tests.app.browser import chromium, chromium_missing_reason

    reason = chromium_missing_reason()
    if reason is not None:
        pytest.skip(f"browser test skipped: {reason}")
    if not _BROWSER:
        opened = chromium()
        _BROWSER["browser"] = opened.__enter__()
        _BROWSER["context"] = opened
    return _BROWSER["browser"]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    """After a test, close the shared ``browser`` unless the next test takes it too."""
    yield
    if _BROWSER and (nextitem is None or "browser" not in getattr(nextitem, "fixturenames", ())):
        _BROWSER.pop("browser")
        _BROWSER.pop("context").__exit__(None, None, None)
