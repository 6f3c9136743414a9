"""Inverse kinematics of UR-type arms and of the augmented robot's end point.

A UR-type arm has the standard DH structure ``alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)``,
``a = (0, a2, a3, 0, 0, 0)``, ``d = (d1, 0, 0, d4, d5, d6)``: joints 2-4 are parallel and
joints 5-6 sit at fixed offsets, so a flange pose has up to eight joint solutions in
closed form (Hawkins, "Analytic inverse kinematics for the Universal Robots UR-5/UR-10
arms", 2013; re-derived here, see ``_closed_form``):

- the wrist point ``p5 = p6 - d6 z6`` lies ``d4`` off the arm plane: two shoulder angles;
- ``z1 . z6 = cos(theta5)`` and ``p6 . z1 = d4 + d6 cos(theta5)``: two wrist angles;
- joints 2 and 3 are then a planar two-link arm: two elbow angles.

A calibrated table (a controller's, with small a1, d2, alpha errors...) breaks the closed
form; its solutions are those of the nominal-structure table with the same lengths,
refined by Newton steps on the exact model until the flange pose matches to 1e-9 m and
1e-9 rad (a solution that does not get there is dropped, never returned as exact).

Angles 2 pi apart are the same configuration: each branch is reported once, with the
representative inside the joint limits nearest the start joints. Everything is batched
on the leading axis and written in numpy (stacks of 4 x 4 matrices).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.model import N_JOINTS, AugmentedRobot
from kinematics.robots import DHTable

TWO_PI = 2.0 * np.pi
UR_ALPHA_RAD = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])
# Residuals the refined solutions must meet (the figure: float64 reaches 1e-15 m
# on an exact closed form, Newton on a calibrated table 1e-13 m in three or four steps).
POSITION_TOL_M = 1e-9
ROTATION_TOL_RAD = 1e-9
MAX_NEWTON_STEPS = 30
# A cosine beyond +/-1 by less than this is rounding of a boundary pose, not unreachability.
_COS_SLACK = 1e-10
# For a calibrated table the closed form is only a first guess: a cosine a little beyond
# +/-1 there may still be a solution of the exact model, which Newton then finds or not.
_GUESS_SLACK = 1e-2
# Largest Newton step (rad, any joint): keeps a step from jumping to another branch.
_MAX_STEP_RAD = 0.3
# Steps of the continuation from the UR structure to a calibrated table.
HOMOTOPY_STEPS = 4
# |sin(theta5)| below this is the wrist singularity, where theta6 is free (taken from start).
_WRIST_SINGULAR = 1e-10


@dataclass(frozen=True)
class Branch:
    """One of the eight solution families, by the signs chosen in the closed form.

    Attributes:
        index: 0-7, ``4 * shoulder + 2 * wrist + elbow`` with each bit 1 for the minus sign.
        shoulder: +1 or -1, the sign of the arccos in theta1.
        wrist: +1 or -1, the sign of theta5.
        elbow: +1 or -1, the sign of theta3.
    """

    index: int
    shoulder: int
    wrist: int
    elbow: int

    @property
    def label(self) -> str:
        """Return a short human name, e.g. ``"shoulder left, elbow up, wrist not flipped"``.

        Which sign is 'left' or 'up' is fixed by the UR's usual poses: shoulder left is
        the +arccos root (upper arm on the base's -y side at theta1 = 0 for a target in
        front), elbow up is the theta3 sign whose elbow sits above the shoulder-wrist line
        in that pose, wrist flipped is theta5 < 0.
        """
        shoulder = "left" if self.shoulder > 0 else "right"
        up = (self.elbow > 0) == (self.shoulder > 0)
        elbow = "up" if up else "down"
        wrist = "flipped" if self.wrist < 0 else "not flipped"
        return f"shoulder {shoulder}, elbow {elbow}, wrist {wrist}"

    @property
    def short(self) -> str:
        """Return a compact tag such as ``L-U-N`` (shoulder, elbow, wrist)."""
        parts = self.label.replace(",", "").split()
        return f"{parts[1][0].upper()}-{parts[3][0].upper()}-{'F' if self.wrist < 0 else 'N'}"


def _make_branches() -> tuple[Branch, ...]:
    out = []
    for index in range(8):
        sign = [1 - 2 * ((index >> bit) & 1) for bit in (2, 1, 0)]
        out.append(Branch(index=index, shoulder=sign[0], wrist=sign[1], elbow=sign[2]))
    return tuple(out)


BRANCHES: tuple[Branch, ...] = _make_branches()


def is_ur_type(dh: DHTable, tol: float = 1e-6) -> bool:
    """Return True if ``dh`` has the exact UR structure (the closed form is then exact)."""
    return bool(
        np.allclose(dh.alpha, UR_ALPHA_RAD, atol=tol, rtol=0.0)
        and np.allclose(dh.a[[0, 3, 4, 5]], 0.0, atol=tol, rtol=0.0)
        and np.allclose(dh.d[[1, 2]], 0.0, atol=tol, rtol=0.0)
    )


def _link(d: float, a: float, alpha: float, theta: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` for angles of shape (...), as (..., 4, 4)."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    out = np.zeros((*np.shape(theta), 4, 4))
    out[..., 0, 0] = ct
    out[..., 0, 1] = -st * ca
    out[..., 0, 2] = st * sa
    out[..., 0, 3] = a * ct
    out[..., 1, 0] = st
    out[..., 1, 1] = ct * ca
    out[..., 1, 2] = -ct * sa
    out[..., 1, 3] = a * st
    out[..., 2, 1] = sa
    out[..., 2, 2] = ca
    out[..., 2, 3] = d
    out[..., 3, 3] = 1.0
    return out


def _inverse(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the inverse of rigid transforms (..., 4, 4)."""
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def dh_frames(dh: DHTable, q: ArrayLike) -> NDArray[np.float64]:
    """Return shape (..., 7, 4, 4): DH frames 0 (base, identity) to 6 (flange) for joints q.

    Args:
        dh: The DH table (its theta offsets are added to ``q``).
        q: Shape (..., 6), joint angles in rad.
    """
    qv = np.asarray(q, dtype=np.float64)
    out = np.empty((*qv.shape[:-1], 7, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    for i in range(N_JOINTS):
        link = _link(float(dh.d[i]), float(dh.a[i]), float(dh.alpha[i]), qv[..., i] + dh.theta[i])
        out[..., i + 1, :, :] = out[..., i, :, :] @ link
    return out


def flange_transform(dh: DHTable, q: ArrayLike) -> NDArray[np.float64]:
    """Return shape (..., 4, 4): the flange pose in the DH base frame for joints q (..., 6).

    Compiled (the same products as ``dh_frames``, which keeps every frame).
    """
    qv = np.asarray(q, dtype=np.float64)
    flat = np.ascontiguousarray(qv.reshape(-1, N_JOINTS))
    consts = np.concatenate([dh.theta, dh.d, dh.a, np.cos(dh.alpha), np.sin(dh.alpha)])
    out = np.empty((flat.shape[0], 4, 4))
    # Imported here, not with the module: the kernel is numba's (about 0.4 s of CPU to
    # import), and the dashboard imports this module at its start for ``BRANCHES``.
    from kinematics.plan_kernels import flange_kernel

    flange_kernel(flat, consts, out)
    return out.reshape(*qv.shape[:-1], 4, 4)


def _clip_cos(c: NDArray[np.float64], slack: float) -> NDArray[np.float64]:
    """Return arccos of ``c`` where |c| <= 1 + slack, NaN elsewhere."""
    ok = np.abs(c) <= 1.0 + slack
    return np.where(ok, np.arccos(np.clip(c, -1.0, 1.0)), np.nan)


def _closed_form(
    dh: DHTable, target: NDArray[np.float64], q6_free: NDArray[np.float64], slack: float
) -> NDArray[np.float64]:
    """Return shape (N, 8, 6): DH angles (theta_i + q_i) of the eight branches, NaN if absent.

    Uses the lengths of ``dh`` on the exact UR structure (d2 + d3 + d4 is the offset of
    the arm plane). ``target`` is (N, 4, 4); ``q6_free`` (N,) is the theta6 taken at the
    wrist singularity; a cosine up to ``1 + slack`` counts as reachable.
    """
    d1, a2, a3, d5, d6 = (float(v) for v in (dh.d[0], dh.a[1], dh.a[2], dh.d[4], dh.d[5]))
    d4 = float(dh.d[1] + dh.d[2] + dh.d[3])
    n = target.shape[0]
    out = np.full((n, 8, 6), np.nan)
    p6 = target[:, :3, 3]
    z6 = target[:, :3, 2]
    p5 = p6 - d6 * z6
    r = np.hypot(p5[:, 0], p5[:, 1])
    psi = np.arctan2(p5[:, 1], p5[:, 0])
    phi = _clip_cos(np.divide(d4, r, out=np.full_like(r, np.inf), where=r > 0.0), slack)
    for s_sh in (1, -1):
        th1 = psi + s_sh * phi + np.pi / 2
        z1 = np.stack([np.sin(th1), -np.cos(th1), np.zeros_like(th1)], axis=-1)
        c5 = (np.einsum("ni,ni->n", p6, z1) - d4) / d6
        acos5 = _clip_cos(c5, slack)
        # z1 in flange coordinates is (s5 c6, -s5 s6, c5) (module docstring).
        w = np.einsum("nji,nj->ni", target[:, :3, :3], z1)
        for s_wr in (1, -1):
            th5 = s_wr * acos5
            s5 = np.sin(th5)
            singular = np.abs(s5) < _WRIST_SINGULAR
            safe = np.where(singular, 1.0, s5)
            th6 = np.where(singular, q6_free, np.arctan2(-w[:, 1] / safe, w[:, 0] / safe))
            a1_inv = _inverse(_link(d1, 0.0, np.pi / 2, th1))
            a56 = _link(d5, 0.0, -np.pi / 2, th5) @ _link(d6, 0.0, 0.0, th6)
            t14 = a1_inv @ target @ _inverse(a56)
            p13 = np.einsum("nij,j->ni", t14, np.array([0.0, -d4, 0.0, 1.0]))
            x, y = p13[:, 0], p13[:, 1]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            acos3 = _clip_cos(c3, slack)
            th234 = np.arctan2(t14[:, 1, 0], t14[:, 0, 0])
            for s_el in (1, -1):
                th3 = s_el * acos3
                th2 = np.arctan2(y, x) - np.arctan2(a3 * np.sin(th3), a2 + a3 * np.cos(th3))
                th4 = th234 - th2 - th3
                index = 4 * (s_sh < 0) + 2 * (s_wr < 0) + (s_el < 0)
                out[:, index] = np.stack([th1, th2, th3, th4, th5, th6], axis=-1)
    return out


def _log_rotation(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return rotation vectors (..., 3) of rotations (..., 3, 3) (angles below pi - 1e-6)."""
    cos_angle = np.clip(0.5 * (np.trace(rot, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    angle = np.arccos(cos_angle)
    sin_angle = np.sin(angle)
    # angle / (2 sin angle), with its series below 1e-4 rad where sin loses digits.
    scale = np.where(
        angle < 1e-4,
        0.5 + angle * angle / 12.0,
        0.5 * angle / np.where(angle < 1e-4, 1.0, sin_angle),
    )
    vee = np.stack(
        [
            rot[..., 2, 1] - rot[..., 1, 2],
            rot[..., 0, 2] - rot[..., 2, 0],
            rot[..., 1, 0] - rot[..., 0, 1],
        ],
        axis=-1,
    )
    return scale[..., None] * vee


def pose_error(
    dh: DHTable, q: NDArray[np.float64], target: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return (position error (..., 3) m, rotation error (..., 3) rad, frames (..., 7, 4, 4)).

    Errors are target minus reached, in base axes: ``p_t - p`` and ``log(R_t R^T)``.
    """
    frames = dh_frames(dh, q)
    return (*_flange_error(frames[..., 6, :, :], target), frames)


def _flange_error(
    flange: NDArray[np.float64], target: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (position error, rotation error) of reached flange poses against targets."""
    dp = target[..., :3, 3] - flange[..., :3, 3]
    dr = _log_rotation(target[..., :3, :3] @ np.swapaxes(flange[..., :3, :3], -1, -2))
    return dp, dr


def flange_jacobian(frames: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return shape (..., 6, 6): d(flange position, rotation)/dq in base axes from dh_frames.

    Column i is ``(z_{i-1} x (p6 - o_{i-1}), z_{i-1})``: joint i turns about the z axis
    of DH frame i-1.
    """
    z = frames[..., :6, :3, 2]
    o = frames[..., :6, :3, 3]
    p6 = frames[..., 6, None, :3, 3]
    lin = np.cross(z, p6 - o)
    return np.concatenate([np.swapaxes(lin, -1, -2), np.swapaxes(z, -1, -2)], axis=-2)


def _newton(
    dh: DHTable, q: NDArray[np.float64], target: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Refine joints q (N, 6) towards flange poses ``target`` (N, 4, 4) by Newton steps.

    Returns (q, position residual (N,) m, rotation residual (N,) rad). Rows that start
    as NaN stay NaN. Damped least squares (1e-12) keeps a step finite at a singularity.
    """
    q = q.copy()
    live = np.all(np.isfinite(q), axis=-1)
    dp, dr, frames = pose_error(dh, np.where(live[:, None], q, 0.0), target)
    for _ in range(MAX_NEWTON_STEPS):
        res_p = np.linalg.norm(dp, axis=-1)
        res_r = np.linalg.norm(dr, axis=-1)
        todo = live & ((res_p > 0.01 * POSITION_TOL_M) | (res_r > 0.01 * ROTATION_TOL_RAD))
        if not np.any(todo):
            break
        jac = flange_jacobian(frames[todo])
        err = np.concatenate([dp[todo], dr[todo]], axis=-1)
        jt = np.swapaxes(jac, -1, -2)
        step = (jt @ np.linalg.solve(jac @ jt + 1e-12 * np.eye(6), err[..., None]))[..., 0]
        biggest = np.abs(step).max(axis=-1, keepdims=True)
        q[todo] += step * np.minimum(1.0, _MAX_STEP_RAD / np.maximum(biggest, 1e-300))
        dp_t, dr_t, frames_t = pose_error(dh, q[todo], target[todo])
        dp[todo], dr[todo], frames[todo] = dp_t, dr_t, frames_t
    res_p = np.where(live, np.linalg.norm(dp, axis=-1), np.nan)
    res_r = np.where(live, np.linalg.norm(dr, axis=-1), np.nan)
    return q, res_p, res_r


def nearest_representative(
    q: ArrayLike, start: ArrayLike, limits: ArrayLike
) -> NDArray[np.float64]:
    """Return ``q + 2 pi k`` per joint, inside ``limits`` and nearest ``start``; NaN if none.

    Args:
        q: Shape (..., 6), joint angles in rad.
        start: Shape (6,), the start joints in rad.
        limits: Shape (6, 2), lower and upper joint limits in rad.
    """
    qv = np.asarray(q, dtype=np.float64)
    st = np.asarray(start, dtype=np.float64)
    lim = np.asarray(limits, dtype=np.float64)
    # The nearest equivalent angle to start, then one turn either way: limits up to
    # +/- 2 pi admit at most two representatives, so these three hold the answer.
    base = qv + TWO_PI * np.round((st - qv) / TWO_PI)
    options = base[..., None] + TWO_PI * np.array([0.0, -1.0, 1.0])
    # A margin of 1e-12 rad admits a solution that lands exactly on a limit.
    inside = (options >= lim[:, 0, None] - 1e-12) & (options <= lim[:, 1, None] + 1e-12)
    distance = np.where(inside, np.abs(options - st[:, None]), np.inf)
    pick = np.argmin(distance, axis=-1)
    chosen = np.take_along_axis(options, pick[..., None], axis=-1)[..., 0]
    return np.where(np.isfinite(np.min(distance, axis=-1)), chosen, np.nan)


@dataclass(frozen=True)
class BatchSolutions:
    """Inverse kinematics of N flange poses.

    Attributes:
        q: Shape (N, 8, 6), joint angles in rad per branch (``BRANCHES`` order); NaN where
            the branch has no solution or none inside the joint limits.
        exists: Shape (N, 8), the branch reaches the pose (limits aside).
        in_limits: Shape (N, 8), a representative inside the joint limits exists.
        residual_m: Shape (N, 8), flange position residual (NaN where absent).
        residual_rad: Shape (N, 8), flange rotation residual (NaN where absent).
    """

    q: NDArray[np.float64]
    exists: NDArray[np.bool_]
    in_limits: NDArray[np.bool_]
    residual_m: NDArray[np.float64]
    residual_rad: NDArray[np.float64]


def _check_transforms(base2flange: ArrayLike) -> NDArray[np.float64]:
    t = np.asarray(base2flange, dtype=np.float64)
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3 or t.shape[1:] != (4, 4):
        raise ValueError(f"flange poses must have shape (N, 4, 4) or (4, 4), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("flange poses must be finite")
    rot = t[:, :3, :3]
    ortho = np.abs(rot @ np.swapaxes(rot, -1, -2) - np.eye(3)).max()
    if ortho > 1e-9 or np.any(np.linalg.det(rot) < 0.0):
        raise ValueError(
            f"flange rotations must be proper rotations (orthogonality error {ortho:.3g})"
        )
    return t


def ur_structure(dh: DHTable) -> DHTable:
    """Return the exact UR-structure table nearest ``dh``: its closed form is exact.

    Keeps d1, a2, a3, d5, d6 and the theta offsets, puts d2 + d3 + d4 (the offset of the
    arm plane) in d4 and sets every other length and twist to the UR value.
    """
    return DHTable(
        name=f"{dh.name} (UR structure)",
        d=np.array([dh.d[0], 0.0, 0.0, dh.d[1] + dh.d[2] + dh.d[3], dh.d[4], dh.d[5]]),
        a=np.array([0.0, dh.a[1], dh.a[2], 0.0, 0.0, 0.0]),
        alpha=UR_ALPHA_RAD.copy(),
        theta=dh.theta.copy(),
        joint_limits_rad=dh.joint_limits_rad,
    )


def _blend(start: DHTable, end: DHTable, t: float) -> DHTable:
    return DHTable(
        name=end.name,
        d=(1 - t) * start.d + t * end.d,
        a=(1 - t) * start.a + t * end.a,
        alpha=(1 - t) * start.alpha + t * end.alpha,
        theta=(1 - t) * start.theta + t * end.theta,
        joint_limits_rad=end.joint_limits_rad,
    )


def _raw_solutions(
    dh: DHTable, target: NDArray[np.float64], q6_free: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return joints (N * 8, 6) and residuals (N * 8,) m, rad before the 2 pi choice.

    An exact UR table is solved in closed form. Any other by continuation in the table:
    the closed form of its UR structure (``ur_structure``) is the start, then the table
    moves to ``dh`` in ``HOMOTOPY_STEPS`` equal steps with Newton at each, so that every
    branch follows its own solution (one jump from the structure's solution to the
    calibrated table can land two branches on one solution, or lose one near a
    singularity where the closed-form guess is poor).
    """
    n = target.shape[0]
    flat_t = np.repeat(target, 8, axis=0)
    exact = is_ur_type(dh, tol=0.0)
    structure = dh if exact else ur_structure(dh)
    slack = _COS_SLACK if exact else _GUESS_SLACK
    q = (_closed_form(structure, target, q6_free, slack) - dh.theta).reshape(n * 8, N_JOINTS)
    if exact:
        live = np.isfinite(q).all(axis=-1)
        dp, dr = _flange_error(flange_transform(dh, np.nan_to_num(q)), flat_t)
        res_p = np.where(live, np.linalg.norm(dp, axis=-1), np.nan)
        res_r = np.where(live, np.linalg.norm(dr, axis=-1), np.nan)
        return q, res_p, res_r
    for step in range(1, HOMOTOPY_STEPS + 1):
        q, res_p, res_r = _newton(_blend(structure, dh, step / HOMOTOPY_STEPS), q, flat_t)
    return q, res_p, res_r


def solve_batch(
    dh: DHTable, base2flange: ArrayLike, start: ArrayLike | None = None
) -> BatchSolutions:
    """Return every branch's solution for flange poses (N, 4, 4) or (4, 4) (DH base frame, m).

    Args:
        dh: Any UR-type DH table, nominal or calibrated.
        base2flange: The flange poses to reach.
        start: Shape (6,), rad: the representative of each angle (mod 2 pi) is the one
            inside the joint limits nearest this; default all zeros. At the wrist
            singularity theta6 is free and takes start's q6.
    """
    target = _check_transforms(base2flange)
    st = np.zeros(N_JOINTS) if start is None else np.asarray(start, dtype=np.float64)
    if st.shape != (N_JOINTS,) or not np.all(np.isfinite(st)):
        raise ValueError(f"start joints must be 6 finite angles, got {np.asarray(start).tolist()}")
    n = target.shape[0]
    q6_free = np.full(n, st[5] + dh.theta[5])
    refined, res_p, res_r = _raw_solutions(dh, target, q6_free)
    good: NDArray[np.bool_] = (
        np.isfinite(refined).all(axis=-1) & (res_p < POSITION_TOL_M) & (res_r < ROTATION_TOL_RAD)
    )
    refined = np.where(good[:, None], refined, np.nan)
    rep = nearest_representative(refined, st, dh.joint_limits_rad)
    in_limits: NDArray[np.bool_] = np.asarray(np.isfinite(rep).all(axis=-1))
    return BatchSolutions(
        q=np.where(in_limits[:, None], rep, np.nan).reshape(n, 8, N_JOINTS),
        exists=good.reshape(n, 8),
        in_limits=in_limits.reshape(n, 8),
        residual_m=np.where(good, res_p, np.nan).reshape(n, 8),
        residual_rad=np.where(good, res_r, np.nan).reshape(n, 8),
    )


@dataclass(frozen=True)
class IKSolution:
    """One joint solution of a flange pose.

    Attributes:
        branch: Its branch.
        q_rad: Shape (6,), joint angles (the representative nearest the start joints).
        residual_m: Flange position residual, m.
        residual_rad: Flange rotation residual, rad.
    """

    branch: Branch
    q_rad: NDArray[np.float64]
    residual_m: float
    residual_rad: float


def solve(
    dh: DHTable, base2flange: ArrayLike, start: ArrayLike | None = None
) -> tuple[IKSolution, ...]:
    """Return the solutions (up to eight, one per branch) of one flange pose (4, 4).

    Raises:
        ValueError: if no branch reaches the pose inside the joint limits, naming the
            flange position and why (out of reach, or only outside the limits).
    """
    sol = solve_batch(dh, base2flange, start)
    found = [
        IKSolution(
            branch=BRANCHES[b],
            q_rad=sol.q[0, b].copy(),
            residual_m=float(sol.residual_m[0, b]),
            residual_rad=float(sol.residual_rad[0, b]),
        )
        for b in range(8)
        if sol.in_limits[0, b]
    ]
    if not found:
        pos_mm = np.asarray(base2flange, dtype=np.float64)[:3, 3] * 1e3
        where = ", ".join(f"{v:.1f}" for v in pos_mm)
        reason = (
            "every solution lies outside the joint limits"
            if sol.exists[0].any()
            else f"it is out of reach of the {dh.name} at that orientation"
        )
        raise ValueError(f"flange pose at ({where}) mm is unreachable: {reason}")
    return tuple(found)


def flange_for_end_point(
    robot: AugmentedRobot,
    target_m: ArrayLike,
    base2stage_rot: ArrayLike,
    stage_m: ArrayLike,
) -> NDArray[np.float64]:
    """Return flange poses (..., 4, 4) that put the stage end point on ``target_m``.

    Args:
        robot: The augmented robot (mounting transform and stage axes).
        target_m: Shape (3,), the end-point target in the DH base frame, m.
        base2stage_rot: Shape (..., 3, 3), orientation of the stage frame in the base frame.
        stage_m: Shape (..., 3), stage displacements, m.

    With ``M``, ``t`` the flange-to-stage rotation and translation and ``U`` the stage
    axes: ``R_f = R_s M^T`` and ``p_f = p - R_f t - R_s U s``.
    """
    p = np.asarray(target_m, dtype=np.float64)
    rot_s = np.asarray(base2stage_rot, dtype=np.float64)
    s = np.asarray(stage_m, dtype=np.float64)
    mount = robot.stage.flange2stage
    rot_f = rot_s @ mount[:3, :3].T
    offset = np.einsum("...ij,j->...i", rot_f, mount[:3, 3]) + np.einsum(
        "...ij,...j->...i", rot_s, s @ robot.stage.axes_stage().T
    )
    shape = np.broadcast_shapes(rot_f.shape[:-2], offset.shape[:-1])
    out = np.zeros((*shape, 4, 4))
    out[..., :3, :3] = rot_f
    out[..., :3, 3] = p - offset
    out[..., 3, 3] = 1.0
    return out
