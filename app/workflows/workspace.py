"""Workspace maps on a plane or a volume: the best objective per point, locally or on dask.

``augur map`` (and the dashboard's Plan tab) run ``run_map``. A map is many independent
tasks: the grid's points are cut into chunks, each chunk is ``map_chunk`` (a module-level
function of plain values, so that it pickles), run in this process or submitted to a
dask.distributed cluster (``distributed.Client``: a scheduler's address, or a
``LocalCluster`` started here). Each task builds its own robot, input model and
collision checker, so nothing unpicklable crosses the wire.

With ``mc_samples`` each point's best configuration is also analysed by Monte Carlo
(``kinematics.analysis.analyze``), point k with seed ``seed + k``: the result does not
depend on how the points are cut into tasks or where they run.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.formats.request import AnalysisSettings
from app.formats.robot_geometry import load_collision_model, load_stage_geometry
from app.workflows.options import MESH_ROBOTS, ORIENTATIONS
from kinematics.analysis import analyze
from kinematics.chain import build_chain, end_pose
from kinematics.collision import CollisionChecker
from kinematics.ik import BRANCHES
from kinematics.model import N_INPUTS
from kinematics.planning import (
    Objective,
    PlanSpec,
    budget_terms,
    objective_values,
    vertical_rotation,
    yaw_of,
)
from kinematics.statistics import standard_deviations
from kinematics.workspace import MapValues, map_points

PLANE_AXES: tuple[str, ...] = ("x", "y", "z")
DEFAULT_EXTENT_MM = (-900.0, 900.0, -900.0, 900.0)
# Points per task: ~1 s of work each on one core, few enough tasks to keep overheads low.
CHUNK_POINTS = 600
# With a Monte Carlo analysis per point each point is a task's worth of work already.
MC_CHUNK_POINTS = 8
MAX_VOLUME_GRID = 60
MIN_MC_SAMPLES = 100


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
        volume_mm: (x0, x1, y0, y1, z0, z1): map a box of ``grid`` points per axis
            instead of the plane (``plane``, ``plane_mm`` and ``extent_mm`` are then unused).
        mc_samples: Monte Carlo trials per point at its best configuration, 0 for none.
        seed: Seed of point 0's Monte Carlo (point k uses ``seed + k``); None draws one.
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
    volume_mm: tuple[float, float, float, float, float, float] | None = None
    mc_samples: int = 0
    seed: int | None = None

    def check(self) -> None:
        """Raise ValueError naming the first bad value."""
        self.settings.check()
        self._check_common()
        if self.volume_mm is not None:
            self._check_volume(self.volume_mm)
            return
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

    def _check_volume(self, box: tuple[float, ...]) -> None:
        if len(box) != 6 or not np.all(np.isfinite(box)):
            raise ValueError(f"volume {box} mm must be six finite numbers x0, x1, y0, y1, z0, z1")
        for name, lo, hi in zip(PLANE_AXES, box[::2], box[1::2], strict=True):
            if not lo < hi:
                raise ValueError(
                    f"volume: {name} range {lo:g}:{hi:g} mm must have {name}0 < {name}1"
                )
        if not 2 <= self.grid <= MAX_VOLUME_GRID:
            raise ValueError(
                f"grid is {self.grid}; use 2 to {MAX_VOLUME_GRID} points per axis of a volume"
            )

    def _check_common(self) -> None:
        if not np.isfinite(self.floor_mm):
            raise ValueError(f"floor {self.floor_mm} mm must be a finite number")
        if self.mc_samples != 0 and not MIN_MC_SAMPLES <= self.mc_samples <= 10_000_000:
            raise ValueError(
                f"Monte Carlo samples per point is {self.mc_samples}; use 0 (none) or "
                f"{MIN_MC_SAMPLES} to 10000000"
            )
        if self.seed is not None and not 0 <= self.seed < 2**63:
            raise ValueError(f"seed is {self.seed}; use 0 to {2**63 - 1}")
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
class PointMonteCarlo:
    """The Monte Carlo analysis of each point's best configuration (masked points NaN).

    Attributes:
        first_std_m: Shape (M, 3), first-order standard uncertainty per base axis.
        mc_std_m: Shape (M, 3), the Monte Carlo one.
        mc_objective: Shape (M,), the objective of the Monte Carlo covariance (sample
            coverage factor of the ellipsoid, JCGM 102 7.7.4).
    """

    first_std_m: NDArray[np.float64]
    mc_std_m: NDArray[np.float64]
    mc_objective: NDArray[np.float64]

    @staticmethod
    def concatenate(parts: list[PointMonteCarlo]) -> PointMonteCarlo:
        """Return the parts' values end to end."""
        return PointMonteCarlo(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in _MC_FIELDS)
        )

    def reshaped(self, shape: tuple[int, ...]) -> PointMonteCarlo:
        """Return the values on a grid of ``shape`` (the std arrays gain a last axis of 3)."""
        return PointMonteCarlo(
            self.first_std_m.reshape(*shape, 3),
            self.mc_std_m.reshape(*shape, 3),
            self.mc_objective.reshape(shape),
        )


_MC_FIELDS = ("first_std_m", "mc_std_m", "mc_objective")


@dataclass(frozen=True)
class MapChunk:
    """One task's result: the map values and, with ``mc_samples``, the Monte Carlo ones."""

    values: MapValues
    mc: PointMonteCarlo | None


@dataclass(frozen=True)
class MapResult:
    """A map.

    Attributes:
        request: What was asked (with the seed drawn when it gave none).
        u_mm: Shape (G,), the first mapped coordinate (x of a volume).
        v_mm: Shape (G,), the second (y of a volume).
        best: Shape (G, G) indexed [u, v] (a volume: (G, G, G) indexed [x, y, z]), best
            objective; NaN where masked.
        best_branch: Its branch index, -1 where masked (same shape).
        branch_value: The fixed branch's value; NaN where masked.
        reachable: Some branch reaches the point inside the limits.
        notes: What the user should know.
        elapsed_s: Wall time.
        tasks: Number of tasks the points were cut into.
        w_mm: Shape (G,), z of a volume; None for a plane.
        best_x: The best configuration per point (same shape + (9,)), NaN where masked.
        mc: The Monte Carlo analysis per point (grid-shaped), None without ``mc_samples``.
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
    w_mm: NDArray[np.float64] | None = None
    best_x: NDArray[np.float64] | None = None
    mc: PointMonteCarlo | None = None

    @property
    def is_volume(self) -> bool:
        """Return True for a 3-D volume."""
        return self.w_mm is not None

    def points_mm(self) -> NDArray[np.float64]:
        """Return shape (P, 3): the points in x, y, z (mm), in the order of ``ravel``."""
        return targets_of(self.request)[-1] * 1e3


def targets_of(request: MapRequest) -> tuple[NDArray[np.float64], ...]:
    """Return the axes (mm) and the targets (P, 3) m: (u, v, targets) of a plane, u-major,
    or (x, y, z, targets) of a volume, x-major."""
    if request.volume_mm is not None:
        box = request.volume_mm
        axes = [
            np.linspace(lo, hi, request.grid) for lo, hi in zip(box[::2], box[1::2], strict=True)
        ]
        mesh = np.meshgrid(*axes, indexing="ij")
        return (*axes, np.stack([m.ravel() for m in mesh], axis=-1) * 1e-3)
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


def point_monte_carlo(
    request: MapRequest, x: NDArray[np.float64], seed: int
) -> tuple[NDArray[np.float64], float]:
    """Return (std (3,) m, objective) of configuration x (9,) by Monte Carlo with ``seed``.

    ``kinematics.analysis.analyze`` with method ``mc`` and the request's input model (its
    distributions, correlations and budget inputs), the pose replaced by ``x``.
    """
    robot = request.settings.to_robot()
    inputs = request.settings.to_inputs(robot)
    nominal = inputs.nominal.copy()
    nominal[:N_INPUTS] = x
    result = analyze(
        robot,
        dataclasses.replace(inputs, nominal=nominal),
        "mc",
        samples=request.mc_samples,
        seed=seed,
        cloud_points=0,
    )
    value = objective_values(request.objective, result.covariance_m2, result.ellipsoid_95.k)
    return result.std_m.copy(), float(value)


def _chunk_monte_carlo(
    request: MapRequest, spec: PlanSpec, values: MapValues, first_index: int
) -> PointMonteCarlo:
    m = values.best.shape[0]
    first = np.full((m, 3), np.nan)
    mc_std = np.full((m, 3), np.nan)
    mc_obj = np.full(m, np.nan)
    ok = np.flatnonzero(np.isfinite(values.best))
    if ok.size:
        cov = spec.covariances(values.best_x[ok])
        first[ok] = standard_deviations(cov)
    assert request.seed is not None
    for i in ok:
        mc_std[i], mc_obj[i] = point_monte_carlo(
            request, values.best_x[i], request.seed + first_index + int(i)
        )
    return PointMonteCarlo(first, mc_std, mc_obj)


def map_chunk(
    request: MapRequest, targets_m: NDArray[np.float64], first_index: int = 0
) -> MapChunk:
    """Return the map values of some target points (M, 3) m: one task of a map.

    ``first_index`` is the first point's index in the whole map (its Monte Carlo seed is
    ``request.seed + first_index``); ``request.seed`` must be set when ``mc_samples`` is.
    """
    spec = _spec(request)
    check = None
    if request.settings.robot in MESH_ROBOTS:
        geometry = load_stage_geometry(request.assets_dir)
        model = load_collision_model(spec.robot, geometry, request.floor_mm * 1e-3)
        check = CollisionChecker(model)
    values = map_points(spec, targets_m, request.branch, check)
    mc = _chunk_monte_carlo(request, spec, values, first_index) if request.mc_samples else None
    return MapChunk(values, mc)


Progress = Callable[[int, int], None]
"""Called with (tasks done, tasks in all)."""


def _run_chunks(
    request: MapRequest,
    chunks: list[tuple[int, NDArray[np.float64]]],
    client: Any | None,
    progress: Progress | None,
) -> list[MapChunk]:
    """Return the chunks' results in order, computed here or on the dask ``client``."""
    if client is None:
        parts = []
        for i, (first, chunk) in enumerate(chunks):
            parts.append(map_chunk(request, chunk, first))
            if progress is not None:
                progress(i + 1, len(chunks))
        return parts
    from distributed import as_completed

    futures = [
        client.submit(map_chunk, request, chunk, first, pure=False) for first, chunk in chunks
    ]
    order = {f.key: i for i, f in enumerate(futures)}
    done: dict[int, MapChunk] = {}
    for count, future in enumerate(as_completed(futures), start=1):
        done[order[future.key]] = future.result()
        if progress is not None:
            progress(count, len(chunks))
    return [done[i] for i in range(len(chunks))]


def run_map(
    request: MapRequest,
    client: Any | None = None,
    progress: Progress | None = None,
    chunk_points: int | None = None,
) -> MapResult:
    """Compute the map, in this process or on a dask ``client`` (``distributed.Client``).

    The points are cut into tasks of ``chunk_points`` (default ``CHUNK_POINTS``, or
    ``MC_CHUNK_POINTS`` with a Monte Carlo analysis per point). With ``mc_samples`` and no
    seed one is drawn and kept in the result's request.

    Raises:
        ValueError: for bad values.
    """
    started = time.perf_counter()
    request.check()
    if request.mc_samples and request.seed is None:
        from kinematics.montecarlo import fresh_seed  # numba: only when drawing

        request = dataclasses.replace(request, seed=fresh_seed())
    *axes, pts = targets_of(request)
    size = chunk_points or (MC_CHUNK_POINTS if request.mc_samples else CHUNK_POINTS)
    chunks = [(i, pts[i : i + size]) for i in range(0, pts.shape[0], size)]
    parts = _run_chunks(request, chunks, client, progress)
    shape = (request.grid,) * len(axes)
    notes = []
    if request.settings.robot not in MESH_ROBOTS:
        notes.append(
            f"self-collision and floor not checked: no collision meshes for the "
            f"{request.settings.robot}"
        )

    def joined(name: str) -> Any:
        return np.concatenate([getattr(p.values, name) for p in parts])

    mc_parts = [p.mc for p in parts if p.mc is not None]
    return MapResult(
        request=request,
        u_mm=axes[0],
        v_mm=axes[1],
        best=joined("best").reshape(shape),
        best_branch=joined("best_branch").reshape(shape),
        branch_value=joined("branch_value").reshape(shape),
        reachable=joined("reachable").reshape(shape),
        notes=tuple(notes),
        elapsed_s=time.perf_counter() - started,
        tasks=len(chunks),
        w_mm=axes[2] if len(axes) == 3 else None,
        best_x=joined("best_x").reshape(*shape, N_INPUTS),
        mc=PointMonteCarlo.concatenate(mc_parts).reshaped(shape) if mc_parts else None,
    )


def _num(value: float) -> str:
    return "" if not np.isfinite(value) else f"{value:.9g}"


def _mc_header(result: MapResult) -> str:
    if result.mc is None:
        return ""
    unit = result.request.objective.unit
    std = [f"{kind}_std_{a}_m" for kind in ("first", "mc") for a in PLANE_AXES]
    return "," + ",".join([*std, f"mc_{unit}"])


def _mc_cells(result: MapResult, index: tuple[int, ...]) -> str:
    if result.mc is None:
        return ""
    mc = result.mc
    cells = [*mc.first_std_m[index], *mc.mc_std_m[index], mc.mc_objective[index]]
    return "," + ",".join(_num(float(v)) for v in cells)


def map_csv(result: MapResult) -> str:
    """Return the map as CSV: one row per point, in mm and the objective's SI unit."""
    req = result.request
    unit = req.objective.unit
    if result.is_volume:
        coords = "x_mm,y_mm,z_mm"
    else:
        u_name, v_name = req.axes
        coords = f"{u_name}_mm,{v_name}_mm,{req.plane}_mm"
    lines = [
        f"{coords},best_{unit},best_branch,branch_{BRANCHES[req.branch].short}_{unit},"
        f"reachable{_mc_header(result)}"
    ]
    points = result.points_mm()
    for flat, index in enumerate(np.ndindex(result.best.shape)):
        if result.is_volume:
            where = points[flat]
        else:
            where = (result.u_mm[index[0]], result.v_mm[index[1]], req.plane_mm)
        b = int(result.best_branch[index])
        lines.append(
            ",".join(f"{c:.6g}" for c in where)
            + f",{_num(result.best[index])},{BRANCHES[b].short if b >= 0 else ''},"
            f"{_num(result.branch_value[index])},{int(result.reachable[index])}"
            + _mc_cells(result, index)
        )
    return "\n".join(lines) + "\n"


def _nullable(values: NDArray[np.float64]) -> Any:
    """Return nested lists of floats with None where not finite."""
    if values.ndim == 0:
        return float(values) if np.isfinite(values) else None
    return [_nullable(v) for v in values]


def _mc_document(result: MapResult) -> dict[str, Any] | None:
    if result.mc is None:
        return None
    return {
        "samples": result.request.mc_samples,
        "seed": result.request.seed,
        "seed_rule": "point k of the row-major grid uses seed + k",
        "first_std_m": _nullable(result.mc.first_std_m),
        "mc_std_m": _nullable(result.mc.mc_std_m),
        "mc_objective": _nullable(result.mc.mc_objective),
    }


def _volume_points(result: MapResult) -> list[dict[str, Any]]:
    """Return one JSON object per point of a volume, x-major."""
    rows = []
    fixed = BRANCHES[result.request.branch].short
    for flat, (point, index) in enumerate(
        zip(result.points_mm(), np.ndindex(result.best.shape), strict=True)
    ):
        b = int(result.best_branch[index])
        row: dict[str, Any] = {
            "index": flat,
            "x_mm": float(point[0]),
            "y_mm": float(point[1]),
            "z_mm": float(point[2]),
            "best": _nullable(result.best[index]),
            "best_branch": BRANCHES[b].short if b >= 0 else None,
            f"branch_{fixed}": _nullable(result.branch_value[index]),
            "reachable": bool(result.reachable[index]),
        }
        if result.mc is not None:
            row["first_std_m"] = _nullable(result.mc.first_std_m[index])
            row["mc_std_m"] = _nullable(result.mc.mc_std_m[index])
            row["mc_objective"] = _nullable(result.mc.mc_objective[index])
        rows.append(row)
    return rows


def map_document(result: MapResult) -> dict[str, Any]:
    """Return the ``augur map --json`` object (masked values are null).

    A plane has its values as grids [u][v]; a volume as ``points``, one object per point.
    """
    req = result.request
    doc: dict[str, Any] = {
        "robot": req.settings.robot,
        "frame": "DH base frame of the paper's Table 1",
        "objective": {
            "kind": req.objective.kind,
            "label": req.objective.label,
            "unit": req.objective.unit,
        },
        "orientation": req.orientation,
        "fixed_branch": BRANCHES[req.branch].short,
        "notes": list(result.notes),
        "elapsed_s": result.elapsed_s,
        "tasks": result.tasks,
    }
    if result.is_volume:
        assert result.w_mm is not None
        doc["volume"] = {
            "x_mm": result.u_mm.tolist(),
            "y_mm": result.v_mm.tolist(),
            "z_mm": result.w_mm.tolist(),
        }
        doc["points"] = _volume_points(result)
        if result.mc is not None:
            doc["mc"] = {"samples": req.mc_samples, "seed": req.seed}
        return doc
    doc.update(
        {
            "plane": {"axis": req.plane, "value_mm": req.plane_mm},
            "axes": list(req.axes),
            "u_mm": result.u_mm.tolist(),
            "v_mm": result.v_mm.tolist(),
            "best": _nullable(result.best),
            "best_branch": [
                [BRANCHES[b].short if b >= 0 else None for b in row] for row in result.best_branch
            ],
            "branch_value": _nullable(result.branch_value),
            "reachable": result.reachable.tolist(),
            "mc": _mc_document(result),
        }
    )
    return doc


def volume_text(box: tuple[float, ...]) -> str:
    """Return ``x X0:X1, y Y0:Y1, z Z0:Z1`` (mm) of a volume."""
    return ", ".join(
        f"{a} {lo:g}:{hi:g}" for a, lo, hi in zip(PLANE_AXES, box[::2], box[1::2], strict=True)
    )


def figure_of(result: MapResult) -> Any:
    """Return the plotly figure of a map (``app.formats.figures_plan``): heatmaps of a
    plane, coloured points of a volume."""
    from app.formats.figures_plan import map_figure, volume_figure

    req = result.request
    if result.is_volume:
        assert req.volume_mm is not None
        box = volume_text(req.volume_mm)
        return volume_figure(
            result.points_mm(),
            result.best.ravel(),
            result.best_branch.ravel(),
            None if result.mc is None else result.mc.mc_objective.ravel(),
            req.objective,
            f"{req.objective.label} in the volume {box} mm, orientation {req.orientation} "
            f"({req.settings.robot}; unreachable or colliding points not drawn)",
        )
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
