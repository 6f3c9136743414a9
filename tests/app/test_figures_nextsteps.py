"""Next-steps figures: densities that integrate to one, one bin per quantisation level."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.formats.figures_nextsteps import (
    convergence_figure,
    encoder_histogram_figure,
    registration_figure,
    tracker_overlay_figure,
)
from kinematics.encoders import encoder_statistics
from kinematics.fine_positioning import FineStep
from kinematics.registration import register_points
from kinematics.tracker_compare import compare_measurements

STEP_RAD = 2.0 * math.pi / 2**20


def _bars_integral(trace) -> float:  # type: ignore[no-untyped-def]
    return float(np.sum(np.asarray(trace.y) * np.asarray(trace.width)))


def _curve_integral(trace) -> float:  # type: ignore[no-untyped-def]
    return float(np.trapezoid(np.asarray(trace.y), np.asarray(trace.x)))


def test_encoder_histograms_are_densities_with_one_bin_per_level() -> None:
    rng = np.random.default_rng(80)
    n = 2000
    q = np.round(rng.standard_normal((n, 6)) * 2.0) * STEP_RAD  # sigma = 2 steps
    q[:, 5] = rng.standard_normal(n) * 1e-4  # an unquantised joint with many levels
    stats = encoder_statistics(np.arange(n) / 125.0, q)
    fig = encoder_histogram_figure(q, stats)
    bars = [t for t in fig.data if t.type == "bar"]
    curves = [t for t in fig.data if t.type == "scatter"]
    assert len(bars) == 6 and len(curves) == 6
    for j, (bar, curve) in enumerate(zip(bars, curves, strict=True)):
        # A density histogram sums to one (float rounding); the normal over +/-4.5 sigma
        # holds 1 - 7e-6 of its mass, and the trapezoid rule on 241 points is finer still.
        assert _bars_integral(bar) == pytest.approx(1.0, rel=1e-12)
        assert _curve_integral(curve) == pytest.approx(1.0, abs=1e-4)
        if j < 5:
            # One bin of one step centred on every level from the lowest to the highest
            # (a level in between that was never read is an empty bin).
            dev_urad = (q[:, j] - stats.joints[j].mean_rad) * 1e6
            levels = np.unique(np.round(dev_urad, 6))
            assert len(bar.x) == round((levels[-1] - levels[0]) / (STEP_RAD * 1e6)) + 1
            centres = np.asarray(bar.x)
            assert np.abs(centres[:, None] - levels[None, :]).min(axis=0).max() < 1e-6
            np.testing.assert_allclose(np.asarray(bar.width), STEP_RAD * 1e6, rtol=1e-9)


def test_constant_joint_is_drawn_without_a_curve() -> None:
    q = np.zeros((50, 6))
    q[:, 0] = np.random.default_rng(81).standard_normal(50) * 1e-5
    stats = encoder_statistics(np.arange(50.0), q)
    fig = encoder_histogram_figure(q, stats)
    assert sum(t.type == "scatter" for t in fig.data) == 1
    with pytest.raises(ValueError, match="shape"):
        encoder_histogram_figure(q[:10], stats)


def test_tracker_overlays_one_panel_per_axis() -> None:
    rng = np.random.default_rng(82)
    cov = np.diag([1e-8, 4e-8, 9e-10])
    points = rng.multivariate_normal(np.zeros(3), cov + 4e-10 * np.eye(3), 300)
    comparison = compare_measurements(points, np.zeros(3), cov, 4e-10 * np.eye(3))
    fig = tracker_overlay_figure(points, comparison)
    bars = [t for t in fig.data if t.type == "bar"]
    curves = [t for t in fig.data if t.type == "scatter"]
    assert len(bars) == 3 and len(curves) == 3
    for bar, curve in zip(bars, curves, strict=True):
        assert _bars_integral(bar) == pytest.approx(1.0, rel=1e-12)
        assert _curve_integral(curve) == pytest.approx(1.0, abs=1e-3)
    assert "inside the predicted 95 % ellipsoid" in fig.layout.title.text


def test_convergence_and_registration_figures() -> None:
    steps = [
        FineStep(i, np.zeros(3), np.zeros(3), np.array([e, 0.0, 0.0]), e)
        for i, e in enumerate([5e-4, 3e-5, 8e-6])
    ]
    fig = convergence_figure(steps, 1e-5, 2e-5, "converged")
    assert fig.layout.yaxis.type == "log"
    np.testing.assert_allclose(fig.data[0].y, [500.0, 30.0, 8.0])
    assert "converged" in fig.layout.title.text
    # Limits are drawn in data units (um), not as log10-coordinate shapes.
    limits = {t.name.split()[0]: t.y for t in fig.data[4:]}
    np.testing.assert_allclose(limits["tolerance"], [10.0, 10.0])
    np.testing.assert_allclose(limits["noise"], [20.0, 20.0])
    assert len(fig.layout.shapes) == 0
    assert len(convergence_figure([], 1e-5, 2e-5).data) == 2
    assert len(convergence_figure([], 1e-5, math.inf).data) == 1

    rng = np.random.default_rng(83)
    base = rng.uniform(-0.3, 0.3, (5, 3))
    reg = register_points(base + rng.normal(0, 1e-5, base.shape), base)
    bar = registration_figure(reg, list("ABCDE")).data[0]
    np.testing.assert_allclose(bar.y, reg.residual_norms_m * 1e6)
    with pytest.raises(ValueError, match="5 entries"):
        registration_figure(reg, ["A"])
