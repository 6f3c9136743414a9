"""The arm drawn from kept GLB parts sends the browsers what viser's URDF view sends."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from app.dashboard import meshes, robot_view
from app.dashboard.geometry import ur5_urdf_path
from app.dashboard.robot_view import RobotView, ViewData

# The simplified URDF loaded once (yourdfpy and trimesh), with the view built from it.
pytestmark = pytest.mark.xdist_group("meshes")


@pytest.fixture(scope="module")
def built() -> ViewData:
    return robot_view.view_of(meshes.load_urdf(ur5_urdf_path()))


@pytest.fixture
def servers() -> Iterator[tuple[viser.ViserServer, viser.ViserServer]]:
    one = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    two = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield one, two
    finally:
        one.stop()
        two.stop()


def _props(handle: object) -> dict[str, object]:
    """What a node's message carries: its props, with GLB bytes and arrays comparable."""
    props = handle._impl.props.__dict__  # type: ignore[attr-defined]
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in props.items()}


def test_the_view_sends_what_viser_s_urdf_view_sends(servers, built: ViewData) -> None:
    from viser.extras import ViserUrdf

    ours_server, theirs_server = servers
    theirs = ViserUrdf(theirs_server, meshes.load_urdf(ur5_urdf_path()), root_node_name="/ur5")
    ours = RobotView(ours_server, built, root_node_name="/ur5")
    a = theirs_server.scene._handle_from_node_name
    b = ours_server.scene._handle_from_node_name
    assert list(b) == list(a)  # the same nodes, added in the same order
    assert sum(1 for h in b.values() if isinstance(h, viser.GlbHandle)) == len(built.meshes) > 20
    for name in a:
        assert type(b[name]) is type(a[name]), name
        assert _props(b[name]) == _props(a[name]), name  # GLB bytes, shadows, scale, axes
    # Posed alike: the pose a dashboard starts in, zero, the limits and random ones. The
    # arithmetic is the same (yourdfpy's joint motion, viser's quaternion); 1e-12 m and
    # 1e-12 of a unit quaternion leave room for a library's rounding, far below a pixel.
    rng = np.random.default_rng(0)
    poses = [np.radians([10.0, -80.0, 60.0, -30.0, 70.0, 20.0]), np.zeros(6), np.full(6, np.pi)]
    poses += list(rng.uniform(-2 * np.pi, 2 * np.pi, (20, 6)))
    for q in poses:
        theirs.update_cfg(q)
        ours.update_cfg(q)
        for name, handle in a.items():
            for attr in ("wxyz", "position"):
                np.testing.assert_allclose(
                    getattr(b[name], attr), getattr(handle, attr), rtol=0, atol=1e-12
                )
    ours.show_visual = theirs.show_visual = False
    assert _props(b["/ur5/visual"]) == _props(a["/ur5/visual"])
    assert not ours.show_visual


def test_a_configuration_of_another_length_is_refused(servers, built: ViewData) -> None:
    view = RobotView(servers[0], built, root_node_name="/ur5")
    with pytest.raises(ValueError, match="takes 6 joint values, got shape \\(7,\\)"):
        view.update_cfg(np.zeros(7))


@pytest.fixture
def empty_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty cache folder, and no view kept in this process."""
    monkeypatch.setenv("AUGUR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(robot_view, "_VIEWS", {})
    return tmp_path


def _same(a: ViewData, b: ViewData) -> None:
    assert a.dof == b.dof and a.meshes == b.meshes  # names and GLB bytes, in order
    assert [(j.node, j.kind, j.index) for j in a.joints] == [
        (j.node, j.kind, j.index) for j in b.joints
    ]
    for x, y in zip(a.joints, b.joints, strict=True):
        np.testing.assert_array_equal(x.origin, y.origin)
        np.testing.assert_array_equal(x.axis, y.axis)


def test_a_kept_view_is_the_one_built(empty_cache: Path, built: ViewData) -> None:
    path = ur5_urdf_path()
    first = robot_view.load_view(path)  # built, then kept in this process and on disk
    (file,) = empty_cache.glob("ur5_view_*.npz")
    assert file == robot_view.view_file(robot_view.view_key(path))
    assert robot_view.load_view(path) is first
    robot_view._VIEWS.clear()
    for data in (first, robot_view.load_view(path)):
        _same(built, data)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "bad index", "bad glb", "bad axis"])
def test_a_damaged_view_file_is_built_again(
    empty_cache: Path, built: ViewData, damage: str
) -> None:
    path = ur5_urdf_path()
    file = robot_view.view_file(robot_view.view_key(path))
    robot_view.write_view(file, built)
    assert robot_view.read_view(file) is not None
    good = file.read_bytes()
    if damage == "garbage":
        file.write_bytes(b"not a cache file")
    elif damage == "truncated":
        file.write_bytes(good[: len(good) // 2])
    else:
        with np.load(file) as data:
            arrays = {name: data[name] for name in data.files}
        if damage == "bad index":
            arrays["index"] = np.array('{"format": 1, "dof": 6, "joints": [{"node": 3}]}')
        elif damage == "bad glb":
            arrays["glb0"] = arrays["glb0"][4:]
        else:
            arrays["axis1"] = 2 * arrays["axis1"]
        with file.open("wb") as out:
            np.savez(out, **arrays)
    assert robot_view.read_view(file) is None
    _same(built, robot_view.load_view(path))  # built again
    assert robot_view.read_view(file) is not None  # and written again, whole
    assert not list(empty_cache.glob("*.tmp"))


def test_an_unwritable_cache_folder_only_costs_the_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, built: ViewData
) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder would be")
    monkeypatch.setenv("AUGUR_CACHE_DIR", str(blocked / "cache"))
    monkeypatch.setattr(robot_view, "_VIEWS", {})
    _same(built, robot_view.load_view(ur5_urdf_path()))


def test_the_key_follows_the_simplified_parts(monkeypatch: pytest.MonkeyPatch) -> None:
    path = ur5_urdf_path()
    key = robot_view.view_key(path)
    assert key == robot_view.view_key(path)
    monkeypatch.setitem(meshes.PART_FACES, "shoulder.dae", 2000)
    assert robot_view.view_key(path) != key
    assert robot_view.view_file(key).parent == meshes.cache_file(meshes.cache_key(path)).parent


def test_a_scene_whose_view_is_kept_imports_no_urdf_library(empty_cache: Path) -> None:
    robot_view.load_view(ur5_urdf_path())  # kept in the empty folder, which the child reads
    kept = sorted(empty_cache.iterdir())
    assert robot_view.view_file(robot_view.view_key(ur5_urdf_path())) in kept
    code = (
        "import numpy as np, viser\n"
        "from app.dashboard.scene import RobotScene\n"
        "s = viser.ViserServer(host='127.0.0.1', port=0, verbose=False)\n"
        "RobotScene(s, np.array([[0.0, 0.05]] * 3))\n"
        "s.stop()\n"
        "import sys; print('MODULES', *sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(out.stdout.split("MODULES")[-1].split())
    assert "app.dashboard.robot_view" in loaded  # the scene was drawn
    assert not {"trimesh", "yourdfpy", "collada"} & loaded
    assert sorted(empty_cache.iterdir()) == kept  # it built nothing: the view was kept
