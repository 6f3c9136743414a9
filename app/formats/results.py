"""Results as plain data: the JSON object of ``augur analyze --json`` and statistics CSV rows.

Shared by the command line and the dashboard's report bundle so both write the same
fields. Values stay SI (m, m^2, rad) as the field names say; None where undefined.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from app.formats.budget import input_rows
from app.formats.request import AnalysisSettings
from kinematics.inputs import InputModel
from kinematics.model import AXIS_NAMES
from kinematics.parameters import SI_UNITS
from kinematics.results import Budget, UncertaintyResult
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
            "names": list(inputs.names),
            "nominal": _floats(inputs.nominal),
            "std": _floats(inputs.std),
            "distributions": list(inputs.kinds),
            "units": [SI_UNITS[n] for n in inputs.names],
            "cte_per_k": inputs.cte_per_k,
            "correlation": _correlation(inputs),
            "budget": [
                dataclasses.asdict(row)
                for row in input_rows(inputs, settings.budget if settings is not None else None)
            ],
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
        names = result.budget.input_names
        out["budget"] = {
            axis: {name: float(result.budget.shares[a, j]) for j, name in enumerate(names)}
            for a, axis in enumerate(AXIS_NAMES)
        }
        out["uncertainty_budget"] = budget_to_dict(result.budget)
    if result.validation is not None:
        v = result.validation
        out["validation"] = {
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


def _axes_total(values: Any, total: float) -> dict[str, float | None]:
    out: dict[str, float | None] = {a: _floats(values[i]) for i, a in enumerate(AXIS_NAMES)}
    out["total"] = _floats(total)
    return out


def _correlation(inputs: InputModel) -> list[dict[str, Any]]:
    """Return the correlated pairs ``[{"names": [a, b], "r": r}]`` of ``inputs``."""
    if inputs.covariance is None:
        return []
    std = np.where(inputs.std > 0.0, inputs.std, 1.0)
    corr = inputs.covariance / np.outer(std, std)
    n = inputs.size
    return [
        {"names": [inputs.names[i], inputs.names[j]], "r": float(corr[i, j])}
        for i in range(n)
        for j in range(i + 1, n)
        if corr[i, j] != 0.0
    ]


def budget_to_dict(budget: Budget) -> dict[str, Any]:
    """Return the budget keyed by input (largest total share first) and by group.

    Shares are fractions of each axis' first-order variance and of its trace
    (``total``); ``u_contribution_m`` is ``|J_aj| u_j``, the standard uncertainty each
    input alone gives each axis. ``monte_carlo_one_at_a_time`` holds the Monte Carlo
    shares where first order failed validation, else None.
    """
    total = budget.total_shares
    by_input = {}
    mc = budget.mc_shares
    for j in budget.ranked():
        name = budget.input_names[j]
        by_input[name] = {
            "group": budget.groups[j],
            "shares": _axes_total(budget.shares[:, j], total[j]),
            "u_contribution_m": _floats(np.sqrt(budget.contributions_m2[:, j])),
            "monte_carlo_one_at_a_time": None if mc is None else _floats(mc[:, j]),
        }
    group_axis = budget.group_sum(budget.shares)
    group_total = budget.group_sum(total)
    order = np.argsort(-group_total, kind="stable")
    by_group = {
        budget.group_names[g]: {
            "shares": _axes_total(group_axis[:, g], group_total[g]),
            "inputs": [
                n
                for n, gr in zip(budget.input_names, budget.groups, strict=True)
                if gr == budget.group_names[g]
            ],
        }
        for g in order
    }
    variance = budget.variance_m2
    trace = float(np.sum(variance)) if variance is not None else 0.0
    corr_m2 = budget.correlation_m2 if budget.correlation_m2 is not None else np.zeros(3)
    return {
        "basis": "first order (JCGM 100 5.1): (J_aj u_j)^2 / u_a(y)^2",
        "by_input": by_input,
        "by_group": by_group,
        "correlation": _axes_total(
            budget.correlation_shares, float(np.sum(corr_m2)) / trace if trace > 0 else 0.0
        ),
    }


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
