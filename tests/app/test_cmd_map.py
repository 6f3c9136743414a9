"""``augur map``: values against the chain, masking, outputs, and a dask cluster on loopback."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.formats.request import AnalysisSettings
from app.workflows.workspace import MapRequest, run_map
from kinematics.chain import build_chain, end_jacobian, end_pose
from kinematics.model import make_robot
from kinematics.planning import make_objective

# One worker for the module: its loopback cluster is started once (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("cmd_map")

SMALL = ["--plane", "z=300", "--extent=-1200,600,-600,600", "--grid", "6"]


def test_json_map_masks_the_unreachable_and_best_bounds_the_branch(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["map", "--json", *SMALL]) == 0
    out = json.loads(capsys.readouterr().out)
    best = np.array(out["best"], dtype=float)
    branch = np.array(out["branch_value"], dtype=float)
    assert best.shape == (6, 6) and out["axes"] == ["x", "y"]
    # x = -1200 mm is beyond the UR5's 850 mm reach at z = 300: masked.
    assert np.all(np.isnan(best[0])) and not np.any(np.array(out["reachable"])[0])
    assert np.isfinite(best).sum() > 10
    both = np.isfinite(branch)
    assert np.all(best[both] <= branch[both])


def test_map_values_are_those_of_their_configurations() -> None:
    """The configuration shown at a point reaches it; its trace by pinocchio is the value."""
    from kinematics.planning import PlanSpec, vertical_rotation
    from kinematics.workspace import map_points

    robot = make_robot("ur5")
    inputs = AnalysisSettings().to_inputs(robot)
    spec = PlanSpec(
        robot=robot,
        target_m=np.zeros(3),
        base2stage_rot=vertical_rotation(0.0),
        free_yaw=False,
        cov_x=inputs.cov(),
        objective=make_objective("trace"),
        grid=3,
    )
    targets = np.array([[-0.5, -0.2, 0.3], [0.3, 0.4, 0.2], [0.0, 0.6, 0.5]])
    values = map_points(spec, targets, branch=0)
    chain = build_chain(robot)
    for k, target in enumerate(targets):
        x = values.best_x[k]
        np.testing.assert_allclose(end_pose(chain, chain.data(), x)[1], target, atol=1e-9)
        jac = end_jacobian(chain, chain.data(), x)[:3]
        trace = np.sqrt(np.trace(jac @ inputs.cov() @ jac.T))
        assert values.best[k] == pytest.approx(trace, rel=1e-12)


@pytest.mark.slow
def test_outputs_are_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_static_export(*args: object, **kwargs: object) -> None:
        raise RuntimeError("no Chrome here")

    # The PNG beside the HTML is kaleido's (a Chromium start, 4 s of CPU, which the report
    # bundle's test runs for real); here its failure must cost one line, not the map.
    monkeypatch.setattr("app.formats.export._kaleido_pngs", no_static_export)
    html, csv = tmp_path / "map.html", tmp_path / "map.csv"
    assert main(["map", *SMALL, "--out", str(html), "--csv", str(csv)]) == 0
    text = capsys.readouterr().out
    assert "masked" in text and html.is_file()
    assert "map.png not written (static export unavailable: no Chrome here)" in text
    assert "plotly" in html.read_text(encoding="utf-8").lower()
    rows = csv.read_text(encoding="utf-8").splitlines()
    assert rows[0].startswith("x_mm,y_mm,z_mm,best_m") and len(rows) == 1 + 36


@pytest.fixture(scope="module")
def loopback_client() -> Iterator[object]:
    """A dask client of a two-worker cluster on 127.0.0.1, shared by this module's tests.

    The workers are threads of this process talking TCP on loopback, not processes: every
    task, argument and result still crosses a socket as dask serialises it, so chunking,
    pickling and putting the map back together are what these tests check. Worker
    processes (about 4 s of CPU each to start and import the kinematics) are what
    ``--workers`` starts, and its test runs in them.
    """
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=False,
            protocol="tcp://",
            host="127.0.0.1",
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},  # not dask's 8787
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        assert all(
            addr.startswith("tcp://127.0.0.1:") for addr in client.scheduler_info()["workers"]
        )
        http = cluster.scheduler.http_server  # its health routes listen without a dashboard
        assert http.address == "127.0.0.1" and http.port != 8787
        yield client


@pytest.mark.slow
def test_a_local_dask_cluster_on_loopback_gives_the_same_map(loopback_client: object) -> None:
    request = MapRequest(
        settings=AnalysisSettings(),
        plane="y",
        plane_mm=-200.0,
        extent_mm=(-700.0, 300.0, 100.0, 700.0),
        grid=5,
        objective=make_objective("max-axis"),
    )
    local = run_map(request)
    remote = run_map(request, client=loopback_client, chunk_points=7)
    assert remote.tasks == 4
    np.testing.assert_array_equal(remote.best_branch, local.best_branch)
    np.testing.assert_allclose(remote.best, local.best, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(remote.branch_value, local.branch_value, rtol=1e-12, equal_nan=True)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--plane", "w=3"], "expected x=MM, y=MM or z=MM"),
        (["--plane", "z=300", "--extent", "5,1,0,1"], "u0 < u1"),
        (["--plane", "z=300", "--branch", "X-Y-Z"], "valid: 0 to 7"),
        (["--plane", "z=300", "--grid", "1"], "use 2 to 400"),
        (["--plane", "z=nan"], "not a finite number"),
    ],
)
def test_bad_input_is_one_line(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    assert main(["map", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


VOLUME = (-600.0, 0.0, -400.0, 200.0, 100.0, 500.0)


def _volume_request(**changes: object) -> MapRequest:
    request = MapRequest(
        settings=AnalysisSettings(),
        plane="z",
        plane_mm=0.0,
        extent_mm=(0.0, 1.0, 0.0, 1.0),
        grid=3,
        objective=make_objective("trace"),
        volume_mm=VOLUME,
    )
    return dataclasses.replace(request, **changes)  # type: ignore[arg-type]


def test_a_volume_has_one_row_per_point_with_the_values_of_its_configurations(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / "v.csv"
    args = ["map", "--volume=-600:0,-400:200,100:500", "--grid", "3", "--json", "--csv", str(csv)]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    points = out["points"]
    assert len(points) == 27 and out["volume"]["z_mm"] == [100.0, 300.0, 500.0]
    rows = csv.read_text(encoding="utf-8").splitlines()
    assert rows[0].startswith("x_mm,y_mm,z_mm,best_m") and len(rows) == 28
    shown = [p for p in points if p["best"] is not None]
    assert 5 < len(shown) < 27
    # Each shown value is the trace at the point's best configuration, by pinocchio.
    result = run_map(_volume_request())
    robot, inputs = make_robot("ur5"), AnalysisSettings().to_inputs()
    chain = build_chain(robot)
    flat_x = result.best_x.reshape(-1, 9)
    for p in shown:
        x = flat_x[p["index"]]
        target = np.array([p["x_mm"], p["y_mm"], p["z_mm"]]) * 1e-3
        np.testing.assert_allclose(end_pose(chain, chain.data(), x)[1], target, atol=1e-9)
        jac = end_jacobian(chain, chain.data(), x)[:3]
        assert p["best"] == pytest.approx(np.sqrt(np.trace(jac @ inputs.cov() @ jac.T)), rel=1e-12)


def test_monte_carlo_per_point_is_analyze_at_that_configuration_with_seed_plus_index() -> None:
    from kinematics.analysis import analyze

    result = run_map(_volume_request(grid=2, mc_samples=3000, seed=11), chunk_points=3)
    assert result.mc is not None and result.tasks == 3
    robot = make_robot("ur5")
    inputs = AnalysisSettings().to_inputs(robot)
    flat_x = result.best_x.reshape(-1, 9)
    done = np.flatnonzero(np.isfinite(result.best.ravel()))
    assert done.size >= 3
    for k in done[:3]:
        at_x = dataclasses.replace(inputs, nominal=flat_x[k].copy())
        direct = analyze(robot, at_x, "mc", samples=3000, seed=11 + int(k), cloud_points=0)
        np.testing.assert_array_equal(result.mc.mc_std_m.reshape(-1, 3)[k], direct.std_m)
        trace = np.sqrt(np.trace(direct.covariance_m2))
        assert result.mc.mc_objective.ravel()[k] == pytest.approx(trace, rel=1e-12)
        # First order beside it: the map's own value, as std per axis.
        first = result.mc.first_std_m.reshape(-1, 3)[k]
        assert np.sqrt(np.sum(first**2)) == pytest.approx(result.best.ravel()[k], rel=1e-12)
    assert np.all(np.isnan(result.mc.mc_objective.ravel()[~np.isfinite(result.best.ravel())]))


@pytest.mark.slow
def test_a_volume_with_monte_carlo_on_a_loopback_cluster_equals_one_process_bit_for_bit(
    loopback_client: object,
) -> None:
    request = _volume_request(grid=3, mc_samples=500, seed=3)
    grid = dataclasses.replace(request, grid=3)
    local = run_map(grid, chunk_points=27)
    remote = run_map(grid, client=loopback_client, chunk_points=5)
    assert local.tasks == 1 and remote.tasks == 6
    assert remote.best.shape == (3, 3, 3)
    for name in ("best", "best_branch", "branch_value", "reachable", "best_x"):
        np.testing.assert_array_equal(getattr(remote, name), getattr(local, name))
    assert local.mc is not None and remote.mc is not None
    for name in ("first_std_m", "mc_std_m", "mc_objective"):
        np.testing.assert_array_equal(getattr(remote.mc, name), getattr(local.mc, name))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--volume", "1:2,3:4"], "expected X0:X1,Y0:Y1,Z0:Z1"),
        (["--volume", "1:2,3:4,5"], "expected X0:X1,Y0:Y1,Z0:Z1"),
        (["--volume", "1:2,a:4,5:6"], "'a' is not a number"),
        (["--volume", "5:1,0:1,0:1"], "x range 5:1 mm must have x0 < x1"),
        (["--volume", "0:1,0:1,0:nan"], "must be six finite numbers"),
        (["--volume", "0:1,0:1,0:1", "--grid", "61"], "use 2 to 60 points per axis"),
        (["--volume", "0:1,0:1,0:1", "--plane", "z=3"], "not allowed with argument"),
        (["--volume", "0:1,0:1,0:1", "--mc-samples", "5"], "use 0 (none) or 100"),
        ([], "one of the arguments --plane --volume is required"),
    ],
)
def test_bad_volume_input_is_one_line(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    try:
        code = main(["map", *args])
    except SystemExit as exc:  # argparse's own checks (exclusive or missing flags) exit
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


@pytest.mark.slow
def test_workers_flag_runs_a_plane_with_monte_carlo_on_loopback_with_the_same_result(
    capsys: pytest.CaptureFixture[str],
) -> None:
    pytest.importorskip("distributed")
    args = [*SMALL[:3], "--grid", "3", "--mc-samples", "200", "--seed", "4", "--json"]
    assert main(["map", *args]) == 0
    here = json.loads(capsys.readouterr().out)
    # One worker process: what the flag adds to the loopback cluster's tests above is a
    # cluster of worker processes (tasks pickled to another interpreter, which imports the
    # kinematics and loads the kernels itself), and one shows it. Their two workers
    # already take tasks out of order; a second process cost about 3 s of CPU more.
    assert main(["map", *args, "--workers", "1"]) == 0
    there = json.loads(capsys.readouterr().out)
    assert here["mc"]["seed"] == 4 and np.isfinite(np.array(here["best"], dtype=float)).any()
    for key in ("best", "best_branch", "branch_value", "reachable", "mc"):
        assert there[key] == here[key]


def test_a_budget_input_enters_the_map_values() -> None:
    """d1 adds (0.1 mm)^2 to C_zz of every configuration, so the same ones stay best and
    the trace map's squares grow by exactly 1e-8 m^2."""
    from kinematics.inputs import make_inputs
    from kinematics.model import INPUT_NAMES
    from kinematics.planning import PlanSpec, budget_terms, vertical_rotation
    from kinematics.workspace import map_points

    robot = make_robot("ur5")
    pose = AnalysisSettings().to_inputs(robot)
    with_d1 = make_inputs(
        np.r_[pose.nominal, 0.0], np.r_[pose.std, 1e-4], names=(*INPUT_NAMES, "d1")
    )
    spec = PlanSpec(
        robot=robot,
        target_m=np.zeros(3),
        base2stage_rot=vertical_rotation(0.0),
        free_yaw=False,
        cov_x=pose.cov(),
        objective=make_objective("trace"),
        grid=3,
    )
    targets = np.array([[-0.5, -0.2, 0.3], [0.3, 0.4, 0.2], [0.0, 0.6, 0.5]])
    plain = map_points(spec, targets, branch=0)
    budget = map_points(dataclasses.replace(spec, budget=budget_terms(with_d1)), targets, branch=0)
    np.testing.assert_array_equal(budget.best_x, plain.best_x)
    np.testing.assert_allclose(budget.best**2 - plain.best**2, 1e-8, rtol=1e-9)
