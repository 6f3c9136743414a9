"""The augmented robot: a six-joint arm followed by three linear stage axes (nine inputs).

The input vector is ``x = (q1, ..., q6, sx, sy, sz)``: joint angles in rad, then stage
displacements in m. Positions are those of the stage end point in the DH base frame of
the paper's Table 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.robots import DHTable, StageConfig, robot_dh

N_JOINTS = 6
N_INPUTS = 9
INPUT_NAMES: tuple[str, ...] = ("q1", "q2", "q3", "q4", "q5", "q6", "sx", "sy", "sz")
AXIS_NAMES: tuple[str, ...] = ("x", "y", "z")


@dataclass(frozen=True)
class AugmentedRobot:
    """A DH arm with the stage on its flange.

    Attributes:
        dh: The arm's DH table.
        stage: The stage geometry and travel.
    """

    dh: DHTable
    stage: StageConfig = field(default_factory=StageConfig)

    @property
    def name(self) -> str:
        """Return the arm's model name."""
        return self.dh.name

    @property
    def limits(self) -> NDArray[np.float64]:
        """Return shape (9, 2): valid range of each input (rad for joints, m for the stage)."""
        return np.vstack([self.dh.joint_limits_rad, self.stage.travel_m])


def make_robot(name: str = "ur5", stage: StageConfig | None = None) -> AugmentedRobot:
    """Return the augmented robot with the nominal DH table of ``name``."""
    return AugmentedRobot(dh=robot_dh(name), stage=stage if stage is not None else StageConfig())


def _describe(index: int, value: float) -> str:
    if index < N_JOINTS:
        return f"{INPUT_NAMES[index]} = {np.degrees(value):.6g} deg"
    return f"{INPUT_NAMES[index]} = {value * 1e3:.6g} mm"


def _describe_range(index: int, low: float, high: float) -> str:
    if index < N_JOINTS:
        return f"[{np.degrees(low):.6g}, {np.degrees(high):.6g}] deg"
    return f"[{low * 1e3:.6g}, {high * 1e3:.6g}] mm"


def check_inputs(robot: AugmentedRobot, x: ArrayLike) -> NDArray[np.float64]:
    """Return ``x`` as a float64 array of shape (9,) after checking it is inside the limits.

    Raises:
        ValueError: naming the offending input, its value and the valid range.
    """
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (N_INPUTS,):
        raise ValueError(
            f"expected {N_INPUTS} inputs (6 joint angles, 3 stage displacements), "
            f"got shape {arr.shape}"
        )
    # One pass in Python floats (nine values: numpy's calls would cost more than the
    # comparisons). A relative margin of 1e-12 admits a value typed exactly at the limit.
    for i, (value, (low, high)) in enumerate(zip(arr.tolist(), robot.limits.tolist(), strict=True)):
        if not math.isfinite(value):
            raise ValueError(f"input {INPUT_NAMES[i]} is {value}; it must be a finite number")
        tol = 1e-12 * max(1.0, abs(low), abs(high))
        if not low - tol <= value <= high + tol:
            raise ValueError(
                f"{_describe(i, value)} is outside its valid range {_describe_range(i, low, high)}"
            )
    return arr
