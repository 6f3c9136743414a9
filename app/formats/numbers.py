"""Numbers as people type them into flags and files: ASCII decimals only.

Python's ``float`` and ``int`` also read Arabic-Indic (``"١٢"``) and full-width (``"１２"``)
digits, digit-group underscores (``"1_0"``), ``"nan"`` and ``"infinity"``. A file or flag
holding any of these is almost always a paste or locale accident, so every number the
command line and the file readers take goes through :func:`parse_decimal` or
:func:`parse_integer`, which accept only ``[+-]digits[.digits][e[+-]digits]`` in ASCII and
finite values.
"""

from __future__ import annotations

import math
import re

_DECIMAL = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_INTEGER = re.compile(r"[+-]?[0-9]+")
_NON_FINITE = {"nan", "inf", "infinity"}
# Numbers longer than this are refused before conversion: int('9' * 10**6) is slow and
# Python 3.11 refuses it with its own message; no physical value needs 64 characters.
MAX_NUMBER_CHARS = 64


def _shown(text: str) -> str:
    """Return ``text`` quoted for a message, cut to a readable length."""
    return repr(text) if len(text) <= 40 else repr(text[:37] + "...")


def parse_decimal(text: str) -> float:
    """Return the finite float written in ``text`` (ASCII decimal, optional exponent).

    Raises:
        ValueError: ``text`` is not such a number, or it overflows to infinity; the
            message quotes the text.
    """
    stripped = text.strip()
    if stripped.lower().lstrip("+-") in _NON_FINITE:
        raise ValueError(f"{_shown(text)} is not a finite number")
    if len(stripped) > MAX_NUMBER_CHARS or not _DECIMAL.fullmatch(stripped):
        raise ValueError(f"{_shown(text)} is not a number (ASCII digits, e.g. -1.5 or 2e-3)")
    value = float(stripped)
    if not math.isfinite(value):
        raise ValueError(f"{_shown(text)} is too large (beyond the float range)")
    return value


def parse_integer(text: str) -> int:
    """Return the integer written in ``text``: ASCII digits, or a whole number like ``1e6``.

    Raises:
        ValueError: ``text`` is not a whole number; the message quotes the text.
    """
    stripped = text.strip()
    if len(stripped) <= MAX_NUMBER_CHARS and _INTEGER.fullmatch(stripped):
        return int(stripped)
    try:
        value = parse_decimal(stripped)
    except ValueError:
        raise ValueError(f"{_shown(text)} is not a whole number (ASCII digits)") from None
    if value != math.floor(value):
        raise ValueError(f"{_shown(text)} is not a whole number")
    return int(value)
