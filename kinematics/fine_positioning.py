"""Closed-loop fine positioning: the arm goes near a target, the stage removes what is left.

The paper's introduction describes the system: the UR5 brings the stage close to a target
point, a laser tracker measures where the stage end point really is, and the stage
corrects the remaining error. For fixed joints the end point is affine in the stage
displacements (the paper's eq. 5 with the stage as pure translations)::

    p(q, s) = p(q, 0) + A(q) s,   A(q) = R_base2flange(q) R_flange2stage S

with ``S`` the stage axes in the stage frame (columns of ``StageConfig.axes_stage``,
squareness included). A base-frame error ``e = p_target - p_measured`` is therefore
removed by the stage step ``ds = A^-1 e``: through the flange orientation and the stage's
squareness, not by reading ``e`` as stage coordinates.

This module is pure: it computes the mapping, the first stage set-point, the noise floor
and the decision after each measurement. Moving the machine and reading the tracker is
the caller's (``app.cli.finepos``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.chain import build_chain, end_jacobian, end_pose, flange_pose
from kinematics.model import N_JOINTS, AugmentedRobot
from kinematics.tracker_compare import K2_95_3D

STOP_REASONS: tuple[str, ...] = (
    "converged",
    "noise-floor",
    "travel",
    "max-iterations",
    "not-converging",
)


def _vector(name: str, value: ArrayLike, n: int) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {n} finite numbers, got {np.asarray(value).tolist()}")
    return arr


def stage_axes_base(robot: AugmentedRobot, joints_rad: ArrayLike) -> NDArray[np.float64]:
    """Return ``A`` (3, 3): column k is stage axis k's unit direction in the DH base frame.

    Args:
        robot: The augmented robot (its stage mounting and squareness are used).
        joints_rad: Shape (6,), joint angles (rad).

    ``A = R_base2flange R_flange2stage S`` (see the module docstring); equals
    ``d p / d s``, the stage columns of the end-point Jacobian.
    """
    q = _vector("joints_rad", joints_rad, N_JOINTS)
    base2flange, _ = flange_pose(robot, q)
    return base2flange @ robot.stage.flange2stage[:3, :3] @ robot.stage.axes_stage()


def stage_correction(axes_base: ArrayLike, error_base_m: ArrayLike) -> NDArray[np.float64]:
    """Return the stage step ``ds = A^-1 e`` (3,) in m that moves the end point by ``e``.

    Args:
        axes_base: Shape (3, 3), ``A`` from :func:`stage_axes_base`.
        error_base_m: Shape (3,), wanted displacement of the end point, base frame (m).

    Raises:
        ValueError: Bad shapes, or ``A`` singular (stage axes not spanning space).
    """
    a = np.asarray(axes_base, dtype=np.float64)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"axes_base must be a finite (3, 3) matrix, got shape {a.shape}")
    e = _vector("error_base_m", error_base_m, 3)
    # Squareness within +/-0.1 rad keeps cond(A) below about 1.3; 1e6 means broken axes.
    if np.linalg.cond(a) > 1e6:
        raise ValueError(f"stage axes are (nearly) parallel: cond(A) = {np.linalg.cond(a):.3g}")
    return np.asarray(np.linalg.solve(a, e), dtype=np.float64)


def stage_for_target(
    robot: AugmentedRobot, joints_rad: ArrayLike, target_base_m: ArrayLike
) -> NDArray[np.float64]:
    """Return the stage displacements (3,) m that put the model's end point on the target.

    Args:
        robot: The augmented robot.
        joints_rad: Shape (6,), joint angles (rad).
        target_base_m: Shape (3,), target point in the DH base frame (m).

    Exact within the model: ``s = A^-1 (p_target - p(q, 0))``. The result may lie
    outside the travel; :func:`travel_violation` says by how much.
    """
    q = _vector("joints_rad", joints_rad, N_JOINTS)
    target = _vector("target_base_m", target_base_m, 3)
    chain = build_chain(robot)
    _, p0 = end_pose(chain, chain.new_data(), np.concatenate([q, np.zeros(3)]))
    return stage_correction(stage_axes_base(robot, q), target - p0)


def approach_joints(
    robot: AugmentedRobot,
    seed_joints_rad: ArrayLike,
    stage_m: ArrayLike,
    target_base_m: ArrayLike,
    *,
    tolerance_m: float = 1e-9,
    max_iterations: int = 100,
    damping_m: float = 1e-3,
) -> NDArray[np.float64]:
    """Return joint angles near the seed that put the end point, stage at ``stage_m``, on target.

    Position-only inverse kinematics by damped least squares (Levenberg-Marquardt on
    the 3 x 6 position Jacobian ``J``): ``dq = J^T (J J^T + lambda^2 I)^-1 e``, which takes
    the minimum-norm step and so stays near the seed's posture (elbow, wrist).

    Args:
        robot: The augmented robot.
        seed_joints_rad: Shape (6,), a posture near the wanted one (rad).
        stage_m: Shape (3,), stage displacements held fixed (m), e.g. mid-travel.
        target_base_m: Shape (3,), target in the DH base frame (m).
        tolerance_m: Stop when the position error is below this (m).
        max_iterations: Iteration limit.
        damping_m: ``lambda``, in m; keeps steps bounded near singularities.

    Raises:
        ValueError: Bad shapes, the target out of reach from the seed, or a solution
            outside the joint limits.
    """
    q = _vector("seed_joints_rad", seed_joints_rad, N_JOINTS).copy()
    s = _vector("stage_m", stage_m, 3)
    target = _vector("target_base_m", target_base_m, 3)
    chain = build_chain(robot)
    data = chain.new_data()
    for iteration in range(max_iterations + 1):
        x = np.concatenate([q, s])
        _, p = end_pose(chain, data, x)
        e = target - p
        err = float(np.linalg.norm(e))
        if err <= tolerance_m:
            break
        if iteration == max_iterations:
            raise ValueError(
                f"target {np.round(target * 1e3, 3).tolist()} mm is not reachable from the "
                f"seed posture: {err * 1e3:.3f} mm left after {max_iterations} iterations"
            )
        jac = end_jacobian(chain, data, x)[:3, :N_JOINTS]
        step = jac.T @ np.linalg.solve(jac @ jac.T + damping_m**2 * np.eye(3), e)
        # Cap a step at 0.2 rad: the linearisation is poor beyond that.
        biggest = float(np.abs(step).max())
        if biggest > 0.2:
            step *= 0.2 / biggest
        q = q + step
    limits = robot.dh.joint_limits_rad
    for i in range(N_JOINTS):
        if not limits[i, 0] <= q[i] <= limits[i, 1]:
            raise ValueError(
                f"the approach needs joint {i + 1} at {math.degrees(q[i]):.3f} deg, outside "
                f"[{math.degrees(limits[i, 0]):.1f}, {math.degrees(limits[i, 1]):.1f}] deg"
            )
    return q


def travel_violation(stage_m: ArrayLike, travel_m: ArrayLike) -> str | None:
    """Return a message naming the first stage axis outside its travel, or None.

    Args:
        stage_m: Shape (3,), stage displacements (m).
        travel_m: Shape (3, 2), [lower, upper] per axis (m).
    """
    s = _vector("stage_m", stage_m, 3)
    travel = np.asarray(travel_m, dtype=np.float64)
    for k, axis in enumerate("xyz"):
        low, high = travel[k]
        if not low <= s[k] <= high:
            return (
                f"stage {axis} would need {s[k] * 1e3:.4f} mm, outside its travel "
                f"[{low * 1e3:.4f}, {high * 1e3:.4f}] mm"
            )
    return None


def noise_floor_m(tracker_u_m: float, readings: int, stage_repeatability_m: float = 0.0) -> float:
    """Return the 95 % radius of the end-point error the loop cannot resolve (m).

    Averaging ``readings`` tracker readings of per-coordinate standard uncertainty
    ``u_T`` leaves ``u_T / sqrt(readings)`` on each coordinate of the measured point; a
    stage that repeats to ``u_s`` per axis adds ``u_s^2``. The error vector then lies
    within ``sqrt(chi2_3(0.95) (u_T^2 / readings + u_s^2))`` with 95 % probability
    (JCGM 102 7.7 for an isotropic 3-D Gaussian): a measured error below this radius
    cannot be told from zero.

    Args:
        tracker_u_m: Per-coordinate standard uncertainty of one tracker reading (m).
        readings: Readings averaged per measurement, >= 1.
        stage_repeatability_m: Per-axis standard deviation of the stage's repeat (m).
    """
    if readings < 1:
        raise ValueError(f"readings must be >= 1, got {readings}")
    for name, value in (
        ("tracker_u_m", tracker_u_m),
        ("stage_repeatability_m", stage_repeatability_m),
    ):
        if not (math.isfinite(value) and 0.0 <= value <= 1e-3):
            raise ValueError(f"{name} must be in [0, 1e-3] m, got {value}")
    return math.sqrt(K2_95_3D * (tracker_u_m**2 / readings + stage_repeatability_m**2))


@dataclass(frozen=True)
class FineStep:
    """One measurement of the loop.

    Attributes:
        iteration: 0 for the measurement after the approach, then 1, 2, ...
        stage_m: Shape (3,), the stage set-point measured at (m).
        measured_base_m: Shape (3,), mean measured end point, DH base frame (m).
        error_base_m: Shape (3,), ``target - measured`` (m).
        error_norm_m: Its length (m).
    """

    iteration: int
    stage_m: NDArray[np.float64]
    measured_base_m: NDArray[np.float64]
    error_base_m: NDArray[np.float64]
    error_norm_m: float


@dataclass(frozen=True)
class Decision:
    """What to do after a measurement.

    Attributes:
        reason: None to continue, else one of ``STOP_REASONS``.
        message: A sentence for the operator.
        next_stage_m: Shape (3,), the next stage set-point (m) when continuing, else None.
    """

    reason: str | None
    message: str
    next_stage_m: NDArray[np.float64] | None


def _check_decide_arguments(
    steps: Sequence[FineStep], tolerance_m: float, gain: float, max_iterations: int, patience: int
) -> None:
    if not steps:
        raise ValueError("decide needs at least one measured step")
    if not (math.isfinite(tolerance_m) and tolerance_m > 0.0):
        raise ValueError(f"tolerance must be a positive length in m, got {tolerance_m}")
    if not 0.0 < gain <= 1.0:
        raise ValueError(f"gain must be in (0, 1], got {gain}")
    if max_iterations < 0 or patience < 1:
        raise ValueError(
            f"max_iterations must be >= 0 and patience >= 1, got {max_iterations}, {patience}"
        )


def _reached(last: FineStep, tolerance_m: float, noise_floor: float) -> Decision | None:
    """Return the stop at the tolerance, or at the noise floor when that is above it."""
    um = 1e6
    if tolerance_m >= noise_floor:
        if last.error_norm_m <= tolerance_m:
            return Decision(
                "converged",
                f"error {last.error_norm_m * um:.2f} um is within the tolerance "
                f"{tolerance_m * um:.2f} um after {last.iteration} correction(s)",
                None,
            )
    elif last.error_norm_m <= noise_floor:
        return Decision(
            "noise-floor",
            f"error {last.error_norm_m * um:.2f} um is within the noise floor "
            f"{noise_floor * um:.2f} um (95 % radius of tracker noise and stage "
            f"repeatability), which is above the tolerance {tolerance_m * um:.2f} um: the "
            "tolerance cannot be confirmed; average more readings or relax it",
            None,
        )
    return None


def _exhausted(steps: Sequence[FineStep], max_iterations: int, patience: int) -> Decision | None:
    """Return the stop at the iteration limit or for lack of progress, else None."""
    um = 1e6
    last = steps[-1]
    if last.iteration >= max_iterations:
        return Decision(
            "max-iterations",
            f"error {last.error_norm_m * um:.2f} um after the maximum of {max_iterations} "
            "correction(s)",
            None,
        )
    if len(steps) > patience:
        best_before = min(s.error_norm_m for s in steps[:-patience])
        best_recent = min(s.error_norm_m for s in steps[-patience:])
        if best_recent > 0.9 * best_before:
            return Decision(
                "not-converging",
                f"no 10 % improvement in the last {patience} corrections (best "
                f"{best_before * um:.2f} um before, {best_recent * um:.2f} um since); the "
                "stage-to-base mapping or the tracker registration is probably wrong",
                None,
            )
    return None


def decide(
    steps: Sequence[FineStep],
    axes_base: ArrayLike,
    travel_m: ArrayLike,
    *,
    tolerance_m: float,
    noise_floor: float,
    max_iterations: int,
    gain: float = 1.0,
    patience: int = 3,
) -> Decision:
    """Return whether to stop after the latest step, and why, or the next stage set-point.

    Args:
        steps: The measurements so far, oldest first (at least one).
        axes_base: Shape (3, 3), ``A`` at the current joints.
        travel_m: Shape (3, 2), stage travel (m).
        tolerance_m: Wanted end-point error (m), > 0.
        noise_floor: From :func:`noise_floor_m` (m).
        max_iterations: Corrections allowed after the approach, >= 0.
        gain: Share of the measured error corrected per step, in (0, 1].
        patience: Stop as not converging when the best error has not improved by 10 %
            for this many steps.

    Order of the tests: reached the tolerance, when the tolerance is at least the noise
    floor; otherwise, within the noise floor (the remaining error cannot be told from
    measurement noise: correcting it would chase noise, and a reading below the tolerance
    would be luck, not proof); iteration limit; no progress; the next set-point outside
    the travel.
    """
    _check_decide_arguments(steps, tolerance_m, gain, max_iterations, patience)
    last = steps[-1]
    um = 1e6
    stop = _reached(last, tolerance_m, noise_floor) or _exhausted(steps, max_iterations, patience)
    if stop is not None:
        return stop
    step = gain * stage_correction(axes_base, last.error_base_m)
    proposed = last.stage_m + step
    violation = travel_violation(proposed, travel_m)
    if violation is not None:
        return Decision(
            "travel",
            f"travel exhausted: {violation}; error left {last.error_norm_m * um:.2f} um. "
            "Move the arm closer to the target",
            None,
        )
    return Decision(
        None,
        f"correcting {last.error_norm_m * um:.2f} um by a stage step of "
        f"{np.round(step * um, 2).tolist()} um",
        proposed,
    )
