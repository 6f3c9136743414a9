"""Statistics of joint-encoder readings recorded while the arm stands still (paper section 4).

A recording is ``N`` timestamps ``t_s`` (s) and readings ``q_rad`` (N, 6). Per joint this
module estimates the mean and standard deviation, the shape (skewness, excess kurtosis),
the quantisation step seen, a normality test, a linear drift with its uncertainty, and
the lag-1 autocorrelation with the effective sample size it implies. The result can be
turned into the joint part of the propagation's input model, either as fitted Gaussian
sigmas or as the empirical distribution of the recorded deviations (JCGM 101 6.4).

What a standstill recording measures is the encoder's noise at one pose (repeatability),
not its accuracy (the +/-0.1 deg of the data sheet, mostly systematic): the two answer
different questions, and the input model says which one it uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics import statistics
from kinematics.inputs import InputModel, make_inputs
from kinematics.model import N_INPUTS, N_JOINTS

# D'Agostino-Pearson's K^2 combines the skewness and kurtosis tests; its kurtosis test
# needs at least 20 samples (D'Agostino, Belanger, D'Agostino 1990).
MIN_SAMPLES_NORMALITY = statistics.MIN_NORMALITY_SAMPLES
# With fewer distinct readings than this, the histogram is a few quantisation levels and
# a test against a continuous normal law measures the quantiser, not the noise.
MIN_DISTINCT_NORMALITY = 5
MIN_SAMPLES = 3
ENCODER_INPUT_USES: tuple[str, ...] = ("fitted", "empirical")


@dataclass(frozen=True)
class JointStatistics:
    """Statistics of one joint's readings.

    Attributes:
        joint: Joint number, 1 to 6 (as on the teach pendant).
        samples: Number of readings N.
        mean_rad: Sample mean (rad).
        mean_standard_error_rad: ``std / sqrt(n_eff)`` (rad), allowing for autocorrelation.
        std_rad: Sample standard deviation, divisor N - 1 (rad).
        std_standard_error_rad: ``std / sqrt(2 (n_eff - 1))`` (rad), the standard error of
            a normal sample's standard deviation with the effective sample size.
        std_sheppard_rad: ``sqrt(std^2 - step^2 / 12)`` (rad), the spread with the
            quantiser's variance removed (Sheppard's correction); None without a step.
        skewness: Sample skewness (bias-corrected); None where undefined.
        excess_kurtosis: Sample excess kurtosis (bias-corrected); None where undefined.
        distinct_values: Number of distinct readings.
        quantisation_step_rad: Smallest gap between distinct readings (rad); None when
            every reading is the same.
        normality_test: Name of the test used.
        normality_p: Its p-value (small values reject normality); None where not
            meaningful (see ``notes``).
        drift_rad_per_s: Least-squares slope of the readings against time (rad/s).
        drift_standard_error_rad_per_s: Its standard error (rad/s), inflated by the
            residuals' autocorrelation.
        lag1_autocorrelation: Lag-1 autocorrelation of the residuals about the drift
            line; None where the residuals have no spread.
        effective_samples: ``N (1 - r1) / (1 + r1)`` for an AR(1) process, between 1 and N.
        notes: Why a value is undefined or should be read with care.
    """

    joint: int
    samples: int
    mean_rad: float
    mean_standard_error_rad: float
    std_rad: float
    std_standard_error_rad: float
    std_sheppard_rad: float | None
    skewness: float | None
    excess_kurtosis: float | None
    distinct_values: int
    quantisation_step_rad: float | None
    normality_test: str
    normality_p: float | None
    drift_rad_per_s: float
    drift_standard_error_rad_per_s: float
    lag1_autocorrelation: float | None
    effective_samples: float
    notes: tuple[str, ...]


@dataclass(frozen=True)
class EncoderStatistics:
    """Statistics of a recording of the six joints.

    Attributes:
        joints: Six ``JointStatistics``, joint 1 first.
        samples: Number of readings N.
        duration_s: Time from the first to the last reading (s).
        rate_hz: ``(N - 1) / duration_s``, the mean reading rate (Hz).
    """

    joints: tuple[JointStatistics, ...]
    samples: int
    duration_s: float
    rate_hz: float

    @property
    def mean_rad(self) -> NDArray[np.float64]:
        """Return shape (6,), the mean of each joint (rad)."""
        return np.array([j.mean_rad for j in self.joints])

    @property
    def std_rad(self) -> NDArray[np.float64]:
        """Return shape (6,), the standard deviation of each joint (rad)."""
        return np.array([j.std_rad for j in self.joints])


def check_recording(
    t_s: ArrayLike, q_rad: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return a recording as float arrays after checking its shapes and values.

    Args:
        t_s: Shape (N,), strictly increasing times (s).
        q_rad: Shape (N, 6), joint readings (rad).

    Raises:
        ValueError: Wrong shapes, fewer than 3 readings, non-finite values, or times that
            do not increase; the message quotes the shape or the first bad index.
    """
    t = np.asarray(t_s, dtype=np.float64)
    q = np.asarray(q_rad, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t_s must have shape (N,), got {t.shape}")
    if q.shape != (t.size, N_JOINTS):
        raise ValueError(f"q_rad must have shape ({t.size}, {N_JOINTS}), got {q.shape}")
    if t.size < MIN_SAMPLES:
        raise ValueError(f"a recording needs at least {MIN_SAMPLES} readings, got {t.size}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise ValueError(f"t_s[{bad[0]}] is {float(t[bad[0]])}; times must be finite")
    bad_rows, bad_cols = np.nonzero(~np.isfinite(q))
    if bad_rows.size:
        i, j = int(bad_rows[0]), int(bad_cols[0])
        raise ValueError(
            f"reading {i} of joint {j + 1} is {float(q[i, j])}; readings must be finite"
        )
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"times must increase strictly: t_s[{i + 1}] = {t[i + 1]!r} follows t_s[{i}] = {t[i]!r}"
        )
    return t, q


def distinct_levels(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the sorted distinct values of a 1-D array, merging float rounding twins.

    Two readings closer than 64 ulp of the largest magnitude are one level: a reading
    converted deg -> rad or written and read back as text may differ in its last bits.
    """
    levels = np.unique(values)
    if levels.size < 2:
        return levels
    tol = 64.0 * np.finfo(np.float64).eps * max(float(np.abs(levels).max()), 1.0)
    keep = np.concatenate([[True], np.diff(levels) > tol])
    return levels[keep]


def lag1_autocorrelation(residuals: NDArray[np.float64]) -> float | None:
    """Return ``r1 = sum(e_t e_{t+1}) / sum(e_t^2)`` of zero-mean residuals, None if all zero.

    The standard estimator of a time series' lag-1 autocorrelation (Box, Jenkins,
    Reinsel, *Time Series Analysis*, 2.1.5).
    """
    denom = float(residuals @ residuals)
    if denom == 0.0:
        return None
    return float(residuals[:-1] @ residuals[1:]) / denom


def effective_sample_size(n: int, r1: float | None) -> float:
    """Return ``n (1 - r1) / (1 + r1)`` clipped to [1, n] (AR(1) variance inflation).

    Negative correlation would give more than ``n``; it is capped at ``n`` so that the
    standard errors derived from it are never smaller than those of independent readings.
    """
    if r1 is None:
        return float(n)
    r = min(max(r1, -0.999999), 0.999999)
    return float(min(max(n * (1.0 - r) / (1.0 + r), 1.0), n))


def joint_statistics(
    joint: int, t_s: NDArray[np.float64], q: NDArray[np.float64]
) -> JointStatistics:
    """Return the statistics of one joint's readings.

    Args:
        joint: Joint number 1-6 (for messages).
        t_s: Shape (N,), strictly increasing times (s).
        q: Shape (N,), readings (rad).

    The drift is the ordinary least-squares slope ``b`` of ``q = a + b t``; its standard
    error ``s_e / sqrt(sum (t - t_mean)^2)`` is multiplied by ``sqrt(N / n_eff)``, the
    AR(1) inflation, because standstill readings are rarely independent.
    """
    n = q.size
    notes: list[str] = []
    levels = distinct_levels(q)
    # One level: the mean is that reading exactly, so the spread and drift come out as
    # exact zeros rather than the rounding of a mean of equal numbers.
    mean = float(q[0]) if levels.size == 1 else float(np.mean(q))
    centred = q - mean
    std = float(np.sqrt(centred @ centred / (n - 1)))
    step = float(np.min(np.diff(levels))) if levels.size > 1 else None

    tc = t_s - t_s.mean()
    slope = float(tc @ centred / (tc @ tc))
    residuals = centred - slope * tc
    r1 = lag1_autocorrelation(residuals)
    n_eff = effective_sample_size(n, r1)
    dof = max(n - 2, 1)
    s_e = float(np.sqrt(residuals @ residuals / dof))
    slope_se = s_e / float(np.sqrt(tc @ tc)) * float(np.sqrt(n / n_eff))

    skew: float | None = None
    kurt: float | None = None
    normality_p: float | None = None
    sheppard: float | None = None
    if levels.size == 1:
        notes.append(
            f"joint {joint}: all {n} readings are equal ({mean:.10g} rad); the noise is "
            "below the encoder step, so skewness, kurtosis and normality are undefined"
        )
    else:
        skew = statistics.sample_skewness(q)
        kurt = statistics.sample_excess_kurtosis(q)
        assert step is not None
        sheppard = float(np.sqrt(max(std**2 - step**2 / 12.0, 0.0)))
        if levels.size < MIN_DISTINCT_NORMALITY:
            notes.append(
                f"joint {joint}: only {levels.size} distinct readings; the histogram is "
                "dominated by quantisation, so no normality test is reported"
            )
        elif n < MIN_SAMPLES_NORMALITY:
            notes.append(
                f"joint {joint}: {n} readings; the normality test needs at least "
                f"{MIN_SAMPLES_NORMALITY}"
            )
        else:
            normality_p = statistics.dagostino_pearson(q)[1]
            if n_eff < 0.5 * n:
                notes.append(
                    f"joint {joint}: lag-1 autocorrelation {r1:.2f} leaves about "
                    f"{n_eff:.0f} independent readings of {n}; the normality p-value "
                    "assumes independence and is too small"
                )
        if std < step:
            notes.append(
                f"joint {joint}: spread {std:.3g} rad is below the quantisation step "
                f"{step:.3g} rad; the standard deviation is mostly quantisation"
            )
    return JointStatistics(
        joint=joint,
        samples=n,
        mean_rad=mean,
        mean_standard_error_rad=std / float(np.sqrt(n_eff)),
        std_rad=std,
        std_standard_error_rad=std / float(np.sqrt(2.0 * max(n_eff - 1.0, 1.0))),
        std_sheppard_rad=sheppard,
        skewness=skew,
        excess_kurtosis=kurt,
        distinct_values=int(levels.size),
        quantisation_step_rad=step,
        normality_test="D'Agostino-Pearson K^2",
        normality_p=normality_p,
        drift_rad_per_s=slope,
        drift_standard_error_rad_per_s=slope_se,
        lag1_autocorrelation=r1,
        effective_samples=n_eff,
        notes=tuple(notes),
    )


def encoder_statistics(t_s: ArrayLike, q_rad: ArrayLike) -> EncoderStatistics:
    """Return the per-joint statistics of a standstill recording.

    Args:
        t_s: Shape (N,), strictly increasing times (s), N >= 3.
        q_rad: Shape (N, 6), joint readings (rad).

    Raises:
        ValueError: See :func:`check_recording`.
    """
    t, q = check_recording(t_s, q_rad)
    duration = float(t[-1] - t[0])
    joints = tuple(joint_statistics(j + 1, t, q[:, j]) for j in range(N_JOINTS))
    return EncoderStatistics(
        joints=joints, samples=t.size, duration_s=duration, rate_hz=(t.size - 1) / duration
    )


def encoder_input_model(
    stats: EncoderStatistics,
    nominal: ArrayLike,
    stage_std_m: ArrayLike,
    *,
    use: str = "fitted",
    q_rad: ArrayLike | None = None,
    stage_kind: str = "normal",
) -> InputModel:
    """Return the propagation's input model with the joints taken from a recording.

    Args:
        stats: Statistics of the recording.
        nominal: Shape (9,), nominal joint angles (rad) and stage displacements (m) of
            the analysis (not the recorded means: the recording gives the spread).
        stage_std_m: Shape (3,), the stages' standard uncertainties (m).
        use: ``"fitted"``: each joint Gaussian with its recorded standard deviation;
            ``"empirical"``: each joint resampled from its recorded deviations from the
            mean (JCGM 101 6.4), which keeps skewness, kurtosis and quantisation.
        q_rad: Shape (N, 6), the recording itself; required for ``"empirical"``.
        stage_kind: Distribution of the stage errors (``"normal"`` or ``"uniform"``).

    Raises:
        ValueError: Unknown ``use``, a missing or mismatched recording, bad shapes.
    """
    if use not in ENCODER_INPUT_USES:
        raise ValueError(f"use {use!r} is unknown; valid: {', '.join(ENCODER_INPUT_USES)}")
    stage = np.asarray(stage_std_m, dtype=np.float64)
    if stage.shape != (3,):
        raise ValueError(f"stage_std_m must have shape (3,), got {stage.shape}")
    std = np.concatenate([stats.std_rad, stage])
    kinds: Sequence[str]
    if use == "fitted":
        kinds = ("normal",) * N_JOINTS + (stage_kind,) * 3
        return make_inputs(nominal, std, kinds)
    if q_rad is None:
        raise ValueError("use='empirical' needs the recorded readings q_rad (N, 6)")
    q = np.asarray(q_rad, dtype=np.float64)
    if q.shape != (stats.samples, N_JOINTS):
        raise ValueError(
            f"q_rad must have the recording's shape ({stats.samples}, {N_JOINTS}), got {q.shape}"
        )
    deviations = q - stats.mean_rad
    empirical: list[NDArray[np.float64] | None] = [deviations[:, j] for j in range(N_JOINTS)]
    empirical += [None] * (N_INPUTS - N_JOINTS)
    kinds = ("empirical",) * N_JOINTS + (stage_kind,) * 3
    return make_inputs(nominal, std, kinds, empirical=empirical)
