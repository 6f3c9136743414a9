"""Batched forward kinematics with every parameter of the budget (Monte Carlo beyond nine inputs).

The model of ``kinematics.parameters`` (DH theta/d/a/alpha errors, Hayati beta, mounting,
squareness, scale, quantisation, temperature) as a compiled loop over samples, float64
without fast-math. ``kinematics.batch`` keeps the faster nine-input kernel for the pose
alone; Monte Carlo dispatches here only when a further parameter matters. Tested against
``kinematics.parameters.end_pose`` (itself tested against pinocchio) to 1e-12 m.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from kinematics import parameters as P
from kinematics.batch import _IDENTITY, _ORIGIN, _dh_step, _rotvec, batch_positions
from kinematics.inputs import InputModel
from kinematics.kernel_layout import full_constants, needs_full_model  # noqa: F401  (re-exported)
from kinematics.model import N_INPUTS, AugmentedRobot

_Q, _S, _TH, _D, _A, _AL = P.Q.start, P.S.start, P.THETA.start, P.D.start, P.A.start, P.ALPHA.start
_BE, _MT, _MR, _SQ, _SC = (
    P.BETA.start,
    P.MOUNT_T.start,
    P.MOUNT_R.start,
    P.SQUARE.start,
    P.SCALE.start,
)
_QU, _DT = P.QUANT.start, P.DT


@numba.njit(cache=True)
def _full_pose_one(x, c):  # type: ignore[no-untyped-def]
    """Return the end-point position (3 floats) and rotation (9, row-major) of vector x (54,)."""
    r = _IDENTITY
    p = _ORIGIN
    thermal = 1.0 + c[48] * x[_DT]
    for i in range(6):
        th = c[i] + x[_TH + i] + x[_Q + i] + x[_QU + i]
        d = (c[6 + i] + x[_D + i]) * thermal
        a = (c[12 + i] + x[_A + i]) * thermal
        al = c[18 + i] + x[_AL + i]
        be = c[24 + i]
        if i == 1 or i == 2:
            be += x[_BE + i - 1]
        ct, st = math.cos(th), math.sin(th)
        ca, sa = math.cos(al), math.sin(al)
        # T <- T Rz(th) Tz(d) Tx(a) Rx(al): the standard DH step of the paper's eq. 1.
        r, p = _dh_step(r, p, ct, st, d, a, ca, sa)
        if be != 0.0:
            # R <- R Ry(be): column 0 <- c0 cb - c2 sb, column 2 <- c0 sb + c2 cb.
            n00, n01, n02, n10, n11, n12, n20, n21, n22 = r
            cb, sb = math.cos(be), math.sin(be)
            n00, n02 = n00 * cb - n02 * sb, n00 * sb + n02 * cb
            n10, n12 = n10 * cb - n12 * sb, n10 * sb + n12 * cb
            n20, n22 = n20 * cb - n22 * sb, n20 * sb + n22 * cb
            r = (n00, n01, n02, n10, n11, n12, n20, n21, n22)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    px, py, pz = p
    # Mounting M = Rz(rz) Ry(ry) Rx(rx) R0, t = t0 + (mount_x, mount_y, mount_z).
    m00, m01, m02 = c[30], c[31], c[32]
    m10, m11, m12 = c[33], c[34], c[35]
    m20, m21, m22 = c[36], c[37], c[38]
    rx, ry, rz = x[_MR], x[_MR + 1], x[_MR + 2]
    if rx != 0.0 or ry != 0.0 or rz != 0.0:
        cx, sx = math.cos(rx), math.sin(rx)
        cy, sy = math.cos(ry), math.sin(ry)
        cz, sz = math.cos(rz), math.sin(rz)
        e00, e01, e02 = cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx
        e10, e11, e12 = sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx
        e20, e21, e22 = -sy, cy * sx, cy * cx
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = (
            e00 * c[30] + e01 * c[33] + e02 * c[36],
            e00 * c[31] + e01 * c[34] + e02 * c[37],
            e00 * c[32] + e01 * c[35] + e02 * c[38],
            e10 * c[30] + e11 * c[33] + e12 * c[36],
            e10 * c[31] + e11 * c[34] + e12 * c[37],
            e10 * c[32] + e11 * c[35] + e12 * c[38],
            e20 * c[30] + e21 * c[33] + e22 * c[36],
            e20 * c[31] + e21 * c[34] + e22 * c[37],
            e20 * c[32] + e21 * c[35] + e22 * c[38],
        )
    tx, ty, tz = c[39] + x[_MT], c[40] + x[_MT + 1], c[41] + x[_MT + 2]
    # Stage axes (StageConfig.axes_stage) and scaled travel.
    xy, xz, yz = c[42] + x[_SQ], c[43] + x[_SQ + 1], c[44] + x[_SQ + 2]
    s0 = x[_S] * (1.0 + c[45] + x[_SC])
    s1 = x[_S + 1] * (1.0 + c[46] + x[_SC + 1])
    s2 = x[_S + 2] * (1.0 + c[47] + x[_SC + 2])
    vx, vy = math.sin(xz), math.sin(yz)
    inv = 1.0 / math.sqrt(vx * vx + vy * vy + 1.0)
    u0 = s0 + math.sin(xy) * s1 + vx * inv * s2
    u1 = math.cos(xy) * s1 + vy * inv * s2
    u2 = inv * s2
    fx = tx + m00 * u0 + m01 * u1 + m02 * u2
    fy = ty + m10 * u0 + m11 * u1 + m12 * u2
    fz = tz + m20 * u0 + m21 * u1 + m22 * u2
    p0 = px + r00 * fx + r01 * fy + r02 * fz
    p1 = py + r10 * fx + r11 * fy + r12 * fz
    p2 = pz + r20 * fx + r21 * fy + r22 * fz
    g00 = r00 * m00 + r01 * m10 + r02 * m20
    g01 = r00 * m01 + r01 * m11 + r02 * m21
    g02 = r00 * m02 + r01 * m12 + r02 * m22
    g10 = r10 * m00 + r11 * m10 + r12 * m20
    g11 = r10 * m01 + r11 * m11 + r12 * m21
    g12 = r10 * m02 + r11 * m12 + r12 * m22
    g20 = r20 * m00 + r21 * m10 + r22 * m20
    g21 = r20 * m01 + r21 * m11 + r22 * m21
    g22 = r20 * m02 + r21 * m12 + r22 * m22
    return p0, p1, p2, g00, g01, g02, g10, g11, g12, g20, g21, g22


@numba.njit(cache=True, nogil=True)
def full_poses_chunk(base, rows, deviations, c, ref, out, rotvec, with_rotation):  # type: ignore[no-untyped-def]
    """Fill positions ``out`` (N, 3) and, if ``with_rotation``, ``rotvec`` (N, 3).

    Args:
        base: Shape (54,), the nominal parameter vector.
        rows: Shape (k,), the parameter index of each deviation row.
        deviations: Shape (k, N), the draws (input-major, each input's draws contiguous).
        c: ``full_constants``.
        ref: Shape (3, 3), the reference rotation of the orientation error.

    Serial and GIL-free, for worker threads.
    """
    x = base.copy()
    for s in range(deviations.shape[1]):
        for j in range(rows.shape[0]):
            x[rows[j]] = base[rows[j]] + deviations[j, s]
        p0, p1, p2, e00, e01, e02, e10, e11, e12, e20, e21, e22 = _full_pose_one(x, c)
        out[s, 0] = p0
        out[s, 1] = p1
        out[s, 2] = p2
        if with_rotation:
            w0, w1, w2 = _rotvec(e00, e01, e02, e10, e11, e12, e20, e21, e22, ref)
            rotvec[s, 0] = w0
            rotvec[s, 1] = w1
            rotvec[s, 2] = w2


def full_deviated(
    robot: AugmentedRobot,
    base: NDArray[np.float64],
    rows: NDArray[np.intp],
    deviations: NDArray[np.float64],
    cte_per_k: float,
    rot_ref: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Return positions (N, 3) m and, with ``rot_ref``, orientation errors (N, 3) rad.

    Args:
        robot: The nominal model.
        base: Shape (54,), nominal parameter vector (SI).
        rows: Shape (k,), parameter indices of the deviation rows.
        deviations: Shape (k, N), deviations from ``base`` at those indices.
        cte_per_k: Expansion coefficient (1/K) for ``dT``.
        rot_ref: Shape (3, 3), reference rotation for the orientation error, or None.
    """
    dev = np.asarray(deviations, dtype=np.float64)
    idx = np.asarray(rows, dtype=np.int64)
    if dev.ndim != 2 or dev.shape[0] != idx.size:
        raise ValueError(f"deviations must have shape ({idx.size}, N), got {dev.shape}")
    n = dev.shape[1]
    out = np.empty((n, 3))
    rotvec = np.empty((n, 3)) if rot_ref is not None else np.empty((0, 3))
    ref = np.eye(3) if rot_ref is None else np.ascontiguousarray(rot_ref, dtype=np.float64)
    full_poses_chunk(
        np.ascontiguousarray(base, dtype=np.float64),
        idx,
        dev,
        full_constants(robot, cte_per_k),
        ref,
        out,
        rotvec,
        rot_ref is not None,
    )
    return out, (rotvec if rot_ref is not None else None)


def sampled_positions(
    robot: AugmentedRobot,
    inputs: InputModel,
    deviations: NDArray[np.float64],
    poses: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Return positions (N, 3) m of ``inputs``' nominal plus ``deviations`` (N, n).

    Args:
        robot: The nominal model.
        inputs: The input model (its nominal values and names).
        deviations: Shape (N, n), draws of the n inputs.
        poses: Shape (N, 9), per-sample pose inputs replacing the nominal nine, or None.

    The nine-input kernel where it knows the model, this module's otherwise (a budget
    beyond the pose, or a robot with Hayati beta or stage scale).
    """
    dev = np.asarray(deviations, dtype=np.float64)
    if dev.ndim != 2 or dev.shape[1] != inputs.size:
        raise ValueError(f"deviations must have shape (N, {inputs.size}), got {dev.shape}")
    pose = inputs.nominal[:N_INPUTS] if poses is None else np.asarray(poses, dtype=np.float64)
    if not needs_full_model(robot, inputs.extended):
        return batch_positions(robot, pose + dev[:, :N_INPUTS])
    x = np.broadcast_to(inputs.parameter_vector(), (dev.shape[0], P.N_PARAMETERS)).copy()
    x[:, :N_INPUTS] = pose
    x[:, P.indices(inputs.names)] += dev
    positions, _ = full_deviated(
        robot, np.zeros(P.N_PARAMETERS), np.arange(P.N_PARAMETERS), x.T.copy(), inputs.cte_per_k
    )
    return positions
