"""The data layouts the compiled Monte Carlo kernels share with their callers, without numba.

The packed chain constants, the layout of a chunk's power sums and the power sums
themselves: what ``kinematics.montecarlo`` needs besides the kernels, so that it imports
no JIT compiler where the kernels come compiled ahead of time (``kinematics.aot``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.model import AugmentedRobot

# Layout of the sums one chunk of Monte Carlo trials leaves (``chunk_with_sums``).
SUM_P1, SUM_P2, SUM_P3, SUM_P4 = 0, 3, 12, 15
SUM_LOW, SUM_HIGH, SUM_R1, SUM_R2 = 18, 21, 24, 27
N_SUMS = 30


def chain_constants(robot: AugmentedRobot) -> NDArray[np.float64]:
    """Return the packed constants of the chain, shape (51,).

    Layout: theta offsets (6), d (6), a (6), cos alpha (6), sin alpha (6), the
    flange2stage rotation row-major (9), its translation (3), and the stage axes in the
    stage frame (columns of ``StageConfig.axes_stage``) row-major (9).
    """
    dh, stage = robot.dh, robot.stage
    return np.concatenate(
        [
            dh.theta,
            dh.d,
            dh.a,
            np.cos(dh.alpha),
            np.sin(dh.alpha),
            stage.flange2stage[:3, :3].ravel(),
            stage.flange2stage[:3, 3],
            stage.axes_stage().ravel(),
        ]
    )


@dataclass(frozen=True)
class PowerSums:
    """Power sums of a sample of N points in 3-D about a shifted origin, and its range.

    What one pass over the sample leaves (``kinematics.batch.chunk_with_sums``); sums of
    parts about the same origin add. With d = p - origin: ``s1 = sum d`` (3,),
    ``s2 = sum d d^T`` (3, 3), ``s3 = sum d^3``, ``s4 = sum d^4`` (3,), elementwise.

    Attributes:
        count: N.
        origin: Shape (3,), near the mean (the nominal end point) so the sums keep digits.
        s1, s2, s3, s4: The sums.
        low, high: Shape (3,), per-axis minimum and maximum.
    """

    count: int
    origin: NDArray[np.float64]
    s1: NDArray[np.float64]
    s2: NDArray[np.float64]
    s3: NDArray[np.float64]
    s4: NDArray[np.float64]
    low: NDArray[np.float64]
    high: NDArray[np.float64]

    def central(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Return what ``mean_and_central_moments`` returns, from the sums.

        With mu = s1 / N the mean's offset from the origin: co-moment sums
        ``s2 - N mu mu^T``, third ``s3 - 3 mu diag(s2) + 2 N mu^3``, fourth
        ``s4 - 4 mu s3 + 6 mu^2 diag(s2) - 3 N mu^4`` (binomial expansion about the mean).
        The origin is within a small part of a standard deviation of the mean, so the
        subtractions lose no significant digits.
        """
        n = self.count
        mu = self.s1 / n
        sq = np.diag(self.s2)
        co = self.s2 - n * np.outer(mu, mu)
        c3 = self.s3 - 3.0 * mu * sq + 2.0 * n * mu**3
        c4 = self.s4 - 4.0 * mu * self.s3 + 6.0 * mu**2 * sq - 3.0 * n * mu**4
        return self.origin + mu, co, c3, c4


def needs_full_model(robot: AugmentedRobot, extended: bool) -> bool:
    """Return whether the nine-input kernel cannot represent the model.

    It can't for inputs beyond the pose that matter (``InputModel.extended``) or a robot
    with Hayati beta or a stage scale error of its own.
    """
    return extended or bool(np.any(robot.dh.beta != 0.0) or np.any(robot.stage.scale != 0.0))


def full_constants(robot: AugmentedRobot, cte_per_k: float) -> NDArray[np.float64]:
    """Return the packed nominal model, shape (49,).

    Layout: DH theta (6), d (6), a (6), alpha (6), beta (6), the flange2stage rotation
    row-major (9) and translation (3), squareness (3), scale (3), the expansion
    coefficient (1).
    """
    dh, stage = robot.dh, robot.stage
    return np.concatenate(
        [
            dh.theta,
            dh.d,
            dh.a,
            dh.alpha,
            dh.beta,
            stage.flange2stage[:3, :3].ravel(),
            stage.flange2stage[:3, 3],
            stage.squareness_rad,
            stage.scale,
            [cte_per_k],
        ]
    )
