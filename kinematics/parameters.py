"""Every named input of the uncertainty budget: the pose readings and the model's parameters.

A *parameter vector* ``x`` has one entry per name of ``PARAMETER_NAMES`` (54), in SI
units (``SI_UNITS``). Its first nine entries are the augmented robot's inputs of
``kinematics.model`` (joint angles q1..q6 in rad, stage displacements sx, sy, sz in m);
the rest are deviations of the model from its nominal geometry, zero for the nominal
robot:

- ``theta1..6`` (rad) joint zero offsets, added to the DH theta like an encoder error;
- ``d1..6``, ``a1..6`` (m) DH length errors; ``alpha1..6`` (rad) twist errors;
- ``beta2``, ``beta3`` (rad) Hayati rotations ``Ry(beta)`` at the end of links 2 and 3,
  tilting the nearly parallel axes 3 and 4 against 2 and 3;
- ``mount_x/y/z`` (m), ``mount_rx/ry/rz`` (rad) the flange-to-stage mounting error in the
  flange frame: ``flange2stage' = [[Rz(rz) Ry(ry) Rx(rx) R0, t0 + (x, y, z)]]`` for the
  nominal mounting ``[[R0, t0]]`` (a rotation about the stage origin, in flange axes);
- ``square_xy/xz/yz`` (rad) stage squareness (``StageConfig.squareness_rad``);
- ``scale_x/y/z`` (1, i.e. 1e-6 per ppm) stage scale errors (``StageConfig.scale``);
- ``quant1..6`` (rad) encoder quantisation errors, added to the joint angle like q
  (typed in counts of ``ENCODER_COUNT_RAD``);
- ``dT`` (K) temperature offset from calibration: every DH a and d becomes
  ``(a + da) (1 + cte dT)`` with the expansion coefficient ``cte_per_k``.

The link transform is ``T_i = Rz(theta_i + dtheta_i + q_i + quant_i) Tz(d_i) Tx(a_i)
Rx(alpha_i) Ry(beta_i)`` (standard DH, the paper's eq. 1, with Hayati's beta), the end
point ``p = T_1 ... T_6 (t + R U diag(1 + scale) s)`` with U the stage axes.

``end_pose`` evaluates the model for batches of vectors, ``pose_jacobian`` gives its exact
derivatives with respect to any subset of names from the screw form of each elementary
motion (a rotation about unit axis w through point o moves the end point by
``w x (p - o)``; a translation along v by ``v``), and ``apply_deviations`` folds the model
deviations into an ``AugmentedRobot`` (``kinematics.chain`` then gives the same end point).
Pure numpy, batched on leading axes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.model import INPUT_NAMES, AugmentedRobot
from kinematics.robots import DHTable, StageConfig

# Linear expansion of aluminium, 23e-6 / K (the UR5's links are aluminium tubes).
DEFAULT_CTE_PER_K = 23e-6
# One count of a 20-bit absolute encoder (RLS AksIM on every UR joint, paper 2.1).
ENCODER_COUNT_RAD = 2.0 * np.pi / 2**20

GROUPS: tuple[str, ...] = ("encoders", "geometry", "stage", "mounting", "thermal")


def _numbered(prefix: str, numbers: Sequence[int] = range(1, 7)) -> tuple[str, ...]:
    return tuple(f"{prefix}{i}" for i in numbers)


_BLOCKS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    # (names, group, SI unit)
    (INPUT_NAMES[:6], "encoders", "rad"),
    (INPUT_NAMES[6:], "stage", "m"),
    (_numbered("theta"), "geometry", "rad"),
    (_numbered("d"), "geometry", "m"),
    (_numbered("a"), "geometry", "m"),
    (_numbered("alpha"), "geometry", "rad"),
    (("beta2", "beta3"), "geometry", "rad"),
    (("mount_x", "mount_y", "mount_z"), "mounting", "m"),
    (("mount_rx", "mount_ry", "mount_rz"), "mounting", "rad"),
    (("square_xy", "square_xz", "square_yz"), "stage", "rad"),
    (("scale_x", "scale_y", "scale_z"), "stage", "1"),
    (_numbered("quant"), "encoders", "rad"),
    (("dT",), "thermal", "K"),
)

PARAMETER_NAMES: tuple[str, ...] = tuple(n for names, _, _ in _BLOCKS for n in names)
N_PARAMETERS = len(PARAMETER_NAMES)
GROUP_OF: dict[str, str] = {n: g for names, g, _ in _BLOCKS for n in names}
SI_UNITS: dict[str, str] = {n: u for names, _, u in _BLOCKS for n in names}
INDEX: dict[str, int] = {n: i for i, n in enumerate(PARAMETER_NAMES)}
# Names that are model parameters (``apply_deviations``), not readings of the pose.
MODEL_NAMES: tuple[str, ...] = tuple(
    n for n in PARAMETER_NAMES if n not in INPUT_NAMES and not n.startswith("quant")
)

# Slices of the parameter vector, in the order of ``_BLOCKS``.
Q = slice(0, 6)
S = slice(6, 9)
THETA = slice(9, 15)
D = slice(15, 21)
A = slice(21, 27)
ALPHA = slice(27, 33)
BETA = slice(33, 35)
MOUNT_T = slice(35, 38)
MOUNT_R = slice(38, 41)
SQUARE = slice(41, 44)
SCALE = slice(44, 47)
QUANT = slice(47, 53)
DT = 53
# The DH link (0-based) each beta belongs to.
BETA_LINKS = (1, 2)


def check_names(names: Sequence[str]) -> tuple[str, ...]:
    """Return ``names`` as a tuple after checking each is a parameter, once.

    Raises:
        ValueError: naming the unknown or repeated name and listing the valid ones.
    """
    seen: set[str] = set()
    for name in names:
        if name not in INDEX:
            raise ValueError(f"unknown input {name!r}; valid inputs: {', '.join(PARAMETER_NAMES)}")
        if name in seen:
            raise ValueError(f"input {name!r} is given twice")
        seen.add(name)
    return tuple(names)


def indices(names: Sequence[str]) -> NDArray[np.intp]:
    """Return the positions of ``names`` in the parameter vector (checked)."""
    return np.array([INDEX[n] for n in check_names(names)], dtype=np.intp)


def parameter_vector(
    joints_rad: ArrayLike,
    stage_m: ArrayLike,
    deviations: Mapping[str, float] | None = None,
) -> NDArray[np.float64]:
    """Return the parameter vector (..., 54) of a pose and named deviations.

    Args:
        joints_rad: Shape (..., 6), joint readings in rad.
        stage_m: Shape (..., 3), stage displacements in m; same leading shape.
        deviations: Name -> SI value; a ``q`` or ``s`` name adds to the reading.
    """
    q = np.asarray(joints_rad, dtype=np.float64)
    s = np.asarray(stage_m, dtype=np.float64)
    if q.shape[-1:] != (6,) or s.shape[-1:] != (3,) or q.shape[:-1] != s.shape[:-1]:
        raise ValueError(
            f"joints must have shape (..., 6) and stage (..., 3) alike, got {q.shape}, {s.shape}"
        )
    x = np.zeros(q.shape[:-1] + (N_PARAMETERS,))
    x[..., Q] = q
    x[..., S] = s
    for name, value in (deviations or {}).items():
        check_names([name])
        x[..., INDEX[name]] += float(value)
    return x


def _as_vectors(x: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape[-1:] != (N_PARAMETERS,):
        raise ValueError(
            f"expected parameter vectors of shape (..., {N_PARAMETERS}), got {arr.shape}"
        )
    return arr


def _rot(axis: int, angle: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return shape (..., 3, 3): rotations by ``angle`` (...) about base axis 0, 1 or 2."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def _link_rotations(*cos_sin: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return shape (..., 3, 3): Rz(theta) Rx(alpha) Ry(beta), written out, from the
    cosines and sines of theta, alpha and beta (each (...)), in that order."""
    ct, st, ca, sa, cb, sb = cos_sin
    out = np.empty(ct.shape + (3, 3))
    # Rz Rx = [[ct, -st ca, st sa], [st, ct ca, -ct sa], [0, sa, ca]]; then Ry mixes
    # columns 0 and 2 by beta and keeps column 1.
    first = (ct, st, np.zeros_like(ct))
    third = (st * sa, -ct * sa, ca)
    for row in range(3):
        out[..., row, 0] = first[row] * cb - third[row] * sb
        out[..., row, 2] = first[row] * sb + third[row] * cb
    out[..., 0, 1], out[..., 1, 1], out[..., 2, 1] = -st * ca, ct * ca, sa
    return out


def _stage_axes(square: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Return the unit axes (..., 3, 3) and their derivatives d u_y/d xy, d u_z/d xz, d u_z/d yz.

    Same convention as ``StageConfig.axes_stage``: u_y = (sin xy, cos xy, 0),
    u_z = v / |v| with v = (sin xz, sin yz, 1).
    """
    lead = square.shape[:-1]
    s, c = np.sin(square), np.cos(square)  # (..., 3): xy, xz, yz
    norm = np.sqrt(1.0 + s[..., 1] ** 2 + s[..., 2] ** 2)[..., None]
    axes = np.zeros(lead + (3, 3))
    axes[..., 0, 0] = 1.0
    axes[..., 0, 1], axes[..., 1, 1] = s[..., 0], c[..., 0]
    axes[..., 0, 2], axes[..., 1, 2], axes[..., 2, 2] = s[..., 1], s[..., 2], 1.0
    uz = axes[..., :, 2] = axes[..., :, 2] / norm
    duy_xy = np.zeros(lead + (3,))
    duy_xy[..., 0], duy_xy[..., 1] = c[..., 0], -s[..., 0]
    # d(v/|v|) = (dv - u (u . dv)) / |v|, for dv along x (xz) and along y (yz)
    duz_xz = -uz * (uz[..., 0] * c[..., 1])[..., None]
    duz_xz[..., 0] += c[..., 1]
    duz_yz = -uz * (uz[..., 1] * c[..., 2])[..., None]
    duz_yz[..., 1] += c[..., 2]
    return axes, duy_xy, duz_xz / norm, duz_yz / norm


@dataclass(frozen=True)
class _Frames:
    """What ``_forward`` keeps for the Jacobian (leading shape ``...`` of the vectors)."""

    z_prev: NDArray[np.float64]  # (..., 6, 3): joint i's axis z_{i-1}
    o_prev: NDArray[np.float64]  # (..., 6, 3): its origin o_{i-1}
    x_link: NDArray[np.float64]  # (..., 6, 3): the a / alpha direction x_i
    y_link: NDArray[np.float64]  # (..., 6, 3): the beta axis (y after Rx(alpha))
    o_link: NDArray[np.float64]  # (..., 6, 3): origin o_i
    a_base: NDArray[np.float64]  # (..., 6): a + da before thermal scaling
    d_base: NDArray[np.float64]  # (..., 6): d + dd likewise
    thermal: NDArray[np.float64]  # (...,): 1 + cte dT
    rot_flange: NDArray[np.float64]  # (..., 3, 3)
    mount_parts: tuple[NDArray[np.float64], ...]  # Rz, Ry (..., 3, 3)
    stage_origin: NDArray[np.float64]  # (..., 3) base frame
    rot_stage: NDArray[np.float64]  # (..., 3, 3)
    axes: tuple[NDArray[np.float64], ...]  # unit axes (..., 3, 3) and derivatives
    commanded: NDArray[np.float64]  # (..., 3): stage readings s
    scale: NDArray[np.float64]  # (..., 3): 1 + the total scale error of each axis
    position: NDArray[np.float64]  # (..., 3)


def _forward(robot: AugmentedRobot, x: NDArray[np.float64], cte_per_k: float) -> _Frames:
    dh, stage = robot.dh, robot.stage
    lead = x.shape[:-1]
    thermal = 1.0 + cte_per_k * x[..., DT]
    theta = dh.theta + x[..., THETA] + x[..., Q] + x[..., QUANT]
    d_base = dh.d + x[..., D]
    a_base = dh.a + x[..., A]
    alpha = dh.alpha + x[..., ALPHA]
    beta = np.broadcast_to(dh.beta, lead + (6,)).copy()
    beta[..., BETA_LINKS] += x[..., BETA]
    d = d_base * thermal[..., None]
    a = a_base * thermal[..., None]
    # Link i turns the frame by Rz(theta_i) Rx(alpha_i) Ry(beta_i), made at once for all
    # six; the chain of frames is then one small product per link. The columns a link
    # needs between its factors are sums of its incoming frame's columns (Rz keeps z, Rx
    # keeps x), and the origins are the running sum of the d and a steps.
    cos_t, sin_t, cos_a, sin_a = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    link = _link_rotations(cos_t, sin_t, cos_a, sin_a, np.cos(beta), np.sin(beta))
    incoming = np.empty(lead + (6, 3, 3))
    rot = np.zeros(lead + (3, 3))
    rot[..., [0, 1, 2], [0, 1, 2]] = 1.0
    for i in range(6):
        incoming[..., i, :, :] = rot
        rot = rot @ link[..., i, :, :]
    x_in, y_in, z_in = incoming[..., :, 0], incoming[..., :, 1], incoming[..., :, 2]
    cos_t, sin_t, cos_a, sin_a = (v[..., None] for v in (cos_t, sin_t, cos_a, sin_a))
    x_link = x_in * cos_t + y_in * sin_t  # x after Rz(theta)
    y_link = (y_in * cos_t - x_in * sin_t) * cos_a + z_in * sin_a  # y after Rz Rx
    o_link = np.cumsum(z_in * d[..., None] + x_link * a[..., None], axis=-2)
    o_prev = np.concatenate([np.zeros(lead + (1, 3)), o_link[..., :5, :]], axis=-2)
    pos = o_link[..., 5, :]
    rz, ry = _rot(2, x[..., MOUNT_R][..., 2]), _rot(1, x[..., MOUNT_R][..., 1])
    rot_err = rz @ ry @ _rot(0, x[..., MOUNT_R][..., 0])
    t_mount = stage.flange2stage[:3, 3] + x[..., MOUNT_T]
    origin = pos + np.einsum("...ij,...j->...i", rot, t_mount)
    rot_stage = rot @ rot_err @ stage.flange2stage[:3, :3]
    axes = _stage_axes(stage.squareness_rad + x[..., SQUARE])
    scale = 1.0 + stage.scale + x[..., SCALE]
    travel = x[..., S] * scale
    local = np.einsum("...ij,...j->...i", axes[0], travel)
    position = origin + np.einsum("...ij,...j->...i", rot_stage, local)
    return _Frames(
        z_prev=z_in,
        o_prev=o_prev,
        x_link=x_link,
        y_link=y_link,
        o_link=o_link,
        a_base=a_base,
        d_base=d_base,
        thermal=thermal,
        rot_flange=rot,
        mount_parts=(rz, ry),
        stage_origin=origin,
        rot_stage=rot_stage,
        axes=axes,
        commanded=x[..., S],
        scale=scale,
        position=position,
    )


def end_pose(
    robot: AugmentedRobot, x: ArrayLike, cte_per_k: float = DEFAULT_CTE_PER_K
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (rotation (..., 3, 3), position (..., 3) m) of the stage end point, DH base frame.

    Args:
        robot: The nominal model the deviations apply to.
        x: Shape (..., 54), parameter vectors (SI, see the module docstring).
        cte_per_k: Linear expansion coefficient of the links in 1/K, for ``dT``.
    """
    f = _forward(robot, _as_vectors(x), cte_per_k)
    return f.rot_stage, f.position


def end_position(
    robot: AugmentedRobot, x: ArrayLike, cte_per_k: float = DEFAULT_CTE_PER_K
) -> NDArray[np.float64]:
    """Return shape (..., 3): the end-point position (m) for parameter vectors (..., 54)."""
    return end_pose(robot, x, cte_per_k)[1]


def _rotation_columns(
    axes: NDArray[np.float64], origins: NDArray[np.float64], p: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Return (..., k, 6): the (linear, angular) motion of p per radian about each axis."""
    lin = np.cross(axes, p[..., None, :] - origins)
    return np.concatenate([lin, axes], axis=-1)


def _translation_columns(directions: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate([directions, np.zeros_like(directions)], axis=-1)


def _full_jacobian(f: _Frames, cte_per_k: float) -> NDArray[np.float64]:
    """Return (..., 54, 6): row j is d(position, orientation)/d x_j."""
    p = f.position
    lead = p.shape[:-1]
    cols = np.zeros(lead + (N_PARAMETERS, 6))
    joint = _rotation_columns(f.z_prev, f.o_prev, p)
    for block in (Q, THETA, QUANT):
        cols[..., block, :] = joint
    cols[..., D, :] = _translation_columns(f.z_prev * f.thermal[..., None, None])
    cols[..., A, :] = _translation_columns(f.x_link * f.thermal[..., None, None])
    cols[..., ALPHA, :] = _rotation_columns(f.x_link, f.o_link, p)
    links = list(BETA_LINKS)
    cols[..., BETA, :] = _rotation_columns(f.y_link[..., links, :], f.o_link[..., links, :], p)
    lengths = f.z_prev * f.d_base[..., None] + f.x_link * f.a_base[..., None]
    cols[..., DT, :3] = cte_per_k * lengths.sum(axis=-2)
    rf = f.rot_flange
    cols[..., MOUNT_T, :] = _translation_columns(np.swapaxes(rf, -1, -2))
    rz, ry = f.mount_parts
    # Rerr = Rz Ry Rx: rx turns about Rz Ry e_x, ry about Rz e_y, rz about e_z (flange axes).
    w_flange = np.stack(
        [(rz @ ry)[..., :, 0], rz[..., :, 1], np.broadcast_to([0, 0, 1.0], p.shape)]
    )
    w_base = np.einsum("...ij,k...j->...ki", rf, w_flange)
    cols[..., MOUNT_R, :] = _rotation_columns(w_base, f.stage_origin[..., None, :], p)
    return _stage_columns(cols, f)


def _stage_columns(cols: NDArray[np.float64], f: _Frames) -> NDArray[np.float64]:
    """Fill the stage rows (s, squareness, scale) of ``cols`` and return it."""
    unit, duy_xy, duz_xz, duz_yz = f.axes
    rs, s, scale = f.rot_stage, f.commanded, f.scale
    axes_base = rs @ unit  # column k: axis k in the base frame
    cols[..., S, :3] = np.swapaxes(axes_base * scale[..., None, :], -1, -2)
    cols[..., SCALE, :3] = np.swapaxes(axes_base * s[..., None, :], -1, -2)
    travel = s * scale
    mv = np.einsum
    cols[..., SQUARE.start, :3] = mv("...ij,...j->...i", rs, duy_xy) * travel[..., 1, None]
    cols[..., SQUARE.start + 1, :3] = mv("...ij,...j->...i", rs, duz_xz) * travel[..., 2, None]
    cols[..., SQUARE.start + 2, :3] = mv("...ij,...j->...i", rs, duz_yz) * travel[..., 2, None]
    return cols


def pose_jacobian(
    robot: AugmentedRobot,
    x: ArrayLike,
    names: Sequence[str] | None = None,
    cte_per_k: float = DEFAULT_CTE_PER_K,
) -> NDArray[np.float64]:
    """Return shape (..., 6, k): d(position, orientation)/d(named parameters), analytic.

    Rows 0-2 are d p / d x_j (m per SI unit of x_j), rows 3-5 the angular velocity of the
    end frame in base axes per unit (pinocchio's LOCAL_WORLD_ALIGNED, as
    ``kinematics.chain.end_jacobian``; zero for every translation and stage parameter).

    Args:
        robot: The nominal model.
        x: Shape (..., 54), parameter vectors at which to differentiate.
        names: The k parameters, in the order of the columns; None for all 54.
        cte_per_k: Expansion coefficient (1/K) for ``dT``.
    """
    xv = _as_vectors(x)
    f = _forward(robot, xv, cte_per_k)
    full = _full_jacobian(f, cte_per_k)
    idx = np.arange(N_PARAMETERS) if names is None else indices(names)
    return np.swapaxes(full[..., idx, :], -1, -2)


def position_jacobian(
    robot: AugmentedRobot,
    x: ArrayLike,
    names: Sequence[str] | None = None,
    cte_per_k: float = DEFAULT_CTE_PER_K,
) -> NDArray[np.float64]:
    """Return shape (..., 3, k): d p / d(named parameters) in m per SI unit (analytic)."""
    return pose_jacobian(robot, x, names, cte_per_k)[..., :3, :]


def apply_deviations(
    robot: AugmentedRobot,
    deviations: Mapping[str, float],
    cte_per_k: float = DEFAULT_CTE_PER_K,
) -> AugmentedRobot:
    """Return ``robot`` with its geometry changed by named model deviations (SI values).

    DH theta, d, a, alpha and Hayati beta, the flange-to-stage mounting, the stage's
    squareness and scale change as the module docstring states; ``dT`` scales every a and
    d by ``1 + cte_per_k dT`` after the length errors are added. ``kinematics.chain`` of
    the result gives the end point of ``end_pose`` for the same deviations.

    Raises:
        ValueError: for an unknown name, or a reading (``q``, ``s``, ``quant``), which
            belongs to the pose, not the model.
    """
    x = np.zeros(N_PARAMETERS)
    for name, value in deviations.items():
        check_names([name])
        if name not in MODEL_NAMES:
            raise ValueError(f"{name} is a reading of the pose, not a model parameter")
        x[INDEX[name]] = float(value)
    dh, stage = robot.dh, robot.stage
    thermal = 1.0 + cte_per_k * x[DT]
    beta = dh.beta.copy()
    beta[list(BETA_LINKS)] += x[BETA]
    new_dh = DHTable(
        name=dh.name,
        d=(dh.d + x[D]) * thermal,
        a=(dh.a + x[A]) * thermal,
        alpha=dh.alpha + x[ALPHA],
        theta=dh.theta + x[THETA],
        joint_limits_rad=dh.joint_limits_rad,
        beta=beta,
    )
    rx, ry, rz = (np.array(v) for v in x[MOUNT_R])
    mount = np.eye(4)
    mount[:3, :3] = _rot(2, rz) @ _rot(1, ry) @ _rot(0, rx) @ stage.flange2stage[:3, :3]
    mount[:3, 3] = stage.flange2stage[:3, 3] + x[MOUNT_T]
    new_stage = StageConfig(
        flange2stage=mount,
        squareness_rad=stage.squareness_rad + x[SQUARE],
        travel_m=stage.travel_m,
        scale=stage.scale + x[SCALE],
    )
    return AugmentedRobot(dh=new_dh, stage=new_stage)
