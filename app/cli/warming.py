"""The compiled kernels at a command's start: build them ahead of time, say when they must be
compiled or why numba's JIT runs instead, load them early."""

from __future__ import annotations

import sys
import threading


def _say(command: str, text: str) -> None:
    print(f"augur {command}: {text}", file=sys.stderr, flush=True)


def announce_compiling(command: str) -> bool:
    """Say in one line (stderr) what this run must compile; return whether to build the module.

    The Monte Carlo kernels come compiled ahead of time (``kinematics.aot``) where the
    module has been built; it is built once per machine where a C compiler exists. Where
    it cannot be, one line says why and numba's JIT kernels run (and one more line when
    numba's cache is empty, so that they compile first).
    """
    from kinematics import aot

    reason = aot.unavailable()
    if reason is None:
        if aot.module_path().exists():
            return False
        _say(
            command,
            "compiling the Monte Carlo kernels ahead of time for this machine, once "
            f"(5-60 s), into {aot.cache_dir()}",
        )
        return True
    if not aot.forced_jit():
        _say(command, f"numba's JIT kernels run (about 0.5 s more start-up): {reason}")
    from kinematics import kernels

    if not kernels.cached():
        _say(
            command,
            "compiling the Monte Carlo kernels for this machine, once (about half a "
            "minute); later runs load them from numba's cache",
        )
    return False


def prepare_kernels(command: str) -> None:
    """Build the ahead-of-time module where it must be (saying so), before a one-shot analysis."""
    if not announce_compiling(command):
        return
    from kinematics import aot

    try:
        aot.build()
    except Exception as exc:  # any failure of numba.pycc or the C compiler: JIT instead
        first = (str(exc).strip().splitlines() or [""])[0][:120]
        _say(command, f"compiling failed ({type(exc).__name__}: {first}); numba's JIT kernels run")


def start_warming(command: str) -> threading.Thread:
    """Build or load (compiling, saying so) every compiled kernel on a thread; return it.

    Started before the slow imports of a long-running command (``serve``) so that both
    proceed together, and joined before its first analysis, which then finds every
    kernel ready. A one-shot command only prepares the Monte Carlo's (``prepare_kernels``):
    its own analysis loads the few kernels it uses faster than a warm-up of all of them.
    """
    announce_compiling(command)
    from kinematics import kernels

    thread = threading.Thread(target=kernels.warm, name="augur-warm", daemon=True)
    thread.start()
    return thread
