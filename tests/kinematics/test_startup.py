"""What each entry point imports, and the stdlib quantiles that keep scipy.stats out of it."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from kinematics import statistics


@pytest.mark.parametrize("p", [0.5, 0.6827, 0.9, 0.95, 0.99, 0.999])
@pytest.mark.parametrize("dof", [1, 2, 3])
def test_chi_quantiles_match_scipy(p: float, dof: int) -> None:
    # scipy's chi2.ppf is itself accurate to a few ulp; 1e-13 leaves room for both.
    assert statistics.chi2_k(p, dof) == pytest.approx(math.sqrt(stats.chi2.ppf(p, dof)), rel=1e-13)
    assert statistics.normal_quantile(p) == pytest.approx(stats.norm.ppf(p), rel=1e-13)


def test_more_degrees_of_freedom_fall_back_to_scipy() -> None:
    assert statistics.chi2_k(0.95, 5) == pytest.approx(math.sqrt(stats.chi2.ppf(0.95, 5)))


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (95, 100), (100, 100), (1900, 2000)])
def test_clopper_pearson_is_the_exact_binomial_interval_of_scipy_stats(k: int, n: int) -> None:
    ref = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    interval = statistics.clopper_pearson(k, n)
    assert interval == pytest.approx((ref.low, ref.high), abs=1e-12)
    # scipy.special's inverse incomplete beta is scipy.stats.beta.ppf bit for bit.
    alpha = 1.0 - 0.95
    low = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    high = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    assert interval == (low, high)


def test_clopper_pearson_bounds_and_checks() -> None:
    assert statistics.clopper_pearson(0, 10)[1] == pytest.approx(1 - 0.025 ** (1 / 10))
    assert statistics.clopper_pearson(10, 10)[0] == pytest.approx(0.025 ** (1 / 10))
    with pytest.raises(ValueError, match="0 <= successes <= trials"):
        statistics.clopper_pearson(11, 10)


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys; print('MODULES', *sys.modules)"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return set(out.split("MODULES")[-1].split())


HEAVY = {"numba", "scipy.stats", "viser", "plotly"}


def test_a_linear_analysis_imports_no_jit_and_no_scipy_stats() -> None:
    loaded = _modules_after(
        "from app.cli import main\nmain(['analyze', '--method', 'linear', '--json'])"
    )
    assert "pinocchio" in loaded  # the Jacobian is pinocchio's
    assert not HEAVY & loaded


def test_help_imports_no_subcommand() -> None:
    loaded = _modules_after(
        "from app.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    )
    assert not {m for m in loaded if m.startswith(("kinematics", "hardware", "numpy"))}
    assert "app.cli.analyze" not in loaded


def test_lotus_normal_cdf_is_scipy_stats_bit_for_bit() -> None:
    from kinematics.lotus import normal_cdf

    x = np.concatenate([np.linspace(-40.0, 40.0, 20001), [np.inf, -np.inf, 0.0, -0.0, 1e-300]])
    np.testing.assert_array_equal(normal_cdf(x), stats.norm.cdf(x))


def _samples() -> list[np.ndarray]:
    """Readings of several shapes and sizes, seeded: normal (an encoder's noise about its
    angle), skewed, heavy-tailed, quantised to an encoder step, the smallest sizes."""
    rng = np.random.default_rng(21)
    step = 1e-6
    return [
        rng.normal(1.234, 1e-5, 5000),
        rng.gamma(2.0, 1.0, 300),
        rng.standard_t(3, 1000),
        np.round(rng.normal(0.5, 3e-6, 2000) / step) * step,
        rng.normal(0.0, 1.0, 20),
        np.array([1.0, 2.0, 4.0]),
        np.array([1.0, 2.0, 2.0, 5.0]),
    ]


def test_sample_skewness_and_kurtosis_are_scipy_stats_adjusted_ones() -> None:
    for x in _samples():
        skew, kurt = stats.skew(x, bias=False), stats.kurtosis(x, fisher=True, bias=False)
        # Rounding of the same moments: relative 1e-12, and near zero the moments' own
        # rounding (about 1e-13 of the terms G2 takes the difference of).
        assert statistics.sample_skewness(x) == pytest.approx(skew, rel=1e-12, abs=1e-13)
        assert statistics.sample_excess_kurtosis(x) == pytest.approx(kurt, rel=1e-12, abs=1e-12)


def test_dagostino_pearson_is_scipy_stats_normaltest() -> None:
    for x in _samples()[:5]:
        k2, p = statistics.dagostino_pearson(x)
        ref = stats.normaltest(x)
        assert (k2, p) == pytest.approx((ref.statistic, ref.pvalue), rel=1e-11)
    # Readings with no skewness at all (symmetric about their mean): the skewness
    # statistic is 0, so K^2 is the kurtosis test's alone (scipy.stats.skewtest puts a
    # positive statistic there: it takes y = 1 where y = 0).
    symmetric = np.repeat([-2.0, -1.0, 0.0, 1.0, 2.0], [3, 10, 20, 10, 3])
    k2, p = statistics.dagostino_pearson(symmetric)
    assert k2 == pytest.approx(stats.kurtosistest(symmetric).statistic ** 2, rel=1e-12)
    assert p == pytest.approx(math.exp(-k2 / 2), rel=1e-15)
    with pytest.raises(ValueError, match="at least 20 readings, got 19"):
        statistics.dagostino_pearson(np.arange(19.0))


# A fresh process as ``augur serve`` starts: it imports the dashboard and builds it before
# it prints its address ("started"); the modules of the dashboard's other tabs then run
# their first computations ("used"); on the warm-up thread after the first result, it
# loads what a first Plan search uses (``load_first_search_libraries``), and a search and
# its PDF figure (JSON-encoded, as viser sends it) follow ("searched": only what they
# imported). One process for the checks below: each such process costs one to two
# CPU-seconds.
DASHBOARD_START = """
import json, sys
def mark(phase, since=()):
    print(phase, json.dumps(sorted(set(sys.modules) - set(since))), sep="\\t")
import app.dashboard.app
from app.formats.request import AnalysisSettings, lotus_unavailable_reason
assert lotus_unavailable_reason(AnalysisSettings())
mark("started")
import kinematics.tracker_compare, kinematics.calibration, kinematics.closed_loop
import kinematics.encoders, kinematics.planning, kinematics.lotus
import numpy as np
from kinematics.closed_loop import LoopNoise, closed_loop_covariance
noise = LoopNoise(tracker_u_m=5e-6, readings=4, stage_repeatability_m=1e-6)
closed_loop_covariance(np.eye(3), noise, accept_radius_m=6e-6)
kinematics.tracker_compare.clopper_pearson(19, 20)
readings = np.random.default_rng(0).normal(0.0, 1e-5, (200, 6))
kinematics.encoders.encoder_statistics(np.arange(200) * 0.008, readings)
mark("used")
from app.dashboard.plan_panel import load_first_search_libraries, pdf_comparison_figure
from app.workflows.closed_loop import pdf_curves
from app.workflows.plan import PlanRequest, run_plan
from kinematics.planning import make_objective
load_first_search_libraries()
before = set(sys.modules)
request = PlanRequest(settings=AnalysisSettings(), target_mm=(-500.0, -200.0, 300.0),
    orientation="vertical", objective=make_objective("volume"), recheck=1, mc_samples=2000,
    seed=1, closed_loop=True)
c = pdf_curves(run_plan(request).candidates[0].closed_loop)
pdf_comparison_figure(c.open_grid_m, c.open_pdf, c.closed_grid_m, c.closed_pdf).to_json()
mark("searched", before)
"""
ONE_START = pytest.mark.xdist_group("dashboard_start")


@pytest.fixture(scope="module")
def dashboard_start() -> dict[str, set[str]]:
    """Return the modules of each phase of ``DASHBOARD_START``, run in a fresh process."""
    out = subprocess.run(
        [sys.executable, "-c", DASHBOARD_START], capture_output=True, text=True, check=True
    ).stdout
    phases = dict(line.split("\t", 1) for line in out.splitlines() if "\t" in line)
    return {phase: set(json.loads(modules)) for phase, modules in phases.items()}


@ONE_START
def test_the_dashboards_import_and_build_load_no_numba_and_no_scipy_spatial(
    dashboard_start: dict[str, set[str]],
) -> None:
    # numba (about 0.4 s) loads with the JIT kernels on the warm-up thread afterwards,
    # scipy.spatial (about 0.5 s) was only for quaternions and one Euler rotation
    # (kinematics.frames). Each dashboard, as it is built, also asks lotus how many inputs
    # it takes (the method's note): kinematics.lotus, whose kernels load where it runs.
    loaded = dashboard_start["started"]
    assert "viser" in loaded and "kinematics.lotus" in loaded  # what was meant was imported
    assert "numba" not in loaded
    assert not {m for m in loaded if m.startswith(("scipy.spatial", "scipy.special"))}
    assert "scipy.stats" not in loaded and "scipy.optimize" not in loaded


@ONE_START
def test_the_simulated_dashboard_loads_no_vendor_sdk(
    dashboard_start: dict[str, set[str]],
) -> None:
    loaded = dashboard_start["started"]
    assert "app.dashboard.app" in loaded
    assert not [m for m in loaded if m.startswith(("rtde_", "zaber_motion"))]


@ONE_START
def test_what_the_dashboards_tabs_compute_first_loads_no_scipy_stats(
    dashboard_start: dict[str, set[str]],
) -> None:
    # scipy.stats costs about 0.6 s of every process that imports it; these modules use it
    # only in functions the dashboard's start never calls (lotus for its MAX_INPUTS). The
    # closed-loop PDF of every Plan candidate needs chi-square CDFs: scipy.special's
    # (scipy.stats took 1.4 s at the first Plan search); a tracker comparison's binomial
    # interval, scipy.special's inverse incomplete beta (0.6 s at the first comparison); a
    # recording's normality test, D'Agostino-Pearson's here (0.6 s at the first recording).
    loaded = dashboard_start["used"]
    assert {"kinematics.encoders", "scipy.special"} <= loaded
    assert "scipy.stats" not in loaded and "scipy.optimize" not in loaded


@ONE_START
def test_after_the_preload_a_first_search_imports_no_scipy_or_plotly_module(
    dashboard_start: dict[str, set[str]],
) -> None:
    """What ``augur serve`` loads on its warm-up thread after the first result is all the
    scipy and plotly a search and its PDF figure use: nothing of either is imported by
    them afterwards (without it: scipy.optimize and plotly's layout classes, half a second
    of the first search)."""
    searched = dashboard_start["searched"]
    assert "kinematics.plan_kernels" in searched  # the search ran
    assert [m for m in searched if m.split(".")[0] in ("scipy", "plotly", "_plotly_utils")] == []
