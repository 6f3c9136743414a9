"""The simplified UR5 meshes stay on the original surface and keep their colours."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.dashboard import meshes
from app.dashboard.geometry import ur5_urdf_path


@pytest.fixture(scope="module")
def both() -> tuple[object, object]:
    path = ur5_urdf_path()
    # Fresh from the files: the table must hold for what the simplification makes, not
    # for a cache (whose loads are compared with fresh ones below).
    return meshes.load_urdf(path, simplify=False), meshes.load_urdf(path, cached=False)


def test_every_simplified_part_stays_within_the_tolerance_of_the_original(both) -> None:
    full, light = both
    for name in meshes.PART_FACES:
        original, simple = full.scene.geometry[name], light.scene.geometry[name]
        assert len(simple.faces) < len(original.faces), name
        # Sampled two-sided distance, measured by trimesh's closest points: 400 seeded
        # points each way (the table was chosen at 4000; this keeps the test short).
        deviation = meshes.surface_deviation(original, simple, samples=400)
        assert deviation <= meshes.TOLERANCE_M, f"{name}: {deviation * 1e3:.2f} mm"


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


def _same_scene(a, b) -> None:
    assert list(a.scene.geometry) == list(b.scene.geometry)  # also in the same order
    for name, mesh in a.scene.geometry.items():
        other = b.scene.geometry[name]
        np.testing.assert_array_equal(mesh.vertices, other.vertices, err_msg=name)
        np.testing.assert_array_equal(mesh.faces, other.faces, err_msg=name)
    assert sorted(a.scene.graph.to_edgelist(), key=str) == sorted(
        b.scene.graph.to_edgelist(), key=str
    )
    assert _sent(a) == _sent(b)  # what the browsers get, to the byte (materials, normals)
    q = np.radians([10.0, -80.0, 60.0, -30.0, 70.0, 20.0])
    a.update_cfg(q)
    b.update_cfg(q)
    np.testing.assert_array_equal(
        a.get_transform("tool0", "base_link"), b.get_transform("tool0", "base_link")
    )
    for urdf in (a, b):
        urdf.update_cfg(np.zeros(6))  # back to where a load leaves it


@pytest.fixture
def empty_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty cache folder, and no parts kept in this process."""
    monkeypatch.setenv("AUGUR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(meshes, "_PARTS", {})
    return tmp_path


def test_a_cached_load_gives_the_meshes_of_a_fresh_one(empty_cache: Path) -> None:
    path = ur5_urdf_path()
    fresh = meshes.load_urdf(path, cached=False)
    first = meshes.load_urdf(path)  # from the files, then kept in this process and on disk
    (file,) = empty_cache.glob("ur5_meshes_*.npz")
    assert file == meshes.cache_file(meshes.cache_key(path))
    in_process = meshes.load_urdf(path)
    meshes._PARTS.clear()
    from_disk = meshes.load_urdf(path)
    for urdf in (first, in_process, from_disk):
        _same_scene(fresh, urdf)
    # Each call has meshes and a configuration of its own.
    assert in_process.scene.geometry["base.dae"] is not from_disk.scene.geometry["base.dae"]
    in_process.update_cfg(np.radians([30.0, -45.0, 0.0, 0.0, 0.0, 0.0]))
    assert not np.array_equal(
        in_process.get_transform("tool0", "base_link"),
        from_disk.get_transform("tool0", "base_link"),
    )


@pytest.mark.parametrize("damage", ["garbage", "truncated", "bad index", "bad faces"])
def test_a_damaged_cache_file_is_rebuilt(empty_cache: Path, damage: str) -> None:
    path = ur5_urdf_path()
    meshes.load_urdf(path)
    file = meshes.cache_file(meshes.cache_key(path))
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
    assert meshes.read_parts(file) is None
    meshes._PARTS.clear()
    _same_scene(meshes.load_urdf(path, cached=False), meshes.load_urdf(path))
    assert meshes.read_parts(file) is not None  # written again, whole
    assert not list(empty_cache.glob("*.tmp"))


def test_an_unwritable_cache_folder_only_costs_the_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder would be")
    monkeypatch.setenv("AUGUR_CACHE_DIR", str(blocked / "cache"))
    monkeypatch.setattr(meshes, "_PARTS", {})
    path = ur5_urdf_path()
    _same_scene(meshes.load_urdf(path, cached=False), meshes.load_urdf(path))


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
