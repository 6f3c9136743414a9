"""Session set-up shared by every test: the compiled kernels, once per run.

The kernels are loaded, or compiled once when numba's cache has none, in the process
that starts the run; with pytest-xdist that is the controller, before any worker exists,
so the workers find them cached instead of each compiling the same code.
"""

from __future__ import annotations

import pytest


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session: pytest.Session) -> None:
    if hasattr(session.config, "workerinput"):
        return  # an xdist worker: the controller has warmed the cache already
    from kinematics import kernels

    if not kernels.cached():
        print("\ncompiling the Monte Carlo kernels once for this run (numba's cache is empty)")
    kernels.warm()
