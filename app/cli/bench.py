"""``augur bench``: speed figures measured in one run, with ratios against baselines run alongside.

Targets on a 2-core machine (issues 2 and 9): linear under 0.2 ms, a 1e6-trial Monte
Carlo with all nine inputs uncertain under 0.2 s and at most 0.3 times a plain numpy
Monte Carlo through the command line, its first call in a fresh process at most 1.2 times
a warm one, batched forward kinematics at least 50 times a per-sample pinocchio loop,
``augur analyze --method linear`` at most 1.5 times ``python -c "import numpy,
scipy.linalg"``, ``augur --help`` under 0.5 s, peak memory under 1 GB. These are
reported, never asserted: timings on shared machines are noisy, so each figure comes
with its baseline measured alongside and the machine's load. The planner's figures
(issue 13) are in ``app.cli.plan.bench_planning``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import statistics as pystats
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

from app.cli import bench_startup as startup
from app.cli.commands import help_of
from app.formats.request import AnalysisSettings, build_request
from kinematics.analysis import analyze
from kinematics.batch import batch_deviated, batch_positions
from kinematics.chain import Chain, build_chain, end_pose
from kinematics.inputs import InputModel
from kinematics.model import AugmentedRobot

# A pose away from singularities with every input uncertain (defaults 0.1 deg, 15 um).
BENCH_SETTINGS = AnalysisSettings(
    joints_deg=(10.0, -80.0, 60.0, -30.0, 70.0, 20.0), stage_mm=(10.0, 20.0, 30.0), seed=1
)


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return pystats.median(times)


def numpy_chain_positions(robot: AugmentedRobot, x: np.ndarray) -> np.ndarray:
    """Return positions (N, 3) by a plain vectorised numpy DH chain: the baseline of ``bench``."""
    dh, stage = robot.dh, robot.stage
    n = x.shape[0]
    rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    pos = np.zeros((n, 3))
    for i in range(6):
        th = dh.theta[i] + x[:, i]
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(dh.alpha[i]), np.sin(dh.alpha[i])
        link = np.zeros((n, 3, 3))
        link[:, 0, 0], link[:, 0, 1], link[:, 0, 2] = ct, -st * ca, st * sa
        link[:, 1, 0], link[:, 1, 1], link[:, 1, 2] = st, ct * ca, -ct * sa
        link[:, 2, 1], link[:, 2, 2] = sa, ca
        offset = np.stack([dh.a[i] * ct, dh.a[i] * st, np.full(n, dh.d[i])], axis=1)
        pos = pos + np.einsum("nij,nj->ni", rot, offset)
        rot = rot @ link
    local = (
        stage.flange2stage[:3, 3] + (x[:, 6:] @ stage.axes_stage().T) @ stage.flange2stage[:3, :3].T
    )
    return pos + np.einsum("nij,nj->ni", rot, local)


def print_startup(settings: AnalysisSettings, repeats: int = 5) -> None:
    """Print whole-process start-up figures against ``python -c 'import numpy, scipy.linalg'``."""
    linear = startup.analyze_argv(settings.replace(method="linear"))
    baseline, lin, helps = startup.interleaved_medians(
        [[sys.executable, "-c", startup.IMPORT_BASELINE], linear, startup.augur("--help")],
        repeats,
    )
    print(f"\nstart-up (whole process, median of {repeats}, run in turns)")
    print(f"  python -c '{startup.IMPORT_BASELINE}'  {baseline:6.3f} s   (baseline)")
    print(
        f"  augur analyze --method linear --json   {lin:6.3f} s   "
        f"{lin / baseline:5.2f} x baseline   (target <= 1.5 x)"
    )
    print(f"  augur --help                           {helps:6.3f} s   (target <= 0.5 s)")
    serve, again = startup.serve_medians(3)
    print(
        f"  augur serve --port 0, to its address   {serve:6.3f} s   "
        f"{serve / again:5.2f} x baseline   (median of 3, in turns with it again)"
    )


KERNEL_SOURCES = {
    "aot": "kernels compiled ahead of time",
    "jit": "numba and its cached JIT kernels",
}


def print_monte_carlo_process(
    settings: AnalysisSettings, reference_s: float, repeats: int = 3
) -> None:
    """Print Monte Carlo through the command line and a fresh process's first call.

    Args:
        settings: The pose and uncertainties.
        reference_s: Seconds of the plain numpy Monte Carlo, measured in this run.
        repeats: Runs of each command.
    """
    mc_argv = startup.analyze_argv(settings.replace(method="mc", samples=1_000_000))
    lin_argv = startup.analyze_argv(settings.replace(method="linear"))
    mc_wall, lin_wall = startup.interleaved_medians([mc_argv, lin_argv], repeats)
    over = mc_wall - lin_wall
    print(f"\nMonte Carlo 1e6 trials through the command line (median of {repeats}, in turns)")
    print(f"  augur analyze --method mc --json       {mc_wall:6.3f} s whole process")
    print(
        f"    over the linear run's start-up       {over:6.3f} s   "
        f"{over / reference_s:5.2f} x plain numpy   (target <= 0.3 x)"
    )
    load, first, warm, source = startup.first_and_warm(settings)
    kind = KERNEL_SOURCES.get(source, source)
    print(
        "  fresh processes, same pose, analyze() in process "
        f"(medians of {startup.FIRST_CALL_PROCESSES} processes):"
    )
    print(f"    import kinematics.montecarlo ({kind})  {load:6.3f} s")
    print(
        f"    first call {first:6.3f} s, warm {warm:6.3f} s   {first / warm:5.2f} x warm"
        "   (target <= 1.2 x)"
    )


BROWSER_TARGETS = {
    "page load to the first statistics": "(target <= 5 s)",
    "typed q1 to new numbers": "(target median <= 0.8 s)",
    "slider drag: longest main-thread block": "(target <= 0.2 s)",
}


def print_browser() -> None:
    """Print the dashboard's figures in headless Chromium, or why they were skipped."""
    from app.dashboard.bench import quiet_viser
    from app.dashboard.bench_browser import bench_browser

    print("\ndashboard in headless Chromium (1920x1080, software WebGL)", flush=True)
    try:
        with quiet_viser():
            rows, notes = bench_browser()
    except RuntimeError as exc:
        print(f"  skipped: {exc}")
        return
    for name, seconds in rows:
        target = next((t for k, t in BROWSER_TARGETS.items() if name.startswith(k)), "")
        print(f"  {name:<46} {seconds:7.3f} s   {target}")
    for note in notes:
        print(f"  {note}")


def example_budget_path() -> Path:
    """Return the example budget shipped in ``assets/`` (every input uncertain)."""
    import assets

    return Path(assets.__file__).parent / "budget.example.toml"


def bench_budget(settings: AnalysisSettings, chain: Chain) -> None:
    """Time every method with the whole budget (54 inputs uncertain) against nine inputs.

    The nine-input baseline is ``analyze`` on the pose inputs alone (the kernel of
    ``kinematics.batch``), measured in the same run; the forced row pushes the same nine
    through the full-model kernel, to show what the dispatch saves.
    """
    from app.formats.budget import read_budget

    robot = chain.robot
    nine = settings.to_inputs(robot)
    whole = settings.replace(file_budget=read_budget(example_budget_path())).to_inputs(robot)
    n_uncertain = int(whole.uncertain.size)
    # Every pose input plus one exact parameter with a (tiny) nominal deviation: the same
    # nine draws, but the full model must be evaluated.
    forced = dataclasses.replace(
        nine,
        names=nine.names + ("dT",),
        nominal=np.r_[nine.nominal, 1e-9],
        std=np.r_[nine.std, 0.0],
        kinds=nine.kinds + ("normal",),
        empirical=nine.empirical + (None,),
    )
    analyze(robot, whole, "mc", samples=2000, seed=1, chain=chain)  # compile the kernel
    print(f"\nanalysis with the whole budget ({n_uncertain} inputs uncertain, example budget)")
    t_lin = _median_time(lambda: analyze(robot, whole, "linear", chain=chain), 50)
    print(f"  linear              {t_lin * 1e3:9.3f} ms")
    t_so = _median_time(lambda: analyze(robot, whole, "second-order", chain=chain), 5)
    print(f"  second-order        {t_so * 1e3:9.3f} ms")
    m = 1_000_000
    timings = {}
    for label, model in (("nine inputs", nine), ("nine, full kernel", forced), ("whole", whole)):

        def mc(model: InputModel = model) -> object:
            return analyze(robot, model, "mc", samples=m, seed=1, chain=chain)

        timings[label] = _median_time(mc, 3)
    base = timings["nine inputs"]
    print(f"  mc 1e6, nine inputs {base:9.3f} s    (baseline, kinematics.batch kernel)")
    print(
        f"  mc 1e6, nine inputs through the full kernel  {timings['nine, full kernel']:6.3f} s"
        f"   {timings['nine, full kernel'] / base:5.2f} x baseline"
    )
    print(
        f"  mc 1e6, {n_uncertain} inputs    {timings['whole']:9.3f} s    "
        f"{timings['whole'] / base:5.2f} x baseline   (target < 1.5 s)"
    )


def run(args: argparse.Namespace) -> int:
    """Measure and print."""
    request = build_request(BENCH_SETTINGS)
    settings, robot, inputs = request.settings, request.robot, request.inputs
    chain = build_chain(robot)
    data = chain.new_data()
    rng = np.random.default_rng(0)
    n_big = 1_000_000
    x = inputs.nominal + rng.normal(0.0, 1e-3, (n_big, 9))
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"augur bench (medians; load average {load} on {os.cpu_count()} cores)")
    print(
        f"  pose: joints {settings.joints_deg} deg, stage {settings.stage_mm} mm, all nine "
        "inputs uncertain (0.1 deg, 15 um)"
    )

    # Warm the compiled kernels before timing.
    batch_positions(robot, x[:1000])
    analyze(robot, inputs, "mc", samples=2000, seed=1, chain=chain)

    n_loop = 20_000
    deviations = x - inputs.nominal
    t_loop = _median_time(lambda: [end_pose(chain, data, xi) for xi in x[:n_loop]], 3) / n_loop
    t_numpy = _median_time(lambda: numpy_chain_positions(robot, x[:200_000]), 3) / 200_000
    t_any = _median_time(lambda: batch_positions(robot, x), 5) / n_big
    t_mc = _median_time(lambda: batch_deviated(robot, inputs.nominal, deviations), 5) / n_big
    print("\nforward kinematics of 1e6 samples about the pose (per sample)")
    print(f"  pinocchio loop                {t_loop * 1e9:8.1f} ns   (baseline)")
    print(
        f"  numpy vectorised              {t_numpy * 1e9:8.1f} ns   {t_loop / t_numpy:6.1f} x loop"
    )
    print(f"  augur batched, any inputs     {t_any * 1e9:8.1f} ns   {t_loop / t_any:6.1f} x loop")
    print(
        f"  augur batched, Monte Carlo    {t_mc * 1e9:8.1f} ns   {t_loop / t_mc:6.1f} x loop"
        "   (target >= 50 x)"
    )
    print("    (Monte Carlo path: deviations added to a nominal pose inside the kernel)")

    print("\nanalysis (all nine inputs uncertain)")
    t_lin = _median_time(lambda: analyze(robot, inputs, "linear", chain=chain), 200)
    print(f"  linear              {t_lin * 1e3:9.3f} ms   (target < 0.2 ms)")
    t_so = _median_time(lambda: analyze(robot, inputs, "second-order", chain=chain), 20)
    print(f"  second-order        {t_so * 1e3:9.3f} ms")
    reference = _median_time(
        lambda: startup.numpy_reference_mc(robot, inputs, 1_000_000, numpy_chain_positions), 3
    )
    print(
        f"  plain numpy mc 1e6  {reference:9.3f} s    (baseline: all draws at once, the numpy "
        "chain, np.cov, np.quantile)"
    )
    for m in (100_000, 1_000_000):

        def mc(m: int = m) -> object:
            return analyze(robot, inputs, "mc", samples=m, seed=1, chain=chain)

        t_mc = _median_time(mc, 5)
        target = (
            f"   {t_mc / reference:5.2f} x plain numpy   (target < 0.2 s)" if m == 1_000_000 else ""
        )
        print(f"  mc {m:>9} trials  {t_mc:9.3f} s    {t_mc / m * 1e9:6.0f} ns/trial{target}")
    bench_budget(settings, chain)
    tracemalloc.start()
    analyze(robot, inputs, "mc", samples=1_000_000, seed=1, chain=chain)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("\nmemory")
    print(
        f"  mc 1e6 trials, peak of arrays allocated     {peak / 2**20:8.1f} MiB   (target < 1 GiB)"
    )
    print(f"  whole process, peak resident (incl. libs)   {rss:8.1f} MiB")
    print_startup(settings)
    print_monte_carlo_process(settings, reference)
    from app.cli.plan import bench_planning

    bench_planning()
    if args.dashboard:
        from app.dashboard.bench import bench_dashboard, quiet_viser

        print("\ndashboard (server side, medians)", flush=True)
        with quiet_viser():
            rows = bench_dashboard()
        for name, seconds in rows:
            target = "(target median < 50 ms)" if "slider" in name else ""
            print(f"  {name:<48} {seconds * 1e3:9.2f} ms   {target}")
        print_browser()
        from app.dashboard.stopbench import print_stop_bench

        print_stop_bench()
    sys.stdout.flush()
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``augur bench``."""
    parser = subparsers.add_parser(
        "bench",
        help=help_of("bench"),
        description="Measure forward kinematics, linear and Monte Carlo analysis, and memory; "
        "ratios are against a per-sample pinocchio loop measured in the same run.",
    )
    parser.add_argument(
        "--dashboard",
        action="store_true",
        help="also time the dashboard's update path (slider change to handles) and STOP "
        "at the emulated device, quiet and under a flood of report clicks and uploads",
    )
    parser.set_defaults(func=run)
