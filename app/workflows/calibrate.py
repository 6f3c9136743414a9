"""Calibrate the arm from laser-tracker pairs: what ``augur calibrate`` and the dashboard run.

- ``load_pairs``: a pairs file (``docs/tracker-format.md``) as calibration data, each pose
  checked against the limits and each reading given the tracker's uncertainty at its
  distance (``kinematics.tracker_compare``, the MPE read as ``augur tracker compare``
  does).
- ``fit`` / ``write_fit_budget``: the identification (``kinematics.calibration``) and the
  budget file it leaves (identified deviations, standard uncertainties, correlations).
- ``validate``: k-fold or held-out coverage of the nominal and the calibrated model.
- ``simulate``: pairs from a machine with a random true geometry kept in a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from app.formats.budget import Budget, write_budget
from app.formats.calibration import fit_entries, write_truth
from app.formats.tracker import Pairs, read_pairs, write_pairs
from hardware.tracker import (
    DEFAULT_TRACKER2BASE,
    draw_true_geometry,
    simulate_calibration_points,
)
from kinematics import calibration as cal
from kinematics.model import AugmentedRobot, check_inputs
from kinematics.parameters import MODEL_NAMES
from kinematics.registration import RigidTransform
from kinematics.tracker_compare import (
    AT960_MPE_CONSTANT_M,
    AT960_MPE_PER_M,
    tracker_standard_uncertainty_m,
)


@dataclass(frozen=True)
class TrackerSpec:
    """How the tracker's MPE becomes a standard uncertainty (``kinematics.tracker_compare``).

    Attributes:
        mpe_constant_m: MPE constant term (m), 15e-6 for an AT960.
        mpe_per_m: MPE distance term (m/m), 6e-6 for an AT960.
        reading: ``"rectangular"`` (u = MPE / sqrt(3)) or ``"k2"`` (u = MPE / 2).
    """

    mpe_constant_m: float = AT960_MPE_CONSTANT_M
    mpe_per_m: float = AT960_MPE_PER_M
    reading: str = "rectangular"


def calibration_data(
    robot: AugmentedRobot, pairs: Pairs, source: str, tracker: TrackerSpec
) -> cal.CalibrationData:
    """Return pairs as calibration data after checking every pose against the limits.

    Raises:
        ValueError: A pose outside the joint limits or the stage travel, naming its line.
    """
    lines = pairs.lines or tuple(range(1, len(pairs.inputs) + 1))
    for line, x in zip(lines, pairs.inputs, strict=True):
        try:
            check_inputs(robot, x)
        except ValueError as exc:
            raise ValueError(f"{source} line {line}: {exc}") from None
    distance = np.linalg.norm(pairs.points_tracker_m, axis=1)
    u = tracker_standard_uncertainty_m(
        distance, tracker.mpe_constant_m, tracker.mpe_per_m, tracker.reading
    )
    ids = pairs.ids or tuple(f"line {line}" for line in lines)
    return cal.CalibrationData(pairs.inputs, pairs.points_tracker_m, u, ids)


def load_pairs(
    robot: AugmentedRobot,
    path: str | Path,
    tracker: TrackerSpec | None = None,
    text: str | None = None,
) -> cal.CalibrationData:
    """Read a pairs file (or its ``text``) as calibration data; see ``calibration_data``."""
    pairs = read_pairs(path, text)
    return calibration_data(robot, pairs, str(path), tracker or TrackerSpec())


def write_fit_budget(
    fit: cal.CalibrationFit, path: str | Path, source: str, *, force: bool = False
) -> None:
    """Write the identified deviations, their uncertainties and correlations as a budget."""
    header = [
        f"augur calibrate fit {source}: {fit.data.count} poses, {len(fit.names)} parameters "
        f"identified with the tracker transform",
        f"RMS residual {fit.rms_before_m * 1e6:.1f} um before, {fit.rms_after_m * 1e6:.1f} um "
        f"after; variance factor {fit.variance_factor:.3f} ({fit.sigma_source})",
        f"condition number {fit.identifiability.condition_number:.4g}; fixed at nominal: "
        + (", ".join(f.name for f in fit.identifiability.fixed) or "none"),
        "values are deviations from the nominal DH table (value_*), sigma_* their standard "
        "uncertainties; correlation_matrix from the fit",
    ]
    write_budget(
        path,
        fit_entries(fit, f"calibrate fit {source}"),
        fit.correlation,
        header,
        force=force,
    )


@dataclass(frozen=True)
class Validation:
    """Nominal and calibrated coverage on the same poses, and how they were formed.

    Attributes:
        mode: ``"k-fold"`` or ``"held-out"``.
        nominal: The nominal model's coverage.
        calibrated: The calibrated model's coverage.
        names: The calibrated parameters.
        folds: Number of folds (k-fold), else 0.
    """

    mode: str
    nominal: cal.Coverage
    calibrated: cal.Coverage
    names: tuple[str, ...]
    folds: int


def budget_model(
    budget: Budget,
) -> tuple[tuple[str, ...], NDArray[np.float64], NDArray[np.float64]]:
    """Return (names, values, covariance) of a budget's geometric model entries (SI).

    Raises:
        ValueError: A budget with no model parameter (only readings such as q1 or sx).
    """
    keep = [i for i, n in enumerate(budget.names) if n in MODEL_NAMES]
    if not keep:
        raise ValueError(
            "the budget has no model parameter (theta, d, a, alpha, beta, mount, square, "
            "scale) to validate"
        )
    names = tuple(budget.names[i] for i in keep)
    values = np.array([budget.entries[i].value for i in keep])
    return names, values, budget.covariance()[np.ix_(keep, keep)]


def validate(
    robot: AugmentedRobot,
    data: cal.CalibrationData,
    budget: Budget,
    *,
    folds: int = 5,
    held_out: bool = False,
    seed: int = 0,
    max_condition: float = cal.DEFAULT_MAX_CONDITION,
) -> Validation:
    """Return nominal and calibrated coverage of measured points.

    ``held_out``: ``data`` was not used in the fit; the budget's values and covariance
    predict it (tracker registered leave-one-out). Otherwise k-fold: the budget names the
    parameters, and each fold is predicted by a fit to the other folds.
    """
    names, values, cov = budget_model(budget)
    if held_out:
        calibrated = cal.held_out_coverage(robot, data, names, values, cov)
        nominal = cal.held_out_coverage(robot, data, (), np.zeros(0), np.zeros((0, 0)))
        return Validation("held-out", nominal, calibrated, names, 0)
    cv = cal.cross_validate(
        robot, data, names, folds, np.random.default_rng(seed), max_condition=max_condition
    )
    return Validation("k-fold", cv.nominal, cv.calibrated, names, folds)


def random_poses(
    robot: AugmentedRobot, count: int, rng: np.random.Generator, spread_rad: float = math.pi
) -> NDArray[np.float64]:
    """Return poses (count, 9): joints uniform in +/-``spread_rad`` (within the limits),
    stages uniform over their travel. No collision check: for simulated data only."""
    limits = robot.limits.copy()
    limits[:6, 0] = np.maximum(limits[:6, 0], -spread_rad)
    limits[:6, 1] = np.minimum(limits[:6, 1], spread_rad)
    return rng.uniform(limits[:, 0], limits[:, 1], (count, 9))


def simulate(
    robot: AugmentedRobot,
    poses: NDArray[np.float64],
    names: tuple[str, ...],
    out: str | Path,
    truth_out: str | Path,
    rng: np.random.Generator,
    *,
    tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
    noise_scale: float = 1.0,
    length_sigma_m: float = 1e-3,
    angle_sigma_rad: float = math.radians(0.05),
    force: bool = False,
) -> dict[str, float]:
    """Write pairs of a machine with a random true geometry and the truth file; return it."""
    truth = draw_true_geometry(
        names, rng, length_sigma_m=length_sigma_m, angle_sigma_rad=angle_sigma_rad
    )
    readings = simulate_calibration_points(
        robot, truth, poses, rng, tracker2base, noise_scale=noise_scale
    )
    ids = [f"C{i + 1}" for i in range(len(poses))]
    write_truth(truth_out, truth, tracker2base, force=force, noise_scale=noise_scale)
    write_pairs(out, readings.points_tracker_m, poses, ids=ids, force=force)
    return truth
