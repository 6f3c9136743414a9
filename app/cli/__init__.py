"""The ``augur`` command line: one subcommand a module, each with ``register(subparsers)``.

Every subcommand module defines ``register(subparsers)`` that adds its parser and sets
``func`` to a callable taking the parsed namespace and returning an exit status. Only the
module of the subcommand being run is imported (``app.cli.commands`` lists them with their
help), so ``augur --help`` and ``augur analyze`` pay for nothing else. Errors meant for the
user are raised as ``UsageError`` (or ``ValueError`` from the maths) and printed as one
line on stderr with exit status 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import faulthandler
import gc
import importlib
import sys
import warnings
from collections.abc import Sequence
from typing import NoReturn

from app.cli.arguments import is_number_word
from app.cli.commands import COMMANDS
from app.cli.errors import UsageError

__all__ = ["UsageError", "build_parser", "main"]

# Seconds the interpreter's teardown may take after a command is done (``entry``); it
# takes well under one.
EXIT_LIMIT_S = 30.0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (exit status 2).

    A word such as ``-30,-60,90,-120,-90,0`` or ``-1e-3`` is a flag's value, not an
    unknown option: ``--joints-deg -30,-60,...`` works as well as ``--joints-deg=-30,...``.
    """

    def _parse_optional(self, arg_string: str):  # type: ignore[no-untyped-def]
        if is_number_word(arg_string):
            return None
        return super()._parse_optional(arg_string)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _chosen_command(argv: Sequence[str]) -> str | None:
    """Return the subcommand named in ``argv`` (the first word that is not an option)."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Return the top-level parser.

    Args:
        command: The subcommand whose module is imported to register its full parser; the
            others get a placeholder with their help only. None imports every module
            (documentation tools, tests of every parser).
    """
    parser = _Parser(
        prog="augur",
        description=(
            "Uncertainty of the tool point of an augmented UR5 + 3-axis Zaber stage: "
            "analysis, dashboard, hardware."
        ),
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        if command is None or name == command:
            importlib.import_module(module).register(subparsers)
        else:
            subparsers.add_parser(name, help=help_text)
    return parser


def _run_quietly(args: argparse.Namespace) -> int | None:
    """Run the chosen command; floating-point warnings become one note line on stderr.

    Inputs are bounded so that the maths stays finite; if numpy still warns, the user gets
    a plain sentence rather than numpy's file, line and source text. A kernel that must be
    compiled first is said in one line too (``warming.saying_when_compiling``).
    """
    from app.cli.warming import saying_when_compiling

    with warnings.catch_warnings(record=True) as caught, saying_when_compiling(args.command):
        warnings.simplefilter("always", RuntimeWarning)
        status: int | None = args.func(args)
    problems = sorted({str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)})
    if problems:
        print(
            f"augur {args.command}: note: the computation met a floating-point problem "
            f"({'; '.join(problems)}); check the results against another method",
            file=sys.stderr,
        )
    for w in caught:
        if not issubclass(w.category, RuntimeWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    words = list(sys.argv[1:] if argv is None else argv)
    command = _chosen_command(words)
    parser = build_parser(command if command is not None else "")
    args = parser.parse_args(words)
    try:
        status = _run_quietly(args)
    except (UsageError, ValueError) as exc:
        print(f"augur {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"augur {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader (e.g. ``| head``) went away: not an error of ours.
        sys.stderr.close()
        return 0
    return int(status or 0)


def entry() -> NoReturn:
    """The ``augur`` command (and ``python -m app``): run ``main``, exit with its status.

    The interpreter's teardown collects the garbage of every module it clears: in a
    process that has loaded viser, trimesh, numba and pinocchio (``augur serve``) that
    took 0.5-0.8 s of CPU and over a second after "stopped". The command is done by
    then (its files closed, its servers stopped), so the objects alive at the end are
    frozen (``gc.freeze``): teardown still runs every ``atexit`` hook and frees what
    reference counting frees, and leaves any remaining cycles to the end of the process.
    Only here: ``main`` itself also runs inside other processes (the tests).

    The teardown also joins every thread that is not a daemon and runs the ``atexit``
    hooks (those of thread pools join their threads). One that never ends would keep a
    finished command, or a stopped ``augur serve``, alive for good, holding its port,
    its terminal or a CI job. After ``EXIT_LIMIT_S`` a watchdog of the interpreter's own
    (``faulthandler``, a C thread that needs no lock of Python's) prints every thread's
    stack, under "Timeout", and ends the process with status 1.
    """
    status = main()
    gc.freeze()
    faulthandler.dump_traceback_later(EXIT_LIMIT_S, exit=True)
    sys.exit(status)


if __name__ == "__main__":
    entry()
