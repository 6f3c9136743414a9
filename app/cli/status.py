"""``augur status``: say which hardware answers, its state and pose, or why not.

Opens the live backend with motion NOT allowed (status never moves anything), waits
briefly for each configured device, prints one line per device (plus its pose), and exits
with status 2 when no device is reachable.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from app.cli.arguments import decimal
from app.cli.commands import help_of
from app.cli.errors import UsageError
from hardware.base import BackendError, DeviceHealth
from hardware.config import ConfigError, add_hardware_arguments, config_from_args

_GRACE_S = 1.0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``status`` to the command line."""
    parser = subparsers.add_parser(
        "status",
        help=help_of("status"),
        description="Connect to the configured UR5 and Zaber chain without moving them "
        "and print each device's state and pose.",
    )
    add_hardware_arguments(parser)
    parser.add_argument(
        "--timeout",
        type=decimal,
        default=3.0,
        metavar="S",
        help="seconds to wait for the devices (default 3)",
    )
    parser.set_defaults(func=run)


def _settled(health: DeviceHealth) -> bool:
    """Return True once a device connected or its first attempt failed."""
    return health.connected or health.message != "connecting"


def _print_health(health: DeviceHealth) -> None:
    """Print a device's state: on stdout when it answers, its error on stderr when not."""
    status = "connected" if health.connected else "NOT CONNECTED"
    message = health.message.removeprefix("connected; ").removeprefix("connected")
    stream = sys.stdout if health.connected else sys.stderr
    print(f"{health.name}: {status}" + (f"; {message}" if message else ""), file=stream)


def run(args: argparse.Namespace) -> int:
    """Print the status of each configured device; 0 if any answers, else 2."""
    if not (math.isfinite(args.timeout) and 0.1 <= args.timeout <= 60.0):
        raise UsageError(f"--timeout {args.timeout} must be in [0.1, 60] s")
    try:
        config = config_from_args(args)
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc
    from hardware.live import LiveBackend

    backend = LiveBackend(config, allow_motion=False)
    try:
        start = time.monotonic()
        state = backend.state()
        while time.monotonic() - start < args.timeout:
            state = backend.state()
            ready = (config.ur_host is None or state.joints_rad is not None) and (
                config.zaber is None or state.stage_m is not None
            )
            # A failed first attempt is final enough for a status line, but give a device
            # that just failed a second to come up (e.g. a chain still answering detection).
            settled = all(_settled(h) for h in state.devices)
            if ready or (settled and time.monotonic() - start > _GRACE_S):
                break
            time.sleep(0.05)
        if backend.arm is not None:
            _print_health(backend.arm.health())
            if state.joints_rad is not None:
                degrees = ", ".join(f"{math.degrees(v):.3f}" for v in state.joints_rad)
                print(f"  joints: [{degrees}] deg")
                try:
                    cal = backend.read_ur_calibration()
                    print(
                        f"  calibration: status {cal.calibration_status}, delta_theta "
                        f"[{', '.join(f'{v:.3g}' for v in cal.delta_theta)}] rad"
                    )
                except BackendError as exc:
                    print(f"  calibration: not read: {exc}", file=sys.stderr)
        if backend.stages is not None:
            _print_health(backend.stages.health())
            if state.stage_m is not None:
                mm = ", ".join(
                    f"{a} {v * 1e3:.4f}" for a, v in zip("xyz", state.stage_m, strict=True)
                )
                print(f"  stage: {mm} mm")
        reachable = state.joints_rad is not None or state.stage_m is not None
    finally:
        backend.close()
    return 0 if reachable else 2
