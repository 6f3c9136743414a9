"""Plan a measurement or a print: the least-uncertain configurations that reach a point.

What ``augur plan`` and the dashboard's Plan tab both run. The uncertainty of each
configuration comes from the same ``AnalysisSettings`` -> ``InputModel`` as ``augur
analyze`` (sigmas, distributions), so a plan's candidate and the ``augur analyze`` line
printed for it agree. The maths is ``kinematics.planning``; this module picks the stage
orientation, loads the collision model, re-checks the best candidates by Monte Carlo and
ranks them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.formats.request import AnalysisSettings
from app.formats.robot_geometry import load_collision_model, load_stage_geometry
from app.workflows.closed_loop import (
    ClosedLoopPrediction,
    loop_noise,
    predict,
    prediction_document,
)
from app.workflows.options import MESH_ROBOTS as MESH_ROBOTS
from app.workflows.options import ORIENTATIONS as ORIENTATIONS
from kinematics import statistics
from kinematics.chain import Chain, build_chain, end_pose
from kinematics.collision import CollisionChecker
from kinematics.inputs import InputModel
from kinematics.model import N_INPUTS, AugmentedRobot
from kinematics.planning import (
    RECHECK_NDIG,
    SINGULAR_DEG,
    SINGULARITY_NAMES,
    Candidate,
    Objective,
    PlanSpec,
    Recheck,
    SearchOutcome,
    budget_terms,
    first_order_covariances,
    objective_values,
    recheck,
    search,
    singularity_distances_deg,
    vertical_rotation,
    yaw_of,
)
from kinematics.results import Ellipsoid

DEFAULT_MC_SAMPLES = 100_000
DEFAULT_RECHECK = 5
# A start configuration whose end point is farther than this from the target does not
# reach it: its figures are shown, but it is no seed of the search.
_SAME_POINT_M = 1e-6


@dataclass(frozen=True)
class PlanRequest:
    """One planning request in user units.

    Attributes:
        settings: Robot, sigmas and distributions (as ``augur analyze``); its joints and
            stage are the start configuration when ``start_given``.
        target_mm: Three coordinates of the end-point target (DH base frame), or None for
            the start configuration's end point.
        orientation: One of ``ORIENTATIONS``.
        objective: What to minimise.
        floor_mm: Height of the floor plane in the base frame.
        start_given: The settings' joints and stage are a configuration to compare with.
        mc_samples: Monte Carlo trials of each re-check.
        recheck: How many of the best candidates are re-checked by Monte Carlo.
        grid: Grid points per stage axis of the coarse search.
        seed: Seed of the Monte Carlo re-checks (None: fresh entropy, reported).
        assets_dir: Folder of the stage outline, None for the repository's ``assets/``.
    """

    settings: AnalysisSettings
    target_mm: tuple[float, float, float] | None
    orientation: str
    objective: Objective
    floor_mm: float = 0.0
    start_given: bool = False
    mc_samples: int = DEFAULT_MC_SAMPLES
    recheck: int = DEFAULT_RECHECK
    grid: int = 5
    seed: int | None = None
    assets_dir: Path | None = None
    closed_loop: bool = False
    readings: int = 10
    tolerance_um: float = 25.0

    def check(self) -> None:
        """Raise ValueError naming the first bad value."""
        self.settings.check()
        if self.orientation not in ORIENTATIONS:
            raise ValueError(
                f"orientation {self.orientation!r} is unknown; valid: {', '.join(ORIENTATIONS)}"
            )
        if self.orientation == "current" and not self.start_given:
            raise ValueError("orientation current needs the start configuration: --joints-deg")
        self._check_target()
        self._check_search()

    def _check_target(self) -> None:
        if self.target_mm is None and not self.start_given:
            raise ValueError("give the target (--target-mm X,Y,Z) or a start configuration")
        if self.target_mm is not None and (
            len(self.target_mm) != 3 or not np.all(np.isfinite(self.target_mm))
        ):
            raise ValueError(f"target {self.target_mm} must be three finite numbers in mm")
        if not np.isfinite(self.floor_mm):
            raise ValueError(f"floor height {self.floor_mm} mm must be a finite number")

    def _check_search(self) -> None:
        if self.recheck < 0:
            raise ValueError(f"recheck is {self.recheck}; it must be >= 0")
        if self.recheck and self.mc_samples < 2000:
            raise ValueError(
                f"mc samples is {self.mc_samples}; a 95 % Monte Carlo re-check needs at "
                "least 2000 trials (JCGM 101 7.2.2)"
            )
        if not 2 <= self.grid <= 21:
            raise ValueError(f"grid is {self.grid}; use 2 to 21 points per stage axis")
        if not 1 <= self.readings <= 1000:
            raise ValueError(f"readings is {self.readings}; use 1 to 1000")
        if not (np.isfinite(self.tolerance_um) and 0.01 <= self.tolerance_um <= 10_000):
            raise ValueError(f"tolerance {self.tolerance_um} um must be in [0.01, 10000] um")


@dataclass(frozen=True)
class Planned:
    """A configuration of the plan, with what the user is shown.

    Attributes:
        label: The branch label ("shoulder left, elbow up, wrist not flipped"), or
            "start" / "worst feasible".
        branch: Short branch tag (``L-U-N``) or "".
        x: Shape (9,), joints (rad) and stage (m).
        objective: The value it is ranked by (first order, or Monte Carlo where first
            order is not validated).
        first_order_objective: The first-order value.
        mc_objective: The Monte Carlo value, None when not re-checked.
        validated: First order validated by Monte Carlo; None when not re-checked.
        std_m: Shape (3,), standard uncertainties along base x, y, z (m), of the figure
            used for ranking.
        ellipsoid: The 95 % ellipsoid of that figure.
        feasible: Inside the limits and travel and clear of collision and floor.
        notes: Why it is flagged (collision, singularity, first order not validated).
        analyze_command: The ``augur analyze`` line that reproduces its figures.
        closed_loop: The open- and closed-loop PDFs here, when asked for.
    """

    label: str
    branch: str
    x: NDArray[np.float64]
    objective: float
    first_order_objective: float
    mc_objective: float | None
    validated: bool | None
    std_m: NDArray[np.float64]
    ellipsoid: Ellipsoid
    feasible: bool
    notes: tuple[str, ...]
    analyze_command: str
    closed_loop: ClosedLoopPrediction | None = None

    @property
    def joints_deg(self) -> NDArray[np.float64]:
        """Return the joints in degrees."""
        return np.degrees(self.x[:6])

    @property
    def stage_mm(self) -> NDArray[np.float64]:
        """Return the stage displacements in mm."""
        return self.x[6:] * 1e3


@dataclass(frozen=True)
class PlanResult:
    """The plan.

    Attributes:
        request: What was asked.
        target_m: Shape (3,), the target (DH base frame), m.
        candidates: Best first: feasible ones by their ranking figure, then the others.
        start: The start configuration evaluated the same way, or None.
        worst: The worst feasible configuration met in the search, or None.
        notes: What the user should know about the whole plan.
        evaluated: Configurations evaluated in first order.
        elapsed_s: Wall time.
        seed: The seed of the Monte Carlo re-checks.
    """

    request: PlanRequest
    target_m: NDArray[np.float64]
    candidates: tuple[Planned, ...]
    start: Planned | None
    worst: Planned | None
    notes: tuple[str, ...]
    evaluated: int
    elapsed_s: float
    seed: int | None = None
    mc_samples: int = field(default=DEFAULT_MC_SAMPLES)

    def improvement_over(self, other: Planned | None) -> float | None:
        """Return other's objective over the best candidate's (> 1 is better), or None."""
        if other is None or not self.candidates or self.candidates[0].objective <= 0:
            return None
        return other.objective / self.candidates[0].objective


Progress = Callable[[str], None]


def _stage_rotation(request: PlanRequest, rot_start: NDArray[np.float64]) -> NDArray[np.float64]:
    if request.orientation == "current":
        return rot_start
    yaw = yaw_of(rot_start) if request.start_given else 0.0
    return vertical_rotation(yaw if request.orientation == "vertical" else 0.0)


def _covariance(inputs: InputModel) -> NDArray[np.float64]:
    """Return the covariance of the nine pose inputs (the first nine of any input model).

    Used alone when no further budget input is uncertain; otherwise the search scores
    every input through ``planning.budget_terms``.
    """
    return inputs.cov()[:N_INPUTS, :N_INPUTS]


def _command(settings: AnalysisSettings, x: NDArray[np.float64], rc: Recheck | None) -> str:
    joints = tuple(float(v) for v in np.round(np.degrees(x[:6]), 9))
    stage = tuple(float(v) for v in np.round(x[6:] * 1e3, 9))
    if rc is None:
        return settings.replace(
            joints_deg=joints, stage_mm=stage, method="linear", validate=False, adaptive=False
        ).to_command()
    return (
        settings.replace(
            joints_deg=joints,
            stage_mm=stage,
            method="mc",
            validate=True,
            adaptive=False,
            samples=rc.result.samples or 0,
            seed=rc.result.seed,
        ).to_command()
        + f" --ndig {RECHECK_NDIG}"
    )


def _singular_notes(robot: AugmentedRobot, x: NDArray[np.float64]) -> list[str]:
    dist = singularity_distances_deg(robot, x[:6])
    return [
        f"{name} singularity {d:.2f} deg away (within {SINGULAR_DEG:g} deg)"
        for name, d in zip(SINGULARITY_NAMES, dist, strict=True)
        if d < SINGULAR_DEG
    ]


def _planned(
    label: str,
    branch: str,
    x: NDArray[np.float64],
    cov: NDArray[np.float64],
    objective: Objective,
    settings: AnalysisSettings,
    robot: AugmentedRobot,
    collisions: tuple[str, ...],
    rc: Recheck | None,
    target_m: NDArray[np.float64],
) -> Planned:
    first = float(objective_values(objective, cov))
    notes = [f"collides: {', '.join(collisions)}"] if collisions else []
    notes += _singular_notes(robot, x)
    if rc is not None and not rc.validated:
        notes.append(
            "first order is not validated by Monte Carlo (JCGM 101 section 8): ranked by "
            "its Monte Carlo figure"
        )
    use_mc = rc is not None and not rc.validated
    if use_mc:
        assert rc is not None
        std = rc.result.std_m.copy()
        ell = rc.result.ellipsoid_95
        value = rc.objective
    else:
        std = statistics.standard_deviations(cov)
        ell, _ = statistics.chi2_ellipsoid(target_m, cov, statistics.numerical_floor_m(target_m))
        value = first
    return Planned(
        label=label,
        branch=branch,
        x=x.copy(),
        objective=value,
        first_order_objective=first,
        mc_objective=None if rc is None else rc.objective,
        validated=None if rc is None else rc.validated,
        std_m=std,
        ellipsoid=ell,
        feasible=not collisions,
        notes=tuple(notes),
        analyze_command=_command(settings, x, rc),
    )


def _checker(request: PlanRequest, robot: AugmentedRobot) -> CollisionChecker | None:
    if request.settings.robot not in MESH_ROBOTS:
        return None
    geometry = load_stage_geometry(request.assets_dir)
    return CollisionChecker(load_collision_model(robot, geometry, request.floor_mm * 1e-3))


def run_plan(
    request: PlanRequest,
    robot: AugmentedRobot | None = None,
    progress: Progress | None = None,
) -> PlanResult:
    """Search, re-check and rank; return the plan.

    Args:
        request: The checked request (``PlanRequest.check`` is called again here).
        robot: The robot model (a controller's calibrated table); default the settings'.
        progress: Called with a short status line at each stage.

    Raises:
        ValueError: for bad values, or a target no branch reaches (one line saying so).
    """
    started = time.perf_counter()
    request.check()
    say = progress or (lambda _msg: None)
    settings = request.settings
    robot = robot if robot is not None else settings.to_robot()
    start_inputs = settings.to_inputs(robot)
    cov_x = _covariance(start_inputs)
    chain = build_chain(robot)
    rot_start, p_start = end_pose(chain, chain.data(), start_inputs.nominal[:N_INPUTS])
    target = p_start if request.target_mm is None else np.asarray(request.target_mm) * 1e-3
    rot = _stage_rotation(request, rot_start)
    spec = PlanSpec(
        robot=robot,
        target_m=target,
        base2stage_rot=rot,
        free_yaw=request.orientation == "free-z",
        cov_x=cov_x,
        objective=request.objective,
        start_q=start_inputs.nominal[:6].copy(),
        grid=request.grid,
        budget=budget_terms(start_inputs),
    )
    checker = _checker(request, robot)
    notes: list[str] = []
    if checker is None:
        notes.append(
            f"self-collision and floor not checked: no collision meshes for the "
            f"{settings.robot} (only joint limits and stage travel)"
        )
    seeds = None
    start_x = start_inputs.nominal[:N_INPUTS]
    reaches = float(np.linalg.norm(p_start - target)) < _SAME_POINT_M
    if request.start_given and reaches and request.orientation != "free-z":
        seeds = start_x[6:][None]
    say("searching every branch over the stage travel")
    outcome = search(spec, checker, seeds)
    if not outcome.candidates:
        where = ", ".join(f"{v * 1e3:.1f}" for v in target)
        raise ValueError(
            f"target ({where}) mm is unreachable with orientation {request.orientation}: "
            f"{outcome.unreachable_reason}"
        )
    candidates, seed = _rank(request, robot, start_inputs, outcome, settings, target, chain, say)
    if request.closed_loop:
        say("closed-loop PDFs")
        candidates = tuple(
            _with_closed_loop(request, robot, start_inputs, c, target) for c in candidates
        )
    start = None
    if request.start_given:
        start = _start_planned(request, robot, start_inputs, checker, settings, chain, seed)
        if not reaches:
            notes.append(
                "the start configuration's end point is "
                f"{np.linalg.norm(p_start - target) * 1e3:.3f} mm from the target: "
                "its figures are for its own end point"
            )
    worst = None
    if outcome.worst is not None:
        w = outcome.worst
        worst = _planned(
            "worst feasible",
            w.branch.short,
            w.x,
            w.cov_m2,
            request.objective,
            settings,
            robot,
            (),
            None,
            target,
        )
    return PlanResult(
        request=request,
        target_m=target,
        candidates=candidates,
        start=start,
        worst=worst,
        notes=tuple(notes),
        evaluated=outcome.evaluated,
        elapsed_s=time.perf_counter() - started,
        seed=seed,
        mc_samples=request.mc_samples,
    )


def _rank(
    request: PlanRequest,
    robot: AugmentedRobot,
    inputs: InputModel,
    outcome: SearchOutcome,
    settings: AnalysisSettings,
    target: NDArray[np.float64],
    chain: Chain,
    say: Progress,
) -> tuple[tuple[Planned, ...], int | None]:
    """Re-check the best feasible candidates by Monte Carlo, rank them all; return the seed.

    The search returns feasible candidates first, by first-order objective: the first
    ``request.recheck`` of them are re-checked, all with one seed (the first re-check's,
    drawn if the request gave none), so each printed ``augur analyze`` line reproduces.
    """
    planned: list[Planned] = []
    seed = request.seed
    feasible: list[Candidate] = [c for c in outcome.candidates if c.feasible]
    to_check = feasible[: request.recheck]
    for cand in outcome.candidates:
        rc = None
        if any(cand is c for c in to_check):
            say(f"Monte Carlo re-check {len(planned) + 1} of {len(to_check)}")
            rc = recheck(robot, inputs, cand.x, request.objective, request.mc_samples, seed, chain)
            seed = rc.result.seed if seed is None else seed
        planned.append(
            _planned(
                cand.branch.label,
                cand.branch.short,
                cand.x,
                cand.cov_m2,
                request.objective,
                settings,
                robot,
                cand.collisions,
                rc,
                target,
            )
        )
    planned.sort(key=lambda p: (not p.feasible, p.objective))
    return tuple(planned), seed


def _start_planned(
    request: PlanRequest,
    robot: AugmentedRobot,
    inputs: InputModel,
    checker: CollisionChecker | None,
    settings: AnalysisSettings,
    chain: Chain,
    seed: int | None,
) -> Planned:
    """Evaluate the start configuration as a candidate (first order, re-checked with ``seed``)."""
    x = inputs.nominal[:N_INPUTS]
    cov = first_order_covariances(robot, x[None], _covariance(inputs), budget_terms(inputs))[0]
    hits = checker.pairs(x) if checker is not None else ()
    rc = None
    if request.recheck:
        rc = recheck(robot, inputs, x, request.objective, request.mc_samples, seed, chain)
    p0 = end_pose(chain, chain.data(), x)[1]
    return _planned("start", "", x, cov, request.objective, settings, robot, hits, rc, p0)


def _with_closed_loop(
    request: PlanRequest,
    robot: AugmentedRobot,
    inputs: InputModel,
    planned: Planned,
    target: NDArray[np.float64],
) -> Planned:
    """Return ``planned`` with its open- and closed-loop PDFs (first order)."""
    nominal = inputs.nominal.copy()
    nominal[:N_INPUTS] = planned.x
    at_x = dataclasses.replace(inputs, nominal=nominal)
    noise = loop_noise(target, request.readings)
    pred = predict(robot, at_x, noise, tolerance_m=request.tolerance_um * 1e-6)
    notes = list(planned.notes)
    # The loop corrects the arm's error with the stage: it needs that much travel left.
    reach = float(pred.ellipsoids()[0].semi_axes_m.max())
    travel = robot.stage.travel_m
    margin = float(np.min(np.minimum(planned.x[6:] - travel[:, 0], travel[:, 1] - planned.x[6:])))
    if margin < reach:
        notes.append(
            f"the stage is {margin * 1e3:.2f} mm from the end of its travel, less than the "
            f"open-loop 95 % error ({reach * 1e3:.2f} mm) the loop may have to correct"
        )
    return dataclasses.replace(planned, closed_loop=pred, notes=tuple(notes))


def _floats(values: Any) -> Any:
    return np.asarray(values, dtype=np.float64).tolist()


def planned_to_dict(p: Planned) -> dict[str, Any]:
    """Return the JSON object of one configuration (SI units, degrees and mm named)."""
    return {
        "label": p.label,
        "branch": p.branch,
        "joints_deg": _floats(p.joints_deg),
        "stage_mm": _floats(p.stage_mm),
        "objective": p.objective,
        "first_order_objective": p.first_order_objective,
        "mc_objective": p.mc_objective,
        "first_order_validated": p.validated,
        "std_m": _floats(p.std_m),
        "ellipsoid_95": {
            "semi_axes_m": _floats(p.ellipsoid.semi_axes_m),
            "axes": _floats(p.ellipsoid.axes),
            "k": p.ellipsoid.k,
        },
        "feasible": p.feasible,
        "notes": list(p.notes),
        "analyze": p.analyze_command,
        "closed_loop": None if p.closed_loop is None else prediction_document(p.closed_loop),
    }


def plan_document(result: PlanResult) -> dict[str, Any]:
    """Return the ``augur plan --json`` object."""
    req = result.request
    doc: dict[str, Any] = {
        "robot": req.settings.robot,
        "frame": "DH base frame of the paper's Table 1",
        "target_m": _floats(result.target_m),
        "orientation": req.orientation,
        "objective": {
            "kind": req.objective.kind,
            "label": req.objective.label,
            "unit": req.objective.unit,
        },
        "floor_m": req.floor_mm * 1e-3,
        "candidates": [planned_to_dict(c) for c in result.candidates],
        "worst_feasible": None if result.worst is None else planned_to_dict(result.worst),
        "improvement_over_worst": result.improvement_over(result.worst),
        "notes": list(result.notes),
        "evaluated_configurations": result.evaluated,
        "mc_samples": result.mc_samples,
        "seed": result.seed,
        "elapsed_s": result.elapsed_s,
    }
    if result.start is not None:
        doc["start"] = planned_to_dict(result.start)
        doc["improvement_over_start"] = result.improvement_over(result.start)
    return doc
