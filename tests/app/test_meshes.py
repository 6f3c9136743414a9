"""The simplified UR5 meshes stay on the original surface and keep their colours."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.dashboard import meshes
from app.dashboard.geometry import ur5_urdf_path

# One module on one xdist worker: its fresh loads (0.3 s of CPU to read the COLLADA files,
# 0.2 s to simplify them) are made once, not once per worker that runs one of its tests.
pytestmark = pytest.mark.xdist_group("meshes")


@dataclass(frozen=True)
class Fresh:
    """A load straight from the files (``cached=False``), made once for the module.

    ``parts`` and ``seen`` are taken from it before any test touches it; the tests that
    compare a cached load with a fresh one compare with ``seen``.
    """

    urdf: Any
    parts: tuple[meshes.Part, ...]
    seen: dict[str, Any]


@pytest.fixture(scope="module")
def fresh() -> Fresh:
    # Fresh from the files: the table must hold for what the simplification makes, not
    # for a cache (whose loads are compared with this one below).
    urdf = meshes.load_urdf(ur5_urdf_path(), cached=False)
    parts = meshes.parts_of(urdf)
    assert parts is not None
    return Fresh(urdf, parts, _seen(urdf))


@pytest.fixture(scope="module")
def both(fresh: Fresh) -> tuple[object, object]:
    return meshes.load_urdf(ur5_urdf_path(), simplify=False), fresh.urdf


def test_every_simplified_part_stays_within_the_tolerance_of_the_original(both) -> None:
    full, light = both
    for name in meshes.PART_FACES:
        original, simple = full.scene.geometry[name], light.scene.geometry[name]
        assert len(simple.faces) < len(original.faces), name
        # Sampled two-sided distance, measured by trimesh's closest point on a triangle:
        # 400 seeded points each way (the table was chosen at 4000; this keeps the test
        # short).
        deviation = meshes.surface_deviation(original, simple, samples=400)
        assert deviation <= meshes.TOLERANCE_M, f"{name}: {deviation * 1e3:.2f} mm"


def test_the_distance_to_a_surface_is_the_least_over_every_triangle(both) -> None:
    # ``surface_deviation`` searches only the triangles that can be closest: compared here
    # with trimesh's closest point on every triangle, for points on the other surface (as
    # the measure uses them) and off it (2 and 20 mm), both ways, on a part with long slivers.
    import trimesh

    full, light = both
    rng = np.random.default_rng(0)
    for mesh, other in [(full, light), (light, full)]:
        target, source = mesh.scene.geometry["base.dae"], other.scene.geometry["base.dae"]
        on, _ = trimesh.sample.sample_surface(source, 40, seed=1)
        off = [on + rng.normal(scale=scale, size=on.shape) for scale in (2e-3, 20e-3)]
        points = np.concatenate([on, *off])
        triangles = np.repeat(target.triangles[None], len(points), axis=0).reshape(-1, 3, 3)
        every = np.repeat(points, len(target.faces), axis=0)
        least = np.linalg.norm(every - trimesh.triangles.closest_point(triangles, every), axis=1)
        # To rounding (a norm here, a squared sum there): a missed closest triangle would
        # be off by a part of its distance, not by 1e-16 of it.
        np.testing.assert_allclose(
            meshes.distance_to(target, points),
            least.reshape(len(points), -1).min(axis=1),
            rtol=1e-12,
            atol=0.0,
        )


def test_the_arm_keeps_its_parts_and_colours_with_under_half_the_triangles(both) -> None:
    full, light = both
    assert set(full.scene.geometry) == set(light.scene.geometry)
    total_full = sum(len(m.faces) for m in full.scene.geometry.values())
    total_light = sum(len(m.faces) for m in light.scene.geometry.values())
    assert total_light < 0.45 * total_full
    for name, mesh in full.scene.geometry.items():
        simple = light.scene.geometry[name]
        assert list(simple.visual.material.main_color) == list(mesh.visual.material.main_color)
        # Same place: the bounding boxes agree to the tolerance.
        assert abs(simple.bounds - mesh.bounds).max() <= meshes.TOLERANCE_M, name


def test_a_part_not_in_the_table_is_left_as_it_is(both) -> None:
    full, light = both
    untouched = set(full.scene.geometry) - set(meshes.PART_FACES)
    assert untouched  # the small parts (caps, rings)
    for name in untouched:
        assert len(light.scene.geometry[name].faces) == len(full.scene.geometry[name].faces)


def _sent(urdf) -> dict[str, bytes]:
    """The GLB bytes of each part as viser's ``ViserUrdf`` sends them (placed in its link)."""
    import io

    out = {}
    for name, mesh in urdf.scene.geometry.items():
        placed = mesh.copy()
        placed.apply_scale(1.0)
        placed.apply_transform(urdf.get_transform(name, urdf.scene.graph.transforms.parents[name]))
        buffer = io.BytesIO()
        placed.export(buffer, file_type="glb")
        out[name] = buffer.getvalue()
    return out


def _seen(urdf) -> dict[str, Any]:
    """What ``_same_scene`` compares of ``urdf``: its parts, graph, GLB bytes and a pose."""
    q = np.radians([10.0, -80.0, 60.0, -30.0, 70.0, 20.0])
    urdf.update_cfg(q)
    tool = urdf.get_transform("tool0", "base_link").copy()
    urdf.update_cfg(np.zeros(6))  # back to where a load leaves it
    return {
        "names": list(urdf.scene.geometry),
        "vertices": {n: np.array(m.vertices) for n, m in urdf.scene.geometry.items()},
        "faces": {n: np.array(m.faces) for n, m in urdf.scene.geometry.items()},
        "edges": sorted(urdf.scene.graph.to_edgelist(), key=str),
        "sent": _sent(urdf),
        "tool": tool,
    }


def _same_scene(fresh: dict[str, Any], b) -> None:
    """Check that the URDF ``b`` is the one whose ``_seen`` is ``fresh``."""
    other = _seen(b)
    assert other["names"] == fresh["names"]  # also in the same order
    for name in fresh["names"]:
        np.testing.assert_array_equal(fresh["vertices"][name], other["vertices"][name], name)
        np.testing.assert_array_equal(fresh["faces"][name], other["faces"][name], name)
    assert other["edges"] == fresh["edges"]
    assert other["sent"] == fresh["sent"]  # what the browsers get, to the byte (materials, normals)
    np.testing.assert_array_equal(other["tool"], fresh["tool"])


@pytest.fixture
def empty_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty cache folder, and no parts kept in this process."""
    monkeypatch.setenv("AUGUR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(meshes, "_PARTS", {})
    return tmp_path


def test_a_cached_load_gives_the_meshes_of_a_fresh_one(empty_cache: Path, fresh: Fresh) -> None:
    path = ur5_urdf_path()
    first = meshes.load_urdf(path)  # from the files, then kept in this process and on disk
    (file,) = empty_cache.glob("ur5_meshes_*.npz")
    assert file == meshes.cache_file(meshes.cache_key(path))
    in_process = meshes.load_urdf(path)
    meshes._PARTS.clear()
    from_disk = meshes.load_urdf(path)
    for urdf in (first, in_process, from_disk):
        _same_scene(fresh.seen, urdf)
    # Each call has meshes and a configuration of its own.
    assert in_process.scene.geometry["base.dae"] is not from_disk.scene.geometry["base.dae"]
    in_process.update_cfg(np.radians([30.0, -45.0, 0.0, 0.0, 0.0, 0.0]))
    assert not np.array_equal(
        in_process.get_transform("tool0", "base_link"),
        from_disk.get_transform("tool0", "base_link"),
    )


DAMAGES = ["garbage", "truncated", "bad index", "bad faces"]


def _damaged_cache_file(fresh: Fresh, damage: str) -> Path:
    """Write the cache file a load from the files writes (what the test above checks it
    writes), damage it by ``damage`` (one of ``DAMAGES``) and return it."""
    file = meshes.cache_file(meshes.cache_key(ur5_urdf_path()))
    meshes.write_parts(file, fresh.parts)
    assert meshes.read_parts(file) is not None
    good = file.read_bytes()
    if damage == "garbage":
        file.write_bytes(b"not a cache file")
    elif damage == "truncated":
        file.write_bytes(good[: len(good) // 2])
    else:
        with np.load(file) as data:
            arrays = {name: data[name] for name in data.files}
        if damage == "bad index":
            arrays["index"] = np.array('{"format": 1, "parts": [{"name": 3}]}')
        else:
            arrays["faces0"] = arrays["faces0"] + len(arrays["vertices0"])  # out of range
        with file.open("wb") as out:
            np.savez(out, **arrays)
    return file


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_cache_file_reads_as_none(empty_cache: Path, fresh: Fresh, damage: str) -> None:
    assert meshes.read_parts(_damaged_cache_file(fresh, damage)) is None


def test_a_damaged_cache_file_is_rebuilt(empty_cache: Path, fresh: Fresh) -> None:
    # What a load does with a file that reads as None is the same whatever its damage
    # (``read_parts`` tells them all apart, above): from the files again, each damage a
    # rebuild of 0.65 CPU-s, so one is rebuilt here.
    file = _damaged_cache_file(fresh, "bad faces")
    meshes._PARTS.clear()
    _same_scene(fresh.seen, meshes.load_urdf(ur5_urdf_path()))  # from the files again
    assert meshes.read_parts(file) is not None  # written again, whole
    assert not list(empty_cache.glob("*.tmp"))


def test_an_unwritable_cache_folder_only_costs_the_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fresh: Fresh
) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder would be")
    monkeypatch.setenv("AUGUR_CACHE_DIR", str(blocked / "cache"))
    monkeypatch.setattr(meshes, "_PARTS", {})
    _same_scene(fresh.seen, meshes.load_urdf(ur5_urdf_path()))


def test_the_key_follows_the_mesh_files_and_the_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A copy of the URDF whose meshes are links to the originals, one of them a copy.
    source = ur5_urdf_path().parents[3]  # .../example-robot-data
    urdf = tmp_path / "example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
    visual = "robots/ur_description/meshes/ur5/visual"
    (tmp_path / "example-robot-data" / visual).mkdir(parents=True)
    urdf.parent.mkdir(parents=True)
    shutil.copy(source / "robots/ur_description/urdf/ur5_robot.urdf", urdf)
    for mesh in (source / visual).iterdir():
        (tmp_path / "example-robot-data" / visual / mesh.name).symlink_to(mesh)
    key = meshes.cache_key(urdf)
    assert key == meshes.cache_key(urdf)
    shoulder = tmp_path / "example-robot-data" / visual / "shoulder.dae"
    shoulder.unlink()
    shutil.copy(source / visual / "shoulder.dae", shoulder)
    os.utime(shoulder, ns=(0, 0))
    assert meshes.cache_key(urdf) != key
    changed = meshes.cache_key(urdf)
    monkeypatch.setitem(meshes.PART_FACES, "shoulder.dae", 2000)
    assert meshes.cache_key(urdf) != changed


def test_the_key_finds_the_mesh_files_yourdfpy_loads() -> None:
    # ``cache_key`` resolves the URDF's mesh names itself (no yourdfpy at a warm start):
    # to the very files yourdfpy's loader reads, for every mesh, visual and collision.
    import yourdfpy

    path = ur5_urdf_path()
    names = set(meshes._mesh_names(path))
    assert len(names) >= 14
    for name in names:
        theirs = Path(yourdfpy.filename_handler_magic(name, dir=path.parent))
        assert theirs.is_file(), name
        assert meshes.mesh_file(name, path.parent).resolve() == theirs.resolve(), name
    assert meshes.mesh_file("package://nowhere/missing.dae", path.parent) == Path(
        "package://nowhere/missing.dae"
    )
