"""The UR5's visual meshes, simplified for browsers that render in software.

example-robot-data's UR5 visual meshes hold about 96 000 triangles. A browser without a
GPU driver (headless Chromium, many lab PCs) rasterises every one of them in software
on every frame: with the full meshes, hiding the arm halved the longest block of the
page's main thread while a slider was dragged (``augur bench --dashboard``). Each part
is simplified here by quadric edge collapse (``fast_simplification``) after merging the
duplicate vertices of the COLLADA files (unmerged, the collapse cannot join the
triangles of a surface and moves its borders). ``PART_FACES`` gives each part's
triangles: each part is collapsed only as far as it stays within ``TOLERANCE_M`` of the
original surface both ways (``tests/app/test_meshes.py`` measures it with trimesh's
closest point on each triangle that can be the nearest). The materials (one colour per
part) are kept.

Loading the COLLADA files (pycollada) and simplifying them costs about a second of CPU,
in every process that starts a dashboard and again for every dashboard it builds. The
simplified parts are therefore kept: once per process (``_PARTS``), and on disk beside
the compiled kernels (``kinematics.aot.cache_dir``, ``ur5_meshes_<key>.npz``), keyed by
the URDF, the size and time of each mesh file, this module's source (the table and the
code that applies it) and the libraries' versions. The file holds plain arrays and JSON,
no pickle; one that cannot be read or does not hold what it should is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import threading
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache, partial
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.formats.units import M_TO_MM

if TYPE_CHECKING:
    import trimesh
    import yourdfpy

# Triangles each visual part of example-robot-data's UR5 keeps: for each part the fewest
# (tried at 15, 20, 25, 30, 40, 50, 60 and 70 % of its own) that stay within
# ``TOLERANCE_M`` of the original surface, both ways (``surface_deviation``); parts of
# 1000 triangles or fewer are left as they are. 39 762 triangles instead of 95 694.
# ``python -m app.dashboard.meshes`` measures it again (under a minute).
PART_FACES: dict[str, int] = {
    "base.dae": 538,
    "shoulder.dae": 2027,
    "shoulder.dae_2": 5580,
    "upperarm.dae": 1621,
    "upperarm.dae_2": 4650,
    "upperarm.dae_3": 1621,
    "upperarm.dae_5": 734,
    "upperarm.dae_6": 4650,
    "forearm.dae": 4276,
    "forearm.dae_2": 674,
    "forearm.dae_3": 1024,
    "wrist1.dae_1": 462,
    "wrist1.dae_2": 4276,
    "wrist2.dae_1": 462,
    "wrist2.dae_2": 4276,
}
# The simplified surface stays within this of the original (and the original within it
# of the simplified): under a pixel for the 1.5 m the default view spans in 1920 pixels.
TOLERANCE_M = 0.5e-3
_FRACTIONS = (0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7)
_SMALL_PART = 1000


def load_urdf(path: Path, simplify: bool = True, cached: bool = True) -> yourdfpy.URDF:
    """Return the URDF at ``path`` with its visual meshes, simplified where ``simplify``.

    The simplified parts come from this process's or the disk's cache where they are
    kept (the module's docstring), else from the files, and are then kept. Each call
    returns a URDF of its own (its configuration is its own), with meshes of its own.

    Args:
        path: The URDF file; ``package://`` mesh paths resolve next to it.
        simplify: Collapse the parts named in ``PART_FACES`` to their triangle counts
            (any other part, e.g. of another URDF, is left as it is).
        cached: Use and fill the caches; False reads and simplifies the files, always.
    """
    if not simplify or not cached:
        urdf = _read_urdf(path, load_meshes=True)
        if simplify:
            _simplify_scene(urdf)
        return urdf
    key = cache_key(path)
    with _PARTS_LOCK:
        parts = _PARTS.get(key)
    if parts is None:
        file = cache_file(key)
        parts = read_parts(file)
        if parts is None:
            urdf = _read_urdf(path, load_meshes=True)
            _simplify_scene(urdf)
            parts = parts_of(urdf)
            if parts is not None:
                write_parts(file, parts)
                with _PARTS_LOCK:
                    _PARTS[key] = parts
            return urdf
        with _PARTS_LOCK:
            _PARTS[key] = parts
    urdf = _read_urdf(path, load_meshes=False)
    for part in parts:
        urdf.scene.add_geometry(
            part.mesh(),
            node_name=part.name,
            geom_name=part.name,
            parent_node_name=part.parent,
            transform=part.transform.copy(),
        )
    return urdf


def _read_urdf(path: Path, load_meshes: bool) -> yourdfpy.URDF:
    """Return yourdfpy's URDF at ``path``, with its visual meshes read where ``load_meshes``."""
    import yourdfpy

    with warnings.catch_warnings():
        # yourdfpy + trimesh 5 emit DeprecationWarnings while loading the meshes.
        warnings.simplefilter("ignore", DeprecationWarning)
        return yourdfpy.URDF.load(
            path,
            load_meshes=load_meshes,
            build_collision_scene_graph=False,
            load_collision_meshes=False,
            filename_handler=partial(yourdfpy.filename_handler_magic, dir=path.parent),
        )


def _simplify_scene(urdf: yourdfpy.URDF) -> None:
    """Collapse the parts of ``urdf``'s scene named in ``PART_FACES`` (in place)."""
    if urdf.scene is None:
        return
    geometry = urdf.scene.geometry
    for name, faces in PART_FACES.items():
        if name in geometry:
            geometry[name] = simplified(geometry[name], faces)


def simplified(mesh: trimesh.Trimesh, faces: int) -> trimesh.Trimesh:
    """Return ``mesh`` collapsed to about ``faces`` triangles, with its material.

    A mesh already that small comes back unchanged.
    """
    import fast_simplification
    import trimesh

    if len(mesh.faces) <= faces:
        return mesh
    merged = mesh.copy()
    merged.merge_vertices(merge_tex=True, merge_norm=True)
    # In mm, not m: fast_simplification's collapse threshold is an absolute error, and at
    # the errors of metre coordinates (10^6 times smaller) the edges of a part collapse in
    # no useful order (a wrist part came 2.7 mm off its surface in m, 0.12 mm in mm).
    points, triangles = fast_simplification.simplify(
        np.asarray(merged.vertices) * M_TO_MM,
        np.asarray(merged.faces),
        target_count=faces,
    )
    # No normals: viser sends the mesh as GLB without them, and the browser shades it
    # flat, as it does the original meshes.
    source = mesh.visual
    visual: trimesh.visual.TextureVisuals | trimesh.visual.ColorVisuals | None = None
    if isinstance(source, trimesh.visual.TextureVisuals):
        visual = trimesh.visual.TextureVisuals(material=source.material)
    elif isinstance(source, trimesh.visual.ColorVisuals):
        visual = trimesh.visual.ColorVisuals(face_colors=source.main_color)
    return trimesh.Trimesh(points / M_TO_MM, triangles, visual=visual, process=False)


def surface_deviation(a: trimesh.Trimesh, b: trimesh.Trimesh, samples: int = 4000) -> float:
    """Return the largest distance (m) of ``samples`` points of either surface to the other.

    A sampled, two-sided Hausdorff distance; the samples are seeded (the same every run).
    """
    import trimesh

    points_a, _ = trimesh.sample.sample_surface(a, samples, seed=0)
    points_b, _ = trimesh.sample.sample_surface(b, samples, seed=0)
    return float(max(distance_to(b, points_a).max(), distance_to(a, points_b).max()))


def distance_to(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Return the distance (m) of each of ``points`` (shape (n, 3)) to ``mesh``'s surface.

    Exact: the least distance to any triangle, each by trimesh's closest point on a
    triangle, over the triangles that can be closest. ``trimesh.proximity.closest_point``
    found those with an r-tree, built and queried from Python, three times slower here
    (this measure is most of ``tests/app/test_meshes.py`` and of ``tolerance_table``);
    it also returned, for a few points, a distance longer than its own nearest candidate's.
    """
    from scipy.spatial import cKDTree

    triangles = mesh.triangles.view(np.ndarray)
    centre = triangles.mean(axis=1)
    # Every point of a triangle lies within ``radius`` of its centre.
    radius = np.sqrt(((triangles - centre[:, None]) ** 2).sum(axis=2).max(axis=1))
    # An upper bound for each point: its distance to the triangles of the 4 nearest centres.
    nearest = cKDTree(centre).query(points, min(4, len(triangles)))[1].reshape(len(points), -1)
    rows = np.repeat(np.arange(len(points)), nearest.shape[1])
    best = _least_squared(triangles, points, rows, nearest.ravel(), np.full(len(points), np.inf))
    bound = np.sqrt(best) * (1 + 1e-9) + 1e-12
    # A triangle can be closer only where its centre is within bound + radius of the point:
    # the 90 % of smaller triangles found by a k-d tree of their centres, the larger ones
    # (long slivers of the CAD meshes, which would widen every search) by their boxes.
    cut = np.quantile(radius, 0.9)
    small, large = np.flatnonzero(radius <= cut), np.flatnonzero(radius > cut)
    found = cKDTree(centre[small]).query_ball_point(points, bound + cut)
    rows = np.repeat(np.arange(len(points)), [len(f) for f in found])
    faces = small[np.concatenate(found).astype(np.intp)] if len(rows) else rows
    close = np.linalg.norm(points[rows] - centre[faces], axis=1) - radius[faces] <= bound[rows]
    best = _least_squared(triangles, points, rows[close], faces[close], best)
    low, high = triangles[large].min(axis=1), triangles[large].max(axis=1)
    for start in range(0, len(points), 256):  # 256 points at a time: bounded memory
        chunk = points[start : start + 256, None]
        gap = np.maximum(low - chunk, 0.0) + np.maximum(chunk - high, 0.0)
        box = np.einsum("ijk,ijk->ij", gap, gap) <= bound[start : start + 256, None] ** 2
        near, face = np.nonzero(box)
        best = _least_squared(triangles, points, near + start, large[face], best)
    return np.sqrt(best)


def _least_squared(
    triangles: np.ndarray, points: np.ndarray, rows: np.ndarray, faces: np.ndarray, best: np.ndarray
) -> np.ndarray:
    """Lower ``best`` (in place, and return it), per point, to its squared distance to
    each pair's triangle: pair i is point ``rows[i]`` and triangle ``faces[i]``."""
    from trimesh.triangles import closest_point

    if len(rows):
        offset = points[rows] - closest_point(triangles[faces], points[rows])
        np.minimum.at(best, rows, np.einsum("ij,ij->i", offset, offset))
    return best


def tolerance_table(path: Path, tolerance_m: float = TOLERANCE_M) -> dict[str, int]:
    """Return, per part of more than 1000 triangles, the fewest that keep ``tolerance_m``."""
    urdf = load_urdf(path, simplify=False)
    table = {}
    for name, mesh in urdf.scene.geometry.items():
        if len(mesh.faces) <= _SMALL_PART:
            continue
        for fraction in _FRACTIONS:
            candidate = simplified(mesh, int(len(mesh.faces) * fraction))
            if surface_deviation(mesh, candidate) <= tolerance_m:
                table[name] = len(candidate.faces)
                break
    return table


# --- the cache of the simplified parts ------------------------------------------------

# Bump when the file's layout changes: an older file is then simply not found.
_CACHE_FORMAT = 1
_CACHE_PREFIX = "ur5_meshes_"
# Libraries whose versions decide what a load and a simplification produce.
_LIBRARIES = ("numpy", "trimesh", "yourdfpy", "pycollada", "fast-simplification")
_PARTS: dict[str, tuple[Part, ...]] = {}
_PARTS_LOCK = threading.Lock()


@dataclass(frozen=True)
class Part:
    """One visual mesh of a URDF's scene, as plain data: what ``load_urdf`` puts back.

    Attributes:
        name: Its geometry's name and its node's (yourdfpy gives both the same name).
        parent: The link frame it hangs from.
        transform: Shape (4, 4), its place in that frame (the visual's origin).
        vertices: Shape (n, 3), m.
        faces: Shape (m, 3), vertex indices.
        normals: Shape (n, 3), the vertex normals the mesh carried, or None: viser's GLB
            holds them only where the mesh has them.
        material: The ``trimesh.visual.material.PBRMaterial`` fields.
        metadata: The mesh's metadata.
    """

    name: str
    parent: str
    transform: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    material: dict[str, Any]
    metadata: dict[str, Any]

    def mesh(self) -> trimesh.Trimesh:
        """Return a new mesh of this part (arrays of its own, as read from its file)."""
        import trimesh
        from trimesh.visual.material import PBRMaterial

        extra = {} if self.normals is None else {"vertex_normals": self.normals.copy()}
        return trimesh.Trimesh(
            self.vertices.copy(),
            self.faces.copy(),
            visual=trimesh.visual.TextureVisuals(material=PBRMaterial(**_material(self.material))),
            metadata=json.loads(json.dumps(self.metadata)),
            process=False,
            **extra,
        )


def cache_key(path: Path) -> str:
    """Return the key of ``path``'s simplified parts: what decides them, hashed.

    Reads the URDF and the mesh files' size and time only (no yourdfpy: a dashboard
    whose parts are kept imports no URDF library).
    """
    digest = hashlib.sha256(f"{_CACHE_FORMAT} {path.resolve()}".encode())
    digest.update(path.read_bytes())
    for name in sorted(set(_mesh_names(path))):
        mesh = mesh_file(name, path.parent)
        stat = mesh.stat() if mesh.is_file() else None
        found = "missing" if stat is None else f"{stat.st_size} {stat.st_mtime_ns}"
        digest.update(f"{name} {mesh} {found}".encode())
    digest.update(_own_source())
    digest.update(json.dumps(PART_FACES, sort_keys=True).encode())  # also when set at run time
    digest.update(" ".join(_version(lib) for lib in _LIBRARIES).encode())
    return digest.hexdigest()[:20]


def cache_file(key: str) -> Path:
    """Return the file that keeps the simplified parts of ``key``."""
    from kinematics.aot import cache_dir

    return cache_dir() / f"{_CACHE_PREFIX}{key}.npz"


def mesh_file(name: str, folder: Path) -> Path:
    """Return the file a URDF in ``folder`` names ``name`` (``package://`` or relative).

    The file yourdfpy's ``filename_handler_magic`` finds for the URDFs here: ``name``
    (less ``package://``, or ``file://``) below ``folder`` or one of its parents, taking
    the path whole, then without its first part, and so on; ``name`` as it is where
    none exists.
    """
    relative = name
    for prefix in ("package://", "file://"):
        if relative.startswith(prefix):
            relative = relative[len(prefix) :]
    parts = Path(relative).parts
    if Path(relative).is_absolute():
        return Path(relative)
    for base in (folder, *folder.parents):
        for start in range(len(parts)):
            candidate = base.joinpath(*parts[start:])
            if candidate.is_file():
                return candidate
    return Path(name)


def _mesh_names(path: Path) -> list[str]:
    return [m.get("filename", "") for m in ET.parse(path).getroot().iter("mesh")]


@cache
def _own_source() -> bytes:
    return Path(__file__).read_bytes()


@cache
def _version(library: str) -> str:
    try:
        return f"{library}={metadata.version(library)}"
    except metadata.PackageNotFoundError:
        return f"{library}=absent"


def parts_of(urdf: yourdfpy.URDF) -> tuple[Part, ...] | None:
    """Return the visual meshes of ``urdf``'s scene as parts; None where one is not plain.

    Plain: a triangle mesh on one node of its own name, with a PBR material of numbers
    and no texture. Anything else (another URDF's textures, say) is not kept.
    """
    import trimesh
    from trimesh.visual.material import PBRMaterial

    scene = urdf.scene
    if scene is None:
        return None
    forest = scene.graph.transforms
    parts = []
    for name, mesh in scene.geometry.items():
        nodes = [n for n, data in forest.node_data.items() if data.get("geometry") == name]
        visual = getattr(mesh, "visual", None)
        if (
            nodes != [name]
            or not isinstance(mesh, trimesh.Trimesh)
            or not isinstance(visual, trimesh.visual.TextureVisuals)
            or visual.uv is not None
            or not isinstance(visual.material, PBRMaterial)
        ):
            return None
        material = _plain(visual.material._data)
        metadata = _plain(dict(mesh.metadata))
        if material is None or metadata is None:
            return None
        parent = forest.parents[name]
        edge = forest.edge_data[(parent, name)]
        if edge.get("metadata") is not None:
            return None
        normals = mesh._cache.cache.get("vertex_normals")
        parts.append(
            Part(
                name=str(name),
                parent=str(parent),
                transform=np.array(edge["matrix"], dtype=np.float64),
                vertices=np.array(mesh.vertices, dtype=np.float64),
                faces=np.array(mesh.faces, dtype=np.int64),
                normals=None if normals is None else np.array(normals, dtype=np.float64),
                material=material,
                metadata=metadata,
            )
        )
    return tuple(parts)


def _plain(data: dict[str, Any]) -> dict[str, Any] | None:
    """Return ``data`` as JSON values (arrays as ``{"array", "dtype"}``), None if it cannot be."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
            out[key] = {"array": value.tolist(), "dtype": value.dtype.str}
        elif value is None or isinstance(value, (bool, int, float, str)):
            out[key] = value
        else:
            return None
    return out


def _material(plain: dict[str, Any]) -> dict[str, Any]:
    """Return the PBRMaterial arguments of a ``_plain`` dict: its arrays back as arrays."""
    return {
        key: np.array(value["array"], dtype=value["dtype"]) if isinstance(value, dict) else value
        for key, value in plain.items()
    }


def write_parts(file: Path, parts: tuple[Part, ...]) -> None:
    """Keep ``parts`` in ``file``: written beside it and renamed, so a reader sees all or none.

    A folder that cannot be written leaves the parts uncached (the next process loads
    the files again); nothing is raised.
    """
    arrays: dict[str, np.ndarray] = {}
    index = []
    for i, part in enumerate(parts):
        arrays[f"transform{i}"] = part.transform
        arrays[f"vertices{i}"] = part.vertices
        arrays[f"faces{i}"] = part.faces
        if part.normals is not None:
            arrays[f"normals{i}"] = part.normals
        index.append(
            {
                "name": part.name,
                "parent": part.parent,
                "normals": part.normals is not None,
                "material": part.material,
                "metadata": part.metadata,
            }
        )
    arrays["index"] = np.array(json.dumps({"format": _CACHE_FORMAT, "parts": index}))
    save_arrays(file, arrays)


def save_arrays(file: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``file`` (``.npz``) beside it, then rename: a reader sees all or none.

    A folder that cannot be written leaves nothing (the cache is only lost); nothing is
    raised.
    """
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=file.parent, prefix=file.name, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as out:
                np.savez(out, **arrays)  # type: ignore[arg-type]
            os.replace(temporary, file)
        finally:
            if os.path.exists(temporary):
                os.unlink(temporary)
    except OSError:
        pass


def read_parts(file: Path) -> tuple[Part, ...] | None:
    """Return the parts kept in ``file``; None where it is missing or not what it should be."""
    try:
        with np.load(file, allow_pickle=False) as data:
            index = json.loads(str(data["index"]))
            if index["format"] != _CACHE_FORMAT:
                return None
            parts = []
            for i, entry in enumerate(index["parts"]):
                part = Part(
                    name=str(entry["name"]),
                    parent=str(entry["parent"]),
                    transform=data[f"transform{i}"],
                    vertices=data[f"vertices{i}"],
                    faces=data[f"faces{i}"],
                    normals=data[f"normals{i}"] if entry["normals"] else None,
                    material=dict(entry["material"]),
                    metadata=dict(entry["metadata"]),
                )
                _check(part)
                _material(part.material)  # arrays that cannot be rebuilt fail here
                parts.append(part)
    except Exception:  # missing, truncated, not a zip, bad JSON, wrong shapes: rebuild
        return None
    return tuple(parts)


def _check(part: Part) -> None:
    """Raise ValueError unless ``part``'s arrays have the shapes and types of a mesh."""
    n = len(part.vertices)
    if not (
        part.transform.shape == (4, 4)
        and part.transform.dtype == np.float64
        and part.vertices.ndim == 2
        and part.vertices.shape[1] == 3
        and part.vertices.dtype == np.float64
        and part.faces.ndim == 2
        and part.faces.shape[1] == 3
        and part.faces.dtype == np.int64
        and (part.faces.size == 0 or (part.faces.min() >= 0 and part.faces.max() < n))
        and (part.normals is None or part.normals.shape == part.vertices.shape)
        and np.isfinite(part.vertices).all()
        and np.isfinite(part.transform).all()
    ):
        raise ValueError(f"cached part {part.name!r} is not a mesh")


if __name__ == "__main__":
    from app.dashboard.geometry import ur5_urdf_path

    for part, count in tolerance_table(ur5_urdf_path()).items():
        print(f'    "{part}": {count},')
