"""What the dashboard computes for one state: the analysis, its first-order overlay, poses.

The dashboard state is an ``app.formats.request.AnalysisSettings`` (user units); everything here
goes through it and ``kinematics``, so the dashboard does no unit conversion or maths of
its own and ``settings.to_command()`` reproduces what it shows.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from app.dashboard.geometry import ScenePose, scene_pose
from app.formats.request import AnalysisSettings
from kinematics.analysis import analyze
from kinematics.chain import Chain, build_chain
from kinematics.model import AugmentedRobot, make_robot
from kinematics.results import UncertaintyResult

DASHBOARD_SAMPLES = 30_000
"""Default Monte Carlo trials in the dashboard: std to ~0.4 % (1/sqrt(2M)) and a smooth
101-bin histogram, while a slider update stays well under 50 ms on this machine."""
CLOUD_POINTS = 1500
"""Monte Carlo points sent to the browser for the cloud (a subsample)."""
LOTUS_MAX_UNCERTAIN = 2
"""Discrete LOTUS costs n^(inputs); the kinematics accepts at most two uncertain inputs."""


@functools.lru_cache(maxsize=8)
def robot_model(name: str) -> AugmentedRobot:
    """Return the (immutable) augmented robot model ``name``, built once."""
    return make_robot(name)


@functools.lru_cache(maxsize=8)
def chain_model(name: str) -> Chain:
    """Return the kinematic chain of robot ``name``, built once (its data is per thread)."""
    return build_chain(robot_model(name))


def lotus_unavailable_reason(settings: AnalysisSettings) -> str | None:
    """Return why lotus cannot run for ``settings`` (too many uncertain inputs), or None."""
    try:
        count = int(settings.to_inputs(robot_model(settings.robot)).uncertain.size)
    except ValueError:
        return None  # a bad value: check_settings names it

    if count == 0:
        return "lotus needs at least one uncertain input"
    if count > LOTUS_MAX_UNCERTAIN:
        return (
            f"lotus takes at most {LOTUS_MAX_UNCERTAIN} uncertain inputs and {count} have "
            "σ > 0: set the others to 0 or use Monte Carlo"
        )
    return None


@dataclass(frozen=True)
class Computed:
    """One dashboard update.

    Attributes:
        settings: The state it was computed for.
        pose: Scene poses (URDF base_link) for the nominal inputs.
        result: The analysis by ``settings.method``.
        first_order: The linear (GUM) result for the overlays and the budget; the same
            object as ``result`` when the method is linear.
    """

    settings: AnalysisSettings
    pose: ScenePose
    result: UncertaintyResult
    first_order: UncertaintyResult


def _check_boxes(settings: AnalysisSettings) -> None:
    """Raise ValueError naming the dashboard box (``σ q2 (°)``...) of a bad number."""
    boxes = [(f"σ q{i + 1} (°)", v) for i, v in enumerate(settings.joint_sigma_deg)]
    boxes += [(f"σ s{a} (µm)", v) for a, v in zip("xyz", settings.stage_sigma_um, strict=True)]
    boxes += [(f"q{i + 1} (°)", v) for i, v in enumerate(settings.joints_deg)]
    boxes += [(f"s{a} (mm)", v) for a, v in zip("xyz", settings.stage_mm, strict=True)]
    for label, value in boxes:
        if not np.isfinite(value):
            raise ValueError(f"{label} is {value}; it must be a finite number")
        if label.startswith("σ") and value < 0:
            raise ValueError(f"{label} is {value}; a standard uncertainty must be >= 0")


def check_settings(settings: AnalysisSettings) -> None:
    """Raise ValueError, naming the bad value, if ``settings`` cannot be analysed."""
    _check_boxes(settings)
    settings.check()
    settings.to_inputs(robot_model(settings.robot))
    if settings.method == "lotus":
        reason = lotus_unavailable_reason(settings)
        if reason is not None:
            raise ValueError(reason)
    if settings.method == "mc" and settings.samples < 2000:
        # JCGM 101 7.2.1: M >= 100 / (1 - p) for a 95 % coverage interval.
        raise ValueError(
            f"Monte Carlo needs at least 2000 samples for 95 % intervals, got {settings.samples}"
        )


def compute(
    settings: AnalysisSettings, model: tuple[AugmentedRobot, Chain] | None = None
) -> Computed:
    """Run the analysis of ``settings`` and the first-order overlay; return everything shown.

    ``model`` replaces the nominal robot of ``settings.robot`` (robot and its chain), e.g.
    with the DH table a UR controller publishes.
    """
    check_settings(settings)
    robot, chain = (
        (robot_model(settings.robot), chain_model(settings.robot)) if model is None else model
    )
    inputs = settings.to_inputs(robot)
    result = analyze(
        robot,
        inputs,
        settings.method,
        samples=settings.samples,
        seed=settings.seed,
        adaptive=settings.adaptive,
        validate=settings.validate,
        cloud_points=CLOUD_POINTS,
        chain=chain,
    )
    first_order = (
        result if settings.method == "linear" else analyze(robot, inputs, "linear", chain=chain)
    )
    pose = scene_pose(robot, np.asarray(inputs.nominal[:9]), chain)
    return Computed(settings=settings, pose=pose, result=result, first_order=first_order)
