"""Large scratch arrays laid on whole transparent huge pages.

A process's first Monte Carlo of 1e6 trials writes some 40 MB that it has never touched:
the positions, each thread's deviations, the summary pass's pools. The operating system
maps that memory page by page as it is first written, and where the memory is not on huge
pages (2 MiB), a fault maps 4 KiB at a time: about 4 microseconds each on the 2-core
development VM, more with two threads faulting at once (4400 faults, 20-40 ms, of the
first call's 0.27 s against 0.21 s warm; later calls reuse memory the allocator kept).

numpy already asks for huge pages (``madvise(MADV_HUGEPAGE)``) on every array of 4 MiB or
more, but Linux can only use one for a 2 MiB-aligned block wholly inside the array, and
the allocator's blocks start 16 bytes past a page: the ends of an array, up to 2 MiB
each, stay on small pages. ``huge_array`` allocates a little more and returns the view
that starts on a 2 MiB boundary and spans whole huge pages. Where the machine gives no
transparent huge pages (``/sys/kernel/mm/transparent_hugepage/enabled`` set to never),
the memory is ordinary and nothing else changes.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

HUGE_PAGE = 2 << 20
"""Bytes of a transparent huge page on x86-64 and most aarch64 kernels."""


def huge_array(shape: tuple[int, ...], *, zero: bool = False) -> NDArray[np.float64]:
    """Return a C-contiguous float64 array of ``shape`` on whole huge pages where large.

    Arrays under one huge page come from ``np.empty``/``np.zeros`` as usual.

    Args:
        shape: The array's shape.
        zero: Zero-filled (``np.zeros``) instead of uninitialised (``np.empty``).
    """
    count = math.prod(shape)
    if count * 8 < HUGE_PAGE:
        return np.zeros(shape) if zero else np.empty(shape)
    span = -(-count * 8 // HUGE_PAGE) * HUGE_PAGE  # whole huge pages
    raw = (np.zeros if zero else np.empty)((span + HUGE_PAGE) // 8)
    start = (-raw.ctypes.data % HUGE_PAGE) // 8
    return raw[start : start + count].reshape(shape)
