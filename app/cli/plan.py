"""``augur plan``: the least-uncertain configurations that put the end point on a target."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence

import numpy as np

from app.cli.analyze import add_uncertainty_arguments, parse_numbers, settings_from_args
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.workflows.plan import (
    DEFAULT_MC_SAMPLES,
    DEFAULT_RECHECK,
    ORIENTATIONS,
    Planned,
    PlanRequest,
    PlanResult,
    plan_document,
    run_plan,
)
from kinematics.planning import OBJECTIVES, Objective, make_objective

OBJECTIVE_HELP = (
    "trace (rms radial error), max-axis (longest 95 %% semi-axis), volume (95 %% ellipsoid), "
    "direction:DX,DY,DZ (standard uncertainty along a base-frame direction, e.g. the build "
    "direction), target:SX,SY,SZ (the PDF closest to a Gaussian with these standard "
    "deviations in um, by Kullback-Leibler divergence) [trace]"
)


def parse_objective(text: str) -> Objective:
    """Return the objective of ``--objective`` text, or a UsageError naming what is valid."""
    kind, sep, rest = text.partition(":")
    kind = kind.strip()
    if kind not in OBJECTIVES:
        raise UsageError(f"--objective {text!r}: unknown kind; valid: {', '.join(OBJECTIVES)}")
    if kind in ("direction", "target"):
        if not sep:
            raise UsageError(f"--objective {kind} needs three numbers: {kind}:X,Y,Z")
        values = parse_numbers(rest, 3, f"--objective {kind}")
        if kind == "target":
            values = tuple(v * 1e-6 for v in values)
        try:
            return make_objective(kind, values)
        except ValueError as exc:
            raise UsageError(f"--objective: {exc}") from None
    if sep:
        raise UsageError(f"--objective {kind} takes no numbers, got {text!r}")
    return make_objective(kind)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``augur plan``."""
    parser = subparsers.add_parser(
        "plan",
        help=help_of("plan"),
        description=(
            "Search every inverse-kinematics branch of the arm over the stage travel for the "
            "configurations that reach a target point with the least uncertainty (first "
            "order, batched), re-check the best by Monte Carlo with validation (JCGM 101 "
            "section 8) and print them ranked, each with the augur analyze line that "
            "reproduces it. Example: augur plan --target-mm=-500,-200,300 --objective "
            "max-axis"
        ),
    )
    p = parser.add_argument_group("target")
    p.add_argument(
        "--target-mm",
        metavar="X,Y,Z",
        default=None,
        help="end-point target in the DH base frame, mm [the end point of --joints-deg]",
    )
    p.add_argument(
        "--orientation",
        choices=ORIENTATIONS,
        default="vertical",
        help="stage orientation: current keeps that of --joints-deg, vertical points the "
        "stage z axis down along base -z, free-z also frees the rotation about it [vertical]",
    )
    p.add_argument("--objective", default="trace", metavar="KIND[:X,Y,Z]", help=OBJECTIVE_HELP)
    p.add_argument(
        "--floor-mm",
        type=float,
        default=0.0,
        metavar="Z",
        help="floor plane height in the base frame; nothing may go below it [0]",
    )
    add_uncertainty_arguments(parser)
    # Joints and stage are the start configuration only when given.
    parser.set_defaults(joints_deg=None, stage_mm=None)
    s = parser.add_argument_group("search and re-check")
    s.add_argument(
        "--samples",
        type=int,
        default=DEFAULT_MC_SAMPLES,
        metavar="N",
        help=f"Monte Carlo trials of each re-check [{DEFAULT_MC_SAMPLES}]",
    )
    s.add_argument(
        "--recheck",
        type=int,
        default=DEFAULT_RECHECK,
        metavar="K",
        help=f"re-check the best K candidates by Monte Carlo, 0 for none [{DEFAULT_RECHECK}]",
    )
    s.add_argument(
        "--grid", type=int, default=5, metavar="G", help="grid points per stage axis [5]"
    )
    s.add_argument("--seed", type=int, default=None, metavar="S", help="Monte Carlo seed")
    c = parser.add_argument_group("closed loop")
    c.add_argument(
        "--closed-loop",
        action="store_true",
        help="also give each candidate's end-point PDF after the fine-positioning loop "
        "(tracker feedback), beside the open-loop one",
    )
    c.add_argument(
        "--readings", type=int, default=10, metavar="N", help="tracker readings averaged [10]"
    )
    c.add_argument(
        "--tolerance-um", type=float, default=25.0, metavar="UM", help="loop tolerance [25]"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object (SI units)")
    # The method flags of analyze do not apply: first order searches, Monte Carlo checks.
    parser.set_defaults(func=run, method="mc", adaptive=False, validate=True)


def request_from_args(args: argparse.Namespace) -> PlanRequest:
    """Return the checked plan request of parsed flags."""
    start_given = args.joints_deg is not None
    if args.joints_deg is None:
        args.joints_deg = "0,0,0,0,0,0"
    if args.stage_mm is None:
        args.stage_mm = "0,0,0"
    settings = settings_from_args(args)
    target = None
    if args.target_mm is not None:
        x, y, z = parse_numbers(args.target_mm, 3, "--target-mm")
        target = (x, y, z)
    if args.samples < 1:
        raise UsageError(f"--samples is {args.samples}; it must be a positive integer")
    request = PlanRequest(
        settings=settings,
        target_mm=target,
        orientation=args.orientation,
        objective=parse_objective(args.objective),
        floor_mm=args.floor_mm,
        start_given=start_given,
        mc_samples=args.samples,
        recheck=args.recheck,
        grid=args.grid,
        seed=args.seed,
        closed_loop=args.closed_loop,
        readings=args.readings,
        tolerance_um=args.tolerance_um,
    )
    try:
        request.check()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return request


def run(args: argparse.Namespace) -> int:
    """Plan and print."""
    request = request_from_args(args)
    progress = None
    if not args.json and sys.stderr.isatty():

        def progress(message: str) -> None:
            print(f"\r  {message:<60}", end="", file=sys.stderr, flush=True)

    result = run_plan(request, progress=progress)
    if progress is not None:
        print("\r" + " " * 64 + "\r", end="", file=sys.stderr)
    if args.json:
        print(json.dumps(plan_document(result), indent=2))
    else:
        print(format_plan(result))
    return 0


def objective_text(objective: Objective, value: float) -> str:
    """Return an objective value in display units (um, mm^3 or nats)."""
    if objective.unit == "m^3":
        return f"{value * 1e9:.4g} mm^3"
    if objective.unit == "nat":
        return f"{value:.4g} nat"
    return f"{value * 1e6:.4g} um"


def _row(rank: str, p: Planned, objective: Objective) -> str:
    joints = ",".join(f"{v:.2f}" for v in p.joints_deg)
    stage = ",".join(f"{v:.2f}" for v in p.stage_mm)
    std = ",".join(f"{v * 1e6:.1f}" for v in p.std_m)
    semi = ",".join(f"{v * 1e6:.1f}" for v in p.ellipsoid.semi_axes_m)
    source = "" if p.validated is None else (" (MC)" if not p.validated else " (FO, MC ok)")
    return (
        f"{rank:<6}{p.branch:<7}{joints:<49}{stage:<20}"
        f"{objective_text(objective, p.objective) + source:<24}{std:<22}{semi:<22}"
        f"{'yes' if p.feasible else 'NO'}"
    )


def _um(values: np.ndarray) -> str:
    return ",".join(f"{v * 1e6:.1f}" for v in values)


def _improvement_lines(result: PlanResult) -> list[str]:
    lines = []
    others = (("the start configuration", result.start), ("the worst feasible one", result.worst))
    for label, other in others:
        factor = result.improvement_over(other)
        if factor is not None:
            lines.append(f"Improvement of the best over {label}: x{factor:.3g}")
    return lines


def _note_lines(result: PlanResult) -> list[str]:
    lines = [
        f"  {i + 1} ({cand.branch}): {note}"
        for i, cand in enumerate(result.candidates)
        for note in cand.notes
    ]
    if result.start is not None:
        lines += [f"  start: {note}" for note in result.start.notes]
    return lines + [f"note: {n}" for n in result.notes]


def _closed_loop_lines(result: PlanResult) -> list[str]:
    closed = [(i, c) for i, c in enumerate(result.candidates) if c.closed_loop is not None]
    if not closed:
        return []
    req = result.request
    lines = [
        "",
        f"After the fine-positioning loop ({req.readings} tracker readings averaged, "
        f"tolerance {req.tolerance_um:g} um), first order: std x,y,z and 95 % semi-axes",
    ]
    for i, cand in closed:
        assert cand.closed_loop is not None
        _, ell = cand.closed_loop.ellipsoids()
        std = np.sqrt(np.diag(cand.closed_loop.closed_cov_m2))
        lines.append(
            f"  {i + 1} ({cand.branch}): open loop {_um(cand.std_m)} um -> closed loop "
            f"{_um(std)} um; semi-axes {_um(ell.semi_axes_m)} um"
        )
    return lines


def format_plan(result: PlanResult) -> str:
    """Return the ranked table, improvement factors, notes and analyze lines."""
    req = result.request
    obj = req.objective
    target = ", ".join(f"{v * 1e3:.3f}" for v in result.target_m)
    lines = [
        f"augur plan: {req.settings.robot}, target ({target}) mm, orientation "
        f"{req.orientation}, objective {obj.kind} = {obj.label}  ({result.elapsed_s:.3g} s, "
        f"{result.evaluated} configurations in first order)",
        "Ranked by first order (FO); where Monte Carlo does not validate it (JCGM 101 "
        "section 8) by the Monte Carlo figure (MC).",
        "",
        f"{'rank':<6}{'branch':<7}{'joints [deg]':<49}{'stage [mm]':<20}{'objective':<24}"
        f"{'std x,y,z [um]':<22}{'95 % semi-axes [um]':<22}feasible",
    ]
    for i, cand in enumerate(result.candidates):
        lines.append(_row(str(i + 1), cand, obj))
    if result.start is not None:
        lines.append(_row("start", result.start, obj))
    if result.worst is not None:
        lines.append(_row("worst", result.worst, obj))
    lines.append("")
    lines += _improvement_lines(result)
    lines += _note_lines(result)
    lines += _closed_loop_lines(result)
    lines.append("")
    lines.append("Reproduce a candidate with augur analyze:")
    for i, cand in enumerate(result.candidates):
        lines.append(f"  {i + 1}: {cand.analyze_command}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``augur plan`` alone (for tests)."""
    from app.cli import main as cli_main

    return cli_main(["plan", *(argv or [])])


def bench_planning() -> None:
    """Print the planner's speed figures (``augur bench``), with a baseline run alongside.

    Targets (issue 13): batched first order >= 1e5 configurations per second, one plan
    with default settings within 1 s, a 60 x 60 map within 10 s. Reported, never asserted.
    """
    import statistics as pystats
    import time

    from app.formats.request import AnalysisSettings
    from app.workflows.workspace import DEFAULT_EXTENT_MM, MapRequest, run_map
    from kinematics.chain import build_chain, end_jacobian
    from kinematics.planning import (
        covariances,
        end_point_jacobians,
        make_objective,
        objective_values,
    )

    def median(fn: object, repeats: int) -> float:
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()  # type: ignore[operator]
            times.append(time.perf_counter() - t)
        return pystats.median(times)

    settings = AnalysisSettings()
    robot = settings.to_robot()
    cov_x = settings.to_inputs(robot).cov()
    objective = make_objective("max-axis")
    rng = np.random.default_rng(0)
    n = 200_000
    x = np.c_[rng.uniform(-3.0, 3.0, (n, 6)), rng.uniform(0.0, 0.0508, (n, 3))]
    chain = build_chain(robot)
    data = chain.new_data()

    def batched() -> object:
        _, jac = end_point_jacobians(robot, x)
        return objective_values(objective, covariances(jac, cov_x))

    def loop() -> object:
        return [
            objective_values(objective, (j := end_jacobian(chain, data, xi)[:3]) @ cov_x @ j.T)
            for xi in x[:2000]
        ]

    batched()
    t_batch = median(batched, 3) / n
    t_loop = median(loop, 3) / 2000
    print("\nplanning (augur plan, augur map)")
    print(f"  first order, pinocchio loop      {1 / t_loop:12.0f} configurations/s   (baseline)")
    print(
        f"  first order, augur batched       {1 / t_batch:12.0f} configurations/s   "
        f"{t_loop / t_batch:6.1f} x loop   (target >= 100000/s)"
    )
    request = PlanRequest(
        settings=settings,
        target_mm=(-500.0, -200.0, 300.0),
        orientation="vertical",
        objective=make_objective("trace"),
        seed=1,
    )
    run_plan(request)
    search_only = dataclasses.replace(request, recheck=0)
    t_search = median(lambda: run_plan(search_only), 3)
    t_plan = median(lambda: run_plan(request), 3)
    print(f"  plan, search of every branch     {t_search:9.3f} s")
    print(
        f"  plan, default settings           {t_plan:9.3f} s    (search + {request.recheck} "
        f"Monte Carlo re-checks of {request.mc_samples} trials; target < 1 s)"
    )
    map_request = MapRequest(
        settings=settings,
        plane="z",
        plane_mm=300.0,
        extent_mm=DEFAULT_EXTENT_MM,
        grid=60,
        objective=make_objective("trace"),
    )
    t_map = median(lambda: run_map(map_request), 1)
    print(f"  map 60 x 60, one process         {t_map:9.3f} s    (target < 10 s)")
