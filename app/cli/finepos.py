"""``augur finepos``: closed-loop fine positioning on tracker feedback, from the command line.

Example (simulation; the simulated arm misses by its joint errors, the simulated AT960
measures at 10 Hz)::

    augur finepos --target-mm -600,-200,300 --joints-deg 0,-90,90,-90,-90,0 --tolerance-um 15

The loop itself is ``app.workflows.finepos.run_fine_positioning``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.cli.arguments import (
    decimal,
    optional_output,
    parse_numbers,
    seed_type,
    whole_number,
    write_figure_html,
)
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.workflows.finepos import (
    run_document,
    run_fine_positioning,
)
from hardware.base import BackendError
from kinematics.fine_positioning import FineStep, approach_joints, travel_violation
from kinematics.model import AugmentedRobot
from kinematics.registration import RigidTransform

# --- command line -------------------------------------------------------------------------


def _numbers(text: str, count: int, flag: str) -> NDArray[np.float64]:
    """Return exactly ``count`` comma-separated numbers (no broadcasting of one value)."""
    return np.array(parse_numbers(text, count, flag, broadcast=False), dtype=np.float64)


def _check_range(flag: str, value: float, low: float, high: float) -> None:
    if not (math.isfinite(value) and low <= value <= high):
        raise UsageError(f"{flag} must be in [{low:g}, {high:g}], got {value}")


def _print_step(step: FineStep) -> None:
    stage_mm = ", ".join(f"{v * 1e3:.4f}" for v in step.stage_m)
    print(
        f"  step {step.iteration:2d}: |error| {step.error_norm_m * 1e6:9.2f} um "
        f"(stage {stage_mm} mm)",
        file=sys.stderr,
        flush=True,
    )


def run(args: argparse.Namespace) -> int:
    """Run the loop from the command line."""
    from app.cli.encoders import open_backend_from_args
    from app.formats.tracker import read_transform
    from hardware.tracker import DEFAULT_TRACKER2BASE, SimulatedTracker, backend_pose_source
    from kinematics.model import make_robot

    html = optional_output(args.html, "--html", force=args.force)
    if args.backend == "live" and not args.allow_motion:
        raise UsageError("augur finepos moves the machine: pass --allow-motion with --backend live")
    target = _numbers(args.target_mm, 3, "--target-mm") * 1e-3
    seed_joints = np.radians(_numbers(args.joints_deg, 6, "--joints-deg"))
    start_stage = _numbers(args.stage_start_mm, 3, "--stage-start-mm") * 1e-3
    _check_range("--tolerance-um", args.tolerance_um, 0.01, 10_000.0)
    _check_range("--gain", args.gain, 1e-3, 1.0)
    _check_range("--sim-arm-error-deg", args.sim_arm_error_deg, 0.0, 1.0)
    _check_range("--max-iterations", args.max_iterations, 0, 100)
    _check_range("--readings", args.readings, 1, 1000)
    robot = make_robot(args.robot)
    violation = travel_violation(start_stage, robot.stage.travel_m)
    if violation is not None:
        raise UsageError(f"--stage-start-mm: {violation}")
    joints = (
        seed_joints
        if args.no_solve_approach
        else approach_joints(robot, seed_joints, start_stage, target)
    )
    transform = read_transform(args.transform) if args.transform else DEFAULT_TRACKER2BASE
    if args.predict:
        return predict_only(args, robot, joints, target, transform)
    rng = np.random.default_rng(args.seed)
    backend = open_backend_from_args(args, allow_motion=True)
    try:
        tracker = SimulatedTracker(
            robot,
            backend_pose_source(backend),
            transform,
            joint_offset_rad=rng.normal(0.0, math.radians(args.sim_arm_error_deg), 6),
            seed=None if args.seed is None else args.seed + 1,
        )
        print(
            f"fine positioning on {backend.name} with the {tracker.name} "
            f"(approach joints {np.round(np.degrees(joints), 3).tolist()} deg)",
            file=sys.stderr,
        )
        try:
            result = run_fine_positioning(
                backend,
                tracker,
                robot,
                transform,
                target,
                joints,
                tolerance_m=args.tolerance_um * 1e-6,
                max_iterations=args.max_iterations,
                readings=args.readings,
                gain=args.gain,
                on_step=_print_step,
            )
        except KeyboardInterrupt:
            backend.stop()
            raise
        except BackendError as exc:
            backend.stop()
            raise UsageError(str(exc)) from exc
    finally:
        backend.close()
    if html is not None:
        from app.formats.figures_nextsteps import convergence_figure

        figure = convergence_figure(
            result.steps, result.tolerance_m, result.noise_floor_m, result.reason
        )
        write_figure_html(figure, html, "--html")
    if args.json:
        print(json.dumps(run_document(result), indent=2))
    else:
        print(f"{result.reason}: {result.message}")
        print(
            f"final error {result.final_error_m * 1e6:.2f} um; tolerance "
            f"{result.tolerance_m * 1e6:.2f} um; noise floor {result.noise_floor_m * 1e6:.2f} um "
            f"(tracker u {result.tracker_u_m * 1e6:.2f} um, {args.readings} readings averaged)"
        )
    return 0 if result.converged else 1


def predict_only(
    args: argparse.Namespace,
    robot: AugmentedRobot,
    joints: NDArray[np.float64],
    target: NDArray[np.float64],
    transform: RigidTransform,
) -> int:
    """Print the open- and closed-loop PDFs at the approach and check them on simulated runs."""
    from app.formats.request import AnalysisSettings
    from app.workflows.closed_loop import loop_noise, predict, prediction_document
    from kinematics.fine_positioning import stage_for_target

    _check_range("--runs", args.runs, 1000, 1_000_000)
    _check_range("--registration-um", args.registration_um, 0.0, 1000.0)
    s0 = stage_for_target(robot, joints, target)
    settings = AnalysisSettings(
        robot=args.robot,
        joints_deg=tuple(float(v) for v in np.degrees(joints)),
        stage_mm=tuple(float(v) for v in s0 * 1e3),
        joint_sigma_deg=(args.sim_arm_error_deg,) * 6,
    )
    noise = loop_noise(
        target, args.readings, transform, registration_u_m=args.registration_um * 1e-6
    )
    pred = predict(
        robot,
        settings.to_inputs(robot),
        noise,
        target_m=target,
        tolerance_m=args.tolerance_um * 1e-6,
        runs=args.runs,
        seed=args.seed,
    )
    if args.html:
        from app.formats.figures_plan import pdf_comparison_figure
        from app.workflows.closed_loop import histogram, pdf_curves

        curves = pdf_curves(pred)
        assert pred.simulation is not None
        ok = pred.simulation.final_m[pred.simulation.converged]
        figure = pdf_comparison_figure(
            curves.open_grid_m,
            curves.open_pdf,
            curves.closed_grid_m,
            curves.closed_pdf,
            histogram(ok, curves.closed_grid_m),
        )
        write_figure_html(figure, Path(args.html), "--html")
    doc = prediction_document(pred)
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(format_prediction(doc, args.sim_arm_error_deg))
    return 0


def format_prediction(doc: dict[str, Any], arm_sigma_deg: float) -> str:
    """Return the side-by-side text of open- and closed-loop PDFs and the coverage check."""

    def um(values: list[float]) -> str:
        return ", ".join(f"{v * 1e6:.2f}" for v in values)

    noise = doc["loop_noise"]
    lines = [
        "augur finepos --predict: end-point PDF at the approach, Gaussian, first order",
        f"  open loop (arm joints {arm_sigma_deg:g} deg, stage 15 um): std x,y,z "
        f"{um(doc['open_loop']['std_m'])} um; 95 % semi-axes "
        f"{um(doc['open_loop']['ellipsoid_95_semi_axes_m'])} um",
        f"  closed loop (tracker u {noise['tracker_u_m'] * 1e6:.2f} um / sqrt({noise['readings']}),"
        f" stage repeatability {noise['stage_repeatability_m'] * 1e6:.2f} um, registration "
        f"{noise['registration_u_m'] * 1e6:.2f} um): std x,y,z {um(doc['closed_loop']['std_m'])}"
        f" um; 95 % semi-axes {um(doc['closed_loop']['ellipsoid_95_semi_axes_m'])} um",
    ]
    sim = doc.get("simulation")
    if sim is not None:
        lines.append(
            f"  simulated loop runs: {sim['converged']} of {sim['runs']} converged; std x,y,z "
            f"{um(sim['std_m'])} um (arm errors unknown to the model switched on)"
        )
    cov = doc.get("coverage")
    if cov is not None:
        low, high = cov["clopper_pearson_95"]
        lines.append(
            f"  {100 * cov['fraction']:.2f} % of converged runs inside the predicted closed-loop "
            f"95 % ellipsoid; Clopper-Pearson 95 % interval [{100 * low:.2f}, {100 * high:.2f}] %"
            f": {'holds' if cov['holds'] else 'does not hold'}"
        )
    return "\n".join(lines)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``augur finepos``."""
    from hardware.config import add_hardware_arguments
    from kinematics.robots import ROBOT_NAMES

    parser = subparsers.add_parser(
        "finepos",
        help=help_of("finepos"),
        description="Closed-loop fine positioning (the paper's introduction). The arm goes to "
        "approach joints that put the stage's start point on the target; the (simulated) "
        "AT960 measures; the error, mapped into the stage axes through the flange "
        "orientation and squareness, is corrected by the stage; repeat until --tolerance-um "
        "or a stop reason (travel, noise floor, no progress, max iterations). Exit status 0 "
        "when converged, 1 when stopped for another reason.",
    )
    parser.add_argument(
        "--target-mm", required=True, metavar="X,Y,Z", help="target point in the DH base frame, mm"
    )
    parser.add_argument(
        "--joints-deg",
        default="0,-90,90,-90,-90,0",
        metavar="J1,...,J6",
        help="seed posture of the approach (elbow, wrist), deg [0,-90,90,-90,-90,0]",
    )
    parser.add_argument(
        "--no-solve-approach",
        action="store_true",
        help="use --joints-deg as the approach as given (the stage then "
        "has to reach the target from there)",
    )
    parser.add_argument(
        "--stage-start-mm",
        default="25.4,25.4,25.4",
        metavar="X,Y,Z",
        help="stage position the approach aims with, mm [mid-travel]",
    )
    parser.add_argument("--robot", choices=ROBOT_NAMES, default="ur5", help="arm model [ur5]")
    parser.add_argument(
        "--tolerance-um",
        type=decimal,
        default=25.0,
        metavar="UM",
        help="wanted end-point error, um [25]",
    )
    parser.add_argument(
        "--max-iterations",
        type=whole_number,
        default=10,
        metavar="N",
        help="stage corrections allowed [10]",
    )
    parser.add_argument(
        "--readings",
        type=whole_number,
        default=10,
        metavar="N",
        help="tracker readings averaged per measurement (10 Hz) [10]",
    )
    parser.add_argument(
        "--gain",
        type=decimal,
        default=1.0,
        metavar="G",
        help="share of the error corrected per step, (0, 1] [1]",
    )
    parser.add_argument(
        "--transform",
        metavar="TRANSFORM.json",
        help="tracker-to-base transform (also places the simulated "
        "tracker) [a tracker 2.8 m from the base]",
    )
    parser.add_argument(
        "--sim-arm-error-deg",
        type=decimal,
        default=0.05,
        metavar="DEG",
        help="simulated arm: standard deviation of its fixed joint errors "
        "the model does not know, deg [0.05]",
    )
    parser.add_argument("--seed", type=seed_type, help="random seed of the simulation")
    parser.add_argument(
        "--backend",
        choices=("sim", "live"),
        default="sim",
        help="simulated machine (default) or the live UR + Zaber hardware",
    )
    parser.add_argument(
        "--allow-motion",
        action="store_true",
        help="live backend: allow this command to move the machine",
    )
    parser.add_argument(
        "--predict",
        action="store_true",
        help="move nothing: predict the open- and closed-loop PDFs at the approach and check "
        "the closed-loop one on --runs simulated loop runs",
    )
    parser.add_argument(
        "--runs", type=int, default=2000, metavar="N", help="simulated runs of --predict [2000]"
    )
    parser.add_argument(
        "--registration-um",
        type=float,
        default=0.0,
        metavar="UM",
        help="--predict: standard uncertainty of the tracker registration at the target [0]",
    )
    parser.add_argument("--json", action="store_true", help="print JSON (SI units)")
    parser.add_argument(
        "--html", metavar="FIG.html", help="also write the convergence plot (--predict: the PDFs)"
    )
    parser.add_argument("--force", action="store_true", help="overwrite an existing --html")
    add_hardware_arguments(parser)
    parser.set_defaults(func=run)
