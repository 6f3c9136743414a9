"""The dashboard: wires controls, the coalescing worker, the scene, figures and reports.

State flow. Every control change calls ``request_update``: the handles are read into an
``AnalysisSettings`` and, with the robot model in use (nominal, or the DH table the UR
controller publishes), into one ``AnalysisRequest``, checked and converted to SI once (a
bad value names its box, and the last good state stays on screen). That request goes to
the simulated backend, to the single ``CoalescingWorker`` and, once shown, to the report
bundle and the Next steps panel. The worker computes the newest request only and calls
``_show`` with increasing versions, so a stale result is never drawn after a newer one.
Display settings (magnification, PDF panel input, statistics unit, cloud, frames,
camera) are each browser's own (``app.dashboard.display``, ``app.dashboard.camera``):
changing one redraws the last good result in that browser only, without recomputing.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
import viser

from app.dashboard import client_fixes, icons, plotly_loader, prop_hints
from app.dashboard.camera import BrowserView, ViewState
from app.dashboard.compute import (
    DASHBOARD_MIN_SAMPLES,
    Computed,
    chain_model,
    compute,
    robot_model,
)
from app.dashboard.controls import (
    DEFAULT_SETTINGS,
    PRESETS,
    Controls,
    box_label,
    build_controls,
    on_any,
)
from app.dashboard.debounce import FIGURE_DELAY_S, STREAM_GAP_S, Debounce
from app.dashboard.display import DEFAULT_MAGNIFICATION, BrowserDisplay, Places
from app.dashboard.editors import SharedEdits
from app.dashboard.figures import budget_figure, pdf_figure, plot_config, report_figure
from app.dashboard.files import ReportLimits, ReportsFolder, bundle_zip, send_download
from app.dashboard.geometry import (
    URDF_ROBOT,
    cloud_points,
    drawn_factor,
    load_stage_geometry,
    thickness_note,
)
from app.dashboard.machine import MachinePanel
from app.dashboard.nextsteps import NextStepsPanel
from app.dashboard.plan_panel import PlanPanel
from app.dashboard.scene import RobotScene, offer_light_rendering, start_light
from app.dashboard.tables import summary_markdown
from app.dashboard.worker import CoalescingWorker, Outcome
from app.formats.budget import UncertaintyBudget
from app.formats.report import FIGURE_TITLES, ReportBundle, save_report
from app.formats.report_page import inputs_caption
from app.formats.request import (
    AnalysisRequest,
    AnalysisSettings,
    DhSource,
    FieldError,
    build_request,
    lotus_unavailable_reason,
)
from app.formats.units import M_TO_MM, RAD_TO_DEG
from hardware.base import Backend, BackendError, CalibrationSource, PoseSettable
from hardware.ur_calibration import UrCalibration
from kinematics.chain import Chain, build_chain
from kinematics.model import AugmentedRobot
from kinematics.results import UncertaintyResult
from kinematics.robots import controller_dh

# Initial camera: looking at the arm's working volume from the front left, z up.
CAMERA_POSITION = (1.2, -1.15, 0.75)
CAMERA_LOOK_AT = (0.32, 0.04, 0.2)
CAMERA_FOV_RAD = 0.7
"""A 40 deg field of view: little perspective distortion, the arm fills the view."""
RENDER_SIZE = (960, 1280)
"""(height, width) in px of the 3-D view saved in a report bundle."""
PANEL_WIDTH_PX = 400
"""Width of the docked control panel (and the figure panel under it), px."""
RENDER_TIMEOUT_S = 20.0
"""How long a report waits for the browser's render of the 3-D view."""
REPORT_PDF_SIZE = (1000, 840)
REPORT_BUDGET_SIZE = (1000, 720)
"""(width, height) in px of the report figures (PNG exported at scale 2)."""


@dataclass(frozen=True)
class Shown:
    """The last good state on screen: what ``redraw`` and the report use."""

    version: int
    computed: Computed


class Dashboard:
    """The augur dashboard on a viser server.

    Args:
        server: The viser server (shared by all browsers).
        backend: The machine backend; the simulated one is told the slider pose.
        reports_dir: Where report bundles go.
        initial: Start state.
        png_figures: Also export the figures as PNG in report bundles (kaleido + Chrome).
        live: The backend is real hardware: the pose sliders mirror the machine.
        allow_motion: Offer the motion button (live only).
        assets_dir: Folder with the stage geometry; default the repository's assets/.
        open_backend: Opens a backend by kind (``"sim"``, ``"live"``) for the backend
            switch; None where no live hardware is configured (no switch is offered).
        stream_gap_s: Results closer than this (s) are one stream, whose figures wait
            until it rests (``app.dashboard.debounce``); 0 takes every result alone
            (``FIGURE_DELAY_S``), for a caller that waits for each result before the next.
        figure_delay_s: The quiet time before a lone result's figures are drawn
            (``FIGURE_DELAY_S``: a user's next keystroke within it costs no redraw); 0
            draws them at once, for a caller that changes nothing while it waits.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        backend: Backend,
        reports_dir: Path,
        initial: AnalysisSettings = DEFAULT_SETTINGS,
        png_figures: bool = True,
        live: bool = False,
        allow_motion: bool = False,
        assets_dir: Path | None = None,
        open_backend: Callable[[str], Backend] | None = None,
        stream_gap_s: float = STREAM_GAP_S,
        figure_delay_s: float = FIGURE_DELAY_S,
    ) -> None:
        self.server = server
        self.backend = backend
        self._open_backend = open_backend
        self._switch_lock = threading.RLock()  # reverting the dropdown re-enters
        # The controller's DH table while it is selected, its host, and the models built
        # on it (by robot name).
        self._calibration: UrCalibration | None = None
        self._ur_host: str | None = None
        self._controller_models: dict[str, tuple[AugmentedRobot, Chain]] = {}
        self.reports_dir = Path(reports_dir)
        self.files = ReportsFolder(self.reports_dir)  # every file goes here, server-named
        self.report_limits = ReportLimits()
        self.png_figures = png_figures
        self._display_lock = threading.RLock()
        # Browsers that connect together are welcomed one at a time: each adds its own
        # controls inside the shared tabs (``with tab:``), which viser lets one thread
        # enter at a time, refusing the other (a browser left without its controls).
        self._welcome_lock = threading.Lock()
        self._submit_lock = threading.Lock()
        self._suspended = 0
        self.shown: Shown | None = None
        # Each browser's own light-rendering box, by client id (see scene.offer_light_rendering).
        self.light_boxes: dict[int, viser.GuiCheckboxHandle] = {}
        self._reframe_at: int | None = None  # reframe the cameras once this version shows
        self.last_error: str | None = None

        icons.read_once()  # viser opened its icons' zip again for each icon: 0.2 s a start
        prop_hints.evaluate_once()  # viser evaluated each handle's type hints anew
        plotly_loader.install(server)  # before the first plot: plotly.js once a page, later
        server.gui.configure_theme(control_width="large", show_share_button=False, dark_mode=False)
        server.gui.main_panel.dock_right()
        # A fixed width: the docked panel's width otherwise followed its content and
        # changed between page loads at the same viewport.
        server.gui.main_panel.set_width(PANEL_WIDTH_PX)
        start_light(server)
        robot = robot_model(initial.robot)
        self.scene = RobotScene(
            server, travel_m=robot.stage.travel_m, geometry=load_stage_geometry(assets_dir)
        )
        gui = server.gui
        self.machine = MachinePanel(
            gui,
            backend,
            live,
            allow_motion,
            self._mirror_pose,
            self._target_pose,
            on_switch=None if open_backend is None else self.switch_backend,
            on_dh=self.select_dh if (live or open_backend is not None) else None,
        )
        self.controls: Controls = build_controls(server.gui, robot.limits, initial)
        self.request: AnalysisRequest = self.build(initial)  # the newest accepted request
        self.controls.set_pose_editable(not self.machine.mirroring)
        # Encoders, laser tracker and closed loop (paper, section 4) as one more tab.
        self.next_steps = NextStepsPanel(
            server,
            backend,
            self._current,
            tab_group=self.controls.tabs,
            apply_settings=self.apply_settings,
            use_budget=self.load_budget_file,
            files=self.files,
        )
        # The least-uncertain configurations for a target (issue 13) as one more tab.
        self.plan = PlanPanel(
            server,
            lambda: self._current()[0],  # the AnalysisRequest on screen
            self.apply_settings,
            tab_group=self.controls.tabs,
            machine=self.machine,
        )
        if self.machine.edit_target is not None:
            self.machine.edit_target.on_update(
                lambda _e: self.controls.set_pose_editable(not self.machine.mirroring)
            )
        self.message = gui.add_markdown("")
        self.edits = SharedEdits(gui.add_markdown(""), server.get_clients)
        with gui.add_folder("Statistics (stage end point, DH base frame)") as stats_folder:
            # Each browser's unit box and table go first (app.dashboard.display).
            self.summary = gui.add_markdown("")
        self.command = gui.add_markdown("")
        # The figures get a panel of their own under the controls, so that they are on
        # screen at 1366 x 768 without scrolling past the controls.
        self.results_panel = gui.add_panel()
        # The PDF tab holds each browser's own figure (its panel (a) input).
        self.places = Places(
            view_tab=self.controls.view_tab,
            pdf_tab=self.results_panel.add_tab("PDFs (paper Fig. 4)"),
            stats_folder=stats_folder,
            stats_order=float(self.summary.order) - 0.5,
        )
        with self.results_panel.add_tab("Uncertainty budget"):
            self.budget_plot = gui.add_plotly(
                go.Figure(), config=plot_config("augur-budget"), aspect=1.4
            )
        self.results_panel.dock_below(gui.main_panel)
        client_fixes.install(server)

        self.figure_debounce = Debounce(
            self._draw_held_figures, delay_s=figure_delay_s, stream_gap_s=stream_gap_s
        )
        self.worker: CoalescingWorker[AnalysisRequest, Computed] = CoalescingWorker(
            compute, self._show
        )
        c = self.controls
        on_any(c.analysis_handles, self.request_update)
        for handle in c.analysis_handles:
            handle.on_update(self._edit_recorder(str(handle.label)))
        c.same_sigma.on_update(lambda _e: self._mirror_sigma())
        c.joint_sigma[0].on_update(lambda _e: self._mirror_sigma())
        c.preset.on_update(lambda _e: self._apply(PRESETS[str(c.preset.value)]))
        c.reset.on_click(lambda _e: self._apply(DEFAULT_SETTINGS))
        c.report.on_click(self._report)
        c.frame.on_click(lambda _e: self.frame_cameras())
        self.views: dict[int, BrowserView] = {}
        self.displays: dict[int, BrowserDisplay] = {}
        c.budget.upload.on_upload(self._on_budget_upload)
        c.budget.apply.on_click(self._on_apply_correlations)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self.request_update()
        self.machine.start()

    # --- state ------------------------------------------------------------------------

    @contextmanager
    def _quiet(self) -> Iterator[None]:
        """Suspend ``request_update`` while several handles are set from Python."""
        with self._submit_lock:
            self._suspended += 1
        try:
            yield
        finally:
            with self._submit_lock:
                self._suspended -= 1

    def build(self, settings: AnalysisSettings) -> AnalysisRequest:
        """Return the request of ``settings`` on the robot model in use (checked, SI).

        Raises:
            FieldError: naming the field of a bad value.
        """
        robot, chain, source = self._model_in_use(settings.robot)
        return build_request(
            settings,
            robot,
            dh_source=source,
            ur_host=self._ur_host,
            chain=chain,
            min_samples=DASHBOARD_MIN_SAMPLES,
        )

    def _model_in_use(self, name: str) -> tuple[AugmentedRobot, Chain, DhSource]:
        """Return (robot, chain, DH source) of robot ``name``: nominal or the controller's."""
        cal = self._calibration
        if cal is None:
            return robot_model(name), chain_model(name), "nominal"
        model = self._controller_models.get(name)
        if model is None:
            nominal = robot_model(name)
            robot = AugmentedRobot(
                dh=controller_dh(nominal.dh, cal.delta_theta, cal.a, cal.d, cal.alpha),
                stage=nominal.stage,
            )
            model = self._controller_models[name] = (robot, build_chain(robot))
        return model[0], model[1], "controller"

    def request_update(self) -> int | None:
        """Read the controls into a request and submit it; return the version, None if rejected.

        A refused value is named in the message and the controls go back to the last
        good state, so that what they show is what the results are for.
        """
        with self._submit_lock:
            if self._suspended:
                return None
            settings = self.controls.read()
            self._update_method_note(settings)
            try:
                self.controls.check_boxes()
                request = self.build(settings)
            except ValueError as exc:  # FieldError names its box; a budget error is its own
                refused = box_label(exc) if isinstance(exc, FieldError) else str(exc)
            else:
                self._set_message(None)
                self.request = request
                self._tell_backend(request)
                return self.worker.submit(request)
        good = self.request.settings if self.request is not None else None
        self._set_message(
            f"{refused}: refused. "
            + ("Showing the last good state; the controls are back at it." if good else "")
        )
        if good is not None:
            with self._quiet():
                self.controls.show(good)
        return None

    def apply_settings(self, settings: AnalysisSettings) -> int | None:
        """Put ``settings`` into the controls (a preset or reset), analyse it once, reframe."""
        with self._quiet():
            self.controls.show(settings)
        version = self.request_update()
        if version is not None:
            self._reframe_at = version
        return version

    def _on_budget_upload(self, event: viser.GuiEvent[viser.GuiUploadButtonHandle]) -> None:
        self.load_budget(event.target.value)

    def load_budget(self, uploaded: object) -> int | None:
        """Load an uploaded budget file into the σ tab and analyse it; errors go to the panel."""
        name = str(getattr(uploaded, "name", "budget file"))
        return self.load_budget_file(bytes(getattr(uploaded, "content", b"")), name)

    def load_budget_file(self, content: bytes, name: str) -> int | None:
        """Load a budget file's bytes (an upload, the calibrated model) and analyse it."""
        try:
            budget = self.controls.budget.load(bytes(content), name)
        except ValueError:
            return None  # the panel shows why; the last good state stays on screen
        return self.use_budget(budget)

    def _on_apply_correlations(self, _event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self.apply_correlations()

    def apply_correlations(self) -> int | None:
        """Analyse with the correlations box of the σ tab; a bad pair is shown there."""
        try:
            self.controls.budget.apply_pairs()
        except ValueError:
            return None  # the panel shows why; the last good state stays on screen
        return self.request_update()

    def use_budget(self, budget: UncertaintyBudget, name: str | None = None) -> int | None:
        """Put ``budget`` (a file read by ``augur serve --budget``) into the σ tab, analyse it."""
        if name is not None:
            self.controls.budget.accept(budget, name)
        with self._quiet():
            self.controls.show_budget_file(budget)
        version = self.request_update()
        if version is not None:
            self._reframe_at = version
        return version

    def _apply(self, settings: AnalysisSettings) -> None:
        self.apply_settings(settings)

    def _report(self, event: viser.GuiEvent) -> None:
        # Within the limits on bundles a minute and renders at once (app.dashboard.files).
        self.report_limits.run(event.client, self.save_report_for)

    def frame_cameras(self) -> None:
        """Point every browser's camera at the arm and the end point of the shown state."""
        with self._display_lock:
            if self.shown is not None:
                self.scene.frame_clients(self.shown.computed.pose)

    def _mirror_sigma(self) -> None:
        with self._quiet():
            self.controls.mirror_same_sigma()
        self.request_update()

    def _current(self) -> tuple[AnalysisRequest, UncertaintyResult | None]:
        """Return the state on screen (request, result), or the newest request before it."""
        with self._display_lock:
            shown = self.shown
        if shown is None:
            return self.request, None
        return shown.computed.request, shown.computed.result

    def switch_backend(self, kind: str) -> None:
        """Switch to the simulated (``"sim"``) or the live backend; a failure is shown."""
        if self._open_backend is None:
            return
        live = kind == "live"
        with self._switch_lock:
            if live == self.machine.live:
                return
            try:
                new = self._open_backend(kind)
            except (ValueError, BackendError) as exc:
                self.machine.message = f"**cannot open the {kind} backend**: {exc}"
                self.machine.show_backend("live" if self.machine.live else "sim")
                return
            old = self.backend
            self.backend = new
            self.next_steps.backend = new
            self.machine.set_backend(new, live)
            if not live:
                self._use_calibration(None, None)
            self.controls.set_pose_editable(not self.machine.mirroring)
            if old.motion_allowed and not live:
                old.stop()  # nothing this dashboard started keeps moving unwatched
            old.close()
        self.request_update()

    def select_dh(self, choice: str) -> None:
        """Use the nominal DH table or the one the UR controller publishes; analyse again."""
        if choice == "controller":
            backend = self.backend
            try:
                if not isinstance(backend, CalibrationSource) or not self.machine.live:
                    raise BackendError("only a live UR5 publishes its calibration")
                cal = backend.read_ur_calibration()
            except (BackendError, ValueError) as exc:
                self.machine.message = f"**controller DH table not read**: {exc}"
                self.machine.show_dh("nominal")
                return
            # The host goes into the reproducing command line (--ur-host H --controller-dh).
            # Imported here: a calibration source is live, so ur_rtde is loaded already,
            # and the simulated dashboard never loads it.
            from hardware.live import LiveBackend

            host = backend.config.ur_host if isinstance(backend, LiveBackend) else None
            self._use_calibration(cal, host)
            robot, _, _ = self._model_in_use(self.request.settings.robot)
            self.machine.message = f"DH model: {robot.dh.name}"
        else:
            self._use_calibration(None, None)
            self.machine.message = "DH model: nominal"
        self.request_update()

    def _use_calibration(self, cal: UrCalibration | None, host: str | None) -> None:
        """Analyse on the controller's DH table ``cal`` (read from ``host``), or nominal."""
        with self._submit_lock:
            self._calibration, self._ur_host = cal, host
            self._controller_models = {}

    def _mirror_pose(self, joints_rad: np.ndarray | None, stage_m: np.ndarray | None) -> None:
        """Show a live machine reading (rad, m) in the pose sliders and analyse it.

        A device that is not configured or not read (None) keeps its slider values.
        """
        current = self.controls.read()
        settings = current
        if joints_rad is not None:
            settings = settings.replace(joints_deg=tuple((joints_rad * RAD_TO_DEG).tolist()))
        if stage_m is not None:
            settings = settings.replace(stage_mm=tuple((np.asarray(stage_m) * M_TO_MM).tolist()))
        with self._quiet():
            self.controls.show_pose(settings)
        self.request_update()

    def _target_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the pose of the newest request in SI (rad (6,), m (3,)) as a motion target."""
        request = self.request
        return request.joints_rad.copy(), request.stage_m.copy()

    def _tell_backend(self, request: AnalysisRequest) -> None:
        """Keep a simulated backend at the slider pose (it then reports that pose back)."""
        backend = self.backend
        if not isinstance(backend, PoseSettable) or self.machine.live:
            return
        try:
            backend.set_pose(request.joints_rad, request.stage_m)
        except BackendError:
            pass  # a simulation that stopped: its devices show as lost, with why (machine panel)

    def _update_method_note(self, settings: AnalysisSettings) -> None:
        reason = lotus_unavailable_reason(settings)
        self.controls.set_lotus_available(reason is None)
        lines = []
        if reason is not None:
            lines.append(f"*Not offered:* {reason}.")
        if settings.method == "mc":
            lines.append(f"Monte Carlo with {settings.samples:,} trials.")
        if settings.method == "lotus":
            lines.append(
                "lotus evaluates a grid (20,001 points for one uncertain input, 801 × 801 "
                "for two): the MC samples box does not apply."
            )
        # Trials matter to Monte Carlo and to the Monte Carlo check only.
        self.controls.samples.disabled = settings.method != "mc" and not settings.validate
        self.controls.method_note.content = " ".join(lines)

    def _set_message(self, text: str | None) -> None:
        self.last_error = text
        self.message.content = "" if text is None else f"**⚠ {text}**"

    # --- display ----------------------------------------------------------------------

    def _show(self, outcome: Outcome[AnalysisRequest, Computed]) -> None:
        """Worker callback: draw a new result, or report why it failed (worker thread)."""
        if outcome.error is not None:
            self._set_message(f"analysis failed: {outcome.error}. Showing the last good state.")
            return
        assert outcome.result is not None
        with self._display_lock:
            if self.shown is not None and outcome.version <= self.shown.version:
                return
            previous = self.shown
            self.shown = Shown(outcome.version, outcome.result)
            # The numbers and the scene follow every result; the figures, the browser's
            # most expensive redraw, once the results rest (``_draw_held_figures``).
            self._draw(outcome.result)
            self.figure_debounce.hold()
            if previous is not None:
                for view in self.views.values():
                    view.follow_end_point(
                        previous.computed.pose.end_point_m, outcome.result.pose.end_point_m
                    )
            if self._reframe_at is not None and outcome.version >= self._reframe_at:
                self._reframe_at = None
                self.scene.frame_clients(outcome.result.pose)

    def _draw_held_figures(self) -> None:
        """Draw the figures of the result on screen, once the results rest (timer thread).

        The debounce runs this only after a new result was shown (``_show``).
        """
        with self._display_lock:
            shown = self.shown
            if shown is None:
                return
            with self.server.atomic():
                for display in list(self.displays.values()):
                    with self._unless_gone(display.client.client_id):
                        display.draw_figures(shown.computed)
                self.budget_plot.figure = budget_figure(shown.computed.result.budget)

    def redraw(self, display: BrowserDisplay | None = None) -> None:
        """Redraw the last good result in ``display``'s browser (every browser: None)."""
        with self._display_lock:
            if self.shown is None:
                return
            computed = self.shown.computed
            targets = list(self.displays.values()) if display is None else [display]
            for one in targets:
                self._draw_browser(one, computed, figures=True)

    def figures(
        self, computed: Computed, for_report: bool = False, pdf_input: int = 0
    ) -> dict[str, go.Figure]:
        """Return the PDF and budget figures of ``computed``, input ``pdf_input`` in panel (a).

        The figure panel and a report both get the paper's 2 x 2 grid; a report at a fixed
        print size with a title and a caption.
        """
        pdfs = pdf_figure(computed.result, pdf_input, columns=2)
        budget = budget_figure(computed.result.budget)
        if not for_report:
            return {"pdfs": pdfs, "budget": budget}
        caption = inputs_caption(computed.settings, computed.result.robot)
        return {
            "pdfs": report_figure(pdfs, FIGURE_TITLES["pdfs"], caption, *REPORT_PDF_SIZE),
            "budget": report_figure(budget, FIGURE_TITLES["budget"], caption, *REPORT_BUDGET_SIZE),
        }

    def _draw(self, computed: Computed) -> None:
        # One batch for every browser: the scene and the panel change in one render
        # (a software-WebGL browser pays each render); viser drops unchanged values. The
        # figures follow once the results rest (``_draw_held_figures``).
        with self.server.atomic():
            self._draw_batch(computed)

    @contextmanager
    def _unless_gone(self, client_id: int) -> Iterator[None]:
        """Run a drawing for browser ``client_id``; if it leaves meanwhile, drop the rest.

        viser takes a leaving browser off its client list first, then removes its
        controls, and refuses (RuntimeError) any assignment to a removed control: a
        browser closed while it was being drawn is not an error. Any other is raised.
        """
        try:
            yield
        except RuntimeError:
            if client_id in self.server.get_clients():
                raise

    def _draw_browser(self, display: BrowserDisplay, computed: Computed, figures: bool) -> None:
        """Draw ``computed`` in one browser at its own display settings."""
        if display.client.client_id not in self.server.get_clients():
            return  # it left; its disconnect callback is on the way
        with self._unless_gone(display.client.client_id):
            factor = display.draw(computed, figures)
            view = self.views.get(display.client.client_id)
            if view is not None:
                cloud = cloud_points(computed.result, factor)
                view.update_scene(computed.pose.end_point_m, computed.pose.end_wxyz, cloud)

    def _draw_batch(self, computed: Computed) -> None:
        meshes = computed.settings.robot == URDF_ROBOT
        self.scene.set_pose(computed.request.joints_rad, computed.pose, meshes=meshes)
        for display in list(self.displays.values()):
            self._draw_browser(display, computed, figures=False)
        skeleton = (
            ""
            if meshes
            else f"\n\n*3-D view: no meshes for the {computed.settings.robot}; "
            "drawn as its DH skeleton.*"
        )
        self.summary.content = (
            summary_markdown(computed.result)
            + skeleton
            + f"\n\nDH model: **{computed.result.robot}**."
        )
        request = computed.request
        settings = request.settings
        note = ""
        if settings.budget.entries or settings.budget.correlations or settings.group_scale:
            # Dozens of --input flags help nobody: the bundle's budget.toml holds them all.
            plain = settings.replace(
                budget_file="budget.toml",
                flag_budget=UncertaintyBudget(),
                file_budget=None,
                group_scale=(),
            )
            request = dataclasses.replace(request, settings=plain)
            note = " (budget.toml: written by *Save report bundle*)"
        self.command.content = f"Reproduce: `{request.to_command()}`{note}"

    # --- clients and reports -------------------------------------------------------------

    def _edit_recorder(self, label: str) -> Callable[[viser.GuiEvent], None]:  # type: ignore[type-arg]
        """Return the callback that records a browser's change of the input ``label``."""

        def record(event: viser.GuiEvent) -> None:  # type: ignore[type-arg]
            self.edits.record(event, label)

        return record

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._welcome_lock, self._unless_gone(client.client_id):
            self._welcome(client)

    def _welcome(self, client: viser.ClientHandle) -> None:
        """Give a new browser its own controls, camera and view, and draw the result."""
        light = offer_light_rendering(client)
        client.camera.fov = CAMERA_FOV_RAD
        client.camera.position = CAMERA_POSITION
        client.camera.look_at = CAMERA_LOOK_AT
        cid = client.client_id
        view = BrowserView(client, lambda: self.view_state(cid), self.reports_dir, CAMERA_FOV_RAD)
        display = BrowserDisplay(client, self.places, self.redraw)
        with self._display_lock:
            if cid not in self.server.get_clients():
                # It left while being welcomed, and its disconnect callback has run (it
                # takes this lock after viser took it off the list): keep nothing of it.
                return
            self.light_boxes[cid] = light
            self.views[cid] = view
            self.displays[cid] = display
            if self.shown is not None:
                self._draw_browser(display, self.shown.computed, figures=True)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._display_lock:
            self.light_boxes.pop(client.client_id, None)
            self.views.pop(client.client_id, None)
            self.displays.pop(client.client_id, None)

    def view_state(self, client_id: int | None = None) -> ViewState | None:
        """Return what browser ``client_id``'s camera and screenshot need of the shown state."""
        with self._display_lock:
            shown = self.shown
            display = self.displays.get(client_id) if client_id is not None else None
        if shown is None:
            return None
        if display is not None:
            factor = display.factor
        else:
            factor = drawn_factor(shown.computed.result, DEFAULT_MAGNIFICATION)[0]
        computed = shown.computed
        ell = computed.result.ellipsoid_95
        axes = ", ".join(f"{s * 1e3:.4g}" for s in ell.semi_axes_m)
        lines = [
            inputs_caption(computed.settings, computed.result.robot) + ".",
            f"95 % coverage ellipsoid (k = {ell.k:.4g}) semi-axes {axes} mm, drawn magnified "
            f"×{factor:g} about the nominal end point; the UR5 and stages at true scale.",
        ]
        note = thickness_note(computed.result, factor)
        if note is not None:
            lines.append(note[0].upper() + note[1:] + ".")
        return ViewState(np.asarray(computed.pose.end_point_m), factor, tuple(lines))

    def save_report_for(self, client: viser.ClientHandle | None) -> ReportBundle | None:
        """Save a report bundle of the last good state; tell ``client`` where it went."""
        with self._display_lock:
            shown = self.shown
        if shown is None:
            if client is not None:
                client.add_notification(
                    "No result yet", "Wait for the first analysis.", auto_close_seconds=5.0
                )
            return None
        note = None
        if client is not None:
            notice = client.add_notification(
                "Saving report…", "Rendering the 3-D view.", loading=True, with_close_button=False
            )
        view = None
        if client is None:
            note = "requested without a browser"
        else:
            try:
                height, width = RENDER_SIZE
                view = client.get_render(
                    height, width, transport_format="png", timeout=RENDER_TIMEOUT_S
                )
            except TimeoutError as exc:
                note = f"the browser did not render in time ({exc})"
            except RuntimeError as exc:  # the browser left before sending its frame
                note = f"no render from the browser ({exc})"
        display = None if client is None else self.displays.get(client.client_id)
        pdf_input = 0 if display is None else display.pdf_index
        figures = self.figures(shown.computed, for_report=True, pdf_input=pdf_input)
        computed = shown.computed
        bundle = save_report(
            self.reports_dir,
            computed.request,
            computed.result,
            figures,
            view,
            note,
            png_figures=self.png_figures,
        )
        if client is not None:
            notice.remove()
            skipped = f" Skipped: {'; '.join(bundle.notes)}" if bundle.notes else ""
            zipped = bundle_zip(bundle.folder, self.files.shared_plotly_js())
            send_download(client, f"{bundle.folder.name}.zip", zipped)
            client.add_notification(
                "Report saved",
                f"{bundle.folder.name} ({len(bundle.files)} files), sent as a download.{skipped}",
                auto_close_seconds=30.0,
                color="green",
            )
        self._set_report_note(bundle)
        return bundle

    def _set_report_note(self, bundle: ReportBundle) -> None:
        self.command.content = (
            f"Report saved as `{bundle.folder.name}` in the reports folder.\n\n"
            + self.command.content.split("\n\n")[-1]
        )

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until the newest submission is shown, figures included; False on timeout."""
        start = time.monotonic()
        if not self.worker.wait_idle(timeout):
            return False
        return self.figure_debounce.wait_idle(max(timeout - (time.monotonic() - start), 0.0))

    def close(self) -> None:
        """Stop the worker and the poll thread (the caller stops server and backend)."""
        self.machine.close()
        self.figure_debounce.close()
        self.worker.close()
