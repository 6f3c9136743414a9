"""The collision model against independent checks: hull vertices, the drawn stack layout."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from app.formats.robot_geometry import load_collision_model, load_stage_geometry, stack_layout
from kinematics.chain import build_chain, end_pose
from kinematics.collision import CollisionModel, collision_free, collisions
from kinematics.frames import URDF_BASE2DH_BASE
from kinematics.model import make_robot

UPRIGHT = [0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0]
WORK_POSE = [0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]
HALF = [0.025, 0.025, 0.025]


@pytest.fixture(scope="module")
def model() -> CollisionModel:
    return load_collision_model(make_robot("ur5"), load_stage_geometry())


def test_usual_poses_are_clear(model: CollisionModel) -> None:
    for q in (UPRIGHT, WORK_POSE, [0.3, -1.2, 1.5, -0.8, 1.1, 0.4]):
        assert collisions(model, [*q, *HALF]) == ()


def test_a_folded_arm_collides_with_itself(model: CollisionModel) -> None:
    folded = [0.0, -np.pi / 2, 2.9, 0.0, 0.0, 0.0, *HALF]
    hits = collisions(model, folded)
    assert "upper_arm_link / wrist_1_link" in hits
    assert not collision_free(model, np.array([folded]))[0]


def test_floor_contact_matches_the_lowest_hull_vertex(model: CollisionModel) -> None:
    """The floor test of every link and box agrees with the lowest of its hull's vertices."""
    rng = np.random.default_rng(11)
    data, gdata = model.new_data()
    floor = model.geometry.getGeometryId("floor")
    checked = 0
    for _ in range(60):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 6), rng.uniform(0.0, 0.0508, 3)])
        hits = set(collisions(model, x, (data, gdata)))
        pin.updateGeometryPlacements(model.model, data, model.geometry, gdata, x)
        for k, pair in enumerate(model.geometry.collisionPairs):
            if floor not in (pair.first, pair.second):
                continue
            obj = model.geometry.geometryObjects[pair.first]
            shape = obj.geometry
            if hasattr(shape, "points"):
                local = np.asarray(shape.points())
            else:  # a box: its eight corners
                half = np.asarray(shape.halfSide)
                local = np.array(
                    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
                )
                local = local * half
            place = gdata.oMg[pair.first]
            lowest = (local @ place.rotation.T + place.translation)[:, 2].min()
            # Contacts closer than 1 um to the plane are left out: either answer is right.
            if abs(lowest) > 1e-6:
                assert (lowest < 0.0) == (model.pair_names[k] in hits), model.pair_names[k]
                checked += 1
    assert checked > 60 * 10


def test_a_raised_floor_blocks_the_upright_arm() -> None:
    raised = load_collision_model(make_robot("ur5"), load_stage_geometry(), floor_z_m=0.3)
    hits = collisions(raised, [*UPRIGHT, *HALF])
    assert "upper_arm_link / floor" in hits


def test_stage_boxes_move_as_the_drawn_stack(model: CollisionModel) -> None:
    """Box poses of the collision model equal the dashboard's layout on the DH stage frame."""
    robot = make_robot("ur5")
    chain = build_chain(robot)
    geometry = load_stage_geometry()
    data, gdata = model.new_data()
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 6), rng.uniform(0.0, 0.0508, 3)])
        pin.updateGeometryPlacements(model.model, data, model.geometry, gdata, x)
        end_pose(chain, chain.data(), np.concatenate([x[:6], np.zeros(3)]))
        stage = chain.data().oMf[chain.end_frame]
        layout = stack_layout(geometry, robot.stage.travel_m, x[6:])
        for name, box in layout.items():
            placed = gdata.oMg[model.geometry.getGeometryId(f"stage:{name}")]
            center_dh = stage.rotation @ np.asarray(box.center) + stage.translation
            center_urdf = URDF_BASE2DH_BASE[:3, :3].T @ center_dh
            np.testing.assert_allclose(placed.translation, center_urdf, atol=1e-12)
            np.testing.assert_allclose(
                placed.rotation, URDF_BASE2DH_BASE[:3, :3].T @ stage.rotation, atol=1e-12
            )


def test_bad_configuration_is_rejected(model: CollisionModel) -> None:
    with pytest.raises(ValueError, match="9 finite inputs"):
        collisions(model, [0.0] * 6)
    with pytest.raises(ValueError, match="9 finite inputs"):
        collisions(model, [np.nan] * 9)
