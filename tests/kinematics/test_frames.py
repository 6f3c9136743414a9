"""The frame helpers written in numpy against scipy.spatial.transform, their reference.

``matrix_to_wxyz`` and ``zyx_euler_matrix`` replace scipy's ``Rotation`` so that the
dashboard's import does not load scipy.spatial; scipy is the independent reference here.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hardware.tracker import DEFAULT_TRACKER2BASE
from kinematics.frames import matrix_to_wxyz, zyx_euler_matrix

# Components are at most 1, whose ulp is 2.2e-16: 1e-15 is a few ulp, room for a different
# order of the same roundings, and 1e3 times smaller than any sign flip or wrong branch
# (the largest component of a unit quaternion is at least 0.5).
ULPS = 1e-15


def _scipy_wxyz(rot: np.ndarray) -> np.ndarray:
    return np.roll(Rotation.from_matrix(rot).as_quat(), 1, axis=-1)


def _hard_rotations() -> np.ndarray:
    """Identity, half turns about x, y, z and skew axes, and rotations just short of them."""
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [1, -2, 0.5], [-1, -1, 0]])
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    angles = [np.pi, np.pi - 1e-6, np.pi - 1e-9, np.pi - 1e-12, -np.pi + 1e-10, np.pi / 2, 1e-10]
    rotvecs = np.array([axis * angle for axis in axes for angle in angles])
    return np.concatenate([np.eye(3)[None], Rotation.from_rotvec(rotvecs).as_matrix()])


def _wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """The rotation of unit quaternions (..., 4) in (w, x, y, z) order (textbook formula)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def test_random_rotations_give_scipys_quaternion_sign_included() -> None:
    rot = Rotation.random(5000, rng=np.random.default_rng(7)).as_matrix()
    got = matrix_to_wxyz(rot)
    np.testing.assert_allclose(got, _scipy_wxyz(rot), rtol=0, atol=ULPS)
    # Not made canonical, as scipy's is not: some have w < 0.
    assert np.any(got[:, 0] < 0)
    for one in rot[:50]:  # one matrix at a time, as the dashboard calls it
        np.testing.assert_allclose(matrix_to_wxyz(one), _scipy_wxyz(one), rtol=0, atol=ULPS)


def test_hard_cases_match_scipy_and_round_trip() -> None:
    rot = _hard_rotations()
    got = matrix_to_wxyz(rot)
    np.testing.assert_allclose(got, _scipy_wxyz(rot), rtol=0, atol=ULPS)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=0, atol=ULPS)
    # Back to the matrix: a few roundings of products of unit-sized numbers.
    np.testing.assert_allclose(_wxyz_to_matrix(got), rot, rtol=0, atol=4 * ULPS)
    np.testing.assert_array_equal(matrix_to_wxyz(np.eye(3)), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(
        matrix_to_wxyz(np.diag([-1.0, -1.0, 1.0])), [0.0, 0.0, 0.0, 1.0], atol=ULPS
    )


def test_stacks_keep_their_shape() -> None:
    rot = Rotation.random(10, rng=np.random.default_rng(3)).as_matrix().reshape(2, 5, 3, 3)
    got = matrix_to_wxyz(rot)
    assert got.shape == (2, 5, 4)
    np.testing.assert_allclose(got, _scipy_wxyz(rot), rtol=0, atol=ULPS)


def test_not_quite_orthogonal_matrices_are_projected_as_scipy_does() -> None:
    rng = np.random.default_rng(5)
    rot = Rotation.random(200, rng=rng).as_matrix()
    for scale in (1e-13, 1e-6, 1e-3):  # inside, and outside, scipy's 1e-12 test
        bent = rot + scale * rng.standard_normal(rot.shape)
        np.testing.assert_allclose(matrix_to_wxyz(bent), _scipy_wxyz(bent), rtol=0, atol=ULPS)
    np.testing.assert_allclose(matrix_to_wxyz(0.5 * rot), _scipy_wxyz(rot), rtol=0, atol=ULPS)
    with pytest.raises(ValueError, match="determinant"):
        matrix_to_wxyz(np.diag([1.0, 1.0, -1.0]))


def test_zyx_euler_matrix_is_scipys() -> None:
    angles = np.random.default_rng(11).uniform(-360.0, 360.0, (500, 3))
    for z, y, x in angles:
        want = Rotation.from_euler("ZYX", [z, y, x], degrees=True).as_matrix()
        # scipy composes quaternions, then makes the matrix: other roundings, a few ulp.
        np.testing.assert_allclose(zyx_euler_matrix(z, y, x), want, rtol=0, atol=2 * ULPS)


def test_default_tracker_pose_is_the_scipy_one() -> None:
    want = Rotation.from_euler("ZYX", [200.0, 0.8, -0.5], degrees=True).as_matrix()
    np.testing.assert_allclose(DEFAULT_TRACKER2BASE.rotation, want, rtol=0, atol=ULPS)
