"""Statistics of a result as dashboard markdown (the CSV is ``app.formats.results``'s).

The table imitates the paper's Table 2 (mean, standard deviation, skewness per axis) and
adds the excess kurtosis and the 95 % coverage interval, each column with its unit.
"""

from __future__ import annotations

from app.formats.units import M_TO_MM, M_TO_UM, S_TO_MS
from kinematics.model import AXIS_NAMES
from kinematics.results import UncertaintyResult


def _moment(value: float | None) -> str:
    return "undefined" if value is None else f"{value:.4g}"


def stats_markdown(result: UncertaintyResult) -> str:
    """Return the Table 2 style statistics table as markdown (units in the header)."""
    lines = [
        "| | mean (m) | std (µm) | skewness | kurtosis − 3 |",
        "|:-|-:|-:|-:|-:|",
    ]
    intervals = []
    for k, axis in enumerate(AXIS_NAMES):
        nominal = float(result.nominal_position_m[k])
        low, high = ((float(v) - nominal) * M_TO_UM for v in result.coverage_interval_95_m[k])
        lines.append(
            f"| **{axis}** | {result.mean_m[k]:.6f} | {result.std_m[k] * M_TO_UM:.4g} "
            f"| {_moment(result.skewness[k])} | {_moment(result.excess_kurtosis[k])} |"
        )
        intervals.append(f"{axis} [{low:.4g}, {high:.4g}]")
    lines.append("")
    lines.append(f"95 % intervals about the nominal point (µm): {', '.join(intervals)}.")
    return "\n".join(lines)


def summary_markdown(result: UncertaintyResult, exaggeration: float) -> str:
    """Return the ellipsoid, orientation, validation, warnings and timing as markdown.

    Args:
        result: The result shown.
        exaggeration: The factor the 3-D ellipsoid is drawn magnified by.
    """
    ell = result.ellipsoid_95
    axes_mm = ", ".join(f"{a * M_TO_MM:.4g}" for a in ell.semi_axes_m)
    parts = [
        f"**95 % ellipsoid** semi-axes ({axes_mm}) mm, k = {ell.k:.4g}; "
        f"drawn **×{exaggeration:g}**.",
    ]
    if result.orientation_std_deg is not None:
        orient = ", ".join(f"{v:.3g}" for v in result.orientation_std_deg)
        parts.append(f"**Orientation** std of rotation vector ({orient})°.")
    if result.validation is not None:
        v = result.validation
        verdict = "validated" if v.passed else "**not validated**"
        parts.append(
            f"**First order vs Monte Carlo** (GUM S1 §8): {verdict}; "
            f"{100 * v.fraction_inside_ellipsoid:.1f} % of MC points inside its ellipsoid."
        )
    samples = "" if result.samples is None else f", {result.samples:,} samples"
    parts.append(
        f"Computed by **{result.method}**{samples} in {result.elapsed_s * S_TO_MS:.1f} ms."
    )
    notes = [
        f"{axis}: {note}"
        for axis, note in zip(AXIS_NAMES, result.moment_notes, strict=True)
        if note
    ]
    notes += list(result.warnings)
    if notes:
        parts.append("\n".join(f"- ⚠ {w}" for w in dict.fromkeys(notes)))
    return "\n\n".join(parts)
