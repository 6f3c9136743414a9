"""What each entry point imports, and the stdlib quantiles that keep scipy.stats out of it."""

from __future__ import annotations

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


def test_what_the_dashboard_imports_loads_no_scipy_stats() -> None:
    # scipy.stats costs about 0.6 s of every process that imports it; these modules use it
    # only in functions the dashboard's start never calls (lotus for its MAX_INPUTS). The
    # closed-loop PDF of every Plan candidate needs chi-square CDFs: scipy.special's
    # (scipy.stats took 1.4 s at the first Plan search); a tracker comparison's binomial
    # interval, scipy.special's inverse incomplete beta (0.6 s at the first comparison).
    loaded = _modules_after(
        "import kinematics.tracker_compare, kinematics.calibration, kinematics.closed_loop\n"
        "import kinematics.encoders, kinematics.planning, kinematics.lotus\n"
        "import numpy as np\n"
        "from kinematics.closed_loop import LoopNoise, closed_loop_covariance\n"
        "noise = LoopNoise(tracker_u_m=5e-6, readings=4, stage_repeatability_m=1e-6)\n"
        "closed_loop_covariance(np.eye(3), noise, accept_radius_m=6e-6)\n"
        "kinematics.tracker_compare.clopper_pearson(19, 20)"
    )
    assert "scipy.stats" not in loaded and "scipy.optimize" not in loaded


def test_the_dashboards_import_and_build_load_no_numba_and_no_scipy_spatial() -> None:
    # Every `augur serve` imports the dashboard before it prints its address, and its first
    # analysis needs neither: numba (about 0.4 s) loads with the JIT kernels on the warm-up
    # thread afterwards, scipy.spatial (about 0.5 s) was only for quaternions and one Euler
    # rotation (kinematics.frames). Each dashboard, as it is built, also asks lotus how many
    # inputs it takes (the method's note): kinematics.lotus, whose kernels load where it runs.
    # One process for both checks: each such process costs about a CPU-second.
    loaded = _modules_after(
        "import app.dashboard.app\n"
        "from app.formats.request import AnalysisSettings, lotus_unavailable_reason\n"
        "assert lotus_unavailable_reason(AnalysisSettings())"
    )
    assert "viser" in loaded and "kinematics.lotus" in loaded  # what was meant was imported
    assert "numba" not in loaded
    assert not {m for m in loaded if m.startswith(("scipy.spatial", "scipy.special"))}
    assert "scipy.stats" not in loaded and "scipy.optimize" not in loaded
