"""Headless Chromium: keys on a focused control leave the camera alone, a clean console
(issue 11, items 3 and 9). Skipped, with the reason, where Chromium or playwright is missing."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import viser

from app.dashboard.app import Dashboard
from hardware.sim import SimulatedBackend
from tests.app.browser import CANVAS, chromium, chromium_missing_reason, page_url
from tests.app.conftest import LINEAR

REASON = chromium_missing_reason()
pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(REASON is not None, reason=f"browser test skipped: {REASON}"),
]
# The browser sends its camera while it moves (every eased frame) and nothing while it
# rests: this long without a camera message and the view has settled.
QUIET_S = 1.5


def _camera(server: viser.ViserServer) -> np.ndarray:
    (client,) = server.get_clients().values()
    return np.concatenate([client.camera.position, client.camera.look_at])


def _quiet_camera(server: viser.ViserServer, deadline: float) -> np.ndarray:
    """Return the camera once the browser has sent no change of it for ``QUIET_S``."""
    (client,) = server.get_clients().values()
    last = _camera(server)
    while time.monotonic() < deadline:
        time.sleep(0.1)
        now = _camera(server)
        quiet = time.time() - client.camera.update_timestamp
        if quiet > QUIET_S and np.abs(now - last).max() < 1e-5:
            return now
        if np.abs(now - last).max() >= 1e-5:
            last = now
    return last


def _settled_camera(server: viser.ViserServer, timeout_s: float = 60.0) -> np.ndarray:
    """Return the camera once two quiet spells ``QUIET_S`` apart find it in the same place.

    One quiet spell is not enough on a loaded machine: a page busy with slow software
    frames may send nothing for longer than ``QUIET_S`` while its camera still moves.
    """
    deadline = time.monotonic() + timeout_s
    settled = _quiet_camera(server, deadline)
    while time.monotonic() < deadline:
        time.sleep(QUIET_S)
        again = _quiet_camera(server, deadline)
        if np.abs(again - settled).max() < 1e-5:
            return again
        settled = again
    return settled


def test_arrow_keys_on_a_slider_change_it_and_not_the_camera(tmp_path: Path) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    backend = SimulatedBackend(seed=3)
    dash = Dashboard(server, backend, tmp_path, initial=LINEAR, png_figures=False)
    errors: list[str] = []
    try:
        assert dash.wait_idle(60.0)
        with chromium() as browser:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.set_default_timeout(120_000)  # software WebGL on a loaded machine is slow
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto(page_url(server.get_port()))
            # The key guard needs the page, not a finished frame: wait for the controls and
            # for the browser's camera to reach the server, then let it settle.
            page.wait_for_selector('[role="slider"]', timeout=180_000)
            deadline = time.monotonic() + 120.0
            while not server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.05)
            initial = _settled_camera(server)
            # Control: on the 3-D view the keys move the camera, and the browser reports it.
            page.locator(CANVAS).click(position={"x": 400, "y": 400})
            pressed = time.monotonic()
            page.keyboard.down("ArrowLeft")
            time.sleep(1.5)
            page.keyboard.up("ArrowLeft")
            deadline = time.monotonic() + 90.0
            while np.abs(_camera(server) - initial).max() < 1e-3 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert np.abs(_camera(server) - initial).max() > 1e-3, "keys on the view did nothing"
            reaction_s = time.monotonic() - pressed  # key down to the camera seen moving
            before = _settled_camera(server)
            q4 = dash.controls.joints[3].value
            page.locator('[role="slider"]').nth(3).focus()
            pressed = time.monotonic()
            for _ in range(3):
                page.keyboard.press("ArrowLeft")
                time.sleep(0.15)
            deadline = time.monotonic() + 60.0
            while dash.controls.joints[3].value == q4 and time.monotonic() < deadline:
                time.sleep(0.05)
            # As long again as the control needed to see a camera move, then settled.
            time.sleep(max(0.0, pressed + reaction_s - time.monotonic()))
            after = _settled_camera(server)
            assert dash.controls.joints[3].value == pytest.approx(q4 - 0.3, abs=1e-9)
            # Three presses used to orbit the view by degrees (centimetres at 1.6 m); allow
            # a residue of the eased stop of the control move above, far below that.
            np.testing.assert_allclose(after, before, atol=2e-3)
    finally:
        dash.close()
        server.stop()
        backend.close()
    # plotly's auto-margin redraw of a purged plot used to throw twice per page load.
    assert not [e for e in errors if "_redrawFromAutoMarginCount" in e], errors
