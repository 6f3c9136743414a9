"""Scratch arrays on whole huge pages (kinematics.hugepages)."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics.hugepages import HUGE_PAGE, huge_array


@pytest.mark.parametrize("zero", [False, True])
def test_a_large_array_starts_on_a_huge_page_and_is_an_ordinary_array(zero: bool) -> None:
    shape = (1_000_003, 3)  # not a multiple of anything
    a = huge_array(shape, zero=zero)
    assert a.shape == shape and a.dtype == np.float64 and a.flags.c_contiguous
    assert a.ctypes.data % HUGE_PAGE == 0
    # Its memory is its own and spans whole huge pages beyond its end.
    assert a.base is not None and a.base.nbytes >= a.nbytes + (-a.nbytes % HUGE_PAGE)
    if zero:
        assert not a.any()
    a[:] = 1.5
    assert float(a.sum()) == 1.5 * a.size


def test_a_small_array_is_allocated_as_usual() -> None:
    a = huge_array((1000, 3), zero=True)
    assert a.shape == (1000, 3) and a.base is None and not a.any()
