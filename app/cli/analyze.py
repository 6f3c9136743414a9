"""``augur analyze``: the uncertainty of the stage end point, headless, for scripts and reports."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from app.cli.arguments import integer_type, parse_numbers, seed_type
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.cli.warming import prepare_kernels
from app.formats.budget import UncertaintyBudget
from app.formats.request import (
    DIST_CHOICES,
    MAX_JOINT_SIGMA_DEG,
    MAX_STAGE_SIGMA_UM,
    METHOD_LABELS,
    AnalysisRequest,
    AnalysisSettings,
    build_request,
)
from app.formats.results import result_to_dict
from app.formats.units import M_TO_MM, M_TO_UM, RAD_TO_DEG
from app.workflows.analysis import run_analysis
from app.workflows.resources import check_monte_carlo_trials
from kinematics.inputs import InputModel
from kinematics.model import AXIS_NAMES, AugmentedRobot
from kinematics.results import METHODS, Budget, UncertaintyResult
from kinematics.robots import ROBOT_NAMES, controller_dh

LIVE_TIMEOUT_S = 5.0

__all__ = ["add_analysis_arguments", "parse_numbers", "register", "settings_from_args"]


def add_analysis_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the pose, uncertainty and method flags shared by analysis commands."""
    add_uncertainty_arguments(parser)
    add_method_arguments(parser)


def add_uncertainty_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the robot, pose, sigma and distribution flags (``augur analyze``, ``augur plan``)."""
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
    add_budget_arguments(parser)


def add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the propagation method flags of ``augur analyze``."""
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


def add_budget_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the uncertainty-budget flags (any named input, correlations, budget file)."""
    b = parser.add_argument_group(
        "uncertainty budget",
        "Every source beyond the nine pose inputs, by name: q1..q6, sx sy sz, theta1..6, "
        "d1..6, a1..6, alpha1..6, beta2 beta3, mount_x/y/z, mount_rx/ry/rz, "
        "square_xy/xz/yz, scale_x/y/z, quant1..6, dT. They take precedence over "
        "--joint-sigma-deg and --stage-sigma-um.",
    )
    b.add_argument(
        "--input",
        action="append",
        default=[],
        metavar="NAME=SIGMA[UNIT][:DIST]",
        help="standard uncertainty of one input, e.g. d1=0.1mm, theta2=0.01deg:uniform, "
        "dT=1K:arcsine (units m mm um, rad mrad urad deg arcsec, ppm, K, counts; "
        "DIST normal uniform triangular arcsine); repeatable",
    )
    b.add_argument(
        "--correlate",
        action="append",
        default=[],
        metavar="NAME1,NAME2=R",
        help="correlation coefficient of two inputs, -1 to 1; repeatable",
    )
    b.add_argument(
        "--budget",
        default=None,
        metavar="FILE",
        help="budget file (TOML, units in the key names; see assets/budget.example.toml)",
    )
    b.add_argument(
        "--cte-per-k",
        type=float,
        default=None,
        metavar="C",
        help="linear expansion coefficient of the links, 1/K, through which dT acts "
        "on every DH a and d [23e-6, aluminium]",
    )
    b.add_argument(
        "--group-scale",
        action="append",
        default=[],
        metavar="GROUP=F",
        help="multiply every uncertainty of a group (encoders, geometry, stage, mounting, "
        "thermal) by F, 0 to 10; repeatable",
    )


def _group_scale(texts: Sequence[str]) -> tuple[tuple[str, float], ...]:
    out = {}
    for text in texts:
        group, sep, number = text.partition("=")
        try:
            factor = float(number)
        except ValueError:
            factor = float("nan")
        if not sep or not np.isfinite(factor):
            raise UsageError(f"--group-scale {text!r}: expected GROUP=F, e.g. geometry=2")
        out[group.strip()] = factor
    return tuple(out.items())


def budget_settings(args: argparse.Namespace) -> dict[str, object]:
    """Return the budget fields of ``AnalysisSettings`` from parsed budget flags."""
    from app.formats.budget import budget_from_flags, read_budget

    cte = getattr(args, "cte_per_k", None)
    file_budget = None
    if getattr(args, "budget", None):
        file_budget = read_budget(args.budget)
    flags = budget_from_flags(getattr(args, "input", []), getattr(args, "correlate", []), cte)
    return {
        "budget_file": getattr(args, "budget", None),
        "file_budget": file_budget,
        "flag_budget": flags,
        "group_scale": _group_scale(getattr(args, "group_scale", [])),
    }


def settings_from_args(args: argparse.Namespace) -> AnalysisSettings:
    """Return the analysis settings of parsed ``add_analysis_arguments`` flags (unchecked)."""
    return AnalysisSettings(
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
        **budget_settings(args),  # type: ignore[arg-type]
    )


def request_from_args(
    args: argparse.Namespace, settings: AnalysisSettings | None = None
) -> AnalysisRequest:
    """Return the checked request of the analysis flags, on the nominal robot model.

    ``settings`` replaces the settings read from ``args`` (e.g. with a live pose). A bad
    value raises ``FieldError``, whose message names the flag.
    """
    request = build_request(settings if settings is not None else settings_from_args(args))
    _check_trials(request.settings)
    return request


def _check_trials(settings: AnalysisSettings) -> None:
    """Refuse more Monte Carlo trials than this machine's free memory holds."""
    if settings.uses_monte_carlo and not settings.adaptive:
        check_monte_carlo_trials(settings.samples)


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
        joints = tuple(float(v) for v in state.joints_rad * RAD_TO_DEG)
    if state.stage_m is not None:
        stage = tuple(float(v) for v in state.stage_m * M_TO_MM)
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


def _request(args: argparse.Namespace) -> AnalysisRequest:
    """Return the request of the flags: the pose read live if asked, the DH table in use."""
    settings = settings_from_args(args)
    request = build_request(settings)  # bad flags fail here, before any connection
    _check_trials(settings)
    if settings.method == "mc" or settings.validate:
        prepare_kernels("analyze")
    if args.backend == "live":
        joints, stage = live_pose(args, settings)
        settings = settings.replace(joints_deg=joints, stage_mm=stage)
    if not args.controller_dh:
        return build_request(settings) if args.backend == "live" else request
    from hardware.config import config_from_args

    robot = controller_robot(args, request.robot)
    return build_request(
        settings, robot, dh_source="controller", ur_host=config_from_args(args).ur_host
    )


def run(args: argparse.Namespace) -> int:
    """Run the analysis and print it."""
    request = _request(args)
    progress = None
    if request.settings.adaptive and not args.json and sys.stderr.isatty():

        def progress(n: int) -> None:
            print(f"\r  adaptive Monte Carlo: {n} trials", end="", file=sys.stderr, flush=True)

    result = run_analysis(request, ndig=args.ndig, progress=progress)
    if progress is not None:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps(result_to_dict(result, request), indent=2))
    else:
        print(format_report(result, request))
    return 0


def _shares(values: Sequence[float] | NDArray[np.float64]) -> str:
    return "".join(f"{100 * v:>8.2f}" for v in values)


def budget_lines(
    budget: Budget, inputs: InputModel, spec: UncertaintyBudget | None = None
) -> list[str]:
    """Return the text budget: uncertain inputs by total share, then the groups, in %."""
    from app.formats.budget import display_unit, from_si

    mc = budget.mc_shares
    head = f"{'input':<10}{'group':<10}{'u':>14}{'x':>8}{'y':>8}{'z':>8}{'total':>8}"
    if mc is not None:
        head += f"   {'MC x':>8}{'MC y':>8}{'MC z':>8}"
    lines = [
        "Uncertainty budget (first order, JCGM 100): share of the variance [%], largest first",
        head,
    ]
    total = budget.total_shares
    exact = []
    for j in budget.ranked():
        name = budget.input_names[j]
        if inputs.std[j] == 0.0:
            exact.append(name)
            continue
        entry = spec.entry(name) if spec is not None else None
        unit = entry.unit if entry is not None else display_unit(name)
        u = f"{from_si(float(inputs.std[j]), unit):.4g} {unit}"
        row = f"{name:<10}{budget.groups[j]:<10}{u:>14}"
        row += _shares([*budget.shares[:, j], total[j]])
        if mc is not None:
            row += "   " + _shares(mc[:, j])
        lines.append(row)
    corr = budget.correlation_shares
    if np.any(corr != 0.0) and budget.correlation_m2 is not None:
        trace = budget.variance_m2.sum() if budget.variance_m2 is not None else 0.0
        corr_m2 = budget.correlation_m2 if budget.correlation_m2 is not None else np.zeros(3)
        corr_total = float(np.sum(corr_m2) / trace) if trace > 0 else 0.0
        lines.append(f"{'correlation terms':<34}" + _shares([*corr, corr_total]))
    if exact:
        lines.append(f"  exact (u = 0): {', '.join(exact)}")
    lines.append("")
    lines.append(f"{'group':<20}{'x':>8}{'y':>8}{'z':>8}{'total':>8}")
    group_axis = budget.group_sum(budget.shares)
    group_total = budget.group_sum(total)
    for g in np.argsort(-group_total, kind="stable"):
        lines.append(f"{budget.group_names[g]:<20}" + _shares([*group_axis[:, g], group_total[g]]))
    if mc is not None:
        lines.append(
            "MC: Monte Carlo with each input alone, where first order failed validation "
            "(interactions not attributed)"
        )
    return lines


def _num(v: float | None, fmt: str) -> str:
    return "undefined" if v is None else format(v, fmt)


def _header(result: UncertaintyResult) -> list[str]:
    head = f"augur analyze: {result.robot}, {METHOD_LABELS[result.method]}"
    if result.samples is not None:
        head += f", {result.samples} {'trials' if result.method == 'mc' else 'grid points'}"
    if result.seed is not None:
        head += f", seed {result.seed}"
    return [
        head + f"  ({result.elapsed_s:.3g} s)",
        f"Stage end point in the DH base frame of the paper's Table 1; DH model: {result.robot}.",
        "",
    ]


def _statistics_table(result: UncertaintyResult) -> list[str]:
    lines = [
        f"{'axis':<5}{'nominal [mm]':>14}{'mean [mm]':>14}{'std [um]':>12}"
        f"{'skewness':>11}{'ex. kurt.':>11}   95 % interval about nominal [um]"
    ]
    for a, axis in enumerate(AXIS_NAMES):
        lo, hi = (result.coverage_interval_95_m[a] - result.nominal_position_m[a]) * M_TO_UM
        lines.append(
            f"{axis:<5}{result.nominal_position_m[a] * M_TO_MM:>14.4f}"
            f"{result.mean_m[a] * M_TO_MM:>14.4f}"
            f"{result.std_m[a] * M_TO_UM:>12.4g}{_num(result.skewness[a], '.4f'):>11}"
            f"{_num(result.excess_kurtosis[a], '.4f'):>11}   [{lo:+.4g}, {hi:+.4g}]"
        )
    for a, note in enumerate(result.moment_notes):
        if note is not None:
            lines.append(f"  {AXIS_NAMES[a]}: moments undefined, {note}")
    return lines


def _ellipsoid(result: UncertaintyResult) -> list[str]:
    ell = result.ellipsoid_95
    lines = [
        "",
        f"95 % coverage ellipsoid (JCGM 102), k = {ell.k:.4f}: semi-axes "
        + ", ".join(f"{s * M_TO_UM:.4g}" for s in ell.semi_axes_m)
        + " um along",
    ]
    for i in range(3):
        lines.append(f"  ({ell.axes[0, i]:+.4f}, {ell.axes[1, i]:+.4f}, {ell.axes[2, i]:+.4f})")
    if result.orientation_std_deg is not None:
        lines.append(
            "Orientation std (rotation vector, base axes): "
            + ", ".join(f"{s:.4g}" for s in result.orientation_std_deg)
            + " deg"
        )
    return lines


def _budget(result: UncertaintyResult, request: AnalysisRequest) -> list[str]:
    if result.budget is None:
        return []
    return ["", *budget_lines(result.budget, result.inputs, request.settings.budget)]


def _validation(result: UncertaintyResult) -> list[str]:
    v = result.validation
    if v is None:
        return []
    lines = [
        "",
        f"Validation of {'second' if v.method == 'second-order' else 'first'} order "
        f"against {v.mc_samples} Monte Carlo trials "
        f"(JCGM 101 section 8): {'PASSED' if v.passed else 'FAILED'}",
    ]
    for a, axis in enumerate(AXIS_NAMES):
        lines.append(
            f"  {axis}: d_low {v.d_low_m[a] * M_TO_UM:.3g} um, d_high "
            f"{v.d_high_m[a] * M_TO_UM:.3g} um, delta {v.delta_m[a] * M_TO_UM:.3g} um "
            f"{'ok' if v.axis_passed[a] else 'exceeds delta'}"
        )
    lines.append(
        f"  Monte Carlo points inside the {v.method} 95 % ellipsoid: "
        f"{100 * v.fraction_inside_ellipsoid:.2f} %"
    )
    return lines


def format_report(result: UncertaintyResult, request: AnalysisRequest) -> str:
    """Return the human-readable report: the paper's Table 2 layout, in mm and um."""
    lines = _header(result) + _statistics_table(result) + _ellipsoid(result)
    lines += _budget(result, request) + _validation(result)
    if result.warnings:
        lines.append("")
        lines.extend(f"warning: {w}" for w in result.warnings)
    lines += ["", f"Reproduce: {request.to_command()}"]
    return "\n".join(lines)
