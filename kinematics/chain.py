"""The augmented chain as a pinocchio model: pose, Jacobians and second derivatives.

Nine joints: six revolute ones placed by the standard DH table (the paper's eq. 1 and
Table 1), then three prismatic ones along the stage axes (the paper's eq. 2-4 read as
pure translations), behind the flange-to-stage mounting transform. The end-point frame
is the origin of the last stage axis; its orientation is that of the stage frame.

Everything is expressed in the DH base frame; Jacobians use pinocchio's
LOCAL_WORLD_ALIGNED convention (linear part = d p / d x, angular part in base axes).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from kinematics.model import N_INPUTS, N_JOINTS, AugmentedRobot


@dataclass(frozen=True)
class Chain:
    """A pinocchio model of the augmented robot (pinocchio's model/data split).

    Attributes:
        robot: The robot it was built from.
        model: The pinocchio model (nq = nv = 9).
        flange_frame: Frame id of the arm's flange (DH frame 6).
        end_frame: Frame id of the stage end point.
    """

    robot: AugmentedRobot
    model: pin.Model
    flange_frame: int
    end_frame: int
    _local: threading.local = field(default_factory=threading.local, repr=False, compare=False)

    def new_data(self) -> pin.Data:
        """Return a fresh pinocchio data for this model (not thread-safe to share)."""
        return self.model.createData()

    def data(self) -> pin.Data:
        """Return this thread's pinocchio data, created once per thread (about 70 us)."""
        data = getattr(self._local, "data", None)
        if data is None:
            data = self._local.data = self.new_data()
        return data


def _dh_link(d: float, a: float, alpha: float, beta: float = 0.0) -> pin.SE3:
    """Return ``Tz(d) Tx(a) Rx(alpha) Ry(beta)``, the fixed part of a DH link (Hayati's beta)."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    cb, sb = np.cos(beta), np.sin(beta)
    rot_y = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    return pin.SE3(rot_x @ rot_y, np.array([a, 0.0, d]))


def _rz(theta: float) -> pin.SE3:
    c, s = np.cos(theta), np.sin(theta)
    return pin.SE3(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))


def build_chain(robot: AugmentedRobot) -> Chain:
    """Build the pinocchio model of ``robot`` with nine joints (6 revolute, 3 prismatic)."""
    dh, stage = robot.dh, robot.stage
    model = pin.Model()
    model.name = f"{dh.name}+stage"
    parent = 0
    placement = pin.SE3.Identity()
    for i in range(N_JOINTS):
        lower, upper = dh.joint_limits_rad[i]
        parent = model.addJoint(
            parent,
            pin.JointModelRZ(),
            placement * _rz(float(dh.theta[i])),
            f"q{i + 1}",
            np.array([1e3]),
            np.array([1e3]),
            np.array([lower]),
            np.array([upper]),
        )
        placement = _dh_link(float(dh.d[i]), float(dh.a[i]), float(dh.alpha[i]), float(dh.beta[i]))
    flange = model.addFrame(pin.Frame("flange", parent, 0, placement, pin.FrameType.OP_FRAME))
    mount = pin.SE3(stage.flange2stage[:3, :3], stage.flange2stage[:3, 3])
    # Unnormalised axes: pinocchio moves a prismatic joint by q times its axis, so the
    # scale error of each stage axis is its axis' length minus one.
    axes = stage.displacement_axes()
    joint_placement = placement * mount
    for k, name in enumerate(("sx", "sy", "sz")):
        lower, upper = stage.travel_m[k]
        parent = model.addJoint(
            parent,
            pin.JointModelPrismaticUnaligned(axes[:, k]),
            joint_placement,
            name,
            np.array([1e3]),
            np.array([1.0]),
            np.array([lower]),
            np.array([upper]),
        )
        joint_placement = pin.SE3.Identity()
    end = model.addFrame(pin.Frame("end", parent, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    return Chain(robot=robot, model=model, flange_frame=flange, end_frame=end)


def _as_x(x: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (N_INPUTS,):
        raise ValueError(f"expected 9 inputs, got shape {arr.shape}")
    return arr


def end_pose(
    chain: Chain, data: pin.Data, x: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (rotation (3, 3), position (3,) m) of the stage end point in the DH base frame."""
    pin.framesForwardKinematics(chain.model, data, _as_x(x))
    placement = data.oMf[chain.end_frame]
    return placement.rotation.copy(), placement.translation.copy()


def end_jacobian(chain: Chain, data: pin.Data, x: ArrayLike) -> NDArray[np.float64]:
    """Return shape (6, 9): d(position, orientation)/dx, LOCAL_WORLD_ALIGNED.

    Rows 0-2 are d p / d x in m/rad and m/m; rows 3-5 the angular part in rad/rad and
    rad/m (zero for the stage axes). This is the paper's sensitivity analysis.
    """
    xv = _as_x(x)
    pin.computeJointJacobians(chain.model, data, xv)
    pin.updateFramePlacements(chain.model, data)
    return pin.getFrameJacobian(
        chain.model, data, chain.end_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    ).copy()


def position_hessian(
    chain: Chain, data: pin.Data, x: ArrayLike, jacobian: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """Return shape (3, 9, 9): second derivatives d2 p / dx_i dx_j (m / unit_i unit_j).

    Built from the Jacobian columns by the chain rule of rigid motions: a revolute input
    j turns every vector beyond it about its axis ``w_j`` (base frame), a prismatic one
    moves points only. For i <= j (i nearer the base), d J_j / d x_i = w_i x J_j, and the
    matrix is symmetric. Tested against finite differences of ``end_jacobian``.
    ``jacobian`` is ``end_jacobian(chain, data, x)`` where the caller has it already.
    """
    jac = end_jacobian(chain, data, x) if jacobian is None else jacobian
    lin, ang = jac[:3], jac[3:]
    # cross[:, i, j] = w_i x J_j for every pair, written out (np.cross costs more than
    # the arithmetic here); keep i <= j and mirror.
    (wx, wy, wz), (jx, jy, jz) = ang[:, :, None], lin[:, None, :]
    cross = np.stack([wy * jz - wz * jy, wz * jx - wx * jz, wx * jy - wy * jx])
    return np.where(_UPPER, cross, np.swapaxes(cross, 1, 2))


_UPPER = np.triu(np.ones((N_INPUTS, N_INPUTS), dtype=bool))
"""Where i <= j in a (9, 9) matrix: the half of the Hessian built from the cross products."""


def position_third_diagonal(
    chain: Chain, data: pin.Data, x: ArrayLike, u: ArrayLike
) -> NDArray[np.float64]:
    """Return shape (3, 9, 9): ``T[:, i, j] = d3 p / dx_i dx_j^2`` for the second-order method.

    Central differences of the analytic Hessian along each input j, with step
    ``h_j = 1e-3 u_j`` (1e-4 rad or m where u_j is zero): the truncation error is
    O(h^2) relative, far below what these terms contribute (they enter multiplied by
    u_i^2 u_j^2).
    """
    xv = _as_x(x)
    uv = np.asarray(u, dtype=np.float64)
    third = np.zeros((3, N_INPUTS, N_INPUTS))
    for j in range(N_INPUTS):
        h = 1e-3 * uv[j] if uv[j] > 0 else 1e-4
        step = np.zeros(N_INPUTS)
        step[j] = h
        plus = position_hessian(chain, data, xv + step)
        minus = position_hessian(chain, data, xv - step)
        # d/dx_j of H[:, i, j] = d3 p / dx_i dx_j dx_j
        third[:, :, j] = (plus[:, :, j] - minus[:, :, j]) / (2.0 * h)
    return third


def forward_pose(
    robot: AugmentedRobot, x: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (rotation (3, 3), position (3,) m) of the stage end point for inputs ``x`` (9,).

    A convenience for one-off calls; loops should keep one ``Chain`` and its data.
    """
    chain = build_chain(robot)
    return end_pose(chain, chain.new_data(), x)


def flange_pose(
    robot: AugmentedRobot, q: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (rotation (3, 3), position (3,) m) of the flange (DH frame 6) for joints q (6,)."""
    qv = np.asarray(q, dtype=np.float64)
    if qv.shape != (N_JOINTS,):
        raise ValueError(f"expected 6 joint angles, got shape {qv.shape}")
    chain = build_chain(robot)
    data = chain.new_data()
    pin.framesForwardKinematics(chain.model, data, np.concatenate([qv, np.zeros(3)]))
    placement = data.oMf[chain.flange_frame]
    return placement.rotation.copy(), placement.translation.copy()
