"""The least-uncertain way to reach a point: objectives, batched first order, the search.

For one end-point target and one stage orientation the arm has up to eight IK branches
(``kinematics.ik``), and the stage travel moves it through a three-parameter family of
poses on each (four with the rotation about a vertical tool axis left free). The planner
scores every configuration in first order, ``cov_p = J cov_x J^T`` (JCGM 100 5.2), with
the (3, 9) position Jacobian of each configuration computed in batch, and searches each
branch: a coarse grid over the stage travel (and the free angle), then a bounded local
refinement from the best grid point (scipy's L-BFGS-B). Collision and floor checks,
which cost ~30 us a configuration, are made only on the points a branch would return.

Objectives, all from the first-order covariance ``C`` (m^2) and ``k`` the 95 % factor
of the chi-square law with 3 degrees of freedom (JCGM 102 7.7):

- ``trace``: sqrt(tr C), the root mean squared radial error (m);
- ``max-axis``: k sqrt(lambda_max), the longest semi-axis of the 95 % ellipsoid (m);
- ``volume``: 4/3 pi k^3 sqrt(det C), the ellipsoid's volume (m^3);
- ``direction``: sqrt(d^T C d), the standard uncertainty along a unit vector d (m);
- ``target``: the Kullback-Leibler divergence of the predicted N(0, C) from a desired
  N(0, S), S = diag(s^2): ``(tr(S^-1 C) - 3 + ln(det S / det C)) / 2`` (nats), which is
  zero only when the predicted PDF is the desired one.

Singularities of the UR structure, each measured as an angle: the wrist (theta5 at 0 or
pi), the elbow (theta3 at 0 or pi) and the shoulder (the wrist point on the cylinder of
radius d4 about the base axis, where the two shoulder roots of theta1 meet; the angle is
half their separation).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.analysis import analyze
from kinematics.chain import Chain
from kinematics.collision import CollisionChecker
from kinematics.ik import BRANCHES, Branch, dh_frames, flange_for_end_point, solve_batch
from kinematics.inputs import InputModel
from kinematics.kernel_layout import chain_constants
from kinematics.model import N_INPUTS, N_JOINTS, AugmentedRobot
from kinematics.parameters import N_PARAMETERS, position_jacobian
from kinematics.results import UncertaintyResult
from kinematics.statistics import COVERAGE, chi2_k

OBJECTIVES: tuple[str, ...] = ("trace", "max-axis", "volume", "direction", "target")
K95_3D = chi2_k(COVERAGE, 3)
SINGULAR_DEG = 1.0
"""A candidate this close (deg) to a singularity is flagged."""
# Significant digits of the re-check's validation tolerance (JCGM 101 8.1). With 1e5
# trials the ends of a Monte Carlo 95 % interval scatter by about 0.008 u, as large as a
# two-digit tolerance (0.005 u to 0.05 u): two digits would fail first order at random.
RECHECK_NDIG = 1
# Objective of a configuration that is not reachable (outside the limits): never chosen.
_UNREACHABLE = math.inf


@dataclass(frozen=True)
class Objective:
    """What the planner minimises.

    Attributes:
        kind: One of ``OBJECTIVES``.
        direction: Shape (3,), unit vector (base frame) for ``direction``; else None.
        target_std_m: Shape (3,), desired standard deviations along base x, y, z in m
            for ``target``; else None.
    """

    kind: str
    direction: NDArray[np.float64] | None = None
    target_std_m: NDArray[np.float64] | None = None

    @property
    def unit(self) -> str:
        """Return the unit of the objective's value (``m``, ``m^3`` or ``nat``)."""
        return {"volume": "m^3", "target": "nat"}.get(self.kind, "m")

    @property
    def label(self) -> str:
        """Return what the value is, for tables."""
        if self.kind == "direction" and self.direction is not None:
            d = ", ".join(f"{v:+.3f}" for v in self.direction)
            return f"standard uncertainty along ({d})"
        return {
            "trace": "rms radial error sqrt(tr C)",
            "max-axis": "longest 95 % semi-axis",
            "volume": "95 % ellipsoid volume",
            "target": "KL divergence from the target PDF",
        }.get(self.kind, self.kind)


def make_objective(kind: str, vector: ArrayLike | None = None) -> Objective:
    """Return a checked objective; ``vector`` is the direction or the target sigmas (m).

    Raises:
        ValueError: naming the bad kind or vector and what is valid.
    """
    if kind not in OBJECTIVES:
        raise ValueError(f"objective {kind!r} is unknown; valid: {', '.join(OBJECTIVES)}")
    if kind not in ("direction", "target"):
        if vector is not None:
            raise ValueError(f"objective {kind} takes no vector")
        return Objective(kind)
    if vector is None:
        raise ValueError(f"objective {kind} needs three numbers")
    v = np.asarray(vector, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"objective {kind} needs three finite numbers, got {np.asarray(vector)}")
    if kind == "direction":
        norm = float(np.linalg.norm(v))
        if norm == 0.0:
            raise ValueError("objective direction: the vector (0, 0, 0) has no direction")
        return Objective(kind, direction=v / norm)
    if np.any(v <= 0.0):
        raise ValueError(f"objective target: standard deviations {v.tolist()} m must all be > 0")
    return Objective(kind, target_std_m=v)


def objective_values(
    objective: Objective, cov: NDArray[np.float64], k: float = K95_3D
) -> NDArray[np.float64]:
    """Return the objective (...) of covariances ``cov`` (..., 3, 3) in m^2.

    ``k`` is the ellipsoid's coverage factor: the chi-square one for first order, the
    sample one (JCGM 102 7.7.4) for a Monte Carlo covariance. A singular covariance has
    an infinite KL divergence from a full-rank target.
    """
    kind = objective.kind
    if kind == "trace":
        return np.sqrt(np.clip(np.trace(cov, axis1=-2, axis2=-1), 0.0, None))
    if kind == "direction":
        d = objective.direction
        assert d is not None
        return np.sqrt(np.clip(np.einsum("i,...ij,j->...", d, cov, d), 0.0, None))
    if kind == "max-axis":
        return k * np.sqrt(np.clip(np.linalg.eigvalsh(cov)[..., -1], 0.0, None))
    det = np.linalg.det(cov)
    if kind == "volume":
        return 4.0 / 3.0 * np.pi * k**3 * np.sqrt(np.clip(det, 0.0, None))
    s2 = objective.target_std_m
    assert s2 is not None
    var = s2**2
    ratio = np.einsum("...ii->...", cov / var)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_det = np.where(
            det > 0.0, np.log(np.prod(var)) - np.log(np.where(det > 0, det, 1)), np.inf
        )
    return 0.5 * (ratio - 3.0 + log_det)


# Below this many configurations the threads cost more than they save (a search's
# refinement evaluates one point at a time).
PARALLEL_FROM = 4096


def end_point_jacobians(
    robot: AugmentedRobot, x: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return end-point positions (N, 3) m and position Jacobians (N, 3, 9) for inputs (N, 9).

    Column i < 6 is ``z_{i-1} x (p - o_{i-1})`` (joint i turns about the z axis of DH
    frame i - 1); the stage columns are ``R_flange M U`` (``fine_positioning``'s A).
    Compiled and parallel over configurations; tested against
    ``kinematics.chain.end_jacobian``.
    """
    xv = np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=np.float64)))
    if xv.ndim != 2 or xv.shape[1] != N_INPUTS or not np.all(np.isfinite(xv)):
        raise ValueError(f"expected finite inputs of shape (N, 9), got {xv.shape}")
    p = np.empty((xv.shape[0], 3))
    jac = np.empty((xv.shape[0], 3, N_INPUTS))
    # Imported here, not with the module: the kernels are numba's (about 0.4 s of CPU to
    # import), and the dashboard imports this module at its start for the objectives.
    from kinematics.plan_kernels import jacobian_parallel, jacobian_serial

    kernel = jacobian_parallel if xv.shape[0] >= PARALLEL_FROM else jacobian_serial
    kernel(xv, chain_constants(robot), p, jac)
    return p, jac


def covariances(jac: NDArray[np.float64], cov_x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``J cov_x J^T`` (..., 3, 3) for Jacobians (..., 3, 9) and input covariance (9, 9)."""
    return (jac @ cov_x) @ np.swapaxes(jac, -1, -2)


def singularity_distances_deg(robot: AugmentedRobot, q: ArrayLike) -> NDArray[np.float64]:
    """Return shape (..., 3): angular distance (deg) to the wrist, elbow and shoulder singularity.

    Args:
        robot: The robot (its theta offsets and d4 are used).
        q: Shape (..., 6), joints in rad.
    """
    qv = np.asarray(q, dtype=np.float64)
    theta = qv + robot.dh.theta

    def to_multiple_of_pi(angle: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.abs(np.angle(np.exp(2j * angle))) / 2.0

    wrist = to_multiple_of_pi(theta[..., 4])
    elbow = to_multiple_of_pi(theta[..., 2])
    p5 = dh_frames(robot.dh, qv)[..., 5, :3, 3]
    r = np.hypot(p5[..., 0], p5[..., 1])
    d4 = abs(float(robot.dh.d[1] + robot.dh.d[2] + robot.dh.d[3]))
    shoulder = np.arccos(np.clip(np.divide(d4, r, out=np.ones_like(r), where=r > 0), 0.0, 1.0))
    return np.degrees(np.stack([wrist, elbow, shoulder], axis=-1))


@dataclass(frozen=True)
class BudgetTerms:
    """The whole input model of a budget with inputs beyond the nine pose readings.

    With it the search's first order is ``J_all cov_all J_all^T`` over every named input,
    as ``augur analyze --method linear``: the Jacobian of ``kinematics.parameters`` (exact,
    batched) at the parameter vector of the inputs with the pose replaced by each
    configuration.

    Attributes:
        names: The n input names (``InputModel.names``: the nine pose inputs first).
        base: Shape (54,), the parameter vector of the nominal inputs.
        cov: Shape (n, n), the input covariance (``InputModel.cov``, correlations included).
        cte_per_k: Expansion coefficient (1/K) through which ``dT`` acts.
    """

    names: tuple[str, ...]
    base: NDArray[np.float64]
    cov: NDArray[np.float64]
    cte_per_k: float


def budget_terms(inputs: InputModel) -> BudgetTerms | None:
    """Return the budget terms of ``inputs``, or None when no input beyond the pose is uncertain
    (the search then keeps its compiled nine-input Jacobian)."""
    if inputs.size <= N_INPUTS or not np.any(inputs.std[N_INPUTS:] > 0.0):
        return None
    return BudgetTerms(
        names=inputs.names,
        base=inputs.parameter_vector(),
        cov=inputs.cov(),
        cte_per_k=inputs.cte_per_k,
    )


def budget_covariances(
    robot: AugmentedRobot, terms: BudgetTerms, x: ArrayLike
) -> NDArray[np.float64]:
    """Return ``J_all cov_all J_all^T`` (N, 3, 3) for configurations x (N, 9)."""
    xv = np.atleast_2d(np.asarray(x, dtype=np.float64))
    vectors = np.broadcast_to(terms.base, (xv.shape[0], N_PARAMETERS)).copy()
    vectors[:, :N_INPUTS] = xv  # the parameter vector starts with the nine pose inputs
    jac = position_jacobian(robot, vectors, terms.names, terms.cte_per_k)
    return covariances(jac, terms.cov)


def first_order_covariances(
    robot: AugmentedRobot,
    x: ArrayLike,
    cov_x: NDArray[np.float64],
    budget: BudgetTerms | None = None,
) -> NDArray[np.float64]:
    """Return the first-order covariances (N, 3, 3) m^2 of configurations x (N, 9).

    Without ``budget`` the compiled nine-input Jacobian and ``cov_x`` (9, 9); with it every
    input of the budget (``budget_covariances``).
    """
    if budget is not None:
        return budget_covariances(robot, budget, x)
    _, jac = end_point_jacobians(robot, x)
    return covariances(jac, cov_x)


SINGULARITY_NAMES: tuple[str, ...] = ("wrist", "elbow", "shoulder")


def vertical_rotation(yaw_rad: ArrayLike) -> NDArray[np.float64]:
    """Return stage orientations (..., 3, 3) with stage z along base -z, stage x at ``yaw``.

    Stage x is ``(cos yaw, sin yaw, 0)`` in the base frame, stage y = z x x.
    """
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((*yaw.shape, 3, 3))
    out[..., 0, 0], out[..., 1, 0] = c, s
    out[..., 0, 1], out[..., 1, 1] = s, -c
    out[..., 2, 2] = -1.0
    return out


def yaw_of(base2stage_rot: ArrayLike) -> float:
    """Return the angle of stage x projected on the base xy plane (rad), for ``vertical``."""
    rot = np.asarray(base2stage_rot, dtype=np.float64)
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


@dataclass(frozen=True)
class PlanSpec:
    """One planning problem.

    Attributes:
        robot: The augmented robot.
        target_m: Shape (3,), the end-point target in the DH base frame, m.
        base2stage_rot: Shape (3, 3), the stage frame's orientation; with ``free_yaw`` it
            is rotated about base z by the searched angle.
        free_yaw: Search the rotation about the vertical too (``free-z``).
        cov_x: Shape (9, 9), the input covariance (rad^2, m^2), as ``InputModel.cov``.
        objective: What to minimise.
        start_q: Shape (6,), joints whose 2 pi representatives are preferred (rad).
        grid: Grid points per stage axis of the coarse search.
        yaw_grid: Grid points of the free angle.
        budget: The whole input model when inputs beyond the pose are uncertain (then
            ``cov_x`` is unused); None scores the nine pose inputs with ``cov_x``.
    """

    robot: AugmentedRobot
    target_m: NDArray[np.float64]
    base2stage_rot: NDArray[np.float64]
    free_yaw: bool
    cov_x: NDArray[np.float64]
    objective: Objective
    start_q: NDArray[np.float64] = field(default_factory=lambda: np.zeros(N_JOINTS))
    grid: int = 5
    yaw_grid: int = 12
    budget: BudgetTerms | None = None

    def covariances(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the first-order covariances (N, 3, 3) m^2 of configurations x (N, 9)."""
        return first_order_covariances(self.robot, x, self.cov_x, self.budget)

    @property
    def n_vars(self) -> int:
        """Return the number of search variables: 3 stage displacements (+ the yaw)."""
        return 4 if self.free_yaw else 3

    def bounds(self) -> NDArray[np.float64]:
        """Return shape (n_vars, 2): the stage travel (m) and, with free yaw, [-pi, pi]."""
        travel = self.robot.stage.travel_m
        return np.vstack([travel, [[-np.pi, np.pi]]]) if self.free_yaw else travel.copy()


@dataclass(frozen=True)
class Evaluation:
    """First-order evaluation of search points on every branch.

    Attributes:
        x: Shape (N, 8, 9), inputs (rad, m); NaN joints where the branch does not reach.
        objective: Shape (N, 8), objective value; inf where unreachable.
        cov_m2: Shape (N, 8, 3, 3), first-order covariances.
    """

    x: NDArray[np.float64]
    objective: NDArray[np.float64]
    cov_m2: NDArray[np.float64]


def stage_orientations(spec: PlanSpec, yaw: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """Return the stage orientation (N, 3, 3) for free angles ``yaw`` (N,) (or the fixed one)."""
    if yaw is None:
        return spec.base2stage_rot[None]
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.zeros((yaw.shape[0], 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
    return rz @ spec.base2stage_rot


def evaluate(spec: PlanSpec, points: ArrayLike) -> Evaluation:
    """Return the first-order evaluation of search points (N, n_vars) on all eight branches."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    stage = pts[:, :3]
    rot = stage_orientations(spec, pts[:, 3] if spec.free_yaw else None)
    poses = flange_for_end_point(spec.robot, spec.target_m, rot, stage)
    poses = np.broadcast_to(poses, (pts.shape[0], 4, 4))
    sol = solve_batch(spec.robot.dh, poses, spec.start_q)
    n = pts.shape[0]
    x = np.concatenate([sol.q, np.broadcast_to(stage[:, None, :], (n, 8, 3))], axis=-1)
    ok = sol.in_limits
    cov = np.full((n, 8, 3, 3), np.nan)
    obj = np.full((n, 8), _UNREACHABLE)
    if np.any(ok):
        cov[ok] = spec.covariances(x[ok])
        obj[ok] = objective_values(spec.objective, cov[ok])
    return Evaluation(x=x, objective=obj, cov_m2=cov)


def grid_points(spec: PlanSpec) -> NDArray[np.float64]:
    """Return the coarse search grid (G, n_vars): ``grid`` points per stage axis over the
    travel (ends included), and ``yaw_grid`` angles over a full turn with free yaw."""
    travel = spec.robot.stage.travel_m
    axes = [np.linspace(lo, hi, spec.grid) for lo, hi in travel]
    if spec.free_yaw:
        axes.append(np.linspace(-np.pi, np.pi, spec.yaw_grid, endpoint=False))
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


@dataclass(frozen=True)
class Candidate:
    """The best configuration found on one branch.

    Attributes:
        branch: Its IK branch.
        x: Shape (9,), joints (rad) and stage (m).
        point: Shape (n_vars,), the search variables (stage m, yaw rad).
        objective: First-order objective value.
        cov_m2: Shape (3, 3), first-order covariance.
        collisions: Colliding pairs ("a / b"), empty when clear or not checked.
        singular_deg: Shape (3,), distance to the wrist, elbow and shoulder singularity.
    """

    branch: Branch
    x: NDArray[np.float64]
    point: NDArray[np.float64]
    objective: float
    cov_m2: NDArray[np.float64]
    collisions: tuple[str, ...]
    singular_deg: NDArray[np.float64]

    @property
    def feasible(self) -> bool:
        """Return True when clear of collision (limits and travel hold by construction)."""
        return not self.collisions

    @property
    def near_singular(self) -> tuple[str, ...]:
        """Return the singularities within ``SINGULAR_DEG``."""
        return tuple(
            name
            for name, d in zip(SINGULARITY_NAMES, self.singular_deg, strict=True)
            if d < SINGULAR_DEG
        )


@dataclass(frozen=True)
class SearchOutcome:
    """The planner's result.

    Attributes:
        candidates: One per reachable branch, best first (feasible before colliding).
        worst: The worst feasible configuration among the grid points, or None.
        evaluated: Configurations evaluated in first order (grid and refinement).
        unreachable_reason: Why no branch reaches the target, or None.
    """

    candidates: tuple[Candidate, ...]
    worst: Candidate | None
    evaluated: int
    unreachable_reason: str | None


def _candidate(
    spec: PlanSpec,
    branch: int,
    point: NDArray[np.float64],
    ev: Evaluation,
    row: int,
    check: CollisionChecker | None,
) -> Candidate:
    x = ev.x[row, branch].copy()
    return Candidate(
        branch=BRANCHES[branch],
        x=x,
        point=point.copy(),
        objective=float(ev.objective[row, branch]),
        cov_m2=ev.cov_m2[row, branch].copy(),
        collisions=check.pairs(x) if check is not None else (),
        singular_deg=singularity_distances_deg(spec.robot, x[:N_JOINTS]),
    )


def _refine(
    spec: PlanSpec, branch: int, start: NDArray[np.float64]
) -> tuple[NDArray[np.float64], int]:
    """Return the locally best point of ``branch`` near ``start`` and the evaluations made.

    Bounded L-BFGS-B on the stage travel (and yaw), finite-difference gradients with a
    step of 1e-5 of the travel (the objective is smooth on a branch away from the
    boundary of reach; past it the value is inf and the step is refused).
    """
    bounds = spec.bounds()
    scale = bounds[:, 1] - bounds[:, 0]
    count = 0

    def fun(u: NDArray[np.float64]) -> float:
        nonlocal count
        count += 1
        value = evaluate(spec, bounds[:, 0] + u * scale).objective[0, branch]
        # A finite stand-in for unreachable keeps L-BFGS-B's line search defined.
        return float(value) if np.isfinite(value) else 1e30

    from scipy import optimize  # here: about 0.15 s of every process that imports it

    u0 = (start - bounds[:, 0]) / scale
    res = optimize.minimize(
        fun,
        u0,
        method="L-BFGS-B",
        bounds=[(0.0, 1.0)] * spec.n_vars,
        options={"maxiter": 50, "eps": 1e-5, "ftol": 1e-10},
    )
    best = res.x if res.fun <= fun(u0) else u0
    return bounds[:, 0] + np.clip(best, 0.0, 1.0) * scale, count


def _first_clear(
    spec: PlanSpec,
    grid: NDArray[np.float64],
    ev: Evaluation,
    branch: int,
    check: CollisionChecker | None,
    descending: bool = False,
    limit: int = 64,
) -> Candidate | None:
    """Return the best (or worst) clear grid point of a branch, trying at most ``limit``.

    Clear means collision-free by ``check``; the candidate carries no collision names.
    """
    values = ev.objective[:, branch]
    order = np.argsort(-values if descending else values)
    order = order[np.isfinite(values[order])][:limit]
    for row in order:
        if check is None or check.clear(ev.x[row, branch]):
            return _candidate(spec, branch, grid[row], ev, int(row), None)
    return None


def _worst_clear(
    spec: PlanSpec, grid: NDArray[np.float64], ev: Evaluation, check: CollisionChecker | None
) -> Candidate | None:
    """Return the worst collision-free grid configuration over every branch (or None)."""
    flat = ev.objective.ravel()
    order = np.argsort(-flat)
    order = order[np.isfinite(flat[order])][:256]
    for idx in order:
        row, b = divmod(int(idx), 8)
        if check is None or check.clear(ev.x[row, b]):
            return _candidate(spec, b, grid[row], ev, row, None)
    return None


def _refined_best(
    spec: PlanSpec,
    branch: int,
    starts: list[NDArray[np.float64]],
    check: CollisionChecker | None,
) -> tuple[Candidate | None, int]:
    """Return the best clear refined point of a branch over the starts, and the evaluations."""
    best: Candidate | None = None
    evaluated = 0
    for s0 in starts:
        point, count = _refine(spec, branch, s0)
        evaluated += count
        ev_p = evaluate(spec, point[None])
        value = ev_p.objective[0, branch]
        if not np.isfinite(value) or (check is not None and not check.clear(ev_p.x[0, branch])):
            continue
        if best is None or value < best.objective:
            best = _candidate(spec, branch, point, ev_p, 0, None)
    return best, evaluated


def search(
    spec: PlanSpec,
    check: CollisionChecker | None = None,
    seeds: ArrayLike | None = None,
) -> SearchOutcome:
    """Search every branch for its least-uncertain configuration that reaches the target.

    Args:
        spec: The problem.
        check: Collision and floor test of one configuration; None skips it (the caller
            says so to the user).
        seeds: Shape (K, n_vars), extra start points of the refinement (e.g. the user's
            start configuration), tried on every branch.
    """
    grid = grid_points(spec)
    ev = evaluate(spec, grid)
    evaluated = grid.shape[0] * 8
    extra = np.zeros((0, spec.n_vars)) if seeds is None else np.atleast_2d(seeds)
    ev_seeds = evaluate(spec, extra) if extra.shape[0] else None
    candidates: list[Candidate] = []
    for b in range(8):
        if not np.any(np.isfinite(ev.objective[:, b])):
            continue
        starts = [grid[int(np.argmin(ev.objective[:, b]))]]
        if ev_seeds is not None:
            starts += [
                extra[i] for i in range(extra.shape[0]) if np.isfinite(ev_seeds.objective[i, b])
            ]
        best, count = _refined_best(spec, b, starts, check)
        evaluated += count
        if best is None:
            # The refined points collide: fall back on the best clear grid point.
            best = _first_clear(spec, grid, ev, b, check)
        if best is None:
            row = int(np.argmin(ev.objective[:, b]))
            best = _candidate(spec, b, grid[row], ev, row, check)
        candidates.append(best)
    worst = _worst_clear(spec, grid, ev, check)
    candidates.sort(key=lambda c: (not c.feasible, c.objective))
    reason = None
    if not candidates:
        reason = "no IK branch reaches it inside the joint limits anywhere on the stage travel"
    return SearchOutcome(
        candidates=tuple(candidates), worst=worst, evaluated=evaluated, unreachable_reason=reason
    )


def check_inputs_batch(robot: AugmentedRobot, x: ArrayLike) -> NDArray[np.bool_]:
    """Return shape (N,): which inputs (N, 9) lie inside the joint limits and stage travel."""
    xv = np.atleast_2d(np.asarray(x, dtype=np.float64))
    if xv.shape[-1] != N_INPUTS:
        raise ValueError(f"expected inputs of shape (N, 9), got {xv.shape}")
    lim = robot.limits
    return np.all((xv >= lim[:, 0] - 1e-12) & (xv <= lim[:, 1] + 1e-12), axis=-1)


@dataclass(frozen=True)
class Recheck:
    """A candidate re-checked by Monte Carlo, with validation of first order.

    Attributes:
        result: The Monte Carlo analysis (``kinematics.analysis.analyze``, method mc,
            ``validate=True``: JCGM 101 section 8).
        objective: The objective of the Monte Carlo covariance, with the ellipsoid's
            sample coverage factor (JCGM 102 7.7.4).
    """

    result: UncertaintyResult
    objective: float

    @property
    def validated(self) -> bool:
        """Return True when Monte Carlo validates the first-order result."""
        return self.result.validation is not None and self.result.validation.passed


def recheck(
    robot: AugmentedRobot,
    inputs: InputModel,
    x: ArrayLike,
    objective: Objective,
    samples: int,
    seed: int | None,
    chain: Chain | None = None,
    ndig: int = RECHECK_NDIG,
) -> Recheck:
    """Return the Monte Carlo re-check of configuration ``x`` (9,) with the inputs' PDFs.

    ``inputs`` is the input model of ``augur analyze`` (distributions, correlations,
    budget inputs); only its nine pose values are replaced by ``x``. The validation
    tolerance has ``ndig`` significant digits (JCGM 101 8.1).
    """
    nominal = inputs.nominal.copy()
    # The first nine inputs are the pose; further budget inputs keep their nominal values.
    nominal[:N_INPUTS] = np.asarray(x, dtype=np.float64)
    at_x = dataclasses.replace(inputs, nominal=nominal)
    result = analyze(
        robot,
        at_x,
        "mc",
        samples=samples,
        seed=seed,
        validate=True,
        ndig=ndig,
        cloud_points=0,
        chain=chain,
    )
    value = objective_values(objective, result.covariance_m2, result.ellipsoid_95.k)
    return Recheck(result=result, objective=float(value))
