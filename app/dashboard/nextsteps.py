"""The dashboard's "Next steps" tab (paper, section 4): encoders, tracker, closed loop.

Three folders on one tab:

- Encoder statistics: record the joints at standstill from the backend (progress bar,
  stop), or upload a recording; the statistics table and each joint's histogram against
  the fitted normal; a button that puts the fitted sigmas into the analysis.
- Laser tracker: upload a transform and measurements (``docs/tracker-format.md``) or
  simulate AT960 readings of the current analysis; the comparison with the current
  result, the per-axis overlays, and in the 3-D scene the measured points beside the
  predicted 95 % ellipsoid (model + tracker), magnified about the nominal point.
- Calibration: tracker pairs in, the identified geometry with its covariance out, and
  "use the calibrated model" (``app.dashboard.calibration_panel``).
- Closed-loop fine positioning: a target, a tolerance and a run/stop pair; the
  convergence plot fills in as the loop measures. It moves the backend, so it is offered
  only where the backend allows motion.

Usage (the dashboard wires it)::

    panel = NextStepsPanel(server, backend, lambda: (shown.request, shown.result),
                           apply_settings=dashboard.apply_settings)

Long jobs run on their own thread; callbacks only start them or assign handle values.
The maths is in ``kinematics``; the figures in ``app.formats.figures_nextsteps``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from app.dashboard.calibration_panel import CalibrationSection, UseBudget
from app.dashboard.figures import empty_figure
from app.dashboard.files import ReportsFolder, send_download
from app.dashboard.safety import on_stop
from app.formats.encoders import (
    ENCODER_COLUMNS,
    encoder_notes,
    encoder_summary,
    encoder_table,
)
from app.formats.figures_nextsteps import (
    convergence_figure,
    encoder_histogram_figure,
    tracker_overlay_figure,
)
from app.formats.request import AnalysisRequest, AnalysisSettings
from app.formats.tracker import (
    FileFormatError,
    Measurements,
    Recording,
    read_measurements,
    read_recording,
    read_transform,
    write_recording,
)
from app.formats.units import DEG_TO_RAD, M_TO_UM, MM_TO_M, RAD_TO_DEG, UM_TO_M
from app.workflows.encoders import record_joints
from app.workflows.finepos import FinePositioningRun, run_fine_positioning
from hardware.base import Backend, BackendError, MotionNotAllowedError
from hardware.tracker import (
    DEFAULT_TRACKER2BASE,
    SimulatedTracker,
    backend_pose_source,
    simulate_measurements,
)
from kinematics.encoders import EncoderStatistics, encoder_statistics
from kinematics.fine_positioning import FineStep, approach_joints, noise_floor_m
from kinematics.frames import dh_base_to_urdf_base, matrix_to_wxyz, rotation_dh_to_urdf
from kinematics.registration import RigidTransform
from kinematics.results import UncertaintyResult
from kinematics.tracker_compare import (
    TrackerComparison,
    compare_measurements,
    ellipsoid_from_covariance,
    tracker_standard_uncertainty_m,
)

CurrentState = Callable[[], tuple[AnalysisRequest, UncertaintyResult | None]]
"""Returns the dashboard's current request (the robot model in use included) and its
result (None while computing)."""

MEASURED_RGB = (31, 119, 180)
PREDICTED_RGB = (214, 39, 40)
MID_TRAVEL_M = np.full(3, 0.0254)
SIMULATED_READINGS = 200
# Fixed joint errors of the simulated arm (deg, standard deviation), so that the closed
# loop has a real miss to correct; a real UR5 is off by tenths of a millimetre.
SIM_ARM_ERROR_DEG = 0.05


ENCODER_MARKDOWN_COLUMNS = (0, 2, 3, 4, 5, 6, 7, 8)
"""The columns of ``app.formats.encoders.encoder_table`` the side panel has room for."""


def encoder_markdown(stats: EncoderStatistics) -> str:
    """Return the statistics of a recording as a markdown table (urad, deg)."""

    def cells(row: tuple[str, ...]) -> str:
        return "| " + " | ".join(row[c] for c in ENCODER_MARKDOWN_COLUMNS) + " |"

    rows = [
        f"**{encoder_summary(stats)}**",
        "",
        cells(ENCODER_COLUMNS),
        "|" + "---|" * len(ENCODER_MARKDOWN_COLUMNS),
        *(cells(row) for row in encoder_table(stats)),
        "",
        *(f"- {n}" for n in encoder_notes(stats)),
    ]
    return "\n".join(rows)


def comparison_markdown(comparison: TrackerComparison, u_m: float) -> str:
    """Return the tracker comparison as markdown (um)."""
    low, high = comparison.fraction_interval_95
    verdict = "consistent with" if comparison.consistent else "**not** consistent with"
    rows = [
        f"**{comparison.fraction_inside_95:.1%}** of {comparison.measurements} readings inside "
        f"the predicted 95 % ellipsoid (interval {low:.1%}–{high:.1%}: {verdict} 95 %).",
        f"Tracker u = {u_m * M_TO_UM:.1f} µm per coordinate (MPE/√3).",
        "",
        "| axis | offset (µm) | measured σ | model σ | model + tracker σ |",
        "|---|---|---|---|---|",
    ]
    for k, axis in enumerate("xyz"):
        rows.append(
            f"| {axis} | {comparison.mean_offset_m[k] * M_TO_UM:+.1f} "
            f"| {comparison.measured_std_m[k] * M_TO_UM:.3g} "
            f"| {comparison.predicted_std_m[k] * M_TO_UM:.3g} "
            f"| {comparison.combined_std_m[k] * M_TO_UM:.3g} |"
        )
    return "\n".join(rows)


class NextStepsPanel:
    """The "Next steps" tab on a viser server.

    Args:
        server: The viser server (its GUI and scene are shared by every browser).
        backend: The machine: read for recordings, moved by the closed loop.
        current: Returns the current analysis request and result.
        tab_group: Where to add the tab; None makes a tab group of its own.
        apply_settings: Called with new settings when the user takes the fitted encoder
            sigmas into the analysis; None hides that button.
        use_budget: Called with a budget file's bytes and a name to load it into the
            analysis (the calibrated model); None hides that button.
        tracker2base: Where the simulated tracker stands, and the registration used
            until one is uploaded.
        seed: Seed of the simulated tracker and arm errors.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        backend: Backend,
        current: CurrentState,
        *,
        tab_group: viser.GuiTabGroupHandle | None = None,
        apply_settings: Callable[[AnalysisSettings], object] | None = None,
        use_budget: UseBudget | None = None,
        tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
        seed: int | None = None,
        files: ReportsFolder | None = None,
    ) -> None:
        self.server = server
        self.files = files if files is not None else ReportsFolder(Path("augur-reports"))
        self.backend = backend
        self.current = current
        self.apply_settings = apply_settings
        self.tracker2base = tracker2base
        self.rng = np.random.default_rng(seed)
        self.arm_error_rad = self.rng.normal(0.0, SIM_ARM_ERROR_DEG * DEG_TO_RAD, 6)
        self.recording: Recording | None = None
        self.stats: EncoderStatistics | None = None
        self.measurements: Measurements | None = None
        self.comparison: TrackerComparison | None = None
        self.run: FinePositioningRun | None = None
        self._record_stop = threading.Event()
        self._loop_stop = threading.Event()
        self._busy_lock = threading.Lock()
        self._busy: set[str] = set()
        self._steps: list[FineStep] = []
        self._points_base = np.zeros((0, 3))
        self._nominal = np.zeros(3)

        gui = server.gui
        group = tab_group if tab_group is not None else gui.add_tab_group()
        with group.add_tab("Next steps"):
            with gui.add_folder("Encoder statistics"):
                self.seconds = gui.add_number("Seconds", 10.0, min=0.5, max=600.0, step=0.5)
                self.record_button = gui.add_button("Record joints at standstill")
                self.record_stop = gui.add_button("Stop recording", disabled=True)
                self.record_progress = gui.add_progress_bar(0.0)
                self.upload_recording = gui.add_upload_button(
                    "Analyse a recording (CSV)…", mime_type="text/csv"
                )
                self.encoder_status = gui.add_markdown("")
                self.encoder_plot = gui.add_plotly(empty_figure(), aspect=1.9)
                self.use_sigmas = gui.add_button(
                    "Use the fitted sigmas", disabled=True, visible=apply_settings is not None
                )
                self.save_path = gui.add_text(
                    "Save as", "encoders", hint="a file name; saved in the reports folder"
                )
                self.save_button = gui.add_button("Save recording", disabled=True)
            with gui.add_folder("Laser tracker"):
                self.upload_transform = gui.add_upload_button(
                    "Import transform (JSON)…", mime_type="application/json"
                )
                self.upload_measurements = gui.add_upload_button(
                    "Import measurements (CSV)…", mime_type="text/csv"
                )
                self.simulate_button = gui.add_button(
                    f"Simulate {SIMULATED_READINGS} AT960 readings"
                )
                self.magnification = gui.add_number(
                    "Magnification", 100.0, min=1.0, max=1e5, step=1.0
                )
                self.tracker_status = gui.add_markdown(
                    f"Registration: simulated tracker "
                    f"{np.linalg.norm(tracker2base.translation_m):.2f} m from the base."
                )
                self.tracker_plot = gui.add_plotly(empty_figure(), aspect=2.2)
            with gui.add_folder("Calibration from tracker pairs", expand_by_default=False):
                self.calibration = CalibrationSection(
                    gui, lambda: self.current()[0], self._start, use_budget, self.rng, tracker2base
                )
            with gui.add_folder("Closed-loop fine positioning"):
                self.target = gui.add_vector3("Target (mm)", (-600.0, -200.0, 300.0), step=0.1)
                self.tolerance = gui.add_number("Tolerance (µm)", 25.0, min=0.1, max=1e4, step=0.5)
                self.readings = gui.add_number("Readings per step", 10, min=1, max=100, step=1)
                self.max_iterations = gui.add_number("Max corrections", 10, min=0, max=50, step=1)
                can_move = backend.motion_allowed
                self.run_button = gui.add_button(
                    "Run closed loop",
                    disabled=not can_move,
                    hint=None if can_move else "the backend was started without motion",
                )
                self.stop_button = gui.add_button("Stop", color="red")
                self.loop_status = gui.add_markdown(
                    ""
                    if can_move
                    else "*Motion is off: start the server with motion "
                    "allowed to run the closed loop.*"
                )
                self.loop_plot = gui.add_plotly(empty_figure(), aspect=0.9)

        self.measured_cloud = server.scene.add_point_cloud(
            "/next_steps/measured",
            points=np.zeros((1, 3), np.float32),
            colors=MEASURED_RGB,
            point_size=0.003,
            point_shape="circle",
            visible=False,
        )
        self.predicted_ellipsoid = server.scene.add_icosphere(
            "/next_steps/predicted_95",
            radius=1.0,
            color=PREDICTED_RGB,
            opacity=0.3,
            subdivisions=3,
            visible=False,
        )

        self.record_button.on_click(lambda _e: self._start("record", self.record))
        self.record_stop.on_click(lambda _e: self._record_stop.set())
        self.upload_recording.on_upload(lambda _e: self._upload_recording())
        self.use_sigmas.on_click(lambda _e: self.take_fitted_sigmas())
        self.save_button.on_click(self._on_save)
        self.upload_transform.on_upload(lambda _e: self._upload_transform())
        self.upload_measurements.on_upload(lambda _e: self._upload_measurements())
        self.simulate_button.on_click(lambda _e: self._start("tracker", self.simulate))
        self.magnification.on_update(lambda _e: self.draw_tracker())
        self.run_button.on_click(lambda _e: self._start("loop", self.run_closed_loop))
        on_stop(self.stop_button, self.stop_loop)  # never queued behind other callbacks

    # --- jobs -----------------------------------------------------------------------------

    def _start(self, name: str, job: Callable[[], object]) -> None:
        """Run ``job`` on its own thread unless a job of that name is running."""
        with self._busy_lock:
            if name in self._busy:
                return
            self._busy.add(name)

        def work() -> None:
            try:
                job()
            finally:
                with self._busy_lock:
                    self._busy.discard(name)

        threading.Thread(target=work, name=f"augur-next-{name}", daemon=True).start()

    # --- encoders -------------------------------------------------------------------------

    def record(self) -> None:
        """Record the joints for the chosen seconds, then analyse (blocks; run in a thread)."""
        self._record_stop.clear()
        self.record_button.disabled = True
        self.record_stop.disabled = False
        seconds = float(self.seconds.value)
        self.encoder_status.content = f"*Recording {seconds:g} s: keep the arm still…*"

        def progress(elapsed: float, total: float, count: int) -> None:
            # viser's props typing marks ``value`` read-only; the handle's setter syncs it.
            self.record_progress.value = min(100.0, 100.0 * elapsed / total)  # type: ignore[misc]

        try:
            recording = record_joints(
                self.backend, seconds, progress=progress, stop=self._record_stop
            )
        except (BackendError, ValueError) as exc:
            self.encoder_status.content = f"**Recording failed:** {exc}"
            return
        finally:
            self.record_button.disabled = False
            self.record_stop.disabled = True
        self.analyse(recording)

    def analyse(self, recording: Recording) -> None:
        """Show the statistics and histograms of a recording."""
        try:
            stats = encoder_statistics(recording.t_s, recording.q_rad)
        except ValueError as exc:
            self.encoder_status.content = f"**Cannot analyse:** {exc}"
            return
        self.recording, self.stats = recording, stats
        self.encoder_status.content = encoder_markdown(stats)
        self.encoder_plot.figure = encoder_histogram_figure(recording.q_rad, stats, columns=2)
        self.use_sigmas.disabled = False
        self.save_button.disabled = False

    def _upload_recording(self) -> None:
        upload = self.upload_recording.value
        try:
            recording = read_recording(upload.name, text=upload.content.decode("utf-8-sig"))
        except (FileFormatError, UnicodeDecodeError) as exc:
            self.encoder_status.content = f"**Cannot read {upload.name}:** {exc}"
            return
        self.analyse(recording)

    def take_fitted_sigmas(self) -> None:
        """Put the recording's fitted joint sigmas (deg) into the analysis."""
        if self.stats is None or self.apply_settings is None:
            return
        request, _ = self.current()
        sigma_deg = tuple(float(s) for s in self.stats.std_rad * RAD_TO_DEG)
        self.apply_settings(request.settings.replace(joint_sigma_deg=sigma_deg))

    def _on_save(self, event: viser.GuiEvent) -> None:
        self.save_recording_for(event.client)

    def save_recording_for(self, client: viser.ClientHandle | None) -> Path | None:
        """Save the last recording in the reports folder under a server-made name (the
        box gives at most the stem) and send it to ``client`` as a download."""
        path = self.files.new_path(self.save_path.value, ".csv", default="encoders")
        if not self.save_recording(path):
            return None
        send_download(client, path.name, path.read_bytes())
        return path

    def save_recording(self, path: Path) -> bool:
        """Write the last recording to ``path`` (never over an existing file)."""
        if self.recording is None:
            return False
        try:
            write_recording(path, self.recording.t_s, self.recording.q_rad)
        except ValueError as exc:
            self.encoder_status.content = f"**Not saved:** {exc}"
            return False
        self.encoder_status.content = (
            f"Saved {self.recording.t_s.size} readings as `{path.name}` in the reports folder."
        )
        return True

    # --- tracker --------------------------------------------------------------------------

    def _upload_transform(self) -> None:
        upload = self.upload_transform.value
        try:
            self.tracker2base = read_transform(upload.name, text=upload.content.decode("utf-8"))
        except (FileFormatError, UnicodeDecodeError) as exc:
            self.tracker_status.content = f"**Cannot read {upload.name}:** {exc}"
            return
        self.tracker_status.content = f"Registration from `{upload.name}`."
        if self.measurements is not None:
            self.compare()

    def _upload_measurements(self) -> None:
        upload = self.upload_measurements.value
        try:
            measurements = read_measurements(upload.name, text=upload.content.decode("utf-8-sig"))
        except (FileFormatError, UnicodeDecodeError) as exc:
            self.tracker_status.content = f"**Cannot read {upload.name}:** {exc}"
            return
        self.measurements = measurements
        self.compare()
        if measurements.notes:
            self.tracker_status.content += "\n\n" + "\n".join(
                f"**Warning:** {note}" for note in measurements.notes
            )

    def simulate(self) -> None:
        """Simulate AT960 readings of repeated approaches to the current pose, and compare."""
        request, _ = self.current()
        readings = simulate_measurements(
            request.robot, request.inputs, SIMULATED_READINGS, self.rng, self.tracker2base
        )
        self.measurements = Measurements(readings.points_tracker_m, None, readings.t_s)
        self.compare()

    def compare(self) -> None:
        """Compare the measurements with the current result and draw them."""
        _, result = self.current()
        if self.measurements is None:
            return
        if result is None:
            self.tracker_status.content = "*Waiting for the analysis to finish.*"
            return
        points_tracker = self.measurements.points_tracker_m
        distance = float(np.linalg.norm(points_tracker, axis=1).mean())
        u = float(tracker_standard_uncertainty_m(distance))
        points_base = self.tracker2base.apply(points_tracker)
        try:
            comparison = compare_measurements(
                points_base, result.mean_m, result.covariance_m2, u**2 * np.eye(3)
            )
        except ValueError as exc:
            self.tracker_status.content = f"**Cannot compare:** {exc}"
            return
        self.comparison = comparison
        self._points_base = points_base
        self._nominal = np.asarray(result.nominal_position_m)
        self.tracker_status.content = comparison_markdown(comparison, u)
        self.tracker_plot.figure = tracker_overlay_figure(
            points_base, comparison, result, columns=1
        )
        self.draw_tracker()

    def draw_tracker(self) -> None:
        """Draw the measured points and the predicted 95 % ellipsoid, magnified."""
        if self.comparison is None:
            return
        factor = float(self.magnification.value)
        nominal = self._nominal
        magnified = nominal + factor * (self._points_base - nominal)
        ellipsoid = ellipsoid_from_covariance(
            nominal + factor * (self.comparison.predicted_mean_m - nominal),
            factor**2 * self.comparison.combined_covariance_m2,
        )
        with self.server.atomic():
            self.measured_cloud.points = dh_base_to_urdf_base(magnified).astype(np.float32)
            self.measured_cloud.visible = True
            self.predicted_ellipsoid.position = tuple(dh_base_to_urdf_base(ellipsoid.center_m))
            self.predicted_ellipsoid.wxyz = tuple(
                matrix_to_wxyz(rotation_dh_to_urdf(ellipsoid.axes))
            )
            # A zero semi-axis gets a 1 nm floor so the node stays drawable.
            sx, sy, sz = (float(v) for v in np.maximum(ellipsoid.semi_axes_m, 1e-9))
            self.predicted_ellipsoid.scale = (sx, sy, sz)
            self.predicted_ellipsoid.visible = True

    # --- closed loop ----------------------------------------------------------------------

    def run_closed_loop(self) -> None:
        """Run the closed loop to the target (blocks; run in a thread)."""
        if not self.backend.motion_allowed:
            self.loop_status.content = "**Closed loop refused:** motion was not allowed"
            return
        self._loop_stop.clear()
        self._steps = []
        self.run_button.disabled = True
        target = np.asarray(self.target.value, dtype=np.float64) * MM_TO_M
        tolerance = float(self.tolerance.value) * UM_TO_M
        readings = int(self.readings.value)
        try:
            request, _ = self.current()
            robot = request.robot
            joints = approach_joints(robot, request.joints_rad, MID_TRAVEL_M, target)
            tracker = SimulatedTracker(
                robot,
                backend_pose_source(self.backend),
                self.tracker2base,
                joint_offset_rad=self.arm_error_rad,
                seed=int(self.rng.integers(2**31)),
            )
            # The floor line until the run reports its own: the tracker's distance to the
            # target, known from the registration before anything is measured.
            distance = float(np.linalg.norm(self.tracker2base.inverse().apply(target)))
            floor_guess = noise_floor_m(tracker.standard_uncertainty_m(distance), readings)
            self.loop_plot.figure = convergence_figure([], tolerance, floor_guess)
            self.loop_status.content = (
                f"*Approaching the target; then {readings} readings at 10 Hz per step…*"
            )

            def on_step(step: FineStep) -> None:
                self._steps.append(step)
                self.loop_status.content = (
                    f"step {step.iteration}: |error| {step.error_norm_m * M_TO_UM:.1f} µm"
                )
                self.loop_plot.figure = convergence_figure(self._steps, tolerance, floor_guess)

            run = run_fine_positioning(
                self.backend,
                tracker,
                robot,
                self.tracker2base,
                target,
                joints,
                tolerance_m=tolerance,
                readings=readings,
                max_iterations=int(self.max_iterations.value),
                on_step=on_step,
                stop=self._loop_stop,
            )
        except (ValueError, BackendError, MotionNotAllowedError) as exc:
            self.backend.stop()
            self.loop_status.content = f"**Closed loop refused or failed:** {exc}"
            return
        finally:
            self.run_button.disabled = not self.backend.motion_allowed
        self.run = run
        self.loop_status.content = (
            f"**{run.reason}**: {run.message} (final {run.final_error_m * M_TO_UM:.1f} µm, "
            f"noise floor {run.noise_floor_m * M_TO_UM:.1f} µm)"
        )
        self.loop_plot.figure = convergence_figure(
            run.steps, run.tolerance_m, run.noise_floor_m, run.reason
        )

    def stop_loop(self) -> None:
        """Stop the closed loop and the machine now."""
        self._loop_stop.set()
        self.backend.stop()
