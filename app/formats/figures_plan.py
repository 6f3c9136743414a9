"""Plotly figures of the planner: pure functions returning a ``go.Figure``.

- ``map_figure``: the workspace map, best over branches and on the fixed branch, side by
  side, masked points left blank.
- ``pdf_comparison_figure``: per axis, the open-loop and closed-loop PDFs of the end point.

Display units: um for lengths, mm^3 for volumes, nats for the KL divergence.
"""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go
from numpy.typing import NDArray
from plotly.subplots import make_subplots

from kinematics.ik import BRANCHES
from kinematics.model import AXIS_NAMES
from kinematics.planning import Objective

_FONT = {"family": "Arial, Helvetica, sans-serif", "size": 12, "color": "#222"}
OPEN_COLOR = "#7f7f7f"
CLOSED_COLOR = "#d62728"


def display_scale(objective: Objective) -> tuple[float, str]:
    """Return (factor from SI, unit) to show an objective's values."""
    if objective.unit == "m^3":
        return 1e9, "mm^3"
    if objective.unit == "nat":
        return 1.0, "nat"
    return 1e6, "um"


def map_figure(
    u_mm: NDArray[np.float64],
    v_mm: NDArray[np.float64],
    best: NDArray[np.float64],
    best_branch: NDArray[np.int64],
    branch_value: NDArray[np.float64],
    objective: Objective,
    fixed_branch: int,
    axes: tuple[str, str],
    title: str,
) -> go.Figure:
    """Return the map as two heatmaps sharing one colour scale.

    Args:
        u_mm: Shape (G,), the first coordinate; ``v_mm`` (H,) the second.
        best: Shape (G, H), best objective (SI unit of ``objective``), NaN where masked.
        best_branch: Shape (G, H), its branch index, -1 where masked.
        branch_value: Shape (G, H), the value on ``fixed_branch``.
        objective: What is mapped (for the unit).
        fixed_branch: Index of the fixed branch.
        axes: Names of the two coordinates.
        title: The figure title.
    """
    scale, unit = display_scale(objective)
    u_name, v_name = axes
    fixed = BRANCHES[fixed_branch]
    fig = make_subplots(
        rows=1,
        cols=2,
        subplot_titles=(
            "best over branches and stage travel",
            f"branch {fixed.short} ({fixed.label})",
        ),
        horizontal_spacing=0.08,
    )
    shown = best * scale
    other = branch_value * scale
    values = np.concatenate([shown.ravel(), other.ravel()])
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    labels = np.array(
        [[BRANCHES[b].short if b >= 0 else "masked" for b in row] for row in best_branch]
    )
    for col, (z, text) in enumerate(((shown, labels), (other, None)), start=1):
        fig.add_trace(
            go.Heatmap(
                x=u_mm,
                y=v_mm,
                z=z.T,
                text=None if text is None else text.T,
                zmin=lo,
                zmax=hi,
                colorscale="Viridis",
                colorbar={"title": {"text": unit}},
                showscale=col == 2,
                hovertemplate=f"{u_name} %{{x:.0f}} mm<br>{v_name} %{{y:.0f}} mm<br>"
                f"%{{z:.4g}} {unit}"
                + ("<br>branch %{text}" if text is not None else "")
                + "<extra></extra>",
            ),
            row=1,
            col=col,
        )
        fig.update_xaxes(title_text=f"{u_name} [mm]", row=1, col=col)
        fig.update_yaxes(
            title_text=f"{v_name} [mm]", scaleanchor=f"x{col}" if col > 1 else "x", row=1, col=col
        )
    fig.update_layout(
        title=title,
        font=_FONT,
        template="plotly_white",
        margin={"l": 60, "r": 20, "t": 80, "b": 50},
    )
    return fig


def volume_figure(
    points_mm: NDArray[np.float64],
    best: NDArray[np.float64],
    best_branch: NDArray[np.int64],
    mc_objective: NDArray[np.float64] | None,
    objective: Objective,
    title: str,
) -> go.Figure:
    """Return a volume map as 3-D points coloured by the best objective (masked ones left out).

    Args:
        points_mm: Shape (P, 3), the points (x, y, z) in mm.
        best: Shape (P,), best objective (SI unit of ``objective``), NaN where masked.
        best_branch: Shape (P,), its branch index, -1 where masked.
        mc_objective: Shape (P,), the Monte Carlo objective per point, or None.
        objective: What is mapped (for the unit).
        title: The figure title.
    """
    scale, unit = display_scale(objective)
    shown = np.isfinite(best)
    branch = [BRANCHES[b].short for b in best_branch[shown]]
    custom: list[list[object]] = [[b] for b in branch]
    hover = f"%{{x:.0f}}, %{{y:.0f}}, %{{z:.0f}} mm<br>%{{marker.color:.4g}} {unit}"
    hover += "<br>branch %{customdata[0]}"
    if mc_objective is not None:
        for row, v in zip(custom, mc_objective[shown] * scale, strict=True):
            row.append(float(v))
        hover += f"<br>Monte Carlo %{{customdata[1]:.4g}} {unit}"
    fig = go.Figure(
        go.Scatter3d(
            x=points_mm[shown, 0],
            y=points_mm[shown, 1],
            z=points_mm[shown, 2],
            mode="markers",
            marker={
                "size": 5,
                "color": best[shown] * scale,
                "colorscale": "Viridis",
                "colorbar": {"title": {"text": unit}},
                "opacity": 0.85,
            },
            customdata=custom,
            hovertemplate=hover + "<extra></extra>",
        )
    )
    fig.update_layout(
        title=title,
        font=_FONT,
        template="plotly_white",
        scene={
            "xaxis_title": "x [mm]",
            "yaxis_title": "y [mm]",
            "zaxis_title": "z [mm]",
            "aspectmode": "data",
        },
        margin={"l": 20, "r": 20, "t": 80, "b": 20},
    )
    return fig


def pdf_comparison_figure(
    open_grid_m: NDArray[np.float64],
    open_pdf: NDArray[np.float64],
    closed_grid_m: NDArray[np.float64],
    closed_pdf: NDArray[np.float64],
    closed_hist: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> go.Figure:
    """Return per-axis PDFs of the end point about its target: open loop above, closed below.

    Args:
        open_grid_m: Shape (3, K), deviations from the target per axis, m.
        open_pdf: Shape (3, K), the open-loop (arm) PDF, 1/m.
        closed_grid_m: Shape (3, K), deviations on the closed loop's scale, m.
        closed_pdf: Shape (3, K), the predicted closed-loop PDF, 1/m.
        closed_hist: (centres (3, B) m, densities (3, B) 1/m) of simulated loop outcomes.

    The two rows have their own scales (the closed loop is ~100 times narrower); the
    closed loop's +/-2 sigma band is shaded on the open-loop row to show the ratio.
    """
    fig = make_subplots(
        rows=2,
        cols=3,
        subplot_titles=[f"{a} open [um]" for a in AXIS_NAMES]
        + [f"{a} closed [um]" for a in AXIS_NAMES],
        vertical_spacing=0.2,
    )
    for a in range(3):
        col = a + 1
        fig.add_trace(
            go.Scatter(
                x=open_grid_m[a] * 1e6,
                y=open_pdf[a] * 1e-6,
                name="open loop (arm)",
                line={"color": OPEN_COLOR},
                showlegend=a == 0,
            ),
            row=1,
            col=col,
        )
        half = float(np.abs(closed_grid_m[a]).max()) / 2.0 * 1e6
        fig.add_vrect(
            x0=-half, x1=half, fillcolor=CLOSED_COLOR, opacity=0.25, line_width=0, row=1, col=col
        )
        fig.add_trace(
            go.Scatter(
                x=closed_grid_m[a] * 1e6,
                y=closed_pdf[a] * 1e-6,
                name="closed loop, predicted",
                line={"color": CLOSED_COLOR},
                showlegend=a == 0,
            ),
            row=2,
            col=col,
        )
        if closed_hist is not None:
            centres, dens = closed_hist
            fig.add_trace(
                go.Bar(
                    x=centres[a] * 1e6,
                    y=dens[a] * 1e-6,
                    name="closed loop, simulated runs",
                    marker={"color": CLOSED_COLOR, "opacity": 0.3},
                    showlegend=a == 0,
                ),
                row=2,
                col=col,
            )
    fig.update_yaxes(title_text="1/um", col=1)
    fig.update_xaxes(nticks=4)
    fig.update_layout(
        title="Open loop (top), closed loop (bottom)",
        font=_FONT,
        template="plotly_white",
        barmode="overlay",
        bargap=0.0,
        margin={"l": 60, "r": 20, "t": 80, "b": 50},
        legend={"orientation": "h", "y": -0.12},
    )
    return fig
