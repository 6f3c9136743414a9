"""``augur tracker``: register a laser tracker to the robot base and compare its readings.

- ``augur tracker register PAIRS.csv [--json] [--out TRANSFORM.json] [--html FIG.html]``:
  least-squares rigid fit (Kabsch/Umeyama) of tracker points to the model's predictions
  at the recorded poses; prints the transform, each pair's residual and their RMS.
- ``augur tracker compare MEAS.csv --transform TRANSFORM.json`` + the pose/sigma flags of
  ``augur analyze`` ``[--json] [--html FIG.html]``: repeated readings at one pose against
  the predicted position PDF with the tracker's MPE included.
- ``augur tracker simulate`` / ``simulate-pairs``: synthetic files from the simulated AT960,
  for trying the above without a tracker.

File formats: ``docs/tracker-format.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.cli.arguments import decimal, optional_output, whole_number, write_figure_html
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.formats.tracker import (
    Measurements,
    Pairs,
    read_measurements,
    read_pairs,
    read_transform,
    transform_document,
    write_measurements,
    write_pairs,
    write_transform,
)
from app.formats.units import M_TO_UM
from kinematics.model import check_inputs, make_robot
from kinematics.registration import Registration, RigidTransform, register_points
from kinematics.results import UncertaintyResult
from kinematics.robots import ROBOT_NAMES
from kinematics.tracker_compare import (
    AT960_MPE_CONSTANT_M,
    AT960_MPE_PER_M,
    MPE_READINGS,
    TrackerComparison,
    compare_measurements,
    tracker_mpe_m,
    tracker_standard_uncertainty_m,
)

# --- register -----------------------------------------------------------------------------


def _print_notes(notes: tuple[str, ...]) -> None:
    for note in notes:
        print(f"warning: {note}", file=sys.stderr)


def register_pairs_file(path: str | Path, robot_name: str = "ur5") -> tuple[Registration, Pairs]:
    """Return the registration of a pairs file and the pairs read.

    Raises:
        ValueError: A malformed file, a pose outside the limits (naming its line), or a
            degenerate point pattern.
    """
    from kinematics.batch import batch_positions

    robot = make_robot(robot_name)
    pairs = read_pairs(path)
    for line, x in zip(pairs.lines, pairs.inputs, strict=True):
        try:
            check_inputs(robot, x)
        except ValueError as exc:
            raise ValueError(f"{path} line {line}: {exc}") from None
    predicted = batch_positions(robot, pairs.inputs)
    return register_points(pairs.points_tracker_m, predicted), pairs


def registration_document(registration: Registration, ids: Sequence[str] | None) -> dict[str, Any]:
    """Return the JSON of ``augur tracker register --json``."""
    doc = transform_document(registration.tracker2base, registration)
    doc["residual_vectors_m"] = registration.residuals_m.tolist()
    doc["ids"] = list(ids) if ids is not None else None
    return doc


def registration_report(registration: Registration, ids: Sequence[str] | None, source: str) -> str:
    """Return the human-readable report of ``augur tracker register``."""
    t = registration.tracker2base
    names = list(ids) if ids is not None else [str(i + 1) for i in range(registration.pairs)]
    lines = [
        f"{source}: {registration.pairs} pairs; p_base = rotation . p_tracker + translation",
        "rotation:",
        *(f"  [{row[0]:+.9f} {row[1]:+.9f} {row[2]:+.9f}]" for row in t.rotation),
        "translation: [" + ", ".join(f"{v * 1e3:+.4f}" for v in t.translation_m) + "] mm",
        f"tracker at {np.linalg.norm(t.translation_m):.3f} m from the DH base origin",
        f"RMS residual {registration.rms_residual_m * M_TO_UM:.2f} um; per-coordinate sigma "
        f"{registration.sigma_m * M_TO_UM:.2f} um (3N - 6 = {3 * registration.pairs - 6} dof)",
        "",
        f"{'pair':>8} {'|r| (um)':>9} {'rx':>8} {'ry':>8} {'rz':>8}",
    ]
    for name, r, norm in zip(
        names, registration.residuals_m, registration.residual_norms_m, strict=True
    ):
        lines.append(
            f"{name:>8} {norm * M_TO_UM:>9.2f} " + " ".join(f"{v * M_TO_UM:>8.2f}" for v in r)
        )
    return "\n".join(lines)


def run_register(args: argparse.Namespace) -> int:
    """Fit the tracker-to-base transform of a pairs file and print or save it."""
    out = optional_output(args.out, "--out", force=args.force)
    html = optional_output(args.html, "--html", force=args.force)
    registration, pairs = register_pairs_file(args.pairs, args.robot)
    _print_notes(pairs.notes)
    if html is not None:
        from app.formats.figures_nextsteps import registration_figure

        write_figure_html(registration_figure(registration, pairs.ids), html, "--html")
    if out is not None:
        write_transform(
            out,
            registration.tracker2base,
            registration,
            force=args.force,
            robot=args.robot,
            source=str(args.pairs),
        )
    if args.json:
        print(json.dumps(registration_document(registration, pairs.ids), indent=2))
    else:
        print(registration_report(registration, pairs.ids, str(args.pairs)))
        if out is not None:
            print(f"wrote {out}")
    return 0


# --- compare ------------------------------------------------------------------------------


def tracker_covariance(
    measurements: Measurements,
    constant_m: float = AT960_MPE_CONSTANT_M,
    per_m: float = AT960_MPE_PER_M,
    reading: str = "rectangular",
) -> tuple[NDArray[np.float64], float, float]:
    """Return (U_tracker (3, 3) m^2, mean distance m, u m) of readings in the tracker frame.

    The distance is each reading's length in the tracker frame (the tracker's origin is
    its measuring head); their mean sets ``u`` (the readings of one pose span micrometres
    of a metres-long distance, so one ``u`` serves them all).
    """
    distance = float(np.linalg.norm(measurements.points_tracker_m, axis=1).mean())
    u = float(tracker_standard_uncertainty_m(distance, constant_m, per_m, reading))
    return u**2 * np.eye(3), distance, u


def compare_document(
    comparison: TrackerComparison,
    result: UncertaintyResult,
    distance_m: float,
    u_m: float,
    mpe_m: float,
    reading: str,
) -> dict[str, Any]:
    """Return the JSON of ``augur tracker compare --json`` (SI units)."""
    return {
        "measurements": comparison.measurements,
        "fraction_inside_95": comparison.fraction_inside_95,
        "fraction_interval_95": list(comparison.fraction_interval_95),
        "consistent": comparison.consistent,
        "measured_mean_m": comparison.measured_mean_m.tolist(),
        "measured_std_m": comparison.measured_std_m.tolist(),
        "measured_covariance_m2": comparison.measured_covariance_m2.tolist(),
        "predicted_mean_m": comparison.predicted_mean_m.tolist(),
        "predicted_std_m": comparison.predicted_std_m.tolist(),
        "predicted_covariance_m2": comparison.predicted_covariance_m2.tolist(),
        "combined_std_m": comparison.combined_std_m.tolist(),
        "std_ratio": comparison.std_ratio.tolist(),
        "mean_offset_m": comparison.mean_offset_m.tolist(),
        "mean_offset_mahalanobis": comparison.mean_offset_mahalanobis,
        "k_95": comparison.k_95,
        "tracker": {
            "distance_m": distance_m,
            "mpe_m": mpe_m,
            "mpe_reading": reading,
            "standard_uncertainty_m": u_m,
        },
        "method": result.method,
        "samples": result.samples,
        "warnings": list(result.warnings),
    }


def compare_report(comparison: TrackerComparison, doc: dict[str, Any], source: str) -> str:
    """Return the human-readable report of ``augur tracker compare``."""
    tracker = doc["tracker"]
    low, high = comparison.fraction_interval_95
    lines = [
        f"{source}: {comparison.measurements} readings against the {doc['method']} prediction",
        f"tracker: {tracker['distance_m']:.3f} m away, MPE {tracker['mpe_m'] * M_TO_UM:.1f} um, "
        f"u = {tracker['standard_uncertainty_m'] * M_TO_UM:.2f} um per coordinate "
        f"({tracker['mpe_reading']} reading of the MPE)",
        "",
        f"{'axis':>4} {'measured mean (m)':>18} {'predicted (m)':>14} {'offset (um)':>12} "
        f"{'meas. std (um)':>15} {'model std':>10} {'+tracker':>9} {'ratio':>6}",
    ]
    for k, axis in enumerate("xyz"):
        lines.append(
            f"{axis:>4} {comparison.measured_mean_m[k]:>+18.6f} "
            f"{comparison.predicted_mean_m[k]:>+14.6f} "
            f"{comparison.mean_offset_m[k] * M_TO_UM:>+12.2f} "
            f"{comparison.measured_std_m[k] * M_TO_UM:>15.3g} "
            f"{comparison.predicted_std_m[k] * M_TO_UM:>10.3g} "
            f"{comparison.combined_std_m[k] * M_TO_UM:>9.3g} {comparison.std_ratio[k]:>6.2f}"
        )
    verdict = "consistent with" if comparison.consistent else "NOT consistent with"
    lines += [
        "",
        f"inside the predicted 95 % ellipsoid: {comparison.fraction_inside_95:.1%} "
        f"(95 % interval {low:.1%} to {high:.1%}; {verdict} 95 %)",
        f"mean offset: {comparison.mean_offset_mahalanobis:.2f} standard deviations "
        "(Mahalanobis, combined covariance)",
    ]
    lines += [f"warning: {w}" for w in doc["warnings"]]
    return "\n".join(lines)


def run_compare(args: argparse.Namespace) -> int:
    """Compare tracker readings at one pose with the prediction and print the verdict."""
    from app.cli.analyze import request_from_args
    from app.workflows.analysis import run_analysis

    html = optional_output(args.html, "--html", force=args.force)
    transform = read_transform(args.transform)
    measurements = read_measurements(args.measurements)
    _print_notes(measurements.notes)
    mpe_const = _micrometres(args.tracker_mpe_um, "--tracker-mpe-um")
    mpe_per_m = _micrometres(args.tracker_mpe_um_per_m, "--tracker-mpe-um-per-m")
    result = run_analysis(request_from_args(args), ndig=args.ndig)
    cov_tracker, distance, u = tracker_covariance(
        measurements, mpe_const, mpe_per_m, args.mpe_reading
    )
    points_base = transform.apply(measurements.points_tracker_m)
    comparison = compare_measurements(points_base, result.mean_m, result.covariance_m2, cov_tracker)
    doc = compare_document(
        comparison,
        result,
        distance,
        u,
        float(tracker_mpe_m(distance, mpe_const, mpe_per_m)),
        args.mpe_reading,
    )
    if html is not None:
        from app.formats.figures_nextsteps import tracker_overlay_figure

        write_figure_html(tracker_overlay_figure(points_base, comparison, result), html, "--html")
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(compare_report(comparison, doc, str(args.measurements)))
    return 0


def _micrometres(value: float, flag: str) -> float:
    if not (math.isfinite(value) and 0.0 <= value <= 1000.0):
        raise UsageError(f"{flag} must be in [0, 1000] um, got {value}")
    return value * 1e-6


# --- simulate -----------------------------------------------------------------------------


def _simulation_transform(args: argparse.Namespace) -> RigidTransform:
    from hardware.tracker import DEFAULT_TRACKER2BASE

    return read_transform(args.transform) if args.transform else DEFAULT_TRACKER2BASE


def _check_outputs(args: argparse.Namespace, *flags: str) -> None:
    for flag in flags:
        optional_output(getattr(args, flag[2:].replace("-", "_")), flag, force=args.force)


def run_simulate(args: argparse.Namespace) -> int:
    """Write simulated AT960 readings of repeated approaches to one pose."""
    from app.cli.analyze import request_from_args
    from hardware.tracker import simulate_measurements

    _check_outputs(args, "--out", "--write-transform")
    request = request_from_args(args)
    transform = _simulation_transform(args)
    readings = simulate_measurements(
        request.robot,
        request.inputs,
        args.count,
        np.random.default_rng(request.settings.seed),
        transform,
        noise_scale=args.noise_scale,
    )
    write_measurements(args.out, readings.points_tracker_m, t_s=readings.t_s, force=args.force)
    if args.write_transform:
        write_transform(args.write_transform, transform, force=args.force, source="simulated")
    print(f"wrote {args.count} simulated readings to {args.out}")
    return 0


def run_simulate_pairs(args: argparse.Namespace) -> int:
    """Write simulated registration pairs about a pose."""
    from app.cli.analyze import request_from_args
    from hardware.tracker import simulate_pairs

    _check_outputs(args, "--out", "--write-transform")
    request = request_from_args(args)
    transform = _simulation_transform(args)
    poses, readings = simulate_pairs(
        request.robot,
        request.inputs,
        args.count,
        np.random.default_rng(request.settings.seed),
        transform,
        joint_spread_rad=math.radians(args.spread_deg),
        noise_scale=args.noise_scale,
    )
    ids = [f"P{i + 1}" for i in range(args.count)]
    write_pairs(args.out, readings.points_tracker_m, poses, ids=ids, force=args.force)
    if args.write_transform:
        write_transform(args.write_transform, transform, force=args.force, source="simulated")
    print(f"wrote {args.count} simulated pairs to {args.out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``augur tracker register|compare|simulate|simulate-pairs``."""
    from app.cli.analyze import add_analysis_arguments

    parser = subparsers.add_parser(
        "tracker",
        help=help_of("tracker"),
        description="Validate the predicted position PDF with a laser tracker (Leica "
        "AT960): register its frame to the DH base, then compare repeated readings with "
        "the prediction. File formats: docs/tracker-format.md.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    reg = actions.add_parser(
        "register",
        help="fit the tracker-to-base transform from paired points",
        description="Least-squares rigid fit (Kabsch/Umeyama, det +1) of tracker points to "
        "the model's end points at the recorded poses: p_base = rotation . p_tracker + "
        "translation_m.",
    )
    reg.add_argument(
        "pairs", metavar="PAIRS.csv", help="x_mm,y_mm,z_mm,q1_deg,...,q6_deg,sx_mm,sy_mm,sz_mm[,id]"
    )
    reg.add_argument("--robot", choices=ROBOT_NAMES, default="ur5", help="arm model [ur5]")
    reg.add_argument("--json", action="store_true", help="print JSON (SI units)")
    reg.add_argument("--out", metavar="TRANSFORM.json", help="save the transform")
    reg.add_argument("--html", metavar="FIG.html", help="also write each pair's residual")
    reg.add_argument("--force", action="store_true", help="overwrite an existing --out/--html")
    reg.set_defaults(func=run_register)

    cmp_ = actions.add_parser(
        "compare",
        help="compare readings at one pose with the predicted PDF",
        description="Share of readings inside the predicted 95 % ellipsoid, measured mean "
        "and spread against the prediction. The tracker's MPE enters as a rectangular "
        "bound on each coordinate, u = MPE / sqrt(3) (JCGM 100 4.3.7), added to the "
        "model's covariance.",
    )
    cmp_.add_argument("measurements", metavar="MEAS.csv", help="x_mm,y_mm,z_mm[,id][,t_s]")
    cmp_.add_argument(
        "--transform",
        required=True,
        metavar="TRANSFORM.json",
        help="tracker-to-base transform (augur tracker register --out)",
    )
    cmp_.add_argument(
        "--tracker-mpe-um",
        type=decimal,
        default=AT960_MPE_CONSTANT_M * 1e6,
        metavar="UM",
        help="tracker MPE constant term in um [15, AT960]",
    )
    cmp_.add_argument(
        "--tracker-mpe-um-per-m",
        type=decimal,
        default=AT960_MPE_PER_M * 1e6,
        metavar="UM",
        help="tracker MPE distance term in um/m [6, AT960]",
    )
    cmp_.add_argument(
        "--mpe-reading",
        choices=MPE_READINGS,
        default="rectangular",
        help="MPE as a rectangular bound, u = MPE/sqrt(3) (default), or as "
        "k = 2 expanded uncertainty, u = MPE/2",
    )
    cmp_.add_argument("--json", action="store_true", help="print JSON (SI units)")
    cmp_.add_argument("--html", metavar="FIG.html", help="also write the per-axis overlays")
    cmp_.add_argument("--force", action="store_true", help="overwrite an existing --html")
    add_analysis_arguments(cmp_)
    cmp_.set_defaults(func=run_compare)

    for name, func, what in (
        ("simulate", run_simulate, "readings of repeated approaches to one pose"),
        ("simulate-pairs", run_simulate_pairs, "registration pairs about a pose"),
    ):
        sim = actions.add_parser(
            name,
            help=f"write simulated AT960 {what}",
            description=f"Simulated AT960 {what}: machine errors drawn from the sigma flags, "
            "tracker noise u = MPE(d)/sqrt(3), in the tracker frame of --transform (default: "
            "a tracker 2.8 m from the base).",
        )
        sim.add_argument("--out", required=True, metavar="FILE.csv", help="CSV to write")
        sim.add_argument(
            "--count",
            type=whole_number,
            default=200 if name == "simulate" else 12,
            metavar="N",
            help="number of readings or pairs",
        )
        sim.add_argument(
            "--transform",
            metavar="TRANSFORM.json",
            help="where the simulated tracker stands [2.8 m from the base]",
        )
        sim.add_argument(
            "--write-transform",
            metavar="TRANSFORM.json",
            help="also save the transform used (the answer a registration should find)",
        )
        sim.add_argument(
            "--noise-scale",
            type=decimal,
            default=1.0,
            metavar="F",
            help="multiply the tracker noise [1]",
        )
        if name == "simulate-pairs":
            sim.add_argument(
                "--spread-deg",
                type=decimal,
                default=20.0,
                metavar="DEG",
                help="joint scatter about --joints-deg [20]",
            )
        sim.add_argument("--force", action="store_true", help="overwrite existing files")
        add_analysis_arguments(sim)
        sim.set_defaults(func=func)
