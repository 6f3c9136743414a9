"""Frame conventions in one place: DH base vs URDF base_link, and quaternion order.

The DH base frame of the paper's Table 1 and the ``base_link`` frame of the ROS
``ur_description`` URDF differ by a rotation of pi about z (``docs/model.md``):
``Rz(pi) @ base_link2tool0 == dh_base2flange``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

URDF_BASE2DH_BASE: NDArray[np.float64] = np.array(
    [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""Shape (4, 4): maps coordinates in the URDF base_link frame to the DH base frame."""


def dh_base_to_urdf_base(p_dh: ArrayLike) -> NDArray[np.float64]:
    """Return points given in the DH base frame in URDF base_link coordinates.

    Args:
        p_dh: Shape (..., 3), positions in m.
    """
    p = np.asarray(p_dh, dtype=np.float64)
    # Rz(pi) is its own inverse.
    return p @ URDF_BASE2DH_BASE[:3, :3].T


def rotation_dh_to_urdf(rot_dh: ArrayLike) -> NDArray[np.float64]:
    """Return orientations (..., 3, 3) given in the DH base frame expressed in base_link."""
    return URDF_BASE2DH_BASE[:3, :3].T @ np.asarray(rot_dh, dtype=np.float64)


def matrix_to_wxyz(rot: ArrayLike) -> NDArray[np.float64]:
    """Return the unit quaternion (..., 4) in viser's (w, x, y, z) order of rotations (..., 3, 3).

    The same quaternion, sign included, as scipy's ``Rotation.from_matrix(rot).as_quat()``
    (x, y, z, w) rolled to (w, x, y, z), to a few ulp: scipy.spatial costs about 0.5 s of
    the import of every process that loads it (the dashboard's, for this one function).
    Shepperd's method as scipy does it (Markley 2008): of the four squared components,
    ``4 w^2 = 1 + trace`` and ``4 x^2 = 1 - trace + 2 R_00`` etc., the largest (first on a
    tie, in scipy's order x, y, z, w) is computed from the diagonal and the others from the
    off-diagonal sums and differences divided by it, so no component is the square root
    of a difference of nearly equal numbers, near 180 degrees included. That component
    comes out positive; the quaternion is not made canonical (w < 0 happens, as in scipy).
    Like scipy, a matrix that is not orthogonal within 1e-12 is first replaced by the
    nearest orthogonal one (U V^T of its SVD), and one whose determinant is not positive
    raises ``ValueError``.
    """
    m = np.array(rot, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"Expected rotation matrices of shape (..., 3, 3), got {m.shape}")
    if np.any(np.linalg.det(m) <= 0.0):
        raise ValueError("Non-positive determinant (left-handed or null frame) in a rotation")
    # scipy's test, tolerances included (np.isclose: atol 1e-12 and the default rtol 1e-5).
    orthogonal = np.all(np.isclose(m @ np.swapaxes(m, -1, -2), np.eye(3), atol=1e-12), (-2, -1))
    if not np.all(orthogonal):
        u, _, vt = np.linalg.svd(m[~orthogonal])
        m[~orthogonal] = u @ vt
    return _orthogonal_to_wxyz(m)


def _orthogonal_to_wxyz(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the (w, x, y, z) quaternions of orthogonal matrices ``m`` (..., 3, 3)."""
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # Unnormalised (x, y, z, w) for each of the four choices, each 4 q_k times (x, y, z, w).
    cases = np.stack(
        [
            [
                1 - trace + 2 * m[..., 0, 0],
                m[..., 1, 0] + m[..., 0, 1],
                m[..., 2, 0] + m[..., 0, 2],
                m[..., 2, 1] - m[..., 1, 2],
            ],
            [
                m[..., 1, 0] + m[..., 0, 1],
                1 - trace + 2 * m[..., 1, 1],
                m[..., 2, 1] + m[..., 1, 2],
                m[..., 0, 2] - m[..., 2, 0],
            ],
            [
                m[..., 2, 0] + m[..., 0, 2],
                m[..., 2, 1] + m[..., 1, 2],
                1 - trace + 2 * m[..., 2, 2],
                m[..., 1, 0] - m[..., 0, 1],
            ],
            [
                m[..., 2, 1] - m[..., 1, 2],
                m[..., 0, 2] - m[..., 2, 0],
                m[..., 1, 0] - m[..., 0, 1],
                1 + trace,
            ],
        ]
    )  # (4 cases, 4 components, ...)
    choice = np.argmax(np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], trace]), axis=0)
    xyzw = np.moveaxis(np.take_along_axis(cases, choice[None, None], axis=0)[0], 0, -1)
    xyzw /= np.linalg.norm(xyzw, axis=-1, keepdims=True)
    return np.roll(xyzw, 1, axis=-1)


def zyx_euler_matrix(z_deg: float, y_deg: float, x_deg: float) -> NDArray[np.float64]:
    """Return the rotation (3, 3) by intrinsic Z-Y-X Euler angles in degrees: Rz Ry Rx.

    scipy's ``Rotation.from_euler("ZYX", [z, y, x], degrees=True).as_matrix()`` to a few
    ulp, without importing scipy.spatial (see ``matrix_to_wxyz``).
    """
    (cz, cy, cx), (sz, sy, sx) = (
        np.cos(np.radians([z_deg, y_deg, x_deg])),
        np.sin(np.radians([z_deg, y_deg, x_deg])),
    )
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return rz @ ry @ rx
