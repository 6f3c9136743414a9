"""One entry point for every propagation method, returning an ``UncertaintyResult``.

``analyze`` checks its arguments, computes what every method shares (the nominal pose,
the numerical floor, the first-order propagation and its budget) once, hands it to one
function per method, and validates first order against Monte Carlo where asked. The
Monte Carlo draws are made at most once per call, whether for ``mc``, for validation or
for both.

Imports are kept to what a method runs: first order needs numpy and pinocchio only; the
compiled Monte Carlo kernels (numba) and lotus' (numba, scipy.special) load with the first
method that uses them.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from kinematics import statistics
from kinematics.chain import Chain, build_chain
from kinematics.derivatives import nominal_pose
from kinematics.inputs import InputModel
from kinematics.linear import budget, first_order, first_order_warnings
from kinematics.model import N_INPUTS, AugmentedRobot, check_inputs
from kinematics.results import (
    METHODS,
    AxisPdf,
    Ellipsoid,
    FirstOrder,
    UncertaintyResult,
    Validation,
)
from kinematics.second_order import second_order
from kinematics.statistics import COVERAGE

if TYPE_CHECKING:
    from kinematics import montecarlo

# Below this many trials the coverage intervals rest on a handful of order statistics.
MIN_SAMPLES = 100

Triple = tuple[float | None, float | None, float | None]
Notes = tuple[str | None, str | None, str | None]


@dataclass(frozen=True)
class Options:
    """How to run a method (see ``analyze`` for each field)."""

    samples: int = 1_000_000
    seed: int | None = None
    adaptive: bool = False
    ndig: int = 2
    lotus_points: int | None = None
    cloud_points: int = 2000
    pdf_bins: int = 101
    progress: Callable[[int], None] | None = None


@dataclass
class Context:
    """What every method shares: computed once per ``analyze`` call.

    Attributes:
        robot: The augmented robot.
        inputs: The input model.
        chain: Its pinocchio chain; ``data`` the matching workspace.
        rot0: Shape (3, 3), the end-point orientation at the nominal inputs.
        p0: Shape (3,), the nominal end point (m).
        floor: The numerical floor of a spread at this reach (m).
        first: The first-order propagation.
        options: How to run the method.
        warnings: Collected while the method runs.
    """

    robot: AugmentedRobot
    inputs: InputModel
    chain: Chain
    data: object
    rot0: NDArray[np.float64]
    p0: NDArray[np.float64]
    floor: float
    first: FirstOrder
    options: Options
    warnings: list[str] = field(default_factory=list)
    _draws: montecarlo.Draws | None = None
    _intervals: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    def draws(self) -> montecarlo.Draws:
        """Return the Monte Carlo draws of this call, drawing them on first use."""
        if self._draws is None:
            self._draws = _run_monte_carlo(self)
        return self._draws

    def sample_intervals(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the draws' symmetric and shortest 95 % intervals, each (3, 2), once a call."""
        if self._intervals is None:
            draws = self.draws()
            ranges = (draws.sums.low, draws.sums.high)
            self._intervals = statistics.sample_intervals(draws.positions_m, ranges=ranges)
        return self._intervals

    @property
    def seed(self) -> int | None:
        """Return the seed of the draws made, None when nothing was drawn."""
        return None if self._draws is None else self._draws.seed


@dataclass(frozen=True)
class Spread:
    """What one method finds about the position distribution."""

    mean: NDArray[np.float64]
    cov: NDArray[np.float64]
    std: NDArray[np.float64]
    notes: Notes
    skewness: Triple
    excess_kurtosis: Triple
    intervals: NDArray[np.float64]
    ellipsoid: Ellipsoid
    pdfs: tuple[AxisPdf, AxisPdf, AxisPdf]
    shortest: NDArray[np.float64] | None = None
    orientation_std_deg: NDArray[np.float64] | None = None
    cloud: NDArray[np.float64] | None = None
    samples: int | None = None


def _triple(values: NDArray[np.float64], notes: Notes) -> Triple:
    out = [
        None if note is not None or not math.isfinite(value) else value
        for value, note in zip(np.asarray(values, dtype=np.float64).tolist(), notes, strict=True)
    ]
    return out[0], out[1], out[2]


def _notes(std: NDArray[np.float64], floor: float) -> Notes:
    n = [statistics.undefined_reason(float(s), floor) for s in std]
    return n[0], n[1], n[2]


def _cornish_fisher_warnings(
    skewness: NDArray[np.float64], excess_kurtosis: NDArray[np.float64], notes: Notes
) -> list[str]:
    """Return a warning for each axis whose shape is beyond where Cornish-Fisher holds."""
    outside = statistics.cornish_fisher_outside(skewness, excess_kurtosis)
    return [
        f"{axis}: skewness {skewness[a]:.2f}, excess kurtosis {excess_kurtosis[a]:.2f} are "
        f"beyond where the Cornish-Fisher intervals hold (|skewness| <= "
        f"{statistics.CORNISH_FISHER_MAX_SKEWNESS:g}, |excess kurtosis| <= "
        f"{statistics.CORNISH_FISHER_MAX_EXCESS_KURTOSIS:g}): the second-order 95 % interval "
        "may be far off; use mc, or --validate to compare"
        for a, axis in enumerate("xyz")
        if outside[a] and notes[a] is None
    ]


def _analytic_ellipsoid(
    ctx: Context, center: NDArray[np.float64], cov: NDArray[np.float64]
) -> Ellipsoid:
    ell, rank = statistics.chi2_ellipsoid(center, cov, ctx.floor)
    if rank < 3:
        region = "a segment" if rank == 1 else "an ellipse" if rank == 2 else "a point"
        ctx.warnings.append(
            f"the position covariance has rank {rank}: the 95 % region is {region}, "
            f"k from chi-square with {max(rank, 1)} degree(s) of freedom"
        )
    return ell


def _sample_ellipsoid(
    positions: NDArray[np.float64],
    mean: NDArray[np.float64],
    cov: NDArray[np.float64],
    floor: float,
    weights: NDArray[np.float64] | None = None,
) -> Ellipsoid:
    d2 = statistics.mahalanobis_squared(positions, mean, cov, floor)
    k = statistics.sample_k(d2) if weights is None else statistics.weighted_k(d2, weights)
    return statistics.ellipsoid(mean, cov, k)


def _run_monte_carlo(ctx: Context) -> montecarlo.Draws:
    from kinematics import montecarlo  # numba and the compiled kernels: only when drawing

    opts = ctx.options
    if opts.adaptive:
        outcome = montecarlo.adaptive(
            ctx.robot, ctx.inputs, opts.ndig, opts.seed, ctx.rot0, ctx.floor, progress=opts.progress
        )
        if not outcome.converged:
            ctx.warnings.append(
                f"adaptive Monte Carlo stopped at {outcome.draws.positions_m.shape[0]} "
                f"trials without meeting its tolerance ({opts.ndig} significant digit(s))"
            )
        return outcome.draws
    if opts.samples < montecarlo.MIN_TRIALS:
        ctx.warnings.append(
            f"{opts.samples} trials is below JCGM 101's minimum of {montecarlo.MIN_TRIALS} "
            "for a 95 % coverage interval"
        )
    return montecarlo.draw(ctx.robot, ctx.inputs, opts.samples, opts.seed, ctx.rot0)


def linear_spread(ctx: Context) -> Spread:
    """First order, JCGM 100 5.1-5.2: a Gaussian with ``J cov_x J^T``."""
    ctx.warnings.extend(first_order_warnings(ctx.chain, ctx.data, ctx.inputs, ctx.first, ctx.floor))
    mean, cov = ctx.p0, ctx.first.covariance_m2
    std = statistics.standard_deviations(cov)
    notes = _notes(std, ctx.floor)
    rot_var = np.diagonal(ctx.first.orientation_covariance_rad2)
    return Spread(
        mean=mean,
        cov=cov,
        std=std,
        notes=notes,
        skewness=_triple(np.zeros(3), notes),
        excess_kurtosis=_triple(np.zeros(3), notes),
        intervals=statistics.gaussian_intervals(mean, std),
        ellipsoid=_analytic_ellipsoid(ctx, mean, cov),
        pdfs=statistics.gaussian_pdfs(mean, std),
        orientation_std_deg=np.degrees(np.sqrt(np.maximum(rot_var, 0.0))),
    )


def second_order_spread(ctx: Context) -> Spread:
    """Second order, JCGM 100 5.1.2 note, with Cornish-Fisher intervals."""
    inputs = ctx.inputs
    if any(inputs.kinds[i] != "normal" for i in inputs.uncertain):
        ctx.warnings.append(
            "the JCGM 100 5.1.2 second-order terms assume Gaussian inputs; "
            "some inputs are not normal: prefer mc"
        )
    so = second_order(ctx.chain, ctx.data, inputs, ctx.first.jacobian[:3])
    mean, cov = ctx.p0 + so.mean_shift_m, so.covariance_m2
    std = statistics.standard_deviations(cov)
    notes = _notes(std, ctx.floor)
    ctx.warnings.extend(_cornish_fisher_warnings(so.skewness, so.excess_kurtosis, notes))
    return Spread(
        mean=mean,
        cov=cov,
        std=std,
        notes=notes,
        skewness=_triple(so.skewness, notes),
        excess_kurtosis=_triple(so.excess_kurtosis, notes),
        intervals=statistics.cornish_fisher_intervals(mean, std, so.skewness, so.excess_kurtosis),
        ellipsoid=_analytic_ellipsoid(ctx, mean, cov),
        pdfs=statistics.gaussian_pdfs(mean, std),
    )


def mc_spread(ctx: Context) -> Spread:
    """Monte Carlo, JCGM 101: moments, order-statistic intervals, sample ellipsoid."""
    draws = ctx.draws()
    pos = draws.positions_m
    summary = statistics.sample_summary(pos, draws.sums, ctx.floor, bins=ctx.options.pdf_bins)
    ctx._intervals = (summary.symmetric, summary.shortest)
    mom = summary.moments
    rot_std = draws.orientation_std_rad()
    assert rot_std is not None  # drawn with the nominal orientation
    return Spread(
        mean=mom.mean,
        cov=mom.covariance,
        std=np.sqrt(np.diag(mom.covariance)),
        notes=mom.notes,
        skewness=mom.skewness,
        excess_kurtosis=mom.excess_kurtosis,
        intervals=summary.symmetric,
        shortest=summary.shortest,
        ellipsoid=summary.ellipsoid,
        pdfs=summary.pdfs,
        orientation_std_deg=np.degrees(rot_std),
        cloud=pos[: ctx.options.cloud_points].copy(),
        samples=int(pos.shape[0]),
    )


def lotus_spread(ctx: Context) -> Spread:
    """The paper's eq. 7-9: the input PDF discretised and pushed through the model."""
    from kinematics import lotus  # it loads its kernels (numba, scipy.special) as it runs

    disc = lotus.push_forward(ctx.robot, ctx.inputs, ctx.rot0, ctx.options.lotus_points)
    pos, w = disc.positions_m, disc.weights
    mom = statistics.moments(pos, ctx.floor, weights=w)
    mean, cov = mom.mean, mom.covariance
    rot_mean = w @ disc.rotvec_rad
    pdfs = statistics.histogram_pdfs(
        pos, ctx.floor, weights=w, bins=ctx.options.pdf_bins, kind="discrete"
    )
    return Spread(
        mean=mean,
        cov=cov,
        std=statistics.standard_deviations(cov),
        notes=mom.notes,
        skewness=mom.skewness,
        excess_kurtosis=mom.excess_kurtosis,
        intervals=statistics.weighted_intervals(pos, w),
        ellipsoid=_sample_ellipsoid(pos, mean, cov, ctx.floor, weights=w),
        pdfs=pdfs,
        orientation_std_deg=np.degrees(np.sqrt(w @ (disc.rotvec_rad - rot_mean) ** 2)),
        samples=int(w.size),
    )


SPREADS: dict[str, Callable[[Context], Spread]] = {
    "linear": linear_spread,
    "second-order": second_order_spread,
    "mc": mc_spread,
    "lotus": lotus_spread,
}
"""Method name -> the function that runs it; the keys are ``results.METHODS``."""


def validation_of(ctx: Context, spread: Spread | None = None) -> Validation:
    """Check a method against Monte Carlo (JCGM 101 section 8), reusing ``mc``'s draws.

    Args:
        ctx: The shared context.
        spread: The second-order result to check; None checks first order.
    """
    from kinematics.validation import validate_first_order, validate_intervals

    draws = ctx.draws()
    mc_pos = draws.positions_m
    _, mc_co, _, _ = draws.sums.central()
    mc_std = np.sqrt(np.diag(mc_co) / (mc_pos.shape[0] - 1))
    mc_sym, _ = ctx.sample_intervals()
    ndig = ctx.options.ndig
    if spread is not None:
        k = statistics.chi2_k(COVERAGE, statistics.covariance_rank(spread.cov, ctx.floor))
        validation = validate_intervals(
            spread.intervals, spread.mean, spread.cov, mc_pos, mc_sym, mc_std, k, ctx.floor,
            ndig, "second-order",
        )  # fmt: skip
    else:
        cov_lin = ctx.first.covariance_m2
        k_first = statistics.chi2_k(COVERAGE, statistics.covariance_rank(cov_lin, ctx.floor))
        validation = validate_first_order(
            ctx.p0, cov_lin, mc_pos, mc_sym, mc_std, k_first, ctx.floor, ndig=ndig
        )
    if not validation.passed:
        failed = [a for a, ok in zip("xyz", validation.axis_passed, strict=True) if not ok]
        checked = "second order" if spread is not None else "first order"
        ctx.warnings.append(
            f"{checked} is not validated by Monte Carlo (JCGM 101 section 8) along "
            f"{', '.join(failed)}"
        )
    return validation


def _check_arguments(method: str, options: Options, validate: bool) -> None:
    if method not in SPREADS:
        raise ValueError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    draws = method == "mc" or validate
    if draws and not options.adaptive and options.samples < MIN_SAMPLES:
        raise ValueError(
            f"samples is {options.samples}; Monte Carlo needs at least {MIN_SAMPLES} trials"
        )
    if options.ndig not in (1, 2):
        raise ValueError(f"ndig is {options.ndig}; the tolerance takes 1 or 2 significant digits")


def prepare(
    robot: AugmentedRobot, inputs: InputModel, options: Options, chain: Chain | None = None
) -> Context:
    """Return what every method shares: nominal pose, floor and first order, computed once."""
    check_inputs(robot, inputs.nominal[:N_INPUTS])
    if chain is None or chain.robot is not robot:
        chain = build_chain(robot)
    data = chain.data()
    rot0, p0 = nominal_pose(chain, data, inputs)
    ctx = Context(
        robot=robot,
        inputs=inputs,
        chain=chain,
        data=data,
        rot0=rot0,
        p0=p0,
        floor=statistics.numerical_floor_m(p0),
        first=first_order(chain, data, inputs),
        options=options,
    )
    if inputs.uncertain.size == 0:
        ctx.warnings.append("every standard uncertainty is zero: the position is exact")
    return ctx


# Trials per input of the one-at-a-time Monte Carlo budget: a tenth of the main run,
# at least JCGM 101's 10^4 batch (a share's relative standard error ~ sqrt(2 / M), 1.4 %)
# and at most 2 10^5 (0.3 %), so that ~60 inputs cost about one main run.
OAT_TRIALS = (10_000, 200_000)


def one_at_a_time_variances(ctx: Context) -> NDArray[np.float64]:
    """Return shape (3, n): each uncertain input's Monte Carlo variance, drawn alone (m^2).

    Every uncertain input is drawn alone (its marginal distribution, the others at their
    nominal values) and pushed through the exact model; ``Budget.mc_shares`` divides by
    the sum over inputs. Interactions between inputs are not attributed (they are what
    first order misses together with the curvature).
    """
    from kinematics import montecarlo  # numba and the compiled kernels: only when drawing

    inputs = ctx.inputs
    opts = ctx.options
    trials = int(np.clip(opts.samples // 10, *OAT_TRIALS))
    seed = ctx.seed if ctx.seed is not None else opts.seed
    variance = np.zeros((3, inputs.size))
    for j in inputs.uncertain:
        alone = np.zeros(inputs.size)
        alone[j] = inputs.std[j]
        model = dataclasses.replace(inputs, std=alone, covariance=None)
        draws = montecarlo.draw(ctx.robot, model, trials, seed, None, first_child=1000 + int(j))
        variance[:, j] = draws.positions_m.var(axis=0, ddof=1)
    return variance


def analyze(
    robot: AugmentedRobot,
    inputs: InputModel,
    method: str = "mc",
    *,
    samples: int = 1_000_000,
    seed: int | None = None,
    adaptive: bool = False,
    ndig: int = 2,
    validate: bool = False,
    lotus_points: int | None = None,
    cloud_points: int = 2000,
    pdf_bins: int = 101,
    progress: Callable[[int], None] | None = None,
    chain: Chain | None = None,
) -> UncertaintyResult:
    """Propagate the input uncertainty to the stage end point by ``method``.

    Args:
        robot: The augmented robot.
        inputs: Nominal inputs (inside the limits) and their distributions.
        method: ``linear`` (JCGM 100 first order), ``second-order`` (JCGM 100 5.1.2),
            ``mc`` (JCGM 101) or ``lotus`` (the paper's eq. 7-9, at most two inputs).
        samples: Monte Carlo trials M (mc and validation; ignored with ``adaptive``).
        seed: Random seed; None draws fresh entropy and reports the seed used.
        adaptive: Run JCGM 101 7.9's adaptive procedure to ``ndig`` significant digits.
        ndig: 1 or 2 significant digits for the numerical tolerance.
        validate: Also check first order (second order for ``second-order``) against
            Monte Carlo (JCGM 101 section 8).
        lotus_points: Grid points per uncertain input for lotus (default 20001 for one
            input, 801 for two).
        cloud_points: Monte Carlo points kept for display.
        pdf_bins: Bins of the histogram PDFs.
        progress: Called with the trials done so far during adaptive Monte Carlo.
        chain: A pinocchio chain of ``robot`` built beforehand (``build_chain``), so that
            repeated analyses (the dashboard, benchmarks) do not rebuild it.

    Returns:
        The result of ``method``, carrying the first-order propagation (``first_order``)
        whatever the method, and its budget for ``linear`` and ``second-order``.

    Raises:
        ValueError: for an unknown method, inputs outside their limits, too few samples,
            or lotus with more than two uncertain inputs.
    """
    start = time.perf_counter()
    options = Options(samples, seed, adaptive, ndig, lotus_points, cloud_points, pdf_bins, progress)
    _check_arguments(method, options, validate)
    ctx = prepare(robot, inputs, options, chain)
    # The first-order budget comes with every method (first order is computed anyway);
    # where Monte Carlo rejects first order, one-at-a-time Monte Carlo shares stand beside it.
    result_budget = budget(ctx.first.jacobian[:3], inputs)
    spread = SPREADS[method](ctx)
    checked = spread if method == "second-order" else None
    validation = validation_of(ctx, checked) if validate else None
    if validation is not None and not validation.passed and inputs.uncertain.size:
        result_budget = dataclasses.replace(
            result_budget, mc_variance_m2=one_at_a_time_variances(ctx)
        )
    return UncertaintyResult(
        method=method,
        robot=robot.name,
        inputs=inputs,
        nominal_position_m=ctx.p0,
        mean_m=spread.mean,
        std_m=spread.std,
        covariance_m2=spread.cov,
        skewness=spread.skewness,
        excess_kurtosis=spread.excess_kurtosis,
        moment_notes=spread.notes,
        coverage_interval_95_m=spread.intervals,
        shortest_interval_95_m=spread.shortest,
        ellipsoid_95=spread.ellipsoid,
        pdfs=spread.pdfs,
        orientation_std_deg=spread.orientation_std_deg,
        budget=result_budget,
        samples=spread.samples,
        cloud_m=spread.cloud,
        validation=validation,
        warnings=tuple(ctx.warnings),
        elapsed_s=time.perf_counter() - start,
        seed=ctx.seed,
        first_order=ctx.first,
    )
