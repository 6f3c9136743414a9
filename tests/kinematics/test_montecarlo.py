"""The Monte Carlo draws: seeded, independent of the thread count, sums equal to the sample's."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics import montecarlo
from kinematics.chain import build_chain, end_pose
from kinematics.inputs import make_inputs
from kinematics.model import INPUT_NAMES, make_robot

NOMINAL = np.array([0.2, -1.3, 1.2, -1.5, -1.5, 0.4, 0.005, 0.04, 0.012])
STD = np.array([1e-3] * 6 + [1e-5] * 3)


@pytest.fixture(scope="module")
def setup() -> tuple:
    robot = make_robot("ur5")
    chain = build_chain(robot)
    rot0, p0 = end_pose(chain, chain.new_data(), NOMINAL)
    return robot, make_inputs(NOMINAL, STD), rot0, p0


def test_the_seed_alone_determines_the_draws(setup: tuple) -> None:
    robot, inputs, rot0, _ = setup
    trials = 3 * montecarlo.CHUNK + 17  # several chunks and a short last one
    one = montecarlo.draw(robot, inputs, trials, 5, rot0, threads=1)
    two = montecarlo.draw(robot, inputs, trials, 5, rot0, threads=2)
    many = montecarlo.draw(robot, inputs, trials, 5, rot0, threads=7)
    for other in (two, many):
        np.testing.assert_array_equal(one.positions_m, other.positions_m)
        for name in ("s1", "s2", "s3", "s4", "low", "high"):
            np.testing.assert_array_equal(getattr(one.sums, name), getattr(other.sums, name))
        np.testing.assert_array_equal(one.orientation_sums, other.orientation_sums)
    assert not np.array_equal(
        one.positions_m, montecarlo.draw(robot, inputs, trials, 6, rot0).positions_m
    )


def test_sums_are_those_of_the_positions(setup: tuple) -> None:
    robot, inputs, rot0, p0 = setup
    d = montecarlo.draw(robot, inputs, 100_000, 3, rot0, keep_rotvec=True)
    # The origin is the nominal end point by the batched chain: pinocchio's to rounding.
    np.testing.assert_allclose(d.sums.origin, p0, rtol=0, atol=1e-12)
    dev = d.positions_m - d.sums.origin
    # Sums of 1e5 terms: a few hundred ulp of the largest term.
    np.testing.assert_allclose(d.sums.s1, dev.sum(axis=0), rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(d.sums.s2, dev.T @ dev, rtol=1e-9, atol=1e-20)
    np.testing.assert_allclose(d.sums.s3, (dev**3).sum(axis=0), rtol=1e-7, atol=1e-24)
    np.testing.assert_allclose(d.sums.s4, (dev**4).sum(axis=0), rtol=1e-9, atol=1e-28)
    np.testing.assert_array_equal(d.sums.low, d.positions_m.min(axis=0))
    np.testing.assert_array_equal(d.sums.high, d.positions_m.max(axis=0))
    assert d.rotvec_rad is not None
    np.testing.assert_allclose(d.orientation_std_rad(), d.rotvec_rad.std(axis=0, ddof=1), rtol=1e-9)
    assert montecarlo.draw(robot, inputs, 1000, 3, rot0).rotvec_rad is None


def test_the_full_model_path_sums_its_positions(setup: tuple) -> None:
    robot, _, rot0, _ = setup
    names = (*INPUT_NAMES, "d2", "a3")
    inputs = make_inputs(
        np.concatenate([NOMINAL, [0.0, 0.0]]), np.concatenate([STD, [1e-4, 1e-4]]), names=names
    )
    assert inputs.extended
    one = montecarlo.draw(robot, inputs, 2 * montecarlo.CHUNK + 5, 4, rot0, threads=1)
    two = montecarlo.draw(robot, inputs, 2 * montecarlo.CHUNK + 5, 4, rot0, threads=2)
    np.testing.assert_array_equal(one.sums.s2, two.sums.s2)
    np.testing.assert_array_equal(one.orientation_sums, two.orientation_sums)
    dev = one.positions_m - one.sums.origin
    np.testing.assert_allclose(one.sums.s2, dev.T @ dev, rtol=1e-9, atol=1e-20)
    # The origin is the nominal end point of the full model, which has none of the
    # extra deviations at their nominal values (zero): the nine-input end point.
    np.testing.assert_allclose(one.sums.origin, setup[3], rtol=0, atol=1e-12)


def test_adaptive_batches_add_up(setup: tuple) -> None:
    robot, inputs, rot0, _ = setup
    out = montecarlo.adaptive(robot, inputs, 1, 9, rot0, 1e-12)
    d = out.draws
    m = d.positions_m.shape[0]
    assert d.sums.count == m == out.batches * montecarlo.ADAPTIVE_BATCH
    np.testing.assert_allclose(
        d.sums.s1, (d.positions_m - d.sums.origin).sum(axis=0), rtol=1e-9, atol=1e-16
    )
