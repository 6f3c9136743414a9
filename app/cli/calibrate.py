"""``augur calibrate``: identify the arm's geometry from laser-tracker pairs, and check it.

- ``plan --count 40 [--floor-mm Z] --out POSES.csv``: feasible, collision-free poses that
  maximise identifiability (D-optimal), as a pose list the lab can run.
- ``collect POSES.csv --backend sim|live [--allow-motion] --out PAIRS.csv``: run the pose
  list and record the pairs (simulated tracker, or a tracker export matched by id).
- ``join REACHED.csv EXPORT.csv --out PAIRS.csv``: the poses a live run reached, paired
  by id with the tracker software's export.
- ``fit PAIRS.csv --params offsets,geometry,mounting --out CALIB.toml [--json]``: the
  identification and the budget file it leaves.
- ``validate PAIRS.csv --budget CALIB.toml [--folds K | --held-out]``: coverage of the
  predicted 95 % ellipsoids, nominal and calibrated side by side.
- ``simulate --out PAIRS.csv --truth TRUTH.json``: pairs from a machine with a random true
  geometry, to try the above.

The maths is ``kinematics.calibration``; ``docs/calibration.md`` explains it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.formats.calibration import coverage_document, fit_document
from app.formats.units import M_TO_UM
from app.workflows.calibrate import PosePlan, TrackerSpec, Validation
from hardware.base import Backend, BackendError
from hardware.tracker import Tracker
from kinematics.calibration import (
    DEFAULT_MAX_CONDITION,
    SIGMA_SOURCES,
    CalibrationFit,
    Coverage,
    parameter_set,
)
from kinematics.model import AugmentedRobot
from kinematics.parameters import SI_UNITS
from kinematics.robots import ROBOT_NAMES
from kinematics.tracker_compare import AT960_MPE_CONSTANT_M, AT960_MPE_PER_M, MPE_READINGS


def _check_outputs(force: bool, *paths: str | None) -> None:
    for path in paths:
        if path and Path(path).exists() and not force:
            raise UsageError(f"{path} exists; pass --force to overwrite it")


def _tracker_spec(args: argparse.Namespace) -> TrackerSpec:
    for flag, value in (
        ("--tracker-mpe-um", args.tracker_mpe_um),
        ("--tracker-mpe-um-per-m", args.tracker_mpe_um_per_m),
    ):
        if not (math.isfinite(value) and 0.0 < value <= 1000.0):
            raise UsageError(f"{flag} must be in (0, 1000] um, got {value}")
    return TrackerSpec(
        args.tracker_mpe_um * 1e-6, args.tracker_mpe_um_per_m * 1e-6, args.mpe_reading
    )


def _params(text: str) -> tuple[str, ...]:
    try:
        return parameter_set(text.split(","))
    except ValueError as exc:
        raise UsageError(f"--params: {exc}") from None


def _max_condition(value: float) -> float:
    if not (math.isfinite(value) and value > 1.0):
        raise UsageError(f"--max-condition must be a number > 1, got {value}")
    return value


def _robot(name: str) -> AugmentedRobot:
    from kinematics.model import make_robot

    return make_robot(name)


# --- fit ----------------------------------------------------------------------------------


def _display(name: str, value_si: float, sign: str = "+") -> str:
    """Return a value in the unit people read: um for lengths, arcsec for angles, ppm."""
    unit = SI_UNITS[name]
    if unit == "m":
        return f"{value_si * 1e6:{sign}10.2f} um"
    if unit == "rad":
        return f"{math.degrees(value_si) * 3600:{sign}10.2f} arcsec"
    return f"{value_si * 1e6:{sign}10.2f} ppm"


def fit_report(fit: CalibrationFit, source: str) -> str:
    """Return the human-readable report of ``augur calibrate fit``."""
    ident = fit.identifiability
    u_rms = float(np.sqrt(np.mean(fit.data.u_m**2)))
    lines = [
        f"{source}: {fit.data.count} poses; {len(fit.names)} parameters and the tracker "
        f"transform identified ({fit.iterations} Levenberg-Marquardt evaluations)",
        f"condition number {ident.condition_number:.4g} (column-scaled Jacobian), "
        f"observability index O1 {ident.observability_index:.3g}",
        f"RMS residual {fit.rms_before_m * M_TO_UM:.2f} um before (nominal model, tracker "
        f"registered), {fit.rms_after_m * M_TO_UM:.2f} um after",
        f"tracker u {u_rms * M_TO_UM:.2f} um per coordinate (RMS over the poses); residual "
        f"scatter / u = {fit.variance_factor:.3f} (variance factor, {fit.dof} dof); "
        f"covariance scaled by {fit.sigma_scale:.3f} ({fit.sigma_source})",
        "",
        f"{'parameter':<10} {'value':>17} {'std':>17}",
    ]
    for name, value, std in zip(fit.names, fit.values, fit.std, strict=True):
        lines.append(f"{name:<10} {_display(name, value):>17} {_display(name, std, ''):>17}")
    if ident.fixed:
        lines += ["", "fixed at nominal (the poses cannot determine them):"]
        lines += [f"  {f.name}: {f.reason}" for f in ident.fixed]
    lines += ["", f"{'pose':>8} {'before (um)':>12} {'after (um)':>11} {'normalised':>11}"]
    before = np.linalg.norm(fit.residuals_before_m, axis=1) * M_TO_UM
    after = np.linalg.norm(fit.residuals_after_m, axis=1) * M_TO_UM
    worst = np.abs(fit.normalised_residuals).max(axis=1)
    for i, name in enumerate(fit.data.ids):
        flag = "  OUTLIER" if i in fit.outliers else ""
        lines.append(f"{name:>8} {before[i]:>12.2f} {after[i]:>11.2f} {worst[i]:>11.2f}{flag}")
    outliers = ", ".join(fit.data.ids[i] for i in fit.outliers) or "none"
    lines += ["", f"outliers (normalised residual > 4): {outliers}"]
    return "\n".join(lines)


def run_fit(args: argparse.Namespace) -> int:
    """Identify the chosen parameters from a pairs file and write the budget."""
    from app.formats.calibration import write_fit_budget
    from app.formats.tracker import write_transform
    from app.workflows.calibrate import load_pairs
    from kinematics.calibration import fit_calibration

    _check_outputs(args.force, args.out, args.transform_out)
    names = _params(args.params)
    robot = _robot(args.robot)
    data = load_pairs(robot, args.pairs, _tracker_spec(args))
    fit = fit_calibration(
        robot,
        data,
        names,
        max_condition=_max_condition(args.max_condition),
        sigma_source=args.sigma_source,
    )
    if args.out:
        write_fit_budget(fit, args.out, str(args.pairs), force=args.force)
    if args.transform_out:
        write_transform(
            args.transform_out, fit.tracker2base, force=args.force, source=f"calibrate {args.pairs}"
        )
    if args.json:
        print(json.dumps(fit_document(fit, source=str(args.pairs), robot=args.robot), indent=2))
    else:
        print(fit_report(fit, str(args.pairs)))
        for path in (args.out, args.transform_out):
            if path:
                print(f"wrote {path}")
    return 0


# --- validate -----------------------------------------------------------------------------


def _coverage_line(label: str, coverage: Coverage) -> str:
    low, high = coverage.fraction_interval_95
    rms = float(np.sqrt(np.mean(np.sum(coverage.errors_m**2, axis=1)))) * M_TO_UM
    verdict = "consistent with" if low <= 0.95 <= high else "NOT consistent with"
    return (
        f"{label:<11} {int(coverage.inside_95.sum()):>4}/{coverage.inside_95.size:<4} "
        f"{coverage.fraction_inside_95:>7.1%}  [{low:.1%}, {high:.1%}]  {rms:>9.1f}   "
        f"{verdict} 95 %"
    )


def validation_report(result: Validation, source: str) -> str:
    """Return the human-readable report of ``augur calibrate validate``."""
    how = (
        f"{result.folds}-fold: each pose predicted by a fit to the other folds"
        if result.mode == "k-fold"
        else "held-out poses: the budget's model predicts them, tracker registered leave-one-out"
    )
    return "\n".join(
        [
            f"{source}: {result.calibrated.inside_95.size} poses; {how}",
            f"calibrated parameters: {', '.join(result.names)}",
            "",
            f"{'model':<11} {'inside 95 %':>9} {'share':>7}  {'Clopper-Pearson 95 %':<18} "
            f"{'RMS (um)':>9}",
            _coverage_line("nominal", result.nominal),
            _coverage_line("calibrated", result.calibrated),
        ]
    )


def run_validate(args: argparse.Namespace) -> int:
    """Validate a calibration budget on pairs: nominal and calibrated coverage."""
    from app.formats.budget import read_budget
    from app.workflows.calibrate import load_pairs, validate

    robot = _robot(args.robot)
    budget = read_budget(args.budget)
    data = load_pairs(robot, args.pairs, _tracker_spec(args))
    if not args.held_out and not 2 <= args.folds <= data.count:
        raise UsageError(f"--folds must be in [2, {data.count}] (the poses), got {args.folds}")
    result = validate(
        robot,
        data,
        budget,
        folds=args.folds,
        held_out=args.held_out,
        seed=args.seed,
        max_condition=_max_condition(args.max_condition),
    )
    if args.json:
        doc: dict[str, Any] = {
            "mode": result.mode,
            "folds": result.folds,
            "parameters": list(result.names),
            "ids": list(data.ids),
            "nominal": coverage_document(result.nominal),
            "calibrated": coverage_document(result.calibrated),
        }
        print(json.dumps(doc, indent=2))
    else:
        print(validation_report(result, str(args.pairs)))
    return 0


# --- simulate -----------------------------------------------------------------------------


def run_simulate(args: argparse.Namespace) -> int:
    """Write pairs of a simulated machine with a random true geometry, and the truth."""
    from app.formats.tracker import read_poses, read_transform
    from app.workflows.calibrate import random_poses, simulate
    from hardware.tracker import DEFAULT_TRACKER2BASE

    _check_outputs(args.force, args.out, args.truth)
    if not (math.isfinite(args.noise_scale) and 0.0 <= args.noise_scale <= 100.0):
        raise UsageError(f"--noise-scale must be in [0, 100], got {args.noise_scale}")
    robot = _robot(args.robot)
    rng = np.random.default_rng(args.seed)
    if args.poses:
        poses, _ = read_poses(args.poses)
    else:
        if not 3 <= args.count <= 10_000:
            raise UsageError(f"--count must be in [3, 10000], got {args.count}")
        poses = random_poses(robot, args.count, rng)
    transform = read_transform(args.transform) if args.transform else DEFAULT_TRACKER2BASE
    simulate(
        robot,
        poses,
        _params(args.params),
        args.out,
        args.truth,
        rng,
        tracker2base=transform,
        noise_scale=args.noise_scale,
        length_sigma_m=args.length_sigma_mm * 1e-3,
        angle_sigma_rad=math.radians(args.angle_sigma_deg),
        force=args.force,
    )
    print(f"wrote {len(poses)} simulated pairs to {args.out} and the true geometry to {args.truth}")
    return 0


# --- plan, collect, join ------------------------------------------------------------------


def plan_report(plan: PosePlan, count: int) -> str:
    """Return the human-readable summary of ``augur calibrate plan``."""
    chosen, base = plan.identifiability, plan.baseline
    vias = sum(1 for name in plan.ids if name.startswith("V"))
    lines = [
        f"{count} D-optimal poses from {plan.pool} feasible candidates ({plan.drawn} drawn; "
        "the rest outside the limits, in collision or below the floor)"
        + (f", plus {vias} via pose(s) for collision-free moves" if vias else ""),
        f"{'':<22} {'condition number':>17} {'O1':>9}",
        f"{'chosen':<22} {chosen.condition_number:>17.4g} {chosen.observability_index:>9.4g}",
        f"{f'{count} random feasible':<22} {base.condition_number:>17.4g} "
        f"{base.observability_index:>9.4g}",
        f"identifiable: {', '.join(n for n in chosen.free if not n.startswith('tracker_'))}",
    ]
    lines += [f"fixed: {f.name}: {f.reason}" for f in chosen.fixed]
    if plan.blocked_legs:
        lines.append(
            f"warning: {len(plan.blocked_legs)} leg(s) have no collision-free straight move; "
            "collect will refuse them"
        )
    return "\n".join(lines)


def run_plan(args: argparse.Namespace) -> int:
    """Choose feasible poses that maximise identifiability and write the pose list."""
    from app.formats.tracker import read_transform, write_poses
    from app.workflows.calibrate import plan_poses
    from hardware.tracker import DEFAULT_TRACKER2BASE

    _check_outputs(args.force, args.out)
    if not 3 <= args.count <= 1000:
        raise UsageError(f"--count must be in [3, 1000], got {args.count}")
    if not (math.isfinite(args.floor_mm) and -2000.0 <= args.floor_mm <= 500.0):
        raise UsageError(f"--floor-mm must be in [-2000, 500] mm, got {args.floor_mm}")
    if not max(args.count, 100) <= args.pool <= 20_000:
        raise UsageError(f"--pool must be in [max(count, 100), 20000], got {args.pool}")
    transform = read_transform(args.transform) if args.transform else DEFAULT_TRACKER2BASE
    plan = plan_poses(
        _robot(args.robot),
        args.count,
        np.random.default_rng(args.seed),
        names=_params(args.params),
        floor_z_m=args.floor_mm * 1e-3,
        pool=args.pool,
        tracker2base=transform,
        tracker=_tracker_spec(args),
        max_condition=_max_condition(args.max_condition),
    )
    write_poses(args.out, plan.poses, plan.ids, force=args.force)
    print(plan_report(plan, args.count))
    print(f"wrote {len(plan.ids)} poses to {args.out}")
    return 0


def _print_pose(index: int, total: int, name: str) -> None:
    print(f"pose {index + 1}/{total} ({name}) reached and read", file=sys.stderr)


def _sim_tracker(args: argparse.Namespace, robot: AugmentedRobot, backend: Backend) -> Tracker:
    """Return the simulated tracker watching a machine with the truth file's geometry."""
    from app.formats.calibration import read_truth, write_truth
    from hardware.tracker import (
        DEFAULT_TRACKER2BASE,
        SimulatedTracker,
        backend_pose_source,
        draw_true_geometry,
    )
    from kinematics.parameters import apply_deviations

    if Path(args.truth).exists():
        truth, transform = read_truth(args.truth)
    else:
        rng = np.random.default_rng(args.seed)
        truth = draw_true_geometry(_params("offsets,geometry,mounting"), rng)
        transform = DEFAULT_TRACKER2BASE
        write_truth(args.truth, truth, transform)
        print(f"drew a true geometry into {args.truth}", file=sys.stderr)
    return SimulatedTracker(
        apply_deviations(robot, truth),
        backend_pose_source(backend),
        transform,
        realtime=False,
        seed=None if args.seed is None else args.seed + 1,
    )


def run_collect(args: argparse.Namespace) -> int:
    """Run a pose list on the machine and record the pairs (or the poses reached)."""
    from app.cli.encoders import open_backend_from_args
    from app.formats.tracker import read_poses, write_pairs, write_poses
    from app.workflows.calibrate import check_route, collect, collision_checker

    _check_outputs(args.force, args.out)
    if args.backend == "live" and not args.allow_motion:
        raise UsageError("augur calibrate collect moves the machine: pass --allow-motion")
    if args.backend == "sim" and not args.truth:
        raise UsageError("--backend sim needs --truth TRUTH.json (read, or drawn and written)")
    if not 1 <= args.readings <= 1000:
        raise UsageError(f"--readings must be in [1, 1000], got {args.readings}")
    robot = _robot(args.robot)
    poses, rows = read_poses(args.poses)
    ids = rows.ids or tuple(f"P{i + 1}" for i in range(len(poses)))
    checker = collision_checker(robot, args.floor_mm * 1e-3)
    backend = open_backend_from_args(args, allow_motion=True)
    try:
        from hardware.sim import SimulatedBackend

        if isinstance(backend, SimulatedBackend):
            # The simulation moves nothing real: start it at the first pose of the list
            # and move at the UR5's and the stages' top speeds.
            backend.set_pose(poses[0, :6], poses[0, 6:])
            backend.joint_speed_rad_s, backend.stage_speed_m_s = 3.0, 0.1
        state = backend.state()
        if state.joints_rad is None or state.stage_m is None:
            raise UsageError(f"{backend.name}: no joint or stage reading; is it connected?")
        check_route(robot, checker, np.r_[state.joints_rad, state.stage_m], poses, ids)
        tracker = _sim_tracker(args, robot, backend) if args.backend == "sim" else None
        try:
            run = collect(
                backend, poses, ids, tracker=tracker, readings=args.readings, on_pose=_print_pose
            )
        except BackendError as exc:
            raise UsageError(str(exc)) from exc
    finally:
        backend.close()
    if run.points_tracker_m is not None:
        write_pairs(
            args.out, run.points_tracker_m, run.reached, ids=list(run.ids), force=args.force
        )
        print(f"wrote {len(run.ids)} pairs to {args.out}")
    else:
        write_poses(args.out, run.reached, run.ids, force=args.force)
        print(
            f"wrote the {len(run.ids)} poses reached to {args.out}; join them with the "
            "tracker's export: augur calibrate join"
        )
    return 0


def run_join(args: argparse.Namespace) -> int:
    """Join the poses reached with the tracker's export (by id) into a pairs file."""
    from app.formats.tracker import read_measurements, read_poses, write_pairs
    from app.workflows.calibrate import join_export

    _check_outputs(args.force, args.out)
    reached, rows = read_poses(args.reached)
    export = read_measurements(args.export)
    if export.ids is None or rows.ids is None:
        raise UsageError("join needs an id column in both files (the pose names)")
    points, poses, ids = join_export(rows.ids, reached, export.ids, export.points_tracker_m)
    write_pairs(args.out, points, poses, ids=list(ids), force=args.force)
    print(f"wrote {len(ids)} pairs to {args.out}")
    return 0


def _register_plan(actions: argparse._SubParsersAction) -> None:
    plan = actions.add_parser(
        "plan",
        help="choose feasible poses that maximise identifiability",
        description="D-optimal choice (log det of the identification information) among "
        "random poses inside the joint limits and stage travel, free of self-collision "
        "and above the floor; ordered so that each straight joint move is collision-free "
        "(via poses inserted where needed). Writes a pose list the lab can run.",
    )
    plan.add_argument("--count", type=int, default=40, metavar="N", help="poses to choose [40]")
    plan.add_argument("--out", required=True, metavar="POSES.csv", help="pose list to write")
    plan.add_argument(
        "--floor-mm",
        type=float,
        default=0.0,
        metavar="Z",
        help="floor height in the base frame [0]",
    )
    plan.add_argument(
        "--pool",
        type=int,
        default=2000,
        metavar="N",
        help="feasible candidates to choose from [2000]",
    )
    plan.add_argument("--transform", metavar="TRANSFORM.json", help="where the tracker stands")
    plan.add_argument("--seed", type=int, default=None, help="random seed")
    _add_identification(plan)
    _add_common(plan)
    plan.set_defaults(func=run_plan)


def _register_collect(actions: argparse._SubParsersAction) -> None:
    from hardware.config import add_hardware_arguments

    col = actions.add_parser(
        "collect",
        help="run a pose list and record the pairs",
        description="Checks every pose and every straight joint move for collision first, "
        "then moves to each pose, waits until the machine stands still and records the "
        "joint and stage readings. --backend sim: a simulated tracker watching a machine "
        "with the --truth geometry writes pairs. --backend live (needs --allow-motion): "
        "writes the poses reached; join them with the tracker's export (augur calibrate join).",
    )
    col.add_argument("poses", metavar="POSES.csv", help="pose list (augur calibrate plan)")
    col.add_argument(
        "--out", required=True, metavar="FILE.csv", help="pairs (sim) or poses reached (live)"
    )
    col.add_argument("--backend", choices=("sim", "live"), default="sim", help="[sim]")
    col.add_argument(
        "--allow-motion", action="store_true", help="live: allow this command to move the machine"
    )
    col.add_argument(
        "--truth", metavar="TRUTH.json", help="sim: the machine's true geometry (drawn if absent)"
    )
    col.add_argument(
        "--readings",
        type=int,
        default=10,
        metavar="N",
        help="sim: tracker readings averaged per pose [10]",
    )
    col.add_argument("--floor-mm", type=float, default=0.0, metavar="Z", help="floor height [0]")
    col.add_argument("--seed", type=int, default=None, help="seed of the simulation")
    _add_common(col, tracker=False)
    add_hardware_arguments(col)
    col.set_defaults(func=run_collect)


def _register_join(actions: argparse._SubParsersAction) -> None:
    join = actions.add_parser(
        "join",
        help="pair the poses reached with the tracker's export, by id",
        description="Pairs file from the poses a live collect reached and the tracker "
        "software's export of the same points (x_mm,y_mm,z_mm,id in the tracker frame).",
    )
    join.add_argument(
        "reached", metavar="REACHED.csv", help="augur calibrate collect --backend live"
    )
    join.add_argument("export", metavar="EXPORT.csv", help="tracker export, one point per pose id")
    join.add_argument("--out", required=True, metavar="PAIRS.csv", help="pairs to write")
    join.add_argument("--force", action="store_true", help="overwrite an existing --out")
    join.set_defaults(func=run_join)


# --- parser -------------------------------------------------------------------------------


def _add_common(parser: argparse.ArgumentParser, tracker: bool = True) -> None:
    parser.add_argument("--robot", choices=ROBOT_NAMES, default="ur5", help="arm model [ur5]")
    parser.add_argument("--force", action="store_true", help="overwrite existing output files")
    if not tracker:
        return
    g = parser.add_argument_group("tracker uncertainty (as augur tracker compare)")
    g.add_argument(
        "--tracker-mpe-um",
        type=float,
        default=AT960_MPE_CONSTANT_M * 1e6,
        metavar="UM",
        help="tracker MPE constant term in um [15, AT960]",
    )
    g.add_argument(
        "--tracker-mpe-um-per-m",
        type=float,
        default=AT960_MPE_PER_M * 1e6,
        metavar="UM",
        help="tracker MPE distance term in um/m [6, AT960]",
    )
    g.add_argument(
        "--mpe-reading",
        choices=MPE_READINGS,
        default="rectangular",
        help="MPE as a rectangular bound, u = MPE/sqrt(3) (default), or k = 2, u = MPE/2",
    )


def _add_identification(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params",
        default="offsets,geometry,mounting",
        metavar="SETS",
        help="parameter sets (offsets, geometry, mounting, stage) or names, comma-separated "
        "[offsets,geometry,mounting]",
    )
    parser.add_argument(
        "--max-condition",
        type=float,
        default=DEFAULT_MAX_CONDITION,
        metavar="K",
        help="largest condition number kept; weaker parameters are fixed "
        f"[{DEFAULT_MAX_CONDITION:g}]",
    )


def _register_fit(actions: argparse._SubParsersAction) -> None:
    fit = actions.add_parser(
        "fit",
        help="identify the geometry from pairs and write it as a budget",
        description="Levenberg-Marquardt fit of the chosen deviations and the tracker-to-base "
        "transform; parameters the poses cannot determine are fixed and named. Writes the "
        "identified values, standard uncertainties and correlations as a budget file "
        "(augur analyze --budget).",
    )
    fit.add_argument(
        "pairs", metavar="PAIRS.csv", help="x_mm,y_mm,z_mm,q1_deg..q6_deg,sx_mm..sz_mm[,id]"
    )
    _add_identification(fit)
    fit.add_argument("--out", metavar="CALIB.toml", help="write the budget file")
    fit.add_argument(
        "--transform-out",
        metavar="TRANSFORM.json",
        help="write the fitted tracker-to-base transform",
    )
    fit.add_argument(
        "--sigma-source",
        choices=SIGMA_SOURCES,
        default="larger",
        help="scale the covariance by the tracker's u, the residuals, or the larger [larger]",
    )
    fit.add_argument("--json", action="store_true", help="print JSON (SI units)")
    _add_common(fit)
    fit.set_defaults(func=run_fit)


def _register_validate(actions: argparse._SubParsersAction) -> None:
    val = actions.add_parser(
        "validate",
        help="coverage of the predicted 95 %% ellipsoids, nominal against calibrated",
        description="Share of measured points inside the predicted 95 % ellipsoid of each "
        "pose with its Clopper-Pearson interval, for the nominal and the calibrated model. "
        "k-fold on the calibration pairs (default), or --held-out for pairs the fit did not see.",
    )
    val.add_argument("pairs", metavar="PAIRS.csv", help="pairs to validate on")
    val.add_argument(
        "--budget", required=True, metavar="CALIB.toml", help="augur calibrate fit --out"
    )
    val.add_argument("--folds", type=int, default=5, metavar="K", help="k-fold folds [5]")
    val.add_argument(
        "--held-out", action="store_true", help="PAIRS.csv was not used in the fit: predict it"
    )
    val.add_argument("--seed", type=int, default=0, help="seed of the fold assignment [0]")
    val.add_argument(
        "--max-condition",
        type=float,
        default=DEFAULT_MAX_CONDITION,
        metavar="K",
        help=f"as for fit [{DEFAULT_MAX_CONDITION:g}]",
    )
    val.add_argument("--json", action="store_true", help="print JSON (SI units)")
    _add_common(val)
    val.set_defaults(func=run_validate)


def _register_simulate(actions: argparse._SubParsersAction) -> None:
    sim = actions.add_parser(
        "simulate",
        help="write pairs of a simulated machine with a random true geometry",
        description="Draws a true geometry (each length N(0, --length-sigma-mm), each angle "
        "N(0, --angle-sigma-deg)), keeps it in --truth, and writes the simulated AT960's "
        "readings at --poses (or random poses) as pairs.",
    )
    sim.add_argument("--out", required=True, metavar="PAIRS.csv", help="pairs to write")
    sim.add_argument("--truth", required=True, metavar="TRUTH.json", help="true geometry to write")
    sim.add_argument("--poses", metavar="POSES.csv", help="pose list (augur calibrate plan)")
    sim.add_argument("--count", type=int, default=40, metavar="N", help="random poses [40]")
    sim.add_argument(
        "--params",
        default="offsets,geometry,mounting",
        metavar="SETS",
        help="parameters given a true error [offsets,geometry,mounting]",
    )
    sim.add_argument("--length-sigma-mm", type=float, default=1.0, metavar="MM", help="[1]")
    sim.add_argument("--angle-sigma-deg", type=float, default=0.05, metavar="DEG", help="[0.05]")
    sim.add_argument(
        "--noise-scale", type=float, default=1.0, metavar="F", help="tracker noise x F [1]"
    )
    sim.add_argument("--transform", metavar="TRANSFORM.json", help="where the tracker stands")
    sim.add_argument("--seed", type=int, default=None, help="random seed")
    _add_common(sim, tracker=False)
    sim.set_defaults(func=run_simulate)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``augur calibrate plan|collect|fit|validate|simulate``."""
    parser = subparsers.add_parser(
        "calibrate",
        help=help_of("calibrate"),
        description="Calibrate the arm from laser-tracker data: where to measure, the "
        "identified geometry with its covariance as a budget file, and its validation. "
        "See docs/calibration.md.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    _register_plan(actions)
    _register_collect(actions)
    _register_join(actions)
    _register_fit(actions)
    _register_validate(actions)
    _register_simulate(actions)
