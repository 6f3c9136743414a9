"""``augur analyze``: the uncertainty of the stage end point, headless, for scripts and reports."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

import numpy as np

from app.cli.arguments import integer_type, parse_numbers, seed_type
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.formats.request import (
    DIST_CHOICES,
    MAX_JOINT_SIGMA_DEG,
    MAX_STAGE_SIGMA_UM,
    AnalysisSettings,
)
from app.formats.results import result_to_dict
from app.workflows.resources import check_monte_carlo_trials
from kinematics.analysis import analyze
from kinematics.model import AXIS_NAMES, INPUT_NAMES, AugmentedRobot
from kinematics.results import METHODS, UncertaintyResult
from kinematics.robots import ROBOT_NAMES, controller_dh

LIVE_TIMEOUT_S = 5.0

__all__ = ["add_analysis_arguments", "parse_numbers", "register", "settings_from_args"]


def add_analysis_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the pose, uncertainty and method flags shared by analysis commands."""
    g = parser.add_argument_group("pose and uncertainty")
    g.add_argument("--robot", choices=ROBOT_NAMES, default="ur5", help="arm model [ur5]")
    g.add_argument(
        "--joints-deg",
        metavar="J1,...,J6",
        default="0,0,0,0,0,0",
        help="joint angles in degrees [all 0]",
    )
    g.add_argument(
        "--stage-mm",
        metavar="X,Y,Z",
        default="0,0,0",
        help="stage displacements from home in mm, 0 to 50.8 [0,0,0]",
    )
    g.add_argument(
        "--joint-sigma-deg",
        metavar="S1,...,S6",
        default="0.1",
        help="joint standard uncertainties in degrees, one value or six, each in "
        f"[0, {MAX_JOINT_SIGMA_DEG:g}] [0.1]",
    )
    g.add_argument(
        "--stage-sigma-um",
        metavar="SX,SY,SZ",
        default="15",
        help="stage standard uncertainties in micrometres, one value or three, each in "
        f"[0, {MAX_STAGE_SIGMA_UM:g}] [15]",
    )
    g.add_argument(
        "--joint-dist",
        choices=DIST_CHOICES,
        default="normal",
        help="joint error distribution; uniform spans +/- sqrt(3) sigma [normal]",
    )
    g.add_argument(
        "--stage-dist",
        choices=DIST_CHOICES,
        default="normal",
        help="stage error distribution [normal]",
    )
    m = parser.add_argument_group("method")
    m.add_argument("--method", choices=METHODS, default="mc", help="propagation method [mc]")
    m.add_argument(
        "--samples",
        type=integer_type(1, 10**15),
        default=1_000_000,
        metavar="N",
        help="Monte Carlo trials, at most what this machine's memory holds [1000000]",
    )
    m.add_argument(
        "--adaptive",
        action="store_true",
        help="adaptive Monte Carlo (JCGM 101 7.9) to --ndig significant digits",
    )
    m.add_argument(
        "--ndig",
        type=integer_type(1, 2),
        choices=(1, 2),
        default=2,
        help="significant digits of the adaptive tolerance [2]",
    )
    m.add_argument(
        "--seed",
        type=seed_type,
        default=None,
        metavar="S",
        help="random seed (printed when not given, to reproduce the run)",
    )
    m.add_argument(
        "--validate",
        action="store_true",
        help="check first order (with --method second-order: second order) against Monte "
        "Carlo (JCGM 101 section 8)",
    )


def settings_from_args(args: argparse.Namespace) -> AnalysisSettings:
    """Return the checked analysis settings of parsed ``add_analysis_arguments`` flags."""
    settings = AnalysisSettings(
        robot=args.robot,
        joints_deg=parse_numbers(args.joints_deg, 6, "--joints-deg"),
        stage_mm=parse_numbers(args.stage_mm, 3, "--stage-mm"),
        joint_sigma_deg=parse_numbers(args.joint_sigma_deg, 6, "--joint-sigma-deg"),
        stage_sigma_um=parse_numbers(args.stage_sigma_um, 3, "--stage-sigma-um"),
        joint_dist=args.joint_dist,
        stage_dist=args.stage_dist,
        method=args.method,
        samples=args.samples,
        seed=args.seed,
        adaptive=args.adaptive,
        validate=args.validate,
    )
    settings.check()
    if (settings.method == "mc" or settings.validate) and not settings.adaptive:
        check_monte_carlo_trials(settings.samples)
    return settings


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``augur analyze``."""
    from hardware.config import add_hardware_arguments

    parser = subparsers.add_parser(
        "analyze",
        help=help_of("analyze"),
        description=(
            "Propagate UR joint-encoder and stage uncertainty to the position of the stage "
            "end point, in the DH base frame of the paper's Table 1. Example, the paper's "
            "Table 2: augur analyze --method lotus --stage-mm 25,25,25 "
            "--joint-sigma-deg 0.1,0,0,0,0,0 --stage-sigma-um 0"
        ),
    )
    add_analysis_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object (SI units)")
    parser.add_argument(
        "--controller-dh",
        action="store_true",
        help="use the DH table the UR controller publishes (its factory calibration, read "
        "from --ur-host on port 30001) instead of the nominal one",
    )
    parser.add_argument(
        "--backend",
        choices=("sim", "live"),
        default=None,
        help="take the pose from the hardware (live: read-only, never moves)",
    )
    add_hardware_arguments(parser)
    parser.set_defaults(func=run)


def live_pose(
    args: argparse.Namespace, settings: AnalysisSettings
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Return (joints deg, stage mm) read once from the live hardware; nothing is moved.

    Only the configured devices are read: with the arm alone the stage stays at
    ``--stage-mm``, with the stages alone the joints stay at ``--joints-deg``.
    """
    from hardware.config import config_from_args
    from hardware.factory import open_backend

    config = config_from_args(args)
    backend = open_backend("live", config, allow_motion=False)
    need_arm = config.ur_host is not None
    need_stage = config.zaber is not None
    try:
        deadline = time.monotonic() + LIVE_TIMEOUT_S
        while True:
            state = backend.state()
            if (
                (not need_arm or state.joints_rad is not None)
                and (not need_stage or state.stage_m is not None)
                and all(d.connected for d in state.devices)
            ):
                break
            if time.monotonic() > deadline:
                problems = (
                    "; ".join(f"{d.name}: {d.message}" for d in state.devices if not d.connected)
                    or "no reading yet"
                )
                raise UsageError(f"no live pose within {LIVE_TIMEOUT_S:.0f} s ({problems})")
            time.sleep(0.05)
    finally:
        backend.close()
    joints = settings.joints_deg
    stage = settings.stage_mm
    if state.joints_rad is not None:
        joints = tuple(float(v) for v in np.degrees(state.joints_rad))
    if state.stage_m is not None:
        stage = tuple(float(v) for v in state.stage_m * 1e3)
    return joints, stage


def controller_robot(args: argparse.Namespace, nominal: AugmentedRobot) -> AugmentedRobot:
    """Return ``nominal`` with the DH table read from the UR controller at ``--ur-host``."""
    from hardware.base import BackendError
    from hardware.config import config_from_args
    from hardware.ur import read_calibration

    config = config_from_args(args)
    if config.ur_host is None:
        raise UsageError("--controller-dh needs the controller's address: --ur-host H")
    try:
        cal = read_calibration(config.ur_host)
    except BackendError as exc:
        raise UsageError(f"--controller-dh: {exc}") from None
    dh = controller_dh(nominal.dh, cal.delta_theta, cal.a, cal.d, cal.alpha)
    return AugmentedRobot(dh=dh, stage=nominal.stage)


def run(args: argparse.Namespace) -> int:
    """Run the analysis and print it."""
    settings = settings_from_args(args)
    if args.backend == "live":
        joints, stage = live_pose(args, settings)
        settings = settings.replace(joints_deg=joints, stage_mm=stage)
    robot = settings.to_robot()
    if args.controller_dh:
        robot = controller_robot(args, robot)
    inputs = settings.to_inputs(robot)
    progress = None
    if settings.adaptive and not args.json and sys.stderr.isatty():

        def progress(n: int) -> None:
            print(f"\r  adaptive Monte Carlo: {n} trials", end="", file=sys.stderr, flush=True)

    result = analyze(
        robot,
        inputs,
        settings.method,
        samples=settings.samples,
        seed=settings.seed,
        adaptive=settings.adaptive,
        ndig=args.ndig,
        validate=settings.validate,
        progress=progress,
    )
    if progress is not None:
        print(file=sys.stderr)
    if result.seed is not None and settings.seed is None:
        settings = settings.replace(seed=result.seed)
    if args.json:
        print(json.dumps(result_to_dict(result, settings, robot.dh), indent=2))
    else:
        print(format_report(result, settings, robot.dh.name))
    return 0


def _num(v: float | None, fmt: str) -> str:
    return "undefined" if v is None else format(v, fmt)


def format_report(
    result: UncertaintyResult, settings: AnalysisSettings, robot_label: str = "nominal"
) -> str:
    """Return the human-readable report: the paper's Table 2 layout, in mm and um."""
    lines = []
    what = {
        "linear": "first order (JCGM 100)",
        "second-order": "second order (JCGM 100 5.1.2)",
        "mc": "Monte Carlo (JCGM 101)",
        "lotus": "discrete LOTUS (paper eq. 7-9)",
    }
    head = f"augur analyze: {result.robot}, {what[result.method]}"
    if result.samples is not None:
        head += f", {result.samples} {'trials' if result.method == 'mc' else 'grid points'}"
    if result.seed is not None:
        head += f", seed {result.seed}"
    lines.append(head + f"  ({result.elapsed_s:.3g} s)")
    lines.append(
        f"Stage end point in the DH base frame of the paper's Table 1; DH model: {robot_label}."
    )
    lines.append("")
    lines.append(
        f"{'axis':<5}{'nominal [mm]':>14}{'mean [mm]':>14}{'std [um]':>12}"
        f"{'skewness':>11}{'ex. kurt.':>11}   95 % interval about nominal [um]"
    )
    for a, axis in enumerate(AXIS_NAMES):
        lo, hi = (result.coverage_interval_95_m[a] - result.nominal_position_m[a]) * 1e6
        lines.append(
            f"{axis:<5}{result.nominal_position_m[a] * 1e3:>14.4f}{result.mean_m[a] * 1e3:>14.4f}"
            f"{result.std_m[a] * 1e6:>12.4g}{_num(result.skewness[a], '.4f'):>11}"
            f"{_num(result.excess_kurtosis[a], '.4f'):>11}   [{lo:+.4g}, {hi:+.4g}]"
        )
    for a, note in enumerate(result.moment_notes):
        if note is not None:
            lines.append(f"  {AXIS_NAMES[a]}: moments undefined, {note}")
    ell = result.ellipsoid_95
    lines.append("")
    lines.append(
        f"95 % coverage ellipsoid (JCGM 102), k = {ell.k:.4f}: semi-axes "
        + ", ".join(f"{s * 1e6:.4g}" for s in ell.semi_axes_m)
        + " um along"
    )
    for i in range(3):
        lines.append(f"  ({ell.axes[0, i]:+.4f}, {ell.axes[1, i]:+.4f}, {ell.axes[2, i]:+.4f})")
    if result.orientation_std_deg is not None:
        lines.append(
            "Orientation std (rotation vector, base axes): "
            + ", ".join(f"{s:.4g}" for s in result.orientation_std_deg)
            + " deg"
        )
    if result.budget is not None:
        lines.append("")
        lines.append("Uncertainty budget: share of each axis' variance [%]")
        lines.append("axis " + "".join(f"{n:>8}" for n in INPUT_NAMES))
        for a, axis in enumerate(AXIS_NAMES):
            lines.append(
                f"{axis:<5}" + "".join(f"{100 * s:>8.2f}" for s in result.budget.shares[a])
            )
    if result.validation is not None:
        v = result.validation
        lines.append("")
        lines.append(
            f"Validation of {'second' if v.method == 'second-order' else 'first'} order "
            f"against {v.mc_samples} Monte Carlo trials "
            f"(JCGM 101 section 8): {'PASSED' if v.passed else 'FAILED'}"
        )
        for a, axis in enumerate(AXIS_NAMES):
            lines.append(
                f"  {axis}: d_low {v.d_low_m[a] * 1e6:.3g} um, d_high "
                f"{v.d_high_m[a] * 1e6:.3g} um, delta {v.delta_m[a] * 1e6:.3g} um "
                f"{'ok' if v.axis_passed[a] else 'exceeds delta'}"
            )
        lines.append(
            f"  Monte Carlo points inside the {v.method} 95 % ellipsoid: "
            f"{100 * v.fraction_inside_ellipsoid:.2f} %"
        )
    if result.warnings:
        lines.append("")
        lines.extend(f"warning: {w}" for w in result.warnings)
    lines.append("")
    lines.append(f"Reproduce: {settings.to_command()}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``augur analyze`` alone (for tests)."""
    from app.cli import main as cli_main

    return cli_main(["analyze", *(argv or [])])
