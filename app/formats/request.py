"""User-facing analysis settings in the units people type (deg, mm, um), and their SI form.

The command line and the dashboard both build an ``AnalysisSettings``; it converts to the
SI ``InputModel`` in one place and back to the ``augur analyze`` flags that reproduce it.
"""

from __future__ import annotations

import dataclasses
import shlex
from dataclasses import dataclass

import numpy as np

from kinematics.inputs import InputModel, make_inputs
from kinematics.model import AugmentedRobot, check_inputs, make_robot
from kinematics.results import METHODS
from kinematics.robots import ROBOT_NAMES

DIST_CHOICES: tuple[str, ...] = ("normal", "uniform")
DEFAULT_JOINT_SIGMA_DEG = 0.1  # AksIM accuracy +/-0.1 deg read as a Gaussian sigma (paper 2.1)
DEFAULT_STAGE_SIGMA_UM = 15.0  # X-LSM050A accuracy 15 um (paper 2.2)
# The largest standard uncertainties that still describe an error of a positioned arm or
# stage rather than a different pose: 10 deg on a joint (100 times the encoders' 0.1 deg
# accuracy, and far past where any method's intervals are meaningful at the tool) and 1 mm
# on a stage axis (about 70 times its 15 um accuracy, 2 % of its 50.8 mm travel).
MAX_JOINT_SIGMA_DEG = 10.0
MAX_STAGE_SIGMA_UM = 1000.0


@dataclass(frozen=True)
class AnalysisSettings:
    """One analysis request in user units.

    Attributes:
        robot: Robot model name.
        joints_deg: Six joint angles in deg.
        stage_mm: Three stage displacements in mm.
        joint_sigma_deg: Six joint standard uncertainties in deg.
        stage_sigma_um: Three stage standard uncertainties in um.
        joint_dist: Distribution of the joint errors.
        stage_dist: Distribution of the stage errors.
        method: Propagation method.
        samples: Monte Carlo trials.
        seed: Random seed, None for fresh entropy.
        adaptive: Use the adaptive Monte Carlo procedure (JCGM 101 7.9).
        validate: Check first order against Monte Carlo (JCGM 101 section 8).
    """

    robot: str = "ur5"
    joints_deg: tuple[float, ...] = (0.0,) * 6
    stage_mm: tuple[float, ...] = (0.0,) * 3
    joint_sigma_deg: tuple[float, ...] = (DEFAULT_JOINT_SIGMA_DEG,) * 6
    stage_sigma_um: tuple[float, ...] = (DEFAULT_STAGE_SIGMA_UM,) * 3
    joint_dist: str = "normal"
    stage_dist: str = "normal"
    method: str = "mc"
    samples: int = 1_000_000
    seed: int | None = None
    adaptive: bool = False
    validate: bool = False

    def replace(self, **changes: object) -> AnalysisSettings:
        """Return a copy with some fields changed."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def check(self) -> None:
        """Raise ValueError naming the first bad value (counts, choices, samples)."""
        if self.robot not in ROBOT_NAMES:
            raise ValueError(f"unknown robot {self.robot!r}; valid: {', '.join(ROBOT_NAMES)}")
        for name, values, count in (
            ("joints-deg", self.joints_deg, 6),
            ("stage-mm", self.stage_mm, 3),
            ("joint-sigma-deg", self.joint_sigma_deg, 6),
            ("stage-sigma-um", self.stage_sigma_um, 3),
        ):
            if len(values) != count:
                raise ValueError(f"--{name} needs {count} values, got {len(values)}")
            for v in values:
                if not np.isfinite(v):
                    raise ValueError(f"--{name}: {v} is not a finite number")
        for name, values, high in (
            ("joint-sigma-deg", self.joint_sigma_deg, MAX_JOINT_SIGMA_DEG),
            ("stage-sigma-um", self.stage_sigma_um, MAX_STAGE_SIGMA_UM),
        ):
            for v in values:
                if v < 0:
                    raise ValueError(
                        f"--{name}: {v:g} is negative; a standard uncertainty must be >= 0"
                    )
                if v > high:
                    raise ValueError(
                        f"--{name}: {v:g} is above {high:g}, beyond a physically meaningful "
                        f"standard uncertainty (valid: [0, {high:g}])"
                    )
        for name, dist in (("joint-dist", self.joint_dist), ("stage-dist", self.stage_dist)):
            if dist not in DIST_CHOICES:
                raise ValueError(f"--{name} {dist!r} is unknown; valid: {', '.join(DIST_CHOICES)}")
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        if self.samples < 1:
            raise ValueError(f"--samples is {self.samples}; it must be a positive integer")

    def to_robot(self) -> AugmentedRobot:
        """Return the augmented robot model."""
        self.check()
        return make_robot(self.robot)

    def to_inputs(self, robot: AugmentedRobot | None = None) -> InputModel:
        """Return the SI input model, checked against the robot's limits."""
        self.check()
        robot = robot if robot is not None else self.to_robot()
        nominal = np.concatenate(
            [
                np.radians(np.asarray(self.joints_deg, float)),
                np.asarray(self.stage_mm, float) * 1e-3,
            ]
        )
        check_inputs(robot, nominal)
        std = np.concatenate(
            [
                np.radians(np.asarray(self.joint_sigma_deg, float)),
                np.asarray(self.stage_sigma_um, float) * 1e-6,
            ]
        )
        kinds = (self.joint_dist,) * 6 + (self.stage_dist,) * 3
        return make_inputs(nominal, std, kinds)

    def to_command(self) -> str:
        """Return the ``augur analyze`` command line that reproduces this analysis."""

        def csv(values: tuple[float, ...]) -> str:
            return ",".join(f"{v:.12g}" for v in values)

        parts = [
            "augur",
            "analyze",
            "--robot",
            self.robot,
            "--joints-deg",
            csv(self.joints_deg),
            "--stage-mm",
            csv(self.stage_mm),
            "--joint-sigma-deg",
            csv(self.joint_sigma_deg),
            "--stage-sigma-um",
            csv(self.stage_sigma_um),
            "--joint-dist",
            self.joint_dist,
            "--stage-dist",
            self.stage_dist,
            "--method",
            self.method,
        ]
        if self.method == "mc" or self.validate:
            parts += ["--samples", str(self.samples)]
        if self.seed is not None:
            parts += ["--seed", str(self.seed)]
        if self.adaptive:
            parts.append("--adaptive")
        if self.validate:
            parts.append("--validate")
        return shlex.join(parts)


# The paper's worked case (Table 2): all joints at 0, stage at 25 mm on each axis,
# only joint 1 uncertain, Gaussian with sigma = 0.1 deg.
PAPER_TABLE2 = AnalysisSettings(
    stage_mm=(25.0, 25.0, 25.0),
    joint_sigma_deg=(0.1, 0.0, 0.0, 0.0, 0.0, 0.0),
    stage_sigma_um=(0.0, 0.0, 0.0),
)
