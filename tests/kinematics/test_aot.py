"""The kernels compiled ahead of time: the JIT's results bit for bit, GIL-free, their fallback.

The module is built once per test run (``kernels.build_ahead_of_time`` in
``tests/conftest.py``); where it cannot be built here (no C compiler) the comparisons are
skipped, saying why, and the fallback tests still run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from kinematics import aot, kernels, montecarlo
from kinematics.analysis import analyze
from kinematics.chain import build_chain, end_pose
from kinematics.inputs import make_inputs
from kinematics.kernel_layout import N_SUMS, SUM_HIGH, SUM_LOW, chain_constants
from kinematics.model import INPUT_NAMES, make_robot

NOMINAL = np.array([0.2, -1.3, 1.2, -1.5, -1.5, 0.4, 0.005, 0.04, 0.012])
STD = np.array([1e-3] * 6 + [1e-5] * 3)


@pytest.fixture(scope="module")
def compiled() -> kernels.MonteCarloKernels:
    module = aot.load()
    if module is None:
        pytest.skip(f"no module compiled ahead of time: {aot.unavailable()}")
    return kernels.aot_kernels(module)


@pytest.fixture(scope="module")
def jit() -> kernels.MonteCarloKernels:
    return kernels.jit_kernels()


@pytest.fixture
def use_kernels(monkeypatch: pytest.MonkeyPatch) -> Iterator[object]:
    """Return ``use(k)``: make the Monte Carlo and its summary pass run kernels ``k``."""

    def use(k: kernels.MonteCarloKernels) -> None:
        monkeypatch.setattr(montecarlo, "_KERNELS", k)
        monkeypatch.setattr(kernels, "monte_carlo", lambda: k)

    yield use


def _chunk(seed: int, n: int = 5000) -> tuple[np.ndarray, ...]:
    robot = make_robot("ur5")
    rng = np.random.default_rng(seed)
    deviations = rng.standard_normal((9, n)) * STD[:, None] * 50.0
    return NOMINAL.copy(), deviations, chain_constants(robot)


def _fresh_sums() -> np.ndarray:
    sums = np.zeros(N_SUMS)
    sums[SUM_LOW : SUM_LOW + 3] = np.inf
    sums[SUM_HIGH : SUM_HIGH + 3] = -np.inf
    return sums


def _chain_outputs(k: kernels.MonteCarloKernels, orient: bool, keep: bool) -> list[np.ndarray]:
    nominal, deviations, c = _chunk(1)
    n = deviations.shape[1]
    ref = np.eye(3)[[1, 2, 0]] if orient else np.zeros((0, 3))
    out, rotvec, sums = np.empty((n, 3)), np.empty((n if keep else 0, 3)), _fresh_sums()
    k.chunk_with_sums(nominal, deviations, c, ref, np.array([0.1, -0.2, 0.3]), out, rotvec, sums)
    positions = np.empty((n, 3))
    k.positions_chunk(nominal, deviations, c, positions)
    added = _fresh_sums()
    k.add_sums(out, rotvec, np.array([0.1, -0.2, 0.3]), added)
    return [out, rotvec, sums, positions, added]


@pytest.mark.parametrize(("orient", "keep"), [(False, False), (True, False), (True, True)])
def test_chain_kernels_equal_the_jit_bit_for_bit(
    compiled: kernels.MonteCarloKernels, jit: kernels.MonteCarloKernels, orient: bool, keep: bool
) -> None:
    for a, b in zip(
        _chain_outputs(compiled, orient, keep), _chain_outputs(jit, orient, keep), strict=True
    ):
        assert a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.parametrize("kind", ["jit", "compiled"])
def test_the_blocks_of_the_chain_give_the_pose_of_one_sample_bit_for_bit(
    request: pytest.FixtureRequest, kind: str
) -> None:
    # ``chunk_with_sums`` runs the chain a DH step at a time over blocks of samples (vector
    # instructions, the series of cos and sin); ``positions_chunk`` one sample at a time.
    # Joint deviations of 0.05 rad: about a third beyond NEAR_RAD, which the blocks hand to
    # the sample at a time; 5000 samples end in a partial block.
    from kinematics.batch import BLOCK, NEAR_RAD

    k = request.getfixturevalue(kind)
    nominal, deviations, c = _chunk(1)
    far = np.abs(deviations[:6]).max(axis=0) > NEAR_RAD
    assert 0.1 < far.mean() < 0.9 and deviations.shape[1] % BLOCK
    outputs = _chain_outputs(k, orient=True, keep=True)
    out, rotvec, positions = outputs[0], outputs[1], outputs[3]
    assert np.array_equal(out, positions)
    # The rotation vectors too: the blocks' series against ``_rotvec`` a sample at a time.
    from kinematics.batch import _nominal_trig, _pose_one, _rotvec

    trig, ref = _nominal_trig(nominal, c), np.eye(3)[[1, 2, 0]]
    for s in range(0, deviations.shape[1], 7):
        pose = _pose_one(nominal, deviations, s, c, trig)
        assert np.array_equal(rotvec[s], _rotvec(*pose[3:], ref))
    # Against the kernels' reference, pinocchio's chain: the series costs no accuracy.
    robot = make_robot("ur5")
    chain = build_chain(robot)
    data = chain.new_data()
    for s in (*np.flatnonzero(far)[:5], *np.flatnonzero(~far)[:5]):
        ref = end_pose(chain, data, nominal + deviations[:, s])[1]
        np.testing.assert_allclose(out[s], ref, rtol=0, atol=1e-12)


def _summary_outputs(k: kernels.MonteCarloKernels) -> list[np.ndarray]:
    values = np.random.default_rng(2).standard_normal((20_000, 3)) * [1.0, 2.0, 0.5]
    counts, pools, sizes = np.zeros((3, 41)), np.zeros((7, 3000)), np.zeros(7, np.int64)
    low = values.min(axis=0)
    width = (values.max(axis=0) - low) / 41
    whiten = np.diag([1.0, 0.5, 2.0])
    cuts = (np.array([-1.5, -3.0, -0.8]), np.array([1.5, 3.0, 0.8]))
    k.summary_kernel(values, low, width, np.zeros(3), whiten, *cuts, 7.8, counts, pools, sizes)
    return [counts, pools, sizes]


def test_summary_kernel_equals_the_jit_bit_for_bit(
    compiled: kernels.MonteCarloKernels, jit: kernels.MonteCarloKernels
) -> None:
    a, b = _summary_outputs(compiled), _summary_outputs(jit)
    assert a[2].tolist() == b[2].tolist() and a[2].max() > 100  # pools well filled
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_monte_carlo_and_its_statistics_equal_the_jit(
    compiled: kernels.MonteCarloKernels,
    jit: kernels.MonteCarloKernels,
    use_kernels: object,
) -> None:
    robot = make_robot("ur5")
    chain = build_chain(robot)
    rot0, _ = end_pose(chain, chain.new_data(), NOMINAL)
    inputs = make_inputs(NOMINAL, STD)
    runs = []
    for k in (compiled, jit):
        use_kernels(k)  # type: ignore[operator]
        draws = [montecarlo.draw(robot, inputs, 150_001, 9, rot0, threads=t) for t in (1, 2, 7)]
        result = analyze(robot, inputs, "mc", samples=150_001, seed=9, chain=chain)
        runs.append((draws, result))
    (aot_draws, aot_result), (jit_draws, jit_result) = runs
    for a in aot_draws + jit_draws:  # every thread count, both kernels: one sample
        assert np.array_equal(a.positions_m, jit_draws[0].positions_m)
        assert np.array_equal(a.sums.s4, jit_draws[0].sums.s4)
        assert np.array_equal(a.orientation_sums, jit_draws[0].orientation_sums)  # type: ignore[arg-type]
    for field in ("mean_m", "covariance_m2", "coverage_interval_95_m", "shortest_interval_95_m"):
        assert np.array_equal(getattr(aot_result, field), getattr(jit_result, field)), field
    assert aot_result.ellipsoid_95.k == jit_result.ellipsoid_95.k
    for a, b in zip(aot_result.pdfs, jit_result.pdfs, strict=True):
        assert np.array_equal(a.density_per_m, b.density_per_m)


def test_the_full_model_equals_the_jit(
    compiled: kernels.MonteCarloKernels,
    jit: kernels.MonteCarloKernels,
    use_kernels: object,
) -> None:
    # Inputs beyond the pose (here d2, a3, dT): the full model's kernel, also compiled.
    robot = make_robot("ur5")
    chain = build_chain(robot)
    rot0, _ = end_pose(chain, chain.new_data(), NOMINAL)
    names = (*INPUT_NAMES, "d2", "a3", "dT")
    inputs = make_inputs(
        np.concatenate([NOMINAL, [0.0, 0.0, 0.0]]),
        np.concatenate([STD, [1e-4, 1e-4, 0.5]]),
        names=names,
    )
    assert inputs.extended
    runs = []
    for k in (compiled, jit):
        use_kernels(k)  # type: ignore[operator]
        runs.append(montecarlo.draw(robot, inputs, 70_000, 2, rot0, keep_rotvec=True))
    assert np.array_equal(runs[0].positions_m, runs[1].positions_m)
    assert np.array_equal(runs[0].rotvec_rad, runs[1].rotvec_rad)  # type: ignore[arg-type]
    assert np.array_equal(runs[0].sums.s2, runs[1].sums.s2)


def test_the_compiled_kernels_release_the_gil(compiled: kernels.MonteCarloKernels) -> None:
    # With a long switch interval a thread holding the GIL keeps it until it ends: the main
    # thread would count nothing while the kernel runs. Released, it counts all along.
    nominal, deviations, c = _chunk(3, 1 << 20)
    out = np.empty((deviations.shape[1], 3))
    started, done = threading.Event(), threading.Event()

    def run() -> None:
        started.set()
        compiled.positions_chunk(nominal, deviations, c, out)
        done.set()

    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.5)
    try:
        thread = threading.Thread(target=run)
        thread.start()
        started.wait()
        count = 0
        while not done.is_set():
            count += 1
        thread.join()
    finally:
        sys.setswitchinterval(interval)
    assert count > 10_000


@pytest.mark.parametrize(
    ("index", "bad"),
    [
        (3, np.empty((3, 5000)).T),  # (n, 3) but column-major
        (0, NOMINAL.astype(np.float32)),  # the compiled wrapper would read 8-byte floats
        (2, np.zeros((51, 1))),  # a matrix where a vector goes
    ],
)
def test_a_kernel_refuses_what_its_signature_does_not_take(
    compiled: kernels.MonteCarloKernels, index: int, bad: np.ndarray
) -> None:
    args: list[object] = [*_chunk(4), np.empty((5000, 3))]
    args[index] = bad
    with pytest.raises(TypeError, match=f"positions_chunk: argument {index} must be a C-contig"):
        compiled.positions_chunk(*args)


def test_a_module_that_does_not_load_is_reported_and_the_jit_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(aot.ENV_CACHE_DIR, str(tmp_path))
    aot.module_path().write_bytes(b"not a shared library")
    assert aot.load() is None
    reason = aot.unavailable()
    assert reason is not None and "ImportError" in reason and "delete" in reason
    assert not aot.module_path().exists()


def test_no_compiler_and_forced_jit_are_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(aot.ENV_CACHE_DIR, str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    assert aot.compiler() is None
    assert aot.unavailable() == "no C compiler found (set CC or install gcc)"
    monkeypatch.setenv(aot.ENV_KERNELS, "jit")
    assert aot.unavailable() == "AUGUR_KERNELS=jit" and aot.load() is None


def test_cached_asks_only_about_the_kernels_that_run_as_numba_s(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # numba's index, as ``cached()`` reads it without a warm-up's record. Where the
    # compiled module runs, the Monte Carlo never calls the JIT twins of its
    # kernels, so no warm-up compiles them and their cache says nothing about what a run
    # will compile. Asking about them kept ``cached()`` False for good on a machine whose
    # module was built (a fresh checkout, warmed: checked by hand), and every ``augur
    # serve`` then warmed up before printing its address.
    by_name = {k.__name__: k for k in kernels.dispatchers()}  # type: ignore[attr-defined]
    replaced = set(kernels.REPLACED_BY_MODULE)
    assert replaced <= set(by_name)
    # The module's exports, but the full model's kernel, which runs as numba's elsewhere.
    assert {n.lstrip("_") for n in replaced} == set(aot.ARGUMENTS) - {"full_poses_chunk"}
    assert kernels._in_numba_cache()  # the session warmed every kernel
    for name in replaced:  # as on a machine that never ran the JIT Monte Carlo
        monkeypatch.setattr(by_name[name]._cache._cache_file, "_load_index", lambda: {})
    module_runs = aot.unavailable() is None and aot.module_path().exists()
    assert kernels._in_numba_cache() is module_runs
    monkeypatch.setenv(aot.ENV_KERNELS, "jit")  # the JIT Monte Carlo: the twins would run
    assert not kernels._in_numba_cache()
    monkeypatch.delenv(aot.ENV_KERNELS)
    monkeypatch.setattr(by_name["full_poses_chunk"]._cache._cache_file, "_load_index", dict)
    assert not kernels._in_numba_cache()  # any other kernel is still asked about


def test_a_warm_up_s_record_answers_cached_without_numba(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # numba costs about 0.35 s of CPU to import, which ``augur serve`` paid before its
    # address only to read numba's index. The record is left where every kernel was found
    # in numba's cache (the session warmed them all), for the JIT configuration here (a
    # cache folder of its own, where no compiled module is).
    monkeypatch.setenv(aot.ENV_CACHE_DIR, str(tmp_path))
    record = kernels.warmed_record()
    assert record.parent == tmp_path and not record.exists()
    assert kernels.record_warmed() and record.exists()
    code = (
        "import sys\nfrom kinematics import kernels\n"
        "print('CACHED', kernels.cached(), 'numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert "CACHED True False" in out, out
    # Where a kernel is missing from numba's cache, no record is left (nor taken: it is
    # named by the kernel files' size and time, which a change of a kernel changes).
    record.unlink()
    monkeypatch.setattr(kernels, "_in_numba_cache", lambda: False)
    assert not kernels.record_warmed() and not record.exists()
    assert not kernels.cached()
    monkeypatch.setattr(aot, "unavailable", lambda: None)
    monkeypatch.setattr(aot, "module_path", lambda: tmp_path / "a-module.so")
    (tmp_path / "a-module.so").write_bytes(b"")
    assert kernels.warmed_record() != record  # the module runs: other kernels are asked


def test_the_record_of_a_jit_only_process_is_named_from_any_process(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The test session's start asks, from a process where the compiled module may run,
    # for the record that a JIT-only process (AUGUR_KERNELS=jit) leaves.
    asked_from_here = kernels.warmed_record(module_runs=False)
    monkeypatch.setenv(aot.ENV_KERNELS, "jit")
    assert kernels.warmed_record() == asked_from_here
    assert kernels.warmed_record(module_runs=True) != asked_from_here


def test_the_module_name_follows_the_kernel_source() -> None:
    # A kernel edited is a new module, never the old machine code under a new source.
    name = aot.module_name()
    assert name.startswith("augur_kernels_") and len(name) == len("augur_kernels_") + 16
    assert aot.module_path().name.startswith(name)


# Two processors of one x86 machine as /proc/cpuinfo lists them (abridged), the second
# at another clock.
CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC
stepping\t: 1
cpu MHz\t\t: 2445.406
core id\t\t: 0
flags\t\t: fpu sse2 avx avx2 fma
bogomips\t: 4890.81

processor\t: 1
vendor_id\t: AuthenticAMD
cpu MHz\t\t: 3100.000
core id\t\t: 1
flags\t\t: fpu sse2 avx avx2 fma
"""


def test_the_cpu_is_named_by_its_model_and_flags_not_its_clock() -> None:
    identity = aot.cpu_identity_of(CPUINFO)
    assert identity == (
        b"vendor_id: AuthenticAMD\ncpu family: 25\nmodel: 1\nmodel name: AMD EPYC\n"
        b"stepping: 1\nflags: fpu sse2 avx avx2 fma"
    )
    assert aot.cpu_identity_of(CPUINFO.replace("2445.406", "1800.000")) == identity
    assert aot.cpu_identity_of(CPUINFO.replace(" avx2", "", 1)) != identity  # a hidden feature
    arm = "processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t: fp asimd\nCPU part\t: 0xd0c\n"
    assert aot.cpu_identity_of(arm) == b"Features: fp asimd\nCPU part: 0xd0c"


def test_another_cpu_sharing_the_cache_gets_a_module_of_its_own(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    names = []
    for identity in (b"flags: sse2 avx2", b"flags: sse2"):
        monkeypatch.setattr(aot, "cpu_identity", lambda identity=identity: identity)
        aot.module_name.cache_clear()
        names.append(aot.module_name())
    monkeypatch.undo()
    aot.module_name.cache_clear()  # this machine's name again for the tests after
    assert names[0] != names[1]


def test_the_module_is_built_for_this_cpu_as_the_jit_is(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    import llvmlite.binding as llvm
    from numba.core.codegen import AOTCPUCodegen, get_host_cpu_features

    from kinematics import aot_build

    if aot.cpu_identity():
        assert aot_build.target() == (llvm.get_host_cpu_name(), get_host_cpu_features())
    monkeypatch.setattr(aot, "cpu_identity", lambda: b"")
    assert aot_build.target() == ("", "")  # unknown CPU: generic code, which any CPU runs
    # The features reach numba's ahead-of-time code generator only while a module builds.
    original = AOTCPUCodegen._customize_tm_features
    with aot_build._aot_features("+avx2") as given:
        assert given and AOTCPUCodegen._customize_tm_features(None) == "+avx2"  # type: ignore[arg-type]
    assert AOTCPUCodegen._customize_tm_features is original
    # A numba whose code generator picks them elsewhere: told, so the build goes generic.
    monkeypatch.delattr(AOTCPUCodegen, "_customize_tm_features")
    with aot_build._aot_features("+avx2") as given:
        assert not given


def test_a_new_build_deletes_what_went_unused_for_a_month(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from kinematics import aot_build, jit_cache

    folder = tmp_path / "kernels"
    folder.mkdir()
    monkeypatch.setenv(aot.ENV_CACHE_DIR, str(folder))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(jit_cache.ENV, raising=False)
    stale = [
        folder / "augur_kernels_0123456789abcdef.cpython-311-x86_64-linux-gnu.so",
        folder / "augur_kernels_0123456789abcdef.failed.txt",
        folder / "jit_cached_0123456789abcdef",
        tmp_path / "augur" / "numba" / ("0" * 16),  # numba's folder of an older source
    ]
    used = folder / "augur_kernels_fedcba9876543210.cpython-311-x86_64-linux-gnu.so"
    unrelated = folder / "notes.txt"
    stale[-1].mkdir(parents=True)
    for path in [*stale[:-1], used, unrelated]:
        path.write_bytes(b"x")
    old = time.time() - jit_cache.UNUSED_DAYS * 86400.0 - 60.0
    for path in [*stale, unrelated]:
        os.utime(path, (old, old))

    def compile_module(name: str, directory: Path, file_name: str) -> Path:
        (directory / file_name).write_bytes(b"built")  # what the compiler leaves, fast
        return directory / file_name

    monkeypatch.setattr(aot_build, "compile_module", compile_module)
    assert aot.build().read_bytes() == b"built"
    assert [path.exists() for path in stale] == [False] * len(stale)
    assert used.exists() and unrelated.exists()
    # A build's own module is kept whatever its time says.
    os.utime(aot.module_path(), (old, old))
    assert aot.prune() == [] and aot.module_path().exists()


def test_loading_the_module_marks_it_used() -> None:
    path = aot.module_path()
    if not path.exists():
        pytest.skip(f"no module compiled ahead of time: {aot.unavailable()}")
    before = path.stat().st_mtime
    os.utime(path, (before - 3600.0, before - 3600.0))
    assert aot.load() is not None
    assert path.stat().st_mtime > time.time() - 60.0


def test_an_mc_analysis_imports_neither_numba_nor_scipy() -> None:
    if aot.load() is None:
        pytest.skip(f"no module compiled ahead of time: {aot.unavailable()}")
    code = (
        "from app.cli import main\n"
        "main(['analyze', '--method', 'mc', '--samples', '20000', '--seed', '1', '--json'])\n"
        "import sys; print('MODULES', *sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    loaded = set(out.split("MODULES")[-1].split())
    assert "kinematics.montecarlo" in loaded and "pinocchio" in loaded
    assert not {m for m in loaded if m.split(".")[0] in ("numba", "scipy", "llvmlite")}
