"""Results as plain data: the JSON object of ``augur analyze --json`` and statistics CSV rows.

Shared by the command line and the dashboard's report bundle so both write the same
fields. Values stay SI (m, m^2, rad) as the field names say; None where undefined.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.formats.request import AnalysisSettings
from kinematics.model import AXIS_NAMES, INPUT_NAMES
from kinematics.results import UncertaintyResult
from kinematics.robots import DHTable


def _floats(values: Any) -> Any:
    """Return nested lists of floats, with non-finite values as None (JSON has no nan)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 0:
        v = float(arr)
        return v if math.isfinite(v) else None
    return [_floats(v) for v in arr]


def result_to_dict(
    result: UncertaintyResult,
    settings: AnalysisSettings | None = None,
    dh: DHTable | None = None,
) -> dict[str, Any]:
    """Return the JSON-ready dictionary of a result (the ``augur analyze --json`` object).

    With ``dh``, the DH table used is included (a controller's calibration is not named
    by ``--robot`` alone).
    """
    ell = result.ellipsoid_95
    inputs = result.inputs
    out: dict[str, Any] = {
        "method": result.method,
        "robot": result.robot,
        "frame": "DH base frame of the paper's Table 1",
        "inputs": {
            "names": list(INPUT_NAMES),
            "nominal": _floats(inputs.nominal),
            "std": _floats(inputs.std),
            "distributions": list(inputs.kinds),
            "units": ["rad"] * 6 + ["m"] * 3,
        },
        "nominal_position_m": _floats(result.nominal_position_m),
        "mean_m": _floats(result.mean_m),
        "std_m": _floats(result.std_m),
        "covariance_m2": _floats(result.covariance_m2),
        "skewness": list(result.skewness),
        "excess_kurtosis": list(result.excess_kurtosis),
        "moment_notes": list(result.moment_notes),
        "coverage_interval_95_m": _floats(result.coverage_interval_95_m),
        "shortest_interval_95_m": None
        if result.shortest_interval_95_m is None
        else _floats(result.shortest_interval_95_m),
        "ellipsoid_95": {
            "k": ell.k,
            "coverage": ell.coverage,
            "center_m": _floats(ell.center_m),
            "semi_axes_m": _floats(ell.semi_axes_m),
            "axes": _floats(ell.axes.T),
        },
        "budget": None,
        "orientation_std_deg": None
        if result.orientation_std_deg is None
        else _floats(result.orientation_std_deg),
        "samples": result.samples,
        "seed": result.seed,
        "validation": None,
        "warnings": list(result.warnings),
        "elapsed_s": result.elapsed_s,
    }
    if result.budget is not None:
        out["budget"] = {
            axis: {name: float(result.budget.shares[a, j]) for j, name in enumerate(INPUT_NAMES)}
            for a, axis in enumerate(AXIS_NAMES)
        }
    if result.validation is not None:
        v = result.validation
        out["validation"] = {
            "method": v.method,
            "passed": v.passed,
            "axis_passed": list(v.axis_passed),
            "delta_m": _floats(v.delta_m),
            "d_low_m": _floats(v.d_low_m),
            "d_high_m": _floats(v.d_high_m),
            "mc_samples": v.mc_samples,
            "fraction_inside_ellipsoid": v.fraction_inside_ellipsoid,
        }
    if dh is not None:
        out["dh"] = {
            "name": dh.name,
            "theta_rad": _floats(dh.theta),
            "a_m": _floats(dh.a),
            "d_m": _floats(dh.d),
            "alpha_rad": _floats(dh.alpha),
        }
    if settings is not None:
        out["command"] = settings.to_command()
    return out


STATS_CSV_HEADER: tuple[str, ...] = (
    "axis",
    "nominal_m",
    "mean_m",
    "std_m",
    "skewness",
    "excess_kurtosis",
    "interval_95_low_m",
    "interval_95_high_m",
)


def stats_rows(result: UncertaintyResult) -> list[list[str]]:
    """Return one CSV row per axis (header ``STATS_CSV_HEADER``); empty cells where undefined."""

    def cell(v: float | None) -> str:
        return "" if v is None else repr(float(v))

    return [
        [
            AXIS_NAMES[a],
            cell(result.nominal_position_m[a]),
            cell(result.mean_m[a]),
            cell(result.std_m[a]),
            cell(result.skewness[a]),
            cell(result.excess_kurtosis[a]),
            cell(result.coverage_interval_95_m[a, 0]),
            cell(result.coverage_interval_95_m[a, 1]),
        ]
        for a in range(3)
    ]
