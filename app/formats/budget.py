"""Budget files (TOML): named inputs with nominal deviations, uncertainties, correlations.

The schema shared by ``augur analyze --budget``, ``augur serve --budget`` and what
``augur calibrate fit`` writes (units in the key names)::

    [inputs.d1]
    value_mm = 0.0            # nominal deviation (optional, default 0)
    sigma_um = 100            # standard uncertainty
    distribution = "normal"   # normal | uniform | triangular | arcsine
    source = "UR5 datasheet"  # optional free text

    [correlation_matrix]      # a full matrix (what calibrate fit writes)
    names = ["theta2", "a2"]
    matrix = [[1.0, 0.1], [0.1, 1.0]]

``read_budget`` reads that schema back (pairs in ``[correlation]`` or a full matrix).
``budget_text`` / ``write_budget`` write it; values come in SI
(``kinematics.parameters.SI_UNITS``) and are written in the units people read: lengths
as ``value_mm`` / ``sigma_um``, angles as ``value_deg`` / ``sigma_deg``, scale errors in
ppm, temperatures in K.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.formats.tracker import FileFormatError
from kinematics.parameters import ENCODER_COUNT_RAD, SI_UNITS, check_names

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

DISTRIBUTIONS: tuple[str, ...] = ("normal", "uniform", "triangular", "arcsine")
# SI unit -> (value key unit, sigma key unit, factor from SI for each).
_FILE_UNITS: dict[str, tuple[str, float, str, float]] = {
    "m": ("mm", 1e3, "um", 1e6),
    "rad": ("deg", 180.0 / math.pi, "deg", 180.0 / math.pi),
    "1": ("ppm", 1e6, "ppm", 1e6),
    "K": ("K", 1.0, "K", 1.0),
}


@dataclass(frozen=True)
class BudgetEntry:
    """One input of a budget, in SI.

    Attributes:
        name: A name of ``kinematics.parameters``.
        value: Nominal deviation (SI).
        sigma: Standard uncertainty (SI), >= 0.
        distribution: One of ``DISTRIBUTIONS``.
        source: Free text: where the figure comes from.
    """

    name: str
    value: float
    sigma: float
    distribution: str = "normal"
    source: str = ""

    def __post_init__(self) -> None:
        check_names([self.name])
        if not math.isfinite(self.value):
            raise ValueError(f"{self.name}: value {self.value} is not finite")
        if not (math.isfinite(self.sigma) and self.sigma >= 0.0):
            raise ValueError(f"{self.name}: sigma {self.sigma} must be finite and >= 0")
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(
                f"{self.name}: distribution {self.distribution!r} unknown; valid: "
                f"{', '.join(DISTRIBUTIONS)}"
            )


def _number(value: float) -> str:
    # repr is the shortest text that reads back to the same float, and valid TOML.
    return repr(float(value))


def _string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ")
    return f'"{escaped}"'


def budget_text(
    entries: Sequence[BudgetEntry],
    correlation: ArrayLike | None = None,
    header: Sequence[str] = (),
) -> str:
    """Return the TOML text of a budget: one ``[inputs.NAME]`` table per entry.

    Args:
        entries: The inputs, in the order to write them.
        correlation: Shape (n, n), their correlation matrix (symmetric, unit diagonal,
            entries in [-1, 1]), written as ``[correlation_matrix]``; None for none.
        header: Comment lines written at the top (without the ``#``).

    Raises:
        ValueError: A repeated name or a malformed correlation matrix.
    """
    names = check_names([e.name for e in entries])
    lines = [f"# {h}" for h in header]
    for e in entries:
        value_unit, value_factor, sigma_unit, sigma_factor = _FILE_UNITS[SI_UNITS[e.name]]
        lines += [
            "",
            f"[inputs.{e.name}]",
            f"value_{value_unit} = {_number(e.value * value_factor)}",
            f"sigma_{sigma_unit} = {_number(e.sigma * sigma_factor)}",
            f"distribution = {_string(e.distribution)}",
        ]
        if e.source:
            lines.append(f"source = {_string(e.source)}")
    if correlation is not None:
        corr = _check_correlation(np.asarray(correlation, dtype=np.float64), len(names))
        lines += ["", "[correlation_matrix]", "names = [" + ", ".join(map(_string, names)) + "]"]
        lines.append("matrix = [")
        lines += ["  [" + ", ".join(_number(v) for v in row) + "]," for row in corr]
        lines.append("]")
    return "\n".join(lines) + "\n"


def _check_correlation(corr: np.ndarray, n: int) -> np.ndarray:
    if corr.shape != (n, n) or not np.all(np.isfinite(corr)):
        raise ValueError(f"correlation must be a finite ({n}, {n}) matrix, got {corr.shape}")
    # 1e-9: a matrix computed in float64 from a covariance is symmetric to rounding.
    if not np.allclose(corr, corr.T, atol=1e-9) or not np.allclose(np.diag(corr), 1.0):
        raise ValueError("correlation must be symmetric with a unit diagonal")
    return np.clip(0.5 * (corr + corr.T), -1.0, 1.0)


def write_budget(
    path: str | Path,
    entries: Sequence[BudgetEntry],
    correlation: ArrayLike | None = None,
    header: Sequence[str] = (),
    *,
    force: bool = False,
) -> None:
    """Write a budget file (``budget_text``); refuse to replace one unless ``force``."""
    text = budget_text(entries, correlation, header)
    p = Path(path)
    try:
        with open(p, "w" if force else "x", encoding="utf-8") as f:
            f.write(text)
    except FileExistsError:
        raise FileFormatError(f"{p} exists; pass --force to overwrite it") from None
    except OSError as exc:
        raise FileFormatError(f"{p}: cannot write: {exc}") from None


# --- reading ------------------------------------------------------------------------------

# File unit -> (SI unit it converts to, factor to SI).
_TO_SI: dict[str, tuple[str, float]] = {
    "m": ("m", 1.0),
    "mm": ("m", 1e-3),
    "um": ("m", 1e-6),
    "rad": ("rad", 1.0),
    "mrad": ("rad", 1e-3),
    "urad": ("rad", 1e-6),
    "deg": ("rad", math.pi / 180.0),
    "arcsec": ("rad", math.pi / 648000.0),
    "ppm": ("1", 1e-6),
    "K": ("K", 1.0),
    "counts": ("rad", ENCODER_COUNT_RAD),
}


@dataclass(frozen=True)
class Budget:
    """A budget file's content, SI.

    Attributes:
        entries: The inputs in file order.
        correlation: Shape (n, n) over ``entries`` (identity where nothing is given).
    """

    entries: tuple[BudgetEntry, ...]
    correlation: NDArray[np.float64]

    @property
    def names(self) -> tuple[str, ...]:
        """Return the input names in file order."""
        return tuple(e.name for e in self.entries)

    def covariance(self) -> NDArray[np.float64]:
        """Return shape (n, n): ``diag(sigma) R diag(sigma)`` in SI."""
        sigma = np.array([e.sigma for e in self.entries])
        return self.correlation * np.outer(sigma, sigma)


def _quantity(path: Path, name: str, table: dict[str, Any], kind: str) -> float | None:
    """Return the SI value of ``kind_<unit>`` in an input's table, None if absent."""
    keys = [k for k in table if k.startswith(kind + "_")]
    if not keys:
        return None
    if len(keys) > 1:
        raise FileFormatError(f"{path} [inputs.{name}]: {', '.join(keys)} given; give one")
    key = keys[0]
    unit = key[len(kind) + 1 :]
    if unit not in _TO_SI or _TO_SI[unit][0] != SI_UNITS[name]:
        valid = [u for u, (si, _) in _TO_SI.items() if si == SI_UNITS[name]]
        raise FileFormatError(
            f"{path} [inputs.{name}]: unit {unit!r} of {key} does not fit {name}; valid: "
            f"{', '.join(valid)}"
        )
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FileFormatError(f"{path} [inputs.{name}]: {key} = {value!r} is not a finite number")
    return float(value) * _TO_SI[unit][1]


def _entry(path: Path, name: str, table: Any) -> BudgetEntry:
    try:
        check_names([name])
    except ValueError as exc:
        raise FileFormatError(f"{path}: [inputs.{name}]: {exc}") from None
    if not isinstance(table, dict):
        raise FileFormatError(f"{path}: inputs.{name} must be a table")
    sigma = _quantity(path, name, table, "sigma")
    if sigma is None:
        raise FileFormatError(f"{path} [inputs.{name}]: no sigma_<unit> given")
    value = _quantity(path, name, table, "value")
    try:
        return BudgetEntry(
            name,
            0.0 if value is None else value,
            sigma,
            str(table.get("distribution", "normal")),
            str(table.get("source", "")),
        )
    except ValueError as exc:
        raise FileFormatError(f"{path}: {exc}") from None


def _matrix(path: Path, doc: dict[str, Any], names: tuple[str, ...]) -> NDArray[np.float64]:
    corr = np.eye(len(names))
    where = {n: i for i, n in enumerate(names)}
    for pair, value in doc.get("correlation", {}).items():
        a, _, b = pair.partition(",")
        if a.strip() not in where or b.strip() not in where:
            raise FileFormatError(f"{path} [correlation]: {pair!r} names an input not listed")
        i, j = where[a.strip()], where[b.strip()]
        corr[i, j] = corr[j, i] = float(value)
    block = doc.get("correlation_matrix")
    if block is not None:
        try:
            sub_names = [str(n) for n in block["names"]]
            sub = np.array(block["matrix"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise FileFormatError(
                f"{path} [correlation_matrix]: needs names (strings) and matrix (rows of numbers)"
            ) from None
        missing = [n for n in sub_names if n not in where]
        if missing:
            raise FileFormatError(
                f"{path} [correlation_matrix]: {', '.join(missing)} not among the inputs"
            )
        try:
            sub = _check_correlation(sub, len(sub_names))
        except ValueError as exc:
            raise FileFormatError(f"{path} [correlation_matrix]: {exc}") from None
        idx = [where[n] for n in sub_names]
        corr[np.ix_(idx, idx)] = sub
    if np.linalg.eigvalsh(corr)[0] < -1e-9:
        raise FileFormatError(f"{path}: the correlation matrix is not positive semi-definite")
    return corr


def read_budget(path: str | Path, text: str | None = None) -> Budget:
    """Read a budget file (TOML, the module docstring's schema) into SI.

    Args:
        path: The file, or only its name for messages when ``text`` is given.
        text: The file's content, or None to read ``path``.

    Raises:
        FileFormatError: naming the file, the input and the bad key or value.
    """
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8") if text is None else text)
    except FileNotFoundError:
        raise FileFormatError(f"{p}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{p}: not valid TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{p}: cannot read: {exc}") from None
    inputs = doc.get("inputs")
    if not isinstance(inputs, dict) or not inputs:
        raise FileFormatError(f"{p}: no [inputs.NAME] tables")
    entries = tuple(_entry(p, name, table) for name, table in inputs.items())
    names = tuple(e.name for e in entries)
    return Budget(entries, _matrix(p, doc, names))
