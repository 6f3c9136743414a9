"""The suite's bench (``tests/bench_suite.py``): the filed suite it compares with."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import pytest

from tests import bench_suite


def test_a_cold_copy_leaves_out_numbas_cache_and_each_call_makes_a_new_one(tmp_path: Path) -> None:
    tree = tmp_path / "3c75199"
    cache = tree / "kinematics" / "__pycache__"
    cache.mkdir(parents=True)
    for name in (
        "batch.py",
        "__pycache__/batch.cpython-311.pyc",
        "__pycache__/batch.k-1.py311.nbi",
        "__pycache__/batch.k-1.py311.1.nbc",
    ):
        (tree / "kinematics" / name).write_text("x")
    (tree / ".warmed").touch()
    copies = bench_suite.cold_copies(tree, tmp_path / "cold")
    first, second = copies(), copies()
    assert first != second
    for copy in (first, second):
        files = sorted(str(p.relative_to(copy)) for p in copy.rglob("*") if p.is_file())
        assert files == ["kinematics/__pycache__/batch.cpython-311.pyc", "kinematics/batch.py"]


def test_a_missing_filed_commit_is_a_message_naming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(bench_suite, "FILED_COMMIT", "0" * 40)
    with pytest.raises(RuntimeError, match=f"no commit {'0' * 40} to compare with"):
        bench_suite.filed_tree(tmp_path, {})
    assert not (tmp_path / "augur").exists()


def test_a_failed_filed_run_gives_no_ratio_and_names_the_failures(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def failing(env: object, tree: Path) -> tuple[float, str]:
        raise RuntimeError("the suite failed:\nFAILED tests/a.py::t - boom\n1 failed in 3s")

    monkeypatch.setattr(bench_suite, "run_suite", failing)
    assert bench_suite.run_filed({}, lambda: tmp_path) is None
    assert "FAILED tests/a.py::t - boom" in capsys.readouterr().out
    assert bench_suite.run_filed({}, None) is None


def test_every_suite_runs_in_the_environment_the_bench_started_in(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The baselines import today's kinematics, which names numba's folder for today's
    # sources in os.environ (jit_cache.configure): no suite may inherit it, the filed one
    # above all (it compiled into it at its first "warm" run after each change).
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("AUGUR_BENCH_TEST_MARK", "caller")

    def a_baseline() -> float:
        os.environ["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-of-today")
        return 1.0

    runs: list[tuple[str, dict[str, str]]] = []

    def run_suite(env: Mapping[str, str], tree: Path = bench_suite.REPO) -> tuple[float, str]:
        runs.append(("today" if tree == bench_suite.REPO else "filed", dict(env)))
        return 1.0, "1 passed"

    filed = tmp_path / "3c75199"
    filed.mkdir()
    monkeypatch.setattr(bench_suite, "reference_s", a_baseline)
    monkeypatch.setattr(bench_suite, "import_s", a_baseline)
    monkeypatch.setattr(bench_suite, "caches_warm", lambda: True)
    monkeypatch.setattr(bench_suite, "run_suite", run_suite)
    monkeypatch.setattr(bench_suite, "filed_tree", lambda home, env: filed)
    assert bench_suite.main(["--cold"]) == 0
    assert [kind for kind, _ in runs] == ["filed", "today", "filed"] * 2
    for _, env in runs:
        assert "NUMBA_CACHE_DIR" not in env and env["AUGUR_BENCH_TEST_MARK"] == "caller"
    # The cold runs: the caller's environment with every cache in an empty folder.
    assert len({env["XDG_CACHE_HOME"] for _, env in runs[3:]}) == 1
    assert all(env.get("XDG_CACHE_HOME") != runs[3][1]["XDG_CACHE_HOME"] for _, env in runs[:3])
