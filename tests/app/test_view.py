"""The 3-D view: degenerate ellipsoids drawn visibly, magnification bounded (issue 11, item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from app.dashboard.app import Dashboard
from app.dashboard.controls import PRESETS
from app.dashboard.display import BrowserDisplay
from app.dashboard.geometry import (
    MAX_DRAWN_SEMI_AXIS_M,
    MIN_AXIS_FRACTION,
    MIN_DRAWN_SEMI_AXIS_M,
    drawn_factor,
    ellipsoid_pose,
    ur5_urdf_path,
)
from app.formats.request import PAPER_TABLE2
from kinematics.analysis import analyze
from tests.app.conftest import settle

TABLE2 = PAPER_TABLE2.replace(method="linear")


def table2_result():  # type: ignore[no-untyped-def]
    robot = TABLE2.to_robot()
    return analyze(robot, TABLE2.to_inputs(robot), "linear")


def test_table2_ellipsoid_is_a_segment_drawn_with_a_visible_thickness() -> None:
    result = table2_result()
    semi = np.sort(result.ellipsoid_95.semi_axes_m)
    assert semi[2] > 2e-3 and semi[1] < 1e-6  # a segment: millimetres long, no width
    scale = np.sort(ellipsoid_pose(result, 30.0).scale)
    assert scale[2] == pytest.approx(30 * semi[2])
    assert scale[0] >= MIN_DRAWN_SEMI_AXIS_M and scale[0] >= MIN_AXIS_FRACTION * scale[2] - 1e-12
    # At x1 the absolute minimum rules: 3 mm, not 8 % of 4 mm.
    assert np.sort(ellipsoid_pose(result, 1.0).scale)[0] == pytest.approx(MIN_DRAWN_SEMI_AXIS_M)


def test_magnification_is_bounded_to_the_scene() -> None:
    result = table2_result()
    factor, note = drawn_factor(result, 300.0)
    largest = float(np.max(result.ellipsoid_95.semi_axes_m))
    assert (
        factor * largest <= MAX_DRAWN_SEMI_AXIS_M and factor > 0.5 * MAX_DRAWN_SEMI_AXIS_M / largest
    )
    assert note is not None and "×300" in note and f"×{factor:g}" in note
    assert drawn_factor(result, 30.0) == (30.0, None)
    with pytest.raises(ValueError, match="positive"):
        drawn_factor(result, float("nan"))


def test_dashboard_states_the_limit_and_the_minimum_thickness(
    dashboard: Dashboard, display: BrowserDisplay
) -> None:
    settle(dashboard, TABLE2)
    display.magnification.value = 300.0
    try:
        summary = display.note.content
        assert "would draw the ellipsoid" in summary and "the most that fits the scene" in summary
        shown = dashboard.shown
        assert shown is not None
        factor, _ = drawn_factor(shown.computed.result, 300.0)
        largest = factor * float(np.max(shown.computed.result.ellipsoid_95.semi_axes_m))
        thickness_mm = 2e3 * max(MIN_AXIS_FRACTION * largest, MIN_DRAWN_SEMI_AXIS_M)
        assert "the region is line-like" in summary
        assert f"minimum drawn thickness is {thickness_mm:.3g} mm" in summary
        assert max(display.ellipsoid.scale) <= MAX_DRAWN_SEMI_AXIS_M + 1e-12
        assert "×300" not in display.factor_label.text
    finally:
        display.magnification.value = 30.0
    settle(dashboard, PRESETS["dashboard default"].replace(method="linear"))


# --- item 4: camera presets; item 2: the screenshot's scale bar and caption -------------------


@pytest.mark.parametrize("preset", ["iso", "front", "side", "top"])
def test_presets_look_from_their_direction_and_frame_the_same_width(preset: str) -> None:
    import math

    from app.dashboard.geometry import CAMERA_DIRECTIONS, ORTHOGRAPHIC_FOV_RAD, camera_view

    end = np.array([0.45, -0.2, 0.35])
    persp = camera_view(preset, end, math.radians(40.0))
    ortho = camera_view(preset, end, math.radians(40.0), orthographic=True)
    for view in (persp, ortho):
        d = np.subtract(view.position, view.look_at)
        expected = np.asarray(CAMERA_DIRECTIONS[preset]) / np.linalg.norm(CAMERA_DIRECTIONS[preset])
        np.testing.assert_allclose(d / np.linalg.norm(d), expected, atol=1e-12)
        assert view.far > np.linalg.norm(d)
    assert ortho.fov_rad == ORTHOGRAPHIC_FOV_RAD
    # Both lenses see the same width at the target: d tan(fov / 2) is the same.
    width = [
        np.linalg.norm(np.subtract(v.position, v.look_at)) * math.tan(v.fov_rad / 2)
        for v in (persp, ortho)
    ]
    assert width[0] == pytest.approx(width[1], rel=1e-12)
    assert persp.up == ((0.0, 1.0, 0.0) if preset == "top" else (0.0, 0.0, 1.0))


def test_scale_bar_is_the_projected_length_at_the_target() -> None:
    import math

    from app.dashboard.geometry import scale_bar

    # Camera 2 m from the target, 40 deg lens, 1000 px high: 1 m spans 1000 / (4 tan 20 deg).
    px, label = scale_bar(np.array([2.0, 0, 0]), np.zeros(3), math.radians(40.0), 1000, 30.0)
    length_mm = float(label.split(" mm")[0])
    assert px == pytest.approx(length_mm * 1e-3 * 1000 / (4 * math.tan(math.radians(20))))
    assert 0.05 * 1000 < px <= 0.15 * 1000
    on_ellipsoid_um = length_mm * 1e3 / 30
    shown = (
        f"{on_ellipsoid_um:.3g} µm" if on_ellipsoid_um < 1000 else f"{on_ellipsoid_um / 1e3:.3g} mm"
    )
    assert f"= {shown} on the ×30 ellipsoid" in label


def test_captioned_view_adds_a_caption_strip_and_a_dark_bar() -> None:
    from app.formats.view_image import captioned_view

    rgb = np.full((400, 600, 3), 200, np.uint8)
    out = captioned_view(rgb, ["UR5, joints (0, 0, 0, 0, 0, 0) deg; Monte Carlo"], 120.0, "100 mm")
    assert out.shape[1] == 600 and out.shape[0] > 400
    bar_row = out[int(0.94 * 400) + 1, int(0.04 * 600) + 5 : int(0.04 * 600) + 115]
    assert bar_row.max() < 60  # the bar is drawn
    assert out[400:].min() < 100  # caption text is drawn in the strip
    np.testing.assert_array_equal(captioned_view(rgb), rgb)


def test_base_frame_axes_leave_the_base_and_shoulder_meshes() -> None:
    import trimesh

    from app.dashboard import meshes

    scene = meshes.load_urdf(ur5_urdf_path()).scene  # the meshes the dashboard draws
    reach = 0.0
    for node in scene.graph.nodes_geometry:
        if not any(part in node for part in ("base", "shoulder")):
            continue
        transform, geometry = scene.graph[node]
        corners = trimesh.bounds.corners(scene.geometry[geometry].bounds)
        reach = max(reach, float(np.abs(trimesh.transform_points(corners, transform)).max()))
    assert 0.1 < reach < 0.2  # the UR5 base is 75 mm in radius, the shoulder 0.16 m high
    # Axes from the base origin must reach out of the meshes by a readable length.
    from app.dashboard.scene import BASE_AXES_LENGTH_M, TOOL_AXES_LENGTH_M

    assert BASE_AXES_LENGTH_M >= reach + 0.15
    assert TOOL_AXES_LENGTH_M >= 0.1
