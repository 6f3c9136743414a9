"""The dashboard's "Plan" tab: the least-uncertain configurations that reach a point.

- Target (number boxes in mm, or the current end point), objective, stage orientation;
  "Find configurations" runs ``app.workflows.plan.run_plan`` on a thread of its own,
  with its progress shown; the candidates are a ranked table, drawn in the 3-D scene as
  translucent ghost arms (DH skeletons) coloured by rank, each with its 95 % ellipsoid
  magnified at the target.
- "Use" puts the chosen candidate's joints and stage on the sliders (the analysis then
  runs as for any pose; on a live backend the machine panel's bounded move, with STOP,
  is what moves the machine).
- The open- and closed-loop PDFs of the chosen candidate, and a workspace map of the
  target's horizontal plane (``app.workflows.workspace``).

Callbacks only read the controls into one ``PlanRequest`` and start the job; the maths
is in ``kinematics``, the figures in ``app.formats.figures_plan``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import plotly.graph_objects as go
import viser

from app.dashboard.handles import set_value
from app.dashboard.machine import MachinePanel
from app.formats.figures_plan import pdf_comparison_figure
from app.formats.request import AnalysisRequest, AnalysisSettings
from app.workflows.closed_loop import pdf_curves
from app.workflows.plan import ORIENTATIONS, Planned, PlanRequest, PlanResult, run_plan
from app.workflows.workspace import MapRequest, figure_of, run_map
from kinematics.chain import build_chain, end_pose
from kinematics.frames import dh_base_to_urdf_base, matrix_to_wxyz, rotation_dh_to_urdf
from kinematics.planning import OBJECTIVES, Objective, make_objective

CurrentRequest = Callable[[], AnalysisRequest]
"""Returns the dashboard's current analysis request (settings, robot model, inputs)."""
GHOSTS = 8
MAP_GRID = 30
MAP_HALF_MM = 900.0
# Magnification of the candidates' ellipsoids at the target (display only).
ELLIPSOID_FACTOR = 20.0


def load_first_search_libraries() -> None:
    """Load what a first search would otherwise load in front of the user: scipy.optimize
    (``kinematics.planning``'s refinement) and plotly's figure classes, template and JSON
    encoder (a ``pdf_comparison_figure`` of three points per axis, sent nowhere). Half a
    second of a first search's 0.8 s (2026-12-21); ``augur serve`` calls it on its warm-up
    thread after the first result."""
    from scipy import optimize  # noqa: F401

    grid = np.tile([-1e-6, 0.0, 1e-6], (3, 1))
    pdf_comparison_figure(grid, np.ones((3, 3)), grid, np.ones((3, 3))).to_json()


def rank_color(rank: int, count: int) -> tuple[int, int, int]:
    """Return an RGB colour from green (best) to red (worst) for rank 0 .. count - 1."""
    t = 0.0 if count <= 1 else rank / (count - 1)
    return (int(40 + 200 * t), int(170 - 120 * t), 60)


def candidates_markdown(result: PlanResult) -> str:
    """Return the ranked candidates as a markdown table (um, mm, deg)."""
    obj = result.request.objective
    scale, unit = (
        (1e9, "mm³")
        if obj.unit == "m^3"
        else (1.0, "nat")
        if obj.unit == "nat"
        else (
            1e6,
            "µm",
        )
    )
    where = ", ".join(f"{v * 1e3:.1f}" for v in result.target_m)
    rows = [
        f"**{len(result.candidates)} candidates** for ({where}) mm, {obj.label}; "
        f"{result.elapsed_s:.2f} s",
        "",
        f"| # | branch | objective ({unit}) | σ x,y,z (µm) | stage (mm) | ok |",
        "|---|---|---|---|---|---|",
    ]
    for i, c in enumerate(result.candidates):
        source = "" if c.validated is None else (" MC" if not c.validated else " ✓")
        flags = [] if c.feasible else ["collides"]
        flags += [n.split(" (")[0] for n in c.notes if "singularity" in n]
        rows.append(
            f"| {i + 1} | {c.branch} | {c.objective * scale:.4g}{source} | "
            f"{', '.join(f'{v * 1e6:.0f}' for v in c.std_m)} | "
            f"{', '.join(f'{v:.1f}' for v in c.stage_mm)} | "
            f"{'; '.join(flags) if flags else 'yes'} |"
        )
    factor = result.improvement_over(result.worst)
    if factor is not None:
        rows.append(f"\nBest is ×{factor:.2f} better than the worst feasible configuration.")
    rows.append("✓: first order validated by Monte Carlo; MC: ranked by Monte Carlo.")
    if result.candidates:
        rows += [f"- 1: {n}" for n in result.candidates[0].notes]
    rows += [f"- {n}" for n in result.notes]
    return "\n".join(rows)


class PlanPanel:
    """The "Plan" tab on a viser server.

    Args:
        server: The viser server (GUI and scene shared by every browser).
        current: Returns the dashboard's current analysis request; its robot (a
            controller's calibrated table, if chosen) is the one planned for.
        apply_settings: Puts new settings on the sliders (the "Use" button).
        tab_group: Where to add the tab; None makes a tab group of its own.
        machine: The machine panel: on a live backend "Use" hands the pose to its bounded
            "Move machine to slider pose" instead of the mirrored sliders.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        current: CurrentRequest,
        apply_settings: Callable[[AnalysisSettings], object],
        *,
        tab_group: viser.GuiTabGroupHandle | None = None,
        machine: MachinePanel | None = None,
    ) -> None:
        self.server = server
        self.machine = machine
        self.current = current
        self.apply_settings = apply_settings
        self.result: PlanResult | None = None
        # The candidate whose PDFs the figure shows: a new options list calls
        # ``_show_selected`` from the dropdown's update too, and building the figure twice
        # cost 0.1-0.4 s of every search.
        self._figure_of: Planned | None = None
        self._lock = threading.Lock()
        self._busy = False
        gui = server.gui
        group = tab_group if tab_group is not None else gui.add_tab_group()
        with group.add_tab("Plan"):  # no icon: six tabs must fit one row at 1366 px
            with gui.add_folder("Target"):
                self.target = [
                    gui.add_number(f"{a} (mm)", v, step=1.0)
                    for a, v in zip("xyz", (-500.0, -200.0, 300.0), strict=True)
                ]
                self.use_end_point = gui.add_button("Use the current end point")
                self.objective = gui.add_dropdown("Objective", OBJECTIVES, initial_value="trace")
                self.vector = gui.add_text(
                    "Direction / target σ (µm)", "0,0,1", hint="for direction and target"
                )
                self.orientation = gui.add_dropdown(
                    "Orientation", ORIENTATIONS, initial_value="vertical"
                )
                self.find = gui.add_button("Find configurations", icon=viser.Icon.SEARCH)
                self.progress = gui.add_progress_bar(0.0, visible=False)
                self.status = gui.add_markdown("")
            with gui.add_folder("Candidates"):
                self.table = gui.add_markdown("*none yet*")
                self.choice = gui.add_dropdown("Candidate", ("—",), disabled=True)
                self.use = gui.add_button("Use", disabled=True, icon=viser.Icon.PLAYER_PLAY)
                self.show_ghosts = gui.add_checkbox("Show ghost arms", True)
            with gui.add_folder("Open- and closed-loop PDFs (chosen candidate)"):
                self.pdf_plot = gui.add_plotly(go.Figure(), aspect=1.4)
            with gui.add_folder("Workspace map", expand_by_default=False):
                self.map_button = gui.add_button("Map the target's z plane")
                self.map_plot = gui.add_plotly(go.Figure(), aspect=1.7)
        self._ghosts = [
            server.scene.add_line_segments(
                f"/plan/ghost{i}",
                np.zeros((7, 2, 3), np.float32),
                colors=rank_color(i, GHOSTS),
                thickness=0.012,
                visible=False,
            )
            for i in range(GHOSTS)
        ]
        self._ellipsoids = [
            server.scene.add_icosphere(
                f"/plan/ellipsoid{i}",
                radius=1.0,
                color=rank_color(i, GHOSTS),
                opacity=0.25,
                subdivisions=2,
                visible=False,
            )
            for i in range(GHOSTS)
        ]
        self.use_end_point.on_click(lambda _e: self._take_end_point())
        self.find.on_click(lambda _e: self._start(self._plan_job))
        self.map_button.on_click(lambda _e: self._start(self._map_job))
        self.use.on_click(lambda _e: self.use_selected())
        self.choice.on_update(lambda _e: self._show_selected())
        self.show_ghosts.on_update(lambda _e: self._draw())

    # --- requests -------------------------------------------------------------------

    def _objective(self) -> Objective:
        kind = str(self.objective.value)
        if kind not in ("direction", "target"):
            return make_objective(kind)
        try:
            values = [float(v) for v in str(self.vector.value).split(",")]
        except ValueError:
            raise ValueError(f"'{self.vector.value}' is not three numbers X,Y,Z") from None
        if len(values) != 3:
            raise ValueError(f"'{self.vector.value}' is not three numbers X,Y,Z")
        scale = 1e-6 if kind == "target" else 1.0
        return make_objective(kind, [v * scale for v in values])

    def request(self) -> PlanRequest:
        """Return the plan request of the controls (raises ValueError naming a bad value)."""
        settings = self.current().settings
        return PlanRequest(
            settings=settings,
            target_mm=(
                float(self.target[0].value),
                float(self.target[1].value),
                float(self.target[2].value),
            ),
            orientation=str(self.orientation.value),
            objective=self._objective(),
            start_given=True,
            recheck=3,
            mc_samples=20_000,
            seed=1,
            closed_loop=True,
        )

    def _take_end_point(self) -> None:
        current = self.current()
        chain = build_chain(current.robot)
        p = end_pose(chain, chain.data(), current.inputs.nominal[:9])[1]
        for box, v in zip(self.target, p * 1e3, strict=True):
            box.value = round(float(v), 3)  # type: ignore[misc]

    # --- jobs -----------------------------------------------------------------------

    def _start(self, job: Callable[[], None]) -> None:
        with self._lock:
            if self._busy:
                self.status.content = "*busy: wait for the running job*"
                return
            self._busy = True
        self.find.disabled = self.map_button.disabled = True
        self.progress.visible = True
        self.progress.value = 5.0  # type: ignore[misc]
        threading.Thread(target=self._run, args=(job,), daemon=True).start()

    def _run(self, job: Callable[[], None]) -> None:
        try:
            job()
        except ValueError as exc:
            self.status.content = f"**not planned**: {exc}"
        finally:
            self.progress.visible = False
            self.find.disabled = self.map_button.disabled = False
            with self._lock:
                self._busy = False

    def _plan_job(self) -> None:
        request = self.request()
        self.status.content = "*searching every branch over the stage travel…*"
        steps = {"searching": 20.0, "Monte Carlo": 60.0, "closed": 90.0}

        def progress(message: str) -> None:
            self.status.content = f"*{message}…*"
            self.progress.value = next((v for k, v in steps.items() if k in message), 50.0)  # type: ignore[misc]

        result = run_plan(request, robot=self.current().robot, progress=progress)
        self.result = result
        self.table.content = candidates_markdown(result)
        labels = tuple(f"{i + 1} · {c.branch}" for i, c in enumerate(result.candidates))
        self.choice.options = labels
        self.choice.value = labels[0]  # type: ignore[misc]
        self.choice.disabled = self.use.disabled = False
        self.status.content = f"Found {len(labels)} candidates in {result.elapsed_s:.2f} s."
        self._draw()
        self._show_selected()

    def _map_job(self) -> None:
        z = float(self.target[2].value)
        request = MapRequest(
            settings=self.current().settings,
            plane="z",
            plane_mm=z,
            extent_mm=(-MAP_HALF_MM, MAP_HALF_MM, -MAP_HALF_MM, MAP_HALF_MM),
            grid=MAP_GRID,
            objective=self._objective(),
            orientation=str(self.orientation.value),
        )
        self.status.content = f"*mapping z = {z:g} mm…*"

        def progress(done: int, total: int) -> None:
            self.progress.value = 100.0 * done / total  # type: ignore[misc]

        result = run_map(request, progress=progress)
        self.map_plot.figure = figure_of(result)
        self.status.content = f"Map of z = {z:g} mm in {result.elapsed_s:.2f} s."

    # --- display --------------------------------------------------------------------

    def selected(self) -> Planned | None:
        """Return the candidate chosen in the dropdown, or None."""
        if self.result is None or not self.result.candidates:
            return None
        labels = [f"{i + 1} · {c.branch}" for i, c in enumerate(self.result.candidates)]
        value = str(self.choice.value)
        return self.result.candidates[labels.index(value)] if value in labels else None

    def use_selected(self) -> None:
        """Put the chosen candidate's joints and stage on the sliders.

        On a live backend the sliders mirror the machine: with motion allowed they are
        switched to editing the target and the machine panel's bounded move (STOP as
        always) is offered; without, nothing moves and the user is told so.
        """
        cand = self.selected()
        if cand is None:
            return
        live = self.machine is not None and self.machine.live
        target = None if self.machine is None else self.machine.edit_target
        if live and target is None:
            self.status.content = (
                "The live machine is only watched (no --allow-motion): the candidate is "
                "shown as a ghost arm; nothing moves."
            )
            return
        if live and target is not None:
            set_value(target, True)
        settings = self.current().settings.replace(
            joints_deg=tuple(round(float(v), 6) for v in cand.joints_deg),
            stage_mm=tuple(round(float(v), 6) for v in cand.stage_mm),
        )
        self.apply_settings(settings)
        self.status.content = f"Using candidate {cand.branch}: the sliders show its pose." + (
            " Press **Move machine to slider pose** to move there (bounded; STOP stops it)."
            if live
            else ""
        )

    def _show_selected(self) -> None:
        cand = self.selected()
        if cand is None or cand.closed_loop is None or cand is self._figure_of:
            return
        self._figure_of = cand
        c = pdf_curves(cand.closed_loop)
        self.pdf_plot.figure = pdf_comparison_figure(
            c.open_grid_m, c.open_pdf, c.closed_grid_m, c.closed_pdf
        )

    def _draw(self) -> None:
        """Draw the candidates as ghost arms and magnified ellipsoids, coloured by rank."""
        from app.dashboard.geometry import scene_pose

        result = self.result
        shown = self.show_ghosts.value and result is not None
        count = 0 if result is None else min(GHOSTS, len(result.candidates))
        robot = self.current().robot
        chain = build_chain(robot)
        with self.server.atomic():
            for i in range(GHOSTS):
                visible = shown and i < count
                self._ghosts[i].visible = visible
                self._ellipsoids[i].visible = visible
                if not visible:
                    continue
                assert result is not None
                cand = result.candidates[i]
                pose = scene_pose(robot, cand.x, chain)
                # DH frames 0-6, then the stage out to the end point.
                sk = np.vstack([pose.skeleton_m, pose.end_point_m[None]]).astype(np.float32)
                self._ghosts[i].points = np.stack([sk[:-1], sk[1:]], axis=1)
                self._ghosts[i].colors = np.array(rank_color(i, count), dtype=np.uint8)
                ell = cand.ellipsoid
                axes = np.array(ell.axes, dtype=np.float64)
                if np.linalg.det(axes) < 0:
                    axes[:, 2] = -axes[:, 2]
                sphere = self._ellipsoids[i]
                sphere.position = dh_base_to_urdf_base(result.target_m)
                sphere.wxyz = matrix_to_wxyz(rotation_dh_to_urdf(axes))
                semi = np.maximum(np.asarray(ell.semi_axes_m) * ELLIPSOID_FACTOR, 1e-4)
                sphere.scale = (float(semi[0]), float(semi[1]), float(semi[2]))
