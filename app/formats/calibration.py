"""Calibration results as files: the budget a fit writes, its JSON, the simulator's truth.

- ``fit_budget`` / ``write_fit_budget``: the identified deviations, their standard
  uncertainties and correlation matrix as a budget file (``app.formats.budget``).
- ``fit_document``: the JSON of ``augur calibrate fit --json`` (SI throughout).
- Truth files (``augur-true-geometry/1``, JSON): the deviations a simulated machine really
  has and where its tracker stands, so a fit can be checked against them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from app.formats.budget import UncertaintyBudget, budget_from_estimate, budget_to_toml
from app.formats.tracker import FileFormatError, _open_new
from kinematics.calibration import TRACKER_NAMES, CalibrationFit, Coverage
from kinematics.parameters import MODEL_NAMES, SI_UNITS
from kinematics.registration import RigidTransform

TRUTH_FORMAT = "augur-true-geometry/1"


def fit_budget(fit: CalibrationFit, source: str) -> UncertaintyBudget:
    """Return the identified deviations as a budget: values, sigmas, correlations (normal)."""
    k = len(fit.names)
    return budget_from_estimate(fit.names, fit.values, fit.covariance[:k, :k], source=source)


def write_fit_budget(
    fit: CalibrationFit, path: str | Path, source: str, *, force: bool = False
) -> None:
    """Write the budget of a fit (a ``[correlation_matrix]``), with a header saying how."""
    ident = fit.identifiability
    header = "\n".join(
        [
            f"augur calibrate fit {source}: {fit.data.count} poses, {len(fit.names)} parameters "
            "identified with the tracker-to-base transform",
            f"RMS residual {fit.rms_before_m * 1e6:.1f} um before, "
            f"{fit.rms_after_m * 1e6:.1f} um after; variance factor "
            f"{fit.variance_factor:.3f} (covariance scale: {fit.sigma_source})",
            f"condition number {ident.condition_number:.4g}; fixed at nominal: "
            + (", ".join(f.name for f in ident.fixed) or "none"),
            "value_*: deviations from the nominal DH table; sigma_*: their standard "
            "uncertainties; correlation_matrix: from the fit",
        ]
    )
    text = budget_to_toml(fit_budget(fit, f"calibrate fit {source}"), matrix=True, header=header)
    with _open_new(Path(path), force) as f:
        f.write(text)


def _pose_rows(fit: CalibrationFit) -> list[dict[str, Any]]:
    before = np.linalg.norm(fit.residuals_before_m, axis=1)
    after = np.linalg.norm(fit.residuals_after_m, axis=1)
    worst = np.abs(fit.normalised_residuals).max(axis=1)
    return [
        {
            "id": fit.data.ids[i],
            "residual_before_m": float(before[i]),
            "residual_after_m": float(after[i]),
            "residual_after_vector_m": fit.residuals_after_m[i].tolist(),
            "normalised_residual": float(worst[i]),
            "u_m": float(fit.data.u_m[i]),
        }
        for i in range(fit.data.count)
    ]


def fit_document(fit: CalibrationFit, **extra: Any) -> dict[str, Any]:
    """Return the JSON of ``augur calibrate fit --json`` (SI: m, rad)."""
    ident = fit.identifiability
    k = len(fit.names)
    std_all = np.sqrt(np.diag(fit.covariance))
    doc: dict[str, Any] = {
        "parameters": {n: float(v) for n, v in zip(fit.names, fit.values, strict=True)},
        "std": {n: float(s) for n, s in zip(fit.names, fit.std, strict=True)},
        "units": {n: SI_UNITS[n] for n in fit.names},
        "correlation": {"names": list(fit.names), "matrix": fit.correlation.tolist()},
        "fixed": [{"name": f.name, "reason": f.reason} for f in ident.fixed],
        "condition_number": ident.condition_number,
        "observability_index": ident.observability_index,
        "singular_values": ident.singular_values.tolist(),
        "singular_values_before_fixing": ident.singular_values_all.tolist(),
        "rms_before_m": fit.rms_before_m,
        "rms_after_m": fit.rms_after_m,
        "tracker_u_rms_m": float(np.sqrt(np.mean(fit.data.u_m**2))),
        "variance_factor": fit.variance_factor,
        "sigma_source": fit.sigma_source,
        "sigma_scale": fit.sigma_scale,
        "dof": fit.dof,
        "poses": fit.data.count,
        "outliers": [
            {"index": i, "id": fit.data.ids[i], "normalised_residual": float(w)}
            for i, w in zip(
                fit.outliers,
                np.abs(fit.normalised_residuals[list(fit.outliers)]).max(axis=1),
                strict=True,
            )
        ],
        "tracker2base": {
            "rotation": fit.tracker2base.rotation.tolist(),
            "translation_m": fit.tracker2base.translation_m.tolist(),
            "std": {n: float(s) for n, s in zip(TRACKER_NAMES, std_all[k:], strict=True)},
        },
        "residuals": _pose_rows(fit),
        "iterations": fit.iterations,
    }
    doc.update(extra)
    return doc


def coverage_document(coverage: Coverage) -> dict[str, Any]:
    """Return the JSON of one model's coverage on held-out poses."""
    low, high = coverage.fraction_interval_95
    return {
        "poses": int(coverage.inside_95.size),
        "inside_95": int(coverage.inside_95.sum()),
        "fraction_inside_95": coverage.fraction_inside_95,
        "fraction_interval_95": [low, high],
        "consistent": bool(low <= 0.95 <= high),
        "rms_error_m": float(np.sqrt(np.mean(np.sum(coverage.errors_m**2, axis=1)))),
        "mahalanobis_sq": coverage.mahalanobis_sq.tolist(),
    }


# --- truth files --------------------------------------------------------------------------


def write_truth(
    path: str | Path,
    deviations: dict[str, float],
    tracker2base: RigidTransform,
    *,
    force: bool = False,
    **extra: Any,
) -> None:
    """Write a simulated machine's true deviations (SI) and tracker pose as JSON."""
    doc: dict[str, Any] = {
        "format": TRUTH_FORMAT,
        "units": "SI (m, rad, 1)",
        "deviations": {n: float(v) for n, v in deviations.items()},
        "tracker2base": {
            "rotation": tracker2base.rotation.tolist(),
            "translation_m": tracker2base.translation_m.tolist(),
        },
    }
    doc.update(extra)
    with _open_new(Path(path), force) as f:
        json.dump(doc, f, indent=2)
        f.write("\n")


def read_truth(path: str | Path) -> tuple[dict[str, float], RigidTransform]:
    """Read a truth file; return (deviations name -> SI, tracker2base).

    Raises:
        FileFormatError: naming the file and what is wrong.
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileFormatError(f"{p}: no such file") from None
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{p} line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{p}: cannot read: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != TRUTH_FORMAT:
        raise FileFormatError(f"{p}: not a {TRUTH_FORMAT} file")
    deviations = doc.get("deviations", {})
    bad = [n for n in deviations if n not in MODEL_NAMES]
    if bad:
        raise FileFormatError(f"{p}: {', '.join(bad)} are not model parameters")
    try:
        values = {str(n): float(v) for n, v in deviations.items()}
        t = doc["tracker2base"]
        transform = RigidTransform(np.array(t["rotation"]), np.array(t["translation_m"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{p}: bad deviations or tracker2base ({exc})") from None
    return values, transform
