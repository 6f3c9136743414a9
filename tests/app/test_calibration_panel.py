"""The calibration folder of the Next steps tab on a real dashboard (127.0.0.1, port 0)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from app.dashboard.app import Dashboard
from app.formats.budget import budget_from_text
from kinematics.parameters import PARAMETER_NAMES
from tests.app.conftest import simulated_dashboard


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dashboard]:
    """A dashboard of its own: loading the calibrated model changes its budget."""
    with simulated_dashboard(tmp_path_factory.mktemp("reports"), seed=2) as dash:
        yield dash


def test_fit_shows_residuals_and_coverage_then_the_model_switches(dashboard: Dashboard) -> None:
    section = dashboard.next_steps.calibration
    section.params.value = "offsets, geometry"
    section.simulate()
    assert not section.fit_button.disabled
    section.run_fit()
    fit = section.fit
    assert fit is not None
    assert "RMS before → after" in section.status.content
    assert "theta1" in section.fixed.content and "tracker_rz" in section.fixed.content
    # Simulated truth on every candidate: the fit reproduces the points to the noise.
    assert fit.rms_after_m < fit.rms_before_m / 20
    assert "calibrated |" in section.coverage.content
    assert section.plot.visible and len(section.plot.figure.data) == 3

    # The downloadable file is the budget the analysis then uses.
    budget = budget_from_text(section.budget_bytes().decode(), "calib.toml")
    assert budget.names == tuple(n for n in PARAMETER_NAMES if n in fit.names)
    before = dashboard.shown
    assert before is not None
    section.use()
    assert dashboard.wait_idle(60.0)
    assert "calibrated (file)" in dashboard.controls.budget.status.content
    after = dashboard.shown
    assert after is not None and after is not before
    used = after.computed.settings.budget
    for name, value in zip(fit.names, fit.values, strict=True):
        entry = used.entry(name)
        assert entry is not None
        # The file carries 12 significant digits.
        assert abs(entry.value - value) <= 1e-11 * abs(value) + 1e-18
    # The calibrated deviations move the predicted end point by their effect (mm).
    shift = np.linalg.norm(after.computed.result.mean_m - before.computed.result.mean_m)
    assert shift > 1e-5


def test_a_malformed_pairs_file_is_one_line_in_the_panel(dashboard: Dashboard) -> None:
    section = dashboard.next_steps.calibration

    class Upload:
        name = "bad.csv"
        content = b"x_mm,y_mm\n1,2\n"

    section.upload._impl.value = Upload()  # what viser sets before on_upload
    section._upload()
    assert section.status.content.startswith("**Cannot use bad.csv:**")
    assert "missing column" in section.status.content
