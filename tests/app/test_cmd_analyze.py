"""``augur analyze`` as a user runs it: flags, JSON, the readable table, errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from app.cli import main

PAPER = ["--stage-mm", "25,25,25", "--joint-sigma-deg", "0.1,0,0,0,0,0", "--stage-sigma-um", "0"]


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["analyze", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("method", ["lotus", "mc", "linear"])
def test_reproduces_paper_table2(capsys: pytest.CaptureFixture[str], method: str) -> None:
    out = run_json(capsys, *PAPER, "--method", method, "--samples", "100000", "--seed", "1")
    assert out["method"] == method and out["robot"] == "ur5"
    # Paper Table 2: std (3.7784e-4, 0.0014, ~0); MC adds sqrt(1/(2M)) = 0.2 % x 4.
    assert out["std_m"][0] == pytest.approx(3.7784e-4, rel=2e-4 if method != "mc" else 1e-2)
    assert out["std_m"][1] == pytest.approx(0.0014, abs=0.5e-4)
    assert out["skewness"][2] is None and out["excess_kurtosis"][2] is None
    assert out["mean_m"][1] == pytest.approx(-0.2165, abs=0.5e-4 + 2e-6)


def test_json_has_every_documented_field(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(
        capsys,
        "--joints-deg",
        "10,-80,60,-30,70,20",
        "--stage-mm",
        "10,20,30",
        "--method",
        "linear",
        "--validate",
        "--samples",
        "20000",
        "--seed",
        "3",
    )
    for key in (
        "method",
        "robot",
        "inputs",
        "nominal_position_m",
        "mean_m",
        "std_m",
        "covariance_m2",
        "skewness",
        "excess_kurtosis",
        "coverage_interval_95_m",
        "ellipsoid_95",
        "budget",
        "orientation_std_deg",
        "samples",
        "validation",
        "warnings",
        "elapsed_s",
    ):
        assert key in out, key
    assert set(out["ellipsoid_95"]) >= {"k", "semi_axes_m", "axes"}
    assert out["ellipsoid_95"]["k"] == pytest.approx(math.sqrt(7.814727903251178), rel=1e-12)
    assert set(out["budget"]) == {"x", "y", "z"}
    assert sum(out["budget"]["x"].values()) == pytest.approx(1.0, rel=1e-12)
    # The whole budget: each input's share is its contribution (|J_aj| u_j)^2 over the
    # axis' uncorrelated first-order variance.
    by_input = out["uncertainty_budget"]["by_input"]
    contributions = {n: e["u_contribution_m"][0] ** 2 for n, e in by_input.items()}
    for name, entry in by_input.items():
        share = entry["shares"]["x"]
        assert share == pytest.approx(contributions[name] / sum(contributions.values()))
        assert share == pytest.approx(out["budget"]["x"][name], rel=1e-12)
    assert out["first_order"]["budget"] == out["uncertainty_budget"]  # linear: its own
    assert out["inputs"]["nominal"][0] == pytest.approx(math.radians(10), rel=1e-15)
    assert out["inputs"]["std"][6] == pytest.approx(15e-6, rel=1e-15)
    assert out["validation"]["mc_samples"] == 20000
    assert isinstance(out["validation"]["passed"], bool)
    # The reproducing command gives the same numbers.
    again = run_json(capsys, *out["command"].split()[2:])
    assert again["std_m"] == out["std_m"]


def test_mc_reports_samples_and_seed(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, "--samples", "5000")
    assert out["samples"] == 5000 and isinstance(out["seed"], int)
    assert out["shortest_interval_95_m"] is not None
    # The first-order budget comes with every method (first order is computed anyway).
    assert sum(out["budget"]["z"].values()) == pytest.approx(1.0, rel=1e-12)


def test_readable_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", *PAPER, "--method", "lotus"]) == 0
    text = capsys.readouterr().out
    assert "std [um]" in text and "skewness" in text
    assert "z: moments undefined" in text
    assert "95 % coverage ellipsoid" in text
    assert "Reproduce: augur analyze" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--joints-deg", "0,0,0"], "--joints-deg needs 6 comma-separated numbers, got 3"),
        (["--joints-deg", "0,0,nan,0,0,0"], "--joints-deg: 'nan' is not a finite number"),
        (
            ["--joints-deg", "0,0,200,0,0,0"],
            "q3 = 200 deg is outside its valid range [-180, 180] deg",
        ),
        (["--stage-mm", "0,0,51"], "sz = 51 mm is outside its valid range [0, 50.8] mm"),
        (["--stage-mm=-1,0,0"], "sx = -1 mm is outside"),
        (["--joint-sigma-deg", "-0.1"], "--joint-sigma-deg: -0.1 is negative"),
        (["--stage-sigma-um", "x"], "--stage-sigma-um: 'x' is not a number"),
        (["--samples", "0"], "argument --samples: '0' is outside [1,"),
        (["--method", "lotus"], "lotus handles at most 2 uncertain inputs"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], args, message
) -> None:
    try:
        status = main(["analyze", *args])
    except SystemExit as exc:  # argparse refuses a flag's value itself
        status = exc.code
    assert status == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert message in err


def test_unknown_robot_is_refused_by_argparse(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["analyze", "--robot", "ur10"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'ur10'" in err and err.count("\n") == 1


MC_ARGS = ["analyze", "--method", "mc", "--samples", "20000", "--seed", "4", "--json"]


# ``python -m app`` whose C compiler step copies a module built before (argv[1]) instead:
# ``kinematics.aot.build`` imports ``aot_build`` when it builds, and finds this one.
_COPYING_COMPILER = """
import shutil, sys, types
prebuilt = sys.argv.pop(1)
def compile_module(name, directory, file_name):
    shutil.copyfile(prebuilt, directory / file_name)
    return directory / file_name
sys.modules["kinematics.aot_build"] = types.SimpleNamespace(compile_module=compile_module)
from app.cli import main
sys.exit(main())
"""


def _mc_in_a_fresh_process(env: dict[str, str], prebuilt: Path | None = None) -> tuple[dict, str]:
    """Return (the JSON without its compute time, stderr) of ``augur analyze --method mc``.

    With ``prebuilt``, a build in that process copies this module instead of compiling.
    """
    import os
    import subprocess
    import sys

    command = ["-m", "app"] if prebuilt is None else ["-c", _COPYING_COMPILER, str(prebuilt)]
    done = subprocess.run(
        [sys.executable, *command, *MC_ARGS],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, **env},
    )
    out = json.loads(done.stdout)
    out.pop("elapsed_s")
    return out, done.stderr


@pytest.mark.slow
def test_without_a_c_compiler_the_jit_runs_saying_so_in_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path
) -> None:
    out, err = _mc_in_a_fresh_process(
        {"AUGUR_CACHE_DIR": str(tmp_path), "CC": str(tmp_path / "no-such-cc")}
    )
    assert err.count("\n") == 1
    assert "numba's JIT kernels run" in err and "no C compiler found" in err
    here = run_json(capsys, *MC_ARGS[1:])  # this process: the session's compiled module
    here.pop("elapsed_s")
    assert out == here  # the same draws and statistics, bit for bit (as JSON prints them)


@pytest.mark.slow
def test_a_first_run_compiles_ahead_of_time_saying_so_then_loads(tmp_path) -> None:
    """An empty cache: the first run says so in one line and leaves one module, which the
    next process loads silently, with the same numbers.

    The compiler step itself (numba.pycc and cc, about 10 s of CPU) is the one the session
    start ran (``tests/conftest.py``) into the usual cache, whose module ``test_aot``
    compares kernel by kernel with the JIT; the first run here copies that module where
    its own build puts its result, so all of ``aot.build`` but the compiling still runs.
    A compiler step that fails fails the session's build, and then this test.
    """
    from kinematics import aot

    if aot.compiler() is None:
        pytest.skip("no C compiler here")
    prebuilt = aot.module_path()
    assert prebuilt.exists(), f"the session start did not build the module: {aot.unavailable()}"
    env = {"AUGUR_CACHE_DIR": str(tmp_path)}
    first, err = _mc_in_a_fresh_process(env, prebuilt)
    assert err.count("\n") == 1 and "compiling the Monte Carlo kernels ahead of time" in err
    assert len(list(tmp_path.glob("augur_kernels_*"))) == 1
    second, err = _mc_in_a_fresh_process(env)
    assert err == "" and second == first
