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
closest points). The materials (one colour per part) are kept.
"""

from __future__ import annotations

import warnings
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.formats.units import M_TO_MM

if TYPE_CHECKING:
    import trimesh
    import yourdfpy

# Triangles each visual part of example-robot-data's UR5 keeps: for each part the fewest
# (tried at 15, 20, 25, 30, 40, 50, 60 and 70 % of its own) that stay within
# ``TOLERANCE_M`` of the original surface, both ways (``surface_deviation``); parts of
# 1000 triangles or fewer are left as they are. 39 762 triangles instead of 95 694.
# ``python -m app.dashboard.meshes`` measures it again (about two minutes).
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


def load_urdf(path: Path, simplify: bool = True) -> yourdfpy.URDF:
    """Return the URDF at ``path`` with its visual meshes, simplified where ``simplify``.

    Args:
        path: The URDF file; ``package://`` mesh paths resolve next to it.
        simplify: Collapse the parts named in ``PART_FACES`` to their triangle counts
            (any other part, e.g. of another URDF, is left as it is).
    """
    import yourdfpy

    with warnings.catch_warnings():
        # yourdfpy + trimesh 5 emit DeprecationWarnings while loading the meshes.
        warnings.simplefilter("ignore", DeprecationWarning)
        urdf = yourdfpy.URDF.load(
            path,
            build_collision_scene_graph=False,
            load_collision_meshes=False,
            filename_handler=partial(yourdfpy.filename_handler_magic, dir=path.parent),
        )
    if simplify and urdf.scene is not None:
        geometry = urdf.scene.geometry
        for name, faces in PART_FACES.items():
            if name in geometry:
                geometry[name] = simplified(geometry[name], faces)
    return urdf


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
    a_to_b = trimesh.proximity.closest_point(b, points_a)[1]
    b_to_a = trimesh.proximity.closest_point(a, points_b)[1]
    return float(max(a_to_b.max(), b_to_a.max()))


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


if __name__ == "__main__":
    from app.dashboard.geometry import ur5_urdf_path

    for part, count in tolerance_table(ur5_urdf_path()).items():
        print(f'    "{part}": {count},')
