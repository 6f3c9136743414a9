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
from kinematics.derivatives import (
    position_hessian,
    position_jacobian_at,
    position_third_diagonal,
)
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

    Correlated inputs are first whitened, ``x = x0 + F z`` with ``F F^T`` their
    covariance and z independent standard normals, where the JCGM 100 note applies as
    stated (its third derivatives then lie along the columns of F).

    Args:
        chain, data: The pinocchio chain and a data for it.
        inputs: The inputs (Gaussian for the note to hold).
        jac_p: Shape (3, n), the position Jacobian at the nominal inputs.
    """
    if inputs.correlated().size:
        jac_z, hess_z, third_z = _whitened(chain, data, inputs, jac_p)
        return _moments(jac_z, hess_z, third_z, np.ones(jac_z.shape[1]))
    hess = position_hessian(chain, data, inputs)
    third = position_third_diagonal(chain, data, inputs)
    return _moments(jac_p, hess, third, inputs.std**2)


# A whitened step moves the inputs by this much (SI) along F_j: far below the 1 rad / 1 m
# on which the model bends (truncation ~1e-7) and above rounding (eps / h^2 ~ 2e-10).
_WHITE_STEP = 1e-3


def _whitened(
    chain: Chain, data: object, inputs: InputModel, jac_p: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return the Jacobian (3, r), Hessian (3, r, r) and third diagonal in whitened inputs."""
    idx = inputs.uncertain
    vals, vecs = np.linalg.eigh(inputs.cov()[np.ix_(idx, idx)])
    keep = vals > 1e-12 * max(float(vals.max()), 0.0)  # drop directions with no variance
    factor = np.zeros((inputs.size, int(keep.sum())))
    factor[idx] = vecs[:, keep] * np.sqrt(vals[keep])
    hess = position_hessian(chain, data, inputs)
    jac_z = jac_p @ factor
    hess_z = np.einsum("ki,akl,lj->aij", factor, hess, factor)
    steps = _WHITE_STEP / np.abs(factor).max(axis=0)
    shifts = factor * steps[None, :]  # (n, r): column j moves along F_j
    plus = position_jacobian_at(chain, data, inputs, shifts.T)
    minus = position_jacobian_at(chain, data, inputs, -shifts.T)
    second = (plus - 2.0 * jac_p[None] + minus) / (steps**2)[:, None, None]  # (j, a, n)
    third_z = np.einsum("jak,ki->aij", second, factor)
    return jac_z, hess_z, third_z


def _moments(
    jac_p: NDArray[np.float64],
    hess: NDArray[np.float64],
    third: NDArray[np.float64],
    u2: NDArray[np.float64],
) -> SecondOrder:
    """Return the JCGM 100 5.1.2 moments of independent Gaussian inputs of variances u2."""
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
