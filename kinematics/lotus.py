"""The paper's discrete law of the unconscious statistician (eq. 7-9) for one or two inputs.

Each uncertain input's PDF is discretised on a grid of cells (weights = probability of
each cell); every grid point (the tensor grid for two inputs) is pushed through the exact
model; moments are the weighted sums of eq. 7-8, and the output PDF is eq. 9 read as
intended: the weight summed over each output bin's preimage. Exact for the discretised
input; the cost grows as n^inputs, hence at most two inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.inputs import HALF_WIDTH, InputModel
from kinematics.kernel_layout import chain_constants
from kinematics.model import N_INPUTS, AugmentedRobot
from kinematics.parameters import indices

MAX_INPUTS = 2
# Gaussian grids cover +/- 8 sigma: the mass left out (1.2e-15) is below double
# precision of the weights' sum.
GAUSS_SPAN = 8.0
DEFAULT_POINTS = {1: 20001, 2: 801}


@dataclass(frozen=True)
class DiscreteOutput:
    """The pushed-forward discrete distribution.

    Attributes:
        positions_m: Shape (n, 3), position of every grid point.
        rotvec_rad: Shape (n, 3), orientation errors about the nominal orientation.
        weights: Shape (n,), probabilities summing to 1.
        points_per_input: Grid points per uncertain input.
    """

    positions_m: NDArray[np.float64]
    rotvec_rad: NDArray[np.float64]
    weights: NDArray[np.float64]
    points_per_input: int


def normal_cdf(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the standard normal CDF at ``x``, as scipy.stats.norm.cdf computes it.

    scipy.special's ``ndtr``, the function norm.cdf calls (the same values bit for bit),
    without scipy.stats' 0.6 s import; and imported here, not with the module: the
    dashboard imports this module for ``MAX_INPUTS`` at every start, and scipy.special
    alone costs about 0.3 s of CPU to import.
    """
    from scipy.special import ndtr

    return np.asarray(ndtr(x), dtype=np.float64)


def input_grid(
    inputs: InputModel, index: int, n: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (deviations (m,), probabilities (m,)) discretising one input's distribution.

    Normal: n cell centres on +/- 8 sigma, weights the normal probability of each cell
    (differences of the CDF, renormalised). Uniform, triangular, arcsine: n cells on
    their support, weights the exact probability of each cell from the CDF. Empirical:
    the distinct recorded values with their frequencies.
    """

    u = inputs.std[index]
    kind = inputs.kinds[index]
    if kind == "empirical":
        recorded = inputs.empirical[index]
        assert recorded is not None
        values, counts = np.unique(recorded, return_counts=True)
        return values, counts / counts.sum()
    half = GAUSS_SPAN * u if kind == "normal" else HALF_WIDTH[kind] * u
    edges = np.linspace(-half, half, n + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    t = edges / half  # in [-1, 1]
    if kind == "normal":
        cdf = normal_cdf(edges / u)
    elif kind == "uniform":
        cdf = 0.5 * (t + 1.0)
    elif kind == "triangular":
        cdf = np.where(t < 0.0, 0.5 * (1.0 + t) ** 2, 1.0 - 0.5 * (1.0 - t) ** 2)
    else:  # arcsine
        cdf = 0.5 + np.arcsin(np.clip(t, -1.0, 1.0)) / np.pi
    weights = np.diff(cdf)
    return centres, weights / weights.sum()


def push_forward(
    robot: AugmentedRobot,
    inputs: InputModel,
    rot_ref: NDArray[np.float64],
    points: int | None = None,
) -> DiscreteOutput:
    """Discretise the uncertain inputs and push every grid point through the model.

    Raises:
        ValueError: with more than two uncertain inputs, correlated inputs, or fewer
            than 3 points per input.
    """
    idx = inputs.uncertain
    if idx.size == 0:
        raise ValueError("lotus needs at least one uncertain input; every sigma is zero")
    if idx.size > MAX_INPUTS:
        names = ", ".join(inputs.names[i] for i in idx)
        raise ValueError(
            f"lotus handles at most {MAX_INPUTS} uncertain inputs (its cost grows as n^inputs); "
            f"{idx.size} are uncertain ({names}): use mc, or set the other sigmas to zero"
        )
    if inputs.correlated().size:
        raise ValueError("lotus is defined here for independent inputs; use mc for correlated ones")
    n = DEFAULT_POINTS[idx.size] if points is None else points
    if n < 3:
        raise ValueError(f"lotus needs at least 3 grid points per input, got {n}")
    grids = [input_grid(inputs, int(i), n) for i in idx]
    if len(grids) == 1:
        dev_cols = [grids[0][0]]
        weights = grids[0][1]
    else:
        a, b = np.meshgrid(grids[0][0], grids[1][0], indexing="ij")
        wa, wb = np.meshgrid(grids[0][1], grids[1][1], indexing="ij")
        dev_cols = [a.ravel(), b.ravel()]
        weights = (wa * wb).ravel()
    m = weights.size
    dev = np.zeros((inputs.size, m))
    for col, i in zip(dev_cols, idx, strict=True):
        dev[i] = col
    ref = np.ascontiguousarray(rot_ref)
    # Imported here, not with the module: the batched kinematics are numba's (about 0.4 s
    # of CPU to import), and every dashboard imports this module as it is built, for
    # MAX_INPUTS (app.formats.request.lotus_unavailable_reason).
    from kinematics.batch import poses_chunk
    from kinematics.batch_full import full_deviated, needs_full_model

    if needs_full_model(robot, inputs.extended):
        rows = indices(inputs.names)
        positions, rot = full_deviated(
            robot, inputs.parameter_vector(), rows, dev, inputs.cte_per_k, ref
        )
        assert rot is not None
        rotvec = rot
    else:
        positions = np.empty((m, 3))
        rotvec = np.empty((m, 3))
        poses_chunk(
            inputs.nominal[:N_INPUTS],
            dev[:N_INPUTS],
            chain_constants(robot),
            ref,
            positions,
            rotvec,
        )
    return DiscreteOutput(
        positions_m=positions, rotvec_rad=rotvec, weights=weights, points_per_input=len(grids[0][0])
    )
