"""Session set-up shared by every test: the compiled kernels once per run, and the order.

The kernels are loaded, or compiled once when numba's cache has none, in the process
that starts the run; with pytest-xdist that is the controller, while the workers start
and collect (once the module compiled ahead of time is there to load), and before it
hands any of them a test, so the workers find them cached instead of each compiling the
same code.

With pytest-xdist the longest tests start first (modules with browser, then slow, then
emulator tests; collection order within each), and the controller hands out one test at
a time, so that no worker is left with a long test at the end while the other is idle.
"""

from __future__ import annotations

import gc
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]

# pytest rewrites the asserts of every test module it imports, and keeps the result as
# bytecode in __pycache__ unless writing bytecode is off (PYTHONDONTWRITEBYTECODE, set on
# some machines, this one included): then each of the run's workers rewrote all 70 test
# modules again on every run, about 5 CPU-seconds each. The bytecode of this tree's own
# modules, imported from here on, is written for the next run (and for the subprocesses
# the tests start, which read it whatever their environment says).
sys.dont_write_bytecode = False

# Threads that spin while they wait for work, on a machine whose every core the run keeps
# busy (its workers, subprocesses and browsers): OpenBLAS (numpy's and scipy's linear
# algebra) runs one thread per core, and that spinning was most of the CPU of a small
# decomposition (a 900 x 54 SVD: 83 ms of CPU instead of 1.6 ms at a load of 7 on 2
# cores); the tests' matrices are small, one thread computes the same. numba's parallel
# kernels run on OpenMP, whose threads spin after each loop unless told to sleep
# (100 batched Jacobians 2 ms apart: 0.8 CPU-s instead of 0.15). Set before numpy and
# numba load: here, in the controller, whose environment the xdist workers and every
# subprocess inherit.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

# The garbage collector's young generation is collected after 20 000 net new container
# objects instead of 700, here and in every worker (each imports this file first): its
# passes, and the full passes they lead to, took 0.8-1.2 CPU-s of each worker's run
# (1100-1700 collections, a dozen of them full, some before collection's ``gc.freeze``),
# 0.24-0.49 after (about 200, nearly all of them before pytest imports this file). The
# tests' cyclic garbage is small.
gc.set_threshold(20_000, 20, 20)

# Lower starts earlier; tests without these markers keep their place after them.
_FIRST = ("browser", "slow", "emulator")


# The file whose existence lets the xdist workers collect (``_Warming``), named to them in
# their environment.
_COLLECT_ENV = "AUGUR_TEST_COLLECT_AFTER"
_COLLECT_WAIT_S = 900.0


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session: pytest.Session) -> None:
    if hasattr(session.config, "workerinput"):
        _wait_to_collect()
        return  # an xdist worker: the controller has warmed the cache already
    from kinematics import aot, kernels

    jit_env = {aot.ENV_KERNELS: "jit"}
    if not kernels.cached() or aot.unavailable() is None and not aot.module_path().exists():
        print("\ncompiling the Monte Carlo kernels once for this run (their cache is empty)")
    if kernels.warmed_record(module_runs=False).exists():
        # The record of an earlier warm-up in a JIT-only process, for these very sources:
        # a process of that kind would only load what is cached (1.2 s before any worker
        # starts, on a warm run); the module is built below only where it is missing.
        kernels.build_ahead_of_time()
        return
    # Both kinds a test can meet, side by side: numba's JIT kernels in a process of their
    # own (where the compiled module exists, an analysis here would not call them all,
    # and a JIT test in a fresh process would then compile and say so), and the module
    # compiled ahead of time in this one (only that: the JIT kernels compile once, there).
    # In a thread, so that the workers start meanwhile, and collect once the module is
    # built (``_wait_to_collect``) while numba's kernels still compile (the compiling keeps
    # only 1.4 of 2 cores busy); the first test waits for both (``pytest_runtestloop``).
    # On empty caches, one run each: the first test at 29 s instead of 39 s (33-48 s before).
    collect_after = Path(tempfile.mkdtemp(prefix="augur-test-gate-")) / "collect"
    os.environ[_COLLECT_ENV] = str(collect_after)
    warming = _Warming(jit_env, collect_after)
    warming.start()
    session.config.stash[_WARMING] = warming


def _wait_to_collect() -> None:
    """Before collecting (in an xdist worker, or in a run without xdist): wait until the
    warm-up says the Monte Carlo's kernels can be loaded, not compiled.

    Importing ``kinematics.montecarlo`` (the dashboard's modules and many tests import it)
    loads its kernels: from the module compiled ahead of time where it exists, else
    numba's, compiled where they are not cached. On empty caches, workers that collected
    while the controller built the module each compiled numba's (four workers: about 20
    CPU-seconds, beside the warm-up's own compiling), and then ran their tests on them
    instead of on the module a warm run uses.
    """
    name = os.environ.get(_COLLECT_ENV)
    if not name:
        return
    deadline = time.monotonic() + _COLLECT_WAIT_S
    while not os.path.exists(name) and time.monotonic() < deadline:
        time.sleep(0.1)


class _Warming(threading.Thread):
    """The JIT warm-up process and the ahead-of-time build, side by side; ``error`` is
    what failed, once the thread has ended."""

    def __init__(self, jit_env: dict[str, str], collect_after: Path) -> None:
        super().__init__(name="augur-test-warm-up")
        self.jit_env = jit_env
        self.collect_after = collect_after
        self.error: str | None = None

    def run(self) -> None:
        from kinematics import aot, kernels

        env = {**os.environ, "PYTHONPATH": _with_repo(os.environ.get("PYTHONPATH"))}
        env.pop(_COLLECT_ENV, None)
        jit = subprocess.Popen(
            [sys.executable, "-c", "from kinematics import kernels; kernels.warm()"],
            cwd=REPO,
            env={**env, **self.jit_env},
        )
        try:
            kernels.build_ahead_of_time()
            # The workers collect now if the module is there to load; else (no C
            # compiler) once numba's kernels are cached.
            if aot.unavailable() is None:
                self._let_collect()
        finally:
            try:
                if jit.wait() != 0:
                    self.error = "warming numba's JIT kernels failed (see the output above)"
            finally:
                self._let_collect()

    def _let_collect(self) -> None:
        self.collect_after.touch()


_WARMING = pytest.StashKey[_Warming]()


@pytest.hookimpl(tryfirst=True)
def pytest_runtestloop(session: pytest.Session) -> None:
    """Before the first test (handed to a worker, or run here): the kernels are ready."""
    warming = session.config.stash.get(_WARMING, None)
    if warming is None:
        return
    warming.join()
    os.environ.pop(_COLLECT_ENV, None)
    if warming.error is not None:
        raise RuntimeError(warming.error)


@pytest.hookimpl(tryfirst=True)
def pytest_collection(session: pytest.Session) -> None:
    """Without xdist the tests run here: collect, like a worker, once the module is built."""
    warming = session.config.stash.get(_WARMING, None)
    if warming is not None and not session.config.pluginmanager.has_plugin("dsession"):
        _wait_to_collect()


def pytest_unconfigure(config: pytest.Config) -> None:
    warming = config.stash.get(_WARMING, None)
    if warming is not None:
        shutil.rmtree(warming.collect_after.parent, ignore_errors=True)


def _with_repo(path: str | None) -> str:
    """Return ``PYTHONPATH`` with this tree first: the sources the tests import."""
    return os.pathsep.join([str(REPO), *([path] if path else [])])


def pytest_configure(config: pytest.Config) -> None:
    # pytest-xdist registers it too; without xdist (-p no:xdist) --strict-markers needs it.
    config.addinivalue_line("markers", "xdist_group(name): run these tests on one xdist worker")
    # xdist's load scheduling sends each worker a quarter of its share up front, in
    # collection order: with the long tests first, one worker would get all of them.
    if getattr(config.option, "maxschedchunk", "absent") is None:
        config.option.maxschedchunk = 1
    # Plain -n: "loadgroup", which hands out tests one at a time like "load" but keeps a
    # module marked ``xdist_group`` on one worker, so that its costly module fixture (a
    # served dashboard, a pose plan, a cluster) is built once, not once per worker that
    # happens to run one of its tests. Not reordered by group size: the order above holds.
    if getattr(config.option, "dist", None) == "load":
        config.option.dist = "loadgroup"
        config.option.loadscopereorder = False
    # A worker parses the command line again, without "loadgroup": told below, it sends
    # its tests' group names.
    if getattr(config, "workerinput", {}).get("augur_loadgroup"):
        config.option.loadgroup = True


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node: Any) -> None:
    """xdist, in the controller: tell each worker whether tests are grouped."""
    node.workerinput["augur_loadgroup"] = node.config.getvalue("dist") == "loadgroup"


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: two workers more than the cores, as many tests wait on sockets,
    subprocesses and browsers (on 2 cores, in turns: 94-98 s with 4 workers, 107-110 s
    with 3; before, 109 s with 3, 124 s with 2). ``PYTEST_XDIST_AUTO_NUM_WORKERS`` and
    ``-n logical`` keep xdist's own."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS") or config.option.numprocesses != "auto":
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (cores or 1) + 2


def _start_rank(item: pytest.Item) -> int:
    for rank, name in enumerate(_FIRST):
        if item.get_closest_marker(name) is not None:
            return rank
    return len(_FIRST)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not hasattr(config, "workerinput"):
        return
    # A module moves as a whole, at the rank of its longest test: its module-scoped
    # fixtures (a pose plan, an emulator) are then set up once per worker, not once per
    # separated run of its tests. Every worker sorts alike: the collections agree.
    module_rank: dict[str, int] = {}
    for item in items:
        module = item.nodeid.split("::", 1)[0]
        module_rank[module] = min(module_rank.get(module, len(_FIRST)), _start_rank(item))
    items.sort(key=lambda item: module_rank[item.nodeid.split("::", 1)[0]])


def pytest_collection_finish(session: pytest.Session) -> None:
    """What collection imported (about 2000 modules: numpy, scipy, numba, viser ...) lives
    to the end of the run: kept out of the garbage collector's full passes, each of which
    walked all of it again (a worker's 7-10 full passes took 0.9-1.5 CPU-s of its run)."""
    gc.freeze()
