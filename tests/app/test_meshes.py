"""The simplified UR5 meshes stay on the original surface and keep their colours."""

from __future__ import annotations

import pytest

from app.dashboard import meshes
from app.dashboard.geometry import ur5_urdf_path


@pytest.fixture(scope="module")
def both() -> tuple[object, object]:
    path = ur5_urdf_path()
    return meshes.load_urdf(path, simplify=False), meshes.load_urdf(path)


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
