"""Results as plain data: the one JSON document of a result, and the statistics CSV.

``result_to_dict`` is what ``augur analyze --json`` prints and what a dashboard report
bundle writes as ``stats.json`` (under ``"result"``), so both carry the same fields for the
same request. Values stay SI (m, m^2, rad) as the field names say; None where undefined
(JSON has no NaN). Conventions, chosen once:

- ``ellipsoid_95.axes`` is a list of three unit vectors, ``axes[i]`` along
  ``semi_axes_m[i]`` (the columns of ``Ellipsoid.axes``, written as rows);
- ``budget`` is ``{axis: {input: share}}`` of the first-order variance, as in the first
  round; ``uncertainty_budget`` is the whole budget keyed by input (largest first, with
  ``u_contribution_m = |J_aj| u_j`` and the shares of each axis and of the trace) and by
  group; both are what the method reports (first and second order), and
  ``first_order.budget`` holds the same for every method;
- ``seed`` is the seed the Monte Carlo drew from (None when nothing was drawn), and with
  a request ``command`` is the ``augur analyze`` line that reproduces the result.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from typing import Any

import numpy as np

from app.formats.budget import input_rows
from app.formats.request import AnalysisRequest
from kinematics.inputs import InputModel
from kinematics.linear import budget as first_order_budget_of
from kinematics.model import AXIS_NAMES
from kinematics.parameters import SI_UNITS
from kinematics.results import Budget, FirstOrder, UncertaintyResult
from kinematics.robots import DHTable
from kinematics.statistics import standard_deviations

FRAME = "DH base frame of the paper's Table 1 (URDF base_link = Rz(pi) of it)"


def _floats(values: Any) -> Any:
    """Return nested lists of floats, with non-finite values as None (JSON has no nan)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 0:
        v = float(arr)
        return v if math.isfinite(v) else None
    return [_floats(v) for v in arr]


def _optional_floats(values: Any) -> Any:
    return None if values is None else _floats(values)


def first_order_budget(result: UncertaintyResult) -> Budget:
    """Return the first-order budget of ``result``: its own, or from its first order.

    Raises:
        ValueError: ``result`` carries neither a budget nor its first-order propagation.
    """
    if result.budget is not None:
        return result.budget
    if result.first_order is None:
        raise ValueError(f"a {result.method!r} result without its first order has no budget")
    return first_order_budget_of(result.first_order.jacobian[:3], result.inputs)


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


def shares_by_axis(budget: Budget) -> dict[str, dict[str, float]]:
    """Return ``{axis: {input: share}}``: the ``budget`` key of the first round, kept."""
    return {
        axis: {name: float(budget.shares[a, j]) for j, name in enumerate(budget.input_names)}
        for a, axis in enumerate(AXIS_NAMES)
    }


def _first_order_to_dict(first: FirstOrder, budget: Budget) -> dict[str, Any]:
    return {
        "covariance_m2": _floats(first.covariance_m2),
        "std_m": _floats(standard_deviations(first.covariance_m2)),
        "orientation_covariance_rad2": _floats(first.orientation_covariance_rad2),
        "jacobian": _floats(first.jacobian),
        "budget": budget_to_dict(budget),
    }


def dh_to_dict(dh: DHTable) -> dict[str, Any]:
    """Return a DH table as JSON (SI), so a controller's calibration is on record."""
    return {
        "name": dh.name,
        "theta_rad": _floats(dh.theta),
        "a_m": _floats(dh.a),
        "d_m": _floats(dh.d),
        "alpha_rad": _floats(dh.alpha),
    }


def _statistics(result: UncertaintyResult) -> dict[str, Any]:
    ell = result.ellipsoid_95
    return {
        "nominal_position_m": _floats(result.nominal_position_m),
        "mean_m": _floats(result.mean_m),
        "std_m": _floats(result.std_m),
        "covariance_m2": _floats(result.covariance_m2),
        "skewness": list(result.skewness),
        "excess_kurtosis": list(result.excess_kurtosis),
        "moment_notes": list(result.moment_notes),
        "coverage_interval_95_m": _floats(result.coverage_interval_95_m),
        "shortest_interval_95_m": _optional_floats(result.shortest_interval_95_m),
        "ellipsoid_95": {
            "k": ell.k,
            "coverage": ell.coverage,
            "center_m": _floats(ell.center_m),
            "semi_axes_m": _floats(ell.semi_axes_m),
            "axes": _floats(np.asarray(ell.axes).T),
        },
        "orientation_std_deg": _optional_floats(result.orientation_std_deg),
    }


def _validation(result: UncertaintyResult) -> dict[str, Any] | None:
    v = result.validation
    if v is None:
        return None
    return {
        "method": v.method,
        "passed": v.passed,
        "axis_passed": list(v.axis_passed),
        "delta_m": _floats(v.delta_m),
        "d_low_m": _floats(v.d_low_m),
        "d_high_m": _floats(v.d_high_m),
        "mc_samples": v.mc_samples,
        "fraction_inside_ellipsoid": v.fraction_inside_ellipsoid,
    }


def result_to_dict(
    result: UncertaintyResult, request: AnalysisRequest | None = None
) -> dict[str, Any]:
    """Return the JSON-ready document of a result (see the module docstring).

    With ``request``, the DH table used and the reproducing command line are included
    (a controller's calibration is not named by ``--robot`` alone).
    """
    inputs = result.inputs
    out: dict[str, Any] = {
        "method": result.method,
        "robot": result.robot,
        "frame": FRAME,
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
                for row in input_rows(inputs, request.settings.budget if request else None)
            ],
        },
        **_statistics(result),
        "budget": None if result.budget is None else shares_by_axis(result.budget),
        "uncertainty_budget": None if result.budget is None else budget_to_dict(result.budget),
        "first_order": None,
        "samples": result.samples,
        "seed": result.seed,
        "validation": _validation(result),
        "warnings": list(result.warnings),
        "elapsed_s": result.elapsed_s,
    }
    if result.first_order is not None:
        out["first_order"] = _first_order_to_dict(result.first_order, first_order_budget(result))
    if request is not None:
        out["dh"] = dh_to_dict(request.robot.dh)
        out["command"] = request.to_command()
    return out


def stats_rows(result: UncertaintyResult) -> list[dict[str, Any]]:
    """Return one row per axis with SI values: the statistics table in machine form.

    Keys: axis, nominal_m, mean_m, std_m, skewness, excess_kurtosis (None where
    undefined), moment_note, ci95_low_m, ci95_high_m, method, samples.
    """
    rows = []
    for k, axis in enumerate(AXIS_NAMES):
        low, high = (float(v) for v in result.coverage_interval_95_m[k])
        rows.append(
            {
                "axis": axis,
                "nominal_m": float(result.nominal_position_m[k]),
                "mean_m": float(result.mean_m[k]),
                "std_m": float(result.std_m[k]),
                "skewness": result.skewness[k],
                "excess_kurtosis": result.excess_kurtosis[k],
                "moment_note": result.moment_notes[k],
                "ci95_low_m": low,
                "ci95_high_m": high,
                "method": result.method,
                "samples": result.samples,
            }
        )
    return rows


def stats_csv(result: UncertaintyResult) -> str:
    """Return the statistics table as CSV text (header first; SI units in the column names)."""
    rows = stats_rows(result)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return buffer.getvalue()
