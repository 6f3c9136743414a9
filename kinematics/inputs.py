"""Input quantities: nominal values and their probability distributions (JCGM 101 6.4).

An input model holds the nine pose inputs of ``kinematics.model`` (always first) and,
optionally, any further named parameters of ``kinematics.parameters`` (DH errors, mounting,
stage squareness and scale, quantisation, temperature), each with a nominal value and a
distribution given by its standard uncertainty ``u`` (JCGM 101 6.4): Gaussian N(0, u^2),
rectangular on +/- sqrt(3) u, symmetric triangular on +/- sqrt(6) u, arcsine (U-shaped,
a sinusoidally cycling quantity) on +/- sqrt(2) u, or the empirical distribution of
recorded deviations (resampled with replacement). A covariance correlates inputs; the
correlated ones must be Gaussian (drawn jointly through a factor of their covariance),
the others keep their own distributions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.model import INPUT_NAMES, N_INPUTS
from kinematics.parameters import (
    DEFAULT_CTE_PER_K,
    GROUP_OF,
    N_PARAMETERS,
    check_names,
    indices,
)
from kinematics.statistics import standard_deviations

DISTRIBUTIONS: tuple[str, ...] = ("normal", "uniform", "triangular", "arcsine", "empirical")
SQRT3 = float(np.sqrt(3.0))
# Half-width over standard uncertainty of each bounded distribution (JCGM 101 6.4.2-6.4.6).
HALF_WIDTH: dict[str, float] = {
    "uniform": SQRT3,
    "triangular": float(np.sqrt(6.0)),
    "arcsine": float(np.sqrt(2.0)),
}


@dataclass(frozen=True)
class InputModel:
    """The n inputs with their uncertainty (n = 9 for the pose alone).

    Attributes:
        nominal: Shape (n,), nominal joint angles (rad) and stage displacements (m), then
            the nominal deviations of the further parameters (SI units of
            ``kinematics.parameters.SI_UNITS``).
        std: Shape (n,), standard uncertainties in the same units; 0 for an exact input.
        kinds: n distribution names from ``DISTRIBUTIONS``.
        empirical: n entries, each None or a 1-D array of recorded deviations from the
            nominal value (same units), used where the kind is ``"empirical"``.
        covariance: Shape (n, n) or None; where given, inputs are correlated and ``std``
            is the square root of its diagonal.
        names: The n input names: ``INPUT_NAMES`` then further parameter names.
        cte_per_k: Linear expansion coefficient (1/K) through which ``dT`` acts.
    """

    nominal: NDArray[np.float64]
    std: NDArray[np.float64]
    kinds: tuple[str, ...]
    empirical: tuple[NDArray[np.float64] | None, ...]
    covariance: NDArray[np.float64] | None = None
    names: tuple[str, ...] = INPUT_NAMES
    cte_per_k: float = DEFAULT_CTE_PER_K

    @property
    def size(self) -> int:
        """Return the number of inputs n."""
        return len(self.names)

    @property
    def extended(self) -> bool:
        """Return whether inputs beyond the pose matter (uncertain or with a nominal deviation)."""
        extra = slice(N_INPUTS, None)
        return bool(np.any(self.std[extra] > 0.0) or np.any(self.nominal[extra] != 0.0))

    def parameter_vector(self) -> NDArray[np.float64]:
        """Return shape (54,): the nominal values placed in ``kinematics.parameters`` order."""
        x = np.zeros(N_PARAMETERS)
        x[indices(self.names)] = self.nominal
        return x

    def correlated(self) -> NDArray[np.intp]:
        """Return the indices of uncertain inputs correlated with at least one other."""
        if self.covariance is None:
            return np.zeros(0, dtype=np.intp)
        off = self.covariance - np.diag(np.diag(self.covariance))
        return np.flatnonzero(np.any(off != 0.0, axis=1) & (self.std > 0.0))

    @property
    def uncertain(self) -> NDArray[np.intp]:
        """Return the indices of the inputs with a non-zero standard uncertainty."""
        return np.flatnonzero(self.std > 0.0)

    def cov(self) -> NDArray[np.float64]:
        """Return shape (n, n), the input covariance (diagonal unless correlated)."""
        if self.covariance is not None:
            return self.covariance
        return np.diag(self.std**2)


def _vector(values: ArrayLike, n: int, what: str) -> NDArray[np.float64]:
    arr = np.array(values, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {arr.shape}")
    return arr


def _check_names(names: Sequence[str] | None) -> tuple[str, ...]:
    if names is None:
        return INPUT_NAMES
    out = check_names(names)
    if out[:N_INPUTS] != INPUT_NAMES:
        raise ValueError(f"the first nine inputs must be {', '.join(INPUT_NAMES)}")
    return out


def _kinds(kinds: str | Sequence[str], names: tuple[str, ...]) -> tuple[str, ...]:
    out = (kinds,) * len(names) if isinstance(kinds, str) else tuple(kinds)
    if len(out) != len(names):
        raise ValueError(f"kinds must be one name or {len(names)}, got {len(out)}")
    for name, kind in zip(names, out, strict=True):
        if kind not in DISTRIBUTIONS:
            raise ValueError(
                f"distribution {kind!r} of {name} is unknown; valid: {', '.join(DISTRIBUTIONS)}"
            )
    return out


def _empirical(
    empirical: Sequence[ArrayLike | None] | None, names: tuple[str, ...], u: NDArray[np.float64]
) -> list[NDArray[np.float64] | None]:
    """Return the checked recordings; sets ``u`` to their standard deviation where given."""
    samples: list[NDArray[np.float64] | None] = [None] * len(names)
    if empirical is None:
        return samples
    if len(empirical) != len(names):
        raise ValueError(f"empirical must have {len(names)} entries, got {len(empirical)}")
    for i, entry in enumerate(empirical):
        if entry is None:
            continue
        arr = np.asarray(entry, dtype=np.float64).ravel()
        if arr.size < 2 or not np.all(np.isfinite(arr)):
            raise ValueError(
                f"empirical samples of {names[i]} must be at least 2 finite values, "
                f"got {arr.size} values"
            )
        samples[i] = arr
        u[i] = float(np.std(arr, ddof=1))
    return samples


def check_covariance(cov: ArrayLike, names: Sequence[str]) -> NDArray[np.float64]:
    """Return ``cov`` (n, n) after checking it is finite, symmetric and positive semi-definite.

    Raises:
        ValueError: naming the problem; for an indefinite matrix, its smallest eigenvalue.
    """
    n = len(names)
    arr = np.asarray(cov, dtype=np.float64)
    if arr.shape != (n, n) or not np.all(np.isfinite(arr)):
        raise ValueError(f"covariance must be a finite ({n}, {n}) matrix, got shape {arr.shape}")
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=0.0):
        raise ValueError("covariance must be symmetric")
    # Judge definiteness on the correlation scale, where the round-off of a valid matrix
    # is ~1e-16 whatever the inputs' units (m^2 next to K^2).
    d = standard_deviations(arr)
    scale = np.where(d > 0.0, d, 1.0)
    eig_min = float(np.linalg.eigvalsh(arr / np.outer(scale, scale)).min())
    if eig_min < -1e-12:
        raise ValueError(
            f"covariance must be positive semi-definite; smallest eigenvalue {eig_min:.3g} "
            "of its correlation matrix"
        )
    return arr


def make_inputs(
    nominal: ArrayLike,
    std: ArrayLike,
    kinds: str | Sequence[str] = "normal",
    empirical: Sequence[ArrayLike | None] | None = None,
    covariance: ArrayLike | None = None,
    names: Sequence[str] | None = None,
    cte_per_k: float = DEFAULT_CTE_PER_K,
) -> InputModel:
    """Return a checked ``InputModel``.

    Args:
        nominal: Shape (n,), joint angles in rad then stage displacements in m, then the
            nominal deviations of the further parameters in SI units.
        std: Shape (n,), standard uncertainties (SI); ignored where ``empirical``
            samples are given (their standard deviation is used) or ``covariance`` is.
        kinds: One distribution name for all inputs or n names.
        empirical: n entries of recorded deviations or None.
        covariance: Shape (n, n), symmetric positive semi-definite, or None; correlated
            inputs must be ``normal``.
        names: The n input names, ``INPUT_NAMES`` first; None for those nine alone.
        cte_per_k: Expansion coefficient (1/K) for ``dT``, finite and >= 0.

    Raises:
        ValueError: naming the bad input and what is valid.
    """
    input_names = _check_names(names)
    n = len(input_names)
    nom = _vector(nominal, n, "nominal")
    if not np.all(np.isfinite(nom)):
        raise ValueError(f"nominal values must be finite, got {nom.tolist()}")
    u = _vector(std, n, "std")
    for name, value in zip(input_names, u, strict=True):
        if not np.isfinite(value) or value < 0.0:
            raise ValueError(
                f"standard uncertainty of {name} is {value}; it must be finite and >= 0"
            )
    if not np.isfinite(cte_per_k) or cte_per_k < 0.0:
        raise ValueError(f"cte_per_k is {cte_per_k}; it must be finite and >= 0 (1/K)")
    kind_names = _kinds(kinds, input_names)
    samples = _empirical(empirical, input_names, u)
    for name, kind, recorded in zip(input_names, kind_names, samples, strict=True):
        if kind == "empirical" and recorded is None:
            raise ValueError(f"{name} is 'empirical' but no samples were given")
    cov = None
    if covariance is not None:
        cov = check_covariance(covariance, input_names)
        u = standard_deviations(cov)
    model = InputModel(
        nominal=nom,
        std=u,
        kinds=kind_names,
        empirical=tuple(samples),
        covariance=cov,
        names=input_names,
        cte_per_k=float(cte_per_k),
    )
    for i in model.correlated():
        if kind_names[i] != "normal":
            raise ValueError(
                f"{input_names[i]} is correlated but {kind_names[i]!r}; correlated inputs "
                "must be 'normal' (drawn jointly through their covariance)"
            )
    return model


def scale_groups(inputs: InputModel, factors: dict[str, float]) -> InputModel:
    """Return ``inputs`` with the uncertainty of each group multiplied by its factor.

    ``factors`` maps a group of ``kinematics.parameters.GROUPS`` to a factor >= 0; the
    standard uncertainties, the covariance and recorded deviations scale alike (a
    recording's spread scales, its shape stays).
    """
    scale = np.array([factors.get(GROUP_OF[n], 1.0) for n in inputs.names])
    if np.any(~np.isfinite(scale)) or np.any(scale < 0.0):
        raise ValueError(f"group scale factors must be finite and >= 0, got {factors}")
    if np.all(scale == 1.0):
        return inputs
    cov = None if inputs.covariance is None else inputs.covariance * np.outer(scale, scale)
    recorded = tuple(None if r is None else r * scale[i] for i, r in enumerate(inputs.empirical))
    return dataclasses.replace(inputs, std=inputs.std * scale, covariance=cov, empirical=recorded)


def covariance_factor(inputs: InputModel) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Return (indices, factor F) of the correlated inputs: ``F z`` with z ~ N(0, I) draws them.

    eigh, not Cholesky: a positive semi-definite covariance may be singular.
    """
    idx = inputs.correlated()
    if idx.size == 0:
        return idx, np.zeros((0, 0))
    assert inputs.covariance is not None
    vals, vecs = np.linalg.eigh(inputs.covariance[np.ix_(idx, idx)])
    return idx, vecs * np.sqrt(np.clip(vals, 0.0, None))


def draw_one(
    inputs: InputModel, index: int, rng: np.random.Generator, out: NDArray[np.float64]
) -> None:
    """Fill ``out`` (m,) with independent draws of input ``index``'s deviation (JCGM 101 6.4).

    Bounded distributions by inversion of a uniform draw: triangular as the sum of two
    uniforms, arcsine as ``a sin(2 pi U)`` (JCGM 101 6.4.6).
    """
    kind = inputs.kinds[index]
    u = float(inputs.std[index])
    if kind == "normal":
        rng.standard_normal(out=out)
        out *= u
    elif kind == "empirical":
        recorded = inputs.empirical[index]
        assert recorded is not None  # make_inputs guarantees it
        out[:] = recorded[rng.integers(0, recorded.size, out.size)]
    else:
        half = HALF_WIDTH[kind] * u
        rng.random(out=out)
        if kind == "uniform":
            out *= 2.0 * half
            out -= half
        elif kind == "triangular":
            out -= rng.random(out.size)
            out *= half
        else:
            np.sin(2.0 * np.pi * out, out=out)
            out *= half


def fill_deviations(inputs: InputModel, rng: np.random.Generator, buf: NDArray[np.float64]) -> None:
    """Fill ``buf`` (n, m) with m draws of the n input deviations; exact inputs stay zero.

    Correlated inputs come from the covariance factor, the others one by one.
    """
    idx, factor = covariance_factor(inputs)
    if idx.size:
        buf[idx] = factor @ rng.standard_normal((idx.size, buf.shape[1]))
    joint = set(idx.tolist())
    for i in inputs.uncertain:
        if int(i) not in joint:
            draw_one(inputs, int(i), rng, buf[i])


def sample_deviations(inputs: InputModel, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """Draw ``n`` deviations of the inputs from their nominal values.

    Args:
        inputs: The input model.
        n: Number of trials, > 0.
        rng: The random generator (JCGM 101 6.4; numpy's PCG64 by default).

    Returns:
        Shape (n, inputs.size), deviations in SI units; exact inputs give zero columns.
    """
    buf = np.zeros((inputs.size, n))
    fill_deviations(inputs, rng, buf)
    return buf.T.copy()


def input_pdf(inputs: InputModel, index: int, grid: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the PDF of input ``index``'s deviation on ``grid`` (units of the input).

    Normal, uniform, triangular and arcsine are analytic (the arcsine density is infinite
    at its bounds and shown as such where a grid point falls on them); empirical is a
    histogram on the grid's bins. Same shape as ``grid``; an exact input has no density.
    """
    u = inputs.std[index]
    kind = inputs.kinds[index]
    if u == 0.0:
        return np.zeros_like(grid)
    if kind == "normal":
        return np.exp(-0.5 * (grid / u) ** 2) / (u * np.sqrt(2.0 * np.pi))
    if kind in HALF_WIDTH:
        half = HALF_WIDTH[kind] * u
        inside = np.abs(grid) < half
        if kind == "uniform":
            return np.where(np.abs(grid) <= half, 0.5 / half, 0.0)
        if kind == "triangular":
            return np.where(inside, (half - np.abs(grid)) / half**2, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(inside, 1.0 / (np.pi * np.sqrt(half**2 - grid**2)), 0.0)
    recorded = inputs.empirical[index]
    assert recorded is not None
    edges = np.concatenate(
        [
            [grid[0] - (grid[1] - grid[0]) / 2],
            (grid[1:] + grid[:-1]) / 2,
            [grid[-1] + (grid[-1] - grid[-2]) / 2],
        ]
    )
    density, _ = np.histogram(recorded, bins=edges, density=True)
    return density
