"""Plotly figures of the next-steps tools: pure functions returning a ``go.Figure``.

- ``encoder_histogram_figure``: each joint's recorded deviations against the fitted normal.
- ``tracker_overlay_figure``: per axis, the measured points' histogram on the predicted PDF
  (model plus tracker, and the model alone).
- ``registration_figure``: the residual of each registration pair.
- ``calibration_residuals_figure``: each calibration pose's residual before and after the fit.
- ``convergence_figure``: the closed loop's error per iteration with its tolerance and
  noise floor.

Display units: urad for encoder deviations, um for positions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import plotly.graph_objects as go
from numpy.typing import ArrayLike, NDArray
from plotly.subplots import make_subplots

from app.formats.units import M_TO_UM, RAD_TO_URAD
from kinematics.encoders import EncoderStatistics
from kinematics.fine_positioning import FineStep
from kinematics.model import AXIS_NAMES
from kinematics.registration import Registration
from kinematics.results import UncertaintyResult
from kinematics.tracker_compare import TrackerComparison

MEASURED_COLOR = "#1f77b4"
PREDICTED_COLOR = "#d62728"
MODEL_COLOR = "#7f7f7f"
LIMIT_COLOR = "#2ca02c"
FLOOR_COLOR = "#ff7f0e"
_FONT = {"family": "Arial, Helvetica, sans-serif", "size": 12, "color": "#222"}
# Beyond this many distinct levels a quantised histogram looks continuous and ordinary
# bins do; below it, one bin per level avoids the comb of empty bins between levels.
_MAX_LEVEL_BINS = 80


def _gaussian(grid: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    return np.exp(-0.5 * (grid / sigma) ** 2) / (sigma * np.sqrt(2.0 * np.pi))


def _layout(fig: go.Figure, title: str, height: int, compact: bool = False) -> go.Figure:
    """Apply the shared look; ``compact`` shrinks fonts for the dashboard's narrow panel."""
    font = {**_FONT, "size": 10} if compact else _FONT
    fig.update_layout(
        title={"text": title, "x": 0.01, "font": {"size": 12 if compact else 16}},
        font=font,
        height=height,
        margin={"l": 50, "r": 20, "t": 70, "b": 45},
        plot_bgcolor="white",
        legend={"orientation": "h", "y": -0.15},
        bargap=0.02,
    )
    if compact:
        # make_subplots writes its panel titles as 16 px annotations.
        fig.update_annotations(font={"size": 10})
    fig.update_xaxes(showline=True, linecolor="#444", gridcolor="#eee", zeroline=False)
    fig.update_yaxes(showline=True, linecolor="#444", gridcolor="#eee", zeroline=False)
    return fig


def _histogram(
    values: NDArray[np.float64], step: float | None, levels: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return (bin centres, widths, density) of ``values``; one bin per level when quantised."""
    if step is not None and levels <= _MAX_LEVEL_BINS:
        # Levels sit at min + k step: centre one bin of width ``step`` on each.
        count = int(round((values.max() - values.min()) / step)) + 1
        edges = values.min() - 0.5 * step + step * np.arange(count + 1)
    else:
        edges = np.histogram_bin_edges(values, bins="fd")
        if edges.size > 121:
            edges = np.histogram_bin_edges(values, bins=120)
    density, edges = np.histogram(values, bins=edges, density=True)
    return 0.5 * (edges[1:] + edges[:-1]), np.diff(edges), density


def encoder_histogram_figure(
    q_rad: ArrayLike, stats: EncoderStatistics, columns: int = 3
) -> go.Figure:
    """Return one panel per joint: its deviations from the mean against the fitted normal.

    Args:
        q_rad: Shape (N, 6), the recording (rad).
        stats: Its statistics (``kinematics.encoders.encoder_statistics``).
        columns: Panels per row: 3 (a page, 2 x 3), 2 (the dashboard's narrow panel).
    """
    q = np.asarray(q_rad, dtype=np.float64)
    if q.shape != (stats.samples, 6):
        raise ValueError(f"q_rad must have shape ({stats.samples}, 6), got {q.shape}")
    if columns not in (1, 2, 3, 6):
        raise ValueError(f"columns must divide the 6 joints (1, 2, 3 or 6), got {columns}")
    rows = 6 // columns
    titles = []
    for j in stats.joints:
        p = "—" if j.normality_p is None else f"{j.normality_p:.2g}"
        sigma_text = f"σ {j.std_rad * RAD_TO_URAD:.3g} µrad"
        titles.append(
            f"joint {j.joint}: {sigma_text}, p {p}" if columns >= 3 else f"J{j.joint} {sigma_text}"
        )
    fig = make_subplots(
        rows=rows,
        cols=columns,
        subplot_titles=titles,
        horizontal_spacing=0.08,
        vertical_spacing=0.36 / rows,
    )
    for k, j in enumerate(stats.joints):
        row, col = divmod(k, columns)
        dev = (q[:, k] - j.mean_rad) * RAD_TO_URAD
        step = None if j.quantisation_step_rad is None else j.quantisation_step_rad * RAD_TO_URAD
        show = k == 0
        if j.std_rad == 0.0:
            fig.add_trace(
                go.Bar(
                    x=[0.0],
                    y=[1.0],
                    width=[1.0],
                    marker_color=MEASURED_COLOR,
                    name="recorded",
                    showlegend=show,
                ),
                row=row + 1,
                col=col + 1,
            )
            continue
        centres, widths, density = _histogram(dev, step, j.distinct_values)
        fig.add_trace(
            go.Bar(
                x=centres,
                y=density,
                width=widths,
                marker_color=MEASURED_COLOR,
                opacity=0.75,
                name="recorded",
                showlegend=show,
            ),
            row=row + 1,
            col=col + 1,
        )
        sigma = j.std_rad * RAD_TO_URAD
        grid = np.linspace(-4.5 * sigma, 4.5 * sigma, 241)
        fig.add_trace(
            go.Scatter(
                x=grid,
                y=_gaussian(grid, sigma),
                mode="lines",
                line={"color": PREDICTED_COLOR, "dash": "dash", "width": 2},
                name="fitted normal",
                showlegend=show,
            ),
            row=row + 1,
            col=col + 1,
        )
        if row == rows - 1:
            fig.update_xaxes(title_text="deviation (µrad)", row=row + 1, col=col + 1)
    fig.update_yaxes(title_text="density (1/µrad)", col=1)
    title = f"{stats.samples} readings, {stats.duration_s:.3g} s, {stats.rate_hz:.4g} Hz"
    if columns >= 3:
        title = f"Encoders at standstill: {title}"
    return _layout(fig, title, 140 + 210 * rows, compact=columns < 3)


def tracker_overlay_figure(
    points_base_m: ArrayLike,
    comparison: TrackerComparison,
    result: UncertaintyResult | None = None,
    columns: int = 3,
) -> go.Figure:
    """Return one panel per axis: the measured histogram over the predicted PDFs.

    Args:
        points_base_m: Shape (N, 3), measured points in the DH base frame (m).
        comparison: The comparison of those points (``compare_measurements``).
        result: The model's result; where given, its own x, y, z PDFs are drawn too
            (without the tracker's noise).
        columns: 3 (side by side, a page) or 1 (stacked, the dashboard's narrow panel).

    Positions are in um about the predicted mean. The red curve is the Gaussian of the
    combined covariance (model + tracker), the one the 95 % test uses.
    """
    pts = np.asarray(points_base_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_base_m must have shape (N, 3), got {pts.shape}")
    if columns not in (1, 3):
        raise ValueError(f"columns must be 1 or 3, got {columns}")
    rows = 3 // columns
    mean = comparison.predicted_mean_m
    fig = make_subplots(
        rows=rows,
        cols=columns,
        horizontal_spacing=0.07,
        vertical_spacing=0.36 / rows,
        subplot_titles=[
            f"{a}: σ measured {m * M_TO_UM:.3g} µm, predicted {c * M_TO_UM:.3g} µm"
            if columns == 3
            else f"{a}: σ {m * M_TO_UM:.3g} vs {c * M_TO_UM:.3g} µm"
            for a, m, c in zip(
                AXIS_NAMES, comparison.measured_std_m, comparison.combined_std_m, strict=True
            )
        ],
    )
    for k in range(3):
        row, col = divmod(k, columns)
        dev = (pts[:, k] - mean[k]) * M_TO_UM
        show = k == 0
        centres, widths, density = _histogram(dev, None, pts.shape[0])
        fig.add_trace(
            go.Bar(
                x=centres,
                y=density,
                width=widths,
                marker_color=MEASURED_COLOR,
                opacity=0.75,
                name=f"measured ({comparison.measurements})",
                showlegend=show,
            ),
            row=row + 1,
            col=col + 1,
        )
        sigma = comparison.combined_std_m[k] * M_TO_UM
        half = max(4.5 * sigma, float(np.abs(dev).max()) * 1.05)
        grid = np.linspace(-half, half, 301)
        fig.add_trace(
            go.Scatter(
                x=grid,
                y=_gaussian(grid, sigma),
                mode="lines",
                line={"color": PREDICTED_COLOR, "width": 2},
                name="predicted (model + tracker)",
                showlegend=show,
            ),
            row=row + 1,
            col=col + 1,
        )
        if result is not None and result.std_m[k] > 0.0:
            pdf = result.pdfs[k]
            fig.add_trace(
                go.Scatter(
                    x=(pdf.grid_m - mean[k]) * M_TO_UM,
                    y=pdf.density_per_m / M_TO_UM,
                    mode="lines",
                    line={"color": MODEL_COLOR, "dash": "dash", "width": 1.5},
                    name=f"model alone ({result.method})",
                    showlegend=show,
                ),
                row=row + 1,
                col=col + 1,
            )
        fig.update_xaxes(
            title_text=f"{AXIS_NAMES[k]} − predicted mean (µm)", row=row + 1, col=col + 1
        )
    fig.update_yaxes(title_text="density (1/µm)", col=1)
    title = (
        f"{comparison.fraction_inside_95:.1%} of {comparison.measurements} readings "
        "inside the predicted 95 % ellipsoid"
        if columns == 3
        else f"{comparison.fraction_inside_95:.1%} inside the 95 % ellipsoid"
    )
    return _layout(fig, title, 140 + 260 * rows, compact=columns == 1)


def registration_figure(registration: Registration, ids: Sequence[str] | None = None) -> go.Figure:
    """Return a bar chart of each pair's residual length (um) with the RMS as a line."""
    names = list(ids) if ids is not None else [str(i + 1) for i in range(registration.pairs)]
    if len(names) != registration.pairs:
        raise ValueError(f"ids must have {registration.pairs} entries, got {len(names)}")
    fig = go.Figure()
    fig.add_trace(
        go.Bar(
            x=names,
            y=registration.residual_norms_m * M_TO_UM,
            marker_color=MEASURED_COLOR,
            name="|residual|",
        )
    )
    fig.add_hline(
        y=registration.rms_residual_m * M_TO_UM,
        line={"color": PREDICTED_COLOR, "dash": "dash"},
        annotation_text=f"RMS {registration.rms_residual_m * M_TO_UM:.3g} µm",
    )
    fig.update_xaxes(title_text="pair", type="category")
    fig.update_yaxes(title_text="residual (µm)")
    return _layout(fig, f"Tracker registration: {registration.pairs} pairs", 360)


def convergence_figure(
    steps: Sequence[FineStep], tolerance_m: float, noise_floor_m: float, reason: str | None = None
) -> go.Figure:
    """Return the closed loop's error (um, log scale) per iteration with its limits.

    Args:
        steps: The loop's measurements, oldest first.
        tolerance_m: The wanted error (m), drawn as a line.
        noise_floor_m: The 95 % noise radius (m), drawn as a line.
        reason: Why the loop stopped, for the title; None while it runs.
    """
    fig = go.Figure()
    it = [s.iteration for s in steps]
    if steps:
        errors = np.array([s.error_base_m for s in steps]) * M_TO_UM
        fig.add_trace(
            go.Scatter(
                x=it,
                y=[s.error_norm_m * M_TO_UM for s in steps],
                mode="lines+markers",
                line={"color": MEASURED_COLOR, "width": 2.5},
                name="|error|",
            )
        )
        for k, dash in enumerate(("dot", "dashdot", "longdash")):
            fig.add_trace(
                go.Scatter(
                    x=it,
                    # An axis error of exactly 0 has no place on a log axis: 1 nm floor.
                    y=np.maximum(np.abs(errors[:, k]), 1e-3),
                    mode="lines",
                    line={"color": MODEL_COLOR, "dash": dash, "width": 1},
                    name=f"|error {AXIS_NAMES[k]}|",
                )
            )
    # The limits are traces, not add_hline shapes: on a log axis shapes and annotations
    # take log10 coordinates, and traces also get a legend entry.
    span = [0, max(it[-1] if it else 0, 1)]
    for value, label, color, dash in (
        (tolerance_m, "tolerance", LIMIT_COLOR, "dash"),
        (noise_floor_m, "noise floor (95 %)", FLOOR_COLOR, "dot"),
    ):
        if value > 0.0 and math.isfinite(value):
            fig.add_trace(
                go.Scatter(
                    x=span,
                    y=[value * M_TO_UM] * 2,
                    mode="lines",
                    line={"color": color, "dash": dash, "width": 1.5},
                    name=f"{label} {value * M_TO_UM:.3g} µm",
                )
            )
    fig.update_xaxes(title_text="correction", dtick=1)
    fig.update_yaxes(title_text="error (µm)", type="log")
    title = "Closed loop" + (f": {reason}" if reason else "")
    fig = _layout(fig, title, 380)
    # Below the x-axis title, which the default legend position overlaps.
    fig.update_layout(legend={"orientation": "h", "y": -0.35})
    return fig


def calibration_residuals_figure(
    ids: Sequence[str],
    before_m: ArrayLike,
    after_m: ArrayLike,
    u_m: ArrayLike,
    outliers: Sequence[int] = (),
    compact: bool = False,
) -> go.Figure:
    """Return each pose's residual length (um) before and after a calibration fit.

    Args:
        ids: N pose names.
        before_m: Shape (N, 3), residuals of the nominal model with the tracker registered.
        after_m: Shape (N, 3), residuals after the fit.
        u_m: Shape (N,), the tracker's per-coordinate standard uncertainty; drawn as the
            length ``sqrt(3) u`` a 3-D residual of pure tracker noise has on average.
        outliers: Indices of the poses named as outliers (marked).
        compact: Smaller fonts for the dashboard's panel.

    The y axis is logarithmic: before and after differ by one or two orders of magnitude.
    """
    before = np.linalg.norm(np.asarray(before_m, dtype=np.float64), axis=1) * M_TO_UM
    after = np.linalg.norm(np.asarray(after_m, dtype=np.float64), axis=1) * M_TO_UM
    names = list(ids)
    if not (len(names) == before.size == after.size):
        raise ValueError(f"need N ids and (N, 3) residuals, got {len(names)}, {before.size}")
    noise = math.sqrt(3.0 * float(np.mean(np.square(np.asarray(u_m))))) * M_TO_UM
    fig = go.Figure()
    fig.add_trace(go.Bar(x=names, y=before, name="nominal model", marker_color=MODEL_COLOR))
    colors = [FLOOR_COLOR if i in set(outliers) else MEASURED_COLOR for i in range(len(names))]
    fig.add_trace(go.Bar(x=names, y=after, name="calibrated", marker_color=colors))
    # A line trace, not a shape: shapes on a log axis take log10 coordinates.
    fig.add_trace(
        go.Scatter(
            x=names,
            y=[noise] * len(names),
            mode="lines",
            line={"color": PREDICTED_COLOR, "dash": "dash"},
            name=f"tracker noise √3·u = {noise:.3g} µm",
        )
    )
    fig.update_xaxes(title_text="pose", type="category")
    fig.update_yaxes(title_text="|residual| (µm)", type="log")
    fig.update_layout(barmode="group")
    title = f"Residual per pose: RMS {_rms(before):.4g} → {_rms(after):.3g} µm"
    return _layout(fig, title, 330 if compact else 380, compact)


def _rms(lengths: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(lengths**2)))
