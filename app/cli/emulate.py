"""``augur emulate ur|zaber``: run a device emulator on this machine until Ctrl-C.

The emulators let anyone try ``augur status``, ``augur serve --backend live`` or the tests
without the lab's hardware. Only the UR emulator's host is configurable: ur_rtde's ports
are fixed by Universal Robots.
"""

from __future__ import annotations

import argparse

from app.cli.commands import help_of


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``emulate`` with its ``ur`` and ``zaber`` subcommands."""
    parser = subparsers.add_parser(
        "emulate",
        help=help_of("emulate"),
        description="Run a device emulator until Ctrl-C; it prints what it serves.",
    )
    devices = parser.add_subparsers(dest="device", metavar="DEVICE", required=True)

    from hardware.emulators import ur as ur_emulator
    from hardware.emulators import zaber as zaber_emulator

    ur = devices.add_parser(
        "ur",
        help="UR5 controller: RTDE 30004, dashboard 29999, script 30003, primary 30001",
        description=ur_emulator.__doc__.split("\n\n")[0] if ur_emulator.__doc__ else None,
    )
    ur_emulator.add_arguments(ur)
    ur.set_defaults(func=ur_emulator.run)

    zaber = devices.add_parser(
        "zaber",
        help="Zaber ASCII daisy chain of three X-LSM050A-like axes over TCP",
        description=zaber_emulator.__doc__.split("\n\n")[0] if zaber_emulator.__doc__ else None,
    )
    zaber_emulator.add_arguments(zaber)
    zaber.set_defaults(func=zaber_emulator.run)
