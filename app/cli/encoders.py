"""``augur encoders``: record the joint encoders at standstill and analyse the recording.

- ``augur encoders record --backend sim|live --seconds N --out FILE [--force]`` polls the
  backend for new joint readings (every one the backend streams: 125 Hz on a CB3, 500 Hz
  on an e-Series) while the arm stands still, with progress on stderr, and saves
  ``t_s,q1_rad,...,q6_rad``.
- ``augur encoders analyze FILE [--json] [--html FIG.html]`` prints per joint the mean,
  standard deviation, skewness, excess kurtosis, quantisation step, normality test, drift
  and autocorrelation, and the ``augur analyze`` flags that use the fitted sigmas.
- ``augur encoders propagate FILE --use fitted|empirical`` + the pose/sigma flags of
  ``augur analyze`` propagates the recorded joint distribution to the end point.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from app.cli.arguments import (
    decimal,
    optional_output,
    output_path,
    seed_type,
    write_figure_html,
)
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.formats.encoders import (
    ENCODER_COLUMNS,
    analyze_flags,
    encoder_notes,
    encoder_summary,
    encoder_table,
    statistics_document,
)
from app.formats.tracker import FileFormatError, read_recording, write_recording
from app.workflows.encoders import MAX_SECONDS, record_joints
from hardware.base import Backend, BackendError
from kinematics.encoders import (
    ENCODER_INPUT_USES,
    EncoderStatistics,
    encoder_input_model,
    encoder_statistics,
)


def open_backend_from_args(args: argparse.Namespace, allow_motion: bool = False) -> Backend:
    """Return the backend named by ``--backend`` (the hardware flags apply to the live one).

    The simulation takes its noise figures and limits from the lab configuration, and
    ``--seed`` for repeatable runs.
    """
    from hardware.config import ConfigError, config_from_args
    from hardware.factory import open_backend

    try:
        config = config_from_args(args)
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc
    try:
        backend: Backend = open_backend(
            args.backend, config, allow_motion, seed=getattr(args, "seed", None)
        )
    except BackendError as exc:
        raise UsageError(str(exc)) from exc
    return backend


def statistics_table(stats: EncoderStatistics, source: str) -> str:
    """Return the human-readable report of ``augur encoders analyze``."""
    widths = (5, 14, 15, 7, 7, 11, 9, 17, 6, 7)
    lines = [
        f"{source}: {encoder_summary(stats)}",
        "",
        " ".join(f"{h:>{w}}" for h, w in zip(ENCODER_COLUMNS, widths, strict=True)),
    ]
    for row in encoder_table(stats):
        lines.append(" ".join(f"{c:>{w}}" for c, w in zip(row, widths, strict=True)))
    notes = encoder_notes(stats)
    if notes:
        lines += ["", "notes:"] + [f"  - {note}" for note in notes]
    lines += [
        "",
        "normality: D'Agostino-Pearson K^2 (small p rejects a normal law); std ± its "
        "standard error; drift ± its standard error (AR(1)-inflated).",
        f"use the fitted sigmas: augur analyze ... {analyze_flags(stats)}",
        "this is the encoders' standstill noise, not their +/-0.1 deg accuracy.",
    ]
    return "\n".join(lines)


# --- subcommands --------------------------------------------------------------------------


def _stderr_progress(elapsed: float, total: float, count: int) -> None:
    rate = count / elapsed if elapsed > 0 else 0.0
    text = f"recording {elapsed:5.1f}/{total:g} s, {count} readings ({rate:.0f} Hz)"
    if sys.stderr.isatty():
        print(f"\r{text}", end="", file=sys.stderr, flush=True)
    elif elapsed >= total or int(elapsed) != int(elapsed - 0.2):
        print(text, file=sys.stderr, flush=True)


def _rescue_places(out: Path) -> list[Path]:
    """Return where a recording that could not go to ``out`` is saved instead, in order."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = f"{out.stem or 'recording'}-rescued-{stamp}.csv"
    return [out.parent / name, Path.cwd() / name, Path(tempfile.gettempdir()) / name]


def save_recording(
    out: Path, t_s: NDArray[np.float64], q_rad: NDArray[np.float64], force: bool
) -> Path:
    """Write the recording to ``out``; if that fails, beside it, here or in the temp folder.

    Returns where it was written. Readings are never thrown away: the UsageError raised
    after a failed ``out`` names the file that holds them.
    """
    try:
        write_recording(out, t_s, q_rad, force=force)
        return out
    except (FileFormatError, OSError) as exc:
        problem = str(exc)
    for place in _rescue_places(out):
        try:
            write_recording(place, t_s, q_rad, force=False)
        except (FileFormatError, OSError):
            continue
        raise UsageError(f"{problem}; the {t_s.size} readings are saved in {place}")
    raise UsageError(f"{problem}; no folder could take the {t_s.size} readings either")


def run_record(args: argparse.Namespace) -> int:
    """Record the joints for ``--seconds`` and save the CSV."""
    out = output_path(args.out, "--out", force=args.force)
    if not (math.isfinite(args.seconds) and 0.0 < args.seconds <= MAX_SECONDS):
        raise UsageError(f"--seconds must be in (0, {MAX_SECONDS:g}], got {args.seconds}")
    backend = open_backend_from_args(args, allow_motion=False)
    try:
        print(
            f"recording {backend.name} for {args.seconds:g} s; keep the arm still", file=sys.stderr
        )
        # Ctrl-C ends the recording early and keeps what was read, rather than losing a
        # long recording to a traceback.
        stop = threading.Event()
        previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
        try:
            recording = record_joints(backend, args.seconds, progress=_stderr_progress, stop=stop)
        except BackendError as exc:
            raise UsageError(str(exc)) from exc
        finally:
            signal.signal(signal.SIGINT, previous)
            if sys.stderr.isatty():
                print(file=sys.stderr)
    finally:
        backend.close()
    save_recording(out, recording.t_s, recording.q_rad, args.force)
    early = " (stopped early)" if stop.is_set() else ""
    print(f"wrote {recording.t_s.size} readings to {out}{early}", file=sys.stderr)
    return 0


def run_analyze(args: argparse.Namespace) -> int:
    """Print the statistics of a recording (text or JSON), optionally the histograms."""
    html = optional_output(args.html, "--html", force=args.force)
    recording = read_recording(args.file)
    stats = encoder_statistics(recording.t_s, recording.q_rad)
    if html is not None:
        from app.formats.figures_nextsteps import encoder_histogram_figure

        write_figure_html(encoder_histogram_figure(recording.q_rad, stats), html, "--html")
    if args.json:
        print(json.dumps(statistics_document(stats, str(args.file)), indent=2))
    else:
        print(statistics_table(stats, str(args.file)))
    return 0


def run_propagate(args: argparse.Namespace) -> int:
    """Propagate the recorded joint distribution with the pose and stage flags given."""
    from app.cli.analyze import request_from_args
    from app.workflows.analysis import run_analysis

    recording = read_recording(args.file)
    stats = encoder_statistics(recording.t_s, recording.q_rad)
    request = request_from_args(args)
    budget = request.settings.budget
    if budget.entries or budget.correlations:
        raise UsageError(
            "augur encoders propagate takes the joint errors from the recording and the "
            "stage from its flags; for a whole budget use augur analyze --budget"
        )
    inputs = encoder_input_model(
        stats,
        request.inputs.nominal,
        request.inputs.std[6:],
        use=args.use,
        q_rad=recording.q_rad,
        stage_kind=request.settings.stage_dist,
    )
    method = request.settings.method
    if args.use == "empirical" and method not in ("mc",):
        raise UsageError(
            f"--use empirical needs --method mc (resampling); {method!r} uses only the sigmas"
        )
    result = run_analysis(request, inputs=inputs)
    doc = {
        "file": str(args.file),
        "use": args.use,
        "method": result.method,
        "joint_sigma_rad": inputs.std[:6].tolist(),
        "mean_m": result.mean_m.tolist(),
        "std_m": result.std_m.tolist(),
        "covariance_m2": result.covariance_m2.tolist(),
        "coverage_interval_95_m": result.coverage_interval_95_m.tolist(),
        "samples": result.samples,
        "warnings": list(result.warnings),
    }
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(f"joints from {args.file} ({args.use}), method {result.method}")
        for k, axis in enumerate("xyz"):
            low, high = result.coverage_interval_95_m[k]
            print(
                f"  {axis}: mean {result.mean_m[k]:+.6f} m, std {result.std_m[k] * 1e6:.4g} um, "
                f"95 % [{low:+.6f}, {high:+.6f}] m"
            )
        for warning in result.warnings:
            print(f"  warning: {warning}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``augur encoders record|analyze|propagate``."""
    from hardware.config import add_hardware_arguments

    parser = subparsers.add_parser(
        "encoders",
        help=help_of("encoders"),
        description="Statistics of the UR joint encoders from a standstill recording "
        "(paper, section 4): distribution, quantisation, normality, drift, autocorrelation.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    record = actions.add_parser("record", help="record joint readings while the arm stands still")
    record.add_argument(
        "--backend",
        choices=("sim", "live"),
        default="sim",
        help="simulated machine (default) or the live UR over RTDE",
    )
    record.add_argument(
        "--seconds", type=decimal, required=True, metavar="N", help="recording time in s"
    )
    record.add_argument(
        "--out", required=True, metavar="FILE", help="CSV to write (t_s,q1_rad,...,q6_rad)"
    )
    record.add_argument("--force", action="store_true", help="overwrite an existing --out")
    record.add_argument("--seed", type=seed_type, help="simulation: random seed")
    add_hardware_arguments(record)
    record.set_defaults(func=run_record)

    analyze = actions.add_parser("analyze", help="statistics of a recording")
    analyze.add_argument("file", metavar="FILE", help="CSV recording (t_s,q1_rad,...,q6_rad)")
    analyze.add_argument("--json", action="store_true", help="print JSON instead of a table")
    analyze.add_argument(
        "--html", metavar="FIG.html", help="also write the histograms against the fitted normal"
    )
    analyze.add_argument("--force", action="store_true", help="overwrite an existing --html")
    analyze.set_defaults(func=run_analyze)

    from app.cli.analyze import add_analysis_arguments

    propagate = actions.add_parser(
        "propagate",
        help="propagate the recorded joint distribution to the end point",
        description="Like augur analyze, with the joint uncertainty taken from a recording: "
        "fitted Gaussian sigmas, or the empirical deviations resampled (Monte Carlo).",
    )
    propagate.add_argument("file", metavar="FILE", help="CSV recording")
    propagate.add_argument(
        "--use",
        choices=ENCODER_INPUT_USES,
        default="fitted",
        help="fitted sigmas (default) or the empirical distribution",
    )
    propagate.add_argument("--json", action="store_true", help="print JSON")
    add_analysis_arguments(propagate)
    propagate.set_defaults(func=run_propagate)
