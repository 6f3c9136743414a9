"""The end point's PDF after the fine-positioning loop: predicted, and simulated in batch.

The loop (``kinematics.fine_positioning``) holds the joints, measures the end point with
the tracker (``R`` readings averaged), maps the error into the stage axes through
``A = R_base2flange M S`` and moves the stage. Write, for the measurement that leads to
the last correction, ``m = p + b + n`` (true point, registration error ``b`` at the
target, tracker noise ``n`` of the mean of ``R`` readings), ``r0`` for the stage's repeat
error on the move before that measurement and ``r1`` on the correcting move (stage
axes, per move independent). The loop steps from the set-point, not from where the
stage really went, so with gain 1 the last correction puts the true end point at

    p_final - p_target = -(b + n) + A (r1 - r0),

whatever the arm's own errors were: they are constant while the joints are held, and
the feedback removes them (to first order in the error of ``A``, which the arm's errors
tilt by their angle: a 1e-3 relative error of a correction of tens of micrometres). The
closed-loop PDF is therefore Gaussian with

    C_closed = C_reg + (u_T^2 / R) I + 2 u_s^2 A A^T              (1)

(first order, JCGM 100 5.2): the tracker and the stage set it, not the arm. The
loop's stopping rule then keeps the runs whose last measured error was small, which
narrows the PDF; ``closed_loop_covariance`` gives the conditioned form (2). The
open-loop PDF beside it is that of the arm and stage alone, ``J cov_x J^T``.

The check: ``simulate`` runs the real decision rule (``fine_positioning.decide``) on many
independent loop runs at once, each with its own unknown arm errors (fixed joint offsets
the model does not know), registration error, tracker noise and stage repeat errors; the
forward kinematics of all runs is one batched call per iteration, not a 10 Hz loop. The
fraction of final points inside the 95 % ellipsoid of (1) is compared with 0.95 through
its Clopper-Pearson interval (Clopper and Pearson, Biometrika 26, 1934).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.fine_positioning import (
    FineStep,
    decide,
    noise_floor_m,
    stage_axes_base,
    stage_for_target,
    travel_violation,
)
from kinematics.model import N_JOINTS, AugmentedRobot
from kinematics.statistics import COVERAGE, chi2_k, clopper_pearson

K95_3D = chi2_k(COVERAGE, 3)
MIN_RUNS = 1000


@dataclass(frozen=True)
class LoopNoise:
    """What sets the closed-loop PDF.

    Attributes:
        tracker_u_m: Per-coordinate standard uncertainty of one tracker reading (m).
        readings: Readings averaged per measurement.
        stage_repeatability_m: Per-axis standard deviation of a stage move's repeat (m).
        registration_u_m: Per-coordinate standard uncertainty of the registered point at
            the target (m): the tracker-to-base registration's error there.
    """

    tracker_u_m: float
    readings: int
    stage_repeatability_m: float
    registration_u_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tracker_u_m", "stage_repeatability_m", "registration_u_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1e-3):
                raise ValueError(f"{name} is {value} m; it must be in [0, 1e-3] m")
        if not 1 <= self.readings <= 1000:
            raise ValueError(f"readings is {self.readings}; it must be in [1, 1000]")


_LEVI_CIVITA = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI_CIVITA[_i, _j, _k], _LEVI_CIVITA[_i, _k, _j] = 1.0, -1.0


def mapping_moments(
    jac: ArrayLike, cov_joints: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return mean (3,) and covariance (3, 3) of the first correction's mapping error (m, m^2).

    The model maps the approach error ``e = J_p dq`` into stage steps with its ``A``; the
    arm's own joint errors ``dq`` turn the true ``A`` by ``w = J_w dq``, so the correction
    lands ``w x e`` off (first order in each). With ``a = J_w dq``, ``b = J_p dq`` jointly
    Gaussian, ``E[(a x b)_i] = eps_ijk C_ab[j, k]`` and, by Isserlis' theorem,
    ``E[(a x b)_i (a x b)_l] = eps_ijk eps_lmn (C_ab[j,k] C_ab[m,n] + C_aa[j,m] C_bb[k,n]
    + C_ab[j,n] C_ab[m,k])``.

    Args:
        jac: Shape (6, 6), d(position, rotation)/dq of the end point at the approach.
        cov_joints: Shape (6, 6), covariance of the arm's joint errors (rad^2).
    """
    j = np.asarray(jac, dtype=np.float64)
    cq = np.asarray(cov_joints, dtype=np.float64)
    jp, jw = j[:3], j[3:]
    caa, cbb, cab = jw @ cq @ jw.T, jp @ cq @ jp.T, jw @ cq @ jp.T
    eps = _LEVI_CIVITA
    mean = np.einsum("ijk,jk->i", eps, cab)
    second = (
        np.einsum("ijk,lmn,jk,mn->il", eps, eps, cab, cab)
        + np.einsum("ijk,lmn,jm,kn->il", eps, eps, caa, cbb)
        + np.einsum("ijk,lmn,jn,mk->il", eps, eps, cab, cab)
    )
    return mean, second - np.outer(mean, mean)


def acceptance_radius_m(tolerance_m: float, noise: LoopNoise) -> float:
    """Return the measured error below which the loop stops (``decide``'s rule), m.

    The tolerance when it is at least the noise floor, else the noise floor.
    """
    floor = noise_floor_m(noise.tracker_u_m, noise.readings, noise.stage_repeatability_m)
    return tolerance_m if tolerance_m >= floor else floor


def closed_loop_covariance(
    axes_base: ArrayLike,
    noise: LoopNoise,
    mapping_cov_m2: ArrayLike | None = None,
    accept_radius_m: float | None = None,
) -> NDArray[np.float64]:
    """Return ``C_closed`` (3, 3) in m^2: equation (1), or (2) with the stopping rule.

    Args:
        axes_base: Shape (3, 3), ``A``: stage axis k's direction in the base frame, column k.
        noise: The loop's noise.
        mapping_cov_m2: Shape (3, 3), the first correction's mapping error
            (``mapping_moments``), left after a loop that stops after one correction.
        accept_radius_m: The loop stops on a measured error within this radius
            (``acceptance_radius_m``); None for equation (1) alone.

    The stopping rule (2). The measured error after the last correction is
    ``y = f + b + n'`` with ``n'`` the next measurement's noise, and ``b`` cancels:
    ``y = f_0 + n'`` with ``f_0 = f + b`` of covariance ``C_f0`` (equation (1) without
    the registration term). The loop keeps ``f`` only when ``|y| <= t``, so the final
    error is ``f`` given that: with ``K = C_f0 C_y^-1``, ``C_y = C_f0 + (u_T^2 / R) I``,

        C = C_reg + C_f0 - K C_f0 + K E[y y^T | |y| <= t] K^T,

    and for a Gaussian ``y`` of near-isotropic covariance (the stage axes are nearly
    orthonormal) ``E[y y^T | |y| <= t] = c C_y`` with ``c = P(chi2_5 <= t^2 / s^2) /
    P(chi2_3 <= t^2 / s^2)``, ``s^2 = tr(C_y) / 3`` (the second moment of a Gaussian
    truncated to a ball). Runs that go on to another correction are taken to end the same
    way, which the simulated runs bear out.
    """
    a = np.asarray(axes_base, dtype=np.float64)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"axes_base must be a finite (3, 3) matrix, got shape {a.shape}")
    tracker = noise.tracker_u_m**2 / noise.readings * np.eye(3)
    # Two independent repeat errors: the move measured, and the correcting one.
    f0 = tracker + 2.0 * noise.stage_repeatability_m**2 * (a @ a.T)
    if mapping_cov_m2 is not None:
        f0 = f0 + np.asarray(mapping_cov_m2, dtype=np.float64)
    reg = noise.registration_u_m**2 * np.eye(3)
    if accept_radius_m is None:
        return reg + f0
    cy = f0 + tracker
    z = accept_radius_m**2 / (np.trace(cy) / 3.0)
    # chi2.cdf is scipy.special's chdtr (what scipy.stats.chi2.cdf calls): scipy.stats
    # took 1.4 s to import at the dashboard's first Plan search, scipy.special 0.06 s.
    from scipy import special

    c = float(special.chdtr(5, z) / special.chdtr(3, z))
    gain = f0 @ np.linalg.inv(cy)
    return reg + f0 - gain @ f0 + c * gain @ cy @ gain.T


@dataclass(frozen=True)
class LoopSimulation:
    """Simulated loop runs.

    Attributes:
        final_m: Shape (N, 3), true end point minus target after each run (m).
        converged: Shape (N,), the run stopped converged or at the noise floor.
        corrections: Shape (N,), stage corrections made.
        reasons: Stop reason of each run.
    """

    final_m: NDArray[np.float64]
    converged: NDArray[np.bool_]
    corrections: NDArray[np.int64]
    reasons: tuple[str, ...]


def simulate(
    robot: AugmentedRobot,
    joints_rad: ArrayLike,
    target_m: ArrayLike,
    noise: LoopNoise,
    *,
    runs: int,
    rng: np.random.Generator,
    cov_joints: ArrayLike,
    tolerance_m: float,
    max_iterations: int = 10,
    gain: float = 1.0,
) -> LoopSimulation:
    """Simulate ``runs`` independent loop runs in batch.

    Args:
        robot: The model the loop uses (and the simulated arm, plus its errors).
        joints_rad: Shape (6,), the approach joints (held).
        target_m: Shape (3,), the target, DH base frame (m).
        noise: Tracker, readings, stage repeatability, registration.
        runs: Number of runs, >= 1.
        rng: The random generator.
        cov_joints: Shape (6, 6), covariance of each run's fixed joint errors, which the
            model does not know (rad^2).
        tolerance_m: The loop's tolerance (m).
        max_iterations: Corrections allowed.
        gain: Share of the error corrected per step.
    """
    if runs < 1:
        raise ValueError(f"runs is {runs}; it must be >= 1")
    q = np.asarray(joints_rad, dtype=np.float64)
    target = np.asarray(target_m, dtype=np.float64)
    stage0 = stage_for_target(robot, q, target)
    violation = travel_violation(stage0, robot.stage.travel_m)
    if violation is not None:
        raise ValueError(f"the target is out of the stage's reach from these joints: {violation}")
    axes = stage_axes_base(robot, q)
    floor = noise_floor_m(noise.tracker_u_m, noise.readings, noise.stage_repeatability_m)
    arm = rng.multivariate_normal(np.zeros(N_JOINTS), np.asarray(cov_joints, float), runs)
    bias = rng.normal(0.0, noise.registration_u_m, (runs, 3))
    commanded = np.tile(stage0, (runs, 1))
    actual = commanded + rng.normal(0.0, noise.stage_repeatability_m, (runs, 3))
    live = np.ones(runs, dtype=bool)
    history: list[list[FineStep]] = [[] for _ in range(runs)]
    reasons = ["max-iterations"] * runs
    u_mean = noise.tracker_u_m / math.sqrt(noise.readings)
    # Imported here, not with the module: the batched forward kinematics is numba's (about
    # 0.4 s of CPU to import), and the dashboard imports this module at its start.
    from kinematics.batch import batch_positions

    for iteration in range(max_iterations + 1):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        true = batch_positions(robot, np.concatenate([q + arm[idx], actual[idx]], axis=1))
        measured = true + bias[idx] + rng.normal(0.0, u_mean, (idx.size, 3))
        for j, run in enumerate(idx):
            error = target - measured[j]
            steps = history[run]
            steps.append(
                FineStep(
                    iteration,
                    commanded[run].copy(),
                    measured[j],
                    error,
                    float(np.linalg.norm(error)),
                )
            )
            decision = decide(
                steps,
                axes,
                robot.stage.travel_m,
                tolerance_m=tolerance_m,
                noise_floor=floor,
                max_iterations=max_iterations,
                gain=gain,
            )
            if decision.reason is not None:
                live[run] = False
                reasons[run] = decision.reason
                continue
            assert decision.next_stage_m is not None
            commanded[run] = decision.next_stage_m
            actual[run] = commanded[run] + rng.normal(0.0, noise.stage_repeatability_m, 3)
    final = batch_positions(robot, np.concatenate([q + arm, actual], axis=1)) - target
    corrections = np.array([h[-1].iteration if h else 0 for h in history], dtype=np.int64)
    converged = np.array([r in ("converged", "noise-floor") for r in reasons])
    return LoopSimulation(
        final_m=final, converged=converged, corrections=corrections, reasons=tuple(reasons)
    )


@dataclass(frozen=True)
class CoverageCheck:
    """The predicted ellipsoid against simulated outcomes.

    Attributes:
        inside: Outcomes inside the predicted 95 % ellipsoid.
        runs: Outcomes tested.
        fraction: ``inside / runs``.
        interval: The Clopper-Pearson 95 % interval of the true coverage.
        passed: 0.95 lies inside the interval.
    """

    inside: int
    runs: int
    fraction: float
    interval: tuple[float, float]
    passed: bool


def coverage(final_m: ArrayLike, cov_m2: ArrayLike, p: float = COVERAGE) -> CoverageCheck:
    """Return how many outcomes (N, 3) (deviation from target, m) fall in the ellipsoid."""
    d = np.asarray(final_m, dtype=np.float64)
    c = np.asarray(cov_m2, dtype=np.float64)
    d2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(c), d)
    inside = int(np.sum(d2 <= chi2_k(p, 3) ** 2))
    n = d.shape[0]
    interval = clopper_pearson(inside, n)
    return CoverageCheck(
        inside=inside,
        runs=n,
        fraction=inside / n,
        interval=interval,
        passed=interval[0] <= p <= interval[1],
    )
