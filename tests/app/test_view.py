"""The 3-D view: degenerate ellipsoids drawn visibly, magnification bounded (issue 11, item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from app.dashboard.app import Dashboard
from app.dashboard.controls import PRESETS
from app.dashboard.geometry import (
    MAX_DRAWN_SEMI_AXIS_M,
    MIN_AXIS_FRACTION,
    MIN_DRAWN_SEMI_AXIS_M,
    drawn_factor,
    ellipsoid_pose,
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


def test_dashboard_states_the_limit_and_the_minimum_thickness(dashboard: Dashboard) -> None:
    settle(dashboard, TABLE2)
    dashboard.controls.exaggeration.value = 300.0
    try:
        summary = dashboard.summary.content
        assert "would draw the ellipsoid" in summary and "the most that fits the scene" in summary
        shown = dashboard.shown
        assert shown is not None
        factor, _ = drawn_factor(shown.computed.result, 300.0)
        largest = factor * float(np.max(shown.computed.result.ellipsoid_95.semi_axes_m))
        thickness_mm = 2e3 * max(MIN_AXIS_FRACTION * largest, MIN_DRAWN_SEMI_AXIS_M)
        assert "the region is line-like" in summary
        assert f"minimum drawn thickness is {thickness_mm:.3g} mm" in summary
        assert max(dashboard.scene.ellipsoid.scale) <= MAX_DRAWN_SEMI_AXIS_M + 1e-12
        assert "×300" not in dashboard.scene.factor_label.text
    finally:
        dashboard.controls.exaggeration.value = 30.0
    settle(dashboard, PRESETS["dashboard default"].replace(method="linear"))
