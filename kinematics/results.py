"""Result types shared by every propagation method.

Positions are of the stage end point in the DH base frame (m); covariances in m^2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # only annotations name it: inputs uses the statistics, which use these
    from kinematics.inputs import InputModel

METHODS: tuple[str, ...] = ("linear", "second-order", "mc", "lotus")


@dataclass(frozen=True)
class Ellipsoid:
    """A coverage region ``(y - c)^T U^-1 (y - c) <= k^2`` (JCGM 102 7.7).

    Attributes:
        center_m: Shape (3,), centre in m.
        semi_axes_m: Shape (3,), semi-axis lengths in m, largest first.
        axes: Shape (3, 3), column i is the unit direction of semi-axis i.
        k: Coverage factor (square root of the chi-square quantile, or from Monte Carlo).
        coverage: Coverage probability, e.g. 0.95.
    """

    center_m: NDArray[np.float64]
    semi_axes_m: NDArray[np.float64]
    axes: NDArray[np.float64]
    k: float
    coverage: float


@dataclass(frozen=True)
class AxisPdf:
    """The PDF of one position coordinate, ready to plot.

    Attributes:
        grid_m: Shape (n,), bin centres (m, absolute base-frame coordinate).
        density_per_m: Shape (n,), probability density in 1/m.
        kind: ``"discrete"`` (lotus, exact on its bins), ``"histogram"`` (mc) or
            ``"gaussian"`` (linear, second-order).
    """

    grid_m: NDArray[np.float64]
    density_per_m: NDArray[np.float64]
    kind: str


@dataclass(frozen=True)
class Budget:
    """First-order uncertainty budget: each input's share of each axis' variance (JCGM 100 5.1).

    The first-order variance of axis a is the sum of the inputs' contributions
    ``(J_aj u_j)^2`` and of the correlation terms ``sum_{i != j} J_ai cov_ij J_aj``;
    shares divide both by that variance, so per axis ``shares`` plus
    ``correlation_shares`` sum to 1 (zeros where the variance vanishes). The total share
    divides the sums over the three axes by the trace, so it ranks the sources of the
    radial spread. Groups (``kinematics.parameters.GROUPS``) add up their inputs.

    Attributes:
        input_names: The n input names.
        contributions_m2: Shape (3, n), ``(J_aj u_j)^2`` in m^2.
        shares: Shape (3, n), contributions over the axis variance.
        groups: n group names, one per input.
        correlation_m2: Shape (3,), the correlation terms of each axis variance (m^2).
        variance_m2: Shape (3,), the first-order variance of each axis (m^2).
        mc_variance_m2: Shape (3, n), Monte Carlo one-at-a-time variances (each uncertain
            input drawn alone through the exact model), where first order failed
            validation; else None.
    """

    input_names: tuple[str, ...]
    contributions_m2: NDArray[np.float64]
    shares: NDArray[np.float64]
    groups: tuple[str, ...] = ()
    correlation_m2: NDArray[np.float64] | None = None
    variance_m2: NDArray[np.float64] | None = None
    mc_variance_m2: NDArray[np.float64] | None = None

    @property
    def mc_shares(self) -> NDArray[np.float64] | None:
        """Return shape (3, n): one-at-a-time variances over their sum per axis, or None."""
        if self.mc_variance_m2 is None:
            return None
        total = self.mc_variance_m2.sum(axis=1, keepdims=True)
        return np.divide(
            self.mc_variance_m2, total, out=np.zeros_like(self.mc_variance_m2), where=total > 0
        )

    @property
    def mc_total_shares(self) -> NDArray[np.float64] | None:
        """Return shape (n,): one-at-a-time variances summed over the axes, over their sum."""
        if self.mc_variance_m2 is None:
            return None
        per_input = self.mc_variance_m2.sum(axis=0)
        total = per_input.sum()
        return per_input / total if total > 0 else np.zeros_like(per_input)

    def _variance(self) -> NDArray[np.float64]:
        if self.variance_m2 is not None:
            return self.variance_m2
        return self.contributions_m2.sum(axis=1)

    @property
    def correlation_shares(self) -> NDArray[np.float64]:
        """Return shape (3,): the correlation terms' share of each axis variance."""
        if self.correlation_m2 is None:
            return np.zeros(3)
        var = self._variance()
        return np.divide(
            self.correlation_m2, var, out=np.zeros(3), where=self.shares.sum(axis=1) > 0.0
        )

    @property
    def total_shares(self) -> NDArray[np.float64]:
        """Return shape (n,): each input's share of the trace of the position covariance."""
        trace = float(self._variance().sum())
        if trace <= 0.0 or not np.any(self.shares):
            return np.zeros(len(self.input_names))
        return self.contributions_m2.sum(axis=0) / trace

    @property
    def group_names(self) -> tuple[str, ...]:
        """Return the groups present, in the order they first appear."""
        return tuple(dict.fromkeys(self.groups))

    def group_sum(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return ``values`` (..., n) summed per group, shape (..., len(group_names))."""
        groups = np.array(self.groups)
        if not self.group_names:
            return np.zeros(values.shape[:-1] + (0,))
        return np.stack([values[..., groups == g].sum(axis=-1) for g in self.group_names], -1)

    def ranked(self) -> tuple[int, ...]:
        """Return the input indices sorted by total share, largest first (ties by name order)."""
        total = self.total_shares
        return tuple(int(i) for i in np.argsort(-total, kind="stable"))


@dataclass(frozen=True)
class Validation:
    """A method's 95 % intervals checked against Monte Carlo (JCGM 101 section 8).

    Attributes:
        passed: Whether both end-point differences are within delta on every axis.
        delta_m: Shape (3,), numerical tolerance per axis.
        d_low_m: Shape (3,), ``|y - U_p - y_low|``.
        d_high_m: Shape (3,), ``|y + U_p - y_high|``.
        axis_passed: Three booleans.
        mc_samples: Monte Carlo trials used.
        fraction_inside_ellipsoid: Share of Monte Carlo points inside the checked
            method's 95 % ellipsoid.
        method: The method checked: ``"linear"`` (first order) or ``"second-order"``.
    """

    passed: bool
    delta_m: NDArray[np.float64]
    d_low_m: NDArray[np.float64]
    d_high_m: NDArray[np.float64]
    axis_passed: tuple[bool, bool, bool]
    mc_samples: int
    fraction_inside_ellipsoid: float
    method: str = "linear"


@dataclass(frozen=True)
class FirstOrder:
    """First-order propagation at the nominal inputs (JCGM 100 5.1-5.2).

    Every method computes it (for the budget, the warnings, validation and the first-order
    overlay of the figures), so it is part of every result and never computed twice.

    Attributes:
        jacobian: Shape (6, n): d(position, m) and d(orientation rotation vector, rad)
            with respect to the n inputs, in the inputs' SI units.
        covariance_m2: Shape (3, 3), ``J_p cov_x J_p^T`` (m^2).
        orientation_covariance_rad2: Shape (3, 3), ``J_r cov_x J_r^T`` (rad^2).
    """

    jacobian: NDArray[np.float64]
    covariance_m2: NDArray[np.float64]
    orientation_covariance_rad2: NDArray[np.float64]


@dataclass(frozen=True)
class UncertaintyResult:
    """What every method returns.

    Attributes:
        method: One of ``METHODS``.
        robot: Robot model name.
        inputs: The input model used.
        nominal_position_m: Shape (3,), position at the nominal inputs.
        mean_m: Shape (3,), expectation of the position.
        std_m: Shape (3,), standard deviation per axis.
        covariance_m2: Shape (3, 3).
        skewness: Three values, None where undefined.
        excess_kurtosis: Three values, None where undefined.
        moment_notes: Three entries: None, or why the moments of that axis are undefined.
        coverage_interval_95_m: Shape (3, 2), probabilistically symmetric 95 % intervals.
        shortest_interval_95_m: Shape (3, 2) for mc, else None.
        ellipsoid_95: The 95 % coverage ellipsoid.
        pdfs: The x, y, z PDFs.
        orientation_std_deg: Shape (3,), standard deviation of the rotation vector of the
            end-point orientation error (deg); None where the method does not give it.
        budget: First-order budget (linear, second-order), else None.
        samples: Monte Carlo trials (mc) or grid points (lotus), else None.
        cloud_m: Shape (n, 3), a subsample of Monte Carlo positions for display, or None.
        validation: The JCGM 101 section 8 check where requested.
        warnings: Human-readable warnings.
        elapsed_s: Compute time in s.
        seed: The seed that reproduces Monte Carlo draws (mc, and validation), else None.
        first_order: The first-order propagation at the nominal inputs (every method).
    """

    method: str
    robot: str
    inputs: InputModel
    nominal_position_m: NDArray[np.float64]
    mean_m: NDArray[np.float64]
    std_m: NDArray[np.float64]
    covariance_m2: NDArray[np.float64]
    skewness: tuple[float | None, float | None, float | None]
    excess_kurtosis: tuple[float | None, float | None, float | None]
    moment_notes: tuple[str | None, str | None, str | None]
    coverage_interval_95_m: NDArray[np.float64]
    shortest_interval_95_m: NDArray[np.float64] | None
    ellipsoid_95: Ellipsoid
    pdfs: tuple[AxisPdf, AxisPdf, AxisPdf]
    orientation_std_deg: NDArray[np.float64] | None
    budget: Budget | None
    samples: int | None
    cloud_m: NDArray[np.float64] | None
    validation: Validation | None
    warnings: tuple[str, ...]
    elapsed_s: float
    seed: int | None = None
    first_order: FirstOrder | None = None
