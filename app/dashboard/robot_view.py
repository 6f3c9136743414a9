"""The UR5 in the 3-D view from kept GLB parts and joint frames: no URDF library at a start.

viser's ``ViserUrdf`` draws a URDF from yourdfpy's model, and yourdfpy imports trimesh
(with scipy.spatial): 0.5-0.8 s of CPU in every process that starts a dashboard, before
the browser is sent anything. ``ViserUrdf`` also exports every visual mesh to GLB again
for each dashboard (0.1 s), and poses the arm through yourdfpy's scene graph.

What it sends is fixed by the URDF: a frame per joint, named by the path of links from
the base and posed by the joint's origin times its motion, and one GLB per visual mesh,
placed in its link. ``RobotView`` sends the same, in the same order, from ``ViewData``:
each joint's origin, axis and kind, and the GLB bytes. The data are built once per
machine from the simplified URDF (``app.dashboard.meshes``, where yourdfpy and trimesh
are imported) and kept once per process and on disk beside the simplified parts
(``ur5_view_<key>.npz``: plain arrays and JSON, no pickle; written atomically; one that
cannot be read, or does not hold what it should, is built again; an unwritable folder
only costs the cache). The key is that of the simplified parts (the URDF, its mesh
files, the triangle table, the libraries' versions) and this module's source.
``tests/app/test_robot_view.py`` checks that a ``RobotView`` sends what ``ViserUrdf``
sends, to the byte, and poses every frame as it does.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import threading
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from viser import transforms

from app.dashboard import meshes

if TYPE_CHECKING:
    import viser
    import yourdfpy

# Bump when the file's layout changes: an older file is then simply not found.
_FORMAT = 1
_PREFIX = "ur5_view_"
_MOVING = ("revolute", "continuous", "prismatic")
_VIEWS: dict[str, ViewData] = {}
_VIEWS_LOCK = threading.Lock()


@dataclass(frozen=True)
class JointFrame:
    """One joint of the URDF as the view poses it: its child link's frame in its parent's.

    Attributes:
        node: The frame's scene node, below the visual root (``base_link/shoulder_link``).
        origin: Shape (4, 4), the joint's origin in the parent link.
        axis: Shape (3,), its axis (unit) in the joint frame.
        kind: ``fixed`` or one of ``_MOVING``.
        index: Its value's index in a configuration; -1 for a fixed joint.
    """

    node: str
    origin: NDArray[np.float64]
    axis: NDArray[np.float64]
    kind: str
    index: int

    def transform(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return shape (4, 4): the child link in the parent link at configuration ``q``.

        yourdfpy's forward kinematics of one joint: the origin times a rotation about the
        axis (trimesh's ``rotation_matrix``, the same arithmetic) or a translation along it.
        """
        if self.kind == "fixed":
            return self.origin
        value = float(q[self.index])
        motion = np.eye(4)
        if self.kind == "prismatic":
            motion[:3, 3] = value * self.axis
        else:
            sin, cos = math.sin(value), math.cos(value)
            motion[:3, :3] = np.diag([cos, cos, cos]) + np.outer(self.axis, self.axis) * (1 - cos)
            x, y, z = self.axis * sin
            motion[:3, :3] += np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        return self.origin @ motion


@dataclass(frozen=True)
class ViewData:
    """What a URDF's view sends: its joint frames, then its visual meshes as GLB.

    Attributes:
        joints: In ``ViserUrdf``'s order (the URDF's joints).
        meshes: (node below the visual root, GLB bytes) per visual mesh, in its order.
        dof: Values in a configuration (the actuated joints).
    """

    joints: tuple[JointFrame, ...]
    meshes: tuple[tuple[str, bytes], ...]
    dof: int


class RobotView:
    """A URDF drawn in a viser scene from ``ViewData``, as ``ViserUrdf`` draws it.

    Args:
        server: The viser server (all browsers see the arm).
        data: The URDF's joint frames and meshes (``load_view``).
        root_node_name: The scene node the arm hangs from; the meshes and frames go
            below ``<root>/visual``, as ``ViserUrdf`` puts them.
    """

    def __init__(self, server: viser.ViserServer, data: ViewData, root_node_name: str) -> None:
        scene = server.scene
        self._data = data
        visual = f"{root_node_name}/visual".replace("//", "/")
        self._root = scene.add_frame(visual, show_axes=False)
        self._frames = [
            scene.add_frame(f"{visual}/{joint.node}", show_axes=False) for joint in data.joints
        ]
        for node, glb in data.meshes:
            scene.add_glb(f"{visual}/{node}", glb)

    @property
    def show_visual(self) -> bool:
        """Whether the arm's meshes are shown."""
        return bool(self._root.visible)

    @show_visual.setter
    def show_visual(self, visible: bool) -> None:
        self._root.visible = visible

    def update_cfg(self, configuration: NDArray[np.float64]) -> None:
        """Pose the arm at ``configuration`` (one value per actuated joint: rad, m).

        Raises:
            ValueError: for a configuration of another length.
        """
        q = np.asarray(configuration, dtype=np.float64)
        if q.shape != (self._data.dof,):
            raise ValueError(f"the arm takes {self._data.dof} joint values, got shape {q.shape}")
        for joint, frame in zip(self._data.joints, self._frames, strict=True):
            matrix = joint.transform(q)
            frame.wxyz = transforms.SO3.from_matrix(matrix[:3, :3]).wxyz
            frame.position = matrix[:3, 3]


def load_view(path: Path) -> ViewData:
    """Return the view data of the simplified URDF at ``path``: kept, else built and kept.

    Raises:
        ValueError: for a URDF the view cannot pose (a mimic, floating or planar joint).
    """
    key = view_key(path)
    with _VIEWS_LOCK:
        data = _VIEWS.get(key)
    if data is None:
        file = view_file(key)
        data = read_view(file)
        if data is None:
            data = view_of(meshes.load_urdf(path))
            write_view(file, data)
        with _VIEWS_LOCK:
            _VIEWS[key] = data
    return data


def view_key(path: Path) -> str:
    """Return the key of ``path``'s view: the simplified parts' key and this module's source."""
    digest = hashlib.sha256(f"{_FORMAT} {meshes.cache_key(path)}".encode())
    digest.update(_own_source())
    return digest.hexdigest()[:20]


def view_file(key: str) -> Path:
    """Return the file that keeps the view of ``key`` (beside the simplified parts)."""
    return meshes.cache_file(key).with_name(f"{_PREFIX}{key}.npz")


@cache
def _own_source() -> bytes:
    return Path(__file__).read_bytes()


def view_of(urdf: yourdfpy.URDF) -> ViewData:
    """Return what ``ViserUrdf`` would send of ``urdf``'s visual scene (built with trimesh).

    Raises:
        ValueError: naming a joint the view cannot pose, or where the URDF has no meshes.
    """
    scene = urdf.scene
    if scene is None:
        raise ValueError("the URDF has no visual meshes to draw")
    joints = []
    for joint in urdf.joint_map.values():
        if joint.mimic is not None or joint.type not in ("fixed", *_MOVING):
            raise ValueError(f"joint {joint.name!r} ({joint.type}) cannot be drawn")
        moving = joint.type in _MOVING
        axis = np.asarray(joint.axis if moving else (1.0, 0.0, 0.0), dtype=np.float64)
        joints.append(
            JointFrame(
                node=_node(scene, joint.child),
                origin=np.eye(4) if joint.origin is None else np.array(joint.origin, np.float64),
                axis=axis / np.linalg.norm(axis),
                kind=joint.type,
                index=urdf.actuated_joint_names.index(joint.name) if moving else -1,
            )
        )
    placed = []
    for name, mesh in scene.geometry.items():
        # As ViserUrdf places a mesh: scaled (by 1) and moved into its link, then exported.
        mesh = mesh.copy()
        mesh.apply_scale(1.0)
        mesh.apply_transform(urdf.get_transform(name, scene.graph.transforms.parents[name]))
        with io.BytesIO() as buffer:
            mesh.export(buffer, file_type="glb")
            placed.append((_node(scene, name), buffer.getvalue()))
    return ViewData(tuple(joints), tuple(placed), len(urdf.actuated_joint_names))


def _node(scene: object, frame: str) -> str:
    """Return ``frame``'s node name: the links from the base to it, joined by ``/``."""
    graph = scene.graph  # type: ignore[attr-defined]
    names = []
    while frame != graph.base_frame:
        names.append(frame)
        frame = graph.transforms.parents[frame]
    return "/".join(reversed(names))


def write_view(file: Path, data: ViewData) -> None:
    """Keep ``data`` in ``file``: written beside it and renamed, so a reader sees all or none.

    A folder that cannot be written leaves the view uncached; nothing is raised.
    """
    arrays: dict[str, NDArray[np.generic]] = {}
    for i, joint in enumerate(data.joints):
        arrays[f"origin{i}"] = joint.origin
        arrays[f"axis{i}"] = joint.axis
    for i, (_, glb) in enumerate(data.meshes):
        arrays[f"glb{i}"] = np.frombuffer(glb, dtype=np.uint8)
    index = {
        "format": _FORMAT,
        "dof": data.dof,
        "joints": [{"node": j.node, "kind": j.kind, "index": j.index} for j in data.joints],
        "meshes": [node for node, _ in data.meshes],
    }
    arrays["index"] = np.array(json.dumps(index))
    meshes.save_arrays(file, arrays)


def read_view(file: Path) -> ViewData | None:
    """Return the view kept in ``file``; None where it is missing or not what it should be."""
    try:
        with np.load(file, allow_pickle=False) as data:
            index = json.loads(str(data["index"]))
            if index["format"] != _FORMAT:
                return None
            dof = int(index["dof"])
            joints = tuple(
                _checked_joint(
                    JointFrame(
                        node=str(entry["node"]),
                        origin=data[f"origin{i}"],
                        axis=data[f"axis{i}"],
                        kind=str(entry["kind"]),
                        index=int(entry["index"]),
                    ),
                    dof,
                )
                for i, entry in enumerate(index["joints"])
            )
            placed = tuple(
                (str(node), _checked_glb(data[f"glb{i}"], str(node)))
                for i, node in enumerate(index["meshes"])
            )
    except Exception:  # missing, truncated, not a zip, bad JSON, wrong shapes: build again
        return None
    return ViewData(joints, placed, dof)


def _checked_joint(joint: JointFrame, dof: int) -> JointFrame:
    """Return ``joint``; raise ValueError unless its arrays and index are those of a joint."""
    moving = joint.kind in _MOVING
    if not (
        joint.origin.shape == (4, 4)
        and joint.origin.dtype == np.float64
        and joint.axis.shape == (3,)
        and joint.axis.dtype == np.float64
        and np.isfinite(joint.origin).all()
        and np.isfinite(joint.axis).all()
        and abs(float(np.linalg.norm(joint.axis)) - 1.0) < 1e-9
        and (joint.kind == "fixed" or moving)
        and ((0 <= joint.index < dof) if moving else joint.index == -1)
        and joint.node
    ):
        raise ValueError(f"cached joint frame {joint.node!r} is not a joint")
    return joint


def _checked_glb(array: NDArray[np.generic], node: str) -> bytes:
    """Return the GLB bytes of ``array``; raise ValueError unless they start as a GLB does."""
    glb = array.tobytes()
    if array.dtype != np.uint8 or array.ndim != 1 or glb[:4] != b"glTF" or not node:
        raise ValueError(f"cached mesh {node!r} is not a GLB")
    return glb
