"""Workspace maps: the planner's best objective at many target points, batched.

For each target point the planner's coarse search is run at once for all points: every
stage grid point (and free angle) of ``planning.grid_points`` on every IK branch, in
first order, is one configuration, so a 60 x 60 map with a 3 x 3 x 3 stage grid is
800 000 configurations evaluated by one batched IK and one batched Jacobian. The map
value at a point is the best of them (no local refinement: the grid's value bounds the
refined one from above), and the value on one fixed branch beside it. Collision and
floor are checked only for the configuration a point would show, falling back to the
next best a few times; a point with no clear configuration among those is masked, as is
a point no branch reaches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.collision import CollisionChecker
from kinematics.ik import solve_batch
from kinematics.model import N_INPUTS
from kinematics.planning import (
    PlanSpec,
    grid_points,
    objective_values,
    stage_orientations,
)

# Flange poses solved in one batch (memory ~ 2 kB each through the IK's temporaries).
_BATCH_POSES = 40_000
FALLBACK_TRIES = 4
"""Stage points tried on a branch, best first, before the branch counts as colliding there."""


@dataclass(frozen=True)
class MapValues:
    """Map values at M target points.

    Attributes:
        best: Shape (M,), best objective over branches and stage grid; NaN where masked.
        best_branch: Shape (M,), its branch index, -1 where masked.
        best_x: Shape (M, 9), its configuration (NaN where masked).
        branch_value: Shape (M,), best objective on the fixed branch; NaN where masked.
        reachable: Shape (M,), some branch reaches the point inside the joint limits.
    """

    best: NDArray[np.float64]
    best_branch: NDArray[np.int64]
    best_x: NDArray[np.float64]
    branch_value: NDArray[np.float64]
    reachable: NDArray[np.bool_]


def _evaluate_points(
    spec: PlanSpec, targets: NDArray[np.float64], grid: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return objectives (M, G, 8) and configurations (M, G, 8, 9) of targets (M, 3)."""
    m, g = targets.shape[0], grid.shape[0]
    rot_s = np.broadcast_to(
        stage_orientations(spec, grid[:, 3] if spec.free_yaw else None), (g, 3, 3)
    )
    mount = spec.robot.stage.flange2stage
    rot_f = rot_s @ mount[:3, :3].T
    # p_f = p - R_f t - R_s U s: the offset does not depend on the target.
    offset = rot_f @ mount[:3, 3] + np.einsum(
        "gij,gj->gi", rot_s, grid[:, :3] @ spec.robot.stage.axes_stage().T
    )
    poses = np.zeros((m, g, 4, 4))
    poses[..., :3, :3] = rot_f
    poses[..., :3, 3] = targets[:, None, :] - offset[None]
    poses[..., 3, 3] = 1.0
    sol = solve_batch(spec.robot.dh, poses.reshape(m * g, 4, 4), spec.start_q)
    x = np.concatenate(
        [sol.q, np.broadcast_to(np.tile(grid[:, :3], (m, 1))[:, None, :], (m * g, 8, 3))],
        axis=-1,
    )
    obj = np.full((m * g, 8), np.inf)
    ok = sol.in_limits
    if np.any(ok):
        obj[ok] = objective_values(spec.objective, spec.covariances(x[ok]))
    return obj.reshape(m, g, 8), x.reshape(m, g, 8, N_INPUTS)


def _first_clear(
    values: NDArray[np.float64],
    configs: NDArray[np.float64],
    check: CollisionChecker | None,
) -> tuple[float, int, NDArray[np.float64]]:
    """Return (value, flat index, configuration) of the best clear entry, or (nan, -1, nan)."""
    order = np.argsort(values)
    for idx in order[:FALLBACK_TRIES]:
        if not np.isfinite(values[idx]):
            break
        if check is None or check.clear(configs[idx]):
            return float(values[idx]), int(idx), configs[idx]
    return float("nan"), -1, np.full(N_INPUTS, np.nan)


def _best_over_branches(
    obj: NDArray[np.float64], x: NDArray[np.float64], check: CollisionChecker | None, fixed: int
) -> tuple[float, int, NDArray[np.float64], float]:
    """Return (value, branch, configuration) of one point's best clear configuration, and
    the value on branch ``fixed``.

    Branches are visited by their best raw value; each gives its best clear stage point
    (``_first_clear``), and the visit stops once no later branch can beat the best so far.
    The fixed branch reuses its visit, so that the two maps agree where a contact is so
    slight that two checks of one configuration could differ.
    """
    raw = obj.min(axis=0)
    value, branch, config = float("nan"), -1, np.full(N_INPUTS, np.nan)
    visited: dict[int, float] = {}
    for b in (int(v) for v in np.argsort(raw)):
        if not np.isfinite(raw[b]) or (branch >= 0 and raw[b] >= value):
            break
        v, idx, xb = _first_clear(obj[:, b], x[:, b], check)
        visited[b] = v
        if idx >= 0 and (branch < 0 or v < value):
            value, branch, config = v, b, xb
    if fixed not in visited:
        visited[fixed] = _first_clear(obj[:, fixed], x[:, fixed], check)[0]
    return value, branch, config, visited[fixed]


def map_points(
    spec: PlanSpec,
    targets: ArrayLike,
    branch: int,
    check: CollisionChecker | None = None,
) -> MapValues:
    """Return the map values at targets (M, 3) (DH base frame, m).

    Args:
        spec: The problem; its ``target_m`` is ignored, its stage grid (``grid``,
            ``yaw_grid``) is the search at each point.
        targets: The points.
        branch: The fixed branch (0-7) whose value is mapped beside the best.
        check: Collision and floor test; None maps limits and travel only.
    """
    if not 0 <= branch < 8:
        raise ValueError(f"branch is {branch}; valid: 0 to 7")
    pts = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    if pts.shape[-1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"targets must be finite points of shape (M, 3), got {pts.shape}")
    grid = grid_points(spec)
    per_batch = max(1, _BATCH_POSES // grid.shape[0])
    m = pts.shape[0]
    best = np.full(m, np.nan)
    best_branch = np.full(m, -1, dtype=np.int64)
    best_x = np.full((m, N_INPUTS), np.nan)
    branch_value = np.full(m, np.nan)
    reachable = np.zeros(m, dtype=bool)
    for start in range(0, m, per_batch):
        chunk = slice(start, min(m, start + per_batch))
        obj, x = _evaluate_points(spec, pts[chunk], grid)
        for i, (o, xi) in enumerate(zip(obj, x, strict=True)):
            k = chunk.start + i
            reachable[k] = bool(np.isfinite(o).any())
            best[k], best_branch[k], best_x[k], branch_value[k] = _best_over_branches(
                o, xi, check, branch
            )
    return MapValues(
        best=best,
        best_branch=best_branch,
        best_x=best_x,
        branch_value=branch_value,
        reachable=reachable,
    )
