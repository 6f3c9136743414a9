"""Calibrate the arm from laser-tracker pairs: what ``augur calibrate`` and the dashboard run.

- ``load_pairs``: a pairs file (``docs/tracker-format.md``) as calibration data, each pose
  checked against the limits and each reading given the tracker's uncertainty at its
  distance (``kinematics.tracker_compare``, the MPE read as ``augur tracker compare``
  does).
- ``plan_poses``: feasible, collision-free poses chosen for identifiability, routed so
  that every straight joint move is clear; ``check_route`` and ``collect`` run them.
- ``validate``: k-fold or held-out coverage of the nominal and the calibrated model.
- ``simulate``: pairs from a machine with a random true geometry kept in a file.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from app.formats.budget import UncertaintyBudget
from app.formats.calibration import write_truth
from app.formats.tracker import Pairs, read_pairs, write_pairs
from hardware.base import Backend, BackendError
from hardware.tracker import (
    DEFAULT_TRACKER2BASE,
    Tracker,
    draw_true_geometry,
    simulate_calibration_points,
)
from kinematics import calibration as cal
from kinematics.collision import CollisionChecker
from kinematics.model import AugmentedRobot, check_inputs
from kinematics.parameters import MODEL_NAMES, end_position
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
    budget: UncertaintyBudget,
) -> tuple[tuple[str, ...], NDArray[np.float64], NDArray[np.float64]]:
    """Return (names, values, covariance) of a budget's geometric model entries (SI).

    Raises:
        ValueError: A budget with no model parameter (only readings such as q1 or sx).
    """
    entries = [e for e in budget.entries if e.name in MODEL_NAMES]
    if not entries:
        raise ValueError(
            "the budget has no model parameter (theta, d, a, alpha, beta, mount, square, "
            "scale) to validate"
        )
    names = tuple(e.name for e in entries)
    sigma = np.array([e.sigma for e in entries])
    corr = np.eye(len(names))
    for a, b, r in budget.correlations:
        if a in names and b in names:
            i, j = names.index(a), names.index(b)
            corr[i, j] = corr[j, i] = r
    return names, np.array([e.value for e in entries]), corr * np.outer(sigma, sigma)


def validate(
    robot: AugmentedRobot,
    data: cal.CalibrationData,
    budget: UncertaintyBudget,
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


# --- where to measure ---------------------------------------------------------------------

# Random poses pass the collision and floor check about one time in four; a pool of
# this many feasible candidates leaves the D-optimal choice of 40 room to pick from.
DEFAULT_POOL = 2000
MAX_DRAWS = 200_000
# Times the D-optimal choice is made again without poses no collision-free move reaches.
MAX_REPLANS = 4


@dataclass(frozen=True)
class PosePlan:
    """Poses chosen for identifiability, and what they achieve against random ones.

    Attributes:
        poses: Shape (M, 9), joints (rad) and stage (m), in the order to run them: the
            ``count`` chosen ones and any via poses a collision-free route needs.
        ids: Their names by position in the route: ``C<k>`` chosen, ``V<k>`` via poses.
        identifiability: The analysis of the chosen poses (free and fixed names,
            condition number, observability index).
        baseline: The same analysis for ``count`` random feasible poses of the pool.
        pool: Feasible candidates the choice was made from.
        drawn: Random poses drawn to find them (the rest were outside the limits, in
            collision or below the floor).
        blocked_legs: Positions in the route whose straight joint move from the pose
            before collides (none usually; ``collect`` refuses to run them).
    """

    poses: NDArray[np.float64]
    ids: tuple[str, ...]
    identifiability: cal.Identifiability
    baseline: cal.Identifiability
    pool: int
    drawn: int
    blocked_legs: tuple[int, ...]


def feasible_pool(
    robot: AugmentedRobot, checker: CollisionChecker, size: int, rng: np.random.Generator
) -> tuple[NDArray[np.float64], int]:
    """Return ``size`` random poses inside the limits, free of self-collision and above the
    floor (the planner's check, ``kinematics.collision``), and how many were drawn."""
    from kinematics.planning import check_inputs_batch

    floor_z_m = checker.model.floor_z_m
    found: list[NDArray[np.float64]] = []
    drawn = 0
    while len(found) < size and drawn < MAX_DRAWS:
        batch = random_poses(robot, 1000, rng)
        drawn += len(batch)
        inside = batch[check_inputs_batch(robot, batch)]
        found += [x for x in inside if checker.clear(x)]
    if len(found) < size:
        raise ValueError(
            f"only {len(found)} of {drawn} random poses are free of collision above the floor "
            f"at z = {floor_z_m * 1e3:g} mm; lower --floor-mm or the pose count"
        )
    return np.array(found[:size]), drawn


def plan_poses(
    robot: AugmentedRobot,
    count: int,
    rng: np.random.Generator,
    *,
    names: tuple[str, ...] = cal.parameter_set(["offsets", "geometry", "mounting"]),
    floor_z_m: float = 0.0,
    pool: int = DEFAULT_POOL,
    tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
    tracker: TrackerSpec | None = None,
    max_condition: float = cal.DEFAULT_MAX_CONDITION,
) -> PosePlan:
    """Return ``count`` feasible poses maximising ``log det`` of the identification
    information (D-optimality), for the parameters the pool can identify at all.

    The columns are scaled to unit length over the pool, so the choice does not depend
    on units; readings are weighted by the tracker's uncertainty at their distance from
    ``tracker2base``.

    Raises:
        ValueError: ``count`` outside [3, pool], or too few feasible poses.
    """
    if not 3 <= count <= pool:
        raise ValueError(f"pose count must be in [3, {pool}], got {count}")
    spec = tracker or TrackerSpec()
    checker = collision_checker(robot, floor_z_m)
    candidates, drawn = feasible_pool(robot, checker, pool, rng)
    p = end_position(robot, cal.model_vectors(candidates, (), ()))
    distance = np.linalg.norm(tracker2base.inverse().apply(p), axis=1)
    u = tracker_standard_uncertainty_m(distance, spec.mpe_constant_m, spec.mpe_per_m, spec.reading)
    blocks = cal.design_blocks(robot, candidates, names, tracker2base, u)
    all_names = names + cal.TRACKER_NAMES
    stacked = blocks.reshape(-1, blocks.shape[-1])
    on_pool = cal.analyse_identifiability(stacked, all_names, cal.TRACKER_NAMES, max_condition)
    keep = [all_names.index(n) for n in on_pool.free]
    scaled = blocks[:, :, keep] / np.linalg.norm(stacked[:, keep], axis=0)
    usable = np.arange(pool)
    for _ in range(MAX_REPLANS):
        chosen = usable[cal.d_optimal_poses(scaled[usable], count, rng)]
        route, source, blocked = order_route(checker, candidates[chosen], candidates)
        if not blocked:
            break
        # A pose no clear straight move (nor a via pose) reaches is left out, and chosen anew.
        unreachable = chosen[source[list(blocked)]]
        usable = np.setdiff1d(usable, unreachable)

    def analysis(index: NDArray[np.intp]) -> cal.Identifiability:
        sub = blocks[index].reshape(-1, blocks.shape[-1])
        return cal.analyse_identifiability(sub, all_names, cal.TRACKER_NAMES, max_condition)

    return PosePlan(
        poses=route,
        ids=tuple(f"V{i + 1}" if k < 0 else f"C{i + 1}" for i, k in enumerate(source)),
        identifiability=analysis(chosen),
        baseline=analysis(np.arange(count)),
        pool=pool,
        drawn=drawn,
        blocked_legs=blocked,
    )


# --- running the pose list ----------------------------------------------------------------

# A UR moveJ interpolates linearly in joint space; checking the straight segment every
# 2 degrees of the largest joint step finds any collision longer than that stretch.
PATH_STEP_RAD = math.radians(2.0)


def segment_collision(
    checker: CollisionChecker, start: NDArray[np.float64], end: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """Return the first colliding configuration on the joint-space segment, or None."""
    steps = max(2, int(np.ceil(np.abs(end[:6] - start[:6]).max() / PATH_STEP_RAD)) + 1)
    for t in np.linspace(0.0, 1.0, steps):
        x = start + t * (end - start)
        if not checker.clear(x):
            return x
    return None


def _via(
    checker: CollisionChecker,
    here: NDArray[np.float64],
    target: NDArray[np.float64],
    pool: NDArray[np.float64],
    tries: int = 200,
) -> NDArray[np.float64] | None:
    """Return a pool pose both straight legs to and from which are clear, nearest first."""
    detour = np.abs(pool[:, :6] - here[:6]).max(1) + np.abs(pool[:, :6] - target[:6]).max(1)
    for i in np.argsort(detour)[:tries]:
        if (
            segment_collision(checker, here, pool[i]) is None
            and segment_collision(checker, pool[i], target) is None
        ):
            return pool[i]
    return None


def order_route(
    checker: CollisionChecker,
    poses: NDArray[np.float64],
    pool: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.intp], tuple[int, ...]]:
    """Return the poses in visiting order, the index in ``poses`` of each (-1 for a via
    pose) and the blocked legs.

    From the first pose, each next one is the nearest in joint space whose straight
    segment (a UR moveJ) is free of collision. Where none is, a via pose from ``pool`` is
    put before the nearest (it is measured too: one more pair); where no via pose helps
    either, the leg's position in the route is listed as blocked (``collect`` refuses to
    run it).
    """
    remaining = list(range(1, len(poses)))
    route = [poses[0]]
    source = [0]
    blocked: list[int] = []
    while remaining:
        here = route[-1]
        ranked = sorted(remaining, key=lambda i: float(np.abs(poses[i, :6] - here[:6]).max()))
        nxt = next((i for i in ranked if segment_collision(checker, here, poses[i]) is None), None)
        if nxt is None:
            nxt = ranked[0]
            detour = None if pool is None else _via(checker, here, poses[nxt], pool)
            if detour is None:
                blocked.append(len(route))
            else:
                route.append(detour)
                source.append(-1)
        route.append(poses[nxt])
        source.append(nxt)
        remaining.remove(nxt)
    return np.array(route), np.array(source, dtype=np.intp), tuple(blocked)


def collision_checker(robot: AugmentedRobot, floor_z_m: float) -> CollisionChecker:
    """Return the planner's collision checker (UR5 meshes, stage boxes, floor)."""
    from app.formats.robot_geometry import load_collision_model, load_stage_geometry

    return CollisionChecker(load_collision_model(robot, load_stage_geometry(), floor_z_m))


@dataclass(frozen=True)
class Collected:
    """What a run of the pose list recorded.

    Attributes:
        ids: The pose names, in the order run.
        reached: Shape (N, 9), the joint and stage readings at each stop (rad, m): what
            the pairs record, not the commands.
        points_tracker_m: Shape (N, 3), the mean tracker reading at each stop, or None
            when the tracker is a separate export (live).
    """

    ids: tuple[str, ...]
    reached: NDArray[np.float64]
    points_tracker_m: NDArray[np.float64] | None


PoseCallback = Callable[[int, int, str], None]
"""Called as ``on_pose(index, total, id)`` when a pose has been reached and read."""


def check_route(
    robot: AugmentedRobot,
    checker: CollisionChecker,
    start: NDArray[np.float64],
    poses: NDArray[np.float64],
    ids: tuple[str, ...],
) -> None:
    """Refuse a pose list with a pose outside the limits, in collision, or a blocked leg.

    Raises:
        ValueError: naming the pose (and the previous one for a leg).
    """
    for name, x in zip(ids, poses, strict=True):
        try:
            check_inputs(robot, x)
        except ValueError as exc:
            raise ValueError(f"pose {name}: {exc}") from None
        if not checker.clear(x):
            raise ValueError(f"pose {name} is in collision: {', '.join(checker.pairs(x))}")
    here, here_name = start, "the current pose"
    for name, x in zip(ids, poses, strict=True):
        hit = segment_collision(checker, here, x)
        if hit is not None:
            raise ValueError(
                f"the straight joint move from {here_name} to {name} collides "
                f"({', '.join(checker.pairs(hit))}); reorder the list or add a pose between"
            )
        here, here_name = x, name


# A reading taken before the machine stood still would pair the tracker's point with a
# pose the machine had not reached yet; wait this long at most for one taken after.
FRESH_READING_TIMEOUT_S = 2.0


def fresh_reading(backend: Backend, name: str) -> NDArray[np.float64]:
    """Return (9,) joints and stage read after now (rad, m).

    Raises:
        BackendError: No new reading within ``FRESH_READING_TIMEOUT_S``.
    """
    since = time.monotonic()
    deadline = since + FRESH_READING_TIMEOUT_S
    while time.monotonic() < deadline:
        state = backend.state()
        times = (state.joints_time_s, state.stage_time_s)
        if state.joints_rad is not None and state.stage_m is not None:
            if all(t is not None and t > since for t in times):
                return np.concatenate([state.joints_rad, state.stage_m])
        time.sleep(0.005)
    raise BackendError(f"{backend.name}: no new joint and stage reading at pose {name}")


def collect(
    backend: Backend,
    poses: NDArray[np.float64],
    ids: tuple[str, ...],
    *,
    tracker: Tracker | None = None,
    readings: int = 10,
    on_pose: PoseCallback | None = None,
    stop: threading.Event | None = None,
) -> Collected:
    """Move through the poses (already checked by ``check_route``) and read each stop.

    At each pose: a bounded move (the backend refuses targets outside its limits), wait
    until it stands still, read the joints and stages, and, with a ``tracker``, average
    ``readings`` of it. Any failure stops the machine before it is raised.

    Raises:
        BackendError: A device lost, a move not finished, a missing reading.
        MotionNotAllowedError: The backend was not started with motion allowed.
    """
    from app.workflows.finepos import wait_until_settled

    reached = np.empty((len(poses), 9))
    points = np.empty((len(poses), 3)) if tracker is not None else None
    try:
        for i, (name, x) in enumerate(zip(ids, poses, strict=True)):
            if stop is not None and stop.is_set():
                raise BackendError(f"stopped before pose {name}")
            backend.move_to(x[:6], x[6:])
            wait_until_settled(backend, x[:6], x[6:], stop=stop)
            reached[i] = fresh_reading(backend, name)
            if tracker is not None and points is not None:
                points[i] = tracker.measure(readings).points_tracker_m.mean(axis=0)
            if on_pose is not None:
                on_pose(i, len(poses), name)
    except BaseException:
        backend.stop()
        raise
    return Collected(ids, reached, points)


def join_export(
    reached_ids: tuple[str, ...],
    reached: NDArray[np.float64],
    export_ids: tuple[str, ...],
    export_points_m: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
    """Return (points (N, 3), poses (N, 9), ids) of the poses the tracker export names.

    Raises:
        ValueError: A reached pose without a point in the export, naming them.
    """
    where = {name: i for i, name in enumerate(export_ids)}
    missing = [name for name in reached_ids if name not in where]
    if missing:
        raise ValueError(
            f"the tracker export has no point for {len(missing)} pose(s): {', '.join(missing[:10])}"
        )
    rows = [where[name] for name in reached_ids]
    return export_points_m[rows], reached, reached_ids
