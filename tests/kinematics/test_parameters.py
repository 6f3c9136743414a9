"""The parameter model against pinocchio's chain, central differences and known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinematics import parameters as P
from kinematics.chain import build_chain, end_pose
from kinematics.model import INPUT_NAMES, AugmentedRobot, make_robot
from kinematics.robots import DHTable, StageConfig

# Two float64 chains of ~20 products of O(1) numbers: agreement to a few hundred ulp.
EXACT = 1e-12


def tilted_robot() -> AugmentedRobot:
    """A UR5 with a rotated, offset stage mount, squareness and scale: nothing is trivial."""
    mount = np.eye(4)
    mount[:3, :3] = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    mount[:3, 3] = [0.01, -0.02, 0.05]
    stage = StageConfig(
        flange2stage=mount, squareness_rad=[1e-3, -2e-3, 5e-4], scale=[1e-5, -2e-5, 3e-5]
    )
    return AugmentedRobot(dh=make_robot("ur5").dh, stage=stage)


def random_deviations(rng: np.random.Generator) -> dict[str, float]:
    """Deviations of every model parameter, millimetres and milliradians in size."""
    out = {}
    for name in P.PARAMETER_NAMES:
        unit = P.SI_UNITS[name]
        size = {"rad": 2e-3, "m": 2e-3, "1": 5e-5, "K": 5.0}[unit]
        out[name] = float(rng.uniform(-size, size))
    return out


def random_vector(rng: np.random.Generator, robot: AugmentedRobot) -> np.ndarray:
    q = rng.uniform(-np.pi, np.pi, 6)
    s = rng.uniform(0.005, 0.045, 3)
    devs = random_deviations(rng)
    return P.parameter_vector(q, s, devs)


def test_names_groups_and_units() -> None:
    assert len(P.PARAMETER_NAMES) == len(set(P.PARAMETER_NAMES)) == P.N_PARAMETERS == 54
    assert P.PARAMETER_NAMES[:9] == INPUT_NAMES
    assert set(P.GROUP_OF.values()) == set(P.GROUPS)
    for block, names in (
        (P.THETA, [f"theta{i}" for i in range(1, 7)]),
        (P.BETA, ["beta2", "beta3"]),
        (P.SCALE, ["scale_x", "scale_y", "scale_z"]),
        (P.QUANT, [f"quant{i}" for i in range(1, 7)]),
    ):
        assert list(P.PARAMETER_NAMES[block]) == names
    assert P.PARAMETER_NAMES[P.DT] == "dT"
    assert P.GROUP_OF["quant3"] == "encoders" and P.GROUP_OF["square_xz"] == "stage"
    assert P.SI_UNITS["mount_ry"] == "rad" and P.SI_UNITS["scale_y"] == "1"


def test_unknown_and_repeated_names_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown input 'd7'.*valid inputs: q1"):
        P.check_names(["d1", "d7"])
    with pytest.raises(ValueError, match="'a2' is given twice"):
        P.check_names(["a2", "a2"])
    with pytest.raises(ValueError, match="q1 is a reading of the pose"):
        P.apply_deviations(make_robot(), {"q1": 0.1})


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_end_point_matches_pinocchio_chain_of_the_perturbed_model(seed: int) -> None:
    rng = np.random.default_rng(seed)
    robot = tilted_robot()
    x = random_vector(rng, robot)
    model_devs = {n: float(x[P.INDEX[n]]) for n in P.MODEL_NAMES}
    perturbed = P.apply_deviations(robot, model_devs, cte_per_k=2e-5)
    readings = x[:9].copy()
    readings[:6] += x[P.QUANT]
    chain = build_chain(perturbed)
    rot_ref, p_ref = end_pose(chain, chain.new_data(), readings)
    rot, p = P.end_pose(robot, x, cte_per_k=2e-5)
    np.testing.assert_allclose(p, p_ref, atol=EXACT)
    np.testing.assert_allclose(rot, rot_ref, atol=EXACT)


def central_differences(robot: AugmentedRobot, x: np.ndarray, cte: float) -> np.ndarray:
    """Return (6, 54): central differences of position and orientation (rotation vector)."""
    out = np.zeros((6, P.N_PARAMETERS))
    for j in range(P.N_PARAMETERS):
        # p is affine in dT (every length scales by the same factor, no rotation does),
        # so a step of 1 K is exact; elsewhere 1e-6 SI keeps truncation (h^2 ~ 1e-12) and
        # rounding (eps / h ~ 2e-10 m) both below 1e-8 of the columns' size.
        h = 1.0 if j == P.DT else 1e-6
        step = np.zeros(P.N_PARAMETERS)
        step[j] = h
        rot_p, p_p = P.end_pose(robot, x + step, cte)
        rot_m, p_m = P.end_pose(robot, x - step, cte)
        out[:3, j] = (p_p - p_m) / (2 * h)
        out[3:, j] = Rotation.from_matrix(rot_p @ rot_m.T).as_rotvec() / (2 * h)
    return out


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_analytic_jacobian_matches_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    robot = tilted_robot()
    x = random_vector(rng, robot)
    cte = 23e-6
    jac = P.pose_jacobian(robot, x, cte_per_k=cte)
    fd = central_differences(robot, x, cte)
    for rows in (slice(0, 3), slice(3, 6)):
        scale = np.linalg.norm(jac[rows], axis=0)
        err = np.linalg.norm(jac[rows] - fd[rows], axis=0)
        nonzero = scale > 1e-12
        assert np.all(err[nonzero] <= 1e-7 * scale[nonzero]), dict(
            zip(np.array(P.PARAMETER_NAMES)[nonzero], err[nonzero] / scale[nonzero], strict=True)
        )
        assert np.all(err[~nonzero] <= 1e-10)


def test_subset_and_batch_shapes() -> None:
    rng = np.random.default_rng(9)
    robot = tilted_robot()
    xs = np.stack([[random_vector(rng, robot) for _ in range(3)] for _ in range(2)])
    names = ["dT", "beta3", "q2", "mount_rz"]
    jac = P.pose_jacobian(robot, xs, names)
    assert jac.shape == (2, 3, 6, 4)
    assert P.end_position(robot, xs).shape == (2, 3, 3)
    for i in range(2):
        for k in range(3):
            full = P.pose_jacobian(robot, xs[i, k])
            np.testing.assert_allclose(jac[i, k], full[:, P.indices(names)], atol=EXACT)
    np.testing.assert_allclose(
        P.position_jacobian(robot, xs[0, 0], names), jac[0, 0, :3], atol=EXACT
    )


def test_theta_and_quant_act_like_the_encoder() -> None:
    rng = np.random.default_rng(10)
    x = random_vector(rng, make_robot())
    jac = P.pose_jacobian(make_robot(), x)
    for i in range(1, 7):
        np.testing.assert_array_equal(jac[:, P.INDEX[f"theta{i}"]], jac[:, P.INDEX[f"q{i}"]])
        np.testing.assert_array_equal(jac[:, P.INDEX[f"quant{i}"]], jac[:, P.INDEX[f"q{i}"]])


def test_d1_moves_the_end_point_along_base_z_only() -> None:
    rng = np.random.default_rng(11)
    robot = make_robot()
    for _ in range(5):
        x = P.parameter_vector(rng.uniform(-3, 3, 6), rng.uniform(0, 0.05, 3))
        np.testing.assert_allclose(
            P.pose_jacobian(robot, x, ["d1"])[:, 0], [0, 0, 1, 0, 0, 0], atol=EXACT
        )


def test_dT_is_the_derivative_along_a_common_length_scale() -> None:
    # Reference: scale every DH a and d by (1 + e) by hand, pinocchio's chain, differences
    # in e (p is affine in e: exact up to rounding).
    rng = np.random.default_rng(12)
    robot = tilted_robot()
    q = rng.uniform(-3, 3, 6)
    s = rng.uniform(0, 0.05, 3)

    def scaled_end(e: float) -> np.ndarray:
        dh = robot.dh
        table = DHTable(name="scaled", d=dh.d * (1 + e), a=dh.a * (1 + e), alpha=dh.alpha)
        chain = build_chain(AugmentedRobot(dh=table, stage=robot.stage))
        return end_pose(chain, chain.new_data(), np.concatenate([q, s]))[1]

    length_derivative = (scaled_end(1e-3) - scaled_end(-1e-3)) / 2e-3
    cte = 23e-6
    col = P.position_jacobian(robot, P.parameter_vector(q, s), ["dT"], cte)[:, 0]
    np.testing.assert_allclose(col, cte * length_derivative, rtol=1e-9, atol=1e-15)


def test_apply_deviations_keeps_the_nominal_robot_for_zero_deviations() -> None:
    robot = tilted_robot()
    same = P.apply_deviations(robot, {})
    np.testing.assert_allclose(same.stage.flange2stage, robot.stage.flange2stage, atol=EXACT)
    np.testing.assert_array_equal(same.dh.d, robot.dh.d)
    moved = P.apply_deviations(robot, {"beta2": 1e-3, "scale_z": 2e-6, "dT": 2.0}, 1e-5)
    assert moved.dh.beta[1] == 1e-3 and moved.stage.scale[2] == pytest.approx(3.2e-5)
    np.testing.assert_allclose(moved.dh.a, robot.dh.a * (1 + 2e-5))
