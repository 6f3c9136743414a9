"""The dashboard's input controls and their two-way mapping to ``AnalysisSettings``.

All handles live under ``server.gui`` and are therefore shared by every browser. The
controls know nothing about the analysis: ``read()`` turns the handle values into an
``AnalysisSettings`` (user units, as typed) and ``show()`` puts one back; checking and
converting it is ``app.formats.request.build_request``'s, whose errors ``box_label``
turns into the label of the box at fault.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import viser

from app.dashboard.budget_panel import BudgetPanel, build_budget_panel
from app.dashboard.compute import DASHBOARD_SAMPLES
from app.dashboard.handles import set_value
from app.formats.budget import UncertaintyBudget, from_si
from app.formats.request import (
    DIST_CHOICES,
    METHOD_LABELS,
    PAPER_TABLE2,
    AnalysisSettings,
    FieldError,
)
from app.formats.units import M_TO_MM, RAD_TO_DEG
from kinematics.model import INPUT_NAMES, N_JOINTS
from kinematics.robots import ROBOT_NAMES

T = TypeVar("T")

METHOD_OF_LABEL = {label: method for method, label in METHOD_LABELS.items()}
"""The method dropdown: label shown -> method name."""

DEFAULT_SETTINGS = AnalysisSettings(
    joints_deg=(0.0, -60.0, 90.0, -120.0, -90.0, 0.0),
    stage_mm=(25.0, 25.0, 25.0),
    method="mc",
    samples=DASHBOARD_SAMPLES,
    seed=1,
)
"""The dashboard's start state: a bent-elbow working pose, stage mid-travel, all inputs
uncertain (AksIM +/-0.1 deg read as sigma, X-LSM050A 15 um), Monte Carlo, fixed seed."""

PRESETS: dict[str, AnalysisSettings] = {
    "dashboard default": DEFAULT_SETTINGS,
    "paper Table 2 (q = 0, stage 25 mm, σ(q1) = 0.1°)": PAPER_TABLE2.replace(
        samples=DASHBOARD_SAMPLES, seed=1
    ),
    "paper Table 2 by lotus": PAPER_TABLE2.replace(
        method="lotus", seed=1, samples=DASHBOARD_SAMPLES
    ),
    "encoders as rectangular ±0.1° (u = 0.0577°)": DEFAULT_SETTINGS.replace(
        joint_sigma_deg=(0.1 / np.sqrt(3.0),) * 6, joint_dist="uniform"
    ),
    "stage only (joints exact)": DEFAULT_SETTINGS.replace(joint_sigma_deg=(0.0,) * 6),
}

PDF_INPUT_CHOICES: tuple[str, ...] = INPUT_NAMES

STAGE_AXES = "xyz"
BOX_LABELS: dict[str, Callable[[int], str]] = {
    "joints_deg": lambda i: f"q{i + 1} (°)",
    "stage_mm": lambda i: f"s{STAGE_AXES[i]} (mm)",
    "joint_sigma_deg": lambda i: f"σ q{i + 1} (°)",
    "stage_sigma_um": lambda i: f"σ s{STAGE_AXES[i]} (µm)",
    "robot": lambda _i: "robot model",
    "joint_dist": lambda _i: "joint distribution",
    "stage_dist": lambda _i: "stage distribution",
    "method": lambda _i: "method",
    "samples": lambda _i: "MC samples",
    "seed": lambda _i: "seed (−1: fresh)",
    "group_scale": lambda _i: "group scale",
    "budget": lambda _i: "uncertainty budget",
}
"""The label of the box of each settings field (element ``i`` of a vector field)."""


def box_label(error: FieldError) -> str:
    """Return ``error``'s message naming the dashboard box at fault instead of the flag."""
    return error.naming(BOX_LABELS[error.field](error.index or 0))


@dataclass
class Controls:
    """The input handles.

    Attributes:
        robot: Robot model dropdown.
        joints: Six joint sliders (deg), each with its number box.
        stage: Three stage sliders (mm).
        joint_sigma: Six joint standard uncertainties (deg).
        stage_sigma: Three stage standard uncertainties (um).
        same_sigma: Use joint 1's sigma for all joints.
        joint_dist, stage_dist: Distribution dropdowns.
        method: Method dropdown (labels from ``METHOD_LABELS``).
        method_note: Why lotus is unavailable, or what the method does.
        samples, seed: Monte Carlo trials and random seed.
        adaptive, validate: Monte Carlo options.
        preset, reset: Preset dropdown and reset button.
        pdf_input: Which input panel (a) of the PDF figure shows.
        exaggeration: Magnification of ellipsoid and cloud.
        report: The report-bundle button.
        frame: Points every browser's camera at the arm and end point.
        tabs: The tab group, for panels that add a tab of their own.
        budget: The group folders, scale sliders and budget-file upload of the σ tab.
    """

    robot: viser.GuiDropdownHandle[str]
    joints: list[viser.GuiSliderHandle[float]]
    stage: list[viser.GuiSliderHandle[float]]
    joint_sigma: list[viser.GuiNumberHandle[float]]
    stage_sigma: list[viser.GuiNumberHandle[float]]
    same_sigma: viser.GuiCheckboxHandle
    joint_dist: viser.GuiDropdownHandle[str]
    stage_dist: viser.GuiDropdownHandle[str]
    method: viser.GuiDropdownHandle[str]
    method_note: viser.GuiMarkdownHandle
    samples: viser.GuiNumberHandle[int]
    seed: viser.GuiNumberHandle[int]
    adaptive: viser.GuiCheckboxHandle
    validate: viser.GuiCheckboxHandle
    preset: viser.GuiDropdownHandle[str]
    reset: viser.GuiButtonHandle
    pdf_input: viser.GuiDropdownHandle[str]
    exaggeration: viser.GuiNumberHandle[float]
    report: viser.GuiButtonHandle
    frame: viser.GuiButtonHandle
    tabs: viser.GuiTabGroupHandle
    budget: BudgetPanel

    @property
    def analysis_handles(self) -> list[viser.GuiInputHandle[Any]]:
        """Return every handle whose change asks for a new analysis."""
        return [
            self.robot,
            *self.joints,
            *self.stage,
            *self.joint_sigma,
            *self.stage_sigma,
            self.joint_dist,
            self.stage_dist,
            self.method,
            self.samples,
            self.seed,
            self.adaptive,
            self.validate,
            *self.budget.handles,
        ]

    @property
    def display_handles(self) -> list[viser.GuiInputHandle[Any]]:
        """Return the handles that only change how the last result is drawn."""
        return [self.pdf_input, self.exaggeration]

    def check_boxes(self) -> None:
        """Raise ValueError naming a budget box that is not a standard uncertainty."""
        self.budget.read(strict=True)

    def read(self) -> AnalysisSettings:
        """Return the state the handles show, in user units (unchecked)."""
        budget, scales = self.budget.read()
        sigma = [float(h.value) for h in self.joint_sigma]
        if self.same_sigma.value:
            sigma = [sigma[0]] * N_JOINTS
        seed = int(self.seed.value)
        return AnalysisSettings(
            robot=str(self.robot.value),
            joints_deg=tuple(float(h.value) for h in self.joints),
            stage_mm=tuple(float(h.value) for h in self.stage),
            joint_sigma_deg=tuple(sigma),
            stage_sigma_um=tuple(float(h.value) for h in self.stage_sigma),
            joint_dist=str(self.joint_dist.value),
            stage_dist=str(self.stage_dist.value),
            method=METHOD_OF_LABEL[str(self.method.value)],
            samples=int(self.samples.value),
            seed=None if seed < 0 else seed,
            adaptive=bool(self.adaptive.value),
            validate=bool(self.validate.value),
            flag_budget=budget,
            group_scale=scales,
        )

    def show_pose(self, settings: AnalysisSettings) -> None:
        """Put the pose of ``settings`` into the sliders (callbacks suppressed by the caller)."""
        for handle, value in zip(self.joints, settings.joints_deg, strict=True):
            set_value(handle, float(value))
        for handle, value in zip(self.stage, settings.stage_mm, strict=True):
            set_value(handle, float(value))

    def show(self, settings: AnalysisSettings) -> None:
        """Put ``settings`` into the handles (the caller suppresses the update callbacks)."""
        set_value(self.robot, settings.robot)
        self.show_pose(settings)
        same = len(set(settings.joint_sigma_deg)) == 1
        set_value(self.same_sigma, same)
        for handle, value in zip(self.joint_sigma, settings.joint_sigma_deg, strict=True):
            set_value(handle, float(value))
        for handle, value in zip(self.stage_sigma, settings.stage_sigma_um, strict=True):
            set_value(handle, float(value))
        set_value(self.joint_dist, settings.joint_dist)
        set_value(self.stage_dist, settings.stage_dist)
        set_value(self.method, METHOD_LABELS[settings.method])
        set_value(self.samples, int(settings.samples))
        set_value(self.seed, -1 if settings.seed is None else int(settings.seed))
        set_value(self.adaptive, settings.adaptive)
        set_value(self.validate, settings.validate)
        budget = settings.budget
        self.budget.loaded = budget if budget.entries or budget.correlations else None
        self.budget.show(budget, settings.group_scale)
        self.mirror_same_sigma()

    def show_budget_file(self, budget: UncertaintyBudget) -> None:
        """Put a loaded budget into the boxes: its q and s sigmas into the pose boxes.

        The caller suppresses the update callbacks. Where all six joints (all three stage
        axes) share one distribution in the file, the distribution dropdown follows.
        """
        for handles, names, unit, dist in (
            (self.joint_sigma, INPUT_NAMES[:6], "deg", self.joint_dist),
            (self.stage_sigma, INPUT_NAMES[6:], "um", self.stage_dist),
        ):
            entries = [budget.entry(n) for n in names]
            for handle, entry in zip(handles, entries, strict=True):
                if entry is not None:
                    set_value(handle, round(from_si(entry.sigma, unit), 9))
            kinds = {e.distribution for e in entries if e is not None}
            if len(kinds) == 1 and (kind := kinds.pop()) in DIST_CHOICES:
                set_value(dist, kind)
        set_value(self.same_sigma, len({float(h.value) for h in self.joint_sigma}) == 1)
        self.budget.show(budget, ())
        self.mirror_same_sigma()

    def mirror_same_sigma(self) -> None:
        """With "same σ for all joints", copy joint 1's sigma to joints 2-6 and lock them."""
        same = bool(self.same_sigma.value)
        for handle in self.joint_sigma[1:]:
            if same and handle.value != self.joint_sigma[0].value:
                set_value(handle, self.joint_sigma[0].value)
            handle.disabled = same

    def set_lotus_available(self, available: bool) -> None:
        """Offer lotus in the method list only when it can run (kept while it is selected)."""
        lotus = METHOD_LABELS["lotus"]
        keep = available or self.method.value == lotus
        labels = tuple(METHOD_LABELS.values())
        options = labels if keep else tuple(label for label in labels if label != lotus)
        if tuple(self.method.options) != options:
            self.method.options = options

    def set_pose_editable(self, editable: bool) -> None:
        """Enable the pose sliders (simulated backend) or make them read-only mirrors (live)."""
        for handle in (*self.joints, *self.stage):
            handle.disabled = not editable


def build_controls(
    gui: viser.GuiApi,
    limits: np.ndarray,
    initial: AnalysisSettings,
) -> Controls:
    """Create the input handles in ``gui`` (inside the caller's folder or tab).

    Args:
        gui: ``server.gui``.
        limits: Shape (9, 2), the robot's input limits in SI (rad, m); shown in deg, mm.
        initial: The state the handles start in.
    """
    tabs = gui.add_tab_group()
    # Tabs without icons: with them the five labels wrapped onto two rows at 1366 x 768.
    with tabs.add_tab("Pose"):
        gui.add_markdown("Joint angles (°) and stage displacements (mm).")
        joints = [
            gui.add_slider(
                BOX_LABELS["joints_deg"](i),
                min=round(float(limits[i, 0] * RAD_TO_DEG), 6),
                max=round(float(limits[i, 1] * RAD_TO_DEG), 6),
                step=0.1,
                initial_value=initial.joints_deg[i],
            )
            for i in range(N_JOINTS)
        ]
        stage = [
            gui.add_slider(
                BOX_LABELS["stage_mm"](k),
                min=float(limits[N_JOINTS + k, 0] * M_TO_MM),
                max=float(limits[N_JOINTS + k, 1] * M_TO_MM),
                step=0.01,
                initial_value=initial.stage_mm[k],
            )
            for k in range(len(STAGE_AXES))
        ]
    with tabs.add_tab("σ"):
        # Explained once here rather than in tooltips: a tooltip stays up while typing and
        # covers the next box.
        gui.add_markdown("Standard uncertainties: joints in degrees, stage axes in micrometres.")
        joint_dist = gui.add_dropdown(
            BOX_LABELS["joint_dist"](0), DIST_CHOICES, initial_value=initial.joint_dist
        )
        same_sigma = gui.add_checkbox(
            "same σ for all joints", len(set(initial.joint_sigma_deg)) == 1
        )
        joint_sigma = [
            gui.add_number(
                BOX_LABELS["joint_sigma_deg"](i),
                initial.joint_sigma_deg[i],
                step=0.001,
            )
            for i in range(N_JOINTS)
        ]
        stage_dist = gui.add_dropdown(
            BOX_LABELS["stage_dist"](0), DIST_CHOICES, initial_value=initial.stage_dist
        )
        stage_sigma = [
            gui.add_number(
                BOX_LABELS["stage_sigma_um"](k),
                initial.stage_sigma_um[k],
                step=0.1,
            )
            for k in range(len(STAGE_AXES))
        ]
        gui.add_markdown("**Whole budget**: one folder per group, with its σ scale.")
        budget = build_budget_panel(gui, initial.budget)
        if initial.budget.entries:
            budget.loaded = initial.budget
    with tabs.add_tab("Method"):
        robot = gui.add_dropdown(
            BOX_LABELS["robot"](0),
            ROBOT_NAMES,
            initial_value=initial.robot,
            hint="nominal DH table (UR's published values)",
        )
        method = gui.add_dropdown(
            BOX_LABELS["method"](0),
            tuple(METHOD_LABELS.values()),
            initial_value=METHOD_LABELS[initial.method],
        )
        method_note = gui.add_markdown("")
        samples = gui.add_number(
            BOX_LABELS["samples"](0),
            initial.samples,
            step=1000,
        )
        gui.add_markdown("MC samples: Monte Carlo trials (JCGM 101: at least 2000 for 95 %).")
        seed = gui.add_number(
            BOX_LABELS["seed"](0), -1 if initial.seed is None else initial.seed, step=1
        )
        adaptive = gui.add_checkbox("adaptive MC (GUM S1 7.9)", initial.adaptive)
        validate = gui.add_checkbox("validate first order (GUM S1 §8)", initial.validate)
        preset = gui.add_dropdown("preset", tuple(PRESETS), initial_value=tuple(PRESETS)[0])
        reset = gui.add_button("Reset to defaults", icon=viser.Icon.REFRESH)
    with tabs.add_tab("View"):
        exaggeration = gui.add_number(
            "ellipsoid exaggeration ×",
            30.0,
            step=1.0,
        )
        frame = gui.add_button("Frame arm and end point", icon=viser.Icon.FOCUS_CENTERED)
        # Cloud, frames and the camera are per browser: app.dashboard.camera.BrowserView.
        pdf_input = gui.add_dropdown(
            "input in PDF panel (a)", PDF_INPUT_CHOICES, initial_value=PDF_INPUT_CHOICES[0]
        )
    report = gui.add_button(
        "Save report bundle",
        icon=viser.Icon.FILE_EXPORT,
        hint="3-D view, figures, statistics and inputs into the reports folder",
    )
    return Controls(
        robot=robot,
        joints=joints,
        stage=stage,
        joint_sigma=joint_sigma,
        stage_sigma=stage_sigma,
        same_sigma=same_sigma,
        joint_dist=joint_dist,
        stage_dist=stage_dist,
        method=method,
        method_note=method_note,
        samples=samples,
        seed=seed,
        adaptive=adaptive,
        validate=validate,
        preset=preset,
        reset=reset,
        pdf_input=pdf_input,
        exaggeration=exaggeration,
        report=report,
        frame=frame,
        tabs=tabs,
        budget=budget,
    )


def on_any(handles: Sequence[viser.GuiInputHandle[Any]], callback: Callable[[], object]) -> None:
    """Call ``callback()`` whenever any of ``handles`` changes."""

    def handler(_event: object) -> None:
        callback()

    for handle in handles:
        handle.on_update(handler)
