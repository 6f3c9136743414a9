"""``augur map``: the best objective over a plane or a volume of target points (plotly, CSV)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from app.cli.analyze import add_uncertainty_arguments, parse_numbers, settings_from_args
from app.cli.arguments import write_figure_html
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.cli.plan import OBJECTIVE_HELP, parse_objective
from app.workflows.options import ORIENTATIONS
from app.workflows.workspace import (
    DEFAULT_EXTENT_MM,
    PLANE_AXES,
    MapRequest,
    MapResult,
    figure_of,
    map_csv,
    map_document,
    run_map,
    volume_text,
)
from kinematics.ik import BRANCHES

PLANE_GRID = 60
VOLUME_GRID = 10


def parse_plane(text: str) -> tuple[str, float]:
    """Return (axis, mm) of ``--plane z=MM``, or a UsageError."""
    axis, sep, value = text.partition("=")
    axis = axis.strip().lower()
    if not sep or axis not in PLANE_AXES:
        raise UsageError(f"--plane {text!r}: expected x=MM, y=MM or z=MM, e.g. z=300")
    return axis, parse_numbers(value, 1, "--plane")[0]


def parse_volume(text: str) -> tuple[float, float, float, float, float, float]:
    """Return (x0, x1, y0, y1, z0, z1) mm of ``--volume X0:X1,Y0:Y1,Z0:Z1``, or a UsageError."""
    example = "expected X0:X1,Y0:Y1,Z0:Z1 in mm, e.g. -600:0,-400:200,100:500"
    ranges = text.split(",")
    if len(ranges) != 3 or any(r.count(":") != 1 for r in ranges):
        raise UsageError(f"--volume {text!r}: {example}")
    values: list[float] = []
    for r in ranges:
        for part in r.split(":"):
            try:
                values.append(float(part))
            except ValueError:
                raise UsageError(
                    f"--volume {text!r}: {part!r} is not a number; {example}"
                ) from None
    x0, x1, y0, y1, z0, z1 = values
    return x0, x1, y0, y1, z0, z1


def parse_branch(text: str) -> int:
    """Return a branch index from ``0``-``7`` or a tag such as ``L-U-N``."""
    tags = {b.short: b.index for b in BRANCHES}
    if text.upper() in tags:
        return tags[text.upper()]
    if text.isdigit() and 0 <= int(text) < 8:
        return int(text)
    raise UsageError(f"--branch {text!r}: valid: 0 to 7 or {', '.join(tags)}")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``augur map``."""
    parser = subparsers.add_parser(
        "map",
        help=help_of("map"),
        description=(
            "Map the planner's objective over a plane or a volume of target points: at each "
            "point the best over every IK branch and the stage travel, and the value on one "
            "fixed branch; unreachable or colliding points are blank. Batched first order, "
            "with --mc-samples a Monte Carlo analysis of each point's best configuration; "
            "large maps run on dask (--workers N, or --scheduler ADDRESS). Examples: augur "
            "map --plane z=300 --grid 60 --out map.html; augur map "
            "--volume=-600:0,-400:200,100:500 --grid 8 --mc-samples 10000 --workers 2 --csv v.csv"
        ),
    )
    g = parser.add_argument_group("map")
    where = g.add_mutually_exclusive_group(required=True)
    where.add_argument("--plane", metavar="AXIS=MM", help="x=MM, y=MM or z=MM")
    where.add_argument(
        "--volume",
        metavar="X0:X1,Y0:Y1,Z0:Z1",
        help="a box in mm (DH base frame) of --grid points per axis, instead of a plane "
        "(write --volume=-600:0,... when it starts with a minus)",
    )
    g.add_argument(
        "--extent",
        default=",".join(f"{v:g}" for v in DEFAULT_EXTENT_MM),
        metavar="U0,U1,V0,V1",
        help="ranges of the two other coordinates in mm (for z=MM: x then y) "
        f"[{','.join(f'{v:g}' for v in DEFAULT_EXTENT_MM)}]",
    )
    g.add_argument(
        "--grid",
        type=int,
        default=None,
        metavar="G",
        help=f"points per side [{PLANE_GRID}; a volume {VOLUME_GRID} per axis]",
    )
    g.add_argument("--objective", default="trace", metavar="KIND[:X,Y,Z]", help=OBJECTIVE_HELP)
    g.add_argument(
        "--orientation",
        choices=ORIENTATIONS,
        default="vertical",
        help="stage orientation as in augur plan [vertical]",
    )
    g.add_argument(
        "--branch", default="0", metavar="B", help="fixed branch mapped beside the best [0]"
    )
    g.add_argument("--floor-mm", type=float, default=0.0, metavar="Z", help="floor plane [0]")
    g.add_argument(
        "--stage-grid", type=int, default=3, metavar="S", help="stage points per axis [3]"
    )
    g.add_argument(
        "--mc-samples",
        type=int,
        default=0,
        metavar="M",
        help="Monte Carlo trials per point at its best configuration, beside first order [0]",
    )
    g.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="S",
        help="seed of point 0's Monte Carlo, point k uses S + k (drawn and printed if not given)",
    )
    add_uncertainty_arguments(parser)
    o = parser.add_argument_group("output and cluster")
    o.add_argument("--out", default=None, metavar="FILE.html", help="plotly heatmap (and .png)")
    o.add_argument("--csv", default=None, metavar="FILE.csv", help="one row per point")
    o.add_argument("--json", action="store_true", help="print one JSON object")
    c = o.add_mutually_exclusive_group()
    c.add_argument(
        "--scheduler", default=None, metavar="ADDRESS", help="dask scheduler, e.g. tcp://h:8786"
    )
    c.add_argument(
        "--workers", type=int, default=None, metavar="N", help="start a local dask cluster"
    )
    parser.set_defaults(func=run, method="linear", samples=2000, adaptive=False, validate=False)


def request_from_args(args: argparse.Namespace) -> MapRequest:
    """Return the checked map request of parsed flags."""
    volume = None if args.volume is None else parse_volume(args.volume)
    axis, value = ("z", 0.0) if volume is not None else parse_plane(args.plane)
    u0, u1, v0, v1 = parse_numbers(args.extent, 4, "--extent")
    grid = args.grid if args.grid is not None else PLANE_GRID if volume is None else VOLUME_GRID
    request = MapRequest(
        settings=settings_from_args(args),
        plane=axis,
        plane_mm=value,
        extent_mm=(u0, u1, v0, v1),
        grid=grid,
        objective=parse_objective(args.objective),
        orientation=args.orientation,
        branch=parse_branch(args.branch),
        floor_mm=args.floor_mm,
        stage_grid=args.stage_grid,
        volume_mm=volume,
        mc_samples=args.mc_samples,
        seed=args.seed,
    )
    try:
        request.check()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.workers is not None and not 1 <= args.workers <= 64:
        raise UsageError(f"--workers is {args.workers}; use 1 to 64")
    return request


@contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """Yield a dask ``Client`` (a scheduler's, or a local cluster on 127.0.0.1), or None."""
    if scheduler is None and workers is None:
        yield None
        return
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    # No dashboard; the scheduler's HTTP routes (health, metrics) still listen, on a free
    # port rather than dask's 8787, which a lab's own dask dashboard may hold.
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
    )
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def write_outputs(result: MapResult, out: str | None, csv: str | None) -> list[str]:
    """Write the HTML (and PNG where static export works) and CSV; return lines to print."""
    lines = []
    if out is not None:
        from app.formats.export import write_png

        path = Path(out)
        fig = figure_of(result)
        write_figure_html(fig, path, "--out")
        lines.append(f"map written to {path}")
        png = path.with_suffix(".png")
        try:
            write_png(fig.update_layout(width=1400, height=650), png)
            lines.append(f"map written to {png}")
        except Exception as exc:  # kaleido raises its own types when Chrome is missing
            lines.append(f"{png} not written (static export unavailable: {exc})")
    if csv is not None:
        Path(csv).write_text(map_csv(result), encoding="utf-8")
        lines.append(f"map written to {csv}")
    return lines


def run(args: argparse.Namespace) -> int:
    """Map and write."""
    request = request_from_args(args)
    progress = None
    if not args.json and sys.stderr.isatty():

        def progress(done: int, total: int) -> None:
            print(f"\r  map: {done}/{total} tasks", end="", file=sys.stderr, flush=True)

    with dask_client(args.scheduler, args.workers) as client:
        result = run_map(request, client=client, progress=progress)
    if progress is not None:
        print(file=sys.stderr)
    written = write_outputs(result, args.out, args.csv)
    if args.json:
        print(json.dumps(map_document(result)))
        return 0
    finite = result.best[np.isfinite(result.best)]
    masked = result.best.size - finite.size
    where = (
        f"volume {volume_text(request.volume_mm)} mm"
        if request.volume_mm is not None
        else f"{request.plane} = {request.plane_mm:g} mm"
    )
    points = " x ".join([str(request.grid)] * result.best.ndim)
    print(
        f"augur map: {request.settings.robot}, {where}, {points} points in {result.tasks} "
        f"task(s), {result.elapsed_s:.3g} s; {masked} masked (unreachable or colliding)"
    )
    if finite.size:
        from app.cli.plan import objective_text

        low = objective_text(request.objective, float(finite.min()))
        high = objective_text(request.objective, float(finite.max()))
        print(f"  {request.objective.label}: best {low}, worst {high}")
    for line in [*_mc_lines(result), *result.notes, *written]:
        print(f"  {line}")
    return 0


def _mc_lines(result: MapResult) -> list[str]:
    """Return the summary of the Monte Carlo analysis per point (none without it)."""
    if result.mc is None:
        return []
    req = result.request
    ok = np.isfinite(result.mc.mc_objective)
    lines = [
        f"Monte Carlo per point: {req.mc_samples} trials at each best configuration, "
        f"seed {req.seed} (point k: seed + k), {int(ok.sum())} point(s)"
    ]
    if np.any(ok):
        ratio = result.mc.mc_objective[ok] / result.best[ok]
        lines.append(f"Monte Carlo / first order objective: {ratio.min():.4f} to {ratio.max():.4f}")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``augur map`` alone (for tests)."""
    from app.cli import main as cli_main

    return cli_main(["map", *(argv or [])])
