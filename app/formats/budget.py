"""The uncertainty budget in the units people type: TOML files, ``--input`` and ``--correlate``.

A budget names inputs of ``kinematics.parameters`` (``q1``, ``d1``, ``mount_rx``, ``dT``...)
with a nominal deviation, a standard uncertainty and a distribution, and correlations
between any two of them. The file (``augur analyze --budget``, ``augur serve --budget``,
written by ``augur calibrate fit``) puts the unit in the key name, as ``augur.toml`` does::

    cte_per_k = 23e-6          # optional: expansion coefficient of the links, 1/K

    [inputs.d1]
    value_mm = 0.0             # nominal deviation (optional, default 0)
    sigma_um = 100             # standard uncertainty
    distribution = "normal"    # normal | uniform | triangular | arcsine
    source = "UR5 datasheet"   # optional free text

    [correlation]              # optional: pairs ...
    "theta2,theta3" = 0.4

    [correlation_matrix]       # ... or a full matrix
    names = ["theta2", "a2"]
    matrix = [[1.0, 0.1], [0.1, 1.0]]

Lengths take m, mm, um; angles rad, mrad, urad, deg, arcsec; scale errors ppm; the
temperature K; quantisation counts of ``ENCODER_COUNT_RAD`` (or an angle). Everything is
SI inside (``BudgetEntry.value``, ``.sigma``); the unit typed is kept to write the file back.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.inputs import DISTRIBUTIONS, InputModel, check_covariance, make_inputs
from kinematics.model import INPUT_NAMES, N_INPUTS
from kinematics.parameters import (
    DEFAULT_CTE_PER_K,
    ENCODER_COUNT_RAD,
    GROUP_OF,
    INDEX,
    PARAMETER_NAMES,
    SI_UNITS,
    check_names,
)
from kinematics.statistics import standard_deviations

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

# unit -> (quantity, factor to SI)
UNITS: dict[str, tuple[str, float]] = {
    "m": ("length", 1.0),
    "mm": ("length", 1e-3),
    "um": ("length", 1e-6),
    "rad": ("angle", 1.0),
    "mrad": ("angle", 1e-3),
    "urad": ("angle", 1e-6),
    "deg": ("angle", math.pi / 180.0),
    "arcsec": ("angle", math.pi / 180.0 / 3600.0),
    "ppm": ("ratio", 1e-6),
    "K": ("temperature", 1.0),
    "counts": ("count", ENCODER_COUNT_RAD),
}
_QUANTITY_OF_SI = {"m": "length", "rad": "angle", "1": "ratio", "K": "temperature"}
# Distributions a budget can name (recordings come from ``augur encoders``, not a file).
BUDGET_DISTRIBUTIONS: tuple[str, ...] = tuple(d for d in DISTRIBUTIONS if d != "empirical")


def quantities_of(name: str) -> tuple[str, ...]:
    """Return the quantities input ``name`` may be typed in (``quant`` takes counts or angles)."""
    if name.startswith("quant"):
        return ("count", "angle")
    return (_QUANTITY_OF_SI[SI_UNITS[name]],)


def units_of(name: str) -> tuple[str, ...]:
    """Return the units input ``name`` may be typed in."""
    allowed = quantities_of(name)
    return tuple(u for u, (q, _) in UNITS.items() if q in allowed)


def display_unit(name: str) -> str:
    """Return the unit a budget shows input ``name`` in (um, urad, deg, ppm, counts, K)."""
    if name in INPUT_NAMES:
        return "deg" if name.startswith("q") else "um"
    return {"length": "um", "angle": "urad", "ratio": "ppm", "temperature": "K", "count": "counts"}[
        quantities_of(name)[0]
    ]


def to_si(name: str, value: float, unit: str) -> float:
    """Return ``value`` typed in ``unit`` as SI for input ``name``.

    Raises:
        ValueError: for a unit that is unknown or not a unit of this input.
    """
    if unit not in UNITS:
        raise ValueError(f"{name}: unknown unit {unit!r}; valid units: {', '.join(units_of(name))}")
    if unit not in units_of(name):
        raise ValueError(
            f"{name}: {unit} is not a unit of a {quantities_of(name)[0]}; "
            f"valid units: {', '.join(units_of(name))}"
        )
    return value * UNITS[unit][1]


def from_si(value: float, unit: str) -> float:
    """Return an SI value in ``unit``."""
    return value / UNITS[unit][1]


@dataclass(frozen=True)
class BudgetEntry:
    """One input of the budget.

    Attributes:
        name: A name of ``kinematics.parameters.PARAMETER_NAMES``.
        sigma: Standard uncertainty, SI (>= 0).
        value: Nominal deviation, SI (for q and s names: added to the pose).
        distribution: One of ``BUDGET_DISTRIBUTIONS``.
        unit: The unit it was typed in (kept to write it back).
        source: Where the values come from, free text, or None.
    """

    name: str
    sigma: float
    value: float = 0.0
    distribution: str = "normal"
    unit: str = ""
    source: str | None = None

    def __post_init__(self) -> None:
        check_names([self.name])
        if not math.isfinite(self.sigma) or self.sigma < 0.0:
            raise ValueError(
                f"{self.name}: standard uncertainty {self.sigma!r} must be finite and >= 0"
            )
        if not math.isfinite(self.value):
            raise ValueError(f"{self.name}: value {self.value!r} must be finite")
        if self.distribution not in BUDGET_DISTRIBUTIONS:
            raise ValueError(
                f"{self.name}: distribution {self.distribution!r} is unknown; "
                f"valid: {', '.join(BUDGET_DISTRIBUTIONS)}"
            )
        if not self.unit:
            object.__setattr__(self, "unit", display_unit(self.name))
        elif self.unit not in units_of(self.name):
            to_si(self.name, 0.0, self.unit)  # raises naming the valid units

    @property
    def group(self) -> str:
        """Return the entry's group (encoders, geometry, stage, mounting, thermal)."""
        return GROUP_OF[self.name]


def _default_distribution(name: str) -> str:
    # Quantisation is uniform over one count by its nature.
    return "uniform" if name.startswith("quant") else "normal"


@dataclass(frozen=True)
class UncertaintyBudget:
    """A set of budget entries and correlations, checked.

    Attributes:
        entries: At most one entry per name, in the order of ``PARAMETER_NAMES``.
        correlations: ``(name1, name2, r)`` with name1 before name2 and -1 <= r <= 1.
        cte_per_k: Expansion coefficient of the links (1/K) through which ``dT`` acts.
    """

    entries: tuple[BudgetEntry, ...] = ()
    correlations: tuple[tuple[str, str, float], ...] = ()
    cte_per_k: float = DEFAULT_CTE_PER_K

    def __post_init__(self) -> None:
        by_name = {e.name: e for e in self.entries}
        if len(by_name) != len(self.entries):
            raise ValueError("a budget names each input at most once")
        ordered = tuple(by_name[n] for n in PARAMETER_NAMES if n in by_name)
        object.__setattr__(self, "entries", ordered)
        object.__setattr__(self, "correlations", _checked_pairs(self.correlations))
        if not math.isfinite(self.cte_per_k) or not 0.0 <= self.cte_per_k < 1e-3:
            raise ValueError(
                f"cte_per_k is {self.cte_per_k!r}; it must be in [0, 1e-3) 1/K "
                "(aluminium 23e-6, steel 12e-6)"
            )

    @property
    def names(self) -> tuple[str, ...]:
        """Return the names of the entries."""
        return tuple(e.name for e in self.entries)

    def entry(self, name: str) -> BudgetEntry | None:
        """Return the entry of ``name``, or None."""
        return next((e for e in self.entries if e.name == name), None)

    def merged(self, other: UncertaintyBudget) -> UncertaintyBudget:
        """Return this budget with ``other``'s entries and correlations taking precedence."""
        entries = {e.name: e for e in self.entries}
        entries.update({e.name: e for e in other.entries})
        pairs = {(a, b): r for a, b, r in self.correlations}
        pairs.update({(a, b): r for a, b, r in other.correlations})
        return UncertaintyBudget(
            tuple(entries.values()),
            tuple((a, b, r) for (a, b), r in pairs.items()),
            other.cte_per_k if other.cte_per_k != DEFAULT_CTE_PER_K else self.cte_per_k,
        )

    def to_inputs(self, base: InputModel) -> InputModel:
        """Return ``base`` (the nine pose inputs) with this budget applied.

        Entries for q and s names replace their standard uncertainty and distribution
        and add their value to the pose; the others are appended in the order of
        ``PARAMETER_NAMES``. Correlations make a covariance ``D R D``.

        Raises:
            ValueError: for a correlation matrix that is not positive semi-definite,
                naming its smallest eigenvalue.
        """
        extra = [n for n in self.names if n not in INPUT_NAMES]
        names = INPUT_NAMES + tuple(extra)
        nominal = np.concatenate([base.nominal[:N_INPUTS], np.zeros(len(extra))])
        std = np.concatenate([base.std[:N_INPUTS], np.zeros(len(extra))])
        kinds = list(base.kinds[:N_INPUTS]) + ["normal"] * len(extra)
        empirical: list[Any] = list(base.empirical[:N_INPUTS]) + [None] * len(extra)
        for e in self.entries:
            i = names.index(e.name)
            nominal[i] += e.value
            std[i] = e.sigma
            kinds[i] = e.distribution
            empirical[i] = None
        covariance = None
        if self.correlations or base.covariance is not None:
            covariance = self._covariance(names, std, base)
        return make_inputs(
            nominal,
            std,
            kinds,
            empirical=empirical,
            covariance=covariance,
            names=names,
            cte_per_k=self.cte_per_k,
        )

    def _covariance(
        self, names: tuple[str, ...], std: NDArray[np.float64], base: InputModel
    ) -> NDArray[np.float64]:
        corr = np.eye(len(names))
        if base.covariance is not None:
            d = np.where(base.std > 0.0, base.std, 1.0)
            corr[:N_INPUTS, :N_INPUTS] = base.covariance[:N_INPUTS, :N_INPUTS] / np.outer(d, d)
        for a, b, r in self.correlations:
            for name in (a, b):
                if name not in names:
                    raise ValueError(
                        f"correlation {a},{b}: {name} is not in the budget; give it a sigma"
                    )
            i, j = names.index(a), names.index(b)
            corr[i, j] = corr[j, i] = r
        eig_min = float(np.linalg.eigvalsh(corr).min())
        if eig_min < -1e-12:
            raise ValueError(
                f"the correlation matrix of the budget is not positive semi-definite "
                f"(smallest eigenvalue {eig_min:.3g}); no set of inputs can be correlated so"
            )
        return check_covariance(corr * np.outer(std, std), names)


def _checked_pairs(pairs: Iterable[tuple[str, str, float]]) -> tuple[tuple[str, str, float], ...]:
    out: dict[tuple[str, str], float] = {}
    for a, b, r in pairs:
        check_names([a])
        check_names([b])
        if a == b:
            raise ValueError(f"correlation {a},{b}: an input is fully correlated with itself")
        if not math.isfinite(r) or abs(r) > 1.0:
            raise ValueError(f"correlation {a},{b} = {r!r}: it must be in [-1, 1]")
        key = (a, b) if INDEX[a] < INDEX[b] else (b, a)
        if key in out:
            # One source naming a pair twice is a slip (which value was meant?); a later
            # source overrides an earlier one through ``UncertaintyBudget.merged``.
            raise ValueError(
                f"correlation {key[0]},{key[1]} is given twice ({out[key]:g} and {r:g}); "
                "give each pair once"
            )
        out[key] = float(r)
    return tuple(
        (a, b, r)
        for (a, b), r in sorted(out.items(), key=lambda kv: (INDEX[kv[0][0]], INDEX[kv[0][1]]))
    )


# ---------------------------------------------------------------- command-line flags

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_INPUT_FLAG = re.compile(rf"^\s*(\w+)\s*=\s*({_NUMBER})\s*([A-Za-z]*)\s*(?::\s*(\w+))?\s*$")
_CORRELATE_FLAG = re.compile(rf"^\s*(\w+)\s*,\s*(\w+)\s*=\s*({_NUMBER})\s*$")


def _only_unit(name: str) -> str | None:
    """Return the unit of an input with only one (K, ppm), None where a unit must be typed."""
    units = [u for u in units_of(name) if UNITS[u][0] == quantities_of(name)[0]]
    return units[0] if len(units) == 1 else None


def parse_input_flag(text: str) -> BudgetEntry:
    """Return the entry of ``--input NAME=SIGMA[UNIT][:DIST]`` (e.g. ``d1=0.1mm:uniform``).

    The unit may be left out only where the input has one (dT in K, scale in ppm,
    quant in counts).

    Raises:
        ValueError: one line quoting the flag and what is valid.
    """
    match = _INPUT_FLAG.match(text)
    if match is None:
        raise ValueError(
            f"--input {text!r}: expected NAME=SIGMA[UNIT][:DIST], e.g. d1=0.1mm or "
            "theta2=0.01deg:uniform"
        )
    name, number, unit, dist = match.groups()
    check_names([name])
    if not unit:
        only = _only_unit(name)
        if only is None:
            raise ValueError(f"--input {text!r}: give a unit ({', '.join(units_of(name))})")
        unit = only
    sigma = to_si(name, float(number), unit)
    return BudgetEntry(
        name=name,
        sigma=sigma,
        distribution=dist or _default_distribution(name),
        unit=unit,
        source="command line",
    )


def _pair(text: str, quoted: str) -> tuple[str, str, float]:
    """Return ``(name1, name2, r)`` of ``NAME1,NAME2=R`` (unchecked names and value).

    Raises:
        ValueError: ``quoted`` (how the text is shown) and the valid form.
    """
    match = _CORRELATE_FLAG.match(text)
    if match is None:
        raise ValueError(f"{quoted}: expected NAME1,NAME2=R, e.g. theta2,theta3=0.4")
    a, b, r = match.groups()
    return a, b, float(r)


def parse_correlate_flag(text: str) -> tuple[str, str, float]:
    """Return ``(name1, name2, r)`` of ``--correlate NAME1,NAME2=R``."""
    return _checked_pairs([_pair(text, f"--correlate {text!r}")])[0]


def pairs_from_text(text: str) -> tuple[tuple[str, str, float], ...]:
    """Return the correlations of ``NAME1,NAME2=R`` items separated by ``;`` or new lines.

    The dashboard's correlation box (what ``pairs_to_text`` writes); empty items are
    skipped.

    Raises:
        ValueError: one line quoting the first bad item and what is valid.
    """
    items = (item.strip() for item in re.split(r"[;\n]", text))
    return _checked_pairs([_pair(item, repr(item)) for item in items if item])


def pairs_to_text(pairs: Iterable[tuple[str, str, float]]) -> str:
    """Return ``pairs`` as the text ``pairs_from_text`` reads (``a2,a3=0.4; ...``)."""
    return "; ".join(f"{a},{b}={r:.12g}" for a, b, r in pairs)


def budget_from_flags(
    inputs: Sequence[str], correlate: Sequence[str], cte_per_k: float | None = None
) -> UncertaintyBudget:
    """Return the budget of repeated ``--input`` and ``--correlate`` flags."""
    entries = {}
    for text in inputs:
        entry = parse_input_flag(text)
        entries[entry.name] = entry  # the last flag for a name wins, as argparse does
    pairs = [parse_correlate_flag(t) for t in correlate]
    return UncertaintyBudget(
        tuple(entries.values()),
        tuple(pairs),
        DEFAULT_CTE_PER_K if cte_per_k is None else cte_per_k,
    )


def flags_of(budget: UncertaintyBudget) -> list[str]:
    """Return the ``--input``/``--correlate``/``--cte-per-k`` words that rebuild ``budget``.

    Nominal deviations have no flag; a budget with values needs its file.
    """
    words: list[str] = []
    for e in budget.entries:
        words += ["--input", f"{e.name}={from_si(e.sigma, e.unit):.12g}{e.unit}:{e.distribution}"]
    for a, b, r in budget.correlations:
        words += ["--correlate", f"{a},{b}={r:.12g}"]
    if budget.cte_per_k != DEFAULT_CTE_PER_K:
        words += ["--cte-per-k", f"{budget.cte_per_k:.12g}"]
    return words


# ---------------------------------------------------------------- TOML files

_ENTRY_KEYS = ("value", "sigma")
_TOP_KEYS = {"inputs", "correlation", "correlation_matrix", "cte_per_k"}


def _number(where: str, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where}: {key} = {value!r} is not a finite number")
    return float(value)


def _unit_key(where: str, name: str, key: str) -> tuple[str, str]:
    """Return (``value`` or ``sigma``, unit) of a key like ``sigma_um``."""
    stem, _, unit = key.partition("_")
    if stem not in _ENTRY_KEYS or not unit:
        raise ValueError(
            f"{where}: unknown key {key!r}; valid keys: value_<unit>, sigma_<unit>, "
            f"distribution, source (units of {name}: {', '.join(units_of(name))})"
        )
    if unit not in UNITS or unit not in units_of(name):
        raise ValueError(
            f"{where}: {key}: {unit!r} is not a unit of {name}; valid: {', '.join(units_of(name))}"
        )
    return stem, unit


def _entry_from_table(where: str, name: str, table: object) -> BudgetEntry:
    if not isinstance(table, dict):
        raise ValueError(f"{where}: expected a table [inputs.{name}], got {table!r}")
    found: dict[str, tuple[str, float]] = {}
    text: dict[str, str] = {}
    for key, value in table.items():
        if key in ("distribution", "source"):
            if not isinstance(value, str):
                raise ValueError(f"{where}: {key} must be a string, got {value!r}")
            text[key] = value
            continue
        stem, unit = _unit_key(where, name, key)
        if stem in found:
            raise ValueError(f"{where}: {stem} is given twice ({found[stem][0]} and {unit})")
        found[stem] = (unit, to_si(name, _number(where, key, value), unit))
    if "sigma" not in found and "value" not in found:
        raise ValueError(f"{where}: give sigma_<unit> (and optionally value_<unit>)")
    unit = found.get("sigma", found.get("value", ("", 0.0)))[0]
    try:
        return BudgetEntry(
            name=name,
            sigma=found.get("sigma", (unit, 0.0))[1],
            value=found.get("value", (unit, 0.0))[1],
            distribution=text.get("distribution", _default_distribution(name)),
            unit=unit,
            source=text.get("source"),
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _pairs_from_matrix(where: str, table: object) -> list[tuple[str, str, float]]:
    if not isinstance(table, dict) or set(table) != {"names", "matrix"}:
        raise ValueError(f"{where}: [correlation_matrix] needs exactly names = [...] and matrix")
    names = table["names"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{where}: correlation_matrix names must be a list of input names")
    check_names(names)
    try:
        matrix = np.array(table["matrix"], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{where}: correlation_matrix matrix must be a list of rows of numbers"
        ) from None
    n = len(names)
    if matrix.shape != (n, n) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{where}: correlation_matrix matrix must be finite, {n} x {n}")
    if not np.allclose(np.diag(matrix), 1.0) or not np.allclose(matrix, matrix.T):
        raise ValueError(f"{where}: correlation_matrix must be symmetric with ones on its diagonal")
    return [(names[i], names[j], float(matrix[i, j])) for i in range(n) for j in range(i + 1, n)]


def budget_from_mapping(data: Mapping[str, Any], source: str = "<budget>") -> UncertaintyBudget:
    """Return the budget of parsed TOML ``data`` (units in the key names).

    Raises:
        ValueError: one line naming ``source``, the table and the key at fault.
    """
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ValueError(
            f"{source}: unknown table or key {sorted(unknown)[0]!r}; "
            f"valid: {', '.join(sorted(_TOP_KEYS))}"
        )
    tables = data.get("inputs", {})
    if not isinstance(tables, dict):
        raise ValueError(f"{source}: [inputs] must hold one table per input")
    entries = []
    for name, table in tables.items():
        where = f"{source} [inputs.{name}]"
        if name not in INDEX:
            raise ValueError(
                f"{where}: unknown input {name!r}; valid inputs: {', '.join(PARAMETER_NAMES)}"
            )
        entries.append(_entry_from_table(where, name, table))
    pairs: list[tuple[str, str, float]] = []
    corr = data.get("correlation", {})
    if not isinstance(corr, dict):
        raise ValueError(f'{source}: [correlation] must map "NAME1,NAME2" to a number')
    for key, value in corr.items():
        a, sep, b = key.partition(",")
        if not sep:
            raise ValueError(f'{source} [correlation]: key {key!r} must be "NAME1,NAME2"')
        pairs.append((a.strip(), b.strip(), _number(f"{source} [correlation]", key, value)))
    if "correlation_matrix" in data:
        pairs += _pairs_from_matrix(source, data["correlation_matrix"])
    cte = data.get("cte_per_k", DEFAULT_CTE_PER_K)
    try:
        return UncertaintyBudget(tuple(entries), tuple(pairs), _number(source, "cte_per_k", cte))
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def read_budget(path: str | Path) -> UncertaintyBudget:
    """Return the budget in the TOML file ``path``.

    Raises:
        ValueError: one line naming the file and what is wrong (unreadable, not TOML,
            an unknown input or unit, a bad number, a correlation that is impossible).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read budget file {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ValueError(f"budget file {p} is not UTF-8 text") from None
    return budget_from_text(text, str(p))


def budget_from_text(text: str, source: str = "<budget>") -> UncertaintyBudget:
    """Return the budget of TOML ``text`` (an uploaded file); errors name ``source``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source} is not valid TOML: {exc}") from None
    return budget_from_mapping(data, source)


def _toml_string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
    return f'"{escaped}"'


def budget_to_toml(budget: UncertaintyBudget, *, matrix: bool = False, header: str = "") -> str:
    """Return ``budget`` as TOML text that ``budget_from_text`` reads back to the same budget.

    Args:
        budget: The budget.
        matrix: Write the correlations as one ``[correlation_matrix]`` (what a fit
            produces) instead of ``[correlation]`` pairs.
        header: Comment lines to put on top (without the ``#``).
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    if budget.cte_per_k != DEFAULT_CTE_PER_K:
        lines.append(f"cte_per_k = {budget.cte_per_k:.12g}")
    for e in budget.entries:
        lines += ["", f"[inputs.{e.name}]"]
        if e.value != 0.0:
            lines.append(f"value_{e.unit} = {from_si(e.value, e.unit):.12g}")
        lines.append(f"sigma_{e.unit} = {from_si(e.sigma, e.unit):.12g}")
        lines.append(f'distribution = "{e.distribution}"')
        if e.source:
            lines.append(f"source = {_toml_string(e.source)}")
    if budget.correlations and matrix:
        names = list(dict.fromkeys(n for a, b, _ in budget.correlations for n in (a, b)))
        names.sort(key=INDEX.__getitem__)
        corr = np.eye(len(names))
        for a, b, r in budget.correlations:
            i, j = names.index(a), names.index(b)
            corr[i, j] = corr[j, i] = r
        lines += [
            "",
            "[correlation_matrix]",
            "names = [" + ", ".join(f'"{n}"' for n in names) + "]",
        ]
        rows = ",\n".join("    [" + ", ".join(f"{v:.12g}" for v in row) + "]" for row in corr)
        lines.append(f"matrix = [\n{rows},\n]")
    elif budget.correlations:
        lines += ["", "[correlation]"]
        lines += [f'"{a},{b}" = {r:.12g}' for a, b, r in budget.correlations]
    return "\n".join(lines).lstrip("\n") + "\n"


def budget_from_estimate(
    names: Sequence[str],
    values: ArrayLike,
    covariance: ArrayLike,
    *,
    units: Mapping[str, str] | None = None,
    source: str | None = None,
    cte_per_k: float = DEFAULT_CTE_PER_K,
) -> UncertaintyBudget:
    """Return the budget of an estimate: values (SI), their covariance (SI), Gaussian.

    What a calibration fit reports: each parameter's value and standard uncertainty
    ``sqrt(cov_ii)``, and the correlations ``cov_ij / (u_i u_j)`` (exact zeros left out).
    """
    check_names(names)
    vals = np.asarray(values, dtype=np.float64)
    cov = check_covariance(covariance, names)
    if vals.shape != (len(names),):
        raise ValueError(f"values must have shape ({len(names)},), got {vals.shape}")
    std = standard_deviations(cov)
    entries = tuple(
        BudgetEntry(
            name=n,
            sigma=float(std[i]),
            value=float(vals[i]),
            unit=(units or {}).get(n, display_unit(n)),
            source=source,
        )
        for i, n in enumerate(names)
    )
    pairs = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if cov[i, j] != 0.0 and std[i] > 0.0 and std[j] > 0.0:
                r = float(np.clip(cov[i, j] / (std[i] * std[j]), -1.0, 1.0))
                pairs.append((names[i], names[j], r))
    return UncertaintyBudget(entries, tuple(pairs), cte_per_k)


def budget_of_inputs(
    inputs: InputModel, typed: UncertaintyBudget | None = None
) -> UncertaintyBudget:
    """Return the budget that rebuilds ``inputs`` (with the pose given by the flags).

    Every uncertain input and every nominal deviation becomes an entry, in the unit it
    was typed in where ``typed`` has it; q and s entries carry sigma only (their nominal
    values are the pose). A recorded (empirical) distribution is written as normal with
    its standard deviation, and says so in its source.
    """
    entries = []
    for i, name in enumerate(inputs.names):
        value = 0.0 if name in INPUT_NAMES else float(inputs.nominal[i])
        if inputs.std[i] == 0.0 and value == 0.0:
            continue
        before = typed.entry(name) if typed is not None else None
        kind = inputs.kinds[i]
        source = before.source if before is not None else None
        if kind == "empirical":
            kind, source = "normal", "recorded deviations, written as normal with their std"
        entries.append(
            BudgetEntry(
                name=name,
                sigma=float(inputs.std[i]),
                value=value,
                distribution=kind,
                unit=before.unit if before is not None else display_unit(name),
                source=source,
            )
        )
    pairs = []
    if inputs.covariance is not None:
        std = np.where(inputs.std > 0.0, inputs.std, 1.0)
        corr = inputs.covariance / np.outer(std, std)
        n = inputs.size
        pairs = [
            (inputs.names[i], inputs.names[j], float(np.clip(corr[i, j], -1.0, 1.0)))
            for i in range(n)
            for j in range(i + 1, n)
            if corr[i, j] != 0.0
        ]
    return UncertaintyBudget(tuple(entries), tuple(pairs), inputs.cte_per_k)


@dataclass(frozen=True)
class BudgetRow:
    """One input as a result file documents it (user units).

    Attributes: name, group, unit, value and sigma in ``unit``, distribution, source.
    """

    name: str
    group: str
    unit: str
    value: float
    sigma: float
    distribution: str
    source: str | None = field(default=None)


def input_rows(inputs: InputModel, budget: UncertaintyBudget | None = None) -> list[BudgetRow]:
    """Return every input of ``inputs`` in user units (the budget's typed units where known).

    The value of a q or s input is its nominal reading (the pose), of the others the
    nominal deviation.
    """
    rows = []
    for i, name in enumerate(inputs.names):
        entry = budget.entry(name) if budget is not None else None
        unit = entry.unit if entry is not None else display_unit(name)
        rows.append(
            BudgetRow(
                name=name,
                group=GROUP_OF[name],
                unit=unit,
                value=from_si(float(inputs.nominal[i]), unit),
                sigma=from_si(float(inputs.std[i]), unit),
                distribution=inputs.kinds[i],
                source=entry.source if entry is not None else None,
            )
        )
    return rows
