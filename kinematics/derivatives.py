"""Pose and derivatives of the end point with respect to the inputs of an ``InputModel``.

For the nine pose inputs alone this is the pinocchio chain (``kinematics.chain``: exact
Jacobian, Hessian and third derivatives as before). With further parameters it is
``kinematics.parameters``: its analytic Jacobian, and second and third derivatives by
central differences of that Jacobian along the uncertain inputs only (the terms of the
second-order method are weighted by their variances, so the others never enter).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics import chain as pin_chain
from kinematics import parameters as P
from kinematics.chain import Chain
from kinematics.inputs import InputModel
from kinematics.model import N_INPUTS

# Central-difference steps per SI unit. The model bends on the scale of 1 rad, 1 m and
# (for the scale errors, on which it is linear) 1; it is affine in dT. The Hessian step
# 1e-4 keeps truncation (h^2 / 6 ~ 2e-9) and rounding (eps / h ~ 2e-12) far below the
# second-order terms' own size; the third derivatives are second differences, where
# rounding grows as eps / h^2, hence 1e-3 (truncation ~1e-7, rounding ~2e-10).
_HESSIAN_STEP = {"rad": 1e-4, "m": 1e-4, "1": 1e-4, "K": 1.0}
_THIRD_STEP = {"rad": 1e-3, "m": 1e-3, "1": 1e-3, "K": 1.0}


def uses_parameters(inputs: InputModel) -> bool:
    """Return whether ``inputs`` goes beyond the nine pose inputs of the pinocchio chain."""
    return inputs.size > N_INPUTS


def nominal_pose(
    chain: Chain, data: object, inputs: InputModel
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (rotation (3, 3), position (3,) m) of the end point at the nominal inputs."""
    if not uses_parameters(inputs):
        return pin_chain.end_pose(chain, data, inputs.nominal)  # type: ignore[arg-type]
    return P.end_pose(chain.robot, inputs.parameter_vector(), inputs.cte_per_k)


def pose_jacobian(chain: Chain, data: object, inputs: InputModel) -> NDArray[np.float64]:
    """Return shape (6, n): d(position, orientation)/d(inputs) at the nominal inputs (analytic)."""
    if not uses_parameters(inputs):
        return pin_chain.end_jacobian(chain, data, inputs.nominal)  # type: ignore[arg-type]
    x = inputs.parameter_vector()
    return P.pose_jacobian(chain.robot, x, inputs.names, inputs.cte_per_k)


def _steps(inputs: InputModel, table: dict[str, float]) -> NDArray[np.float64]:
    return np.array([table[P.SI_UNITS[n]] for n in inputs.names])


def _shifted_jacobians(
    inputs: InputModel, robot: object, steps: NDArray[np.float64], idx: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the position Jacobians (k, 3, n) at x + h_j e_j and at x - h_j e_j, j in idx."""
    x = inputs.parameter_vector()
    cols = P.indices(inputs.names)[idx]
    shift = np.zeros((idx.size, P.N_PARAMETERS))
    shift[np.arange(idx.size), cols] = steps[idx]
    both = np.concatenate([x + shift, x - shift])
    jac = P.position_jacobian(robot, both, inputs.names, inputs.cte_per_k)  # type: ignore[arg-type]
    return jac[: idx.size], jac[idx.size :]


def position_hessian(
    chain: Chain,
    data: object,
    inputs: InputModel,
    jacobian: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Return shape (3, n, n): ``d2 p / dx_i dx_j`` (zero where x_i or x_j is exact).

    Nine inputs: pinocchio's chain, exact, from ``jacobian`` (``pose_jacobian`` at the
    nominal inputs) where the caller has it. More: central differences of the analytic
    Jacobian, symmetrised (``jacobian`` is not used).
    """
    if not uses_parameters(inputs):
        return pin_chain.position_hessian(chain, data, inputs.nominal, jacobian)  # type: ignore[arg-type]
    n, idx = inputs.size, inputs.uncertain
    hess = np.zeros((3, n, n))
    if idx.size == 0:
        return hess
    h = _steps(inputs, _HESSIAN_STEP)
    plus, minus = _shifted_jacobians(inputs, chain.robot, h, idx)
    # column j of the Hessian: d J / d x_j, shape (3, n) for each uncertain j.
    dj = (plus - minus) / (2.0 * h[idx])[:, None, None]
    block = dj[:, :, idx]  # (j, a, i)
    sym = 0.5 * (block + np.swapaxes(block, 0, 2))
    hess[:, idx[:, None], idx[None, :]] = np.transpose(sym, (1, 2, 0))
    return hess


def position_third_diagonal(chain: Chain, data: object, inputs: InputModel) -> NDArray[np.float64]:
    """Return shape (3, n, n): ``T[:, i, j] = d3 p / dx_i dx_j^2`` for the second-order method.

    Nine inputs: ``kinematics.chain.position_third_diagonal``. More: second differences of
    the analytic Jacobian along each uncertain x_j.
    """
    if not uses_parameters(inputs):
        return pin_chain.position_third_diagonal(chain, data, inputs.nominal, inputs.std)  # type: ignore[arg-type]
    n, idx = inputs.size, inputs.uncertain
    third = np.zeros((3, n, n))
    if idx.size == 0:
        return third
    h = _steps(inputs, _THIRD_STEP)
    plus, minus = _shifted_jacobians(inputs, chain.robot, h, idx)
    x = inputs.parameter_vector()
    centre = P.position_jacobian(chain.robot, x, inputs.names, inputs.cte_per_k)
    second = (plus - 2.0 * centre[None] + minus) / (h[idx] ** 2)[:, None, None]  # (j, a, i)
    third[:, :, idx] = np.transpose(second, (1, 2, 0))
    return third


def position_jacobian_at(
    chain: Chain, data: object, inputs: InputModel, shifts: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Return shape (m, 3, n): the position Jacobian at the nominal inputs plus shifts (m, n)."""
    if not uses_parameters(inputs):
        return np.stack(
            [pin_chain.end_jacobian(chain, data, inputs.nominal + s)[:3] for s in shifts]  # type: ignore[arg-type]
        )
    x = inputs.parameter_vector() + np.zeros((shifts.shape[0], 1))
    x[:, P.indices(inputs.names)] += shifts
    return P.position_jacobian(chain.robot, x, inputs.names, inputs.cte_per_k)
