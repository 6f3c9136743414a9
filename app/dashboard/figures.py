"""Plotly figures of a result: pure functions returning a ``go.Figure``.

``pdf_figure`` imitates the paper's Figure 4: (a) the PDF of one input, (b-d) the PDFs of
the x, y and z position of the stage end point in micrometres about the nominal point,
with the first-order Gaussian overlaid on the Monte Carlo or lotus result.
``budget_figure`` shows the first-order uncertainty budget (each input's share of each
axis' variance). Figures are built from plain dicts (no ``make_subplots``): that is
several times faster, and these figures are rebuilt on every slider change.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import plotly.graph_objects as go
from numpy.typing import NDArray

from app.formats.request import METHOD_LABELS
from app.formats.units import M_TO_UM, RAD_TO_DEG
from kinematics.inputs import InputModel, input_pdf
from kinematics.model import AXIS_NAMES, INPUT_NAMES, N_JOINTS
from kinematics.results import AxisPdf, Budget, UncertaintyResult
from kinematics.statistics import gaussian_pdfs, standard_deviations

# Colours: the method's PDF in plotly's blue, filled; the first-order overlay in plotly's
# red, dashed, so the two read apart in greyscale print too; the input PDF in its green.
METHOD_COLOR = "#1f77b4"
GAUSS_COLOR = "#d62728"
INPUT_COLOR = "#2ca02c"
PLOT_CONFIG: dict[str, Any] = {
    "displaylogo": False,
    "modeBarButtonsToRemove": ["sendChartToCloud"],
    "toImageButtonOptions": {"format": "png", "scale": 2, "filename": "augur-figure"},
}
"""Plotly config for ``gui.add_plotly``: PNG download at 2x, the cloud button removed."""

_FONT = {"family": "Arial, Helvetica, sans-serif", "size": 12, "color": "#222"}


def panel_domains(
    columns: int, gaps: tuple[float, float] | None = None
) -> tuple[tuple[float, float, float, float], ...]:
    """Return the (x0, x1, y0, y1) paper domains of four panels in ``columns`` columns.

    Panels run left to right, then top to bottom; the gaps leave room for the axis
    titles and the panel titles above each panel.

    Args:
        columns: 1, 2 or 4 panels per row.
        gaps: (x, y) gaps between panels as fractions of the plotting area; None for
            the defaults.
    """
    if columns not in (1, 2, 4):
        raise ValueError(f"columns must be 1, 2 or 4, got {columns}")
    rows = 4 // columns
    x_gap = 0.12 if columns > 1 else 0.0
    y_gap = {1: 0.0, 2: 0.26, 4: 0.14}[rows]
    if gaps is not None:
        x_gap, y_gap = gaps
    width = (1.0 - x_gap * (columns - 1)) / columns
    height = (1.0 - y_gap * (rows - 1)) / rows
    out: list[tuple[float, float, float, float]] = []
    for i in range(4):
        r, c = divmod(i, columns)
        x0 = c * (width + x_gap)
        y1 = 1.0 - r * (height + y_gap)
        # Rounded and clipped: plotly rejects a domain end of -1e-17.
        x_lo, x_hi, y_lo, y_hi = (
            min(1.0, max(0.0, round(v, 9))) for v in (x0, x0 + width, y1 - height, y1)
        )
        out.append((x_lo, x_hi, y_lo, y_hi))
    return tuple(out)


PANEL_FIGURE_WIDTH_PX = 380
"""Width of a figure in the dashboard's docked figure panel (400 px wide)."""
COMPACT_GAP_PX = (84, 80)
"""(x, y) gaps between the PDF panels at a fixed figure height: the right column's tick
labels and axis title; the x tick labels, x title and the next row's panel title."""


def _figure(spec: dict[str, Any]) -> go.Figure:
    """Return ``go.Figure(spec)`` without plotly's per-property validation.

    Validation costs ~5 ms a figure, a tenth of the dashboard's update budget (50 ms);
    the specs here are fixed in code and ``tests/app/test_figures.py`` checks them with
    full validation, so the private ``_validate`` switch is used on this path only.
    """
    return go.Figure(spec, _validate=False)


def plot_config(filename: str) -> dict[str, Any]:
    """Return ``PLOT_CONFIG`` with the PNG download named ``filename`` (no extension)."""
    return {
        **PLOT_CONFIG,
        "toImageButtonOptions": {**PLOT_CONFIG["toImageButtonOptions"], "filename": filename},
    }


def input_label(index: int) -> str:
    """Return the plot label of input ``index``'s deviation with its display unit."""
    name = INPUT_NAMES[index]
    return f"Δ{name} (°)" if index < N_JOINTS else f"Δ{name} (µm)"


def input_display_scale(index: int) -> float:
    """Return the factor from the SI unit of input ``index`` to its display unit (deg, um)."""
    return RAD_TO_DEG if index < N_JOINTS else M_TO_UM


def input_pdf_curve(
    inputs: InputModel, index: int, n: int = 241
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (deviation grid, density) of input ``index`` in display units (deg or um).

    The grid spans +/-4.5 standard uncertainties (normal) or 1.25 half-widths (uniform);
    the density is per display unit, so it integrates to one over the plotted axis.
    Returns empty arrays for an exact input.
    """
    u = float(inputs.std[index])
    if u == 0.0:
        return np.empty(0), np.empty(0)
    half = 4.5 * u if inputs.kinds[index] == "normal" else 1.25 * np.sqrt(3.0) * u
    grid = np.linspace(-half, half, n)
    scale = input_display_scale(index)
    return grid * scale, input_pdf(inputs, index, grid) / scale


def _axis_curve(pdf: AxisPdf, nominal_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (um about nominal, density per um), or empty arrays for a degenerate PDF."""
    x = (np.asarray(pdf.grid_m) - nominal_m) * M_TO_UM
    y = np.asarray(pdf.density_per_m) / M_TO_UM
    if x.size < 2 or not np.all(np.isfinite(y)) or not np.any(y > 0) or np.ptp(x) == 0.0:
        return np.empty(0), np.empty(0)
    return x, y


def _visible_range(x: NDArray[np.float64], y: NDArray[np.float64]) -> list[float]:
    """Return the x range where the density exceeds 1e-3 of its peak, padded by 10 %.

    Grids (lotus, Gaussian) reach far into the tails; trimming where the density is below
    a thousandth of the peak keeps the shape readable and drops nothing visible.
    """
    keep = np.flatnonzero(y > 1e-3 * float(y.max()))
    lo, hi = float(x[keep[0]]), float(x[keep[-1]])
    pad = 0.1 * (hi - lo) if hi > lo else 1.0
    return [lo - pad, hi + pad]


def _axes_layout(
    domain: tuple[float, float, float, float],
    index: int,
    xtitle: str,
    title: str,
    ytitle: str = "density (1/µm)",
) -> dict[str, Any]:
    x0, x1, y0, y1 = domain
    suffix = "" if index == 0 else str(index + 1)
    axis_style = {
        "showline": True,
        "linecolor": "#444",
        "mirror": True,
        "ticks": "outside",
        "gridcolor": "#e5e5e5",
        "zeroline": False,
        # "allow": plotly skips measuring every tick label against the div's edge, the
        # largest part of a redraw after the text layout (labels stay inside anyway).
        "ticklabeloverflow": "allow",
    }
    return {
        f"xaxis{suffix}": {
            **axis_style,
            "domain": [x0, x1],
            "anchor": f"y{suffix}",
            "title": {"text": xtitle, "standoff": 4},
        },
        f"yaxis{suffix}": {
            **axis_style,
            "domain": [y0, y1],
            "anchor": f"x{suffix}",
            "title": {"text": ytitle, "standoff": 4},
            "rangemode": "tozero",
            "exponentformat": "power",
        },
        "_title": {
            # Anchored in pixels above the panel, so that the top row's titles fit in the
            # top margin whatever the figure height (a paper offset grows with it).
            "text": title,
            "x": (x0 + x1) / 2,
            "y": y1,
            "yshift": 4,
            "xref": "paper",
            "yref": "paper",
            "showarrow": False,
            "xanchor": "center",
            "yanchor": "bottom",
            "font": {"size": 13},
        },
    }


def _note(domain: tuple[float, float, float, float], text: str) -> dict[str, Any]:
    """Return a grey note in the upper right of a panel (paper coordinates)."""
    x0, x1, y0, y1 = domain
    return {
        "text": text,
        "x": x1 - 0.01,
        "y": y1 - 0.01,
        "xref": "paper",
        "yref": "paper",
        "xanchor": "right",
        "yanchor": "top",
        "align": "right",
        "showarrow": False,
        "font": {"size": 10, "color": "#666"},
    }


def first_order_pdfs(result: UncertaintyResult) -> tuple[AxisPdf, AxisPdf, AxisPdf] | None:
    """Return the first-order Gaussian PDFs of ``result``'s axes, None for a linear result.

    They come from the first-order covariance every result carries, centred on the
    nominal point (JCGM 100: the first-order estimate is the nominal value).
    """
    first = result.first_order
    if result.method == "linear" or first is None:
        return None
    std = standard_deviations(first.covariance_m2)
    return gaussian_pdfs(np.asarray(result.nominal_position_m), std)


def _grid_spacing(
    columns: int, height: int | None
) -> tuple[dict[str, int], tuple[float, float] | None, float]:
    """Return the margins, panel gaps (None: the defaults) and legend y of the PDF figure.

    At a fixed height in the side panel (a short window) the gaps and the legend are set
    in pixels, so that tick labels, axis titles and the next row's panel titles stay
    apart however short the figure is.
    """
    if height is None or columns != 2:
        return {"l": 62, "r": 16, "t": 34, "b": 40}, None, -0.14 if columns > 1 else -0.06
    margin = {"l": 62, "r": 10, "t": 24, "b": 72}
    plot_h = max(height - margin["t"] - margin["b"], 1)
    plot_w = max(PANEL_FIGURE_WIDTH_PX - margin["l"] - margin["r"], 1)
    return margin, (COMPACT_GAP_PX[0] / plot_w, COMPACT_GAP_PX[1] / plot_h), -44 / plot_h


def pdf_figure(
    result: UncertaintyResult,
    input_index: int = 0,
    columns: int = 2,
    height: int | None = None,
) -> go.Figure:
    """Return the paper's Figure 4 for ``result``: one input PDF and the x, y, z PDFs.

    The first-order Gaussian (``first_order_pdfs``) is overlaid, dashed, on the PDFs of
    any other method.

    Args:
        result: The analysis shown (any method).
        input_index: Which of the nine inputs panel (a) shows (0-5 joints, 6-8 stage).
        columns: Panels per row: 2 gives the paper's 2 x 2 grid, 1 a column for a
            narrow side panel.
        height: Figure height in px, None to fill the container.

    Positions are plotted as deviations from ``result.nominal_position_m`` in um, the
    densities per um; the input as its deviation from the nominal value in deg or um.
    """
    traces: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    layout: dict[str, Any] = {}
    name = INPUT_NAMES[input_index]
    margin, gaps, legend_y = _grid_spacing(columns, height)
    domains = panel_domains(columns, gaps)
    unit = "°" if input_index < N_JOINTS else "µm"
    pieces = [
        _axes_layout(
            domains[0],
            0,
            input_label(input_index),
            f"a) PDF of input {name}",
            f"density (1/{unit})",
        )
    ]
    pieces += [
        _axes_layout(
            domains[k + 1], k + 1, f"{axis} − {axis}₀ (µm)", f"{'bcd'[k]}) PDF of position {axis}"
        )
        for k, axis in enumerate(AXIS_NAMES)
    ]
    for piece in pieces:
        annotations.append(piece.pop("_title"))
        layout.update(piece)
    if gaps is not None:  # level x tick labels (rotated ones ran into the legend), and
        # "−4k" for −4000 µm where five full numbers do not fit a narrow panel's width
        for key in ("xaxis", "xaxis2", "xaxis3", "xaxis4"):
            short = {"tickformat": "~s"} if key != "xaxis" else {}
            layout[key] = {**layout[key], "nticks": 5, "tickangle": 0, **short}

    gx, gy = input_pdf_curve(result.inputs, input_index)
    dist = result.inputs.kinds[input_index]
    if gx.size:
        traces.append(
            {
                "type": "scatter",
                "x": gx,
                "y": gy,
                "mode": "lines",
                "xaxis": "x",
                "yaxis": "y",
                "name": f"input {name} ({dist})",
                "line": {"color": INPUT_COLOR, "width": 2},
                "showlegend": True,
            }
        )
    else:
        annotations.append(_note(domains[0], f"{name} is exact (σ = 0)"))

    method_label = METHOD_LABELS.get(result.method, result.method)
    overlay = first_order_pdfs(result)
    for k, axis in enumerate(AXIS_NAMES):
        ref = str(k + 2)
        x, y = _axis_curve(result.pdfs[k], float(result.nominal_position_m[k]))
        if x.size:
            step = result.pdfs[k].kind == "histogram"
            traces.append(
                {
                    "type": "scatter",
                    "x": x,
                    "y": y,
                    "mode": "lines",
                    "xaxis": f"x{ref}",
                    "yaxis": f"y{ref}",
                    "name": method_label,
                    "legendgroup": "method",
                    "showlegend": k == 0,
                    "fill": "tozeroy",
                    "fillcolor": "rgba(31,119,180,0.18)",
                    "line": {
                        "color": METHOD_COLOR,
                        "width": 1.5,
                        "shape": "hvh" if step else "linear",
                    },
                }
            )
            layout[f"xaxis{ref}"]["range"] = _visible_range(x, y)
        else:
            # No spread: the PDF is a point mass at the mean, drawn as a spike.
            offset = float(result.mean_m[k] - result.nominal_position_m[k]) * M_TO_UM
            traces.append(
                {
                    "type": "scatter",
                    "x": [offset, offset],
                    "y": [0.0, 1.0],
                    "mode": "lines+markers",
                    "xaxis": f"x{ref}",
                    "yaxis": f"y{ref}",
                    "marker": {
                        "symbol": ["line-ew", "triangle-up"],
                        "size": 10,
                        "color": METHOD_COLOR,
                    },
                    "line": {"color": METHOD_COLOR, "width": 2},
                    "showlegend": False,
                    "hovertemplate": f"point mass at {offset:.3g} µm<extra></extra>",
                }
            )
            layout[f"xaxis{ref}"]["range"] = [offset - 1.0, offset + 1.0]
            layout[f"yaxis{ref}"].update(
                range=[0.0, 1.25], showticklabels=False, title={"text": "point mass"}
            )
            annotations.append(
                _note(
                    domains[k + 1],
                    f"no spread in {axis}<br>(σ below the numerical floor;<br>moments undefined)",
                )
            )
        if overlay is not None:
            fx, fy = _axis_curve(overlay[k], float(result.nominal_position_m[k]))
            if fx.size:
                traces.append(
                    {
                        "type": "scatter",
                        "x": fx,
                        "y": fy,
                        "mode": "lines",
                        "xaxis": f"x{ref}",
                        "yaxis": f"y{ref}",
                        "name": "first-order Gaussian",
                        "legendgroup": "gauss",
                        "showlegend": k == 0,
                        "line": {"color": GAUSS_COLOR, "width": 1.5, "dash": "dash"},
                    }
                )
    layout.update(
        margin=margin,
        font=_FONT,
        paper_bgcolor="white",
        plot_bgcolor="white",
        annotations=annotations,
        legend={
            "orientation": "h",
            "x": 0.5,
            "xanchor": "center",
            "y": legend_y,
            "yanchor": "top",
            "font": {"size": 11},
        },
    )
    if height is not None:
        layout["height"] = height
    return _figure({"data": traces, "layout": layout})


def empty_figure(text: str = "no data yet") -> go.Figure:
    """Return a blank plot that says ``text`` (no default axes, grid or ticks)."""
    hidden = {"visible": False}
    return _figure(
        {
            "data": [],
            "layout": {
                "xaxis": hidden,
                "yaxis": hidden,
                "font": _FONT,
                "paper_bgcolor": "white",
                "plot_bgcolor": "white",
                "margin": {"l": 10, "r": 10, "t": 10, "b": 10},
                "annotations": [
                    {
                        "text": text,
                        "x": 0.5,
                        "y": 0.5,
                        "xref": "paper",
                        "yref": "paper",
                        "showarrow": False,
                        "font": {"size": 14, "color": "#888"},
                    }
                ],
            },
        }
    )


def wrap_caption(text: str, width: int = 130) -> str:
    """Return ``text`` broken into lines of at most ``width`` characters with ``<br>``."""
    import textwrap

    return "<br>".join(textwrap.wrap(text, width=width, break_long_words=False))


def report_figure(
    figure: go.Figure, title: str, caption: str, width: int, height: int
) -> go.Figure:
    """Return ``figure`` laid out for a report: a title on top and a caption under it.

    The plotting area keeps its panels; the margins grow to hold the title (top) and
    the legend and caption (bottom), so that nothing is cut off at ``width`` x ``height``.
    """
    lines = wrap_caption(caption, width=max(40, width // 7))
    caption_lines = lines.count("<br>") + 1
    # From the bottom of the plotting area down: tick labels and axis title (48 px), the
    # legend (one or two rows, 30 px), the caption (16 px a line), and 12 px of paper.
    legend_px, caption_px = 48, 48 + 30 + (18 if figure.layout.barmode == "stack" else 0)
    bottom = caption_px + 16 * caption_lines + 12
    top = 80
    plot_height = max(height - top - bottom, 1)
    figure.update_layout(
        width=width,
        height=height,
        title={"text": title, "x": 0.5, "xanchor": "center", "y": 0.985, "font": {"size": 15}},
        margin={"l": 62, "r": 20, "t": top, "b": bottom},
        legend={"y": -legend_px / plot_height, "yanchor": "top"},
    )
    figure.add_annotation(
        text=lines,
        x=0.0,
        y=0.0,
        xref="paper",
        yref="paper",
        xanchor="left",
        yanchor="top",
        yshift=-caption_px,
        align="left",
        showarrow=False,
        font={"size": 11, "color": "#333"},
    )
    return figure


GROUP_COLORS: dict[str, str] = {
    "encoders": "#1f77b4",
    "geometry": "#ff7f0e",
    "stage": "#2ca02c",
    "mounting": "#9467bd",
    "thermal": "#d62728",
}
"""One colour per budget group (kinematics.parameters.GROUPS), in bars and the Pareto."""
TOP_SOURCES = 10


def _group_bars(budget: Budget) -> list[dict[str, Any]]:
    """Return panel (a): per axis and in total, the groups' shares stacked (percent)."""
    rows = [*AXIS_NAMES, "total"]
    shares = np.vstack([budget.group_sum(budget.shares), budget.group_sum(budget.total_shares)])
    contrib = budget.group_sum(budget.contributions_m2)
    return [
        {
            "type": "bar",
            "orientation": "h",
            "y": rows,
            "x": 100.0 * shares[:, g],
            "name": group,
            "legendgroup": group,
            "marker": {"color": GROUP_COLORS.get(group, "#888")},
            "customdata": np.r_[np.sqrt(np.clip(contrib[:, g], 0, None)) * M_TO_UM, np.nan],
            "hovertemplate": f"{group}: %{{x:.1f}} %% of var(%{{y}})<extra></extra>",
            "xaxis": "x",
            "yaxis": "y",
        }
        for g, group in enumerate(budget.group_names)
    ]


def _pareto(budget: Budget) -> list[dict[str, Any]]:
    """Return panel (b): the ten largest sources by share of the trace, and their sum."""
    total = budget.total_shares
    order = [j for j in budget.ranked() if total[j] > 0][:TOP_SOURCES]
    names = [budget.input_names[j] for j in order]
    groups = [budget.groups[j] for j in order]
    values = 100.0 * total[order]
    traces: list[dict[str, Any]] = [
        {
            "type": "bar",
            "x": names,
            "y": values,
            "name": "share of the trace",
            "showlegend": False,
            "marker": {"color": [GROUP_COLORS.get(g, "#888") for g in groups]},
            "customdata": groups,
            "hovertemplate": "%{x} (%{customdata}): %{y:.2f} %% of tr(cov)<extra></extra>",
            "xaxis": "x2",
            "yaxis": "y2",
        },
        {
            "type": "scatter",
            "mode": "lines+markers",
            "x": names,
            "y": np.cumsum(values),
            "name": "cumulative",
            "line": {"color": "#444", "width": 1.5},
            "marker": {"size": 5},
            "hovertemplate": "cumulative to %{x}: %{y:.1f} %%<extra></extra>",
            "xaxis": "x2",
            "yaxis": "y2",
        },
    ]
    mc_total = budget.mc_total_shares
    if mc_total is not None:
        traces.append(
            {
                "type": "scatter",
                "mode": "markers",
                "x": names,
                "y": 100.0 * mc_total[order],
                "name": "Monte Carlo one at a time",
                "marker": {"symbol": "diamond", "size": 9, "color": "#000"},
                "hovertemplate": "%{x}: %{y:.2f} %% (Monte Carlo, alone)<extra></extra>",
                "xaxis": "x2",
                "yaxis": "y2",
            }
        )
    return traces


def budget_figure(budget: Budget | None, height: int | None = None) -> go.Figure:
    """Return the uncertainty budget: groups per axis, and a Pareto of the top ten sources.

    Args:
        budget: The first-order budget (every method's result carries one).
        height: Figure height in px, None to fill the container.

    Panel (a): one bar per axis (x, y, z) and for the trace (total), split into the
    groups' shares of that variance in percent, ``100 sum_j (J_aj u_j)^2 / u_a(y)^2``.
    Panel (b): the ten largest sources by share of the trace, largest first, coloured
    by group, with the cumulative share (a Pareto chart) and, where first order failed
    validation, the Monte Carlo one-at-a-time shares as diamonds. Correlation terms
    (which may be negative) are stated beside panel (b), not stacked.

    Raises:
        ValueError: ``budget`` is None (a result of a method that reports none).
    """
    if budget is None:
        raise ValueError("no budget given; pass the first-order budget of the result")
    traces = _group_bars(budget) + _pareto(budget)
    corr = budget.correlation_shares
    annotations = []
    if np.any(np.abs(corr) > 5e-4):
        annotations.append(
            {
                "text": "correlation terms: "
                + ", ".join(f"{a} {100 * c:+.1f} %" for a, c in zip(AXIS_NAMES, corr, strict=True)),
                "x": 1.0,
                "y": 0.535,
                "xref": "paper",
                "yref": "paper",
                "xanchor": "right",
                "showarrow": False,
                "font": {"size": 10, "color": "#555"},
            }
        )
    axis_style = {
        "showline": True,
        "linecolor": "#444",
        "ticks": "outside",
        "ticklabeloverflow": "allow",  # see _axes_layout
    }
    layout: dict[str, Any] = {
        "barmode": "stack",
        "font": _FONT,
        "margin": {"l": 44, "r": 12, "t": 30, "b": 30},
        "paper_bgcolor": "white",
        "plot_bgcolor": "white",
        "title": {
            "text": "Uncertainty budget (first order)",
            "x": 0.02,
            "xanchor": "left",
            "font": {"size": 13},
        },
        "xaxis": {
            **axis_style,
            "domain": [0.0, 1.0],
            "anchor": "y",
            "range": [0, 100],
            "title": {"text": "(a) share of variance by group (%)", "standoff": 2},
            "gridcolor": "#e5e5e5",
        },
        "yaxis": {**axis_style, "domain": [0.7, 1.0], "autorange": "reversed"},
        "xaxis2": {**axis_style, "domain": [0.0, 1.0], "anchor": "y2", "tickangle": -45},
        "yaxis2": {
            **axis_style,
            "domain": [0.14, 0.5],
            "range": [0, 105],
            "title": {"text": "(b) top ten, % of trace", "standoff": 2},
            "gridcolor": "#e5e5e5",
        },
        "legend": {
            "orientation": "h",
            "x": 0.5,
            "xanchor": "center",
            "y": 0.0,
            "yanchor": "top",
            "font": {"size": 10},
        },
        "annotations": annotations,
    }
    if height is not None:
        layout["height"] = height
    return _figure({"data": traces, "layout": layout})
