"""Per-browser view controls: camera presets, near-orthographic lens, follow, screenshot.

The analysis is one shared state (one machine); how each browser looks at it is its own.
These controls live in ``client.gui`` (only that browser sees them) and move only that
browser's camera; the screenshot is rendered by that browser.
"""

from __future__ import annotations

import datetime as dt
import io
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser
from numpy.typing import NDArray

from app.dashboard.geometry import CAMERA_DIRECTIONS, camera_view, scale_bar
from app.dashboard.scene import BASE_AXES_LENGTH_M, CLOUD_COLOR, TOOL_AXES_LENGTH_M
from app.formats.view_image import captioned_view
from kinematics.frames import matrix_to_wxyz, rotation_dh_to_urdf

SCREENSHOT_SIZES: dict[str, tuple[int, int]] = {
    "1280 x 720": (720, 1280),
    "1920 x 1080": (1080, 1920),
    "2560 x 1440": (1440, 2560),
    "3840 x 2160": (2160, 3840),
}
"""Label -> (height, width) in px of the screenshot render."""
RENDER_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class ViewState:
    """What a screenshot needs of the shown state.

    Attributes:
        end_point_m: Shape (3,), the end point in the scene frame.
        factor: The magnification the ellipsoid is drawn at.
        caption: Lines describing inputs, method, DH model and the ellipsoid.
    """

    end_point_m: NDArray[np.float64]
    factor: float
    caption: tuple[str, ...]


class BrowserView:
    """The view controls of one browser.

    Args:
        client: The browser.
        state: Returns the shown state, None before the first result.
        save_dir: Where screenshots are saved (besides being downloaded).
        fov_rad: The perspective field of view.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        state: Callable[[], ViewState | None],
        save_dir: Path,
        fov_rad: float,
    ) -> None:
        self.client = client
        self._state = state
        self._save_dir = save_dir
        self._fov = fov_rad
        self._lock = threading.Lock()
        self._last_preset = "iso"
        gui = client.gui
        with gui.add_folder("3-D view (this browser)", expand_by_default=True):
            gui.add_markdown(
                f"You are **browser #{client.client_id}**. The camera and these settings are "
                "this browser's; the inputs above are shared by every browser."
            )
            self.preset = gui.add_button_group("camera", tuple(CAMERA_DIRECTIONS))
            self.show_cloud = gui.add_checkbox("Monte Carlo cloud", False)
            self.show_frames = gui.add_checkbox("base and tool frames", False)
            self.orthographic = gui.add_checkbox(
                "near-orthographic",
                False,
                hint="a 2° telephoto lens from far away (viser has no orthographic camera)",
            )
            self.follow = gui.add_checkbox(
                "follow the end point",
                False,
                hint="keep the camera aimed at the end point when the pose changes",
            )
            self.size = gui.add_dropdown(
                "screenshot size", tuple(SCREENSHOT_SIZES), initial_value="1920 x 1080"
            )
            self.caption = gui.add_checkbox(
                "caption and scale bar", True, hint="inputs, method, DH model, magnification"
            )
            self.screenshot = gui.add_button("Screenshot", icon=viser.Icon.CAMERA)
        # This browser's own nodes: the frames and the cloud are display settings, so a
        # browser that joins does not inherit another user's choice.
        scene = client.scene
        self.base_frame = scene.add_frame(
            "/augur_view/dh_base",
            axes_length=BASE_AXES_LENGTH_M,
            axes_radius=0.006,
            wxyz=matrix_to_wxyz(rotation_dh_to_urdf(np.eye(3))),
            visible=False,
        )
        self.base_label = scene.add_label(
            "/augur_view/dh_base/label",
            "DH base (x, y, z of the statistics)",
            position=(BASE_AXES_LENGTH_M + 0.02, 0.0, 0.0),
            visible=False,
        )
        self.tool_frame = scene.add_frame(
            "/augur_view/tool", axes_length=TOOL_AXES_LENGTH_M, axes_radius=0.004, visible=False
        )
        self.cloud = scene.add_point_cloud(
            "/augur_view/cloud",
            points=np.zeros((1, 3), np.float32),
            colors=CLOUD_COLOR,
            point_size=0.002,
            point_shape="circle",
            visible=False,
        )
        self._has_cloud = False
        self.show_cloud.on_update(lambda _e: self._apply_visibility())
        self.show_frames.on_update(lambda _e: self._apply_visibility())
        self.preset.on_click(lambda event: self.aim(str(event.target.value)))
        self.orthographic.on_update(lambda _e: self.aim(self._last_preset))
        self.screenshot.on_click(self._on_screenshot)

    def update_scene(
        self,
        end_point_m: NDArray[np.float64],
        end_wxyz: NDArray[np.float64],
        cloud: NDArray[np.float32] | None,
    ) -> None:
        """Place this browser's tool frame and cloud for a new result (scene frame)."""
        with self.client.atomic():
            self.tool_frame.position = np.asarray(end_point_m, dtype=np.float64)
            self.tool_frame.wxyz = np.asarray(end_wxyz, dtype=np.float64)
            if cloud is not None:
                self.cloud.points = cloud
            self._has_cloud = cloud is not None
            self._apply_visibility()

    def _apply_visibility(self) -> None:
        frames = bool(self.show_frames.value)
        self.base_frame.visible = frames
        self.base_label.visible = frames
        self.tool_frame.visible = frames
        self.cloud.visible = bool(self.show_cloud.value) and self._has_cloud

    def aim(self, preset: str) -> None:
        """Point this browser's camera at the arm from ``preset``."""
        state = self._state()
        if state is None:
            return
        self._last_preset = preset
        view = camera_view(preset, state.end_point_m, self._fov, bool(self.orthographic.value))
        camera = self.client.camera
        with self.client.atomic():
            camera.fov = view.fov_rad
            camera.far = view.far
            camera.up_direction = view.up
            camera.position = view.position
            camera.look_at = view.look_at

    def follow_end_point(
        self, previous_m: NDArray[np.float64], end_point_m: NDArray[np.float64]
    ) -> None:
        """Move this camera with the end point (same offset), if "follow" is on."""
        if not self.follow.value:
            return
        camera = self.client.camera
        shift = np.asarray(end_point_m) - np.asarray(previous_m)
        with self.client.atomic():
            camera.position = np.asarray(camera.position) + shift
            camera.look_at = np.asarray(end_point_m)

    def _on_screenshot(self, _event: object) -> None:
        self.take_screenshot()

    def take_screenshot(self) -> Path | None:
        """Render this browser's view, caption it, save it and send it as a download."""
        state = self._state()
        if state is None:
            self.client.add_notification("No result yet", "", auto_close_seconds=5.0)
            return None
        if not self._lock.acquire(blocking=False):
            return None  # one screenshot at a time per browser
        try:
            return self._screenshot(state)
        finally:
            self._lock.release()

    def _screenshot(self, state: ViewState) -> Path | None:
        from PIL import Image

        height, width = SCREENSHOT_SIZES[str(self.size.value)]
        notice = self.client.add_notification(
            "Screenshot…", f"Rendering {width} x {height}.", loading=True, with_close_button=False
        )
        try:
            rgb = self.client.get_render(
                height, width, transport_format="png", timeout=RENDER_TIMEOUT_S
            )
        except TimeoutError as exc:
            notice.remove()
            self.client.add_notification("Screenshot failed", str(exc), color="red")
            return None
        camera = self.client.camera
        if self.caption.value:
            bar_px, bar_label = scale_bar(
                np.asarray(camera.position), np.asarray(camera.look_at), camera.fov, height,
                state.factor,
            )  # fmt: skip
            picture = captioned_view(rgb, state.caption, bar_px, bar_label)
        else:
            picture = np.asarray(rgb)[..., :3]
        stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        name = f"augur-view-{stamp}.png"
        buffer = io.BytesIO()
        Image.fromarray(np.asarray(picture, dtype=np.uint8)).save(buffer, format="PNG")
        self._save_dir.mkdir(parents=True, exist_ok=True)
        path = self._save_dir / name
        path.write_bytes(buffer.getvalue())
        notice.remove()
        self.client.send_file_download(name, buffer.getvalue())
        self.client.add_notification(
            "Screenshot saved", f"{path.resolve()} (also downloaded)", auto_close_seconds=10.0
        )
        return path
