"""``augur home``: home (reference) the three Zaber stages, on explicit request only.

Homing drives every stage to its home sensor at the end of travel, so it is motion: it is
refused before anything is opened unless ``--allow-motion`` is given. The UR arm is not
touched (it has absolute encoders and needs no homing). The command waits until every
stage reports a reference position, and stops the stages if that does not happen in time
or if it is interrupted (Ctrl+C).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

from app.cli.commands import help_of
from app.cli.errors import UsageError
from hardware.base import Backend, BackendError, Homeable, MotionNotAllowedError
from hardware.config import ConfigError, LabConfig, add_hardware_arguments, config_from_args

_POLL_S = 0.05


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``home`` to the command line."""
    parser = subparsers.add_parser(
        "home",
        help=help_of("home"),
        description="Home the Zaber stages x, y, z (each drives to its home sensor). "
        "Homing moves hardware: it needs --allow-motion.",
    )
    add_hardware_arguments(parser)
    parser.add_argument(
        "--allow-motion",
        action="store_true",
        help="required: homing moves every stage to its end of travel",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="seconds to wait for the connection and for homing to end (default 120); "
        "the stages are stopped when it runs out",
    )
    parser.set_defaults(func=run)


def stages_config(args: argparse.Namespace) -> LabConfig:
    """Return the lab configuration with only the stages in it (homing never opens the arm)."""
    try:
        config = config_from_args(args)
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc
    if config.zaber is None:
        raise UsageError(
            "no Zaber stages configured: give --zaber PORT or set [zaber] connection in "
            f"the configuration ({config.source})"
        )
    return dataclasses.replace(config, ur_host=None)


def run(args: argparse.Namespace) -> int:
    """Home the stages; 0 when every stage is referenced, 1 when homing did not finish."""
    if not args.allow_motion:
        raise UsageError(
            "homing moves every stage to its home sensor: give --allow-motion to allow it "
            "(nothing was sent)"
        )
    if not (math.isfinite(args.timeout) and 1.0 <= args.timeout <= 600.0):
        raise UsageError(f"--timeout {args.timeout} must be in [1, 600] s")
    config = stages_config(args)
    from hardware.live import LiveBackend

    backend = LiveBackend(config, allow_motion=True)
    try:
        return home(backend, args.timeout)
    finally:
        backend.close()


def home(backend: Backend, timeout_s: float) -> int:
    """Home ``backend``'s stages and wait; stop them on timeout or Ctrl+C."""
    if not isinstance(backend, Homeable):
        raise UsageError(f"{backend.name} has no stages to home")
    deadline = time.monotonic() + timeout_s
    while backend.stages_homed() is None:
        if time.monotonic() > deadline:
            raise UsageError(f"{_device_message(backend)}; nothing was sent")
        time.sleep(_POLL_S)
    try:
        backend.home_stages()
        print(f"homing {backend.name}…", flush=True)
        # Firmware (and the emulator) clear the no-reference warning when homing ends.
        while backend.stages_homed() is not True:
            if time.monotonic() > deadline:
                _stop(backend)
                print(
                    f"augur home: homing did not finish within {timeout_s:g} s: stages stopped "
                    f"({_device_message(backend)})",
                    flush=True,
                )
                return 1
            time.sleep(_POLL_S)
    except (MotionNotAllowedError, BackendError) as exc:
        _stop(backend)
        raise UsageError(str(exc)) from exc
    except KeyboardInterrupt:
        _stop(backend)
        raise
    stage = backend.state().stage_m
    where = (
        ""
        if stage is None
        else ": " + ", ".join(f"{a} {v * 1e3:.4f} mm" for a, v in zip("xyz", stage, strict=True))
    )
    print(f"stages homed{where}", flush=True)
    return 0


def _device_message(backend: Backend) -> str:
    return "; ".join(f"{d.name}: {d.message}" for d in backend.state().devices)


def _stop(backend: Backend) -> None:
    try:
        backend.stop()
    except BackendError as exc:
        print(f"augur home: STOP NOT CONFIRMED: {exc}", flush=True)
