"""The report bundle: everything needed to put the current view in a report and redo it.

One new folder per bundle, named by UTC time stamp (a suffix is added rather than ever
overwriting), holding:

- ``report.html``: one page with inputs, results, the budget with sensitivity
  coefficients, the figures and the 3-D view (``app.formats.report_page``), and
  ``report.pdf`` of it where a Chrome or Chromium is installed;
- ``view.png``: the 3-D view as rendered by the requesting browser (when it could render);
- ``pdfs.html``, ``budget.html``: the interactive figures (loading the one
  ``plotly.min.js`` of the reports folder, beside the bundle folders: 4.8 MB once, not per
  bundle), and ``pdfs.png``, ``budget.png`` in the report layout (the paper's 2 x 2 PDFs,
  title and caption) exported by kaleido through the installed Chrome/Chromium in one
  session; where there is none, NOTES.txt and the page say which files were skipped and
  why;
- ``stats.csv``, ``stats.json``: the statistics table and the full result document of
  ``app.formats.results`` (SI), the one ``augur analyze --json`` prints;
- ``budget.toml``: every input of the budget as analysed (``augur analyze --budget`` reads
  it; the command of a bundle with a budget does);
- ``inputs.json``: the request in user units (robot, pose, sigmas, distributions,
  method, samples, the seed drawn from, the DH table's source), and ``command.txt``: the
  ``augur analyze`` line that reproduces the numbers (``--seed N`` for a fresh seed,
  ``--controller-dh`` on the controller's table).

The dashboard renders the figures and the 3-D view and hands them in; what goes into the
folder is decided here.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from numpy.typing import NDArray

from app.formats.budget import UncertaintyBudget, budget_of_inputs, budget_to_toml, input_rows
from app.formats.export import html_to_pdf, write_pngs
from app.formats.report_page import ReportFigure, inputs_caption, report_html
from app.formats.request import AnalysisRequest
from app.formats.results import result_to_dict, stats_csv, stats_rows
from kinematics.results import UncertaintyResult

PLOTLY_JS = "plotly.min.js"
"""The one copy of plotly.js per reports folder, beside the bundle folders."""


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


def shared_plotly_js(reports_dir: Path) -> Path:
    """Write ``plotly.min.js`` into the reports folder once; return its path.

    Written to a partial file first and renamed, so a reader never sees half a file. Two
    writers racing write the same bytes; the rename is atomic.
    """
    path = Path(reports_dir) / PLOTLY_JS
    if not path.exists():
        from plotly.offline import get_plotlyjs

        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(".js.partial")
        partial.write_text(get_plotlyjs(), encoding="utf-8")
        partial.replace(path)
    return path


FIGURE_TITLES = {
    "pdfs": "PDFs of one input and of the end point (paper Fig. 4)",
    "budget": "Uncertainty budget (first order)",
}


def _write_report_page(
    folder: Path,
    request: AnalysisRequest,
    result: UncertaintyResult,
    figures: dict[str, go.Figure],
    files: list[str],
    notes: list[str],
    pdf: bool,
) -> list[str]:
    """Write ``report.html`` (and ``report.pdf``) from what is already in ``folder``."""
    caption = inputs_caption(request.settings, result.robot)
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
        request.settings, result, result.robot, page_figures, request.to_command(), notes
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


def _whole_budget(
    request: AnalysisRequest, result: UncertaintyResult
) -> tuple[UncertaintyBudget, str]:
    """Return the whole budget as analysed (group scales applied) and the command to redo it.

    With a budget beyond the flags' nine sigmas, the command reads the bundle's
    ``budget.toml`` rather than repeating dozens of ``--input`` flags.
    """
    settings = request.settings
    whole = budget_of_inputs(result.inputs, settings.budget)
    if not (settings.budget.entries or settings.budget.correlations or settings.group_scale):
        return whole, request.to_command()
    plain = settings.replace(
        budget_file="budget.toml",
        file_budget=whole,
        flag_budget=UncertaintyBudget(),
        group_scale=(),
    )
    return whole, dataclasses.replace(request, settings=plain).to_command()


def save_report(
    reports_dir: Path,
    request: AnalysisRequest,
    result: UncertaintyResult,
    figures: dict[str, go.Figure],
    view_rgb: NDArray[np.uint8] | None,
    view_note: str | None = None,
    png_figures: bool = True,
) -> ReportBundle:
    """Write a report bundle of ``result`` into a new folder under ``reports_dir``.

    Args:
        reports_dir: Parent folder (created if missing).
        request: The request analysed.
        result: Its result.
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
    shared_plotly_js(reports_dir)
    for stem, fig in figures.items():
        fig.write_html(folder / f"{stem}.html", include_plotlyjs=f"../{PLOTLY_JS}", full_html=True)
        files.append(f"{stem}.html")
    if png_figures:
        pngs = write_pngs(figures, folder)
        files += pngs.files
        notes += pngs.notes
    else:
        notes += [f"{stem}.png skipped: augur serve --no-png-figures" for stem in figures]
    whole, command = _whole_budget(request, result)
    inputs = request.to_dict()
    inputs["command"] = command
    inputs["budget"] = [dataclasses.asdict(row) for row in input_rows(result.inputs, whole)]
    documents = {
        "stats.csv": stats_csv(result),
        "stats.json": json.dumps(
            {"rows": stats_rows(result), "result": result_to_dict(result, request)}, indent=2
        ),
        "budget.toml": budget_to_toml(
            whole, header="The uncertainty budget of this report, as analysed."
        ),
        "inputs.json": json.dumps(inputs, indent=2),
        "command.txt": command + "\n",
    }
    for name, text in documents.items():
        (folder / name).write_text(text, encoding="utf-8")
        files.append(name)
    files += _write_report_page(folder, request, result, figures, files, notes, png_figures)
    if notes:
        (folder / "NOTES.txt").write_text("\n".join(notes) + "\n", encoding="utf-8")
        files.append("NOTES.txt")
    return ReportBundle(folder=folder, files=tuple(files), notes=tuple(notes))
