"""What the dashboard computes for one request: the analysis, its first-order overlay, poses.

The dashboard reads its controls into one ``app.formats.request.AnalysisRequest`` (checked
and converted to SI once, the robot model in use included); everything here takes that
request, so the dashboard does no unit conversion, check or maths of its own and
``request.to_command()`` reproduces what it shows.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from app.dashboard.geometry import ScenePose, scene_pose
from app.formats.request import AnalysisRequest, AnalysisSettings
from app.workflows.analysis import run_analysis
from kinematics.chain import Chain, build_chain
from kinematics.model import AugmentedRobot, make_robot
from kinematics.montecarlo import MIN_TRIALS
from kinematics.results import UncertaintyResult

DASHBOARD_SAMPLES = 30_000
"""Default Monte Carlo trials in the dashboard: std to ~0.4 % (1/sqrt(2M)) and a smooth
101-bin histogram, while a slider update stays well under 50 ms on this machine."""
DASHBOARD_MIN_SAMPLES = MIN_TRIALS
"""The dashboard refuses fewer trials than a 95 % interval needs (JCGM 101 7.2.1)."""
CLOUD_POINTS = 1500
"""Monte Carlo points sent to the browser for the cloud (a subsample)."""


@functools.lru_cache(maxsize=8)
def robot_model(name: str) -> AugmentedRobot:
    """Return the (immutable) augmented robot model ``name``, built once."""
    return make_robot(name)


@functools.lru_cache(maxsize=8)
def chain_model(name: str) -> Chain:
    """Return the kinematic chain of robot ``name``, built once (its data is per thread)."""
    return build_chain(robot_model(name))


@dataclass(frozen=True)
class Computed:
    """One dashboard update.

    Attributes:
        request: The request it was computed for.
        pose: Scene poses (URDF base_link) for the nominal inputs.
        result: The analysis by ``request.settings.method``; it carries the first-order
            propagation the overlays use and its budget (``result.first_order``,
            ``result.budget``).
    """

    request: AnalysisRequest
    pose: ScenePose
    result: UncertaintyResult

    @property
    def settings(self) -> AnalysisSettings:
        """Return the settings of the request, as typed."""
        return self.request.settings


def compute(request: AnalysisRequest) -> Computed:
    """Run the analysis of ``request``; return everything the dashboard shows of it."""
    result = run_analysis(request, cloud_points=CLOUD_POINTS)
    pose = scene_pose(request.robot, request.inputs.nominal[:9], request.chain)
    return Computed(request=request, pose=pose, result=result)
