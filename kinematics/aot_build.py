"""Build the extension module of the Monte Carlo kernels with numba's ahead-of-time compiler.

Imported only to build (``kinematics.aot.build``). Each export calls the very numba
function the JIT runs (``kinematics.batch``, ``kinematics.batch_full``,
``kinematics.sample_kernels``), so both give the same results bit for bit
(``tests/kinematics/test_aot.py``): no fast-math, and code for this machine's CPU, its
model and its features as the JIT reads them (``target``). A 1e6-trial Monte Carlo
(``analyze``, the bench's pose, medians of 7) took 0.13-0.17 s instead of 0.15-0.20 s
built for a generic x86-64, six runs of each in turns (AMD EPYC, 2 cores, 2026-12-21).
The module's name carries the CPU's identity (``aot.cpu_identity``), so another CPU
sharing the cache folder builds its own.

numba.pycc's Python wrappers hold the GIL during the call, while the Monte Carlo runs its
chunks on worker threads. Each export therefore releases the GIL itself around the kernel,
what ``nogil=True`` does in numba's JIT wrapper: ``PyEval_SaveThread`` and
``PyEval_RestoreThread`` of the C API, called as external functions. The kernels touch no
Python object; a numba exception inside is caught before the GIL is taken back and
returned as status 1 (``kinematics.kernels`` raises it as an error).

numba.pycc is deprecated upstream; when it goes, ``build`` fails, the failure is reported
in one line and the JIT kernels run instead.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from numba import types

from kinematics import aot, batch, batch_full, sample_kernels

# The C API's GIL release and re-acquisition, as numba external functions (called by symbol).
_save_thread: Any = types.ExternalFunction("PyEval_SaveThread", types.voidptr())
_restore_thread: Any = types.ExternalFunction("PyEval_RestoreThread", types.void(types.voidptr))

# Export name -> signature: a status (int64) for the kernel's arguments.
SIGNATURES = {name: f"i8({', '.join(args)})" for name, args in aot.ARGUMENTS.items()}

_positions_chunk = batch.positions_chunk
_chunk_with_sums = batch.chunk_with_sums
_add_sums = batch.add_sums
_summary_kernel = sample_kernels._summary_kernel
_full_poses_chunk = batch_full.full_poses_chunk


def positions_chunk(nominal, deviations, c, out):  # type: ignore[no-untyped-def]
    state = _save_thread()
    failed = 0
    try:
        _positions_chunk(nominal, deviations, c, out)
    except Exception:  # status 1, raised by the caller once the GIL is back
        failed = 1
    _restore_thread(state)
    return failed


def chunk_with_sums(nominal, deviations, c, ref, origin, out, rotvec, sums):  # type: ignore[no-untyped-def]
    state = _save_thread()
    failed = 0
    try:
        _chunk_with_sums(nominal, deviations, c, ref, origin, out, rotvec, sums)
    except Exception:
        failed = 1
    _restore_thread(state)
    return failed


def add_sums(positions, rotvec, origin, sums):  # type: ignore[no-untyped-def]
    state = _save_thread()
    failed = 0
    try:
        _add_sums(positions, rotvec, origin, sums)
    except Exception:
        failed = 1
    _restore_thread(state)
    return failed


def summary_kernel(  # type: ignore[no-untyped-def]
    values, low, width, center, whiten, cut_low, cut_high, cut_d2, counts, pools, sizes
):
    state = _save_thread()
    failed = 0
    try:
        _summary_kernel(
            values, low, width, center, whiten, cut_low, cut_high, cut_d2, counts, pools, sizes
        )
    except Exception:
        failed = 1
    _restore_thread(state)
    return failed


def full_poses_chunk(base, rows, deviations, c, ref, out, rotvec, with_rotation):  # type: ignore[no-untyped-def]
    state = _save_thread()
    failed = 0
    try:
        _full_poses_chunk(base, rows, deviations, c, ref, out, rotvec, with_rotation)
    except Exception:
        failed = 1
    _restore_thread(state)
    return failed


_EXPORTS = {
    "positions_chunk": positions_chunk,
    "chunk_with_sums": chunk_with_sums,
    "add_sums": add_sums,
    "summary_kernel": summary_kernel,
    "full_poses_chunk": full_poses_chunk,
}


def target() -> tuple[str, str]:
    """Return the CPU model and the features the module's code is built for.

    This machine's, as numba's JIT reads them (llvmlite's host CPU name and features),
    where ``aot.cpu_identity`` can tell this CPU apart in the module's name; else
    ``("", "")``: a generic CPU of the architecture, which any CPU sharing the cache runs.
    """
    if not aot.cpu_identity():
        return "", ""
    import llvmlite.binding as llvm
    from numba.core import config
    from numba.core.codegen import get_host_cpu_features

    # numba's own overrides (NUMBA_CPU_NAME, NUMBA_CPU_FEATURES), as its JIT reads them.
    name = getattr(config, "CPU_NAME", None) or llvm.get_host_cpu_name()
    return str(name), str(getattr(config, "CPU_FEATURES", None) or get_host_cpu_features())


@contextmanager
def _aot_features(features: str) -> Iterator[bool]:
    """Give numba's ahead-of-time code generator ``features`` while the module is built.

    numba.pycc takes a CPU model (``CC.target_cpu``) but no features: its code generator
    then takes every feature of that model. A virtual machine may hide some of them (e.g.
    AVX-512 of a server CPU), and code using one would stop at its first instruction; the
    features this CPU reports are what numba's JIT builds for. Yields whether they could
    be given: False where numba's code generator no longer has the method that picks
    them (a later numba), and the module is then built for a generic CPU.
    """
    from numba.core import codegen

    aot_codegen = getattr(codegen, "AOTCPUCodegen", None)
    original = getattr(aot_codegen, "_customize_tm_features", None)
    if aot_codegen is None or original is None:
        yield False
        return
    aot_codegen._customize_tm_features = lambda self: features
    try:
        yield True
    finally:
        aot_codegen._customize_tm_features = original


def compile_module(name: str, directory: Path, file_name: str) -> Path:
    """Compile the exports into extension module ``name`` as ``directory / file_name``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's own deprecation notice
        from numba.pycc import CC

    cc = CC(name)
    cc.output_dir = str(directory)
    cc.output_file = file_name
    cpu, features = target()
    for export, signature in SIGNATURES.items():
        cc.export(export, signature)(_EXPORTS[export])
    with _aot_features(features) as given:
        cc.target_cpu = cpu if given else ""  # a model without its features: generic code
        cc.compile()
    return directory / file_name
