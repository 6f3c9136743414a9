"""Flag values shared by every subcommand: numbers, number lists and output files.

Every number on the command line is read by :func:`app.formats.numbers.parse_decimal` or
:func:`~app.formats.numbers.parse_integer` (ASCII decimals only, finite), through the
``type=`` factories here or :func:`parse_numbers` for comma-separated lists, so a bad value
is refused in one line that names the flag, quotes the value and states the valid range.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable
from pathlib import Path

from app.cli.errors import UsageError
from app.formats.numbers import parse_decimal, parse_integer

# A word that is a number or a comma-separated list of numbers, e.g. ``-30,-60,90``: a value,
# never an option, although it starts with "-" (argparse alone reads only "-1" or "-.5").
NUMBER_WORD = re.compile(r"-[0-9.][0-9.eE+\-]*(?:,\s*[+-]?[0-9.][0-9.eE+\-]*)*")

SEED_MAX = 2**63 - 1  # numpy's SeedSequence takes any non-negative int; 63 bits stay printable


def is_number_word(word: str) -> bool:
    """Return True if ``word`` is a negative number or a list of numbers starting with one."""
    return NUMBER_WORD.fullmatch(word) is not None


def _range_text(lo: float, hi: float, unit: str) -> str:
    return f"[{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")


def number_type(lo: float, hi: float, unit: str = "") -> Callable[[str], float]:
    """Return an argparse ``type`` reading one number in ``[lo, hi]`` (in ``unit``)."""

    def number(text: str) -> float:
        try:
            value = parse_decimal(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is outside {_range_text(lo, hi, unit)}")
        return value

    number.__name__ = "number"
    return number


def integer_type(lo: int, hi: int) -> Callable[[str], int]:
    """Return an argparse ``type`` reading one whole number in ``[lo, hi]``."""

    def integer(text: str) -> int:
        try:
            value = parse_integer(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is outside [{lo}, {hi}]")
        return value

    integer.__name__ = "integer"
    return integer


seed_type = integer_type(0, SEED_MAX)
"""The ``type`` of every ``--seed``: a non-negative integer below 2^63."""


def parse_numbers(
    text: str,
    count: int,
    flag: str,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    unit: str = "",
    broadcast: bool = True,
) -> tuple[float, ...]:
    """Return ``count`` comma-separated numbers of ``text``, or a UsageError naming ``flag``.

    Args:
        text: The flag's value, e.g. ``"-30,-60,90,-120,-90,0"``.
        count: How many numbers the flag takes.
        flag: The flag's name, for messages.
        lo: Smallest allowed value (inclusive).
        hi: Largest allowed value (inclusive).
        unit: The unit of ``lo`` and ``hi``, for messages.
        broadcast: Accept one number for all ``count`` (e.g. ``--joint-sigma-deg 0.05``).
    """
    parts = [p.strip() for p in text.split(",")]
    if broadcast and len(parts) == 1 and count > 1 and parts[0] != "":
        parts = parts * count
    if len(parts) != count:
        raise UsageError(
            f"{flag} needs {count} comma-separated numbers, got {len(parts)}: {text!r}"
        )
    values = []
    for p in parts:
        try:
            v = parse_decimal(p)
        except ValueError as exc:
            raise UsageError(f"{flag}: {exc}") from None
        if not lo <= v <= hi:
            raise UsageError(f"{flag}: {p} is outside {_range_text(lo, hi, unit)}")
        values.append(v)
    return tuple(values)


def output_path(text: str, flag: str, *, force: bool) -> Path:
    """Return the file ``flag`` names after checking it can be written, before any work.

    Refuses an empty name, a folder, a missing or read-only folder, and an existing file
    without ``--force``, each in one line naming ``flag``.
    """
    if not text.strip():
        raise UsageError(f"{flag} is empty; give a file name")
    path = Path(text)
    if path.is_dir():
        raise UsageError(f"{flag} {text}: is a folder; give a file name")
    parent = path.parent
    if not parent.is_dir():
        raise UsageError(f"{flag} {text}: the folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {text}: the folder {str(parent)!r} is not writable")
    if path.exists():
        if not force:
            raise UsageError(f"{flag} {text} exists; pass --force to overwrite it")
        if not os.access(path, os.W_OK):
            raise UsageError(f"{flag} {text}: the file is not writable")
    return path


def write_text_output(path: Path, text: str, flag: str) -> None:
    """Write ``text`` to ``path`` (checked by :func:`output_path`); one line on failure."""
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot write: {exc.strerror or exc}") from None


decimal = number_type(-math.inf, math.inf)
"""The ``type`` of a number flag whose range its command checks: ASCII decimal, finite."""

whole_number = integer_type(-(2**63), 2**63 - 1)
"""The ``type`` of a count flag whose range its command checks: ASCII whole number."""


def optional_output(text: str | None, flag: str, *, force: bool) -> Path | None:
    """Return :func:`output_path` of an optional flag, None when it was not given."""
    return None if text is None else output_path(text, flag, force=force)


def write_figure_html(figure: object, path: Path, flag: str) -> None:
    """Write a plotly figure as HTML to a checked ``path``, with ``plotly.min.js`` beside it.

    The page loads plotly.js from that file, written once per folder (as a reports folder
    shares one), not from plotly's CDN: a lab PC without internet shows the figure too.
    """
    from app.formats.report import PLOTLY_JS, shared_plotly_js

    html = figure.to_html(include_plotlyjs=PLOTLY_JS)  # type: ignore[attr-defined]
    write_text_output(path, html, flag)
    try:
        shared_plotly_js(path.parent)
    except OSError as exc:
        raise UsageError(
            f"{flag} {path.parent / PLOTLY_JS}: cannot write: {exc.strerror or exc}"
        ) from None
