"""Display settings are each browser's own (issue 11, item 8): magnification, PDF panel (a)
input and statistics unit. Two browsers with different settings see different drawings,
one changing its settings leaves the other's alone, and a new browser starts at the
defaults, not at the previous user's choice."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from app.dashboard.app import Dashboard
from app.dashboard.display import (
    DEFAULT_MAGNIFICATION,
    BrowserDisplay,
    pdf_aspect,
    window_height_px,
)
from app.dashboard.figures import PANEL_FIGURE_WIDTH_PX
from app.dashboard.geometry import ellipsoid_pose
from app.dashboard.guard import MessageGuard
from app.dashboard.rawclient import RawClient
from hardware.sim import SimulatedBackend
from kinematics.results import UncertaintyResult
from tests.app.conftest import LINEAR, drawn, plain_dashboard
from tests.hardware.emulator_process import wait_for


@pytest.fixture
def dash(tmp_path: Path) -> Iterator[Dashboard]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    MessageGuard(server)  # browsers' messages go through the gate, as in augur serve
    backend = SimulatedBackend(seed=4)
    dashboard = plain_dashboard(server, backend, tmp_path)
    try:
        assert dashboard.wait_idle(60.0)
        yield dashboard
    finally:
        dashboard.close()
        server.stop()
        backend.close()


def _display_of(dash: Dashboard, known: set[int]) -> BrowserDisplay:
    wait_for(lambda: set(dash.displays) - known, 10.0, "the browser's display settings")
    (client_id,) = set(dash.displays) - known
    known.add(client_id)
    return dash.displays[client_id]


def _panel_a_title(display: BrowserDisplay) -> str:
    texts = [a.text for a in display.pdf_plot.figure.layout.annotations]
    return next(t for t in texts if t.startswith("a) PDF"))


def test_two_browsers_see_their_own_display_settings(dash: Dashboard) -> None:
    known: set[int] = set()
    assert dash.shown is not None
    result = dash.shown.computed.result
    port = dash.server.get_port()
    with RawClient(port) as raw_a:
        a = _display_of(dash, known)
        wait_for(lambda: drawn(a), 10.0, "browser A's first drawing")
        with RawClient(port) as raw_b:
            b = _display_of(dash, known)
            _two_browsers(dash, result, raw_a, a, raw_b, b, known)


def _two_browsers(
    dash: Dashboard,
    result: UncertaintyResult,
    raw_a: RawClient,
    a: BrowserDisplay,
    raw_b: RawClient,
    b: BrowserDisplay,
    known: set[int],
) -> None:
    """Browser A changes its settings; B keeps its own; a new browser C gets the defaults."""
    wait_for(lambda: drawn(b), 10.0, "the first drawing")
    default_scale = np.asarray(b.ellipsoid.scale, dtype=float)

    raw_a.update(a.magnification, value=10.0)  # as the browser sends it, through the gate
    raw_a.update(a.pdf_input, value="sx")
    raw_a.update(a.stats_unit, value="mm")
    wait_for(lambda: "std (mm)" in a.stats.content, 10.0, "browser A's unit")
    wait_for(lambda: a.factor == 10.0 and "sx" in _panel_a_title(a), 10.0, "A's redraw")

    np.testing.assert_allclose(a.ellipsoid.scale, ellipsoid_pose(result, 10.0).scale, rtol=1e-12)
    assert "×10" in a.factor_label.text and "×10" in a.note.content
    # Browser B is untouched: its magnification, PDF input, unit and drawing.
    assert b.magnification.value == DEFAULT_MAGNIFICATION and b.factor == DEFAULT_MAGNIFICATION
    np.testing.assert_allclose(b.ellipsoid.scale, default_scale, rtol=1e-12)
    np.testing.assert_allclose(
        default_scale, ellipsoid_pose(result, DEFAULT_MAGNIFICATION).scale, rtol=1e-12
    )
    assert "q1" in _panel_a_title(b) and "std (µm)" in b.stats.content
    assert "×30" in b.factor_label.text

    raw_b.update(b.magnification, value=50.0)
    wait_for(lambda: b.factor == 50.0, 10.0, "browser B's magnification")
    assert a.factor == 10.0 and a.magnification.value == 10.0  # B's change left A alone

    # A report asked for by browser A uses A's panel (a) input.
    figures = dash.figures(dash.shown.computed, for_report=True, pdf_input=a.pdf_index)
    titles = [t.text for t in figures["pdfs"].layout.annotations]
    assert any(t.startswith("a) PDF of input sx") for t in titles)

    # A browser opened now starts at the defaults, not at A's or B's settings.
    with RawClient(dash.server.get_port()):
        c = _display_of(dash, known)
        wait_for(lambda: drawn(c), 10.0, "the new browser's drawing")
        assert c.magnification.value == DEFAULT_MAGNIFICATION and c.factor == 30.0
        assert c.pdf_input.value == "q1" and c.stats_unit.value == "µm"
        assert "q1" in _panel_a_title(c) and "std (µm)" in c.stats.content


def test_window_height_is_the_reported_one_where_usable() -> None:
    assert window_height_px(768.0, 1536) == 768  # a screen at 200 %: CSS px, not canvas px
    assert window_height_px(0.0, 1080) == 1080  # not reported yet: the canvas's height
    for unusable in (math.nan, math.inf, -5.0, 150.0, 20_000.0):
        assert window_height_px(unusable, 900) == 900, unusable


def test_the_pdf_figure_fits_the_window_height_the_browser_reports(dash: Dashboard) -> None:
    """On a screen at 200 % the canvas has twice the window's pixels: the page's own
    report of its height (CSS px), not the canvas's, sizes the figure."""
    known: set[int] = set()
    with RawClient(dash.server.get_port()) as raw:  # its canvas: 768 px high
        display = _display_of(dash, known)
        wait_for(lambda: drawn(display), 10.0, "the first drawing")
        from_canvas = pdf_aspect(768)
        assert float(display.pdf_plot.aspect) == pytest.approx(from_canvas)

        def drawn_at(aspect: float) -> bool:
            figure = display.pdf_plot.figure
            return (
                abs(float(display.pdf_plot.aspect) - aspect) < 1e-9
                and figure.layout.height == round(PANEL_FIGURE_WIDTH_PX * aspect)
                and dash.wait_idle(0.0)
            )

        # What reaches the box's callbacks, which run on viser's thread pool, each reading
        # the box's value when it runs: the 1080's is awaited before anything else is
        # sent (it ran after the 0 had arrived once, in a loaded run, and read 0).
        reached: list[float] = []
        display.window_height.on_update(lambda e: reached.append(e.target.value))
        raw.update(display.window_height, value=1080.0)  # as the page's script sends it
        taller = pdf_aspect(1080)
        assert taller > from_canvas + 0.1
        wait_for(lambda: drawn_at(taller), 10.0, "the figure refitted to 1080 px")
        wait_for(lambda: reached == [1080.0], 10.0, "the 1080 to reach the box")
        # Refused by the gate (outside the box's bounds, not a number), then 0: only the
        # 0 reaches the box.
        raw.update(display.window_height, value=1e9)
        raw.update(display.window_height, value=math.nan)
        raw.update(display.window_height, value=0.0)  # the box emptied: the canvas again
        wait_for(lambda: drawn_at(from_canvas), 10.0, "the figure back at the canvas's height")
        wait_for(lambda: len(reached) >= 2, 10.0, "the 0 to reach the box")
        assert reached == [1080.0, 0.0]


def test_browsers_that_connect_together_each_get_their_own_controls(dash: Dashboard) -> None:
    """Every tab of a restarted server reconnects at once: none is left without controls."""
    known = set(dash.displays)
    port = dash.server.get_port()
    clients: list[RawClient] = []
    threads = [threading.Thread(target=lambda: clients.append(RawClient(port))) for _ in range(6)]
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        wait_for(lambda: len(set(dash.displays) - known) == 6, 20.0, "six browsers' displays")
        new = [dash.displays[c] for c in set(dash.displays) - known]
        wait_for(lambda: all(drawn(d) for d in new), 20.0, "every browser's first drawing")
    finally:
        for client in clients:
            client.close()


def test_a_browser_that_leaves_while_it_is_drawn_is_no_error(
    dash: Dashboard, capfd: pytest.CaptureFixture[str]
) -> None:
    """Browsers closed while their first drawing, a redraw or a refit is under way: viser
    refuses assignments to a leaving browser's controls, which must not end in errors
    (viser prints each callback's exception as "Task failed with exception")."""
    port = dash.server.get_port()
    # 20 browsers, each closed at one of 15 moments: on the old code about one in six
    # ended in an error and most left their display behind.
    for i in range(20):
        raw = RawClient(port)
        time.sleep(0.01 * (i % 5))
        dash.apply_settings(LINEAR.replace(joints_deg=(float(i), -60.0, 90.0, -120.0, -90.0, 0.0)))
        raw.send_camera(image_height=500 + i)  # a resized window: the figure refits
        time.sleep(0.01 * (i % 3))
        raw.close()
    assert dash.wait_idle(60.0)
    # Nothing is kept of a browser that has left (its display, view and light box).
    wait_for(lambda: not dash.displays, 10.0, "every browser gone")
    assert not dash.views and not dash.light_boxes
    errors = capfd.readouterr().err
    assert "Task failed with exception" not in errors, errors
