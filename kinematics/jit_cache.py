"""numba's cache of augur's kernels, in a folder named by the state of every kinematics file.

numba keeps a kernel's machine code for as long as the file that defines the kernel keeps
its size and time. A kernel also holds what it inlines from other files: after a change
to those alone (``batch._rotvec``, inlined into ``batch_full``'s kernel), numba loaded the
old machine code, and numba.pycc built the module compiled ahead of time from it too. The
folder's name hashes the name, size and time of every ``kinematics/*.py`` (and the Python
build), so that any change there starts an empty cache: one compile, then loads again.

It is ``$XDG_CACHE_HOME/augur/numba/<key>`` (else ``~/.cache/augur/numba/<key>``), set as
``NUMBA_CACHE_DIR`` when the package is imported, before numba reads it. A
``NUMBA_CACHE_DIR`` of the user's own is left alone (numba's own rules then apply).

A kernel missing from the cache compiles on its first call, for a fraction of a second
to half a minute; ``noting_compiles`` tells a command when that happens, so that it can
say so rather than seem to hang.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

ENV = "NUMBA_CACHE_DIR"
_HERE = Path(__file__).parent


def key() -> str:
    """Return a hash of every kinematics source file's name, size and time, and Python's.

    Two 32-bit checksums (zlib's; hashlib would load OpenSSL, 5 ms of every start): a
    name for a folder, not a defence against forgery.
    """
    with os.scandir(_HERE) as entries:
        files = sorted((e.name, e.stat()) for e in entries if e.name.endswith(".py"))
    text = f"{_HERE} {sys.version}\n" + "".join(
        f"{name} {stat.st_size} {stat.st_mtime_ns}\n" for name, stat in files
    )
    data = text.encode()
    return f"{zlib.crc32(data):08x}{zlib.adler32(data):08x}"


def cache_dir() -> Path:
    """Return the folder of numba's cache for the kinematics files as they are now."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "augur" / "numba" / key()


def cache_dir_in_use() -> str:
    """Return the folder numba caches into: the user's ``NUMBA_CACHE_DIR``, else ``cache_dir()``."""
    return os.environ.get(ENV) or str(cache_dir())


def configure() -> None:
    """Point numba's cache at ``cache_dir()`` unless the user chose one (``NUMBA_CACHE_DIR``)."""
    if os.environ.get(ENV):
        return
    folder = cache_dir()
    path = str(folder)
    os.environ[ENV] = path  # read by numba at its import; inherited by child processes
    with contextlib.suppress(OSError):  # in use: ``prune`` keeps it
        os.utime(folder)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba imported before this package: its kernels not yet made
        config.CACHE_DIR = path  # type: ignore[attr-defined]


# What augur keeps in its caches (numba's folders here, the compiled modules and records of
# ``kinematics.aot``) and has not used this long is deleted when a new module compiled
# ahead of time is built (``kinematics.aot.build``): every install or edit of the
# kinematics starts a numba folder of 0.5-2 MB, every change of the kernels, numba,
# numpy, Python or the CPU a module of 0.8 MB.
UNUSED_DAYS = 30
_KEY_LENGTH = 16


def delete_unused(
    folder: Path, wanted: Callable[[os.DirEntry[str]], bool], now: float | None = None
) -> list[Path]:
    """Delete the entries of ``folder`` that ``wanted`` picks and that went unused (their
    time) for ``UNUSED_DAYS``, a folder with what it holds; return them.

    What cannot be read or deleted is left (another process may be deleting it too).
    """
    import shutil  # 5 ms: only here, not at every import of the package

    limit = (time.time() if now is None else now) - UNUSED_DAYS * 86400.0
    removed = []
    with contextlib.suppress(OSError), os.scandir(folder) as entries:
        for entry in entries:
            with contextlib.suppress(OSError):
                if not wanted(entry) or entry.stat(follow_symlinks=False).st_mtime >= limit:
                    continue
                if entry.is_dir(follow_symlinks=False):
                    shutil.rmtree(entry.path)
                else:
                    os.unlink(entry.path)
                removed.append(Path(entry.path))
    return removed


def prune(now: float | None = None) -> list[Path]:
    """Delete the key folders beside ``cache_dir()`` unused for ``UNUSED_DAYS``; return them.

    A folder counts as used when a process last pointed numba at it (``configure`` touches
    it); the current one is kept whatever its age. Only folders with names of the key's
    form are looked at.
    """
    current = cache_dir()

    def wanted(entry: os.DirEntry[str]) -> bool:
        name = entry.name
        return (
            len(name) == _KEY_LENGTH
            and not name.strip("0123456789abcdef")
            and name != current.name
            and entry.is_dir(follow_symlinks=False)
        )

    return delete_unused(current.parent, wanted, now)


# The blocks of ``noting_compiles`` now open, each a function of the kernel's name, and
# numba's listener that calls them (registered once, when numba has loaded, under the lock).
_NOTES: list[Callable[[str], None]] = []
_REGISTERING = threading.Lock()
_listener: object | None = None


@contextlib.contextmanager
def noting_compiles(note: Callable[[str], None]) -> Iterator[None]:
    """Within the block, call ``note(kernel)`` as numba starts to compile one of augur's
    kernels, in whichever thread (the kernels it calls may follow).

    Only a compile: a kernel found in numba's cache is loaded, and numba tells nobody of
    that. ``kernel`` is its module (less ``kinematics.``) and name, e.g.
    ``plan_kernels.jacobian_serial``. numba need not be loaded yet: the kernel modules
    call ``numba_loaded`` when they have imported it.
    """
    _NOTES.append(note)
    if "numba" in sys.modules:
        numba_loaded()
    try:
        yield
    finally:
        _NOTES.remove(note)


def numba_loaded() -> None:
    """Register, once a process, numba's listener of its compiles (``noting_compiles``)."""
    global _listener
    with _REGISTERING:
        if _listener is not None:
            return
        from numba.core import event

        class Compiles(event.Listener):  # type: ignore[misc]
            def on_start(self, ev: event.Event) -> None:
                function = getattr(ev.data.get("dispatcher"), "py_func", None)
                module = getattr(function, "__module__", "") or ""
                if function is None or not module.startswith("kinematics.") or not _NOTES:
                    return  # another package's kernel, or nobody to tell
                kernel = f"{module.removeprefix('kinematics.')}.{function.__qualname__}"
                for note in list(_NOTES):
                    note(kernel)

            def on_end(self, ev: event.Event) -> None:
                pass

        _listener = Compiles()
        event.register("numba:compile", _listener)
