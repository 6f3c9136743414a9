"""Propagation methods against analytic values, each other and the paper's Table 2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.formats.request import PAPER_TABLE2, AnalysisSettings
from kinematics.analysis import analyze
from kinematics.chain import build_chain, end_pose
from kinematics.inputs import make_inputs
from kinematics.model import check_inputs, make_robot
from kinematics.montecarlo import tolerance
from kinematics.statistics import sample_intervals, symmetric_ranks

SIGMA = math.radians(0.1)
# A pose away from singularities where the model is nearly linear for 0.1 deg / 15 um.
NEAR_LINEAR = AnalysisSettings(joints_deg=(10, -80, 60, -30, 70, 20), stage_mm=(10, 20, 30))


def only_q1(joints_deg=(0.0,) * 6, stage_mm=(25.0, 25.0, 25.0)) -> AnalysisSettings:
    return PAPER_TABLE2.replace(joints_deg=joints_deg, stage_mm=stage_mm)


def circle_moments(x0: float, y0: float, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact mean and variance of (r cos(phi + d), r sin(phi + d)), d ~ N(0, s^2).

    Joint 1 turns the whole arm about the base z axis, so with only q1 uncertain the end
    point runs on that circle; E[cos(phi + d)] = cos(phi) exp(-s^2 / 2) and
    E[cos^2(phi + d)] = (1 + cos(2 phi) exp(-2 s^2)) / 2.
    """
    r, phi = math.hypot(x0, y0), math.atan2(y0, x0)
    m = np.array([r * math.cos(phi), r * math.sin(phi)]) * math.exp(-(s**2) / 2)
    e2 = (
        np.array(
            [
                1 + math.cos(2 * phi) * math.exp(-2 * s**2),
                1 - math.cos(2 * phi) * math.exp(-2 * s**2),
            ]
        )
        * r**2
        / 2
    )
    return m, e2 - m**2


def test_paper_table2_lotus_mc_linear() -> None:
    robot = PAPER_TABLE2.to_robot()
    inputs = PAPER_TABLE2.to_inputs(robot)
    paper_mean = np.array([-0.7920, -0.2165, 0.0195])
    paper_std = np.array([3.7784e-4, 0.0014])
    for method in ("lotus", "mc", "linear"):
        res = analyze(robot, inputs, method, samples=200_000, seed=2)
        # The paper prints the mean to 4 decimals (0.5e-4 m) and y, z agree to that. Its
        # x, -0.7920, is 2.5e-4 m from the model's -0.79225 (flange x -0.81725 plus the
        # 25 mm stage), more than its rounding: x is held to 3e-4 m.
        # The curvature of the q1 circle moves the mean by r s^2 / 2 = 1.2e-6 m from the
        # nominal -0.21645 that the paper rounds to -0.2165: allow that on top.
        np.testing.assert_allclose(res.mean_m[1:], paper_mean[1:], atol=0.5e-4 + 2e-6)
        assert abs(res.mean_m[0] - paper_mean[0]) < 3e-4
        # x std to the paper's 5 digits within its own discretisation (2e-4 relative);
        # Monte Carlo adds its standard error sqrt(1/(2M)) ~ 1.6e-3 relative, times 4.
        rel = 2e-4 if method != "mc" else 7e-3
        assert abs(res.std_m[0] / paper_std[0] - 1) < rel
        assert abs(res.std_m[1] - paper_std[1]) <= 0.5e-4  # printed as 0.0014
        # z is constant: the paper's skewness of 1 is rounding noise, reported undefined.
        assert res.std_m[2] < 1e-12
        assert res.skewness[2] is None and res.moment_notes[2] is not None
        # x and y "approximately symmetrical" (|skewness| < 0.5); x skewness near 0.0201.
        if method != "linear":
            assert abs(res.skewness[0] - 0.0201) < (0.0015 if method == "lotus" else 0.012)
            assert abs(res.skewness[1]) < 0.02


def test_lotus_matches_exact_circle_moments() -> None:
    settings = only_q1(joints_deg=(30, -40, 50, 0, 20, 0))
    robot = settings.to_robot()
    big = settings.replace(joint_sigma_deg=(3.0, 0, 0, 0, 0, 0))  # curvature visible
    for s in (settings, big):
        inputs = s.to_inputs(robot)
        res = analyze(robot, inputs, "lotus")
        _, p0 = end_pose(build_chain(robot), build_chain(robot).new_data(), inputs.nominal)
        mean, var = circle_moments(p0[0], p0[1], inputs.std[0])
        # The +/-8 sigma grid of 20001 cells integrates the smooth moments to ~1e-9
        # relative (midpoint rule error (h/sigma)^2/24 of the second moment).
        np.testing.assert_allclose(res.mean_m[:2], mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(res.std_m[:2] ** 2, var, rtol=1e-6)
        assert abs(res.mean_m[2] - p0[2]) < 1e-12


@pytest.mark.slow
def test_lotus_two_inputs_and_uniform() -> None:
    # Stage x and y only: the point moves linearly, so the output is the inputs mapped.
    s = AnalysisSettings(
        joints_deg=(0, -90, 90, 0, 90, 0),
        stage_mm=(20, 20, 20),
        joint_sigma_deg=(0,) * 6,
        stage_sigma_um=(15, 10, 0),
        stage_dist="uniform",
    )
    robot = s.to_robot()
    res = analyze(robot, s.to_inputs(robot), "lotus")
    # Total variance is preserved by the rotation into the base frame.
    assert res.samples == 801 * 801
    np.testing.assert_allclose(np.trace(res.covariance_m2), 15e-6**2 + 10e-6**2, rtol=1e-5)
    # Each axis is a sum of two scaled uniforms: skewness 0.
    for sk in res.skewness:
        assert sk is None or abs(sk) < 1e-6


def test_lotus_refuses_three_inputs() -> None:
    s = PAPER_TABLE2.replace(joint_sigma_deg=(0.1, 0.1, 0.1, 0, 0, 0))
    with pytest.raises(ValueError, match="at most 2 uncertain inputs.*q1, q2, q3"):
        analyze(s.to_robot(), s.to_inputs(), "lotus")


@pytest.mark.slow
def test_linear_matches_monte_carlo_near_linear_pose() -> None:
    robot = NEAR_LINEAR.to_robot()
    inputs = NEAR_LINEAR.to_inputs(robot)
    lin = analyze(robot, inputs, "linear")
    m = 200_000
    mc = analyze(robot, inputs, "mc", samples=m, seed=4)
    # Standard error of a variance estimate: sqrt(2/M) relative (0.3 %); 4 of them, plus
    # the nonlinearity at 0.1 deg (second-order terms ~1e-3 relative).
    np.testing.assert_allclose(mc.std_m, lin.std_m, rtol=4 * math.sqrt(2 / m) / 2 + 2e-3)
    np.testing.assert_allclose(
        mc.mean_m, lin.mean_m, atol=4 * float(lin.std_m.max()) / math.sqrt(m)
    )
    assert not lin.warnings
    # Share of Monte Carlo points inside the first-order 95 % ellipsoid: binomial
    # standard error sqrt(0.95 * 0.05 / M) = 4.9e-4; allow 4 of them.
    v = analyze(robot, inputs, "linear", validate=True, samples=m, seed=5).validation
    assert v is not None
    assert abs(v.fraction_inside_ellipsoid - 0.95) < 4 * math.sqrt(0.95 * 0.05 / m)
    # JCGM 101 section 8 needs Monte Carlo end points stable to delta (5 um on y here,
    # where 2e5 trials leave them ~6 um uncertain): validate with the adaptive procedure.
    v = analyze(robot, inputs, "linear", validate=True, adaptive=True, ndig=2, seed=5).validation
    assert v is not None and v.passed, v
    # Budget rows sum to one.
    np.testing.assert_allclose(lin.budget.shares.sum(axis=1), 1.0, rtol=1e-12)
    # The Monte Carlo ellipsoid contains 95 % of the points by construction, and its k
    # is close to chi-square's for a near-Gaussian output.
    assert abs(mc.ellipsoid_95.k - lin.ellipsoid_95.k) < 0.02


def test_the_linear_warnings_name_a_wrist_singularity_and_nothing_at_a_regular_pose() -> None:
    # q5 = 0 lines the UR5's fourth and sixth joint axes up: the arm's Jacobian loses
    # rank there (the classic wrist singularity); at NEAR_LINEAR (q5 = 70 deg) it does not.
    robot = NEAR_LINEAR.to_robot()
    singular = NEAR_LINEAR.replace(joints_deg=(10, -80, 60, -30, 0, 20)).to_inputs(robot)
    said = analyze(robot, singular, "linear").warnings
    assert any("the arm is near a singularity" in w for w in said), said
    assert analyze(robot, NEAR_LINEAR.to_inputs(robot), "linear").warnings == ()


@pytest.mark.parametrize("u", [0.19, 0.21])
def test_an_input_whose_second_order_effect_nears_its_first_is_named(u: float) -> None:
    # q1 alone turns the end point on a circle of radius r about the base z axis:
    # |dp/dq1| = r and |d2p/dq1^2| = r, so its first-order effect is r u and its
    # second-order one r u^2 / 2. Their ratio, 2 / u, falls below the margin of 10 at
    # u = 0.2 rad (11.5 deg, beyond the command line's 10 deg; the API takes it).
    robot = make_robot("ur5")
    nominal = np.array([0.3, -1.0, 1.2, -0.5, 1.1, 0.2, 0.01, 0.02, 0.03])
    chain = build_chain(robot)
    _, p = end_pose(chain, chain.new_data(), nominal)
    r = math.hypot(p[0], p[1])
    said = analyze(robot, make_inputs(nominal, [u] + [0.0] * 8), "linear").warnings
    named = [w for w in said if w.startswith("first order is invalid for")]
    if u < 0.2:
        assert named == [], said
    else:
        assert named == [
            f"first order is invalid for q1: its first-order effect ({r * u:.3g} m) is not "
            f"large against its second-order effect ({r * u * u / 2:.3g} m) at this pose; "
            "use mc or second-order"
        ]


def test_second_order_where_first_order_collapses() -> None:
    # Turn joint 1 so that the end point lies on the base x axis: dx/dq1 = -y = 0, so
    # first order gives no x spread, while x = r cos(d) has std r s^2 / sqrt(2) and mean
    # shift -r s^2 / 2 (exact for the second-order model with a Gaussian d).
    base = only_q1(joints_deg=(0, -60, 80, 0, 30, 0), stage_mm=(10, 10, 10))
    robot = base.to_robot()
    _, p = end_pose(
        build_chain(robot), build_chain(robot).new_data(), base.to_inputs(robot).nominal
    )
    q1 = -math.degrees(math.atan2(p[1], p[0]))
    s = base.replace(joints_deg=(q1, -60, 80, 0, 30, 0), joint_sigma_deg=(1.0, 0, 0, 0, 0, 0))
    inputs = s.to_inputs(robot)
    r = math.hypot(p[0], p[1])
    u = inputs.std[0]
    lin = analyze(robot, inputs, "linear")
    assert lin.std_m[0] < 1e-9
    assert any("underestimates the spread along x" in w for w in lin.warnings)
    so = analyze(robot, inputs, "second-order")
    np.testing.assert_allclose(so.std_m[0], r * u**2 / math.sqrt(2), rtol=1e-3)
    np.testing.assert_allclose(so.mean_m[0] - r, -r * u**2 / 2, rtol=1e-3)
    m = 400_000
    mc = analyze(robot, inputs, "mc", samples=m, seed=6)
    # Variance of a chi-square-like output has relative standard error sqrt((2 + kurt)/M).
    np.testing.assert_allclose(mc.std_m[0], so.std_m[0], rtol=4 * math.sqrt(14 / m) / 2 + 1e-3)
    # Validation of first order fails on x.
    v = analyze(robot, inputs, "linear", validate=True, samples=100_000, seed=7).validation
    assert v is not None and not v.passed and not v.axis_passed[0]


def test_second_order_equals_linear_for_the_stage_only() -> None:
    # The stage enters linearly: every second derivative vanishes.
    s = NEAR_LINEAR.replace(joint_sigma_deg=(0,) * 6)
    robot = s.to_robot()
    lin = analyze(robot, s.to_inputs(robot), "linear")
    so = analyze(robot, s.to_inputs(robot), "second-order")
    np.testing.assert_allclose(so.covariance_m2, lin.covariance_m2, rtol=1e-9, atol=1e-24)
    np.testing.assert_allclose(so.mean_m, lin.mean_m, atol=1e-15)


def test_uniform_and_empirical_inputs_in_monte_carlo() -> None:
    s = NEAR_LINEAR.replace(
        joint_sigma_deg=(0,) * 6, stage_sigma_um=(15, 0, 0), stage_dist="uniform"
    )
    robot = s.to_robot()
    m = 200_000
    res = analyze(robot, s.to_inputs(robot), "mc", samples=m, seed=8)
    # One uniform input, linear model: |p - p0| is uniform with std 15 um, excess kurtosis
    # -1.2 along the axis it projects on most (std error of kurtosis ~ sqrt(24/M)).
    np.testing.assert_allclose(np.sqrt(np.trace(res.covariance_m2)), 15e-6, rtol=0.01)
    dominant = int(np.argmax(res.std_m))
    assert abs(res.excess_kurtosis[dominant] + 1.2) < 4 * math.sqrt(24 / m) + 0.01
    rng = np.random.default_rng(0)
    recorded = rng.laplace(0.0, 1e-5, 5000)
    nominal = s.to_inputs(robot).nominal
    inputs = make_inputs(
        nominal,
        np.zeros(9),
        ["normal"] * 6 + ["empirical", "normal", "normal"],
        empirical=[None] * 6 + [recorded, None, None],
    )
    res = analyze(robot, inputs, "mc", samples=m, seed=9)
    np.testing.assert_allclose(
        np.sqrt(np.trace(res.covariance_m2)), recorded.std(ddof=1), rtol=0.02
    )


def test_correlated_inputs_linear_against_monte_carlo() -> None:
    robot = NEAR_LINEAR.to_robot()
    base = NEAR_LINEAR.to_inputs(robot)
    corr = np.eye(9)
    corr[1, 2] = corr[2, 1] = -0.9  # shoulder and elbow errors compensate
    cov = corr * np.outer(base.std, base.std)
    inputs = make_inputs(base.nominal, base.std, "normal", covariance=cov)
    lin = analyze(robot, inputs, "linear")
    indep = analyze(robot, base, "linear")
    assert not np.allclose(lin.covariance_m2, indep.covariance_m2, rtol=0.05)
    m = 200_000
    mc = analyze(robot, inputs, "mc", samples=m, seed=10)
    np.testing.assert_allclose(mc.std_m, lin.std_m, rtol=4 * math.sqrt(2 / m) / 2 + 3e-3)


def test_adaptive_monte_carlo_meets_its_tolerance() -> None:
    robot = PAPER_TABLE2.to_robot()
    inputs = PAPER_TABLE2.to_inputs(robot)
    res = analyze(robot, inputs, "mc", adaptive=True, ndig=1, seed=11)
    exact = analyze(robot, inputs, "lotus")
    assert res.samples is not None and res.samples % 10_000 == 0 and res.samples >= 20_000
    assert not any("without meeting" in w for w in res.warnings)
    for a in range(2):
        delta = tolerance(float(exact.std_m[a]), 1)
        # JCGM 101 7.9: the stabilised u(y) is within delta of the true value.
        assert abs(res.std_m[a] - exact.std_m[a]) <= delta


def test_monte_carlo_is_reproducible_and_reports_its_seed() -> None:
    robot = NEAR_LINEAR.to_robot()
    inputs = NEAR_LINEAR.to_inputs(robot)
    a = analyze(robot, inputs, "mc", samples=150_000, seed=12)
    b = analyze(robot, inputs, "mc", samples=150_000, seed=12)
    np.testing.assert_array_equal(a.mean_m, b.mean_m)
    c = analyze(robot, inputs, "mc", samples=150_000)
    assert c.seed is not None
    d = analyze(robot, inputs, "mc", samples=150_000, seed=c.seed)
    np.testing.assert_array_equal(c.mean_m, d.mean_m)


def test_pdfs_integrate_to_one() -> None:
    robot = NEAR_LINEAR.to_robot()
    inputs = NEAR_LINEAR.to_inputs(robot)
    for method in ("linear", "mc"):
        res = analyze(robot, inputs, method, samples=50_000, seed=1)
        for pdf in res.pdfs:
            step = np.diff(pdf.grid_m)
            total = float(np.sum(0.5 * (pdf.density_per_m[1:] + pdf.density_per_m[:-1]) * step))
            # Trapezoid over +/-5 sigma (gaussian) or the bins (histogram: exact sum).
            assert abs(total - 1) < 0.02


def test_sample_intervals_match_order_statistics() -> None:
    rng = np.random.default_rng(1)
    for m in (20, 21, 1001, 54321):
        v = rng.normal(size=(m, 3))
        sym, short = sample_intervals(v)
        srt = np.sort(v, axis=0)
        q = int(0.95 * m + 0.5)
        r = math.ceil((m - q) / 2)
        np.testing.assert_array_equal(sym[:, 0], srt[r - 1])
        np.testing.assert_array_equal(sym[:, 1], srt[r - 1 + q])
        lengths = srt[q:] - srt[: m - q]
        best = lengths.argmin(axis=0)
        np.testing.assert_array_equal(short[:, 0], srt[best, [0, 1, 2]])
        assert symmetric_ranks(m) == (r - 1, r - 1 + q)


def test_tolerance_follows_jcgm101() -> None:
    # JCGM 101 7.9.2 example: u = 0.025 with ndig = 2 is 25 x 10^-3, delta = 0.5 x 10^-3.
    assert tolerance(0.025, 2) == pytest.approx(0.0005)
    assert tolerance(0.025, 1) == pytest.approx(0.005)
    assert tolerance(1137e-6, 2) == pytest.approx(5e-5)


def test_values_typed_at_a_limit_pass_and_one_micrometre_beyond_does_not() -> None:
    robot = make_robot("ur5")
    at = np.r_[np.pi, -np.pi, np.zeros(4), 0.0, 0.0508, 0.0508]
    np.testing.assert_array_equal(check_inputs(robot, at), at)
    with pytest.raises(ValueError, match=r"sz = 50.801 mm is outside its valid range"):
        check_inputs(robot, at + np.r_[np.zeros(8), 1e-6])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda r, i: analyze(r, i, "bogus"), "unknown method 'bogus'"),
        (lambda r, i: analyze(r, i, "mc", samples=0), "samples is 0"),
        (lambda r, i: analyze(r, i, "mc", ndig=3), "ndig is 3"),
        (lambda r, i: check_inputs(r, np.zeros(8)), r"9 inputs.*\(8,\)"),
        (
            lambda r, i: check_inputs(r, np.r_[np.zeros(6), 0.0, 0.06, 0.0]),
            r"sy = 60 mm is outside its valid range \[0, 50.8\] mm",
        ),
        (
            lambda r, i: check_inputs(r, np.r_[0, 0, 4.0, 0, 0, 0, 0, 0, 0]),
            r"q3 = 229.183 deg is outside its valid range \[-180, 180\] deg",
        ),
        (lambda r, i: check_inputs(r, np.r_[np.nan, np.zeros(8)]), "q1 is nan"),
        (lambda r, i: check_inputs(r, np.r_[0.0, -np.inf, np.zeros(7)]), "q2 is -inf; it must"),
        (lambda r, i: make_inputs(np.zeros(9), -np.ones(9)), "standard uncertainty of q1"),
        (lambda r, i: make_inputs(np.zeros(9), np.ones(9), "cauchy"), "distribution 'cauchy'"),
        (lambda r, i: make_inputs(np.zeros(9), np.ones(9), "empirical"), "no samples"),
        (
            lambda r, i: make_inputs(np.zeros(9), np.ones(9), covariance=-np.eye(9)),
            "positive semi-definite",
        ),
        (lambda r, i: make_inputs(np.zeros(9), np.ones(8)), r"std must have shape \(9,\)"),
    ],
)
def test_bad_input_is_refused_with_a_clear_message(call, match) -> None:
    robot = make_robot("ur5")
    inputs = NEAR_LINEAR.to_inputs(robot)
    with pytest.raises(ValueError, match=match):
        call(robot, inputs)


@pytest.mark.parametrize("method", ["linear", "second-order", "mc", "lotus"])
def test_every_method_carries_one_first_order_and_proper_ellipsoid_axes(method: str) -> None:
    # The first order inside any result is the linear method's covariance (the same
    # J cov_x J^T, computed once), and every ellipsoid's axes form a rotation (det +1).
    settings = only_q1(joints_deg=(10, -80, 60, -30, 70, 20)) if method == "lotus" else NEAR_LINEAR
    robot = settings.to_robot()
    inputs = settings.to_inputs(robot)
    result = analyze(robot, inputs, method, samples=20_000, seed=3)
    linear = analyze(robot, inputs, "linear")
    assert result.first_order is not None and linear.first_order is not None
    np.testing.assert_allclose(
        result.first_order.covariance_m2, linear.covariance_m2, rtol=1e-12, atol=1e-30
    )
    assert np.linalg.det(result.ellipsoid_95.axes) == pytest.approx(1.0, abs=1e-9)


def test_tracker_ellipsoid_is_the_statistics_ellipsoid() -> None:
    # One builder: the tracker comparison's Gaussian ellipsoid is statistics.ellipsoid
    # with k = sqrt(chi2_3(0.95)) = 2.7955 (JCGM 102 7.7).
    from kinematics.statistics import ellipsoid, proper_rotation
    from kinematics.tracker_compare import ellipsoid_from_covariance

    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T * 1e-8
    center = np.array([0.1, -0.2, 0.3])
    got = ellipsoid_from_covariance(center, cov)
    ref = ellipsoid(center, cov, 2.7955, 0.95)
    np.testing.assert_allclose(got.semi_axes_m, ref.semi_axes_m, rtol=2e-5)
    np.testing.assert_allclose(np.abs(got.axes), np.abs(ref.axes), atol=1e-12)
    reflection = np.diag([1.0, 1.0, -1.0])
    assert np.linalg.det(proper_rotation(reflection)) == pytest.approx(1.0)
