"""One request from the controls to the picture: checked and converted once, named errors,
and a report bundle whose ``command.txt`` reproduces what the dashboard showed."""

from __future__ import annotations

import json
import shlex
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser

import app.dashboard.app as dashboard_app
import app.dashboard.geometry as dashboard_geometry
import kinematics.analysis
from app.cli import main
from app.dashboard.app import Dashboard
from app.dashboard.controls import box_label
from app.formats.request import AnalysisSettings, FieldError, build_request
from hardware.config import LabConfig
from hardware.factory import open_backend
from tests.app.conftest import LINEAR, plain_dashboard, settle
from tests.hardware.emulator_process import start_ur_emulator, wait_for

Q0 = np.array([0.3, -1.2, 1.4, -0.6, 1.1, 0.2])
DTHETA1 = 0.01
# Monte Carlo is reproducible from its seed whatever the thread count
# (kinematics.montecarlo); the dashboard and the command line build different chains of
# the same model, so the statistics agree to float64 rounding of the moment sums.
SAME_RTOL = 1e-12


@pytest.mark.parametrize(
    ("changes", "field", "index", "flag", "box"),
    [
        ({"joint_sigma_deg": (0.1, -0.2, 0.1, 0.1, 0.1, 0.1)}, "joint_sigma_deg", 1,
         "--joint-sigma-deg: -0.2 is negative", "σ q2 (°): -0.2 is negative"),
        ({"stage_sigma_um": (1.0, float("nan"), 1.0)}, "stage_sigma_um", 1,
         "--stage-sigma-um: nan is not a finite number", "σ sy (µm): nan"),
        ({"stage_mm": (0.0, 0.0, 51.0)}, "stage_mm", 2,
         "--stage-mm: sz = 51 mm is outside its valid range [0, 50.8] mm", "sz (mm): sz = 51 mm"),
        ({"joints_deg": (0.0, 0.0, 200.0, 0.0, 0.0, 0.0)}, "joints_deg", 2,
         "--joints-deg: q3 = 200 deg is outside its valid range [-180, 180] deg", "q3 (°): q3"),
        ({"samples": 0}, "samples", None, "--samples is 0", "MC samples is 0"),
        ({"method": "lotus"}, "method", None, "--method: lotus handles at most 2",
         "method: lotus handles at most 2"),
    ],
)  # fmt: skip
def test_a_bad_value_names_its_flag_on_the_command_line_and_its_box_on_the_dashboard(
    changes: dict[str, Any], field: str, index: int | None, flag: str, box: str
) -> None:
    with pytest.raises(FieldError) as caught:
        build_request(LINEAR.replace(**changes))
    error = caught.value
    assert (error.field, error.index) == (field, index)
    assert str(error).startswith(flag)
    assert box_label(error).startswith(box)


def test_a_request_is_in_si_and_draws_its_fresh_seed_once() -> None:
    settings = LINEAR.replace(method="mc", seed=None, samples=5000)
    request = build_request(settings)
    np.testing.assert_allclose(request.joints_rad, np.radians(settings.joints_deg), rtol=1e-15)
    np.testing.assert_allclose(request.stage_m, np.asarray(settings.stage_mm) * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(request.inputs.std, [np.radians(0.1)] * 6 + [15e-6] * 3, rtol=1e-15)
    assert isinstance(request.seed, int) and request.settings.seed is None
    assert f"--seed {request.seed}" in request.to_command()
    # Nothing random, no seed: first order draws nothing.
    assert build_request(LINEAR.replace(seed=None)).seed is None


def test_one_control_change_checks_converts_and_propagates_once(
    dashboard: Dashboard, monkeypatch: pytest.MonkeyPatch
) -> None:
    settle(dashboard, LINEAR.replace(method="mc", samples=5000, seed=4))
    calls = {"build_request": 0, "first_order": 0, "nominal_pose": 0, "scene_fk": 0}

    def counted(name: str, real: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            calls[name] += 1
            return real(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(
        dashboard_app, "build_request", counted("build_request", dashboard_app.build_request)
    )
    monkeypatch.setattr(
        kinematics.analysis, "first_order", counted("first_order", kinematics.analysis.first_order)
    )

    monkeypatch.setattr(
        kinematics.analysis,
        "nominal_pose",
        counted("nominal_pose", kinematics.analysis.nominal_pose),
    )
    monkeypatch.setattr(
        dashboard_geometry, "end_pose", counted("scene_fk", dashboard_geometry.end_pose)
    )

    def no_second_conversion(*_args: Any, **_kwargs: Any) -> Any:
        raise AssertionError("the settings were converted again")

    monkeypatch.setattr(AnalysisSettings, "to_inputs", no_second_conversion)
    dashboard.controls.joints[0].value = 17.0
    assert dashboard.wait_idle(30.0)
    # One check and conversion, one first-order propagation, the nominal forward
    # kinematics once for the analysis and once for the scene (it needs the flange pose).
    assert calls == {"build_request": 1, "first_order": 1, "nominal_pose": 1, "scene_fk": 1}
    shown = dashboard.shown
    assert shown is not None and shown.computed.settings.joints_deg[0] == 17.0
    # The same object went to the worker, is what the report and Next steps get.
    assert shown.computed.request is dashboard.request
    assert dashboard.next_steps.current()[0] is dashboard.request


def _rerun(capsys: pytest.CaptureFixture[str], command: str) -> dict[str, Any]:
    argv = shlex.split(command)
    assert argv[:2] == ["augur", "analyze"]
    code = main([*argv[1:], "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


def _assert_same_statistics(again: dict[str, Any], stats: dict[str, Any]) -> None:
    for key in ("nominal_position_m", "mean_m", "std_m", "covariance_m2"):
        np.testing.assert_allclose(again[key], stats[key], rtol=SAME_RTOL, atol=1e-18, err_msg=key)
    assert again["seed"] == stats["seed"] and again["robot"] == stats["robot"]


def test_a_report_with_a_fresh_seed_records_it_and_its_command_reproduces_the_numbers(
    dashboard: Dashboard, capsys: pytest.CaptureFixture[str]
) -> None:
    settle(dashboard, LINEAR.replace(method="mc", samples=5000, seed=None))
    bundle = dashboard.save_report_for(None)
    assert bundle is not None
    command = (bundle.folder / "command.txt").read_text().strip()
    stats = json.loads((bundle.folder / "stats.json").read_text())["result"]
    inputs = json.loads((bundle.folder / "inputs.json").read_text())
    assert isinstance(stats["seed"], int) and f"--seed {stats['seed']}" in command
    assert inputs["seed"] == stats["seed"] and inputs["settings"]["seed"] is None
    _assert_same_statistics(_rerun(capsys, command), stats)
    settle(dashboard, LINEAR)


@pytest.fixture(scope="module")
def controller() -> Iterator[Any]:
    process = start_ur_emulator(
        [
            "--initial-q",
            ",".join(repr(float(v)) for v in Q0),
            "--delta-theta",
            f"{DTHETA1!r},0,0,0,0,0",
        ]
    )
    yield process
    process.kill()


@pytest.fixture
def live_dashboard(controller: Any, tmp_path: Path) -> Iterator[Dashboard]:
    backend = open_backend("live", LabConfig(ur_host=controller.host), allow_motion=False)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = plain_dashboard(server, backend, tmp_path, live=True)
    dash.machine.close()  # the test drives the polls itself
    try:
        yield dash
    finally:
        dash.close()
        server.stop()
        backend.close()


@pytest.mark.emulator
def test_on_the_controller_table_the_report_and_next_steps_use_it(
    live_dashboard: Dashboard, capsys: pytest.CaptureFixture[str]
) -> None:
    dash = live_dashboard
    # Until the first RTDE reading has arrived (a count of polls ran out under load).
    wait_for(lambda: dash.machine.poll_once().joints_rad is not None, 15.0, "an RTDE reading")
    assert dash.wait_idle(30.0) and dash.shown is not None
    np.testing.assert_allclose(np.radians(dash.shown.computed.settings.joints_deg), Q0, atol=1e-9)
    nominal_p = np.array(dash.shown.computed.result.nominal_position_m)
    assert dash.machine.dh is not None
    dash.machine.dh.value = "controller calibration"  # as a browser would
    assert dash.wait_idle(30.0)
    request = dash.shown.computed.request
    assert request.dh_source == "controller" and request.ur_host == dash.backend.config.ur_host
    assert dash.shown.computed.result.robot == "ur5 (controller calibration)"

    bundle = dash.save_report_for(None)
    assert bundle is not None
    command = (bundle.folder / "command.txt").read_text().strip()
    assert command.endswith(f"--ur-host {request.ur_host} --controller-dh")
    stats = json.loads((bundle.folder / "stats.json").read_text())["result"]
    assert stats["dh"]["theta_rad"][0] == pytest.approx(DTHETA1, abs=1e-12)
    assert json.loads((bundle.folder / "inputs.json").read_text())["dh_source"] == "controller"
    _assert_same_statistics(_rerun(capsys, command), stats)

    # Next steps simulates the tracker on the same table: the readings agree with the
    # calibrated prediction, not with the nominal one 0.01 rad about base z away (~mm).
    dash.next_steps.simulate()
    comparison = dash.next_steps.comparison
    assert comparison is not None
    # Most readings lie inside the predicted 95 % ellipsoid. Not ``consistent``: that is
    # 0.95 inside the Clopper-Pearson interval of the share inside, which a right model
    # misses in up to 5 % of simulations (this test failed so, twice, with std ratios
    # 0.97-1.09). With 200 independent readings and p = 0.95, a share under 0.85 is 6.5
    # standard deviations away (chance below 1e-9). Which table it is, the mean says below.
    assert comparison.fraction_inside_95 > 0.85, comparison.fraction_inside_95
    # The mean of n readings is off by a few standard errors sigma/sqrt(n) at most; the
    # nominal table would be off by ten times that.
    bound = 5.0 * comparison.combined_std_m / np.sqrt(comparison.measurements)
    assert np.all(np.abs(comparison.mean_offset_m) < bound)
    calibrated_p = np.array(dash.shown.computed.result.nominal_position_m)
    assert np.linalg.norm(calibrated_p - nominal_p) > 10 * np.linalg.norm(bound)
