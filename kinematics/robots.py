"""Denavit-Hartenberg tables of the supported arms and the stage that rides on the flange.

Standard DH (the paper's eq. 1, Table 1): ``T_i = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``,
followed by Hayati's ``Ry(beta_i)`` (zero in the nominal tables; a calibration sets it for
the nearly parallel joints 2 and 3, where a tilt would otherwise need d of hundreds of m).
Nominal UR tables are those published by Universal Robots (metres, radians); see
``docs/model.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

TWO_PI = 2.0 * np.pi

# Joint limits of example-robot-data's ur5_robot.urdf: +/-2 pi everywhere but the elbow.
_UR_JOINT_LIMITS_RAD = np.array(
    [
        [-TWO_PI, TWO_PI],
        [-TWO_PI, TWO_PI],
        [-np.pi, np.pi],
        [-TWO_PI, TWO_PI],
        [-TWO_PI, TWO_PI],
        [-TWO_PI, TWO_PI],
    ]
)
_UR_ALPHA_RAD = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

# name: (d1, a2, a3, d4, d5, d6) in m.
_UR_NOMINAL = {
    "ur5": (0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
    "ur5e": (0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
}
ROBOT_NAMES: tuple[str, ...] = tuple(_UR_NOMINAL)

# Zaber X-LSM050A: 50.8 mm travel from home (vendor figure; user-editable).
XLSM050A_TRAVEL_M = 0.0508


def _vector6(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (6,):
        raise ValueError(f"DH {name} must have shape (6,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"DH {name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class DHTable:
    """Standard DH parameters of a six-joint arm.

    Attributes:
        name: Model name shown to the user (``"ur5"``, ``"ur5 (calibrated)"``...).
        d: Shape (6,), link offsets in m.
        a: Shape (6,), link lengths in m.
        alpha: Shape (6,), link twists in rad.
        theta: Shape (6,), joint-angle offsets in rad added to the joint readings.
        joint_limits_rad: Shape (6, 2), lower and upper joint limits in rad.
        beta: Shape (6,), Hayati rotations about the link's final y axis in rad, applied
            after ``Rx(alpha_i)``; zero for a plain DH table.
    """

    name: str
    d: NDArray[np.float64]
    a: NDArray[np.float64]
    alpha: NDArray[np.float64]
    theta: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    joint_limits_rad: NDArray[np.float64] = field(
        default_factory=lambda: _UR_JOINT_LIMITS_RAD.copy()
    )
    beta: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        for key in ("d", "a", "alpha", "theta", "beta"):
            object.__setattr__(self, key, _vector6(key, getattr(self, key)))
        limits = np.asarray(self.joint_limits_rad, dtype=np.float64)
        if limits.shape != (6, 2) or not np.all(limits[:, 0] < limits[:, 1]):
            raise ValueError(
                f"joint_limits_rad must have shape (6, 2) with lower < upper, got {limits.tolist()}"
            )
        object.__setattr__(self, "joint_limits_rad", limits)


def robot_dh(name: str) -> DHTable:
    """Return the nominal DH table of a robot by name (``ur5`` is the CB3 UR5)."""
    key = name.lower()
    if key not in _UR_NOMINAL:
        raise ValueError(f"unknown robot {name!r}; valid robots: {', '.join(ROBOT_NAMES)}")
    d1, a2, a3, d4, d5, d6 = _UR_NOMINAL[key]
    return DHTable(
        name=key,
        d=np.array([d1, 0.0, 0.0, d4, d5, d6]),
        a=np.array([0.0, a2, a3, 0.0, 0.0, 0.0]),
        alpha=_UR_ALPHA_RAD.copy(),
    )


def calibrated_dh(
    nominal: DHTable,
    delta_theta: ArrayLike,
    delta_a: ArrayLike,
    delta_d: ArrayLike,
    delta_alpha: ArrayLike,
) -> DHTable:
    """Return ``nominal`` plus per-joint calibration deltas (rad, m), as UR controllers store them.

    Calibrated d2/d3 of hundreds of metres are valid DH (nearly parallel axes), not errors.
    """
    return DHTable(
        name=f"{nominal.name} (calibrated)",
        d=nominal.d + _vector6("delta_d", delta_d),
        a=nominal.a + _vector6("delta_a", delta_a),
        alpha=nominal.alpha + _vector6("delta_alpha", delta_alpha),
        theta=nominal.theta + _vector6("delta_theta", delta_theta),
        joint_limits_rad=nominal.joint_limits_rad,
        beta=nominal.beta,
    )


def controller_dh(
    nominal: DHTable,
    theta: ArrayLike,
    a: ArrayLike,
    d: ArrayLike,
    alpha: ArrayLike,
) -> DHTable:
    """Return the DH table a UR controller publishes (KinematicsInfo) in place of ``nominal``.

    The controller's ``a``, ``d`` and ``alpha`` are the calibrated values themselves and
    its ``theta`` the joint-angle offsets (the nominal ones are zero); only the joint
    limits are kept from ``nominal``. Calibrated d2/d3 of hundreds of metres are valid DH.
    """
    return DHTable(
        name=f"{nominal.name} (controller calibration)",
        d=_vector6("d", d),
        a=_vector6("a", a),
        alpha=_vector6("alpha", alpha),
        theta=_vector6("theta", theta),
        joint_limits_rad=nominal.joint_limits_rad,
    )


@dataclass(frozen=True)
class StageConfig:
    """The three stacked linear stages on the flange.

    The paper's eq. 2-4 read as pure translations along the stage frame's x, y and z.
    The stage frame sits at ``flange2stage`` in the flange frame. Squareness angles tilt
    the y axis towards x (``xy``) and the z axis towards x (``xz``) and towards y
    (``yz``); all zero for perfectly perpendicular axes.

    Attributes:
        flange2stage: Shape (4, 4), homogeneous transform from flange to stage frame.
        squareness_rad: Shape (3,), the angles (xy, xz, yz) in rad.
        travel_m: Shape (3, 2), lower and upper travel of x, y, z in m (0 is home).
        scale: Shape (3,), relative scale error of each axis (dimensionless; 1e-6 is
            1 ppm): a commanded displacement s moves ``s (1 + scale)`` along the axis.
    """

    flange2stage: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    squareness_rad: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    travel_m: NDArray[np.float64] = field(
        default_factory=lambda: np.tile([0.0, XLSM050A_TRAVEL_M], (3, 1))
    )
    scale: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        mount = np.asarray(self.flange2stage, dtype=np.float64)
        if mount.shape != (4, 4) or not np.all(np.isfinite(mount)):
            raise ValueError(
                f"flange2stage must be a finite (4, 4) matrix, got shape {mount.shape}"
            )
        rot = mount[:3, :3]
        if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) or np.linalg.det(rot) < 0:
            raise ValueError("flange2stage rotation block must be a proper rotation matrix")
        if not np.allclose(mount[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"flange2stage last row must be [0, 0, 0, 1], got {mount[3].tolist()}")
        square = np.asarray(self.squareness_rad, dtype=np.float64)
        if square.shape != (3,) or not np.all(np.abs(square) < 0.1):
            raise ValueError(
                f"squareness_rad must be 3 angles each within +/-0.1 rad, got {square.tolist()}"
            )
        travel = np.asarray(self.travel_m, dtype=np.float64)
        if travel.shape != (3, 2) or not np.all(travel[:, 0] < travel[:, 1]):
            raise ValueError(
                f"travel_m must have shape (3, 2) with lower < upper, got {travel.tolist()}"
            )
        scale = np.asarray(self.scale, dtype=np.float64)
        # 1 % is far beyond any stage's scale error; larger is a unit mistake (ppm typed as 1).
        if scale.shape != (3,) or not np.all(np.abs(scale) < 0.01):
            raise ValueError(
                f"scale must be 3 relative errors each within +/-0.01, got {scale.tolist()}"
            )
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "flange2stage", mount)
        object.__setattr__(self, "squareness_rad", square)
        object.__setattr__(self, "travel_m", travel)

    def axes_stage(self) -> NDArray[np.float64]:
        """Return shape (3, 3): column k is the unit direction of stage axis k (stage frame)."""
        xy, xz, yz = self.squareness_rad
        ux = np.array([1.0, 0.0, 0.0])
        uy = np.array([np.sin(xy), np.cos(xy), 0.0])
        uz = np.array([np.sin(xz), np.sin(yz), 1.0])
        uz /= np.linalg.norm(uz)
        return np.column_stack([ux, uy, uz])

    def displacement_axes(self) -> NDArray[np.float64]:
        """Return shape (3, 3): column k is axis k's displacement per commanded metre.

        ``axes_stage`` scaled by ``1 + scale``; equal to it for a stage without scale error.
        """
        return self.axes_stage() * (1.0 + self.scale)[None, :]
