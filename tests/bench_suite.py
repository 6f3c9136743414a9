"""Time the test suite against baselines measured in the same run.

    python -m tests.bench_suite [--cold] [--runs N] [--no-filed]

The suite's wall time moves with the machine: on the 2-core development machine it moved
2.4-fold over one day, with the code unchanged. Each run of the README's test command
(``pytest -n auto``, here from the checkout's own environment) is therefore framed by the
baseline of ``augur bench``'s Monte Carlo rows, the plain numpy Monte Carlo of 1e6 trials
(median of three before the run and three after it), and reported both in seconds and in
units of that baseline. The speed issue set its targets on a machine where that baseline
took 1.1 s (warm 80 s, cold 176 s; targets 60 s and 90 s): the last column is the run
scaled to such a machine. The issue also measured the start-up baseline of ``augur
bench``, ``python -c "import numpy, scipy.linalg"`` in a fresh process, at 0.44 s there:
the same run scaled by that one (median of five processes before the run and five after)
is printed below it. The suite is mostly an interpreter's work and imports, as that
baseline is, where the Monte Carlo's follows memory bandwidth; where the two scalings
disagree, the machine's speed is not known to better than their spread. Each row also
gives the machine's busy CPU-seconds over the run (every process's, from ``/proc/stat``)
and what its host took (steal time): the suite is bound by CPU, so its seconds are about
its CPU-seconds over the cores.

The closest baseline is the suite the issue timed itself: the tests of commit
``FILED_COMMIT``, the first round's last, which took 80 s warm and 176 s cold on the
machine the issue was filed on, run as its README ran them (``pytest``, one process).
Each run of today's suite is framed by a run of that one before it and one after it, in
the same environment, and the verdict is today's suite over that one, times the filed
seconds: a ratio of the two suites on the same machine at the same moment, which neither
of the other baselines is (on 2026-12-21 the filed suite took 93-126 s warm where it took
80 s when filed, while the import baseline went from half the issue's 0.44 s to 1.5
times it). Its tree is extracted with ``git archive`` from the checkout's history under
``$XDG_CACHE_HOME/augur/bench-suite/`` and run once to fill its numba cache (its
``__pycache__``); each cold run of it is on a new copy of that tree without the cached
kernels. Its ``PYTHONPATH`` is its tree, so that the commands its tests start run its
code too. ``--no-filed`` skips it (a run takes about four times as long with it); without
git or that commit (a shallow clone) it is skipped, saying so.

``--cold`` also runs the suite on empty caches: a temporary ``XDG_CACHE_HOME`` (numba's
kernels, the module compiled ahead of time and the meshes all live under it), with any
``NUMBA_CACHE_DIR`` or ``AUGUR_CACHE_DIR`` of the caller's left out.
"""

from __future__ import annotations

import argparse
import itertools
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# The speed issue's figures, and its baseline on the machine it measured them on (s).
ISSUE_REFERENCE_S = 1.1
# ... and the start-up baseline of its first row there: ``python -c "import numpy,
# scipy.linalg"`` (s).
ISSUE_IMPORT_S = 0.44
TARGETS_S = {"warm": 60.0, "cold": 90.0}
FILED_S = {"warm": 80.0, "cold": 176.0}
FILED_COMMIT = "3c75199"
"""The commit whose suite the speed issue timed at ``FILED_S``: the first round's last."""
FILED_LEFT_OUT = ("tests/app/test_finepos.py::test_closed_loop_on_the_emulated_ur_and_zaber_chain",)
"""Filed tests left out: this one failed in two of thirteen runs of that suite here, both
with the machine slowed (its emulators' timing). Leaving it out shortens the filed suite,
which counts against today's in the ratio, where a failed run would give none."""


def reference_s(repeats: int = 3) -> float:
    """Return the median seconds of the plain numpy Monte Carlo of ``augur bench``."""
    from app.cli.bench import BENCH_SETTINGS, numpy_chain_positions
    from app.cli.bench_startup import numpy_reference_mc
    from app.formats.request import build_request

    request = build_request(BENCH_SETTINGS)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        numpy_reference_mc(request.robot, request.inputs, 1_000_000, numpy_chain_positions)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def import_s(repeats: int = 5) -> float:
    """Return the median seconds of ``python -c "import numpy, scipy.linalg"``, fresh processes."""
    from app.cli.bench_startup import IMPORT_BASELINE, interleaved_medians

    return interleaved_medians([[sys.executable, "-c", IMPORT_BASELINE]], repeats)[0]


def run_suite(env: Mapping[str, str], tree: Path = REPO) -> tuple[float, str]:
    """Run a suite; return (seconds, its summary line).

    Today's (``tree`` the checkout) runs as the README says, ``pytest -n auto``; the filed
    one (``tree`` its extracted commit) as its README said, ``pytest`` in one process,
    without ``FILED_LEFT_OUT``.

    Raises:
        RuntimeError: where the suite fails (its output's last lines in the message).
    """
    how = ["-n", "auto"] if tree == REPO else [f"--deselect={t}" for t in FILED_LEFT_OUT]
    env = dict(env) if tree == REPO else {**env, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "pytest", *how, "-q", "-p", "no:cacheprovider"],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0:
        raise RuntimeError(
            f"the suite in {tree} failed:\n" + "\n".join(lines[-15:]) + done.stderr[-2000:]
        )
    return wall, lines[-1] if lines else ""


def filed_tree(cache_home: Path, env: Mapping[str, str]) -> Path:
    """Return the filed suite's tree under ``cache_home``, extracted and warmed (run in
    ``env``) if it was not.

    Raises:
        RuntimeError: without git, or where the checkout's history lacks ``FILED_COMMIT``.
    """
    tree = cache_home / "augur" / "bench-suite" / FILED_COMMIT
    if (tree / ".warmed").exists():
        return tree
    try:
        archive = subprocess.run(
            ["git", "-C", str(REPO), "archive", "--format=tar", FILED_COMMIT],
            capture_output=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        detail = getattr(exc, "stderr", b"") or str(exc).encode()
        raise RuntimeError(
            f"no commit {FILED_COMMIT} to compare with (git: {detail.decode().strip()}); "
            "a full clone has it"
        ) from None
    shutil.rmtree(tree, ignore_errors=True)
    tree.mkdir(parents=True)
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    print(f"  (the filed suite, extracted to {tree}, runs once to fill its numba cache)")
    try:
        run_suite(env, tree)
    except RuntimeError:
        # The old code's timeouts are tight where it compiles in front of them or the
        # machine is slow (what the speed issue is about): one run of it on emulators
        # failed so. Its cache is filled now, and a second run must pass.
        print("  (it failed on its first run; once more, on its cache)")
        run_suite(env, tree)
    (tree / ".warmed").touch()
    return tree


def cold_copies(tree: Path, cache: Path) -> Callable[[], Path]:
    """Return a function that makes, at each call, a new copy of the warm ``tree`` in
    ``cache`` without numba's cached kernels (a run fills its copy's)."""
    count = itertools.count(1)

    def copy() -> Path:
        into = cache / "bench-suite" / f"{tree.name}-{next(count)}"
        shutil.copytree(tree, into, ignore=shutil.ignore_patterns("*.nbi", "*.nbc", ".warmed"))
        return into

    return copy


def machine_cpu_s() -> tuple[float, float] | None:
    """Return (busy, stolen) CPU-seconds of the whole machine since boot, from
    ``/proc/stat``; None where there is none (not Linux).

    Busy is user, nice, system, irq and softirq time, every process's (the workers',
    Chromium's, the subprocesses'); stolen is what a virtual machine's host took from it.
    """
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = map(int, fields[1:9])
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


def cold_env(env: Mapping[str, str], cache: str) -> dict[str, str]:
    """Return ``env`` with every augur and numba cache in the empty ``cache``."""
    kept = {k: v for k, v in env.items() if k not in ("NUMBA_CACHE_DIR", "AUGUR_CACHE_DIR")}
    return {**kept, "XDG_CACHE_HOME": cache}


def caches_warm() -> bool:
    """Return whether numba's cache holds every kernel and the compiled module exists."""
    from kinematics import aot, kernels

    return kernels.cached() and (aot.unavailable() is not None or aot.module_path().exists())


def run_filed(env: Mapping[str, str], filed: Callable[[], Path] | None) -> float | None:
    """Return the seconds of a run of the filed suite, or None, saying why, where it failed
    (its time would then include the timeouts that failed it) or where there is none."""
    if filed is None:
        return None
    try:
        return run_suite(env, filed())[0]
    except RuntimeError as exc:
        failed = [line for line in str(exc).splitlines() if line.startswith("FAILED")]
        print(f"  (the filed suite failed, so it gives no ratio: {'; '.join(failed) or exc})")
        return None


def measure(kind: str, env: Mapping[str, str], filed: Callable[[], Path] | None) -> None:
    """Run the suite once between two baselines, and between two runs of the filed suite
    where ``filed`` gives its tree to run, and print the row."""
    if kind == "warm" and not caches_warm():
        print("  (the kernels are not all cached: this warm run compiles them first)")
    filed_before = run_filed(env, filed)
    before, import_before = reference_s(), import_s()
    cpu_before = machine_cpu_s()
    wall, summary = run_suite(env)
    cpu_after = machine_cpu_s()
    after, import_after = reference_s(), import_s()
    filed_after = run_filed(env, filed)
    target = TARGETS_S[kind]

    def verdict(seconds: float) -> str:
        return "holds" if seconds <= target else "misses"

    ref = (before + after) / 2
    scaled = wall / ref * ISSUE_REFERENCE_S
    print(
        f"  {kind:4s}  {wall:6.1f} s   baseline {before:.2f} / {after:.2f} s   "
        f"{wall / ref:5.1f} x baseline   at a {ISSUE_REFERENCE_S} s baseline {scaled:5.1f} s   "
        f"(target <= {target:.0f} s: {verdict(scaled)}; filed {FILED_S[kind]:.0f} s)",
        flush=True,
    )
    by_import = wall / ((import_before + import_after) / 2) * ISSUE_IMPORT_S
    print(
        f"        import baseline {import_before:.2f} / {import_after:.2f} s: "
        f"at a {ISSUE_IMPORT_S} s import baseline {by_import:5.1f} s ({verdict(by_import)})",
        flush=True,
    )
    if filed_before is not None and filed_after is not None:
        ratio = wall / ((filed_before + filed_after) / 2)
        by_filed = ratio * FILED_S[kind]
        print(
            f"        the filed suite ({FILED_COMMIT}) {filed_before:.1f} / {filed_after:.1f} s: "
            f"{ratio:.2f} x its time, {by_filed:5.1f} s where it took {FILED_S[kind]:.0f} s "
            f"({verdict(by_filed)})",
            flush=True,
        )
    if cpu_before is not None and cpu_after is not None:
        busy, stolen = (b - a for a, b in zip(cpu_before, cpu_after, strict=True))
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        print(
            f"        the machine: {busy:.0f} CPU-s busy of {cores} cores x {wall:.0f} s "
            f"(today's suite), {stolen:.0f} CPU-s taken by its host",
            flush=True,
        )
    print(f"        {summary}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tests.bench_suite", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--cold", action="store_true", help="also run it on empty caches")
    parser.add_argument("--runs", type=int, default=1, help="runs of each kind (default 1)")
    parser.add_argument(
        "--no-filed",
        action="store_true",
        help=f"do not frame each run by the suite the issue timed (commit {FILED_COMMIT})",
    )
    args = parser.parse_args(argv)
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # Started in the background by a shell without job control (``... &``), which
        # ignores SIGINT for it and so for every process it starts: a test that stops a
        # server with Ctrl+C would then wait for a stop that never comes. A handler here
        # is reset to the default in each child.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if args.runs < 1:
        parser.error(f"--runs must be at least 1, got {args.runs}")
    # Every suite runs in the environment the bench was started in. Importing today's
    # kinematics (the baselines do) names numba's folder for today's sources in this
    # process's environment (``jit_cache.configure``); inherited, it had the filed code
    # compile its kernels into it at its first run after each change of today's
    # kinematics (a new folder), so that a "warm" run of it could be a compiling one.
    env = dict(os.environ)
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"test suite, pytest -n auto (load average {load} on {os.cpu_count()} cores)")
    print("  baseline: plain numpy Monte Carlo 1e6 (augur bench's), median of 3 before / after")
    print('  import baseline: python -c "import numpy, scipy.linalg", median of 5 before / after')
    filed: Path | None = None
    if not args.no_filed:
        print(f"  filed suite: commit {FILED_COMMIT}'s tests, `pytest`, one run before / after")
        cache_home = Path(env.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        try:
            filed = filed_tree(cache_home, env)
        except RuntimeError as exc:
            print(f"  (the filed suite is skipped: {exc})")
    for _ in range(args.runs):
        measure("warm", env, (lambda: filed) if filed is not None else None)
        if args.cold:
            with tempfile.TemporaryDirectory(prefix="augur-cold-") as cache:
                cold = cold_copies(filed, Path(cache)) if filed is not None else None
                measure("cold", cold_env(env, cache), cold)
    return 0


if __name__ == "__main__":
    sys.exit(main())
