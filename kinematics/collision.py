"""Self-collision and floor clearance of the arm with its stage stack (pinocchio + coal).

The arm is the URDF model of ``ur_description`` (the convex hull of each link mesh); the
stage stack is a set of boxes carried by the flange and by the three carriages, added
as three prismatic joints on ``tool0`` behind the flange-to-stage mounting transform.
The URDF's joint angles are the DH joint angles and its ``tool0`` is the DH flange frame,
only expressed in ``base_link`` (``kinematics.frames``): a rotation about z, so the floor
plane ``z = floor`` is the same in both frames.

Pairs checked: every pair of arm links except those the SRDF says never collide
(adjacent links always touch at their joint) and those fixed to one joint (wrist 3 and
the flange's small ``ee_link`` box), every stage box against every arm link
but the wrist-3 link and the flange's own small box (the plate is bolted to them), and
every geometry against the floor except the base and shoulder links, which stand on it
whatever the joints do. The boxes of the stack touch each other by design and are not
checked against each other.

The caller reads the URDF and SRDF (``app.formats.robot_geometry``); this module gets the
models and names only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from kinematics.model import N_INPUTS, AugmentedRobot

CARRIERS: tuple[str, ...] = ("stage", "sx", "sy", "sz")
"""What a stage box rides on: the fixed stage base (on the flange), or a carriage."""
FLOOR_NAME = "floor"
# Links whose height the joints cannot change: they stand on the floor plane.
_ON_FLOOR = ("base_link", "shoulder_link")
# Links the adapter plate is bolted to.
_FLANGE_LINKS = ("wrist_3_link", "ee_link")


@dataclass(frozen=True)
class StageBox:
    """A box of the stage stack.

    Attributes:
        name: A name for reports (``"z_body"``).
        carrier: One of ``CARRIERS``: what the box moves with.
        center_m: Shape (3,), centre in the stage frame with every stage at 0, m.
        size_m: Shape (3,), edge lengths along the stage frame axes, m.
    """

    name: str
    carrier: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]


@dataclass(frozen=True)
class CollisionModel:
    """The arm and stage stack as pinocchio model and geometry (nq = 9, DH joint order).

    Attributes:
        model: Six revolute URDF joints then the three stage joints.
        geometry: Link meshes, stage boxes and the floor half-space, with the pairs to check.
        pair_names: For each collision pair, "a / b" with the link or box names.
        floor_z_m: The floor plane height in the base frame, m.
    """

    model: pin.Model
    geometry: pin.GeometryModel
    pair_names: tuple[str, ...]
    floor_z_m: float

    def new_data(self) -> tuple[pin.Data, pin.GeometryData]:
        """Return fresh (data, geometry data); not to be shared between threads."""
        return self.model.createData(), pin.GeometryData(self.geometry)


def _link_of(geometry_name: str) -> str:
    # buildGeomFromUrdf names a link's k-th geometry "<link>_<k>".
    return geometry_name.rsplit("_", 1)[0]


def _add_stage_joints(model: pin.Model, robot: AugmentedRobot) -> tuple[dict[str, int], pin.SE3]:
    """Add the three stage joints on tool0; return the carrier joints and the stage placement."""
    tool0 = model.frames[model.getFrameId("tool0")]
    mount = pin.SE3(robot.stage.flange2stage[:3, :3], robot.stage.flange2stage[:3, 3])
    base_placement = tool0.placement * mount
    axes = robot.stage.axes_stage()
    carriers = {"stage": int(tool0.parentJoint)}
    parent = int(tool0.parentJoint)
    placement = base_placement
    for k, name in enumerate(("sx", "sy", "sz")):
        lower, upper = robot.stage.travel_m[k]
        parent = model.addJoint(
            parent,
            pin.JointModelPrismaticUnaligned(axes[:, k]),
            placement,
            name,
            np.array([1e3]),
            np.array([1.0]),
            np.array([lower]),
            np.array([upper]),
        )
        carriers[name] = parent
        placement = pin.SE3.Identity()
    return carriers, base_placement


def _add_boxes(
    geometry: pin.GeometryModel,
    boxes: Sequence[StageBox],
    carriers: dict[str, int],
    base_placement: pin.SE3,
) -> list[str]:
    """Add the stage boxes to ``geometry``; return their geometry names."""
    names = []
    for box in boxes:
        if box.carrier not in CARRIERS:
            raise ValueError(f"stage box {box.name!r} rides on {box.carrier!r}; valid: {CARRIERS}")
        # The stage base's boxes sit in the stage frame, which is a fixed placement on
        # wrist 3; a carriage's boxes in its joint frame (the stage frame at zero travel).
        local = pin.SE3(np.eye(3), np.asarray(box.center_m, dtype=np.float64))
        if box.carrier == "stage":
            local = base_placement * local
        geometry.addGeometryObject(
            pin.GeometryObject(
                f"stage:{box.name}", carriers[box.carrier], local, coal.Box(*box.size_m)
            )
        )
        names.append(f"stage:{box.name}")
    return names


def _pairs(
    arm_geometry: pin.GeometryModel,
    box_names: list[str],
    never_colliding: Sequence[tuple[str, str]],
) -> list[tuple[str, str]]:
    """Return the geometry pairs to check (module docstring)."""
    disabled = {frozenset(p) for p in never_colliding}
    arm = [o.name for o in arm_geometry.geometryObjects]
    parent_of = {o.name: o.parentJoint for o in arm_geometry.geometryObjects}
    pairs = [
        (a, b)
        for i, a in enumerate(arm)
        for b in arm[i + 1 :]
        if parent_of[a] != parent_of[b] and frozenset((_link_of(a), _link_of(b))) not in disabled
    ]
    pairs += [(a, box) for box in box_names for a in arm if _link_of(a) not in _FLANGE_LINKS]
    pairs += [(a, FLOOR_NAME) for a in arm + box_names if _link_of(a) not in _ON_FLOOR]
    return pairs


def build_collision_model(
    arm: pin.Model,
    arm_geometry: pin.GeometryModel,
    never_colliding: Sequence[tuple[str, str]],
    robot: AugmentedRobot,
    boxes: Sequence[StageBox],
    floor_z_m: float = 0.0,
) -> CollisionModel:
    """Return the collision model of the arm (URDF model and meshes) with the stage boxes.

    Args:
        arm: The URDF model of the arm (6 revolute joints, a ``tool0`` frame).
        arm_geometry: Its collision geometry (one or more objects per link).
        never_colliding: Link-name pairs the SRDF disables (adjacent or out of reach).
        robot: The augmented robot: flange-to-stage mount, stage axes and travel.
        boxes: The stage stack.
        floor_z_m: Height of the floor plane in the base frame, m.
    """
    if arm.nq != 6:
        raise ValueError(f"the arm model must have 6 joints, got nq = {arm.nq}")
    if not np.isfinite(floor_z_m):
        raise ValueError(f"floor height is {floor_z_m}; it must be a finite number")
    model = pin.Model(arm)
    carriers, base_placement = _add_stage_joints(model, robot)
    geometry = pin.GeometryModel()
    for obj in arm_geometry.geometryObjects:
        geometry.addGeometryObject(
            pin.GeometryObject(
                obj.name, obj.parentJoint, obj.parentFrame, obj.placement, _hull(obj.geometry)
            )
        )
    box_names = _add_boxes(geometry, boxes, carriers, base_placement)
    floor = coal.Halfspace(np.array([0.0, 0.0, 1.0]), float(floor_z_m))
    geometry.addGeometryObject(pin.GeometryObject(FLOOR_NAME, 0, pin.SE3.Identity(), floor))
    names = []
    for a, b in _pairs(arm_geometry, box_names, never_colliding):
        geometry.addCollisionPair(
            pin.CollisionPair(geometry.getGeometryId(a), geometry.getGeometryId(b))
        )
        names.append(f"{_label(a)} / {_label(b)}")
    return CollisionModel(
        model=model, geometry=geometry, pair_names=tuple(names), floor_z_m=float(floor_z_m)
    )


def _hull(shape: coal.CollisionGeometry) -> coal.CollisionGeometry:
    """Return the convex hull of a mesh (other shapes unchanged).

    A link's hull contains the link, so a clear hull is a clear link (conservative by
    the concave parts, a few millimetres on the UR5's links), and GJK on hulls is about
    15 times faster than triangle-BVH tests on the meshes.
    """
    if isinstance(shape, coal.BVHModelBase):
        points = coal.StdVec_Vec3s()
        for vertex in np.asarray(shape.vertices()):
            points.append(vertex)
        # qhull on the vertices (coal 3.0's BVHModel.buildConvexRepresentation returns a
        # hull whose support function misses contacts with a half-space).
        hull = coal.Convex.convexHull(points, False, None)
        # Collision tests check the bounding box first: it must be computed.
        hull.computeLocalAABB()
        return hull
    return shape


def _label(name: str) -> str:
    return name if name.startswith("stage:") or name == FLOOR_NAME else _link_of(name)


def collisions(
    cm: CollisionModel, x: ArrayLike, data: tuple[pin.Data, pin.GeometryData] | None = None
) -> tuple[str, ...]:
    """Return the colliding pairs ("a / b") at inputs ``x`` (9,) (rad, m); empty if clear.

    ``data`` is ``cm.new_data()`` kept by a caller that checks many configurations.
    """
    xv = np.asarray(x, dtype=np.float64)
    if xv.shape != (N_INPUTS,) or not np.all(np.isfinite(xv)):
        raise ValueError(f"expected 9 finite inputs, got {np.asarray(x).tolist()}")
    model_data, geom_data = data if data is not None else cm.new_data()
    pin.computeCollisions(cm.model, model_data, cm.geometry, geom_data, xv, False)
    return tuple(
        cm.pair_names[k]
        for k, result in enumerate(geom_data.collisionResults)
        if result.isCollision()
    )


def collision_free(cm: CollisionModel, x: ArrayLike) -> NDArray[np.bool_]:
    """Return shape (N,): which configurations (N, 9) are free of collision (stops at the first)."""
    xs = np.atleast_2d(np.asarray(x, dtype=np.float64))
    model_data, geom_data = cm.new_data()
    out = np.empty(xs.shape[0], dtype=bool)
    for i, xi in enumerate(xs):
        out[i] = not pin.computeCollisions(cm.model, model_data, cm.geometry, geom_data, xi, True)
    return out


class CollisionChecker:
    """A collision model with its own pinocchio data, for many checks in one thread.

    Not thread-safe: each thread (the dashboard worker, a dask task) makes its own.
    """

    def __init__(self, cm: CollisionModel) -> None:
        self.model = cm
        self._data = cm.new_data()

    def clear(self, x: NDArray[np.float64]) -> bool:
        """Return True when configuration ``x`` (9,) is free of collision (stops at the first)."""
        data, gdata = self._data
        return not pin.computeCollisions(
            self.model.model, data, self.model.geometry, gdata, np.asarray(x, np.float64), True
        )

    def pairs(self, x: ArrayLike) -> tuple[str, ...]:
        """Return every colliding pair at ``x`` (9,), for reports."""
        return collisions(self.model, x, self._data)
