"""Batched forward kinematics of the augmented chain for Monte Carlo (many samples at once).

The same standard-DH chain as ``kinematics.chain``, written as a compiled loop over
samples (numba, float64 throughout, no fast-math so results match pinocchio to rounding)
and run in parallel over the samples. Tested against the pinocchio model to 1e-12 m.

The Monte Carlo's kernels take the chain a DH step at a time over blocks of samples
(``_block_poses``), with each joint's cosine and sine from its nominal angle's and the
series of its deviation: loops the compiler runs on vector registers. A sample whose
deviation is too large for the series takes the one-sample path (``_pose_one``), whose
results the blocks give bit for bit where both apply.

The small helpers are numba functions that LLVM inlines into the kernels, here and in
``batch_full`` and ``sample_kernels``: numba's own inlining (``inline="always"``) gave
the same results bit for bit at the same speed, but compiling every JIT kernel took
31-41 s instead of 28-29 s (on 2026-12-21, in turns).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics import jit_cache
from kinematics.kernel_layout import (  # noqa: F401  (re-exported: their home was here)
    N_SUMS,
    SUM_HIGH,
    SUM_LOW,
    SUM_P1,
    SUM_P2,
    SUM_P3,
    SUM_P4,
    SUM_R1,
    SUM_R2,
    chain_constants,
)
from kinematics.model import N_INPUTS, AugmentedRobot

jit_cache.numba_loaded()  # a command hears of a kernel compiled (``noting_compiles``)

# Joint deviations up to this (rad, 2.9 deg) take their sine and cosine from the series
# below; larger ones from the library's.
NEAR_RAD = 0.05
# Taylor coefficients of sin(d) / d - 1 and cos(d) - 1 in powers of d^2, to d^9 and d^10:
# the first terms left out, d^11 / 11! and d^12 / 12!, are below 1.3e-22 for |d| <= NEAR_RAD,
# a millionth of the rounding of the sums.
_S1, _S2, _S3, _S4 = -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0
_C1, _C2, _C3, _C4, _C5 = -0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0


@numba.njit(cache=True)
def _cos_sin_series(c0, s0, d):  # type: ignore[no-untyped-def]
    """Return cos and sin of ``t0 + d`` from ``c0 = cos t0``, ``s0 = sin t0`` and the
    series of ``d``'s, for ``|d| <= NEAR_RAD``: no call and no branch."""
    d2 = d * d
    sd = d + d * d2 * (_S1 + d2 * (_S2 + d2 * (_S3 + d2 * _S4)))
    cd = 1.0 + d2 * (_C1 + d2 * (_C2 + d2 * (_C3 + d2 * (_C4 + d2 * _C5))))
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@numba.njit(cache=True)
def _cos_sin_near(t0, c0, s0, d):  # type: ignore[no-untyped-def]
    """Return cos and sin of ``t0 + d``, given ``c0 = cos t0`` and ``s0 = sin t0``.

    A Monte Carlo trial's joint angle is its nominal one and a small deviation: the
    angle-sum identity with the series of the deviation's sine and cosine needs no call
    of the library's (12 a trial were over half of the chain's time), and it does not
    round ``t0 + d`` first. Within a few units in the last place of the library's.
    """
    if abs(d) <= NEAR_RAD:
        return _cos_sin_series(c0, s0, d)
    th = t0 + d
    return math.cos(th), math.sin(th)


@numba.njit(cache=True)
def _nominal_trig(nominal, c):  # type: ignore[no-untyped-def]
    """Return shape (3, 6): each joint's nominal DH angle, its cosine and its sine."""
    trig = np.empty((3, 6))
    for i in range(6):
        t0 = c[i] + nominal[i]
        trig[0, i] = t0
        trig[1, i] = math.cos(t0)
        trig[2, i] = math.sin(t0)
    return trig


@numba.njit(cache=True)
def _dh_step(r, p, ct, st, d, a, ca, sa):  # type: ignore[no-untyped-def]
    """Return rotation (9-tuple, row-major) and position (3-tuple) of ``T A``.

    ``T`` is ``(r, p)``; ``A`` is a link's standard-DH transform (the paper's eq. 1),
    ``[[ct, -st ca, st sa, a ct], [st, ct ca, -ct sa, a st], [0, sa, ca, d]]``.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    ax = a * ct
    ay = a * st
    px = p[0] + r00 * ax + r01 * ay + r02 * d
    py = p[1] + r10 * ax + r11 * ay + r12 * d
    pz = p[2] + r20 * ax + r21 * ay + r22 * d
    n00 = r00 * ct + r01 * st
    n01 = -r00 * st * ca + r01 * ct * ca + r02 * sa
    n02 = r00 * st * sa - r01 * ct * sa + r02 * ca
    n10 = r10 * ct + r11 * st
    n11 = -r10 * st * ca + r11 * ct * ca + r12 * sa
    n12 = r10 * st * sa - r11 * ct * sa + r12 * ca
    n20 = r20 * ct + r21 * st
    n21 = -r20 * st * ca + r21 * ct * ca + r22 * sa
    n22 = r20 * st * sa - r21 * ct * sa + r22 * ca
    return (n00, n01, n02, n10, n11, n12, n20, n21, n22), (px, py, pz)


@numba.njit(cache=True)
def _stage_end(r, p, s0, s1, s2, c):  # type: ignore[no-untyped-def]
    """Return the end point (3 floats) and its rotation ``R M`` (9, row-major).

    ``(r, p)`` is the flange pose, ``s`` the stage's displacements; the point is the
    flange's ``t + M (U s)``.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    u0 = c[42] * s0 + c[43] * s1 + c[44] * s2
    u1 = c[45] * s0 + c[46] * s1 + c[47] * s2
    u2 = c[48] * s0 + c[49] * s1 + c[50] * s2
    fx = c[39] + c[30] * u0 + c[31] * u1 + c[32] * u2
    fy = c[40] + c[33] * u0 + c[34] * u1 + c[35] * u2
    fz = c[41] + c[36] * u0 + c[37] * u1 + c[38] * u2
    p0 = p[0] + r00 * fx + r01 * fy + r02 * fz
    p1 = p[1] + r10 * fx + r11 * fy + r12 * fz
    p2 = p[2] + r20 * fx + r21 * fy + r22 * fz
    e00 = r00 * c[30] + r01 * c[33] + r02 * c[36]
    e01 = r00 * c[31] + r01 * c[34] + r02 * c[37]
    e02 = r00 * c[32] + r01 * c[35] + r02 * c[38]
    e10 = r10 * c[30] + r11 * c[33] + r12 * c[36]
    e11 = r10 * c[31] + r11 * c[34] + r12 * c[37]
    e12 = r10 * c[32] + r11 * c[35] + r12 * c[38]
    e20 = r20 * c[30] + r21 * c[33] + r22 * c[36]
    e21 = r20 * c[31] + r21 * c[34] + r22 * c[37]
    e22 = r20 * c[32] + r21 * c[35] + r22 * c[38]
    return p0, p1, p2, e00, e01, e02, e10, e11, e12, e20, e21, e22


_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_ORIGIN = (0.0, 0.0, 0.0)


@numba.njit(cache=True)
def _pose_one(nominal, dev, s, c, trig):  # type: ignore[no-untyped-def]
    """Return the end-point position (3 floats, m) and rotation (9 floats, row-major).

    Inputs are ``nominal + dev[:, s]`` (deviations stored input-major, shape (9, N), so
    that each input's draws are contiguous); ``trig`` is ``_nominal_trig(nominal, c)``.
    No array is allocated so the loop stays in registers. Left to LLVM to inline: numba's
    own inlining would hand its tuples to the parallel kernel's array analysis, which
    fails on them.
    """
    r = _IDENTITY
    p = _ORIGIN
    for i in range(6):
        ct, st = _cos_sin_near(trig[0, i], trig[1, i], trig[2, i], dev[i, s])
        r, p = _dh_step(r, p, ct, st, c[6 + i], c[12 + i], c[18 + i], c[24 + i])
    return _stage_end(
        r, p, nominal[6] + dev[6, s], nominal[7] + dev[7, s], nominal[8] + dev[8, s], c
    )


# Samples of a block (``_block_poses``): its 17 rows of scratch, 35 kB, stay in the cache.
BLOCK = 256
BLOCK_ROWS = 17


@numba.njit(cache=True)
def _block_poses(nominal, dev, b0, m, c, trig, ref, w):  # type: ignore[no-untyped-def]
    """Fill ``w[:, :m]`` (BLOCK_ROWS, BLOCK) with the poses of samples ``b0 .. b0 + m - 1``.

    Rows 0-2 the end point, 3-11 its rotation (row-major), 12 the largest joint deviation
    of the sample; with a reference rotation ``ref`` (3, 3) (else (0, 3)), 13-15 the
    rotation vector of the series branch of ``_rotvec`` and 16 what decides that branch
    (``|v|^2``, or 1 at 90 deg or more). One DH step at a time over the whole block, by
    the series of ``_cos_sin_series``: the loops over the samples have no call and no
    branch, and the compiler runs them on vector registers, 3-4 times faster than
    ``_pose_one`` a sample at a time. A sample whose row 12 exceeds NEAR_RAD is wrong
    here, and so is the rotation vector where row 16 exceeds ROT_NEAR2: both are redone
    at the end with ``_pose_one`` and ``_rotvec`` (``_block_far_samples``). For the
    others the operations are theirs, in their order: the same results, bit for bit.
    """
    for j in range(13):  # the identity, the origin, no deviation yet
        for k in range(m):
            w[j, k] = 1.0 if j == 0 or j == 4 or j == 8 else 0.0
    for i in range(6):
        c0 = trig[1, i]
        s0 = trig[2, i]
        d, a, ca, sa = c[6 + i], c[12 + i], c[18 + i], c[24 + i]
        for k in range(m):
            x = dev[i, b0 + k]
            ct, st = _cos_sin_series(c0, s0, x)
            r = (w[0, k], w[1, k], w[2, k], w[3, k], w[4, k], w[5, k], w[6, k], w[7, k], w[8, k])
            r, p = _dh_step(r, (w[9, k], w[10, k], w[11, k]), ct, st, d, a, ca, sa)
            for j in range(9):
                w[j, k] = r[j]
            w[9, k] = p[0]
            w[10, k] = p[1]
            w[11, k] = p[2]
            w[12, k] = max(w[12, k], abs(x))
    for k in range(m):
        r = (w[0, k], w[1, k], w[2, k], w[3, k], w[4, k], w[5, k], w[6, k], w[7, k], w[8, k])
        s = b0 + k
        pose = _stage_end(
            r,
            (w[9, k], w[10, k], w[11, k]),
            nominal[6] + dev[6, s],
            nominal[7] + dev[7, s],
            nominal[8] + dev[8, s],
            c,
        )
        for j in range(12):
            w[j, k] = pose[j]
    if ref.shape[0] == 3:
        q = _reference(ref)
        for k in range(m):
            v0, v1, v2, y, trace = _log_terms(
                w[3, k], w[4, k], w[5, k], w[6, k], w[7, k], w[8, k], w[9, k], w[10, k], w[11, k], q
            )  # fmt: skip
            scale = _asin_ratio(y)
            w[13, k] = scale * v0
            w[14, k] = scale * v1
            w[15, k] = scale * v2
            w[16, k] = y if trace > 1.0 else 1.0
    _block_far_samples(nominal, dev, b0, m, c, trig, ref, w)


@numba.njit(cache=True)
def _block_far_samples(nominal, dev, b0, m, c, trig, ref, w):  # type: ignore[no-untyped-def]
    """Redo, a sample at a time, the samples of the block beyond its series.

    Its own loop (a function the compiler keeps apart): a call inside the loop that reads
    the block made that loop a third slower, for the rare sample that needs it.
    """
    orient = ref.shape[0] == 3
    for k in range(m):
        far = w[12, k] > NEAR_RAD
        if far:
            pose = _pose_one(nominal, dev, b0 + k, c, trig)
            for j in range(12):
                w[j, k] = pose[j]
        if orient and (far or w[16, k] > ROT_NEAR2):
            v = _rotvec(
                w[3, k],
                w[4, k],
                w[5, k],
                w[6, k],
                w[7, k],
                w[8, k],
                w[9, k],
                w[10, k],
                w[11, k],
                ref,
            )
            w[13, k] = v[0]
            w[14, k] = v[1]
            w[15, k] = v[2]


@numba.njit(cache=True, nogil=True)
def positions_chunk(nominal, deviations, c, out):  # type: ignore[no-untyped-def]
    """Fill ``out`` (N, 3) for deviations (9, N); serial and GIL-free, for worker threads."""
    trig = _nominal_trig(nominal, c)
    for s in range(deviations.shape[1]):
        pose = _pose_one(nominal, deviations, s, c, trig)
        out[s, 0] = pose[0]
        out[s, 1] = pose[1]
        out[s, 2] = pose[2]


@numba.njit(cache=True, parallel=True)
def _positions_kernel(nominal, deviations, c, out):  # type: ignore[no-untyped-def]
    trig = _nominal_trig(nominal, c)
    for s in numba.prange(deviations.shape[1]):
        pose = _pose_one(nominal, deviations, s, c, trig)
        out[s, 0] = pose[0]
        out[s, 1] = pose[1]
        out[s, 2] = pose[2]


# Rotations whose sine squared is up to this (2.9 deg) take the series of asin(x) / x below.
ROT_NEAR2 = 0.0025
# asin(x) / x in powers of x^2, to x^12: the first term left out, (143 / 10240) x^14, is
# below 1e-20 for x^2 <= ROT_NEAR2.
_A1, _A2, _A3 = 1.0 / 6.0, 3.0 / 40.0, 5.0 / 112.0
_A4, _A5, _A6 = 35.0 / 1152.0, 63.0 / 2816.0, 231.0 / 13312.0


@numba.njit(cache=True)
def _log_terms(e00, e01, e02, e10, e11, e12, e20, e21, e22, q):  # type: ignore[no-untyped-def]
    """Return ``v`` (3 floats), ``|v|^2`` and the trace of ``G = E R_ref^T``.

    ``q`` is ``R_ref`` row-major (``_reference``); ``v`` is the axial vector of G's skew
    part, ``sin(angle)`` times the rotation's axis.
    """
    q00, q01, q02, q10, q11, q12, q20, q21, q22 = q
    g00 = e00 * q00 + e01 * q01 + e02 * q02
    g11 = e10 * q10 + e11 * q11 + e12 * q12
    g22 = e20 * q20 + e21 * q21 + e22 * q22
    g01 = e00 * q10 + e01 * q11 + e02 * q12
    g10 = e10 * q00 + e11 * q01 + e12 * q02
    g02 = e00 * q20 + e01 * q21 + e02 * q22
    g20 = e20 * q00 + e21 * q01 + e22 * q02
    g12 = e10 * q20 + e11 * q21 + e12 * q22
    g21 = e20 * q10 + e21 * q11 + e22 * q12
    v0 = 0.5 * (g21 - g12)
    v1 = 0.5 * (g02 - g20)
    v2 = 0.5 * (g10 - g01)
    return v0, v1, v2, v0 * v0 + v1 * v1 + v2 * v2, g00 + g11 + g22


@numba.njit(cache=True)
def _reference(ref):  # type: ignore[no-untyped-def]
    """Return ``ref`` (3, 3) as a row-major 9-tuple (values a loop keeps in registers)."""
    return (
        ref[0, 0], ref[0, 1], ref[0, 2], ref[1, 0], ref[1, 1], ref[1, 2],
        ref[2, 0], ref[2, 1], ref[2, 2],
    )  # fmt: skip


@numba.njit(cache=True)
def _asin_ratio(y):  # type: ignore[no-untyped-def]
    """Return ``asin(x) / x`` for ``y = x^2 <= ROT_NEAR2``: no call and no branch."""
    return 1.0 + y * (_A1 + y * (_A2 + y * (_A3 + y * (_A4 + y * (_A5 + y * _A6)))))


@numba.njit(cache=True)
def _rotvec(e00, e01, e02, e10, e11, e12, e20, e21, e22, ref):  # type: ignore[no-untyped-def]
    """Return the rotation vector (rad, base axes) of ``E R_ref^T`` (the log map).

    The angle's sine is ``|v|`` (``_log_terms``): below 90 deg and ``|v|^2 <= ROT_NEAR2``
    the vector is ``v asin|v| / |v|`` by its series (no call; better conditioned than the
    arccosine of the trace near 1), else ``v angle / sin(angle)`` with the arccosine's angle.
    """
    q = _reference(ref)
    v0, v1, v2, y, trace = _log_terms(e00, e01, e02, e10, e11, e12, e20, e21, e22, q)
    if y <= ROT_NEAR2 and trace > 1.0:
        scale = _asin_ratio(y)
        return scale * v0, scale * v1, scale * v2
    cos_angle = min(1.0, max(-1.0, 0.5 * (trace - 1.0)))
    angle = math.acos(cos_angle)
    # angle / sin angle, with its series below 1e-4 rad where sin loses digits.
    if angle < 1e-4:
        scale = 1.0 + angle * angle / 6.0
    else:
        scale = angle / math.sin(angle)
    return scale * v0, scale * v1, scale * v2


@numba.njit(cache=True, nogil=True)
def poses_chunk(nominal, deviations, c, ref, out, rotvec):  # type: ignore[no-untyped-def]
    """Fill positions ``out`` (N, 3) and orientation errors ``rotvec`` (N, 3) (rad).

    Deviations have shape (9, N). The orientation error is the rotation vector of
    ``R(x) ref^T`` in base axes. Serial and GIL-free, for worker threads. The chain's
    pass with its sums, which nothing here reads (a few percent of the pass).
    """
    chunk_with_sums(nominal, deviations, c, ref, np.zeros(3), out, rotvec, np.zeros(N_SUMS))


@numba.njit(cache=True)
def _add_point(sums, origin, p0, p1, p2):  # type: ignore[no-untyped-def]
    """Add one position's powers of d = p - origin, and its range, to ``sums`` (30,)."""
    d0 = p0 - origin[0]
    d1 = p1 - origin[1]
    d2 = p2 - origin[2]
    sums[0] += d0
    sums[1] += d1
    sums[2] += d2
    sums[3] += d0 * d0
    sums[4] += d0 * d1
    sums[5] += d0 * d2
    sums[7] += d1 * d1
    sums[8] += d1 * d2
    sums[11] += d2 * d2
    sums[12] += d0 * d0 * d0
    sums[13] += d1 * d1 * d1
    sums[14] += d2 * d2 * d2
    sums[15] += (d0 * d0) * (d0 * d0)
    sums[16] += (d1 * d1) * (d1 * d1)
    sums[17] += (d2 * d2) * (d2 * d2)
    sums[18] = min(sums[18], p0)
    sums[19] = min(sums[19], p1)
    sums[20] = min(sums[20], p2)
    sums[21] = max(sums[21], p0)
    sums[22] = max(sums[22], p1)
    sums[23] = max(sums[23], p2)


@numba.njit(cache=True)
def _add_rotation(sums, w0, w1, w2):  # type: ignore[no-untyped-def]
    sums[24] += w0
    sums[25] += w1
    sums[26] += w2
    sums[27] += w0 * w0
    sums[28] += w1 * w1
    sums[29] += w2 * w2


@numba.njit(cache=True)
def _close_sums(sums):  # type: ignore[no-untyped-def]
    """Mirror the co-moment sums below the diagonal (only the upper ones are added)."""
    sums[6] = sums[4]
    sums[9] = sums[5]
    sums[10] = sums[8]


@numba.njit(cache=True, nogil=True)
def chunk_with_sums(nominal, deviations, c, ref, origin, out, rotvec, sums):  # type: ignore[no-untyped-def]
    """Fill positions ``out`` (N, 3) and add this chunk's power sums to ``sums`` (30,).

    One pass over the trials of a chunk (deviations (9, N)): the position of each, and
    the sums JCGM 101 7.6's moments need, taken about a shifted origin (``origin``, the
    nominal end point, so the sums keep their digits): sum d, sum d d^T (row-major 3 x 3),
    sum d^3, sum d^4 with d = p - origin; the per-axis minimum and maximum (``sums``
    arrives with them at +inf and -inf); and, with orientation (``ref`` (3, 3); (0, 3)
    for none), sums of the rotation vector w and of w^2. ``rotvec`` (N, 3) receives w
    when it has N rows and is left alone when it has none. Serial and GIL-free, for
    worker threads.
    """
    orient = ref.shape[0] == 3
    keep = rotvec.shape[0] == deviations.shape[1]
    trig = _nominal_trig(nominal, c)
    n = deviations.shape[1]
    w = np.empty((BLOCK_ROWS, BLOCK))
    for b0 in range(0, n, BLOCK):
        m = min(BLOCK, n - b0)
        _block_poses(nominal, deviations, b0, m, c, trig, ref, w)
        for k in range(m):
            s = b0 + k
            p0, p1, p2 = w[0, k], w[1, k], w[2, k]
            out[s, 0] = p0
            out[s, 1] = p1
            out[s, 2] = p2
            _add_point(sums, origin, p0, p1, p2)
            if orient:
                w0, w1, w2 = w[13, k], w[14, k], w[15, k]
                _add_rotation(sums, w0, w1, w2)
                if keep:
                    rotvec[s, 0] = w0
                    rotvec[s, 1] = w1
                    rotvec[s, 2] = w2
    _close_sums(sums)


@numba.njit(cache=True, nogil=True)
def add_sums(positions, rotvec, origin, sums):  # type: ignore[no-untyped-def]
    """Add the sums of ``chunk_with_sums`` for positions (N, 3) computed elsewhere.

    ``rotvec`` (N, 3) adds the orientation's sums; with no rows it adds none.
    """
    orient = rotvec.shape[0] == positions.shape[0]
    for s in range(positions.shape[0]):
        _add_point(sums, origin, positions[s, 0], positions[s, 1], positions[s, 2])
        if orient:
            _add_rotation(sums, rotvec[s, 0], rotvec[s, 1], rotvec[s, 2])
    _close_sums(sums)


def _check_batch(x: NDArray[np.float64]) -> None:
    if x.ndim != 2 or x.shape[1] != N_INPUTS:
        raise ValueError(f"expected inputs of shape (N, 9), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("inputs must be finite")


def batch_positions(robot: AugmentedRobot, x: ArrayLike) -> NDArray[np.float64]:
    """Return shape (N, 3): end-point positions (m, DH base frame) for inputs (N, 9).

    Runs in parallel over the samples on every core numba is allowed to use.
    """
    arr = np.asarray(x, dtype=np.float64)
    _check_batch(arr)
    nominal = np.zeros(N_INPUTS)
    out = np.empty((arr.shape[0], 3))
    # arr.T is a strided view: each sample's nine inputs stay adjacent in memory, no copy.
    _positions_kernel(nominal, arr.T, chain_constants(robot), out)
    return out


def batch_deviated(
    robot: AugmentedRobot,
    nominal: NDArray[np.float64],
    deviations: NDArray[np.float64],
    rot_ref: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Return positions (N, 3) in m and, with ``rot_ref``, orientation errors (N, 3) in rad.

    Args:
        robot: The model.
        nominal: Shape (9,), nominal inputs (rad, m).
        deviations: Shape (N, 9), deviations from ``nominal`` (the Monte Carlo draws).
        rot_ref: Shape (3, 3), reference rotation; the error is the rotation vector of
            ``R(x) R_ref^T`` in base axes, comparable with the angular Jacobian rows.
    """
    dev_rows = np.asarray(deviations, dtype=np.float64)
    _check_batch(dev_rows)
    dev = dev_rows.T
    nom = np.ascontiguousarray(nominal, dtype=np.float64)
    consts = chain_constants(robot)
    out = np.empty((dev.shape[1], 3))
    if rot_ref is None:
        _positions_kernel(nom, dev, consts, out)
        return out, None
    rotvec = np.empty((dev.shape[1], 3))
    poses_chunk(nom, dev, consts, np.ascontiguousarray(rot_ref, dtype=np.float64), out, rotvec)
    return out, rotvec
