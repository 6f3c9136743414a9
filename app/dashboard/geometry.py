"""Pure geometry of the 3-D scene (no viser): stage stack layout, node poses, ellipsoid.

Frames. The kinematics works in the DH base frame of the paper; the URDF (and so the
scene) in ``base_link``; they differ by Rz(pi) and ``kinematics.frames`` converts, here
and nowhere else in the dashboard. The stage stack is a child of a frame placed at the
stage frame (flange pose from the kinematics times the model's ``flange2stage``), and the
end point marker sits at the end point the kinematics computes, so the rendered end point
and the computed one are the same numbers.

Exaggeration. The 95 % ellipsoid is sub-millimetre to a few millimetres: the ellipsoid,
the Monte Carlo cloud and the mean offset are drawn magnified by a factor about the
nominal end point, and the factor is written next to the ellipsoid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# The stage outline and the URDF are files: read in app.formats, re-exported here for the
# scene and the tests that import them from this module.
from app.formats.robot_geometry import ASSETS_DIR as ASSETS_DIR
from app.formats.robot_geometry import MM as MM
from app.formats.robot_geometry import STAGE_GEOMETRY_FILE as STAGE_GEOMETRY_FILE
from app.formats.robot_geometry import URDF_RELATIVE as URDF_RELATIVE
from app.formats.robot_geometry import Box as Box
from app.formats.robot_geometry import StageGeometry as StageGeometry
from app.formats.robot_geometry import load_stage_geometry as load_stage_geometry
from app.formats.robot_geometry import stack_layout as stack_layout
from app.formats.robot_geometry import ur5_urdf_path as ur5_urdf_path
from kinematics.chain import Chain, build_chain, end_pose
from kinematics.frames import dh_base_to_urdf_base, matrix_to_wxyz, rotation_dh_to_urdf
from kinematics.model import AugmentedRobot
from kinematics.results import UncertaintyResult
from kinematics.statistics import proper_rotation

MIN_AXIS_FRACTION = 0.08
"""Smallest drawn semi-axis as a fraction of the largest drawn one (display only)."""
MIN_DRAWN_SEMI_AXIS_M = 0.003
"""Smallest drawn semi-axis in the scene (display only): 6 mm thick, as large as the
end-point marker, so a flat (rank 2) or line-like (rank 1) region stays visible."""
MAX_DRAWN_SEMI_AXIS_M = 0.25
"""Largest drawn semi-axis in the scene: a quarter of the UR5's reach, so that the
magnified ellipsoid never swallows the arm (x300 of a 4 mm ellipsoid is 1.2 m)."""


URDF_ROBOT = "ur5"
"""The arm whose meshes example-robot-data ships; other models are drawn as DH skeletons."""


@dataclass(frozen=True)
class ScenePose:
    """Where the kinematics puts the arm, the stage frame and the end point (base_link).

    Attributes:
        stage_wxyz: Shape (4,), orientation of the stage frame (viser's w, x, y, z).
        stage_position_m: Shape (3,), origin of the stage frame in m.
        end_point_m: Shape (3,), the stage end point in m.
        end_wxyz: Shape (4,), orientation of the end-point frame.
        stage_m: Shape (3,), the stage displacements in m (for the carriages).
        skeleton_m: Shape (7, 3), origins of DH frames 0-6 (base to flange) in m.
    """

    stage_wxyz: NDArray[np.float64]
    stage_position_m: NDArray[np.float64]
    end_point_m: NDArray[np.float64]
    end_wxyz: NDArray[np.float64]
    stage_m: NDArray[np.float64]
    skeleton_m: NDArray[np.float64]


def scene_pose(
    robot: AugmentedRobot, x: NDArray[np.float64], chain: Chain | None = None
) -> ScenePose:
    """Return the scene poses in URDF base_link for the nine inputs ``x`` (rad, m).

    ``chain`` is ``build_chain(robot)`` if the caller keeps one (it is reused, not rebuilt).
    """
    chain = chain if chain is not None else build_chain(robot)
    data = chain.data()
    rot_e, pos_e = end_pose(chain, data, x)
    flange = data.oMf[chain.flange_frame]
    rot_f, pos_f = flange.rotation, flange.translation
    # Joint i's placement is DH frame i-1 (turned by q_i about its z): its origin.
    skeleton_dh = np.array([data.oMi[j].translation for j in range(1, 7)] + [pos_f])
    mount = robot.stage.flange2stage
    rot_s = rot_f @ mount[:3, :3]
    pos_s = pos_f + rot_f @ mount[:3, 3]
    return ScenePose(
        stage_wxyz=matrix_to_wxyz(rotation_dh_to_urdf(rot_s)),
        stage_position_m=dh_base_to_urdf_base(pos_s),
        end_point_m=dh_base_to_urdf_base(pos_e),
        end_wxyz=matrix_to_wxyz(rotation_dh_to_urdf(rot_e)),
        stage_m=np.asarray(x[6:], dtype=np.float64).copy(),
        skeleton_m=dh_base_to_urdf_base(skeleton_dh),
    )


@dataclass(frozen=True)
class EllipsoidPose:
    """Pose and per-axis scale of a unit icosphere that draws an ellipsoid (base_link, m)."""

    position_m: NDArray[np.float64]
    wxyz: NDArray[np.float64]
    scale: NDArray[np.float64]


def ellipsoid_pose(result: UncertaintyResult, factor: float) -> EllipsoidPose:
    """Return the icosphere pose drawing ``result``'s 95 % ellipsoid magnified ``factor`` times.

    The centre's offset from the nominal end point is magnified like the semi-axes, so
    the drawing is the true picture scaled about the nominal point. The axes matrix is
    made a proper rotation (``kinematics.statistics.proper_rotation``). A drawn semi-axis
    is at least ``MIN_AXIS_FRACTION`` of the largest drawn one and at least
    ``MIN_DRAWN_SEMI_AXIS_M`` (the Table 2 case is 4.04 mm x 0.005 mm x 0: a needle, then
    nothing, at x30): a flat disc seen edge-on or a segment would vanish; the numbers keep
    the true values.
    """
    ell = result.ellipsoid_95
    axes_dh = proper_rotation(np.asarray(ell.axes, dtype=np.float64))
    nominal = np.asarray(result.nominal_position_m)
    center_dh = nominal + factor * (np.asarray(ell.center_m) - nominal)
    semi = np.asarray(ell.semi_axes_m, dtype=np.float64)
    return EllipsoidPose(
        position_m=dh_base_to_urdf_base(center_dh),
        wxyz=matrix_to_wxyz(rotation_dh_to_urdf(axes_dh)),
        scale=np.maximum(factor * semi, min_drawn_semi_axis(result, factor)),
    )


def min_drawn_semi_axis(result: UncertaintyResult, factor: float) -> float:
    """Return the smallest semi-axis drawn for ``result`` at ``factor`` (m, in the scene)."""
    largest = factor * float(np.max(result.ellipsoid_95.semi_axes_m))
    return max(MIN_AXIS_FRACTION * largest, MIN_DRAWN_SEMI_AXIS_M)


def thickness_note(result: UncertaintyResult, factor: float) -> str | None:
    """Return the sentence saying which semi-axes are drawn thicker than true, or None."""
    floor = min_drawn_semi_axis(result, factor)
    thin = [s for s in np.asarray(result.ellipsoid_95.semi_axes_m) if factor * s < floor]
    if not thin:
        return None
    shape = "line-like" if len(thin) == 2 else "flat"
    return (
        f"the region is {shape}: semi-axes below {floor / factor * 1e3:.3g} mm are drawn "
        f"at {floor * 1e3:.3g} mm in the scene (the minimum drawn thickness is "
        f"{2 * floor * 1e3:.3g} mm) so that it stays visible; the table gives the true values"
    )


def drawn_factor(result: UncertaintyResult, requested: float) -> tuple[float, str | None]:
    """Return the magnification to draw at, and why it is below ``requested`` (or None).

    The factor is bounded so that the largest drawn semi-axis is at most
    ``MAX_DRAWN_SEMI_AXIS_M``; ``requested`` must be positive and finite.
    """
    if not (np.isfinite(requested) and requested > 0):
        raise ValueError(f"magnification {requested} must be a positive number")
    largest = float(np.max(result.ellipsoid_95.semi_axes_m))
    if largest <= 0 or requested * largest <= MAX_DRAWN_SEMI_AXIS_M:
        return requested, None
    limit = MAX_DRAWN_SEMI_AXIS_M / largest
    # A round factor below the limit, so the label reads well (x83, not x83.4412).
    step = 10.0 ** (math.floor(math.log10(limit)) - 1)
    shown = math.floor(limit / step) * step
    return shown, (
        f"magnification ×{requested:g} would draw the ellipsoid {requested * largest:.2g} m "
        f"long; drawn at ×{shown:g}, the most that fits the scene "
        f"(largest semi-axis ≤ {MAX_DRAWN_SEMI_AXIS_M:g} m)"
    )


def cloud_points(result: UncertaintyResult, factor: float) -> NDArray[np.float32] | None:
    """Return the Monte Carlo cloud magnified about the nominal point, base_link, (n, 3)."""
    if result.cloud_m is None or len(result.cloud_m) == 0:
        return None
    nominal = np.asarray(result.nominal_position_m)
    magnified = nominal + factor * (np.asarray(result.cloud_m) - nominal)
    return dh_base_to_urdf_base(magnified).astype(np.float32)


# --- cameras --------------------------------------------------------------------------------

CAMERA_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "iso": (1.0, -1.05, 0.62),
    "front": (0.0, -1.0, 0.0),
    "side": (1.0, 0.0, 0.0),
    "top": (0.0, 0.0, 1.0),
}
"""Unit-less directions from the target to the camera, in the scene (URDF base_link)
frame, z up: iso from the front left and above, front along -y, side along +x, top."""
ORTHOGRAPHIC_FOV_RAD = math.radians(2.0)
"""viser 1.1 has no orthographic camera; a 2 deg lens from far away is the closest: across
a 1 m scene the scale then varies by under 4 % with depth (1 m / 28 m at this framing)."""


@dataclass(frozen=True)
class CameraView:
    """Where one browser's camera goes (scene frame, m).

    Attributes:
        position: Camera position.
        look_at: The point it looks at.
        up: The up direction (+y for the top view, +z otherwise).
        fov_rad: Vertical field of view.
        far: Far clipping distance, enough for the telephoto "orthographic" view.
    """

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_rad: float
    far: float


def camera_view(
    preset: str, end_point_m: NDArray[np.float64], fov_rad: float, orthographic: bool = False
) -> CameraView:
    """Return the camera that frames the arm (base to end point) from ``preset``.

    Args:
        preset: A key of ``CAMERA_DIRECTIONS``.
        end_point_m: Shape (3,), the end point in the scene frame.
        fov_rad: The perspective field of view (ignored when ``orthographic``).
        orthographic: Use the 2 deg telephoto view instead.
    """
    if preset not in CAMERA_DIRECTIONS:
        raise ValueError(f"unknown camera preset {preset!r}; valid: {', '.join(CAMERA_DIRECTIONS)}")
    end = np.asarray(end_point_m, dtype=np.float64)
    target = 0.5 * end
    target[2] = max(target[2], 0.15)  # keep the base in view when the end point is low
    extent = max(float(np.linalg.norm(end)), 0.3) + 0.25  # the arm, stage and a margin
    fov = ORTHOGRAPHIC_FOV_RAD if orthographic else fov_rad
    distance = 0.75 * extent / math.tan(fov / 2.0)
    direction = np.asarray(CAMERA_DIRECTIONS[preset], dtype=np.float64)
    direction /= np.linalg.norm(direction)
    position = target + distance * direction
    up = (0.0, 1.0, 0.0) if preset == "top" else (0.0, 0.0, 1.0)
    return CameraView(
        position=tuple(float(v) for v in position),  # type: ignore[arg-type]
        look_at=tuple(float(v) for v in target),  # type: ignore[arg-type]
        up=up,
        fov_rad=fov,
        far=max(100.0, 4.0 * distance),
    )


def scale_bar(
    camera_position: NDArray[np.float64],
    look_at: NDArray[np.float64],
    fov_rad: float,
    image_height_px: int,
    factor: float,
) -> tuple[float, str]:
    """Return (bar length in px, its label) for a picture taken by this camera.

    The bar is a round length in the scene at the depth of ``look_at``: with a vertical
    field of view ``fov`` the picture spans ``2 d tan(fov / 2)`` there. The label also
    says what the bar is on the magnified ellipsoid (the scene length / ``factor``).
    """
    depth = float(np.linalg.norm(np.asarray(look_at) - np.asarray(camera_position)))
    px_per_m = image_height_px / (2.0 * depth * math.tan(fov_rad / 2.0))
    target_m = 0.15 * image_height_px / px_per_m  # about a seventh of the picture
    length_m = 10.0 ** math.floor(math.log10(target_m))
    for step in (5.0, 2.0):
        if step * length_m <= target_m:
            length_m *= step
            break
    on_ellipsoid_um = length_m / factor * 1e6
    on_ellipsoid = (
        f"{on_ellipsoid_um:.3g} µm" if on_ellipsoid_um < 1000 else f"{on_ellipsoid_um / 1e3:.3g} mm"
    )
    label = f"{length_m * 1e3:g} mm (= {on_ellipsoid} on the ×{factor:g} ellipsoid)"
    return length_m * px_per_m, label
