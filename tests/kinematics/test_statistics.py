"""Helpers of kinematics.statistics that the methods and the file formats share."""

from __future__ import annotations

import math

import numpy as np

from kinematics.statistics import standard_deviations


def test_standard_deviations_are_the_roots_of_each_diagonal_of_a_stack() -> None:
    rng = np.random.default_rng(7)
    a = rng.normal(size=(4, 3, 3))
    stack = a @ np.swapaxes(a, -1, -2)  # four covariances
    expected = [[math.sqrt(c[i, i]) for i in range(3)] for c in stack]
    np.testing.assert_array_equal(standard_deviations(stack), expected)
    np.testing.assert_array_equal(standard_deviations(stack[2]), expected[2])


def test_a_variance_rounded_below_zero_is_a_zero_deviation() -> None:
    # A direction the inputs cannot move, J cov J^T's rounding a few ulp under zero.
    cov = np.array([[4.0, 0.0], [0.0, -1e-20]])
    std = standard_deviations(cov)
    np.testing.assert_array_equal(std, [2.0, 0.0])
