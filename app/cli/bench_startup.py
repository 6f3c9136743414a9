"""Whole-process figures for ``augur bench``: start-up, Monte Carlo through the command line,
and the first Monte Carlo call of a fresh process against a warm one.

Each runs fresh Python processes (``sys.executable``), interleaved with its baseline so
that machine load weighs on both alike; medians are reported.
"""

from __future__ import annotations

import json
import shlex
import statistics as pystats
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence

import numpy as np

from app.formats.request import AnalysisSettings
from kinematics.inputs import InputModel
from kinematics.model import AugmentedRobot

IMPORT_BASELINE = "import numpy, scipy.linalg"

# Run in a fresh process: import the Monte Carlo module (its compiled kernels load with it,
# as at any program's start: the module compiled ahead of time, else numba and its cache),
# then the first 1e6-trial analysis and warm ones; prints the seconds as JSON.
_FIRST_CALL_SCRIPT = """
import json, sys, time
from app.formats.request import AnalysisSettings
from kinematics.analysis import analyze
from kinematics.chain import build_chain
start = time.perf_counter()
import kinematics.montecarlo
load = time.perf_counter() - start
settings = AnalysisSettings(**{k: tuple(v) for k, v in json.loads(sys.argv[1]).items()})
robot = settings.to_robot()
inputs = settings.to_inputs(robot)
chain = build_chain(robot)
times = []
for _ in range(4):
    start = time.perf_counter()
    analyze(robot, inputs, "mc", samples=1_000_000, seed=1, chain=chain)
    times.append(time.perf_counter() - start)
source = kinematics.montecarlo._KERNELS.source
print(json.dumps({"load": load, "times": times, "source": source}))
"""


def _wall(argv: Sequence[str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def serve_to_address(reports_dir: str) -> float:
    """Return seconds from starting ``augur serve --port 0`` to its "augur dashboard:" line.

    On the simulated backend, bound to 127.0.0.1 (its defaults), its reports in
    ``reports_dir``; stopped by SIGTERM once the line is read.

    Raises:
        RuntimeError: where the process ends without printing its address.
    """
    argv = augur("serve", "--port", "0", "--reports-dir", reports_dir)
    start = time.perf_counter()
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert process.stdout is not None
        for line in process.stdout:
            if line.startswith("augur dashboard:"):
                return time.perf_counter() - start
        raise RuntimeError(f"augur serve exited with {process.wait()} before its address")
    finally:
        process.terminate()
        process.wait(60)


def serve_medians(repeats: int) -> tuple[float, float]:
    """Return the median seconds of ``serve_to_address`` and of the import baseline, in turns."""
    serve, baseline = [], []
    with tempfile.TemporaryDirectory() as reports:
        for _ in range(repeats):
            baseline.append(_wall([sys.executable, "-c", IMPORT_BASELINE]))
            serve.append(serve_to_address(reports))
    return pystats.median(serve), pystats.median(baseline)


def interleaved_medians(commands: Sequence[Sequence[str]], repeats: int) -> list[float]:
    """Return the median wall time (s) of each command, run in turns ``repeats`` times."""
    times: list[list[float]] = [[] for _ in commands]
    for _ in range(repeats):
        for i, argv in enumerate(commands):
            times[i].append(_wall(argv))
    return [pystats.median(t) for t in times]


def augur(*args: str) -> list[str]:
    """Return the argv that runs ``augur args`` with this interpreter."""
    return [sys.executable, "-m", "app", *args]


def analyze_argv(settings: AnalysisSettings) -> list[str]:
    """Return the argv of ``augur analyze --json`` for ``settings``."""
    return augur(*shlex.split(settings.to_command())[1:], "--json")


def numpy_reference_mc(
    robot: AugmentedRobot,
    inputs: InputModel,
    trials: int,
    chain_positions: Callable[[AugmentedRobot, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return mean, covariance and 95 % interval ends of a plain numpy Monte Carlo.

    What one would write with numpy alone: every deviation drawn at once, the vectorised
    chain, ``np.cov`` and ``np.quantile``. The baseline of the Monte Carlo ratios.
    """
    rng = np.random.default_rng(1)
    x = inputs.nominal + inputs.std * rng.standard_normal((trials, inputs.nominal.size))
    pos = chain_positions(robot, x)
    return pos.mean(axis=0), np.cov(pos, rowvar=False), np.quantile(pos, [0.025, 0.975], axis=0)


FIRST_CALL_PROCESSES = 5
"""Fresh processes of ``first_and_warm``: one process's first call alone varied from 0.95
to 1.33 times its warm ones on the 2-core machine (eight runs, 2026-12-21), and the median
of three from 1.07 to 1.19 (six rounds, 2026-12-21), against a target of 1.2."""


def first_and_warm(
    settings: AnalysisSettings, processes: int = FIRST_CALL_PROCESSES
) -> tuple[float, float, float, str]:
    """Return (kernel load, first, warm) seconds of a 1e6-trial Monte Carlo, and which
    kernels ran ("aot" or "jit", ``kinematics.kernels.MonteCarloKernels.source``).

    In each of ``processes`` fresh processes: the import of ``kinematics.montecarlo`` (and
    its kernels), then the first analysis and three more (warm: their median). Each
    figure is the median over the processes (``FIRST_CALL_PROCESSES``).
    """
    fields = {"joints_deg": list(settings.joints_deg), "stage_mm": list(settings.stage_mm)}
    loads, firsts, warms, sources = [], [], [], set()
    for _ in range(processes):
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_CALL_SCRIPT, json.dumps(fields)],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        found = json.loads(out.strip().splitlines()[-1])
        times = found["times"]
        loads.append(found["load"])
        firsts.append(times[0])
        warms.append(pystats.median(times[1:]))
        sources.add(found["source"])
    source = sources.pop() if len(sources) == 1 else "+".join(sorted(sources))
    return pystats.median(loads), pystats.median(firsts), pystats.median(warms), source
