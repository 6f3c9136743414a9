"""The compiled kernels at a command's start: say when they must be compiled, load them early."""

from __future__ import annotations

import sys
import threading


def announce_compiling(command: str) -> None:
    """Say in one line (stderr) when the kernels are not cached and this run compiles them."""
    from kinematics import kernels

    if not kernels.cached():
        print(
            f"augur {command}: compiling the Monte Carlo kernels for this machine, once "
            "(about half a minute); later runs load them from numba's cache",
            file=sys.stderr,
            flush=True,
        )


def start_warming(command: str) -> threading.Thread:
    """Load (or compile, saying so) every compiled kernel on a thread; return the thread.

    Started before the slow imports of a long-running command (``serve``) so that both
    proceed together, and joined before its first analysis, which then finds every
    kernel ready. A one-shot command only announces (``announce_compiling``): its own
    analysis loads the few kernels it uses faster than a warm-up of all of them.
    """
    announce_compiling(command)
    from kinematics import kernels

    thread = threading.Thread(target=kernels.warm, name="augur-warm", daemon=True)
    thread.start()
    return thread
