"""Server-side GUI logic: a control change runs the right analysis, bad values are refused,
the rendered end point is the computed one, presets, and the report bundle."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from app.dashboard import meshes
from app.dashboard.app import Dashboard
from app.dashboard.compute import robot_model
from app.dashboard.controls import PRESETS
from app.dashboard.display import BrowserDisplay
from app.dashboard.geometry import ur5_urdf_path
from app.formats.request import PAPER_TABLE2
from kinematics.analysis import analyze
from kinematics.chain import flange_pose, forward_pose
from kinematics.frames import dh_base_to_urdf_base
from tests.app.conftest import LINEAR, settle

# float64 forward kinematics through two different chains (pinocchio DH model vs the
# URDF through yourdfpy) agree to ~1e-11 m (docs/model.md); 1e-9 m leaves margin.
FK_TOL_M = 1e-9


def test_a_slider_change_runs_the_analysis_of_the_new_pose(
    dashboard: Dashboard, display: BrowserDisplay
) -> None:
    settle(dashboard, LINEAR)
    before = dashboard.shown
    dashboard.controls.joints[0].value = 30.0  # runs on_update synchronously, like a browser
    assert dashboard.wait_idle(30.0)
    after = dashboard.shown
    assert before is not None and after is not None and after.version > before.version
    settings = after.computed.settings
    assert settings.joints_deg[0] == 30.0
    robot = robot_model(settings.robot)
    expected = analyze(robot, settings.to_inputs(robot), "linear")
    np.testing.assert_allclose(after.computed.result.mean_m, expected.mean_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(after.computed.result.std_m, expected.std_m, rtol=1e-12)
    # The statistics shown are those of the new pose.
    assert f"x {expected.mean_m[0] * 1e3:.4f}" in display.stats.content


def test_the_rendered_end_point_is_the_computed_one(
    dashboard: Dashboard, display: BrowserDisplay
) -> None:
    settings = LINEAR.replace(
        joints_deg=(12.0, -70.0, 80.0, -100.0, -80.0, 33.0), stage_mm=(5.0, 40.0, 12.5)
    )
    settle(dashboard, settings)
    robot = robot_model(settings.robot)
    x = settings.to_inputs(robot).nominal
    _, p_dh = forward_pose(robot, x)
    marker = np.asarray(dashboard.scene.end_marker.position)
    np.testing.assert_allclose(marker, dh_base_to_urdf_base(p_dh), rtol=0, atol=FK_TOL_M)
    # Independently: the URDF's tool0 (yourdfpy's forward kinematics of the same joint
    # values) plus the stage offset.
    urdf = meshes.load_urdf(ur5_urdf_path())
    urdf.update_cfg(np.radians(settings.joints_deg))
    base2tool0 = urdf.get_transform("tool0", "base_link")
    through_urdf = base2tool0[:3, :3] @ x[6:] + base2tool0[:3, 3]
    np.testing.assert_allclose(marker, through_urdf, rtol=0, atol=FK_TOL_M)
    # The ellipsoid is centred on it (magnified offset of a linear result's mean is 0).
    np.testing.assert_allclose(display.ellipsoid.position, marker, atol=FK_TOL_M)


@pytest.mark.parametrize(
    ("handle", "value", "quoted"),
    [("joint_sigma", -0.1, "q2"), ("stage_sigma", float("nan"), "sy"), ("samples", 10, "2000")],
)
def test_bad_values_show_a_message_and_keep_the_last_good_state(
    dashboard: Dashboard, handle: str, value: float, quoted: str
) -> None:
    # Unequal joint sigmas: "same sigma for all joints" is off and every box counts.
    settle(
        dashboard,
        LINEAR.replace(
            method="mc", samples=20_000, joint_sigma_deg=(0.1, 0.1, 0.1, 0.1, 0.1, 0.05)
        ),
    )
    shown = dashboard.shown
    submitted = dashboard.worker.latest_version
    target = getattr(dashboard.controls, handle)
    target = target[1] if isinstance(target, list) else target
    target.value = value
    assert dashboard.wait_idle(30.0)
    assert dashboard.shown is shown and dashboard.worker.latest_version == submitted
    assert quoted in dashboard.message.content and "last good" in dashboard.message.content
    settle(dashboard, LINEAR)  # a good value clears the message
    assert dashboard.message.content == ""


def test_lotus_is_refused_with_the_reason_when_more_than_two_inputs_are_uncertain(
    dashboard: Dashboard,
) -> None:
    settle(dashboard, LINEAR)
    shown = dashboard.shown
    dashboard.apply_settings(LINEAR.replace(method="lotus"))
    assert dashboard.wait_idle(30.0)
    assert dashboard.shown is shown
    assert "at most 2 uncertain inputs" in dashboard.message.content
    assert "lotus handles at most 2" in dashboard.controls.method_note.content
    # Once another method is chosen, lotus leaves the list until it could run again.
    settle(dashboard, LINEAR)
    assert not any("lotus" in o for o in dashboard.controls.method.options)
    settle(dashboard, PAPER_TABLE2.replace(method="linear"))
    assert any("lotus" in o for o in dashboard.controls.method.options)


def test_the_paper_preset_reproduces_table_2(dashboard: Dashboard, display: BrowserDisplay) -> None:
    name = next(n for n in PRESETS if n.startswith("paper Table 2 by lotus"))
    dashboard.controls.preset.value = name
    assert dashboard.wait_idle(30.0)
    assert dashboard.shown is not None
    result = dashboard.shown.computed.result
    assert result.method == "lotus"
    assert dashboard.shown.computed.settings.stage_mm == PAPER_TABLE2.stage_mm
    # Table 2: mean (-0.7920, -0.2165, 0.0195) m, std (3.7784e-4, 0.0014, ~0) m. The
    # nominal DH table gives x = -0.79225 m: the printed -0.7920 is 0.25 mm off (its
    # rounding or a slightly different d/a), hence 3e-4 m on the means.
    np.testing.assert_allclose(result.mean_m, [-0.7920, -0.2165, 0.0195], atol=3e-4)
    np.testing.assert_allclose(result.std_m[:2], [3.7784e-4, 0.0014], rtol=0.03)
    assert "undefined" in display.stats.content  # z moments below the numerical floor


def test_display_controls_redraw_without_a_new_analysis(
    dashboard: Dashboard, display: BrowserDisplay
) -> None:
    settle(dashboard, LINEAR)
    submitted = dashboard.worker.latest_version
    semi = np.asarray(display.ellipsoid.scale, dtype=float)
    display.magnification.value = 2.0 * float(display.magnification.value)
    assert dashboard.worker.latest_version == submitted
    np.testing.assert_allclose(display.ellipsoid.scale, 2.0 * semi, rtol=1e-12)
    assert "×60" in display.factor_label.text


def test_same_sigma_for_all_joints_copies_joint_one(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR.replace(joint_sigma_deg=(0.1, 0.2, 0.3, 0.0, 0.0, 0.0)))
    dashboard.controls.same_sigma.value = True
    dashboard.controls.joint_sigma[0].value = 0.05
    assert dashboard.wait_idle(30.0)
    assert dashboard.shown is not None
    assert dashboard.shown.computed.settings.joint_sigma_deg == (0.05,) * 6
    assert all(h.disabled for h in dashboard.controls.joint_sigma[1:])
    dashboard.controls.same_sigma.value = False


def test_the_simulated_backend_holds_the_slider_pose(dashboard: Dashboard) -> None:
    settle(dashboard, LINEAR.replace(joints_deg=(10.0, -50.0, 60.0, -90.0, -90.0, 5.0)))
    joints, stage = dashboard.backend.true_pose()  # type: ignore[attr-defined]
    np.testing.assert_allclose(np.degrees(joints), [10.0, -50.0, 60.0, -90.0, -90.0, 5.0])
    np.testing.assert_allclose(stage * 1e3, LINEAR.stage_mm)


def test_report_bundle_holds_inputs_stats_and_figures_and_never_overwrites(
    dashboard: Dashboard,
) -> None:
    settle(dashboard, LINEAR)
    first = dashboard.save_report_for(None)
    second = dashboard.save_report_for(None)
    assert first is not None and second is not None and first.folder != second.folder
    names = set(p.name for p in first.folder.iterdir())
    assert {
        "pdfs.html",
        "budget.html",
        "stats.csv",
        "stats.json",
        "inputs.json",
        "command.txt",
        "NOTES.txt",
    } <= names
    assert "view.png" not in names  # no browser asked: recorded in NOTES.txt instead
    # One plotly.js for the whole reports folder, which the figures load from beside them.
    assert "plotly.min.js" not in names and (first.folder.parent / "plotly.min.js").is_file()
    assert 'src="../plotly.min.js"' in (first.folder / "pdfs.html").read_text()
    rows = list(csv.DictReader(io.StringIO((first.folder / "stats.csv").read_text())))
    assert [r["axis"] for r in rows] == ["x", "y", "z"]
    shown = dashboard.shown
    assert shown is not None
    np.testing.assert_allclose([float(r["std_m"]) for r in rows], shown.computed.result.std_m)
    inputs = json.loads((first.folder / "inputs.json").read_text())
    assert inputs["command"] == shown.computed.request.to_command()
    assert inputs["settings"]["joints_deg"] == list(LINEAR.joints_deg)
    assert (first.folder / "command.txt").read_text().startswith("augur analyze --robot ur5")
    stats = json.loads((first.folder / "stats.json").read_text())
    assert stats["result"]["method"] == "linear"
    assert stats["result"]["uncertainty_budget"]["basis"].startswith("first order")
    assert "budget" in stats["result"]["first_order"]
    assert stats["result"]["first_order"]["covariance_m2"] == stats["result"]["covariance_m2"]


def test_an_arm_without_meshes_is_drawn_as_its_dh_skeleton(dashboard: Dashboard) -> None:
    settings = LINEAR.replace(robot="ur5e")
    settle(dashboard, settings)
    scene = dashboard.scene
    assert scene.skeleton.visible and not scene.arm.show_visual
    robot = robot_model("ur5e")
    x = settings.to_inputs(robot).nominal
    _, p_dh = forward_pose(robot, x)
    np.testing.assert_allclose(scene.end_marker.position, dh_base_to_urdf_base(p_dh), atol=FK_TOL_M)
    segments = np.asarray(scene.skeleton.points, dtype=float)
    np.testing.assert_allclose(segments[0, 0], 0.0, atol=1e-6)  # starts at the base
    _, flange_dh = flange_pose(robot, x[:6])
    # Ends at the flange; the points are float32 (~1e-7 relative at 1 m), hence 1e-6 m.
    np.testing.assert_allclose(segments[-1, 1], dh_base_to_urdf_base(flange_dh), atol=1e-6)
    assert "DH skeleton" in dashboard.summary.content
    settle(dashboard, LINEAR)
    assert scene.arm.show_visual and not scene.skeleton.visible


def test_after_a_burst_of_changes_the_figures_show_the_newest_result(
    dashboard: Dashboard, display: BrowserDisplay
) -> None:
    from app.dashboard.figures import budget_figure

    settle(dashboard, LINEAR)
    for q1 in range(1, 11):  # faster than the figure debounce: the figures wait for the last
        dashboard.controls.joints[0].value = float(q1)
    assert dashboard.wait_idle(30.0)  # waits for the held-back figures too
    shown = dashboard.shown
    assert shown is not None and shown.computed.settings.joints_deg[0] == 10.0
    expected = budget_figure(shown.computed.result.budget)
    assert dashboard.budget_plot.figure.to_json() == expected.to_json()
    # The browser's PDF figure, at its own panel (a) input, is of the same result.
    pdf = display.pdf_plot.figure
    display.draw_figures(shown.computed)
    assert display.pdf_plot.figure.to_json() == pdf.to_json()
