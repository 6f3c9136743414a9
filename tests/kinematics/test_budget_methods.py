"""Every method with the whole budget: known answers, Monte Carlo against first order."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import trapezoid

from kinematics import parameters as P
from kinematics.analysis import analyze
from kinematics.batch_full import full_deviated
from kinematics.chain import build_chain, end_pose
from kinematics.derivatives import position_hessian, position_third_diagonal
from kinematics.inputs import HALF_WIDTH, input_pdf, make_inputs, sample_deviations
from kinematics.lotus import input_grid
from kinematics.model import INPUT_NAMES, AugmentedRobot, make_robot
from kinematics.montecarlo import draw
from kinematics.robots import DHTable
from tests.kinematics.test_parameters import random_vector, tilted_robot

POSES = (
    (np.radians([10, -80, 60, -30, 70, 20]), np.array([0.01, 0.02, 0.03])),
    (np.radians([-40, -120, 100, 45, -60, 90]), np.array([0.04, 0.005, 0.025])),
    (np.radians([150, -30, -70, 10, 100, -45]), np.array([0.02, 0.045, 0.01])),
)


def budget_inputs(
    joints: np.ndarray,
    stage: np.ndarray,
    sigmas: dict[str, float],
    kinds: dict[str, str] | None = None,
    covariance: np.ndarray | None = None,
    cte_per_k: float = P.DEFAULT_CTE_PER_K,
):
    """Return an InputModel with the pose exact and the named inputs uncertain."""
    extra = [n for n in P.PARAMETER_NAMES if n in sigmas and n not in INPUT_NAMES]
    names = INPUT_NAMES + tuple(extra)
    std = np.array([sigmas.get(n, 0.0) for n in names])
    nominal = np.concatenate([joints, stage, np.zeros(len(extra))])
    kind = [(kinds or {}).get(n, "normal") for n in names]
    return make_inputs(nominal, std, kind, covariance=covariance, names=names, cte_per_k=cte_per_k)


def test_d1_alone_gives_exactly_its_sigma_along_z() -> None:
    robot = make_robot()
    for joints, stage in POSES:
        inputs = budget_inputs(joints, stage, {"d1": 1e-4})
        lin = analyze(robot, inputs, "linear")
        np.testing.assert_allclose(lin.std_m, [0.0, 0.0, 1e-4], rtol=1e-15, atol=1e-18)
        # Monte Carlo: z moves by exactly the d1 draw, x and y not at all (rounding only).
        mc = analyze(robot, inputs, "mc", samples=20_000, seed=1)
        assert mc.std_m[0] < 1e-15 and mc.std_m[1] < 1e-15
        np.testing.assert_allclose(mc.std_m[2], 1e-4, rtol=4 / math.sqrt(2 * 20_000))
        lotus = analyze(robot, inputs, "lotus")
        np.testing.assert_allclose(lotus.std_m[2], 1e-4, rtol=1e-6)


def test_theta1_gives_the_same_result_as_q1() -> None:
    robot = make_robot()
    joints, stage = POSES[0]
    u = math.radians(0.1)
    q1 = budget_inputs(joints, stage, {"q1": u})
    theta1 = budget_inputs(joints, stage, {"theta1": u})
    for method in ("linear", "second-order"):
        a, b = analyze(robot, q1, method), analyze(robot, theta1, method)
        # the extended path's second order rests on central differences (~1e-8 relative)
        np.testing.assert_allclose(b.covariance_m2, a.covariance_m2, rtol=1e-7, atol=1e-18)
        np.testing.assert_allclose(b.mean_m, a.mean_m, rtol=0, atol=1e-12)
    # Monte Carlo: one uncertain input, the same seed: the same draws through two kernels.
    a = analyze(robot, q1, "mc", samples=5000, seed=3)
    b = analyze(robot, theta1, "mc", samples=5000, seed=3)
    np.testing.assert_allclose(b.cloud_m, a.cloud_m, rtol=0, atol=1e-12)


def test_dT_acts_as_a_common_length_scale() -> None:
    robot = make_robot()
    joints, stage = POSES[1]

    def scaled_end(e: float) -> np.ndarray:
        dh = robot.dh
        table = DHTable(name="scaled", d=dh.d * (1 + e), a=dh.a * (1 + e), alpha=dh.alpha)
        chain = build_chain(AugmentedRobot(dh=table, stage=robot.stage))
        return end_pose(chain, chain.new_data(), np.concatenate([joints, stage]))[1]

    # p is affine in the scale factor: the difference is exact up to rounding.
    dp_de = (scaled_end(1e-3) - scaled_end(-1e-3)) / 2e-3
    cte, u_t = 12e-6, 2.0
    lin = analyze(robot, budget_inputs(joints, stage, {"dT": u_t}, cte_per_k=cte), "linear")
    np.testing.assert_allclose(lin.std_m, np.abs(dp_de) * cte * u_t, rtol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_inputs_with_the_same_effect_add_or_cancel(sign: float) -> None:
    robot = make_robot()
    joints, stage = POSES[2]
    u = 1e-4
    cov = np.zeros((10, 10))
    cov[0, 0] = cov[9, 9] = u**2
    cov[0, 9] = cov[9, 0] = sign * u**2
    inputs = budget_inputs(joints, stage, {"q1": u, "theta1": u}, covariance=cov)
    single = analyze(robot, budget_inputs(joints, stage, {"q1": u}), "linear")
    lin = analyze(robot, inputs, "linear")
    mc = analyze(robot, inputs, "mc", samples=20_000, seed=4)
    if sign > 0:
        # r = +1: the standard uncertainties add, twice that of one alone.
        np.testing.assert_allclose(lin.std_m, 2 * single.std_m, rtol=1e-12)
        np.testing.assert_allclose(mc.std_m, 2 * single.std_m, rtol=4 / math.sqrt(2 * 20_000))
    else:
        # r = -1: theta1 + q1 = 0 in every draw; nothing is left.
        assert np.all(lin.std_m < 1e-14) and np.all(mc.std_m < 1e-12)
    budget = lin.budget
    assert budget is not None
    if sign > 0:
        # the correlation term doubles the two contributions: 1/4 + 1/4 + 1/2.
        np.testing.assert_allclose(budget.correlation_shares[:2], 0.5, rtol=1e-12)


def test_shares_sum_to_one_per_axis_in_total_and_by_group() -> None:
    robot = tilted_robot()
    rng = np.random.default_rng(5)
    joints, stage = POSES[0]
    sigmas = {n: 10 ** rng.uniform(-6, -4) for n in P.PARAMETER_NAMES}
    sigmas["dT"] = 1.0
    n = len(P.PARAMETER_NAMES)
    corr = np.eye(n)
    i, j = P.INDEX["theta2"], P.INDEX["theta3"]
    corr[i, j] = corr[j, i] = -0.5
    std = np.array([sigmas[name] for name in P.PARAMETER_NAMES])
    inputs = budget_inputs(joints, stage, sigmas, covariance=corr * np.outer(std, std))
    res = analyze(robot, inputs, "linear")
    b = res.budget
    assert b is not None and len(b.input_names) == n
    np.testing.assert_allclose(b.shares.sum(axis=1) + b.correlation_shares, 1.0, rtol=1e-12)
    assert b.correlation_m2 is not None
    trace = np.trace(res.covariance_m2)
    np.testing.assert_allclose(b.total_shares.sum() + b.correlation_m2.sum() / trace, 1.0)
    np.testing.assert_allclose(b.group_sum(b.shares).sum(axis=1), b.shares.sum(axis=1))
    assert set(b.group_names) == set(P.GROUPS)
    ranked = b.total_shares[list(b.ranked())]
    assert np.all(np.diff(ranked) <= 0.0)
    # contributions are (J u)^2 of the analytic Jacobian
    assert res.first_order is not None
    np.testing.assert_allclose(
        b.contributions_m2, (res.first_order.jacobian[:3] * std) ** 2, rtol=1e-12
    )


def small_sigma(name: str) -> float:
    """A standard uncertainty small enough for first order to hold to ~1e-4."""
    return {"rad": 2e-5, "m": 2e-5, "1": 2e-5, "K": 1.0}[P.SI_UNITS[name]]


@pytest.mark.parametrize("pose", range(3))
def test_monte_carlo_agrees_with_first_order_for_every_input(pose: int) -> None:
    robot = tilted_robot()
    joints, stage = POSES[pose]
    m = 20_000
    # std of a sample std ~ sigma / sqrt(2 M): 0.5 %; allow 5 of those.
    rtol = 5 / math.sqrt(2 * m)
    for k, name in enumerate(P.PARAMETER_NAMES):
        inputs = budget_inputs(joints, stage, {name: small_sigma(name)})
        lin = analyze(robot, inputs, "linear")
        rot0 = np.eye(3)
        pos = draw(robot, inputs, m, 100 + k, rot0).positions_m
        mc_std = pos.std(axis=0, ddof=1)
        big = lin.std_m.max()
        for a in range(3):
            # an axis with (almost) nothing: compare against the largest one instead
            tol = rtol * lin.std_m[a] if lin.std_m[a] > 1e-3 * big else 1e-3 * big
            assert abs(mc_std[a] - lin.std_m[a]) <= tol, (name, a, mc_std, lin.std_m)


def test_full_kernel_matches_the_parameter_model() -> None:
    robot = tilted_robot()
    rng = np.random.default_rng(6)
    xs = np.stack([random_vector(rng, robot) for _ in range(100)])
    rows = np.arange(P.N_PARAMETERS)
    rot_ref = np.eye(3)
    pos, rotvec = full_deviated(robot, np.zeros(P.N_PARAMETERS), rows, xs.T.copy(), 2e-5, rot_ref)
    rot, p = P.end_pose(robot, xs, 2e-5)
    np.testing.assert_allclose(pos, p, atol=1e-12)
    assert rotvec is not None
    # the rotation vector of R: its angle and axis rebuild R (Rodrigues)
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(Rotation.from_rotvec(rotvec).as_matrix(), rot, atol=1e-10)


def test_parameter_hessian_matches_the_chain_for_the_pose_inputs() -> None:
    # The extended path's central differences against pinocchio's exact second derivatives:
    # theta_i and q_i are the same motion, so their Hessian blocks coincide.
    robot = make_robot()
    joints, stage = POSES[0]
    u = 1e-3
    pose = budget_inputs(joints, stage, {n: u for n in INPUT_NAMES})
    sig = {f"theta{i}": u for i in range(1, 7)} | {n: u for n in INPUT_NAMES[6:]}
    extended = budget_inputs(joints, stage, sig)
    chain = build_chain(robot)
    data = chain.new_data()
    exact = position_hessian(chain, data, pose)
    approx = position_hessian(chain, data, extended)
    cols = [extended.names.index(f"theta{i}") for i in range(1, 7)] + [6, 7, 8]
    block = approx[:, cols][:, :, cols]
    np.testing.assert_allclose(block, exact, atol=1e-8 * np.abs(exact).max())
    third_exact = position_third_diagonal(chain, data, pose)
    third = position_third_diagonal(chain, data, extended)[:, cols][:, :, cols]
    np.testing.assert_allclose(third, third_exact, atol=1e-5 * np.abs(third_exact).max())


@pytest.mark.parametrize("kind", ["uniform", "triangular", "arcsine"])
def test_bounded_distributions_have_their_sigma_support_and_kurtosis(kind: str) -> None:
    u = 2e-5
    inputs = budget_inputs(*POSES[0], {"d2": u}, kinds={"d2": kind})
    dev = sample_deviations(inputs, 200_000, np.random.default_rng(7))[:, 9]
    half = HALF_WIDTH[kind] * u
    # JCGM 101 6.4: excess kurtosis -1.2 (uniform), -0.6 (triangular), -1.5 (arcsine).
    kurt = {"uniform": -1.2, "triangular": -0.6, "arcsine": -1.5}[kind]
    assert np.all(np.abs(dev) <= half)
    np.testing.assert_allclose(dev.std(), u, rtol=4 / math.sqrt(2 * 200_000) * 2)
    z = (dev - dev.mean()) / dev.std()
    assert abs(np.mean(z**4) - 3 - kurt) < 0.03
    grid = np.linspace(-1.2 * half, 1.2 * half, 4001)
    pdf = input_pdf(inputs, 9, grid)
    finite = np.isfinite(pdf)
    if kind != "arcsine":  # the arcsine density is not integrable by the trapezoid rule
        np.testing.assert_allclose(trapezoid(pdf[finite], grid[finite]), 1.0, rtol=2e-3)
    values, weights = input_grid(inputs, 9, 2001)
    np.testing.assert_allclose(weights.sum(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(math.sqrt(weights @ values**2), u, rtol=1e-3)


def test_correlated_inputs_must_be_normal_and_others_keep_their_distribution() -> None:
    joints, stage = POSES[0]
    cov = np.diag(np.r_[np.zeros(9), 1e-8, 1e-8, 1e-8])
    cov[9, 10] = cov[10, 9] = 0.5e-8
    names = {"theta2": 1e-4, "theta3": 1e-4, "d1": 1e-4}
    with pytest.raises(ValueError, match="theta2 is correlated but 'uniform'"):
        budget_inputs(joints, stage, names, kinds={"theta2": "uniform"}, covariance=cov)
    inputs = budget_inputs(joints, stage, names, kinds={"d1": "uniform"}, covariance=cov)
    dev = sample_deviations(inputs, 100_000, np.random.default_rng(8))
    d1 = dev[:, inputs.names.index("d1")]
    assert np.abs(d1).max() <= HALF_WIDTH["uniform"] * 1e-4  # still uniform
    r = np.corrcoef(dev[:, 9], dev[:, 10])[0, 1]
    assert abs(r - 0.5) < 4 / math.sqrt(100_000)


def test_validation_failure_adds_one_at_a_time_monte_carlo_shares() -> None:
    robot = make_robot()
    joints, stage = POSES[0]
    # 5 deg on joint 1 bends the circle: first order fails JCGM 101 section 8.
    inputs = budget_inputs(joints, stage, {"q1": math.radians(5), "d1": 1e-4})
    res = analyze(robot, inputs, "linear", validate=True, samples=50_000, seed=9)
    assert res.validation is not None and not res.validation.passed
    b = res.budget
    assert b is not None and b.mc_shares is not None
    np.testing.assert_allclose(b.mc_shares.sum(axis=1), 1.0, rtol=1e-12)
    # x and y move with q1 only; d1's Monte Carlo share of z is its 1e-4 m against q1's.
    np.testing.assert_allclose(b.mc_shares[:2, 0], 1.0)
    passed = analyze(robot, budget_inputs(joints, stage, {"d1": 1e-4}), "linear", validate=True)
    assert passed.budget is not None and passed.budget.mc_shares is None


def test_lotus_keeps_its_two_input_limit_with_parameters() -> None:
    inputs = budget_inputs(*POSES[0], {"d1": 1e-4, "a2": 1e-4, "dT": 1.0})
    with pytest.raises(ValueError, match="at most 2 uncertain inputs.*d1, a2, dT"):
        analyze(make_robot(), inputs, "lotus")


def test_names_must_start_with_the_pose_inputs() -> None:
    with pytest.raises(ValueError, match="the first nine inputs must be q1"):
        make_inputs(np.zeros(10), np.zeros(10), names=("d1",) + INPUT_NAMES)
    with pytest.raises(ValueError, match="unknown input 'd7'"):
        make_inputs(np.zeros(10), np.zeros(10), names=INPUT_NAMES + ("d7",))


@pytest.mark.parametrize("extended", [False, True])
def test_second_order_of_correlated_inputs(extended: bool) -> None:
    robot = make_robot()
    joints, stage = POSES[0]
    u = math.radians(1.0)  # large enough that the second-order terms matter
    names = {"q2": u, "q3": u} if not extended else {"q2": u, "theta3": u}
    base = budget_inputs(joints, stage, names)
    n = base.size
    j2, j3 = 1, base.names.index("q3" if not extended else "theta3")
    indep = analyze(robot, base, "second-order")

    def correlated(r: float):
        cov = np.diag(base.std**2)
        cov[j2, j3] = cov[j3, j2] = r * u * u
        assert cov.shape == (n, n)
        return budget_inputs(joints, stage, names, covariance=cov)

    # Whitening with a vanishing correlation is the uncorrelated formula again.
    tiny = analyze(robot, correlated(1e-9), "second-order")
    np.testing.assert_allclose(tiny.covariance_m2, indep.covariance_m2, rtol=1e-6, atol=1e-16)
    np.testing.assert_allclose(tiny.mean_m, indep.mean_m, rtol=0, atol=1e-9)
    # With -0.9 (shoulder and elbow compensate) second order sits on Monte Carlo, closer
    # than first order does.
    inputs = correlated(-0.9)
    so = analyze(robot, inputs, "second-order")
    mc = analyze(robot, inputs, "mc", samples=400_000, seed=12)
    lin = analyze(robot, inputs, "linear")
    err_so = np.abs(so.std_m - mc.std_m)
    err_lin = np.abs(lin.std_m - mc.std_m)
    noise = 4 * mc.std_m / math.sqrt(2 * 400_000)
    assert np.all(err_so <= noise + 1e-3 * mc.std_m)
    assert np.all(np.abs(so.mean_m - mc.mean_m) <= 4 * mc.std_m / math.sqrt(400_000))
    assert err_lin.max() > err_so.max()


def test_sampled_positions_through_both_kernels() -> None:
    from kinematics.batch_full import sampled_positions

    robot = make_robot()
    joints, stage = POSES[1]
    rng = np.random.default_rng(13)
    nine = budget_inputs(joints, stage, {"q2": 1e-3, "sy": 1e-5})
    dev = sample_deviations(nine, 50, rng)
    # theta2 is the same motion as q2: the full kernel must give what the nine-input one does
    extended = budget_inputs(joints, stage, {"theta2": 1e-3, "sy": 1e-5})
    dev_ext = np.zeros((50, extended.size))
    dev_ext[:, 7] = dev[:, 7]
    dev_ext[:, extended.names.index("theta2")] = dev[:, 1]
    poses = np.tile(np.r_[joints, stage], (50, 1)) + rng.uniform(-0.1, 0.1, (50, 9)) * 1e-2
    np.testing.assert_allclose(
        sampled_positions(robot, extended, dev_ext, poses),
        sampled_positions(robot, nine, dev, poses),
        atol=1e-12,
    )
