"""``augur bench``: speed figures measured in one run, with ratios against baselines run alongside.

Targets on a 2-core machine (issue 2 section 4): linear under 0.2 ms, a 1e6-trial Monte
Carlo with all nine inputs uncertain under 0.3 s, batched forward kinematics at least
50 times a per-sample pinocchio loop, peak memory under 1 GB. These are reported, never
asserted: timings on shared machines are noisy.
"""

from __future__ import annotations

import argparse
import resource
import statistics as pystats
import sys
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

from app.cli.commands import help_of
from app.formats.request import AnalysisSettings, build_request
from kinematics.analysis import analyze
from kinematics.batch import batch_deviated, batch_positions
from kinematics.chain import build_chain, end_pose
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


def run(args: argparse.Namespace) -> int:
    """Measure and print."""
    request = build_request(BENCH_SETTINGS)
    settings, robot, inputs = request.settings, request.robot, request.inputs
    chain = build_chain(robot)
    data = chain.new_data()
    rng = np.random.default_rng(0)
    n_big = 1_000_000
    x = inputs.nominal + rng.normal(0.0, 1e-3, (n_big, 9))
    print("augur bench (medians; machine load makes single figures noisy)")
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
    for m in (100_000, 1_000_000):

        def mc(m: int = m) -> object:
            return analyze(robot, inputs, "mc", samples=m, seed=1, chain=chain)

        t_mc = _median_time(mc, 5)
        target = "   (target < 0.3 s)" if m == 1_000_000 else ""
        print(f"  mc {m:>9} trials  {t_mc:9.3f} s    {t_mc / m * 1e9:6.0f} ns/trial{target}")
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
    if args.dashboard:
        from app.dashboard.bench import bench_dashboard

        print("\ndashboard (server side, slider change to every handle updated)")
        for name, seconds in bench_dashboard():
            print(f"  {name:<40} {seconds * 1e3:9.2f} ms   (target median < 50 ms)")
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
