"""Encoder statistics as data: the JSON document and the one table both front ends show.

``encoder_table`` formats every value once (user units: deg, urad); the command line lays
its rows out in fixed-width text, the dashboard as markdown, each choosing its columns.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from app.formats.units import RAD_TO_DEG, RAD_TO_URAD
from kinematics.encoders import EncoderStatistics, JointStatistics

ENCODER_COLUMNS: tuple[str, ...] = (
    "joint",
    "mean (deg)",
    "std (urad)",
    "skew",
    "ex.kurt",
    "step (urad)",
    "normal p",
    "drift (urad/s)",
    "r1",
    "n_eff",
)
"""Column headers of ``encoder_table``; ``std`` and ``drift`` come with their standard
error (``value±se``), an undefined value is ``—``."""


def _optional(value: float | None, fmt: str) -> str:
    return "—" if value is None else format(value, fmt)


def _row(j: JointStatistics) -> tuple[str, ...]:
    step = None if j.quantisation_step_rad is None else j.quantisation_step_rad * RAD_TO_URAD
    return (
        str(j.joint),
        f"{j.mean_rad * RAD_TO_DEG:.8f}",
        f"{j.std_rad * RAD_TO_URAD:.4g}±{j.std_standard_error_rad * RAD_TO_URAD:.2g}",
        _optional(j.skewness, ".3f"),
        _optional(j.excess_kurtosis, ".3f"),
        _optional(step, ".4g"),
        _optional(j.normality_p, ".3g"),
        f"{j.drift_rad_per_s * RAD_TO_URAD:.3g}"
        f"±{j.drift_standard_error_rad_per_s * RAD_TO_URAD:.2g}",
        _optional(j.lag1_autocorrelation, ".3f"),
        f"{j.effective_samples:.0f}",
    )


def encoder_table(stats: EncoderStatistics) -> list[tuple[str, ...]]:
    """Return one row of formatted cells (``ENCODER_COLUMNS``) per joint."""
    return [_row(j) for j in stats.joints]


def encoder_summary(stats: EncoderStatistics) -> str:
    """Return the one-line description of the recording (readings, duration, rate)."""
    return f"{stats.samples} readings over {stats.duration_s:.4g} s ({stats.rate_hz:.4g} Hz)"


def encoder_notes(stats: EncoderStatistics) -> list[str]:
    """Return every joint's notes (quantisation, drift, autocorrelation warnings)."""
    return [note for j in stats.joints for note in j.notes]


def analyze_flags(stats: EncoderStatistics) -> str:
    """Return the ``augur analyze`` flag that uses the fitted sigmas (deg)."""
    return "--joint-sigma-deg " + ",".join(f"{s * RAD_TO_DEG:.6g}" for s in stats.std_rad)


def statistics_document(stats: EncoderStatistics, source: str) -> dict[str, Any]:
    """Return the JSON document of ``augur encoders analyze --json`` (SI units)."""
    joints = []
    for j in stats.joints:
        doc = dataclasses.asdict(j)
        doc["notes"] = list(j.notes)
        joints.append(doc)
    return {
        "file": source,
        "samples": stats.samples,
        "duration_s": stats.duration_s,
        "rate_hz": stats.rate_hz,
        "joints": joints,
        "joint_sigma_deg": [float(s * RAD_TO_DEG) for s in stats.std_rad],
        "analyze_flags": analyze_flags(stats),
    }
