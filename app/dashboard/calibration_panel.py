"""The calibration folder of the "Next steps" tab: tracker pairs in, calibrated model out.

Load a pairs file (``docs/tracker-format.md``) or simulate pairs of a machine with a
random true geometry; fit the chosen parameter sets with the tracker transform
(``kinematics.calibration``); see each pose's residual before and after, what was fixed
and why, and the 5-fold coverage of the nominal and the calibrated model; then use the
calibrated model: its budget (identified deviations, uncertainties, correlations) is
loaded into the analysis as "calibrated (file)", the way an uploaded budget file is, and
can be downloaded as the file ``augur calibrate fit --out`` writes.

Jobs (fit, validation) run on the panel's worker threads; callbacks only start them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go
import viser

from app.dashboard.files import send_download
from app.formats.budget import budget_to_toml
from app.formats.calibration import fit_budget
from app.formats.figures_nextsteps import calibration_residuals_figure
from app.formats.request import AnalysisRequest
from app.formats.tracker import FileFormatError, read_pairs
from app.workflows.calibrate import TrackerSpec, calibration_data, random_poses
from hardware.tracker import DEFAULT_TRACKER2BASE, draw_true_geometry, simulate_calibration_points
from kinematics import calibration as cal
from kinematics.registration import RigidTransform
from kinematics.tracker_compare import tracker_standard_uncertainty_m

PARAMETER_CHOICES: dict[str, tuple[str, ...]] = {
    "offsets, geometry, mounting": ("offsets", "geometry", "mounting"),
    "offsets, geometry": ("offsets", "geometry"),
    "offsets": ("offsets",),
    "offsets, geometry, mounting, stage": ("offsets", "geometry", "mounting", "stage"),
}
SIMULATED_POSES = 40
FOLDS = 5
UPLOAD_LIMIT_BYTES = 5_000_000
CALIBRATED_LABEL = "calibrated (file)"

StartJob = Callable[[str, Callable[[], object]], None]
UseBudget = Callable[[bytes, str], object]


@dataclass(frozen=True)
class _Loaded:
    """Pairs ready to fit: their name and the calibration data."""

    name: str
    data: cal.CalibrationData


def fit_markdown(fit: cal.CalibrationFit, name: str) -> str:
    """Return the fit's summary: residuals, conditioning, what was fixed, outliers."""
    ident = fit.identifiability
    fixed = ", ".join(f.name for f in ident.fixed) or "none"
    outliers = ", ".join(fit.data.ids[i] for i in fit.outliers) or "none"
    return (
        f"**{name}**: {fit.data.count} poses, {len(fit.names)} parameters + tracker "
        f"transform.\n\n"
        f"| | |\n|---|---|\n"
        f"| RMS before → after | {fit.rms_before_m * 1e6:.1f} → {fit.rms_after_m * 1e6:.1f} µm |\n"
        f"| variance factor | {fit.variance_factor:.3f} ({fit.dof} dof) |\n"
        f"| condition number | {ident.condition_number:.3g} "
        f"(O1 {ident.observability_index:.3g}) |\n"
        f"| fixed at nominal | {fixed} |\n"
        f"| outliers (> 4) | {outliers} |"
    )


def _fixed_markdown(fit: cal.CalibrationFit) -> str:
    lines = [f"- `{f.name}`: {f.reason.split(':')[0]}" for f in fit.identifiability.fixed]
    return "\n".join(lines)


def coverage_markdown(cv: cal.CrossValidation) -> str:
    """Return the k-fold coverage of the nominal and the calibrated model as a table."""
    rows = []
    for label, coverage in (("nominal", cv.nominal), ("calibrated", cv.calibrated)):
        low, high = coverage.fraction_interval_95
        rms = float(np.sqrt(np.mean(np.sum(coverage.errors_m**2, axis=1)))) * 1e6
        rows.append(
            f"| {label} | {coverage.fraction_inside_95:.0%} | {low:.0%} – {high:.0%} | "
            f"{rms:.4g} µm |"
        )
    return (
        f"**Held-out coverage** ({FOLDS}-fold: inside the predicted 95 % ellipsoid)\n\n"
        "| model | inside | Clopper-Pearson 95 % | RMS error |\n|---|---|---|---|\n"
        + "\n".join(rows)
    )


class CalibrationSection:
    """The calibration controls, inside a folder the caller opened.

    Args:
        gui: The server's GUI.
        current: Returns the dashboard's newest request: its robot's nominal model is the
            one calibrated (the deviations are relative to the nominal DH table).
        start: Runs a named job on its own thread (at most one of each name).
        use_budget: Called with a budget file's bytes and a name to load it into the
            analysis; None hides "Use the calibrated model".
        rng: For the simulated pairs and the folds.
        tracker2base: Where the simulated tracker stands.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        current: Callable[[], AnalysisRequest],
        start: StartJob,
        use_budget: UseBudget | None,
        rng: np.random.Generator,
        tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
    ) -> None:
        self.current = current
        self.start = start
        self.use_budget = use_budget
        self.rng = rng
        self.tracker2base = tracker2base
        self.loaded: _Loaded | None = None
        self.fit: cal.CalibrationFit | None = None
        self.upload = gui.add_upload_button("Load pairs (CSV)…", mime_type="text/csv")
        self.simulate_button = gui.add_button(
            f"Simulate {SIMULATED_POSES} pairs", hint="a machine with a random true geometry"
        )
        self.params = gui.add_dropdown(
            "Parameters", tuple(PARAMETER_CHOICES), initial_value=tuple(PARAMETER_CHOICES)[0]
        )
        self.fit_button = gui.add_button("Fit and validate", disabled=True)
        self.status = gui.add_markdown("*Load tracker pairs, or simulate some.*")
        self.plot = gui.add_plotly(go.Figure(), aspect=1.3, visible=False)
        self.coverage = gui.add_markdown("")
        self.fixed = gui.add_markdown("")
        self.use_button = gui.add_button(
            "Use the calibrated model", disabled=True, visible=use_budget is not None
        )
        self.download = gui.add_button("Download calibration budget (TOML)", disabled=True)

        self.upload.on_upload(lambda _e: self._upload())
        self.simulate_button.on_click(lambda _e: self.start("calibration", self.simulate))
        self.fit_button.on_click(lambda _e: self.start("calibration", self.run_fit))
        self.use_button.on_click(lambda _e: self.use())
        self.download.on_click(lambda event: self._download(event.client))

    def _upload(self) -> None:
        upload = self.upload.value
        try:
            if len(upload.content) > UPLOAD_LIMIT_BYTES:
                raise FileFormatError(f"{upload.name} is {len(upload.content)} bytes; too large")
            pairs = read_pairs(upload.name, upload.content.decode("utf-8-sig"))
            robot = self.current().settings.to_robot()
            data = calibration_data(robot, pairs, upload.name, TrackerSpec())
        except (ValueError, UnicodeDecodeError) as exc:
            self.status.content = f"**Cannot use {upload.name}:** {exc}"
            return
        self.set_pairs(upload.name, data)

    def set_pairs(self, name: str, data: cal.CalibrationData) -> None:
        """Keep pairs to fit and say so."""
        self.loaded = _Loaded(name, data)
        self.fit = None
        self.fit_button.disabled = False
        self.use_button.disabled = True
        self.download.disabled = True
        self.status.content = f"**{name}**: {data.count} poses loaded. Choose the parameters, fit."

    def simulate(self) -> None:
        """Make pairs of a machine with a random true geometry (1 mm, 0.05 deg)."""
        robot = self.current().settings.to_robot()
        names = cal.parameter_set(PARAMETER_CHOICES[str(self.params.value)])
        truth = draw_true_geometry(names, self.rng)
        poses = random_poses(robot, SIMULATED_POSES, self.rng)
        readings = simulate_calibration_points(robot, truth, poses, self.rng, self.tracker2base)
        u = TrackerSpec()
        data = cal.CalibrationData(
            poses,
            readings.points_tracker_m,
            tracker_standard_uncertainty_m(readings.distance_m, u.mpe_constant_m, u.mpe_per_m),
            tuple(f"S{i + 1}" for i in range(SIMULATED_POSES)),
        )
        self.set_pairs("simulated pairs", data)

    def run_fit(self) -> None:
        """Fit the chosen parameters, then validate by k-fold (blocks; run in a thread)."""
        loaded = self.loaded
        if loaded is None:
            return
        robot = self.current().settings.to_robot()
        names = cal.parameter_set(PARAMETER_CHOICES[str(self.params.value)])
        self.fit_button.disabled = True
        self.status.content = f"*Fitting {len(names)} candidate parameters…*"
        try:
            fit = cal.fit_calibration(robot, loaded.data, names)
            folds = min(FOLDS, loaded.data.count)
            cv = cal.cross_validate(robot, loaded.data, names, folds, self.rng)
        except ValueError as exc:
            self.status.content = f"**Cannot fit {loaded.name}:** {exc}"
            return
        finally:
            self.fit_button.disabled = False
        self.fit = fit
        self.status.content = fit_markdown(fit, loaded.name)
        self.plot.figure = calibration_residuals_figure(
            fit.data.ids,
            fit.residuals_before_m,
            fit.residuals_after_m,
            fit.data.u_m,
            fit.outliers,
            compact=True,
        )
        self.plot.visible = True
        self.coverage.content = coverage_markdown(cv)
        self.fixed.content = (
            "**Fixed** (the poses cannot tell them apart):\n\n" + _fixed_markdown(fit)
            if fit.identifiability.fixed
            else ""
        )
        self.use_button.disabled = False
        self.download.disabled = False

    def budget_bytes(self) -> bytes:
        """Return the calibration budget file of the last fit (empty before one)."""
        if self.fit is None or self.loaded is None:
            return b""
        source = f"calibrate fit {self.loaded.name} (dashboard)"
        return budget_to_toml(fit_budget(self.fit, source), matrix=True).encode("utf-8")

    def use(self) -> None:
        """Load the calibrated model (its budget) into the analysis."""
        content = self.budget_bytes()
        if not content or self.use_budget is None or self.loaded is None:
            return
        self.use_budget(content, f"{CALIBRATED_LABEL} from {self.loaded.name}")
        self.use_button.disabled = True  # until the next fit
        note = (
            ""
            if self.current().dh_source == "nominal"
            else " The deviations are relative to the nominal DH table: select it in the "
            "machine panel."
        )
        self.coverage.content += (
            f"\n\nThe analysis now uses the **{CALIBRATED_LABEL}** model: its deviations, "
            "uncertainties and correlations are in the σ tab's budget." + note
        )

    def _download(self, client: viser.ClientHandle | None) -> None:
        content = self.budget_bytes()
        if content:
            send_download(client, "calib.toml", content)
