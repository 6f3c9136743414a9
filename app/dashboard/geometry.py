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

MIN_AXIS_FRACTION = 0.02
"""Smallest drawn semi-axis as a fraction of the largest (display only)."""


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
    made a proper rotation (``kinematics.statistics.proper_rotation``). A semi-axis below
    2 % of the largest is drawn at 2 % (the Table 2 case
    is flat in z): a flat disc seen edge-on would vanish; the numbers keep the true value.
    """
    ell = result.ellipsoid_95
    axes_dh = proper_rotation(np.asarray(ell.axes, dtype=np.float64))
    nominal = np.asarray(result.nominal_position_m)
    center_dh = nominal + factor * (np.asarray(ell.center_m) - nominal)
    semi = np.asarray(ell.semi_axes_m, dtype=np.float64)
    return EllipsoidPose(
        position_m=dh_base_to_urdf_base(center_dh),
        wxyz=matrix_to_wxyz(rotation_dh_to_urdf(axes_dh)),
        scale=np.maximum(factor * semi, max(MIN_AXIS_FRACTION * factor * float(semi.max()), 1e-9)),
    )


def cloud_points(result: UncertaintyResult, factor: float) -> NDArray[np.float32] | None:
    """Return the Monte Carlo cloud magnified about the nominal point, base_link, (n, 3)."""
    if result.cloud_m is None or len(result.cloud_m) == 0:
        return None
    nominal = np.asarray(result.nominal_position_m)
    magnified = nominal + factor * (np.asarray(result.cloud_m) - nominal)
    return dh_base_to_urdf_base(magnified).astype(np.float32)
