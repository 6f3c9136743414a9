"""Statistics of a result as dashboard markdown (the CSV is ``app.formats.results``'s).

The table imitates the paper's Table 2 (mean, standard deviation, skewness per axis) and
adds the excess kurtosis and the 95 % coverage interval, each column with its unit.
"""

from __future__ import annotations

from app.formats.units import M_TO_MM, M_TO_UM, S_TO_MS
from kinematics.model import AXIS_NAMES
from kinematics.results import UncertaintyResult


def _shape(value: float | None) -> str:
    """Skewness or excess kurtosis in the narrow table: three decimals, a sign, no run-on."""
    return "undefined" if value is None else f"{value:+.3f}"


STATS_UNITS: dict[str, float] = {"µm": M_TO_UM, "mm": M_TO_MM}
"""Units offered for the spreads in the statistics table: name -> factor from m."""


def stats_markdown(result: UncertaintyResult, unit: str = "µm") -> str:
    """Return the Table 2 style statistics table as markdown, spreads in one ``unit``.

    Positions (nominal, mean) are in mm on their own lines; the table holds the mean's
    offset from nominal, the standard deviation and the 95 % interval in ``unit`` (µm
    or mm) and the shape numbers, with short headers so that the columns stay apart in
    the narrow side panel.
    """
    scale = STATS_UNITS[unit]
    nominal = ", ".join(
        f"{axis} {v * M_TO_MM:.4f}"
        for axis, v in zip(AXIS_NAMES, result.nominal_position_m, strict=True)
    )
    mean = ", ".join(
        f"{axis} {v * M_TO_MM:.4f}" for axis, v in zip(AXIS_NAMES, result.mean_m, strict=True)
    )
    lines = [
        f"Nominal (mm): {nominal}.  ",
        f"Mean (mm): {mean}.",
        "",
        f"| axis | Δmean ({unit}) | std ({unit}) | skew. | ex. kurt. |",
        "|:-:|-:|-:|-:|-:|",
    ]
    intervals = []
    for k, axis in enumerate(AXIS_NAMES):
        nom = float(result.nominal_position_m[k])
        low, high = ((float(v) - nom) * scale for v in result.coverage_interval_95_m[k])
        lines.append(
            f"| **{axis}** | {(result.mean_m[k] - nom) * scale:.4g} "
            f"| {result.std_m[k] * scale:.4g} "
            f"| {_shape(result.skewness[k])} | {_shape(result.excess_kurtosis[k])} |"
        )
        intervals.append(f"{axis} [{low:.4g}, {high:.4g}]")
    lines.append("")
    lines.append(f"95 % intervals about the nominal point ({unit}): {', '.join(intervals)}.")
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
            f"**{'Second' if v.method == 'second-order' else 'First'} order vs Monte Carlo** "
            f"(GUM S1 §8): {verdict}; "
            f"{100 * v.fraction_inside_ellipsoid:.1f} % of MC points inside its ellipsoid."
        )
    what = "grid points" if result.method == "lotus" else "trials"
    samples = "" if result.samples is None else f", {result.samples:,} {what}"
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
