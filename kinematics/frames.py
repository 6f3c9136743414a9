"""Frame conventions in one place: DH base vs URDF base_link, and quaternion order.

The DH base frame of the paper's Table 1 and the ``base_link`` frame of the ROS
``ur_description`` URDF differ by a rotation of pi about z (``docs/model.md``):
``Rz(pi) @ base_link2tool0 == dh_base2flange``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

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

    This is the only place where scipy's (x, y, z, w) order is converted.
    """
    xyzw = Rotation.from_matrix(np.asarray(rot, dtype=np.float64)).as_quat()
    return np.roll(xyzw, 1, axis=-1)
