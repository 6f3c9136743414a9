"""Predict the end point's PDF after the fine-positioning loop, and check it on simulated runs.

What ``augur finepos --predict``, ``augur plan --closed-loop`` and the dashboard's Plan tab
show side by side: the open-loop PDF (the arm and stage alone, first order with the
input model of ``augur analyze``) and the closed-loop one (``kinematics.closed_loop``),
first order and from simulated loop runs with the arm errors the model does not know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.tracker import DEFAULT_TRACKER2BASE
from kinematics import statistics
from kinematics.chain import build_chain, end_jacobian, end_pose
from kinematics.closed_loop import (
    CoverageCheck,
    LoopNoise,
    LoopSimulation,
    acceptance_radius_m,
    closed_loop_covariance,
    coverage,
    mapping_moments,
    simulate,
)
from kinematics.fine_positioning import stage_axes_base
from kinematics.inputs import InputModel
from kinematics.model import N_INPUTS, N_JOINTS, AugmentedRobot
from kinematics.registration import RigidTransform
from kinematics.results import Ellipsoid
from kinematics.tracker_compare import tracker_standard_uncertainty_m

DEFAULT_RUNS = 2000
DEFAULT_STAGE_REPEATABILITY_M = 3e-6  # X-LSM050A repeatability (paper 2.2)


@dataclass(frozen=True)
class ClosedLoopPrediction:
    """Open- and closed-loop PDFs of one configuration (Gaussian, first order).

    Attributes:
        x: Shape (9,), the configuration (joints rad, stage m).
        open_cov_m2: Shape (3, 3), the arm and stage alone (``J cov_x J^T``).
        closed_cov_m2: Shape (3, 3), after the loop (``closed_loop_covariance``).
        noise: The loop noise it assumes.
        simulation: Simulated runs, or None.
        check: Coverage of the closed-loop ellipsoid by the simulated outcomes, or None.
    """

    x: NDArray[np.float64]
    open_cov_m2: NDArray[np.float64]
    closed_cov_m2: NDArray[np.float64]
    noise: LoopNoise
    simulation: LoopSimulation | None = None
    check: CoverageCheck | None = None

    def ellipsoids(self) -> tuple[Ellipsoid, Ellipsoid]:
        """Return the open- and closed-loop 95 % ellipsoids about the origin (m)."""
        zero = np.zeros(3)
        floor = statistics.numerical_floor_m(np.ones(3))
        return (
            statistics.chi2_ellipsoid(zero, self.open_cov_m2, floor)[0],
            statistics.chi2_ellipsoid(zero, self.closed_cov_m2, floor)[0],
        )


def loop_noise(
    target_m: ArrayLike,
    readings: int,
    tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
    stage_repeatability_m: float = DEFAULT_STAGE_REPEATABILITY_M,
    registration_u_m: float = 0.0,
) -> LoopNoise:
    """Return the loop noise at a target: the AT960's u at its distance from the tracker."""
    distance = float(np.linalg.norm(tracker2base.inverse().apply(np.asarray(target_m, float))))
    return LoopNoise(
        tracker_u_m=float(tracker_standard_uncertainty_m(distance)),
        readings=readings,
        stage_repeatability_m=stage_repeatability_m,
        registration_u_m=registration_u_m,
    )


def predict(
    robot: AugmentedRobot,
    inputs: InputModel,
    noise: LoopNoise,
    *,
    target_m: ArrayLike | None = None,
    tolerance_m: float | None = None,
    runs: int = 0,
    seed: int | None = None,
) -> ClosedLoopPrediction:
    """Return the open- and closed-loop PDFs at ``inputs.nominal``; optionally simulate.

    Args:
        robot: The model.
        inputs: The input model (as ``augur analyze``): its nominal is the configuration,
            its joint covariance the arm's errors, drawn afresh for each simulated run.
        noise: Tracker, readings, stage repeatability, registration.
        target_m: The target (default the configuration's end point).
        tolerance_m: The loop's tolerance: with it the stopping rule enters the
            prediction (``closed_loop_covariance``); needed to simulate.
        runs: Simulated loop runs (0: none).
        seed: Seed of the simulation.
    """
    x = inputs.nominal[:N_INPUTS]
    chain = build_chain(robot)
    jac = end_jacobian(chain, chain.data(), x)
    cov_x = inputs.cov()[:N_INPUTS, :N_INPUTS]
    open_cov = jac[:3] @ cov_x @ jac[:3].T
    cov_joints = cov_x[:N_JOINTS, :N_JOINTS]
    _, mapping = mapping_moments(jac[:, :N_JOINTS], cov_joints)
    axes = stage_axes_base(robot, x[:N_JOINTS])
    radius = None if tolerance_m is None else acceptance_radius_m(tolerance_m, noise)
    closed = closed_loop_covariance(axes, noise, mapping, radius)
    if runs == 0:
        return ClosedLoopPrediction(x.copy(), open_cov, closed, noise)
    if tolerance_m is None:
        raise ValueError("simulating the loop needs its tolerance")
    target = end_pose(chain, chain.data(), x)[1] if target_m is None else np.asarray(target_m)
    sim = simulate(
        robot,
        x[:N_JOINTS],
        target,
        noise,
        runs=runs,
        rng=np.random.default_rng(seed),
        cov_joints=cov_joints,
        tolerance_m=tolerance_m,
    )
    check = coverage(sim.final_m[sim.converged], closed) if sim.converged.any() else None
    return ClosedLoopPrediction(x.copy(), open_cov, closed, noise, sim, check)


@dataclass(frozen=True)
class PdfCurves:
    """Per-axis Gaussian PDFs to draw, each on its own grid (m, 1/m).

    Attributes:
        open_grid_m: Shape (3, K), +/-4 open-loop standard deviations.
        open_pdf: Shape (3, K), the open-loop PDF there.
        closed_grid_m: Shape (3, K), +/-4 closed-loop standard deviations.
        closed_pdf: Shape (3, K), the closed-loop PDF there.
    """

    open_grid_m: NDArray[np.float64]
    open_pdf: NDArray[np.float64]
    closed_grid_m: NDArray[np.float64]
    closed_pdf: NDArray[np.float64]


def pdf_curves(prediction: ClosedLoopPrediction, points: int = 201) -> PdfCurves:
    """Return the open- and closed-loop PDFs per axis, each over its own +/-4 sigma.

    The closed-loop PDF is about a hundred times narrower than the open-loop one for the
    UR5: on one axis it would be a spike, so each gets its grid.
    """

    def curve(cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = np.maximum(np.sqrt(np.diag(cov)), 1e-12)
        grid = np.linspace(-4.0 * s, 4.0 * s, points, axis=-1)
        return grid, np.exp(-0.5 * (grid / s[:, None]) ** 2) / (s[:, None] * math.sqrt(2 * math.pi))

    open_grid, open_pdf = curve(prediction.open_cov_m2)
    closed_grid, closed_pdf = curve(prediction.closed_cov_m2)
    return PdfCurves(open_grid, open_pdf, closed_grid, closed_pdf)


def histogram(
    final_m: NDArray[np.float64], grids: NDArray[np.float64], bins: int = 40
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (centres (3, B), densities (3, B)) of simulated outcomes on each axis' grid."""
    centres, dens = np.empty((3, bins)), np.empty((3, bins))
    for a in range(3):
        edges = np.linspace(grids[a, 0], grids[a, -1], bins + 1)
        d, _ = np.histogram(final_m[:, a], bins=edges, density=False)
        dens[a] = d / (final_m.shape[0] * np.diff(edges))
        centres[a] = 0.5 * (edges[1:] + edges[:-1])
    return centres, dens


def _floats(values: Any) -> Any:
    return np.asarray(values, dtype=np.float64).tolist()


def prediction_document(p: ClosedLoopPrediction) -> dict[str, Any]:
    """Return the JSON object of a prediction (SI units)."""
    e_open, e_closed = p.ellipsoids()
    doc: dict[str, Any] = {
        "open_loop": {
            "std_m": _floats(np.sqrt(np.diag(p.open_cov_m2))),
            "covariance_m2": _floats(p.open_cov_m2),
            "ellipsoid_95_semi_axes_m": _floats(e_open.semi_axes_m),
        },
        "closed_loop": {
            "std_m": _floats(np.sqrt(np.diag(p.closed_cov_m2))),
            "covariance_m2": _floats(p.closed_cov_m2),
            "ellipsoid_95_semi_axes_m": _floats(e_closed.semi_axes_m),
        },
        "loop_noise": {
            "tracker_u_m": p.noise.tracker_u_m,
            "readings": p.noise.readings,
            "stage_repeatability_m": p.noise.stage_repeatability_m,
            "registration_u_m": p.noise.registration_u_m,
        },
    }
    if p.simulation is not None:
        sim = p.simulation
        ok = sim.final_m[sim.converged]
        doc["simulation"] = {
            "runs": int(sim.final_m.shape[0]),
            "converged": int(sim.converged.sum()),
            "std_m": _floats(ok.std(axis=0, ddof=1)) if ok.shape[0] > 1 else None,
            "mean_m": _floats(ok.mean(axis=0)) if ok.shape[0] else None,
        }
    if p.check is not None:
        doc["coverage"] = {
            "inside": p.check.inside,
            "runs": p.check.runs,
            "fraction": p.check.fraction,
            "clopper_pearson_95": list(p.check.interval),
            "holds": p.check.passed,
        }
    return doc
