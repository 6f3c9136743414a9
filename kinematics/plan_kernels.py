"""The numba kernels of the inverse kinematics and of the planner.

They live apart from ``kinematics.ik`` and ``kinematics.planning``, which import this
module in the functions that call them: numba costs about 0.4 s of CPU in every process
that imports it, and the dashboard imports those two at its start for their constants
and types (``BRANCHES``, the objectives), long before it computes anything with them.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from kinematics.batch import _IDENTITY, _ORIGIN, _dh_step


@numba.njit(cache=True)
def flange_kernel(q, c, out):  # type: ignore[no-untyped-def]
    """Fill flange poses ``out`` (N, 4, 4) for joints q (N, 6); ``c`` is (theta, d, a, ca, sa)."""
    for n in range(q.shape[0]):
        r00, r01, r02 = 1.0, 0.0, 0.0
        r10, r11, r12 = 0.0, 1.0, 0.0
        r20, r21, r22 = 0.0, 0.0, 1.0
        px, py, pz = 0.0, 0.0, 0.0
        for i in range(6):
            th = c[i] + q[n, i]
            ct = math.cos(th)
            st = math.sin(th)
            d, a, ca, sa = c[6 + i], c[12 + i], c[18 + i], c[24 + i]
            px += r00 * a * ct + r01 * a * st + r02 * d
            py += r10 * a * ct + r11 * a * st + r12 * d
            pz += r20 * a * ct + r21 * a * st + r22 * d
            n00 = r00 * ct + r01 * st
            n01 = -r00 * st * ca + r01 * ct * ca + r02 * sa
            n02 = r00 * st * sa - r01 * ct * sa + r02 * ca
            n10 = r10 * ct + r11 * st
            n11 = -r10 * st * ca + r11 * ct * ca + r12 * sa
            n12 = r10 * st * sa - r11 * ct * sa + r12 * ca
            n20 = r20 * ct + r21 * st
            n21 = -r20 * st * ca + r21 * ct * ca + r22 * sa
            n22 = r20 * st * sa - r21 * ct * sa + r22 * ca
            r00, r01, r02 = n00, n01, n02
            r10, r11, r12 = n10, n11, n12
            r20, r21, r22 = n20, n21, n22
        out[n, 0, 0], out[n, 0, 1], out[n, 0, 2], out[n, 0, 3] = r00, r01, r02, px
        out[n, 1, 0], out[n, 1, 1], out[n, 1, 2], out[n, 1, 3] = r10, r11, r12, py
        out[n, 2, 0], out[n, 2, 1], out[n, 2, 2], out[n, 2, 3] = r20, r21, r22, pz
        out[n, 3, 0], out[n, 3, 1], out[n, 3, 2], out[n, 3, 3] = 0.0, 0.0, 0.0, 1.0


@numba.njit(cache=True)
def jacobian_one(x, n, c, p_out, jac_out, zo):  # type: ignore[no-untyped-def]
    """Fill position ``p_out[n]`` (3,) and Jacobian ``jac_out[n]`` (3, 9) for inputs x[n].

    ``c`` is ``kernel_layout.chain_constants``: the same standard-DH chain as the Monte Carlo
    kernel, with the Jacobian columns of ``end_point_jacobians``. Scalars only, but for
    the (6, 6) scratch ``zo`` that keeps the arm frames' z axes and origins until the
    end point is known. Left to LLVM to inline: numba's own inlining would hand the DH
    step's tuples to the parallel kernel's array analysis, which fails on them.
    """
    r = _IDENTITY
    p = _ORIGIN
    for i in range(6):
        zo[i, 0], zo[i, 1], zo[i, 2] = r[2], r[5], r[8]
        zo[i, 3], zo[i, 4], zo[i, 5] = p
        th = c[i] + x[n, i]
        ct = math.cos(th)
        st = math.sin(th)
        r, p = _dh_step(r, p, ct, st, c[6 + i], c[12 + i], c[18 + i], c[24 + i])
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    px, py, pz = p
    # Stage columns R (M U) and the end point p = o6 + R t + (R M U) s.
    ex, ey, ez = px, py, pz
    for k in range(3):
        mu0 = c[30] * c[42 + k] + c[31] * c[45 + k] + c[32] * c[48 + k]
        mu1 = c[33] * c[42 + k] + c[34] * c[45 + k] + c[35] * c[48 + k]
        mu2 = c[36] * c[42 + k] + c[37] * c[45 + k] + c[38] * c[48 + k]
        col0 = r00 * mu0 + r01 * mu1 + r02 * mu2
        col1 = r10 * mu0 + r11 * mu1 + r12 * mu2
        col2 = r20 * mu0 + r21 * mu1 + r22 * mu2
        jac_out[n, 0, 6 + k] = col0
        jac_out[n, 1, 6 + k] = col1
        jac_out[n, 2, 6 + k] = col2
        s = x[n, 6 + k]
        ex += col0 * s
        ey += col1 * s
        ez += col2 * s
    ex += r00 * c[39] + r01 * c[40] + r02 * c[41]
    ey += r10 * c[39] + r11 * c[40] + r12 * c[41]
    ez += r20 * c[39] + r21 * c[40] + r22 * c[41]
    p_out[n, 0], p_out[n, 1], p_out[n, 2] = ex, ey, ez
    for i in range(6):
        z0, z1, z2 = zo[i, 0], zo[i, 1], zo[i, 2]
        d0, d1, d2 = ex - zo[i, 3], ey - zo[i, 4], ez - zo[i, 5]
        jac_out[n, 0, i] = z1 * d2 - z2 * d1
        jac_out[n, 1, i] = z2 * d0 - z0 * d2
        jac_out[n, 2, i] = z0 * d1 - z1 * d0


@numba.njit(cache=True, parallel=True)
def jacobian_parallel(x, c, p_out, jac_out):  # type: ignore[no-untyped-def]
    for n in numba.prange(x.shape[0]):
        jacobian_one(x, n, c, p_out, jac_out, np.empty((6, 6)))


@numba.njit(cache=True)
def jacobian_serial(x, c, p_out, jac_out):  # type: ignore[no-untyped-def]
    zo = np.empty((6, 6))
    for n in range(x.shape[0]):
        jacobian_one(x, n, c, p_out, jac_out, zo)
