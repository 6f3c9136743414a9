"""The "Next steps" tab on a real viser server (127.0.0.1, port 0) over the simulation."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from app.dashboard.nextsteps import NextStepsPanel
from app.formats.request import AnalysisSettings, build_request
from app.formats.tracker import Recording
from hardware.sim import SimulatedBackend
from kinematics.analysis import analyze
from kinematics.fine_positioning import approach_joints
from kinematics.model import make_robot
from kinematics.results import UncertaintyResult

TARGET_MM = (-600.0, -200.0, 300.0)
MID = np.full(3, 0.0254)
# The approach posture for the target from the usual elbow-up seed, so that the simulated
# arm starts there and the test does not wait for a long move.
JOINTS_RAD = approach_joints(
    make_robot(), np.radians([0.0, -90, 90, -90, -90, 0]), MID, np.array(TARGET_MM) * 1e-3
)
SETTINGS = AnalysisSettings(
    joints_deg=tuple(float(v) for v in np.degrees(JOINTS_RAD)),
    stage_mm=(25.4, 25.4, 25.4),
    joint_sigma_deg=(0.01,) * 6,
    stage_sigma_um=(3.0,) * 3,
    method="linear",
)
REQUEST = build_request(SETTINGS)


class Panel:
    """A panel with its server, backend and a record of applied settings."""

    def __init__(self) -> None:
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.backend = SimulatedBackend(seed=70, initial_joints_rad=JOINTS_RAD, initial_stage_m=MID)
        self.result: UncertaintyResult = analyze(REQUEST.robot, REQUEST.inputs, "linear")
        self.applied: list[AnalysisSettings] = []
        self.panel = NextStepsPanel(
            self.server,
            self.backend,
            lambda: (REQUEST, self.result),
            apply_settings=self.applied.append,
            seed=71,
        )

    def close(self) -> None:
        self.backend.close()
        self.server.stop()


@pytest.fixture(scope="module")
def setup() -> Iterator[Panel]:
    panel = Panel()
    yield panel
    panel.close()


def test_encoder_analysis_and_fitted_sigmas(setup: Panel) -> None:
    rng = np.random.default_rng(72)
    sigma = 2e-5
    q = rng.standard_normal((1000, 6)) * sigma
    setup.panel.analyse(Recording(np.arange(1000) / 125.0, q))
    assert "1000 readings" in setup.panel.encoder_status.content
    assert len(setup.panel.encoder_plot.figure.data) == 12  # 6 histograms + 6 normals
    assert not setup.panel.use_sigmas.disabled
    setup.panel.take_fitted_sigmas()
    taken = np.radians(setup.applied[-1].joint_sigma_deg)
    np.testing.assert_allclose(taken, q.std(axis=0, ddof=1), rtol=1e-12)


def test_recording_from_the_backend(setup: Panel) -> None:
    setup.panel.seconds.value = 0.5
    setup.panel.record()
    assert setup.panel.recording is not None and setup.panel.recording.t_s.size > 30
    assert setup.panel.record_progress.value == pytest.approx(100.0, abs=1.0)
    assert not setup.panel.record_button.disabled


def test_simulated_tracker_readings_are_compared_and_drawn(setup: Panel) -> None:
    setup.panel.simulate()
    comparison = setup.panel.comparison
    assert comparison is not None and comparison.measurements == 200
    # 200 readings of a right model: four binomial standard errors about 95 %.
    assert abs(comparison.fraction_inside_95 - 0.95) < 4 * math.sqrt(0.95 * 0.05 / 200)
    assert "inside" in setup.panel.tracker_status.content
    assert setup.panel.measured_cloud.visible and setup.panel.predicted_ellipsoid.visible
    assert setup.panel.measured_cloud.points.shape == (200, 3)
    factor = setup.panel.magnification.value
    k = math.sqrt(7.814727903251178)
    largest = k * math.sqrt(np.linalg.eigvalsh(comparison.combined_covariance_m2).max())
    assert max(setup.panel.predicted_ellipsoid.scale) == pytest.approx(factor * largest)


def test_closed_loop_runs_and_plots(setup: Panel) -> None:
    setup.panel.target.value = TARGET_MM
    setup.panel.tolerance.value = 40.0
    setup.panel.readings.value = 4
    setup.panel.max_iterations.value = 4
    setup.panel.run_closed_loop()
    run = setup.panel.run
    assert run is not None, setup.panel.loop_status.content
    assert run.reason in ("converged", "noise-floor", "max-iterations")
    assert run.steps[0].error_norm_m > run.steps[-1].error_norm_m
    assert run.reason in setup.panel.loop_status.content
    assert len(setup.panel.loop_plot.figure.data) == 6  # |error|, 3 axes, 2 limits
    setup.panel.stop_loop()
    assert not setup.backend.is_moving()
