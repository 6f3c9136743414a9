"""One entry point for every propagation method, returning an ``UncertaintyResult``."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from kinematics import lotus, montecarlo, sample_kernels, statistics
from kinematics.chain import Chain, build_chain, end_pose
from kinematics.inputs import InputModel
from kinematics.linear import budget, first_order, first_order_warnings
from kinematics.model import AugmentedRobot, check_inputs
from kinematics.results import METHODS, AxisPdf, Ellipsoid, UncertaintyResult, Validation
from kinematics.second_order import second_order
from kinematics.statistics import COVERAGE
from kinematics.validation import validate_first_order, validate_intervals

# Below this many trials the coverage intervals rest on a handful of order statistics.
MIN_SAMPLES = 100


def _triple(
    values: NDArray[np.float64], notes: tuple[str | None, ...]
) -> tuple[float | None, float | None, float | None]:
    out = [
        None if notes[a] is not None or not np.isfinite(values[a]) else float(values[a])
        for a in range(3)
    ]
    return out[0], out[1], out[2]


def _notes(std: NDArray[np.float64], floor: float) -> tuple[str | None, str | None, str | None]:
    n = [statistics.undefined_reason(float(s), floor) for s in std]
    return n[0], n[1], n[2]


def _cornish_fisher_warnings(
    skewness: NDArray[np.float64],
    excess_kurtosis: NDArray[np.float64],
    notes: tuple[str | None, str | None, str | None],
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
    center: NDArray[np.float64], cov: NDArray[np.float64], floor: float, warnings: list[str]
) -> Ellipsoid:
    ell, rank = statistics.chi2_ellipsoid(center, cov, floor)
    if rank < 3:
        warnings.append(
            f"the position covariance has rank {rank}: the 95 % region is "
            f"{'a segment' if rank == 1 else 'an ellipse' if rank == 2 else 'a point'}, "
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
        validate: Also check first order against Monte Carlo (JCGM 101 section 8).
        lotus_points: Grid points per uncertain input for lotus (default 20001 for one
            input, 801 for two).
        cloud_points: Monte Carlo points kept for display.
        pdf_bins: Bins of the histogram PDFs.
        progress: Called with the trials done so far during adaptive Monte Carlo.
        chain: A pinocchio chain of ``robot`` built beforehand (``build_chain``), so that
            repeated analyses (the dashboard, benchmarks) do not rebuild it.

    Raises:
        ValueError: for an unknown method, inputs outside their limits, too few samples,
            or lotus with more than two uncertain inputs.
    """
    start = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    if (method == "mc" or validate) and not adaptive and samples < MIN_SAMPLES:
        raise ValueError(f"samples is {samples}; Monte Carlo needs at least {MIN_SAMPLES} trials")
    if ndig not in (1, 2):
        raise ValueError(f"ndig is {ndig}; the tolerance takes 1 or 2 significant digits")
    check_inputs(robot, inputs.nominal)
    if chain is None or chain.robot is not robot:
        chain = build_chain(robot)
    data = chain.data()
    rot0, p0 = end_pose(chain, data, inputs.nominal)
    floor = statistics.numerical_floor_m(p0)
    jac, cov_lin, cov_rot = first_order(chain, data, inputs)
    warnings: list[str] = []
    if inputs.uncertain.size == 0:
        warnings.append("every standard uncertainty is zero: the position is exact")
    mc_draws: montecarlo.Draws | None = None
    used_seed: int | None = None

    def run_mc() -> montecarlo.Draws:
        if adaptive:
            outcome = montecarlo.adaptive(robot, inputs, ndig, seed, rot0, floor, progress=progress)
            if not outcome.converged:
                warnings.append(
                    f"adaptive Monte Carlo stopped at {outcome.draws.positions_m.shape[0]} "
                    f"trials without meeting its tolerance ({ndig} significant digit(s))"
                )
            return outcome.draws
        if samples < montecarlo.MIN_TRIALS:
            warnings.append(
                f"{samples} trials is below JCGM 101's minimum of {montecarlo.MIN_TRIALS} "
                "for a 95 % coverage interval"
            )
        return montecarlo.draw(robot, inputs, samples, seed, rot0)

    shortest = None
    orientation = None
    result_budget = None
    cloud = None
    n_samples = None
    if method in ("linear", "second-order"):
        result_budget = budget(jac[:3], inputs)
        if inputs.covariance is not None:
            warnings.append(
                "the budget lists uncorrelated contributions only; "
                "correlation terms are in the covariance"
            )
    if method == "linear":
        warnings.extend(first_order_warnings(chain, data, inputs.nominal, inputs, jac, floor))
        mean, cov = p0, cov_lin
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        notes = _notes(std, floor)
        skew = _triple(np.zeros(3), notes)
        kurt = _triple(np.zeros(3), notes)
        intervals = statistics.gaussian_intervals(mean, std)
        ell = _analytic_ellipsoid(mean, cov, floor, warnings)
        pdfs = statistics.gaussian_pdfs(mean, std)
        orientation = np.degrees(np.sqrt(np.clip(np.diag(cov_rot), 0.0, None)))
    elif method == "second-order":
        if any(inputs.kinds[i] != "normal" for i in inputs.uncertain):
            warnings.append(
                "the JCGM 100 5.1.2 second-order terms assume Gaussian inputs; "
                "some inputs are not normal: prefer mc"
            )
        so = second_order(chain, data, inputs, jac[:3])
        mean, cov = p0 + so.mean_shift_m, so.covariance_m2
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        notes = _notes(std, floor)
        skew = _triple(so.skewness, notes)
        kurt = _triple(so.excess_kurtosis, notes)
        intervals = statistics.cornish_fisher_intervals(mean, std, so.skewness, so.excess_kurtosis)
        warnings.extend(_cornish_fisher_warnings(so.skewness, so.excess_kurtosis, notes))
        ell = _analytic_ellipsoid(mean, cov, floor, warnings)
        pdfs = statistics.gaussian_pdfs(mean, std)
    elif method == "mc":
        mc_draws = run_mc()
        used_seed = mc_draws.seed
        pos = mc_draws.positions_m
        n_draws = pos.shape[0]
        mom = statistics.moments(pos, floor)
        mean, cov = mom.mean, mom.covariance
        std = np.sqrt(np.diag(cov))
        notes, skew, kurt = mom.notes, mom.skewness, mom.excess_kurtosis
        intervals, shortest = statistics.sample_intervals(pos)
        ell = _sample_ellipsoid(pos, mean, cov, floor)
        pdfs = statistics.histogram_pdfs(pos, floor, bins=pdf_bins)
        assert mc_draws.rotvec_rad is not None
        _, rot_co, _, _ = sample_kernels.mean_and_central_moments(mc_draws.rotvec_rad)
        orientation = np.degrees(np.sqrt(np.diag(rot_co) / (n_draws - 1)))
        cloud = pos[:cloud_points].copy()
        n_samples = int(pos.shape[0])
    else:
        disc = lotus.push_forward(robot, inputs, rot0, lotus_points)
        pos, w = disc.positions_m, disc.weights
        mom = statistics.moments(pos, floor, weights=w)
        mean, cov = mom.mean, mom.covariance
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        notes, skew, kurt = mom.notes, mom.skewness, mom.excess_kurtosis
        intervals = statistics.weighted_intervals(pos, w)
        ell = _sample_ellipsoid(pos, mean, cov, floor, weights=w)
        pdfs = statistics.histogram_pdfs(pos, floor, weights=w, bins=pdf_bins, kind="discrete")
        rot_mean = w @ disc.rotvec_rad
        orientation = np.degrees(np.sqrt(w @ (disc.rotvec_rad - rot_mean) ** 2))
        n_samples = int(w.size)

    validation: Validation | None = None
    if validate:
        if mc_draws is None:
            mc_draws = run_mc()
            used_seed = mc_draws.seed
        mc_pos = mc_draws.positions_m
        _, mc_co, _, _ = sample_kernels.mean_and_central_moments(mc_pos)
        mc_std = np.sqrt(np.diag(mc_co) / (mc_pos.shape[0] - 1))
        mc_sym, _ = statistics.sample_intervals(mc_pos)
        if method == "second-order":
            k_so = statistics.chi2_k(COVERAGE, statistics.covariance_rank(cov, floor))
            validation = validate_intervals(
                intervals, mean, cov, mc_pos, mc_sym, mc_std, k_so, floor, ndig, method
            )
        else:
            k_first = statistics.chi2_k(COVERAGE, statistics.covariance_rank(cov_lin, floor))
            validation = validate_first_order(
                p0, cov_lin, mc_pos, mc_sym, mc_std, k_first, floor, ndig=ndig
            )
        if not validation.passed:
            failed = [a for a, ok in zip("xyz", validation.axis_passed, strict=True) if not ok]
            checked = "second order" if validation.method == "second-order" else "first order"
            warnings.append(
                f"{checked} is not validated by Monte Carlo (JCGM 101 section 8) along "
                f"{', '.join(failed)}"
            )
    pdf_tuple: tuple[AxisPdf, AxisPdf, AxisPdf] = pdfs
    return UncertaintyResult(
        method=method,
        robot=robot.name,
        inputs=inputs,
        nominal_position_m=p0,
        mean_m=mean,
        std_m=std,
        covariance_m2=cov,
        skewness=skew,
        excess_kurtosis=kurt,
        moment_notes=notes,
        coverage_interval_95_m=intervals,
        shortest_interval_95_m=shortest,
        ellipsoid_95=ell,
        pdfs=pdf_tuple,
        orientation_std_deg=orientation,
        budget=result_budget,
        samples=n_samples,
        cloud_m=cloud,
        validation=validation,
        warnings=tuple(warnings),
        elapsed_s=time.perf_counter() - start,
        seed=used_seed,
    )
