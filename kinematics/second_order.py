"""Second-order propagation (JCGM 100 5.1.2, note), for Gaussian inputs.

Mean shift ``1/2 sum_i d2f/dxi2 u_i^2``. Variance gains
``sum_i sum_j [1/2 (d2f/dxi dxj)^2 + (df/dxi)(d3f/dxi dxj2)] u_i^2 u_j^2``, extended to
the covariance of two axes a, b by symmetrising the products. Skewness and excess
kurtosis are the exact cumulant ratios of the quadratic Taylor model
``y = c^T e + 1/2 e^T H e`` with ``e ~ N(0, Sigma)``:
``k2 = c^T S c + 1/2 tr((H S)^2)``, ``k3 = 3 c^T S H S c + tr((H S)^3)``,
``k4 = 12 c^T S H S H S c + 3 tr((H S)^4)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.chain import Chain
from kinematics.derivatives import position_hessian, position_third_diagonal
from kinematics.inputs import InputModel


@dataclass(frozen=True)
class SecondOrder:
    """Second-order moments of the position.

    Attributes:
        mean_shift_m: Shape (3,), expectation minus the nominal position.
        covariance_m2: Shape (3, 3).
        skewness: Shape (3,), from the quadratic model (nan where its variance is zero).
        excess_kurtosis: Shape (3,), likewise.
    """

    mean_shift_m: NDArray[np.float64]
    covariance_m2: NDArray[np.float64]
    skewness: NDArray[np.float64]
    excess_kurtosis: NDArray[np.float64]


def second_order(
    chain: Chain, data: object, inputs: InputModel, jac_p: NDArray[np.float64]
) -> SecondOrder:
    """Return the second-order mean shift, covariance and shape of the position.

    Args:
        chain, data: The pinocchio chain and a data for it.
        inputs: Uncorrelated inputs (the JCGM 100 note is stated for them).
        jac_p: Shape (3, n), the position Jacobian at the nominal inputs.
    """
    if inputs.covariance is not None:
        raise ValueError(
            "second-order propagation (JCGM 100 5.1.2) is defined here for uncorrelated "
            "inputs only; use linear or mc for a full input covariance"
        )
    u2 = inputs.std**2
    hess = position_hessian(chain, data, inputs)
    third = position_third_diagonal(chain, data, inputs)
    shift = 0.5 * np.einsum("aii,i->a", hess, u2)
    cov = jac_p @ np.diag(u2) @ jac_p.T
    cov = cov + 0.5 * np.einsum("aij,bij,i,j->ab", hess, hess, u2, u2)
    cross = np.einsum("ai,bij,i,j->ab", jac_p, third, u2, u2)
    cov = cov + 0.5 * (cross + cross.T)
    sigma = np.diag(u2)
    skew = np.full(3, np.nan)
    kurt = np.full(3, np.nan)
    for a in range(3):
        c = jac_p[a]
        hs = hess[a] @ sigma
        k2 = c @ sigma @ c + 0.5 * np.trace(hs @ hs)
        if k2 <= 0.0:
            continue
        k3 = 3.0 * c @ sigma @ hess[a] @ sigma @ c + np.trace(hs @ hs @ hs)
        k4 = 12.0 * c @ sigma @ hs @ hs @ c + 3.0 * np.trace(hs @ hs @ hs @ hs)
        skew[a] = k3 / k2**1.5
        kurt[a] = k4 / k2**2
    return SecondOrder(mean_shift_m=shift, covariance_m2=cov, skewness=skew, excess_kurtosis=kurt)
