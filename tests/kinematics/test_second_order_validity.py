"""Where second order's Cornish-Fisher intervals hold, and its check against Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from app.formats.request import AnalysisSettings
from kinematics.analysis import analyze
from kinematics.statistics import (
    CORNISH_FISHER_MAX_EXCESS_KURTOSIS,
    CORNISH_FISHER_MAX_SKEWNESS,
    cornish_fisher_intervals,
    cornish_fisher_outside,
)

# Issue 11 item 17: a singular pose with large joint uncertainty.
SINGULAR = AnalysisSettings(
    joints_deg=(0, -90, 0, -90, 0, 0), stage_mm=(10, 10, 10), joint_sigma_deg=(2.0,) * 6
)
NEAR_LINEAR = AnalysisSettings(joints_deg=(10, -80, 60, -30, 70, 20), stage_mm=(10, 20, 30))


def cf_error_in_std(dist: stats.rv_continuous) -> float:
    """Return the largest error of the Cornish-Fisher 2.5 / 97.5 % quantiles, in std."""
    mean, var, g1, g2 = (float(v) for v in dist.stats("mvsk"))
    std = np.sqrt(var)
    cf = cornish_fisher_intervals(
        np.full(3, mean), np.full(3, std), np.full(3, g1), np.full(3, g2)
    )[0]
    exact = dist.ppf([0.025, 0.975])
    return float(np.max(np.abs(cf - exact)) / std)


def test_the_stated_bounds_match_the_reference_families() -> None:
    # At the bounds the expansion is within 0.04 std of the exact quantiles ...
    assert cf_error_in_std(stats.gamma(4.0)) < 0.04  # skewness 1
    assert cf_error_in_std(stats.t(10)) < 0.04  # excess kurtosis 1
    assert stats.gamma(4.0).stats("s") == pytest.approx(CORNISH_FISHER_MAX_SKEWNESS)
    assert stats.t(10).stats("k") == pytest.approx(CORNISH_FISHER_MAX_EXCESS_KURTOSIS)
    # ... and far outside them (the shapes) it is off by a fifth of a std or more.
    assert cf_error_in_std(stats.gamma(0.8)) > 0.15
    assert cf_error_in_std(stats.t(5)) > 0.3


def test_outside_flags_only_beyond_the_bounds() -> None:
    flags = cornish_fisher_outside(np.array([0.5, -2.2, np.nan]), np.array([0.9, 8.2, np.nan]))
    assert flags.tolist() == [False, True, False]


def test_second_order_warns_at_the_singular_pose() -> None:
    robot = SINGULAR.to_robot()
    result = analyze(robot, SINGULAR.to_inputs(robot), "second-order")
    assert result.skewness[2] == pytest.approx(-2.2, abs=0.1)
    shape_warnings = [w for w in result.warnings if "beyond where the Cornish-Fisher" in w]
    assert [w[0] for w in shape_warnings] == ["y", "z"]


def test_no_shape_warning_where_the_model_is_nearly_linear() -> None:
    robot = NEAR_LINEAR.to_robot()
    result = analyze(robot, NEAR_LINEAR.to_inputs(robot), "second-order")
    assert not any("Cornish-Fisher" in w for w in result.warnings)


def test_validate_checks_second_order_against_monte_carlo() -> None:
    robot = SINGULAR.to_robot()
    inputs = SINGULAR.to_inputs(robot)
    so = analyze(robot, inputs, "second-order", validate=True, samples=200_000, seed=3)
    v = so.validation
    assert v is not None and v.method == "second-order"
    mc = analyze(robot, inputs, "mc", samples=200_000, seed=3)
    # The check compares second order's own (Cornish-Fisher) interval with Monte Carlo's.
    z_high_miss = abs(so.coverage_interval_95_m[2, 1] - mc.coverage_interval_95_m[2, 1])
    assert v.d_high_m[2] == pytest.approx(z_high_miss, rel=1e-9)
    assert z_high_miss > 300e-6  # the issue measured 520 um at 1e6 trials
    assert not v.passed and not v.axis_passed[2]
    assert any("second order is not validated" in w for w in so.warnings)


def test_validate_passes_second_order_where_it_holds() -> None:
    robot = NEAR_LINEAR.to_robot()
    inputs = NEAR_LINEAR.to_inputs(robot)
    v = analyze(robot, inputs, "second-order", validate=True, samples=200_000, seed=4).validation
    assert v is not None and v.method == "second-order" and v.passed
    first = analyze(robot, inputs, "linear", validate=True, samples=200_000, seed=4).validation
    assert first is not None and first.method == "linear"
