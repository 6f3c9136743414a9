"""The 3-D scene drawn with viser: UR5 from its URDF, the stage stack, end point, ellipsoid.

Where every node goes is computed in ``app.dashboard.geometry`` (pure, no viser); this
module only draws it.
"""

from __future__ import annotations

import warnings

import numpy as np
import viser
from numpy.typing import NDArray

from app.dashboard.geometry import (
    ScenePose,
    StageGeometry,
    cloud_points,
    ellipsoid_pose,
    load_stage_geometry,
    stack_layout,
    ur5_urdf_path,
)
from kinematics.frames import matrix_to_wxyz, rotation_dh_to_urdf
from kinematics.results import UncertaintyResult

BASE_AXES_LENGTH_M = 0.35
TOOL_AXES_LENGTH_M = 0.12
"""Frame axes drawn long enough to read beside the arm (the tool frame at the end point)."""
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
        scene.set_up_direction("+z")
        scene.add_grid(
            "/grid",
            width=2.0,
            height=2.0,
            cell_size=0.1,
            section_size=0.5,
            position=(0.0, 0.0, -0.001),
        )
        with warnings.catch_warnings():
            # yourdfpy + trimesh 5 emit DeprecationWarnings while loading the meshes.
            warnings.simplefilter("ignore", DeprecationWarning)
            from viser.extras import ViserUrdf

            self.urdf = ViserUrdf(server, ur5_urdf_path(), root_node_name="/ur5")
        # Axes long enough to leave the base mesh (radius 75 mm, shoulder up to 0.16 m).
        self.base_frame = scene.add_frame(
            "/dh_base",
            axes_length=BASE_AXES_LENGTH_M,
            axes_radius=0.006,
            visible=False,
            wxyz=matrix_to_wxyz(rotation_dh_to_urdf(np.eye(3))),
        )
        self.base_label = scene.add_label(
            "/dh_base/label",
            "DH base (x, y, z of the statistics)",
            position=(BASE_AXES_LENGTH_M + 0.02, 0.0, 0.0),
            visible=False,
        )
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
        self.tool_frame = scene.add_frame(
            "/end_point/frame",
            axes_length=TOOL_AXES_LENGTH_M,
            axes_radius=0.004,
            visible=False,
        )
        self.ellipsoid = scene.add_icosphere(
            "/ellipsoid",
            radius=1.0,
            color=ELLIPSOID_COLOR,
            opacity=0.45,
            subdivisions=3,
            visible=False,
        )
        self.factor_label = scene.add_label(
            "/end_point/factor", "", position=(0.0, 0.0, 0.03), anchor="bottom-left"
        )
        self.cloud = scene.add_point_cloud(
            "/cloud",
            points=np.zeros((1, 3), np.float32),
            colors=CLOUD_COLOR,
            point_size=0.002,
            point_shape="circle",
            visible=False,
        )
        self._show_cloud = False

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
            self.urdf.show_visual = meshes
            self.skeleton.visible = not meshes
            if meshes:
                self.urdf.update_cfg(np.asarray(joints_rad, dtype=np.float64))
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

    def set_result(self, result: UncertaintyResult, factor: float) -> None:
        """Draw ``result``'s ellipsoid and cloud magnified ``factor`` times, and label it."""
        pose = ellipsoid_pose(result, factor)
        points = cloud_points(result, factor)
        with self._server.atomic():
            self.ellipsoid.position = pose.position_m
            self.ellipsoid.wxyz = pose.wxyz
            sx, sy, sz = (float(s) for s in pose.scale)
            self.ellipsoid.scale = (sx, sy, sz)
            self.ellipsoid.visible = True
            self.factor_label.text = f"end point · 95 % ellipsoid ×{factor:g}"
            if points is not None:
                self.cloud.points = points
            self.cloud.visible = self._show_cloud and points is not None

    def frame_clients(self, pose: ScenePose) -> None:
        """Point every browser's camera at the arm: base to end point, from the front left."""
        target = 0.5 * np.asarray(pose.end_point_m)
        reach = max(float(np.linalg.norm(pose.end_point_m)), 0.3)
        position = target + reach * np.array([1.0, -1.05, 0.62]) * 1.45
        for client in self._server.get_clients().values():
            client.camera.position = position
            client.camera.look_at = target

    def show_frames(self, visible: bool) -> None:
        """Show or hide the DH base frame and the end-point frame axes."""
        self.base_frame.visible = visible
        self.base_label.visible = visible
        self.tool_frame.visible = visible

    def show_cloud(self, visible: bool) -> None:
        """Show or hide the Monte Carlo cloud (drawn only where the method gives one)."""
        self._show_cloud = visible
        self.cloud.visible = visible and self.cloud.points.shape[0] > 1
