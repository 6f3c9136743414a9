"""First-order propagation (JCGM 100 5.1-5.2; the paper's eq. 6 generalised to J Sigma J^T).

``cov_p = J cov_x J^T`` with J the (3, n) position Jacobian of the end point with respect
to every input (analytic: ``kinematics.derivatives``); the orientation uses the (3, n)
angular rows. The uncertainty budget is each input's share ``(J_aj u_j)^2 / u_a(y)^2`` of
each axis' variance, with the correlation terms as one more entry.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from kinematics.chain import Chain
from kinematics.derivatives import pose_jacobian, position_hessian
from kinematics.inputs import InputModel
from kinematics.model import AXIS_NAMES, N_JOINTS
from kinematics.parameters import GROUP_OF
from kinematics.results import Budget, FirstOrder

# A first-order term smaller than this many times the second-order one for the same
# input is not a safe linearisation (the 10 % level at which JCGM 101 section 8 would
# typically reject it).
LINEARITY_MARGIN = 10.0
# Ratio of the arm Jacobian's smallest to largest singular value below which the arm is
# treated as near-singular.
SINGULAR_RATIO = 1e-3


def budget(jac_p: NDArray[np.float64], inputs: InputModel) -> Budget:
    """Return the first-order budget for position Jacobian ``jac_p`` (3, n).

    Contributions are ``(J_aj u_j)^2`` (m^2); the correlation terms are what the full
    ``J cov J^T`` adds to their sum. Shares are zero on an axis whose variance is below
    1e-12 of its gross terms (a cancellation: the shares would be noise over noise).
    """
    contrib = (jac_p * inputs.std[None, :]) ** 2
    alone = contrib.sum(axis=1)
    if inputs.correlated().size:
        variance = np.sum((jac_p @ inputs.cov()) * jac_p, axis=1)
        correlation = variance - alone
    else:  # exact zeros, not the rounding of a difference
        variance = alone
        correlation = np.zeros(3)
    gross = alone + np.abs(correlation)
    ok = ((variance > 1e-12 * gross) & (gross > 0.0))[:, None]
    shares = np.divide(contrib, variance[:, None], out=np.zeros_like(contrib), where=ok)
    return Budget(
        input_names=inputs.names,
        contributions_m2=contrib,
        shares=shares,
        groups=tuple(GROUP_OF[n] for n in inputs.names),
        correlation_m2=correlation,
        variance_m2=variance,
    )


def first_order_warnings(
    chain: Chain,
    data: object,
    inputs: InputModel,
    first: FirstOrder,
    floor_m: float,
) -> list[str]:
    """Return warnings where first order (``first``, of ``inputs``) collapses at this
    configuration.

    Two cases: an uncertain input whose Jacobian column (nearly) vanishes while its
    second derivative does not (first order then reports too little spread; the true
    distribution is closer to a scaled chi-square), and a near-singular arm.
    """
    warnings: list[str] = []
    jac = first.jacobian
    hess = position_hessian(chain, data, inputs, jac)
    u = inputs.std  # an exact input (u = 0) has no effect of either order
    first_effect = np.sqrt(np.sum(jac[:3] ** 2, axis=0)) * u
    diagonal = np.diagonal(hess, axis1=1, axis2=2)  # d2 p / dx_j^2, (3, n)
    second_effect = 0.5 * np.sqrt(np.sum(diagonal**2, axis=0)) * u * u
    collapsed = (second_effect > floor_m) & (first_effect < LINEARITY_MARGIN * second_effect)
    for j in np.flatnonzero(collapsed).tolist():
        f, s = first_effect[j], second_effect[j]
        warnings.append(
            f"first order is invalid for {inputs.names[j]}: its first-order effect "
            f"({f:.3g} m) is not large against its second-order effect "
            f"({s:.3g} m) at this pose; use mc or second-order"
        )
    first_var = np.diagonal(first.covariance_m2)
    u2 = inputs.std**2
    second_var = 0.5 * ((hess**2) @ u2) @ u2
    for axis, one, two in zip(AXIS_NAMES, first_var.tolist(), second_var.tolist(), strict=True):
        if math.sqrt(two) > floor_m and one < LINEARITY_MARGIN**2 * two:
            warnings.append(
                f"first order underestimates the spread along {axis}: second-order "
                f"variance {two:.3g} m^2 against first-order {one:.3g} m^2"
            )
    sv = np.linalg.svd(jac[:, :N_JOINTS], compute_uv=False)
    if sv[-1] < SINGULAR_RATIO * sv[0]:
        warnings.append(
            f"the arm is near a singularity (smallest/largest singular value of its "
            f"Jacobian {sv[-1] / sv[0]:.2g}); first-order sensitivities may not hold "
            "away from this exact pose"
        )
    return warnings


def first_order(chain: Chain, data: object, inputs: InputModel) -> FirstOrder:
    """Return the first-order propagation of ``inputs`` through ``chain`` (JCGM 100 5.1.2).

    The Jacobian (6, n) at the nominal inputs maps the input covariance to the position
    (m^2) and orientation (rad^2) covariances, ``J cov_x J^T``.
    """
    jac = pose_jacobian(chain, data, inputs)
    cov_x = inputs.cov()
    return FirstOrder(
        jacobian=jac,
        covariance_m2=jac[:3] @ cov_x @ jac[:3].T,
        orientation_covariance_rad2=jac[3:] @ cov_x @ jac[3:].T,
    )
