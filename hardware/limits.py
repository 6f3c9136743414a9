"""Joint limits, stage travel and the validation every backend applies before moving.

Every backend calls :func:`check_pose` before anything moves, so a bad target is refused
with the same message everywhere: it names the axis, the value and the valid range. Nothing
is ever clamped into range: a target outside the limits is an operator or software mistake
that must be seen, not silently corrected.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

# UR5 (CB3 and e-Series): every joint turns +-360 deg (UR5 user manual, technical
# specifications). Labs usually narrow these on the controller; the configuration may too.
UR5_JOINT_LIMITS_RAD: NDArray[np.float64] = np.array([[-2.0 * math.pi, 2.0 * math.pi]] * 6)

# Zaber X-LSM050A: 50.8 mm travel; 0 is the home (retracted) end.
XLSM050A_TRAVEL_M = 0.0508
STAGE_TRAVEL_M: NDArray[np.float64] = np.array([[0.0, XLSM050A_TRAVEL_M]] * 3)

STAGE_AXES = ("x", "y", "z")

# The longest silence of the UR controller a lab may allow before the arm shows as lost
# (LabConfig.ur_stale_after_s; 0.25 s by default): beyond it a lost controller, and the
# stale pose a display would keep, would go unshown for too long.
RTDE_STALE_AFTER_MAX_S = 5.0


def as_limits(limits: ArrayLike, n: int, what: str) -> NDArray[np.float64]:
    """Return ``limits`` as a float array of shape (n, 2) with lower < upper on each row.

    Args:
        limits: Shape (n, 2), [lower, upper] per axis (rad or m).
        n: Number of axes expected.
        what: Name used in error messages, e.g. ``"joint limits"``.

    Raises:
        ValueError: Wrong shape, non-finite entries, or lower >= upper.
    """
    arr = np.asarray(limits, dtype=np.float64)
    if arr.shape != (n, 2):
        raise ValueError(f"{what} must have shape ({n}, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    bad = np.nonzero(arr[:, 0] >= arr[:, 1])[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{what} row {i} must have lower < upper, got [{arr[i, 0]}, {arr[i, 1]}]")
    return arr


def check_joints(joints_rad: ArrayLike, limits_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the joint target as a (6,) float array, or raise if it is not allowed.

    Args:
        joints_rad: Shape (6,), joint angles in rad.
        limits_rad: Shape (6, 2), [lower, upper] per joint in rad.

    Raises:
        ValueError: Wrong shape, NaN/inf, or a joint outside its limits; the message names
            the joint (1-based, as on the teach pendant), the value and the range in rad
            and deg.
    """
    q = np.asarray(joints_rad, dtype=np.float64)
    if q.shape != (6,):
        raise ValueError(f"joint target must have shape (6,) in rad, got shape {q.shape}")
    for i, (value, (lo, hi)) in enumerate(zip(q, limits_rad, strict=True)):
        if not math.isfinite(value):
            raise ValueError(f"joint {i + 1} target is {value}; it must be a finite angle in rad")
        if not lo <= value <= hi:
            raise ValueError(
                f"joint {i + 1} target {value:.6g} rad ({math.degrees(value):.4g} deg) is "
                f"outside the joint limits [{lo:.6g}, {hi:.6g}] rad "
                f"([{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg)"
            )
    return q


def check_stage(stage_m: ArrayLike, travel_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the stage target as a (3,) float array, or raise if it is not allowed.

    Args:
        stage_m: Shape (3,), stage x, y, z displacements in m.
        travel_m: Shape (3, 2), [lower, upper] travel per axis in m.

    Raises:
        ValueError: Wrong shape, NaN/inf, or an axis outside its travel; the message names
            the axis, the value and the travel in m and mm.
    """
    s = np.asarray(stage_m, dtype=np.float64)
    if s.shape != (3,):
        raise ValueError(f"stage target must have shape (3,) in m, got shape {s.shape}")
    for axis, value, (lo, hi) in zip(STAGE_AXES, s, travel_m, strict=True):
        if not math.isfinite(value):
            raise ValueError(f"stage {axis} target is {value}; it must be a finite length in m")
        if not lo <= value <= hi:
            raise ValueError(
                f"stage {axis} target {value:.6g} m ({value * 1e3:.4f} mm) is outside the "
                f"travel [{lo:.6g}, {hi:.6g}] m ([{lo * 1e3:.4f}, {hi * 1e3:.4f}] mm)"
            )
    return s
