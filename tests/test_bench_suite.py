"""The suite's bench (``tests/bench_suite.py``): the filed suite it compares with."""

from __future__ import annotations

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
        bench_suite.filed_tree(tmp_path)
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


def test_the_filed_suite_keeps_numbas_cache_beside_its_sources_unless_the_user_chose_one(
    tmp_path: Path,
) -> None:
    from kinematics import jit_cache

    tree = tmp_path / "3c75199"
    # The folder importing today's kinematics set in this process (the baselines do).
    ours = {jit_cache.ENV: str(jit_cache.cache_dir()), "HOME": "/home/lab"}
    assert bench_suite.filed_env(ours, tree) == {"HOME": "/home/lab", "PYTHONPATH": str(tree)}
    mine = {jit_cache.ENV: str(tmp_path / "mine"), "PYTHONPATH": "/elsewhere"}
    assert bench_suite.filed_env(mine, tree) == {
        jit_cache.ENV: str(tmp_path / "mine"),
        "PYTHONPATH": str(tree),
    }
