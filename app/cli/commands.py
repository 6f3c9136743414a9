"""The subcommands: each name, its module and its one-line help.

Kept apart from the modules so that ``augur --help`` and the parser of one subcommand can
be built without importing the others (each pulls in numpy, scipy, viser or a vendor SDK).
"""

from __future__ import annotations

COMMANDS: dict[str, tuple[str, str]] = {
    "analyze": (
        "app.cli.analyze",
        "propagate joint and stage uncertainty to the stage end point",
    ),
    "bench": ("app.cli.bench", "print speed figures against baselines measured in the same run"),
    "emulate": (
        "app.cli.emulate",
        "run a UR5 or Zaber emulator (for trying augur without hardware)",
    ),
    "status": (
        "app.cli.status",
        "show which hardware (UR5, Zaber stages) is connected and where it is",
    ),
    "home": (
        "app.cli.home",
        "home the Zaber stages (moves them; needs --allow-motion)",
    ),
    "serve": ("app.cli.serve", "open the 3-D uncertainty dashboard in a browser"),
    "encoders": (
        "app.cli.encoders",
        "record the joint encoders at standstill and analyse their statistics",
    ),
    "tracker": (
        "app.cli.tracker",
        "laser-tracker registration and validation of the predicted PDF",
    ),
    "plan": (
        "app.cli.plan",
        "find the least-uncertain configurations that reach a target point",
    ),
    "map": (
        "app.cli.map",
        "map the least uncertainty reachable over a plane of target points",
    ),
    "calibrate": (
        "app.cli.calibrate",
        "calibrate the arm from laser-tracker pairs: plan, collect, fit, validate",
    ),
    "finepos": (
        "app.cli.finepos",
        "closed-loop fine positioning: arm near the target, stage corrects on tracker feedback",
    ),
}
"""Subcommand name -> (module defining ``register(subparsers)``, one-line help)."""


def help_of(name: str) -> str:
    """Return the one-line help of subcommand ``name``."""
    return COMMANDS[name][1]
