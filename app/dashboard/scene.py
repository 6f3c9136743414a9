"""The shared 3-D scene drawn with viser: UR5 from its URDF, the stage stack, end point.

The ellipsoid is drawn per browser, at that browser's magnification
(``app.dashboard.display``).

Where every node goes is computed in ``app.dashboard.geometry`` (pure, no viser); this
module only draws it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import viser
from numpy.typing import NDArray

from app.dashboard import page_js
from app.dashboard.geometry import (
    ScenePose,
    StageGeometry,
    load_stage_geometry,
    stack_layout,
    ur5_urdf_path,
)
from app.dashboard.robot_view import RobotView, load_view

BASE_AXES_LENGTH_M = 0.35
"""The DH base frame's axes: long enough to leave the base mesh (radius 75 mm) and the
shoulder (up to 0.16 m high)."""
TOOL_AXES_LENGTH_M = 0.12
"""The tool frame's axes at the end point: long enough to read beside the stage."""
ELLIPSOID_COLOR = (230, 80, 30)
CLOUD_COLOR = (20, 90, 200)
END_POINT_COLOR = (255, 200, 0)
_STACK_COLORS = {
    "plate": (185, 188, 192),
    "body": (72, 74, 80),
    "motor": (40, 40, 44),
    "carriage": (165, 170, 176),
    "bracket": (120, 122, 128),
}


class RobotScene:
    """The shared 3-D scene of one server (all browsers see the same nodes).

    Args:
        server: The viser server.
        geometry: Stage outline; defaults to ``assets/xlsm050a.toml``.
        travel_m: Shape (3, 2), stage travel (m) for the carriage layout.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        travel_m: NDArray[np.float64],
        geometry: StageGeometry | None = None,
    ) -> None:
        self._server = server
        self._geometry = geometry if geometry is not None else load_stage_geometry()
        self._travel_m = np.asarray(travel_m, dtype=np.float64)
        scene = server.scene
        scene.set_up_direction("+z")  # the ground grid is each browser's (add_grid)
        # Simplified meshes (app.dashboard.meshes): within 0.5 mm, 40 % of the triangles,
        # drawn from their kept GLB parts as viser's URDF view draws them (robot_view).
        self.arm = RobotView(server, load_view(ur5_urdf_path()), root_node_name="/ur5")
        self.skeleton = scene.add_line_segments(
            "/dh_skeleton",
            np.zeros((6, 2, 3), np.float32),
            colors=(90, 110, 140),
            thickness=0.025,
            visible=False,
        )
        self.stage_frame = scene.add_frame("/stage", show_axes=False)
        layout = stack_layout(self._geometry, self._travel_m, self._travel_m[:, 0])
        self._boxes = {
            name: scene.add_box(
                f"/stage/{name}",
                color=_STACK_COLORS[box.color],
                dimensions=box.size,
                position=box.center,
            )
            for name, box in layout.items()
        }
        self.end_marker = scene.add_icosphere(
            "/end_point", radius=0.004, color=END_POINT_COLOR, subdivisions=2
        )

    def set_pose(
        self, joints_rad: NDArray[np.float64], pose: ScenePose, meshes: bool = True
    ) -> None:
        """Pose the arm and place stage stack and end point.

        Args:
            joints_rad: Shape (6,), joint angles in rad (URDF and DH angles agree).
            pose: The poses from ``scene_pose``.
            meshes: Draw the UR5 meshes (True) or, for an arm without meshes, its DH
                skeleton (the UR5 meshes would not match its geometry).
        """
        with self._server.atomic():
            self.arm.show_visual = meshes
            self.skeleton.visible = not meshes
            if meshes:
                self.arm.update_cfg(np.asarray(joints_rad, dtype=np.float64))
            else:
                pts = pose.skeleton_m.astype(np.float32)
                self.skeleton.points = np.stack([pts[:-1], pts[1:]], axis=1)
            self.stage_frame.wxyz = pose.stage_wxyz
            self.stage_frame.position = pose.stage_position_m
            layout = stack_layout(self._geometry, self._travel_m, pose.stage_m)
            for name, box in layout.items():
                self._boxes[name].position = box.center
            self.end_marker.position = pose.end_point_m
            self.end_marker.wxyz = pose.end_wxyz

    def frame_clients(self, pose: ScenePose) -> None:
        """Point every browser's camera at the arm: base to end point, from the front left."""
        target = 0.5 * np.asarray(pose.end_point_m)
        reach = max(float(np.linalg.norm(pose.end_point_m)), 0.3)
        position = target + reach * np.array([1.0, -1.05, 0.62]) * 1.45
        for client in self._server.get_clients().values():
            client.camera.position = position
            client.camera.look_at = target


LIGHT_RENDERING_LABEL = "Light 3-D rendering"
# WebGL renderer names of software rasterisers (Chrome's SwiftShader, Mesa's llvmpipe
# and softpipe, Windows' basic render driver): no GPU, so every redraw costs CPU.
SOFTWARE_RENDERERS = "SwiftShader|llvmpipe|softpipe|Software|Basic Render"
RENDERER_NAME_JS = """(window.__augurWebglRenderer ??= (() => {
  try {
    const gl = document.createElement("canvas").getContext("webgl2")
      || document.createElement("canvas").getContext("webgl");
    const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
    const name = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : "";
    const lose = gl && gl.getExtension("WEBGL_lose_context");
    if (lose) lose.loseContext();
    return name;
  } catch (error) {
    console.warn(`augur: the WebGL renderer could not be read (${error})`);
    return "";
  }
})())"""
"""A page-script expression: the browser's WebGL renderer name, "" where WebGL or the
name is missing. Read once a page, on a throwaway context released at once, and kept on
``window`` for the page's other scripts (``page_head``'s, then the light box's check)."""
RENDERER_LOG = "augur: WebGL renderer"
"""How the detection script's console line starts; ``LIGHT_KEPT`` ends it in software."""
LIGHT_KEPT = "software, light 3-D rendering kept"
# Run in the browser: read the WebGL renderer and, where it is not a software one, untick
# the light-rendering box (a click, as a user would), which reports back like any
# control; either way say in the console what was found.
_DETECT_SOFTWARE_JS = """
(() => {
  const name = NAME;
  const software = new RegExp("RENDERERS", "i").test(name);
  const verdict = software ? "KEPT" : "full 3-D rendering";
  console.info(`LOG "${name}": ${verdict}`);
  if (software) return;
  const untick = (tries) => {
    const label = Array.from(document.querySelectorAll("label"))
      .find((l) => l.textContent.trim() === "LABEL");
    const box = label && document.getElementById(label.htmlFor);
    if (box) { if (box.checked) box.click(); return; }
    if (tries > 0) setTimeout(() => untick(tries - 1), 500);
  };
  untick(1200);  // the panel may take a minute to appear on a loaded machine
})();
""".replace("RENDERERS", SOFTWARE_RENDERERS).replace("LABEL", LIGHT_RENDERING_LABEL)
_DETECT_SOFTWARE_JS = _DETECT_SOFTWARE_JS.replace("KEPT", LIGHT_KEPT).replace("LOG", RENDERER_LOG)
_DETECT_SOFTWARE_JS = _DETECT_SOFTWARE_JS.replace("NAME", RENDERER_NAME_JS)


def renderer_line(console: Iterable[str]) -> str | None:
    """Return the detection script's line among a page's console messages, or None yet."""
    return next((line for line in console if line.startswith(RENDERER_LOG)), None)


LIGHT_PIXEL_RATIO = 0.75
"""Canvas pixels per device pixel in light rendering: viser's own lowest adaptive
density. A software frame of the 3-D view at 1920 x 1080 took 200-340 ms here, at this
density 140-200 ms, at half of it 130-170 ms (the rest does not scale with pixels)."""
# Run in the browser: draw the 3-D view at LIGHT_PIXEL_RATIO of the device's density
# (light) or at viser's own, adaptive, one (full), through viser's development settings
# (the store behind its ``?fixedDpr`` parameter, which it puts on ``window``). A page
# opened with ``?fixedDpr`` keeps it.
_PIXEL_RATIO_JS = """
(() => {
  if (KEEP && new URLSearchParams(window.location.search).has("fixedDpr")) return;
  const apply = (tries) => {
    const settings = window.__viserTestpoints && window.__viserTestpoints.devSettings;
    if (!settings) {
      if (tries > 0) setTimeout(() => apply(tries - 1), 250);
      else console.warn("augur: viser's settings not found, the 3-D view keeps its density");
      return;
    }
    const canvas = window.__viserMutable && window.__viserMutable.canvas;
    const before = canvas ? [canvas.width, canvas.height].join() : "";
    settings.set({ fixedDpr: LIGHT ? RATIO * window.devicePixelRatio : null });
    report(before, 100);
  };
  // The canvas's pixels change, its CSS box does not: viser reports the camera, with
  // the canvas's pixel size, on a change of that box only, so the server would keep
  // the old size (from which it sizes the PDF figure and a render). Report it again.
  const report = (before, tries) => {
    const viewer = window.__viserMutable;
    const canvas = viewer && viewer.canvas;
    if (canvas && [canvas.width, canvas.height].join() !== before && viewer.sendCamera) {
      viewer.sendCamera();
    } else if (tries > 0) {
      setTimeout(() => report(before, tries - 1), 100);
    }
  };
  apply(240);
})();
""".replace("RATIO", repr(LIGHT_PIXEL_RATIO))


GRID_HALF_M = 1.0
"""The ground grid reaches this far from the base in x and y (the UR5 reaches 0.85 m)."""
GRID_CELL_M = 0.1
GRID_SECTION_M = 0.5
"""Every fifth line is a darker section line, as in viser's grid."""
GRID_CELL_COLOR = (200, 200, 200)
GRID_SECTION_COLOR = (140, 140, 140)
GRID_Z_M = -0.001
"""Just below the base plate, so the two never fight over a pixel."""


def grid_segments(
    half_m: float = GRID_HALF_M, cell_m: float = GRID_CELL_M, section_m: float = GRID_SECTION_M
) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
    """Return the ground grid as line segments: points (N, 2, 3) in m, colours (N, 2, 3).

    One line each way at every multiple of ``cell_m`` from ``-half_m`` to ``half_m``;
    those at multiples of ``section_m`` take the section colour.
    """
    count = round(half_m / cell_m)
    ticks = np.arange(-count, count + 1) * cell_m
    section = np.isclose(ticks / section_m, np.round(ticks / section_m))
    points = np.empty((2 * ticks.size, 2, 3), np.float32)
    points[0::2] = [[[t, -half_m, GRID_Z_M], [t, half_m, GRID_Z_M]] for t in ticks]
    points[1::2] = [[[-half_m, t, GRID_Z_M], [half_m, t, GRID_Z_M]] for t in ticks]
    colors = np.where(np.repeat(section, 2)[:, None, None], GRID_SECTION_COLOR, GRID_CELL_COLOR)
    return points, np.broadcast_to(colors, points.shape).astype(np.uint8)


def add_grid(scene: viser.SceneApi, light: bool) -> None:
    """Draw the ground grid for ``scene``'s browsers, as lines (light) or viser's grid.

    viser's grid is one plane whose every pixel runs a shader with fog, fading and shadow
    lookups: under software WebGL it was half of a frame (a 1920 x 1080 frame without
    multisampling took 85-110 ms with it, 40-70 ms with these lines). Lines one pixel
    wide draw the same cells and sections, without the fading into the distance.
    """
    if light:
        points, colors = grid_segments()
        scene.add_line_segments("/grid", points, colors, thickness=1.0, thickness_units="screen")
    else:
        scene.add_grid(
            "/grid",
            width=2 * GRID_HALF_M,
            height=2 * GRID_HALF_M,
            cell_size=GRID_CELL_M,
            section_size=GRID_SECTION_M,
            cell_color=GRID_CELL_COLOR,
            section_color=GRID_SECTION_COLOR,
            position=(0.0, 0.0, GRID_Z_M),
        )


def _configure_look(scene: viser.SceneApi, light: bool) -> None:
    """Light (no environment map, no shadows) or the full look, for ``scene``'s browsers."""
    scene.configure_environment_map(None if light else "warehouse")
    scene.configure_default_lights(enabled=True, cast_shadow=not light)


def pixel_ratio_js(light: bool, keep_url_dpr: bool = True) -> str:
    """Return the page script that sets the 3-D view's density for ``light`` or not.

    Args:
        light: ``LIGHT_PIXEL_RATIO`` of the screen's density (True), viser's own (False).
        keep_url_dpr: Leave a page opened with ``?fixedDpr`` as it is.
    """
    js = _PIXEL_RATIO_JS.replace("KEEP", "true" if keep_url_dpr else "false")
    return js.replace("LIGHT", "true" if light else "false")


def _set_pixel_ratio(client: viser.ClientHandle, light: bool) -> None:
    """Draw ``client``'s 3-D view at the light density, or at viser's own (full look)."""
    page_js.run(client.gui, pixel_ratio_js(light))


def start_light(server: viser.ViserServer) -> None:
    """Make light rendering what every browser gets first, before its own box is set.

    A browser's first frames are its most expensive (shader compilation, and with an
    environment map its prefiltering): a software renderer that began with the full
    look would pay for it before the detection script could switch it off.
    """
    _configure_look(server.scene, light=True)


def offer_light_rendering(client: viser.ClientHandle) -> viser.GuiCheckboxHandle:
    """Give ``client`` a light-rendering box, unticked by itself under hardware WebGL.

    Light rendering drops the environment map and the shadow cascades for this browser
    only (each browser renders its own view), what makes a software-rendered frame cost
    seconds, draws the ground grid as lines (``add_grid``) and the 3-D view at
    ``LIGHT_PIXEL_RATIO`` of the screen's density.
    Every browser starts light (``start_light``); the script sent here unticks the box
    where the browser's WebGL renderer is not a software one, or cannot be read. The box
    stays a normal control the user can tick or untick.
    """
    box = client.gui.add_checkbox(
        LIGHT_RENDERING_LABEL,
        initial_value=True,
        hint="No environment map or shadows, the grid as plain lines: for browsers without "
        "a GPU (software WebGL); "
        "unticked by itself when this browser reports a GPU. Under software WebGL the "
        "view is drawn without multisampling either way (?antialias in the address keeps it).",
        order=1e6,
    )

    @box.on_update
    def _(_: object) -> None:
        _configure_look(client.scene, light=bool(box.value))
        add_grid(client.scene, light=bool(box.value))
        _set_pixel_ratio(client, light=bool(box.value))

    add_grid(client.scene, light=True)
    _set_pixel_ratio(client, light=True)
    page_js.run(client.gui, _DETECT_SOFTWARE_JS)
    return box
