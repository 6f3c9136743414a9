"""Workspace maps on a plane: the best objective per point, in one process or on dask.

``augur map`` (and the dashboard's Plan tab) run ``run_map``. A map is many independent
tasks: the grid's points are cut into chunks, each chunk is ``map_chunk`` (a module-level
function of plain values, so that it pickles), run in this process or submitted to a
dask.distributed cluster (``distributed.Client``: a scheduler's address, or a
``LocalCluster`` started here). Each task builds its own robot, input model and
collision checker, so nothing unpicklable crosses the wire.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.formats.request import AnalysisSettings
from app.formats.robot_geometry import load_collision_model, load_stage_geometry
from app.workflows.plan import MESH_ROBOTS, ORIENTATIONS
from kinematics.chain import build_chain, end_pose
from kinematics.collision import CollisionChecker
from kinematics.ik import BRANCHES
from kinematics.model import N_INPUTS
from kinematics.planning import Objective, PlanSpec, budget_terms, vertical_rotation, yaw_of
from kinematics.workspace import MapValues, map_points

PLANE_AXES: tuple[str, ...] = ("x", "y", "z")
DEFAULT_EXTENT_MM = (-900.0, 900.0, -900.0, 900.0)
# Points per task: ~1 s of work each on one core, few enough tasks to keep overheads low.
CHUNK_POINTS = 600


@dataclass(frozen=True)
class MapRequest:
    """One map in user units.

    Attributes:
        settings: Robot, sigmas, distributions; the joints set the orientation of
            ``current`` and the preferred 2 pi representatives.
        plane: ``"x"``, ``"y"`` or ``"z"``: the coordinate held at ``plane_mm``.
        plane_mm: Its value in the DH base frame.
        extent_mm: (u0, u1, v0, v1): ranges of the two other coordinates in order (for
            z = const: x then y).
        grid: Points per side.
        objective: What is mapped.
        orientation: One of ``ORIENTATIONS``.
        branch: The fixed branch (0-7) mapped beside the best.
        floor_mm: The floor plane.
        stage_grid: Stage grid points per axis at each map point.
        yaw_grid: Angles of the free rotation with ``free-z``.
        assets_dir: Folder of the stage outline, None for the repository's.
    """

    settings: AnalysisSettings
    plane: str
    plane_mm: float
    extent_mm: tuple[float, float, float, float]
    grid: int
    objective: Objective
    orientation: str = "vertical"
    branch: int = 0
    floor_mm: float = 0.0
    stage_grid: int = 3
    yaw_grid: int = 8
    assets_dir: Path | None = None

    def check(self) -> None:
        """Raise ValueError naming the first bad value."""
        self.settings.check()
        if self.plane not in PLANE_AXES:
            raise ValueError(f"plane {self.plane!r} is unknown; valid: x=MM, y=MM, z=MM")
        values = (self.plane_mm, *self.extent_mm, self.floor_mm)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"plane, extent and floor must be finite numbers, got {values}")
        u0, u1, v0, v1 = self.extent_mm
        if not (u0 < u1 and v0 < v1):
            raise ValueError(f"extent {self.extent_mm} mm must have u0 < u1 and v0 < v1")
        if not 2 <= self.grid <= 400:
            raise ValueError(f"grid is {self.grid}; use 2 to 400 points per side")
        if self.orientation not in ORIENTATIONS:
            raise ValueError(
                f"orientation {self.orientation!r} is unknown; valid: {', '.join(ORIENTATIONS)}"
            )
        if not 0 <= self.branch < 8:
            raise ValueError(f"branch is {self.branch}; valid: 0 to 7")
        if not 2 <= self.stage_grid <= 11:
            raise ValueError(f"stage grid is {self.stage_grid}; use 2 to 11 points per axis")

    @property
    def axes(self) -> tuple[str, str]:
        """Return the names of the two mapped coordinates (u, v)."""
        u, v = (a for a in PLANE_AXES if a != self.plane)
        return u, v


@dataclass(frozen=True)
class MapResult:
    """A map.

    Attributes:
        request: What was asked.
        u_mm: Shape (G,), the first mapped coordinate.
        v_mm: Shape (G,), the second.
        best: Shape (G, G) indexed [u, v], best objective; NaN where masked.
        best_branch: Shape (G, G), its branch index, -1 where masked.
        branch_value: Shape (G, G), the fixed branch's value; NaN where masked.
        reachable: Shape (G, G), some branch reaches the point inside the limits.
        notes: What the user should know.
        elapsed_s: Wall time.
        tasks: Number of tasks the points were cut into.
    """

    request: MapRequest
    u_mm: NDArray[np.float64]
    v_mm: NDArray[np.float64]
    best: NDArray[np.float64]
    best_branch: NDArray[np.int64]
    branch_value: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    notes: tuple[str, ...]
    elapsed_s: float
    tasks: int


def targets_of(request: MapRequest) -> tuple[NDArray[np.float64], ...]:
    """Return (u_mm (G,), v_mm (G,), targets (G*G, 3) m) of the plane, u-major."""
    u0, u1, v0, v1 = request.extent_mm
    u = np.linspace(u0, u1, request.grid)
    v = np.linspace(v0, v1, request.grid)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    cols = {request.plane: np.full(uu.size, request.plane_mm)}
    cols.update(zip(request.axes, (uu.ravel(), vv.ravel()), strict=True))
    pts = np.stack([cols[a] for a in PLANE_AXES], axis=-1) * 1e-3
    return u, v, pts


def _spec(request: MapRequest) -> PlanSpec:
    settings = request.settings
    robot = settings.to_robot()
    inputs = settings.to_inputs(robot)
    chain = build_chain(robot)
    rot_start, _ = end_pose(chain, chain.data(), inputs.nominal[:N_INPUTS])
    if request.orientation == "current":
        rot = rot_start
    elif request.orientation == "vertical":
        rot = vertical_rotation(yaw_of(rot_start))
    else:
        rot = vertical_rotation(0.0)
    return PlanSpec(
        robot=robot,
        target_m=np.zeros(3),
        base2stage_rot=rot,
        free_yaw=request.orientation == "free-z",
        cov_x=inputs.cov()[:N_INPUTS, :N_INPUTS],
        objective=request.objective,
        start_q=inputs.nominal[:6].copy(),
        grid=request.stage_grid,
        yaw_grid=request.yaw_grid,
        budget=budget_terms(inputs),
    )


def map_chunk(request: MapRequest, targets_m: NDArray[np.float64]) -> MapValues:
    """Return the map values of some target points (M, 3) m: one task of a map."""
    spec = _spec(request)
    check = None
    if request.settings.robot in MESH_ROBOTS:
        geometry = load_stage_geometry(request.assets_dir)
        model = load_collision_model(spec.robot, geometry, request.floor_mm * 1e-3)
        check = CollisionChecker(model)
    return map_points(spec, targets_m, request.branch, check)


Progress = Callable[[int, int], None]
"""Called with (tasks done, tasks in all)."""


def run_map(
    request: MapRequest,
    client: Any | None = None,
    progress: Progress | None = None,
    chunk_points: int = CHUNK_POINTS,
) -> MapResult:
    """Compute the map, in this process or on a dask ``client`` (``distributed.Client``).

    The points are cut into tasks of ``chunk_points``.

    Raises:
        ValueError: for bad values.
    """
    started = time.perf_counter()
    request.check()
    u, v, pts = targets_of(request)
    chunks = [pts[i : i + chunk_points] for i in range(0, pts.shape[0], chunk_points)]
    parts: list[MapValues] = []
    if client is None:
        for i, chunk in enumerate(chunks):
            parts.append(map_chunk(request, chunk))
            if progress is not None:
                progress(i + 1, len(chunks))
    else:
        from distributed import as_completed

        futures = [client.submit(map_chunk, request, chunk, pure=False) for chunk in chunks]
        order = {f.key: i for i, f in enumerate(futures)}
        done: dict[int, MapValues] = {}
        for count, future in enumerate(as_completed(futures), start=1):
            done[order[future.key]] = future.result()
            if progress is not None:
                progress(count, len(chunks))
        parts = [done[i] for i in range(len(chunks))]
    g = request.grid
    notes = []
    if request.settings.robot not in MESH_ROBOTS:
        notes.append(
            f"self-collision and floor not checked: no collision meshes for the "
            f"{request.settings.robot}"
        )
    return MapResult(
        request=request,
        u_mm=u,
        v_mm=v,
        best=np.concatenate([p.best for p in parts]).reshape(g, g),
        best_branch=np.concatenate([p.best_branch for p in parts]).reshape(g, g),
        branch_value=np.concatenate([p.branch_value for p in parts]).reshape(g, g),
        reachable=np.concatenate([p.reachable for p in parts]).reshape(g, g),
        notes=tuple(notes),
        elapsed_s=time.perf_counter() - started,
        tasks=len(chunks),
    )


def map_csv(result: MapResult) -> str:
    """Return the map as CSV: one row per point, in mm and the objective's SI unit."""
    u_name, v_name = result.request.axes
    unit = result.request.objective.unit
    lines = [
        f"{u_name}_mm,{v_name}_mm,{result.request.plane}_mm,best_{unit},best_branch,"
        f"branch_{BRANCHES[result.request.branch].short}_{unit},reachable"
    ]
    for i, uu in enumerate(result.u_mm):
        for j, vv in enumerate(result.v_mm):
            b = int(result.best_branch[i, j])
            lines.append(
                f"{uu:.6g},{vv:.6g},{result.request.plane_mm:.6g},{_num(result.best[i, j])},"
                f"{BRANCHES[b].short if b >= 0 else ''},{_num(result.branch_value[i, j])},"
                f"{int(result.reachable[i, j])}"
            )
    return "\n".join(lines) + "\n"


def _num(value: float) -> str:
    return "" if not np.isfinite(value) else f"{value:.9g}"


def map_document(result: MapResult) -> dict[str, Any]:
    """Return the ``augur map --json`` object (masked values are null)."""
    req = result.request

    def grid(values: NDArray[np.float64]) -> list[list[float | None]]:
        return [[float(v) if np.isfinite(v) else None for v in row] for row in values]

    return {
        "robot": req.settings.robot,
        "frame": "DH base frame of the paper's Table 1",
        "plane": {"axis": req.plane, "value_mm": req.plane_mm},
        "axes": list(req.axes),
        "u_mm": result.u_mm.tolist(),
        "v_mm": result.v_mm.tolist(),
        "objective": {
            "kind": req.objective.kind,
            "label": req.objective.label,
            "unit": req.objective.unit,
        },
        "orientation": req.orientation,
        "best": grid(result.best),
        "best_branch": [
            [BRANCHES[b].short if b >= 0 else None for b in row] for row in result.best_branch
        ],
        "fixed_branch": BRANCHES[req.branch].short,
        "branch_value": grid(result.branch_value),
        "reachable": result.reachable.tolist(),
        "notes": list(result.notes),
        "elapsed_s": result.elapsed_s,
        "tasks": result.tasks,
    }


def figure_of(result: MapResult) -> Any:
    """Return the plotly figure of a map (``app.formats.figures_plan.map_figure``)."""
    from app.formats.figures_plan import map_figure

    req = result.request
    return map_figure(
        result.u_mm,
        result.v_mm,
        result.best,
        result.best_branch,
        result.branch_value,
        req.objective,
        req.branch,
        req.axes,
        f"{req.objective.label} on {req.plane} = {req.plane_mm:g} mm, orientation "
        f"{req.orientation} ({req.settings.robot}; blank: unreachable or colliding)",
    )
