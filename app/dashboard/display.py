"""Per-browser display settings: ellipsoid magnification, PDF panel (a) input, statistics unit.

The analysis is one shared state (one machine); how each browser draws it is its own. The
controls are this browser's (``client.gui``), placed inside the shared View tab, PDF tab
and Statistics folder; what they change is this browser's too: its ellipsoid and label
(``client.scene``), its PDF figure, its statistics table and 3-D view note. A browser
that joins starts at the defaults below, never at another user's choice.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go
import viser

from app.dashboard import page_js, plotly_loader
from app.dashboard.compute import Computed
from app.dashboard.figures import PANEL_FIGURE_WIDTH_PX, pdf_figure, plot_config
from app.dashboard.geometry import drawn_factor, ellipsoid_pose, thickness_note
from app.dashboard.scene import ELLIPSOID_COLOR
from app.dashboard.tables import STATS_UNITS, stats_markdown
from kinematics.model import INPUT_NAMES

DEFAULT_MAGNIFICATION = 30.0
"""A new browser's ellipsoid magnification."""
DEFAULT_PDF_INPUT = INPUT_NAMES[0]
DEFAULT_STATS_UNIT = "µm"
LABEL_OFFSET_M = (0.0, 0.0, 0.03)
"""The magnification label, above the end point."""
PANEL_TOP_PX = 85
"""From the middle of the window (where the figure panel starts) to the figure's top,
plus the padding under it: the figure panel takes the lower half of the window."""
WINDOW_HEIGHT_LABEL = "PDFs sized for a window height of, px"
WINDOW_HEIGHT_RANGE_PX = (200, 10_000)
"""The window heights (CSS px) the PDF figure is fitted to; 0 (or another value) in the
box: fitted to the 3-D canvas's pixel height instead."""
PDF_ASPECT_RANGE = (0.6, 1.35)
"""Height over width of the PDF figure: 1.35 where the window has room (1920 x 1080 and
up), down to 0.6 so that the four panels stay on screen in short windows (1366 x 768)."""


def pdf_aspect(window_height_px: int) -> float:
    """Return the PDF figure's height/width so that it fits the lower half of the window.

    Args:
        window_height_px: The browser window's height in CSS pixels (what
            ``window_height_px`` returns); 0 or less before the browser has said (the
            largest aspect then).
    """
    low, high = PDF_ASPECT_RANGE
    if window_height_px <= 0:
        return high
    room = window_height_px / 2 - PANEL_TOP_PX
    return float(min(max(room / PANEL_FIGURE_WIDTH_PX, low), high))


# The page puts its window's height in CSS pixels (``window.innerHeight``) into the box
# with this id, now and after each resize, the way a user would type it (the input event
# React listens to). The server cannot learn it otherwise: viser reports the 3-D canvas's
# size in device pixels, twice the CSS pixels on a screen at 200 %, and fewer where viser
# lowers the density of a slow page.
_REPORT_WINDOW_HEIGHT_JS = """
(() => {
  const setValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  let pending = true;  // once now, then after each resize; a typed height stays till then
  let timer;
  window.addEventListener("resize", () => {
    clearTimeout(timer);
    timer = setTimeout(() => { pending = true; }, 200);
  });
  setInterval(() => {
    const box = document.getElementById("BOX");
    if (!pending || !box || document.activeElement === box) return;
    pending = false;
    const height = String(Math.round(window.innerHeight));
    if (box.value === height) return;
    // The number field takes the focus when its value is set, and its panel scrolls to
    // it: give the focus back and keep the panel where the user left it.
    const before = document.activeElement;
    const panel = box.closest(".mantine-ScrollArea-viewport");
    const top = panel ? panel.scrollTop : 0;
    setValue.call(box, height);
    box.dispatchEvent(new Event("input", { bubbles: true }));
    if (document.activeElement === box) box.blur();
    if (before instanceof HTMLElement && before !== box) before.focus({ preventScroll: true });
    const back = () => { if (panel) panel.scrollTop = top; };
    back();
    requestAnimationFrame(back);
  }, 500);
})();
"""


def window_height_px(reported: float, canvas_height_px: int) -> int:
    """Return the window height (CSS px) to fit the PDF figure to.

    Args:
        reported: What the page put into the window-height box (CSS px), 0 before it has.
        canvas_height_px: The 3-D canvas's height in device pixels (viser's camera
            ``image_height``): the window's height where a CSS pixel is one device pixel,
            taken while the page has not said, or where the box holds no usable height.
    """
    low, high = WINDOW_HEIGHT_RANGE_PX
    if math.isfinite(reported) and low <= reported <= high:
        return round(reported)
    return canvas_height_px


@dataclass(frozen=True)
class Places:
    """The shared containers the per-browser controls go into (and an order to sort by)."""

    view_tab: viser.GuiTabHandle
    pdf_tab: viser.GuiTabHandle
    stats_folder: viser.GuiFolderHandle
    stats_order: float
    """Put the unit box and table before the shared summary (smaller order first)."""


class BrowserDisplay:
    """The display settings of one browser and what they draw.

    Args:
        client: The browser.
        places: Where its controls go in the shared layout.
        on_change: Called (with this display) when one of its settings changes.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        places: Places,
        on_change: Callable[[BrowserDisplay], None],
    ) -> None:
        self.client = client
        self._on_change = on_change
        gui = client.gui
        with places.view_tab:  # a client-scope add inside a server container lands there
            self.magnification = gui.add_number(
                "ellipsoid exaggeration × (this browser)", DEFAULT_MAGNIFICATION, step=1.0
            )
            self.pdf_input = gui.add_dropdown(
                "input in PDF panel (a) (this browser)",
                INPUT_NAMES,
                initial_value=DEFAULT_PDF_INPUT,
            )
            self.note = gui.add_markdown("")
        # Beside the light-rendering box (order 1e6), which the page also sets by itself:
        # at the top level, which every page has mounted, unlike the content of a tab
        # that is not open.
        self.window_height = gui.add_number(
            WINDOW_HEIGHT_LABEL,
            0,
            min=0,
            max=WINDOW_HEIGHT_RANGE_PX[1],
            step=1,
            hint="Filled in by this browser, now and when its window is resized: the "
            "window's height in CSS pixels, which the PDF figure is sized to so that its "
            "four panels fit on screen. Type another height for larger or smaller "
            "figures; 0: sized from the 3-D view's pixel height.",
            order=1e6 + 1,
        )
        with places.stats_folder:
            self.stats_unit = gui.add_dropdown(
                "spreads in",
                tuple(STATS_UNITS),
                initial_value=DEFAULT_STATS_UNIT,
                order=places.stats_order,
            )
            self.stats = gui.add_markdown("*computing…*", order=places.stats_order + 0.01)
        plotly_loader.prepare(client)
        self._plotly_asked = False
        with places.pdf_tab:
            self.pdf_plot = gui.add_plotly(
                go.Figure(),
                config=plot_config("augur-pdfs"),
                aspect=pdf_aspect(client.camera.image_height),
            )
        scene = client.scene
        self.ellipsoid = scene.add_icosphere(
            "/augur_view/ellipsoid",
            radius=1.0,
            color=ELLIPSOID_COLOR,
            opacity=0.45,
            subdivisions=3,
            visible=False,
        )
        self.factor_label = scene.add_label(
            "/augur_view/factor_label", "", anchor="bottom-left", visible=False
        )
        self.factor = DEFAULT_MAGNIFICATION
        """The magnification last drawn (bounded to the scene)."""
        for handle in (self.magnification, self.pdf_input, self.stats_unit):
            handle.on_update(lambda _e: on_change(self))
        # The window may be resized: the page says its new height, and the browser
        # reports its canvas size with the camera.
        self.window_height.on_update(lambda _e: self.fit_to_window())
        client.camera.on_update(lambda _camera: self.fit_to_window())
        page_js.run(
            client.gui, _REPORT_WINDOW_HEIGHT_JS.replace("BOX", self.window_height._impl.uuid)
        )

    def fit_to_window(self) -> None:
        """Size the PDF figure to this browser's window (all four panels on screen)."""
        height = window_height_px(float(self.window_height.value), self.client.camera.image_height)
        aspect = pdf_aspect(height)
        if abs(aspect - float(self.pdf_plot.aspect)) < 1e-3:
            return
        try:
            self.pdf_plot.aspect = aspect
        except RuntimeError:
            # viser refuses assignments to the controls of a browser that has left
            # (its camera's last message can arrive as it leaves); anything else is raised.
            if not self.pdf_plot._impl.removed:
                raise
            return
        self._on_change(self)  # the figure is drawn at the height that fits

    @property
    def pdf_index(self) -> int:
        """Return the index of the input shown in PDF panel (a)."""
        return INPUT_NAMES.index(str(self.pdf_input.value))

    def drawn_factor(self, computed: Computed) -> tuple[float, list[str]]:
        """Return the magnification to draw ``computed`` at and the notes saying why."""
        try:
            factor, note = drawn_factor(computed.result, float(self.magnification.value))
        except ValueError as exc:
            return 1.0, [f"{exc}; drawing ×1"]
        notes = [note] if note is not None else []
        thin = thickness_note(computed.result, factor)
        return factor, notes + ([thin] if thin is not None else [])

    def draw(self, computed: Computed, figures: bool = True) -> float:
        """Draw ``computed`` with this browser's settings; return the magnification drawn."""
        result = computed.result
        factor, notes = self.drawn_factor(computed)
        self.factor = factor
        pose = ellipsoid_pose(result, factor)
        with self.client.atomic():
            self.ellipsoid.position = pose.position_m
            self.ellipsoid.wxyz = pose.wxyz
            sx, sy, sz = (float(s) for s in pose.scale)
            self.ellipsoid.scale = (sx, sy, sz)
            self.ellipsoid.visible = True
            end = np.asarray(computed.pose.end_point_m, dtype=np.float64)
            self.factor_label.position = end + np.asarray(LABEL_OFFSET_M)
            self.factor_label.text = f"end point · 95 % ellipsoid ×{factor:g}"
            self.factor_label.visible = True
        self.stats.content = stats_markdown(result, str(self.stats_unit.value))
        if not self._plotly_asked:  # the first numbers are on their way: plotly.js next
            self._plotly_asked = True
            plotly_loader.load(self.client)
        self.note.content = f"Ellipsoid drawn **×{factor:g}** in this browser." + "".join(
            f"\n\n*3-D view: {n}.*" for n in notes
        )
        if figures:
            self.draw_figures(computed)
        return factor

    def draw_figures(self, computed: Computed) -> None:
        """Draw the PDF figure of ``computed`` with this browser's panel (a) input."""
        height = round(PANEL_FIGURE_WIDTH_PX * float(self.pdf_plot.aspect))
        self.pdf_plot.figure = pdf_figure(computed.result, self.pdf_index, columns=2, height=height)
