"""numba's cache folder: named by every kinematics file, so that no kernel outlives a change."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kinematics import jit_cache

REPO = Path(__file__).resolve().parents[2]


def test_the_key_follows_every_source_file_and_only_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A copy of the package's sources: touching one file (as an edit or a pull does, the
    # kernels' own or one they inline from) gives another key, other files do not.
    for source in Path(jit_cache.__file__).parent.glob("*.py"):
        shutil.copy2(source, tmp_path / source.name)
    monkeypatch.setattr(jit_cache, "_HERE", tmp_path)
    first = jit_cache.key()
    assert first == jit_cache.key() and len(first) == 16
    (tmp_path / "notes.txt").write_text("not a source file")
    assert jit_cache.key() == first
    stat = (tmp_path / "batch.py").stat()
    os.utime(tmp_path / "batch.py", ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))
    touched = jit_cache.key()
    assert touched != first
    (tmp_path / "extra.py").write_text("")
    assert jit_cache.key() not in (first, touched)


def test_numba_s_cache_goes_to_the_keyed_folder_unless_the_user_chose_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(jit_cache.ENV, raising=False)
    jit_cache.configure()
    expected = tmp_path / "augur" / "numba" / jit_cache.key()
    assert os.environ[jit_cache.ENV] == str(expected) == str(jit_cache.cache_dir())
    monkeypatch.setenv(jit_cache.ENV, str(tmp_path / "mine"))
    jit_cache.configure()
    assert os.environ[jit_cache.ENV] == str(tmp_path / "mine")


def test_a_fresh_process_compiles_its_kernels_into_that_folder(tmp_path: Path) -> None:
    # numba, imported after the package, reads the variable: a kernel's cache files land
    # in the keyed folder (numba mirrors the source's path below it).
    env = {k: v for k, v in os.environ.items() if k != jit_cache.ENV}
    env.update(XDG_CACHE_HOME=str(tmp_path), PYTHONPATH=str(REPO), AUGUR_KERNELS="jit")
    script = (
        "import numpy as np\n"
        "from kinematics import batch, jit_cache\n"
        "trig = batch._nominal_trig(np.zeros(9), np.zeros(51))\n"
        "print(jit_cache.cache_dir())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    folder = Path(out.stdout.strip())
    assert folder.parent == tmp_path / "augur" / "numba"
    assert any(p.name.startswith("batch._nominal_trig") for p in folder.rglob("*.nbi"))


def test_key_folders_unused_for_a_month_are_deleted_and_the_current_one_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(jit_cache.ENV, raising=False)
    monkeypatch.setitem(sys.modules, "numba.core.config", None)  # this process's numba stays
    current = jit_cache.cache_dir()
    root = current.parent
    old, recent, other = root / ("0" * 16), root / ("a" * 16), root / "my-notes-00000"
    for folder in (current, old, recent, other):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "kernel.nbi").write_bytes(b"index")
    now = time.time()
    month = jit_cache.UNUSED_DAYS * 86400.0
    for folder in (current, old, other):
        os.utime(folder, (now - month - 60.0, now - month - 60.0))
    os.utime(recent, (now - month + 3600.0, now - month + 3600.0))
    assert jit_cache.prune(now) == [old]
    assert not old.exists() and current.exists() and recent.exists() and other.exists()
    # Pointing numba at the current folder marks it used.
    jit_cache.configure()
    assert current.stat().st_mtime > now - 60.0
