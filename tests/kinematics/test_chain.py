"""The chain against independent references: pinocchio's URDF model, finite differences."""

from __future__ import annotations

import importlib.metadata
import warnings

import numpy as np
import pinocchio as pin
import pytest

from kinematics.batch import batch_deviated, batch_positions
from kinematics.chain import (
    build_chain,
    end_jacobian,
    end_pose,
    flange_pose,
    position_hessian,
    position_third_diagonal,
)
from kinematics.frames import URDF_BASE2DH_BASE, dh_base_to_urdf_base, matrix_to_wxyz
from kinematics.model import make_robot
from kinematics.robots import StageConfig, calibrated_dh, robot_dh

# float64 chain of ~10 products of O(1) numbers: agreement to a few hundred ulp.
EXACT = 1e-12


def urdf_model() -> tuple[pin.Model, pin.Data, int]:
    path = importlib.metadata.distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        model = pin.buildModelFromUrdf(str(path))
    return model, model.createData(), model.getFrameId("tool0")


def random_inputs(rng: np.random.Generator, n: int, robot=None) -> np.ndarray:
    robot = robot or make_robot("ur5")
    lim = robot.limits
    return rng.uniform(lim[:, 0], lim[:, 1], (n, 9))


def test_flange_at_zero_matches_published_position() -> None:
    # docs/model.md: DH flange at q = 0 is (-0.81725, -0.19145, -0.005491) m.
    _, p = flange_pose(make_robot("ur5"), np.zeros(6))
    np.testing.assert_allclose(p, [-0.81725, -0.19145, -0.005491], atol=EXACT)


def test_dh_chain_matches_pinocchio_urdf_model() -> None:
    model, data, tool0 = urdf_model()
    robot = make_robot("ur5")
    rng = np.random.default_rng(7)
    for q in rng.uniform(-np.pi, np.pi, (50, 6)):
        pin.framesForwardKinematics(model, data, q)
        urdf = data.oMf[tool0]
        rot_dh, p_dh = flange_pose(robot, q)
        np.testing.assert_allclose(URDF_BASE2DH_BASE[:3, :3] @ urdf.translation, p_dh, atol=1e-9)
        np.testing.assert_allclose(URDF_BASE2DH_BASE[:3, :3] @ urdf.rotation, rot_dh, atol=1e-9)
        np.testing.assert_allclose(dh_base_to_urdf_base(p_dh), urdf.translation, atol=1e-9)


def test_stage_translates_along_flange_axes() -> None:
    robot = make_robot("ur5")
    rng = np.random.default_rng(3)
    for x in random_inputs(rng, 10):
        rot_f, p_f = flange_pose(robot, x[:6])
        rot, p = end_pose(build_chain(robot), build_chain(robot).new_data(), x)
        np.testing.assert_allclose(p, p_f + rot_f @ x[6:], atol=EXACT)
        np.testing.assert_allclose(rot, rot_f, atol=EXACT)


@pytest.mark.parametrize("name", ["ur5", "ur5e"])
def test_batched_fk_matches_pinocchio_model(name: str) -> None:
    mount = np.eye(4)
    mount[:3, :3] = pin.rpy.rpyToMatrix(0.1, -0.2, 0.3)
    mount[:3, 3] = [0.01, -0.02, 0.05]
    stage = StageConfig(flange2stage=mount, squareness_rad=np.array([1e-3, -2e-3, 5e-4]))
    robot = make_robot(name, stage)
    chain = build_chain(robot)
    data = chain.new_data()
    rng = np.random.default_rng(11)
    x = random_inputs(rng, 500, robot)
    ref = np.array([end_pose(chain, data, xi)[1] for xi in x])
    np.testing.assert_allclose(batch_positions(robot, x), ref, rtol=0, atol=EXACT)
    # Deviations about a nominal, small (polynomial trigonometry) and large (libm).
    nominal = x[0]
    for scale in (1e-3, 0.5):
        dev = rng.normal(0.0, scale, (200, 9))
        dev[:, 6:] = rng.uniform(-nominal[6:], robot.limits[6:, 1] - nominal[6:], (200, 3))
        rot0, _ = end_pose(chain, data, nominal)
        pos, rotvec = batch_deviated(robot, nominal, dev, rot0)
        ref = np.array([end_pose(chain, data, nominal + d)[1] for d in dev])
        np.testing.assert_allclose(pos, ref, rtol=0, atol=EXACT)
        from scipy.spatial.transform import Rotation

        ref_rv = np.array(
            [
                Rotation.from_matrix(end_pose(chain, data, nominal + d)[0] @ rot0.T).as_rotvec()
                for d in dev
            ]
        )
        np.testing.assert_allclose(rotvec, ref_rv, atol=1e-10)


def test_cosine_and_sine_near_the_nominal_angle_are_as_exact_as_the_library_s() -> None:
    # Reference: cos and sin of t0 + d in x87 extended precision (64-bit significand: the
    # sum and the functions carry 11 bits more than float64). The series branch is
    # within two float64 roundings of it (a float64 cos t0 and sin t0 are half a unit each,
    # the products and the sum a unit); the library's own cos(t0 + d) first rounds t0 + d
    # and is up to about twice as far off. Past NEAR_RAD the library's is used, as is.
    import math

    from kinematics.batch import NEAR_RAD, _cos_sin_near

    if np.finfo(np.longdouble).nmant < 63:
        pytest.skip("no extended precision long double on this platform")
    rng = np.random.default_rng(3)
    t0 = rng.uniform(-2 * np.pi, 2 * np.pi, 4000)
    d = np.concatenate(
        [rng.normal(0.0, 1e-3, 1000), rng.uniform(-NEAR_RAD, NEAR_RAD, 2000), [NEAR_RAD, -NEAR_RAD]]
    )
    d = np.concatenate([d, rng.uniform(NEAR_RAD, 0.5, 998) * rng.choice([-1.0, 1.0], 998)])
    pairs = list(zip(t0, d, strict=True))
    ours = np.array([_cos_sin_near(a, math.cos(a), math.sin(a), b) for a, b in pairs])
    exact = np.longdouble(t0) + np.longdouble(d)
    err = np.abs(ours - np.stack([np.cos(exact), np.sin(exact)], axis=1)).astype(np.float64)
    library = np.array([(math.cos(a + b), math.sin(a + b)) for a, b in pairs])
    near = np.abs(d) <= NEAR_RAD
    assert err[near].max() <= 2.5e-16
    np.testing.assert_array_equal(ours[~near], library[~near])


def test_rotation_vectors_of_small_and_large_rotations_are_scipy_s() -> None:
    # The log map of E R_ref^T: the series of asin|v| / |v| up to 2.9 deg, the arccosine of
    # the trace beyond. Rotations from exact rotation vectors (scipy's exponential map);
    # the matrices' rounding (1e-16) bounds what any method recovers: small rotations
    # within 4e-16 absolute (a wrong series term is off by 1e-6 or more), larger ones
    # within 1e-14 of the angle.
    from scipy.spatial.transform import Rotation

    from kinematics.batch import ROT_NEAR2, _rotvec

    rng = np.random.default_rng(5)
    axes = rng.standard_normal((600, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.concatenate(
        [10 ** rng.uniform(-7, np.log10(0.05), 300), rng.uniform(0.05, 2.5, 300)]
    )
    vectors = axes * angles[:, None]
    ref = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    for w, angle in zip(vectors, angles, strict=True):
        e = Rotation.from_rotvec(w).as_matrix() @ ref
        got = np.array(_rotvec(*e.ravel(), ref))
        if np.sin(angle) ** 2 <= ROT_NEAR2 * 0.99:
            np.testing.assert_allclose(got, w, rtol=0, atol=4e-16)
        else:  # (near 180 deg angle / sin(angle) grows: not this test's)
            assert np.linalg.norm(got - w) <= 1e-14 * angle


def fd_position(chain, data, x, h):
    out = np.zeros((3, 9))
    for i in range(9):
        e = np.zeros(9)
        e[i] = h
        out[:, i] = (end_pose(chain, data, x + e)[1] - end_pose(chain, data, x - e)[1]) / (2 * h)
    return out


def test_jacobian_matches_finite_differences() -> None:
    robot = make_robot("ur5")
    chain = build_chain(robot)
    data = chain.new_data()
    rng = np.random.default_rng(5)
    h = 1e-6
    # Central differences: truncation ~h^2 |f'''| (~1e-12) plus rounding ~eps/h (~1e-10).
    tol = 1e-8
    for x in random_inputs(rng, 10):
        x[6:] = np.clip(x[6:], 2 * h, 0.05)
        jac = end_jacobian(chain, data, x)
        np.testing.assert_allclose(jac[:3], fd_position(chain, data, x, h), atol=tol)
        # Angular part: rotation vector of R(x + h e_i) R(x - h e_i)^T over 2h.
        from scipy.spatial.transform import Rotation

        for i in range(9):
            e = np.zeros(9)
            e[i] = h
            d = Rotation.from_matrix(
                end_pose(chain, data, x + e)[0] @ end_pose(chain, data, x - e)[0].T
            ).as_rotvec() / (2 * h)
            np.testing.assert_allclose(jac[3:, i], d, atol=tol)


def test_hessian_and_third_derivatives_match_finite_differences() -> None:
    robot = make_robot("ur5e")
    chain = build_chain(robot)
    data = chain.new_data()
    rng = np.random.default_rng(9)
    h = 1e-5
    for x in random_inputs(rng, 5):
        x[6:] = np.clip(x[6:], 2 * h, 0.05)
        hess = position_hessian(chain, data, x)
        np.testing.assert_allclose(hess, np.transpose(hess, (0, 2, 1)), atol=0)
        for j in range(9):
            e = np.zeros(9)
            e[j] = h
            fd = (end_jacobian(chain, data, x + e)[:3] - end_jacobian(chain, data, x - e)[:3]) / (
                2 * h
            )
            np.testing.assert_allclose(hess[:, :, j], fd, atol=1e-8)
        u = np.full(9, 1e-3)
        third = position_third_diagonal(chain, data, x, u)
        for i in range(9):
            for j in range(9):
                ei, ej = np.zeros(9), np.zeros(9)
                ei[i], ej[j] = 1e-3, 1e-3
                # d3p/dxi dxj^2 by second differences of the analytic Jacobian.
                jp = end_jacobian(chain, data, x + ej)[:3, i]
                j0 = end_jacobian(chain, data, x)[:3, i]
                jm = end_jacobian(chain, data, x - ej)[:3, i]
                np.testing.assert_allclose(third[:, i, j], (jp - 2 * j0 + jm) / 1e-6, atol=1e-5)


def test_calibrated_table_shifts_the_chain() -> None:
    nominal = robot_dh("ur5")
    delta = np.zeros(6)
    delta_d = np.array([1e-3, 0, 0, 0, 0, 0])
    cal = calibrated_dh(nominal, delta, delta, delta_d, delta)
    from kinematics.model import AugmentedRobot

    _, p_nom = flange_pose(make_robot("ur5"), np.zeros(6))
    _, p_cal = flange_pose(AugmentedRobot(dh=cal), np.zeros(6))
    np.testing.assert_allclose(p_cal - p_nom, [0, 0, 1e-3], atol=EXACT)


def test_controller_table_with_nominal_values_is_the_nominal_chain() -> None:
    from kinematics.model import AugmentedRobot
    from kinematics.robots import controller_dh

    nominal = robot_dh("ur5")
    same = controller_dh(nominal, np.zeros(6), nominal.a, nominal.d, nominal.alpha)
    # A theta offset on joint 1 is a rotation of the whole arm about the base z axis.
    turned = controller_dh(nominal, [0.1, 0, 0, 0, 0, 0], nominal.a, nominal.d, nominal.alpha)
    q = np.array([0.3, -1.0, 1.2, -0.4, 0.8, 0.1])
    _, p_nom = flange_pose(AugmentedRobot(dh=nominal), q)
    _, p_same = flange_pose(AugmentedRobot(dh=same), q)
    _, p_turned = flange_pose(AugmentedRobot(dh=nominal), q + np.r_[0.1, np.zeros(5)])
    np.testing.assert_allclose(p_same, p_nom, atol=EXACT)
    np.testing.assert_allclose(flange_pose(AugmentedRobot(dh=turned), q)[1], p_turned, atol=EXACT)
    assert "controller calibration" in same.name


def test_quaternion_conversion_is_wxyz() -> None:
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(matrix_to_wxyz(rot), [np.cos(0.15), 0, 0, np.sin(0.15)], atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"squareness_rad": np.array([0.2, 0, 0])}, "squareness"),
        ({"travel_m": np.array([[0, 0.05], [0, 0.05], [0.05, 0.0]])}, "travel_m"),
        ({"flange2stage": np.eye(3)}, "flange2stage"),
        ({"flange2stage": np.diag([1.0, 1.0, -1.0, 1.0])}, "rotation"),
    ],
)
def test_bad_stage_config_is_refused(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        StageConfig(**kwargs)


def test_unknown_robot_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown robot 'ur10'.*ur5, ur5e"):
        make_robot("ur10")


def test_batch_refuses_bad_shapes_and_nan() -> None:
    robot = make_robot("ur5")
    with pytest.raises(ValueError, match=r"\(N, 9\)"):
        batch_positions(robot, np.zeros((4, 8)))
    x = np.zeros((2, 9))
    x[1, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        batch_positions(robot, x)
