"""End to end in headless Chromium, on one page: a browser that joins late sees the
shared current state, the page draws the robot, keys on a focused control leave the camera
alone (issue 11, item 3), a typed joint value changes the statistics, the report button
writes the bundle with the browser's 3-D render, the Plan tab finds candidates and its Use
button moves the pose, the four PDF panels are on screen without scrolling at 1366 x 768
and at 1920 x 1080 (issue 11, item 7), and the console stays clean of plotly's redraw
error (issue 11, item 9).

A page load is most of a browser test's cost (about 13 CPU-seconds of Chromium to a
settled canvas here, software WebGL), so these checks share one dashboard, one Chromium
and one page (``ui``), opened once for the module, after another client has changed the
pose, and kept on one xdist worker. Each check is its own test and makes its expectations
relative to the state it finds: one that needs a change first asserts that the change is
not already there, so an earlier check cannot make it pass. pytest runs them in file
order; the Plan check goes back to the Pose tab when it ends, so the controls stay in
reach whichever order they run in, and the layout checks, which resize the window, come
last but for the console's. Skipped, with the reason, where Chromium or playwright is
missing (CI installs both).
"""

from __future__ import annotations

import io
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser

from app.dashboard.app import Dashboard
from app.dashboard.display import BrowserDisplay, pdf_aspect
from app.dashboard.page_head import MULTISAMPLING_LOG
from app.dashboard.scene import (
    LIGHT_KEPT,
    LIGHT_PIXEL_RATIO,
    LIGHT_RENDERING_LABEL,
    pixel_ratio_js,
    renderer_line,
)
from tests.app.browser import (
    CANVAS,
    LOW_DPR,
    chromium,
    chromium_missing_reason,
    page_url,
    wait_for_stable_canvas,
)
from tests.app.conftest import drawn, simulated_dashboard

REASON = chromium_missing_reason()
LIGHT_BOX_CHECKED = f"""(() => {{
  const label = Array.from(document.querySelectorAll("label"))
    .find((l) => l.textContent.trim() === "{LIGHT_RENDERING_LABEL}");
  const box = label && document.getElementById(label.htmlFor);
  return box ? box.checked : null;
}})()"""
pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.xdist_group("browser_page"),
    pytest.mark.skipif(REASON is not None, reason=f"browser test skipped: {REASON}"),
]
# Screenshots of the Plan tab for a person to look at (AUGUR_SHOTS=folder); nothing checks
# them. The page then draws its 3-D view at the browser's density, as a user's does.
SHOTS = os.environ.get("AUGUR_SHOTS")
# When the page first has the statistics in its text, and when plotly.js itself (not the
# stand-in of ``plotly_loader``) becomes ``window.Plotly``: each recorded by the change
# itself (a mutation observer, a property setter), not by polling.
ORDER_JS = """
(() => {
  const marks = window.__augurMarks = {};
  const mark = (name) => { if (!(name in marks)) marks[name] = performance.now(); };
  let plotly;
  Object.defineProperty(window, "Plotly", {
    configurable: true,
    get: () => plotly,
    set: (value) => { plotly = value; if (value && !value.__augurShim) mark("plotly"); },
  });
  const seen = new MutationObserver(() => {
    if (document.body && document.body.textContent.includes("Mean (mm)")) {
      mark("statistics");
      seen.disconnect();
    }
  });
  seen.observe(document, { childList: true, subtree: true, characterData: true });
})();
"""
# The browser sends its camera while it moves (every eased frame) and nothing while it
# rests: this long without a camera message and the view has settled.
QUIET_S = 1.5
# The pose another client sets before the page joins (not the typed check's 25 degrees).
LATE_Q1_DEG = 15.0
# What the page shows: its window's height in CSS px (which its script reports for the
# server to size the PDF figure to), its canvas's pixel height (what it reports as its
# camera's image_height, the server's fallback), the PDF figure's height over
# width as last drawn (viser draws a plot at its panel's width times the aspect the server
# gave it), and the figure's four panel titles and four x-axis titles (the bottom of each
# panel) as page boxes [text, left, top, right, bottom] in CSS px.
LAYOUT_JS = f"""() => {{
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
STABLE_S = 0.5
SIZES = [(1366, 768), (1920, 1080)]


@dataclass
class Ui:
    """The module's dashboard, and one page on it with what its console said."""

    dash: Dashboard
    page: Any
    reports: Path
    joined_mean: str  # the statistics' first mean coordinate (mm) when the page joined
    console: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


@pytest.fixture(scope="module")
def ui(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Ui]:
    """One dashboard (simulated backend) and one page on it, its statistics shown."""
    reports = Path(tmp_path_factory.mktemp("reports"))
    with simulated_dashboard(reports, seed=2, served=True) as dash, chromium() as browser:
        joined_mean = _set_by_another_client(dash, LATE_Q1_DEG)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        # Software WebGL on a loaded machine: a screenshot can take most of a minute.
        page.set_default_timeout(180_000)
        ui = Ui(dash, page, reports, joined_mean)
        page.on("console", lambda message: ui.console.append(message.text))
        page.on("pageerror", lambda exc: ui.errors.append(str(exc)))
        page.on("console", lambda m: ui.errors.append(m.text) if m.type == "error" else None)
        page.add_init_script(ORDER_JS)
        page.goto(page_url(dash.server.get_port(), dpr=None if SHOTS else LOW_DPR))
        _wait_until(lambda: len(dash.displays) == 1, 120.0, "the browser's display")
        (display,) = dash.displays.values()
        _wait_until(lambda: drawn(display), 60.0, "the browser's first drawing")
        page.get_by_text(_mean_text(dash)).first.wait_for()
        try:
            yield ui
        finally:
            page.close()


def _set_by_another_client(dash: Dashboard, q1_deg: float) -> str:
    """Set q1 from a client that then leaves, as a browser's number box sends it (a
    ``GuiUpdateMessage``, ``RawClient``); return the mean text of its result.

    Not the pose already, nor its numbers: else the late page would show them anyway.
    """
    from app.dashboard.rawclient import RawClient

    assert dash.shown is not None and dash.shown.computed.settings.joints_deg[0] != q1_deg
    mean_before = _mean_text(dash)
    with RawClient(dash.server.get_port()) as other:
        other.update(dash.controls.joints[0], value=q1_deg)
        _wait_until(
            lambda: dash.shown is not None and dash.shown.computed.settings.joints_deg[0] == q1_deg,
            60.0,
            "the other client's joint value to be analysed",
        )
        assert dash.wait_idle(60.0)
    _wait_until(lambda: not dash.server.get_clients(), 30.0, "the other client to leave")
    mean_text = _mean_text(dash)
    assert mean_text != mean_before
    return mean_text


def _wait_until(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _mean_text(dash: Dashboard) -> str:
    """The statistics' first mean coordinate as the page writes it (mm, 4 decimals)."""
    assert dash.shown is not None
    return f"{dash.shown.computed.result.mean_m[0] * 1e3:.4f}"


def _q1_box(page: Any) -> Any:
    """Return q1's number box on the Pose tab (a playwright locator)."""
    row = page.locator("div.mantine-Flex-root", has=page.get_by_text("q1 (°)", exact=True))
    return row.locator("input.mantine-NumberInput-input").first


def _gray(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=np.int16)


def test_a_browser_joining_late_sees_the_current_state(ui: Ui) -> None:
    page = ui.page
    # The statistics (mm, 4 decimals) and the number box of the pose the other client set.
    page.get_by_text(ui.joined_mean).first.wait_for(timeout=60_000)
    assert _q1_box(page).input_value() == f"{LATE_Q1_DEG:g}"


def test_the_page_draws_the_robot_in_light_rendering(ui: Ui) -> None:
    dash, page = ui.dash, ui.page
    shot = wait_for_stable_canvas(page, timeout_s=90.0)
    # Headless Chromium renders WebGL in software: the page's script finds it and keeps
    # the light rendering every browser starts with (no environment map, no shadows).
    _wait_until(
        lambda: renderer_line(ui.console) is not None, 30.0, "the page's WebGL renderer check"
    )
    said = renderer_line(ui.console)
    assert said is not None and "SwiftShader" in said and LIGHT_KEPT in said, said
    assert page.evaluate(LIGHT_BOX_CHECKED) is True
    # The page's head script made viser's 3-D view without multisampling (software WebGL).
    multisampling = [line for line in ui.console if line.startswith(MULTISAMPLING_LOG)]
    assert multisampling and "off (software WebGL" in multisampling[0], multisampling
    canvas = f"document.querySelector({CANVAS!r})"
    assert page.evaluate(f"{canvas}.getContext('webgl2').getContextAttributes().antialias") is False
    # The robot is drawn: hiding its meshes changes a good share of the canvas (about 9 %
    # of this view here; the grid and background stay).
    dash.scene.arm.show_visual = False
    try:
        bare = wait_for_stable_canvas(page, timeout_s=30.0)
    finally:
        dash.scene.arm.show_visual = True
    changed = float((np.abs(_gray(shot) - _gray(bare)) > 30).mean())
    assert changed > 0.03, f"hiding the robot changed only {changed:.2%} of the view"

    # Light rendering also draws the 3-D view at LIGHT_PIXEL_RATIO of the screen's
    # density, through viser's own settings; a page opened with ?fixedDpr (this one,
    # LOW_DPR) keeps its density. The script is run here as it is sent, but for that.
    # (Not where the page was opened at the browser's density for screenshots.)
    if SHOTS:
        return
    settings = "window.__viserTestpoints.devSettings"
    assert page.evaluate(f"{settings}.get().fixedDpr") == LOW_DPR
    try:
        page.evaluate(pixel_ratio_js(light=True, keep_url_dpr=False))
        page.wait_for_function(
            f"Math.abs({canvas}.width - {LIGHT_PIXEL_RATIO} * {canvas}.clientWidth) <= 1",
            timeout=30_000,
        )
        # The server hears of the canvas's new pixel size, with no camera move or resize.
        (client,) = dash.server.get_clients().values()
        pixels = page.evaluate(f"[{canvas}.width, {canvas}.height]")
        _wait_until(
            lambda: [client.camera.image_width, client.camera.image_height] == pixels,
            30.0,
            f"the camera report of a {pixels} canvas",
        )
        page.evaluate(pixel_ratio_js(light=False, keep_url_dpr=False))  # the full look
        page.wait_for_function(f"{settings}.get().fixedDpr === null", timeout=30_000)
    finally:
        page.evaluate(f"{settings}.set({{ fixedDpr: {LOW_DPR} }})")


def test_the_first_statistics_are_on_the_page_before_plotly_js_runs(ui: Ui) -> None:
    """plotly.js takes the page's main thread for about 1.5 s: it comes after the numbers."""
    ui.page.wait_for_function("'plotly' in window.__augurMarks", timeout=60_000)
    marks = ui.page.evaluate("window.__augurMarks")
    assert marks["statistics"] < marks["plotly"], marks


def test_a_typed_joint_value_changes_the_statistics_and_the_report_is_saved(ui: Ui) -> None:
    from PIL import Image

    dash, page = ui.dash, ui.page
    assert dash.shown is not None
    # Not 25 already (an earlier check may have moved the pose): else the wait below
    # would pass without the typed value.
    assert dash.shown.computed.settings.joints_deg[0] != 25.0
    before = dash.shown.computed.result.mean_m.copy()
    (display,) = dash.displays.values()  # this browser's statistics table
    stats_before = display.stats.content
    box = _q1_box(page)
    box.fill("25")
    box.press("Enter")
    _wait_until(
        lambda: dash.shown is not None and dash.shown.computed.settings.joints_deg[0] == 25.0,
        30.0,
        "the typed joint value to be analysed",
    )
    assert (dash.shown.computed.result.mean_m != before).any()
    # The statistics give positions in mm (4 decimals) on their own line.
    page.get_by_text(_mean_text(dash)).first.wait_for(timeout=15000)
    assert display.stats.content != stats_before

    # The plotly modebar offers the PNG download and no cloud button.
    titles = page.locator(".modebar-btn").evaluate_all(
        "els => els.map(e => e.getAttribute('data-title') || '')"
    )
    assert "Download plot as a PNG" in titles
    assert not [t for t in titles if "Chart Studio" in t or "cloud" in t.lower()]

    earlier = set(ui.reports.glob("augur-report-*"))
    page.get_by_role("button", name="Save report bundle").click()
    page.get_by_text("Report saved").first.wait_for(timeout=60000)
    folders = set(ui.reports.glob("augur-report-*")) - earlier
    assert len(folders) == 1
    (folder,) = folders
    names = {p.name for p in folder.iterdir()}
    assert {
        "view.png",
        "pdfs.html",
        "budget.html",
        "stats.csv",
        "stats.json",
        "inputs.json",
        "command.txt",
    } <= names
    # The size the server asks for (``RENDER_SIZE``); the page draws it at its canvas's
    # density (half here, page_url) and scales it to that size.
    view = Image.open(folder / "view.png")
    assert view.size == (1280, 960)
    levels = np.asarray(view.convert("L"), dtype=np.int16)
    assert int(levels.max()) - int(levels.min()) > 40, "the saved 3-D view is blank"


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


def test_arrow_keys_on_a_slider_change_it_and_not_the_camera(ui: Ui) -> None:
    dash, page, server = ui.dash, ui.page, ui.dash.server
    # The key guard needs the page, not a finished frame: the controls and the browser's
    # camera on the server (the fixture waited for both), then a settled view.
    page.wait_for_selector('[role="slider"]')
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
    # Three presses used to orbit the view by degrees (centimetres at 1.6 m); allow a
    # residue of the eased stop of the control move above, far below that.
    np.testing.assert_allclose(after, before, atol=2e-3)


def test_the_plan_tab_gives_candidates_and_use_moves_the_pose(ui: Ui) -> None:
    dash, page = ui.dash, ui.page
    assert dash.shown is not None
    before = dash.shown.computed.result.std_m.copy()
    # The tab strip can still re-lay out while the 3-D view draws: playwright may never
    # find the tab "stable", so the clicks are forced (they are still real clicks).
    page.get_by_role("tab", name="Plan").click(force=True)
    try:
        page.get_by_role("button", name="Find configurations").click()
        page.get_by_text("candidates for").first.wait_for(timeout=120_000)
        assert dash.plan.result is not None
        best = dash.plan.result.candidates[0]
        # Not that pose already: else the wait below would pass without the Use button.
        assert not np.allclose(dash.shown.computed.settings.joints_deg, best.joints_deg, atol=1e-5)
        page.get_by_role("button", name="Use", exact=True).click()
        _wait_until(
            lambda: (
                dash.shown is not None
                and np.allclose(dash.shown.computed.settings.joints_deg, best.joints_deg, atol=1e-5)
            ),
            60.0,
            "the candidate's pose to be analysed",
        )
        after = dash.shown.computed.result
        assert not np.allclose(after.std_m, before)
        np.testing.assert_allclose(after.nominal_position_m, dash.plan.result.target_m, atol=1e-8)
        page.get_by_text(f"{after.mean_m[0] * 1e3:.4f}").first.wait_for(timeout=30_000)  # mm
        if SHOTS:
            for width, height in ((1920, 1080), (1366, 768), (1280, 800)):
                page.set_viewport_size({"width": width, "height": height})
                page.wait_for_timeout(2000)
                if width != 1280:
                    page.screenshot(path=str(Path(SHOTS) / f"plan-{width}x{height}.png"))
    finally:
        page.get_by_role("tab", name="Pose", exact=True).click(force=True, timeout=30_000)


def _fitted_boxes(page: Any, dash: Dashboard, display: BrowserDisplay) -> list[Any]:
    """Return the figure's boxes once the page shows the figure fitted to its window.

    The page reports its window's height (CSS px, into its display's window-height box)
    and its canvas size with its camera, the server refits the figure to the window
    (``BrowserDisplay.fit_to_window``) and sends it, the page draws it: until then the
    boxes are those of a figure for another height. Then they move for a while more
    (plotly's automatic margins redraw it): they are taken once unchanged for ``STABLE_S``.
    The box must hold the window's height, not the canvas's pixel height, from which the
    server must not size the figure: here the canvas has half as many pixels as CSS
    pixels (``LOW_DPR``), as a page at 2 device pixels per CSS pixel has twice as many.
    """
    deadline = time.monotonic() + 90.0
    boxes: list[Any] = []
    while time.monotonic() < deadline:
        window_height, canvas_height, drawn_aspect, again = page.evaluate(LAYOUT_JS)
        aspect = pdf_aspect(window_height)
        fitted = (
            display.window_height.value == window_height
            and display.client.camera.image_height == canvas_height
            and abs(float(display.pdf_plot.aspect) - aspect) < 1e-3
            and dash.wait_idle(0.0)
            and drawn_aspect is not None
            and abs(drawn_aspect - aspect) < 1e-3
            and len(again) == 8
        )
        if fitted and again == boxes:
            return boxes
        boxes = again if fitted else []
        page.wait_for_timeout(STABLE_S * 1000)
    raise AssertionError(f"the PDF figure did not settle at the window's height: {boxes}")


@pytest.mark.parametrize("size", SIZES)
def test_the_four_pdfs_are_on_screen_without_scrolling(ui: Ui, size: tuple[int, int]) -> None:
    """On the module's one page, its window set to ``size``.

    A window resized to a size is laid out as one opened at it: the panel is CSS, the
    canvas follows the window, and the browser reports the canvas's new height with its
    camera, from which the server refits the PDF figure (``_fitted_boxes`` waits for that
    refit and for the page to draw it, whichever size came first). Measured: the eight
    boxes of a page opened at 1920 x 1080 and of one opened at 1366 x 768 and then resized
    to it agree to 0.1 px, and likewise the other way round.
    """
    width, height = size
    page = ui.page
    (display,) = ui.dash.displays.values()
    page.set_viewport_size({"width": width, "height": height})
    boxes = _fitted_boxes(page, ui.dash, display)
    texts = [b[0] for b in boxes]
    assert sum(t.startswith(("a)", "b)", "c)", "d)")) for t in texts) == 4, texts
    for text, left, top, right, bottom in boxes:
        assert 0 <= left and right <= width and 0 <= top and bottom <= height, (
            f"{text!r} at ({left:.0f}, {top:.0f})-({right:.0f}, {bottom:.0f}) is outside "
            f"the {width} x {height} window"
        )


def test_the_console_has_no_plotly_redraw_error(ui: Ui) -> None:
    """Over the page's whole life so far: its load and every check above."""
    # The figures are on the page (their first draw is where the error came).
    ui.page.locator("text.annotation-text").first.wait_for(state="attached")
    # plotly's auto-margin redraw of a purged plot used to throw twice per page load.
    assert not [e for e in ui.errors if "_redrawFromAutoMarginCount" in e], ui.errors
