"""The Monte Carlo kernels compiled ahead of time: one extension module per machine, in a cache.

numba's JIT loads its cached machine code quickly, but numba itself costs about 0.5 s of
every process that uses it (its import, its BLAS binding, which imports scipy.linalg, and
its type registries). The kernels the Monte Carlo runs (``kinematics.aot_build``) are
therefore also compiled once into a plain extension module with numba's ahead-of-time
compiler (``numba.pycc``) and the C compiler; a later process imports that module in about
a millisecond and needs neither numba nor scipy. The module's name carries a hash of the
kernels' source, numba's and numpy's versions, the Python build and this machine's CPU
(its model and feature flags, ``cpu_identity``), so any change builds a new one. Its code
is built for that CPU, as numba's JIT builds it: the same results bit for bit, somewhat
faster than for a generic x86-64 (``kinematics.aot_build``), and a machine that shares
the cache folder with another CPU gets a module of its own. It is kept in
``$AUGUR_CACHE_DIR``, else ``$XDG_CACHE_HOME/augur/kernels``, else
``~/.cache/augur/kernels`` (like numba's cache, the only files this package touches).

Where no C compiler exists, or a build failed (the failure is kept next to the module so
that it is not retried on every run), the JIT kernels run instead: the same numba code, so
the same results bit for bit. ``AUGUR_KERNELS=jit`` asks for them.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.machinery
import importlib.util
import os
import shlex
import sys
from pathlib import Path
from types import ModuleType

import numpy as np

from kinematics import jit_cache

ENV_KERNELS = "AUGUR_KERNELS"
ENV_CACHE_DIR = "AUGUR_CACHE_DIR"
# The files whose code ends up in the module (the kernels, the layouts they share, the exports
# and their argument types here).
_SOURCES = (
    "batch.py",
    "batch_full.py",
    "sample_kernels.py",
    "kernel_layout.py",
    "aot_build.py",
    "aot.py",
)
_V, _M, _I = "f8[::1]", "f8[:, ::1]", "i8[::1]"
# Each export's arguments in numba's notation: what the compiled wrappers take without
# checking (a wrong dtype or shape there reads out of bounds), so ``kernels`` checks them.
ARGUMENTS = {
    "positions_chunk": (_V, _M, _V, _M),
    "chunk_with_sums": (_V, _M, _V, _M, _V, _M, _M, _V),
    "add_sums": (_M, _M, _V, _V),
    "summary_kernel": (_M, _V, _V, _V, _M, _V, _V, "f8", _M, _M, _I),
    "full_poses_chunk": (_V, _I, _M, _V, _M, _M, _M, "b1"),
}


def forced_jit() -> bool:
    """Return whether ``AUGUR_KERNELS=jit`` asks for numba's JIT kernels."""
    return os.environ.get(ENV_KERNELS, "").strip().lower() == "jit"


def cache_dir() -> Path:
    """Return the directory of the compiled modules."""
    root = os.environ.get(ENV_CACHE_DIR)
    if root:
        return Path(root)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "augur" / "kernels"


# The /proc/cpuinfo fields that tell a CPU's instruction set apart (x86 and Arm); the rest
# (clock, core numbers) changes from core to core or from one second to the next.
_CPU_FIELDS = frozenset(
    {
        "vendor_id",
        "cpu family",
        "model",
        "model name",
        "stepping",
        "flags",
        "Features",
        "CPU implementer",
        "CPU architecture",
        "CPU variant",
        "CPU part",
        "CPU revision",
    }
)


def cpu_identity_of(cpuinfo: str) -> bytes:
    """Return the fields of ``cpuinfo``'s first processor that name its instruction set."""
    first = cpuinfo.strip().split("\n\n", 1)[0]
    lines = []
    for line in first.splitlines():
        key, _, value = line.partition(":")
        name = key.strip()
        if name in _CPU_FIELDS:
            lines.append(f"{name}: {' '.join(value.split())}")
    return "\n".join(lines).encode()


@functools.cache
def cpu_identity() -> bytes:
    """Return what tells this machine's CPU apart, for code built for it; empty where unknown.

    Read from Linux's ``/proc/cpuinfo`` (0.1 ms; llvmlite's own query costs an 80 ms
    import at every start). Where it cannot be read, the module is built for a generic
    CPU of the architecture (``kinematics.aot_build``).
    """
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return b""
    return cpu_identity_of(text)


@functools.cache
def module_name() -> str:
    """Return the module's name: ``augur_kernels_`` and a hash of all that its code depends on."""
    digest = hashlib.sha256()
    here = Path(__file__).parent
    for name in _SOURCES:
        digest.update((here / name).read_bytes())
    digest.update(numba_version())
    digest.update(f"{np.__version__} {sys.version} {sys.platform}".encode())
    digest.update(cpu_identity())
    return "augur_kernels_" + digest.hexdigest()[:16]


def numba_version() -> bytes:
    """Return what tells the installed numba apart, read without importing it (0.4 s):
    its ``_version.py``, else where it is; nothing where it is missing."""
    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        return b""
    version = Path(spec.origin).with_name("_version.py")
    return version.read_bytes() if version.exists() else spec.origin.encode()


def module_path() -> Path:
    """Return where the compiled module of this source is (or would be) kept."""
    return cache_dir() / (module_name() + importlib.machinery.EXTENSION_SUFFIXES[0])


def _failure_path() -> Path:
    return module_path().with_suffix(".failed.txt")


def _record_failure(exc: BaseException) -> None:
    """Keep why the module could not be built or loaded, where the cache can be written."""
    with contextlib.suppress(OSError):
        _failure_path().write_text(f"{type(exc).__name__}: {exc}\n")


def compiler() -> str | None:
    """Return the path of the C compiler that extension modules are built with, or None."""
    import shutil
    import sysconfig

    command = os.environ.get("CC") or str(sysconfig.get_config_var("CC") or "cc")
    words = shlex.split(command)
    return shutil.which(words[0]) if words else None


def unavailable() -> str | None:
    """Return why the compiled module cannot be used or built here, or None if it can."""
    if forced_jit():
        return f"{ENV_KERNELS}=jit"
    if module_path().exists():
        return None
    failure = _failure_path()
    if failure.exists():
        first = failure.read_text(errors="replace").strip().splitlines() or ["(no message)"]
        return f"building them failed once ({first[0][:120]}; delete {failure} to retry)"
    if compiler() is None:
        return "no C compiler found (set CC or install gcc)"
    return None


def load() -> ModuleType | None:
    """Import the compiled module of this source if it has been built, else return None."""
    if forced_jit():
        return None
    path = module_path()
    if not path.exists():
        return None
    loader = importlib.machinery.ExtensionFileLoader(module_name(), str(path))
    spec = importlib.util.spec_from_loader(loader.name, loader)
    if spec is None:
        return None
    try:
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except ImportError as exc:  # e.g. a library it links to has gone: say so, run the JIT
        _record_failure(exc)
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    with contextlib.suppress(OSError):  # in use: ``prune`` keeps it (a read-only cache: kept)
        os.utime(path)
    return module


def prune(now: float | None = None) -> list[Path]:
    """Delete the cache's modules, failures and records unused for
    ``jit_cache.UNUSED_DAYS``; return them.

    A module counts as used when it was last loaded (``load`` touches it); this source's
    module and failure are kept whatever their age. Another installation that shares the
    folder and still runs its module keeps it by using it; one unused for a month builds
    it again (half a minute) when it next runs.
    """
    keep = {module_path(), _failure_path()}

    def wanted(entry: os.DirEntry[str]) -> bool:
        return (
            entry.name.startswith(("augur_kernels_", "jit_cached_"))
            and Path(entry.path) not in keep
            and entry.is_file(follow_symlinks=False)
        )

    return jit_cache.delete_unused(cache_dir(), wanted, now)


def build() -> Path:
    """Compile the kernels into the cache (numba.pycc and the C compiler); return the file.

    Built in a temporary directory beside the target and moved into place, so that
    processes building at once (test workers) never see half a file. A failure is
    written to a file beside the module, which ``unavailable`` then reports, and raised.
    """
    import tempfile

    from kinematics import aot_build  # numba and its compiler: only here

    target = module_path()
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as tmp:
            built = aot_build.compile_module(module_name(), Path(tmp), target.name)
            os.replace(built, target)
    except Exception as exc:
        _record_failure(exc)
        raise
    prune()
    jit_cache.prune()
    return target
