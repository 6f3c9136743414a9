"""The report bundle: everything needed to put the current view in a report and redo it.

One new folder per bundle, named by UTC time stamp (a suffix is added rather than ever
overwriting), holding:

- ``report.html``: one page with inputs, results, the budget with sensitivity
  coefficients, the figures and the 3-D view (``app.formats.report_page``), and
  ``report.pdf`` of it where a Chrome or Chromium is installed;
- ``view.png``: the 3-D view as rendered by the requesting browser (when it could render),
  with its caption (inputs, method, DH model, magnification) and a scale bar;
- ``pdfs.html``, ``budget.html``: the interactive figures (plotly.js written once beside
  them), and ``pdfs.png``, ``budget.png`` in the report layout (the paper's 2 x 2 PDFs,
  title and caption) exported by kaleido through the installed Chrome/Chromium; where
  there is none, NOTES.txt and the page say which files were skipped and why;
- ``stats.csv``, ``stats.json``: the statistics table and the full result summary (SI);
- ``inputs.json``: every input (robot, pose, sigmas, distributions, method, samples,
  seed) in user units, and ``command.txt``: the ``augur analyze`` line that reproduces
  the numbers.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go
from numpy.typing import NDArray

from app.dashboard.compute import Computed
from app.dashboard.tables import stats_csv, stats_rows
from app.formats.export import html_to_pdf, write_pngs
from app.formats.report_page import ReportFigure, inputs_caption, report_html
from kinematics.results import UncertaintyResult


@dataclass(frozen=True)
class ReportBundle:
    """What was written.

    Attributes:
        folder: The new folder.
        files: The file names written, in order.
        notes: Anything skipped and why.
    """

    folder: Path
    files: tuple[str, ...]
    notes: tuple[str, ...]


def new_report_folder(reports_dir: Path, now: dt.datetime | None = None) -> Path:
    """Create and return a fresh ``augur-report-YYYYmmdd-HHMMSS[-n]`` folder; never reuse one."""
    stamp = (now or dt.datetime.now(dt.timezone.utc)).strftime("%Y%m%d-%H%M%S")
    reports_dir.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        folder = reports_dir / (f"augur-report-{stamp}" + ("" if n == 1 else f"-{n}"))
        try:
            folder.mkdir()
        except FileExistsError:
            continue
        return folder
    raise RuntimeError(f"could not create a new report folder in {reports_dir}")


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def result_summary(result: UncertaintyResult) -> dict[str, Any]:
    """Return the result as a JSON-ready dict (SI units, the big arrays left out)."""
    ell = result.ellipsoid_95
    summary: dict[str, Any] = {
        "method": result.method,
        "robot": result.robot,
        "frame": "DH base frame of the paper's Table 1 (URDF base_link = Rz(pi) of it)",
        "nominal_position_m": result.nominal_position_m,
        "mean_m": result.mean_m,
        "std_m": result.std_m,
        "covariance_m2": result.covariance_m2,
        "skewness": result.skewness,
        "excess_kurtosis": result.excess_kurtosis,
        "moment_notes": result.moment_notes,
        "coverage_interval_95_m": result.coverage_interval_95_m,
        "shortest_interval_95_m": result.shortest_interval_95_m,
        "ellipsoid_95": {
            "center_m": ell.center_m,
            "semi_axes_m": ell.semi_axes_m,
            "axes_columns": ell.axes,
            "k": ell.k,
            "coverage": ell.coverage,
        },
        "orientation_std_deg": result.orientation_std_deg,
        "samples": result.samples,
        "warnings": result.warnings,
        "elapsed_s": result.elapsed_s,
    }
    if result.budget is not None:
        summary["budget"] = {
            "input_names": result.budget.input_names,
            "contributions_m2": result.budget.contributions_m2,
            "shares": result.budget.shares,
        }
    if result.validation is not None:
        summary["validation"] = dataclasses.asdict(result.validation)
    return {k: _jsonable(v) for k, v in summary.items()}


FIGURE_TITLES = {
    "pdfs": "PDFs of one input and of the end point (paper Fig. 4)",
    "budget": "Uncertainty budget (first order)",
}


def _write_report_page(
    folder: Path,
    computed: Computed,
    figures: dict[str, go.Figure],
    files: list[str],
    notes: list[str],
    command: str,
    pdf: bool,
) -> list[str]:
    """Write ``report.html`` (and ``report.pdf``) from what is already in ``folder``."""
    caption = inputs_caption(computed.settings, computed.result.robot)
    page_figures = [
        ReportFigure(
            title=FIGURE_TITLES.get(stem, stem),
            caption=caption,
            png=f"{stem}.png" if f"{stem}.png" in files else None,
            html=f"{stem}.html",
        )
        for stem in figures
    ]
    if "view.png" in files:
        page_figures.append(
            ReportFigure("3-D view", "As rendered by the browser; " + caption, "view.png", None)
        )
    page = report_html(
        computed.settings, computed.result, computed.result.robot, page_figures, command, notes
    )
    html_path = folder / "report.html"
    html_path.write_text(page, encoding="utf-8")
    written = ["report.html"]
    if pdf:
        printed = html_to_pdf(html_path, folder / "report.pdf")
        written += printed.files
        notes += printed.notes
    else:
        notes.append("report.pdf skipped: augur serve --no-png-figures")
    return written


def save_report(
    reports_dir: Path,
    computed: Computed,
    figures: dict[str, go.Figure],
    view_rgb: NDArray[np.uint8] | None,
    view_note: str | None = None,
    png_figures: bool = True,
) -> ReportBundle:
    """Write a report bundle of ``computed`` into a new folder under ``reports_dir``.

    Args:
        reports_dir: Parent folder (created if missing).
        computed: The state and results shown.
        figures: Name (file stem) to figure, e.g. ``{"pdfs": ..., "budget": ...}``.
        view_rgb: Shape (H, W, 3) or (H, W, 4), the browser's render of the 3-D view, or
            None when it could not be had (``view_note`` says why).
        view_note: Why there is no view, recorded in the notes.
        png_figures: Try the static PNG export of the figures (needs kaleido + Chrome).
    """
    from PIL import Image

    folder = new_report_folder(reports_dir)
    files: list[str] = []
    notes: list[str] = []
    if view_rgb is not None:
        Image.fromarray(np.asarray(view_rgb, dtype=np.uint8)).save(folder / "view.png")
        files.append("view.png")
    else:
        notes.append(f"view.png skipped: {view_note or 'no browser render'}")
    for i, (stem, fig) in enumerate(figures.items()):
        # The first figure writes plotly.min.js beside itself; the others reuse it.
        fig.write_html(
            folder / f"{stem}.html",
            include_plotlyjs="directory" if i == 0 else "plotly.min.js",
            full_html=True,
        )
        files.append(f"{stem}.html")
    if png_figures:
        pngs = write_pngs(figures, folder)
        files += pngs.files
        notes += pngs.notes
    else:
        notes += [f"{stem}.png skipped: augur serve --no-png-figures" for stem in figures]
    (folder / "stats.csv").write_text(stats_csv(computed.result), encoding="utf-8")
    files.append("stats.csv")
    stats = {
        "rows": stats_rows(computed.result),
        "result": result_summary(computed.result),
        "first_order": result_summary(computed.first_order),
    }
    (folder / "stats.json").write_text(json.dumps(stats, indent=2), encoding="utf-8")
    files.append("stats.json")
    command = computed.settings.to_command()
    inputs = {
        "settings": _jsonable(dataclasses.asdict(computed.settings)),
        "units": {
            "joints_deg": "deg",
            "stage_mm": "mm",
            "joint_sigma_deg": "deg",
            "stage_sigma_um": "um",
        },
        "command": command,
    }
    (folder / "inputs.json").write_text(json.dumps(inputs, indent=2), encoding="utf-8")
    (folder / "command.txt").write_text(command + "\n", encoding="utf-8")
    files += ["inputs.json", "command.txt"]
    files += _write_report_page(folder, computed, figures, files, notes, command, pdf=png_figures)
    if notes:
        (folder / "NOTES.txt").write_text("\n".join(notes) + "\n", encoding="utf-8")
        files.append("NOTES.txt")
    return ReportBundle(folder=folder, files=tuple(files), notes=tuple(notes))
