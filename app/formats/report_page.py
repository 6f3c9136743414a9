"""The one-page report of an analysis: ``report.html`` (and its PDF) in a report bundle.

It puts together what a lab report needs, in the units people read: the inputs, the
statistics (the paper's Table 2 layout), the 95 % ellipsoid, the uncertainty budget as a
table with sensitivity coefficients (input, standard uncertainty u(x_i), sensitivity
coefficient c_i = df/dx_i, contribution |c_i| u(x_i) and share of the variance, per
axis, as GUM budget tools such as suncal print it), the figures, the 3-D view with its
caption, warnings and the command that reproduces the numbers.
"""

from __future__ import annotations

import datetime as dt
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.formats.request import AnalysisSettings
from kinematics.model import AXIS_NAMES, INPUT_NAMES
from kinematics.results import FirstOrder, UncertaintyResult
from kinematics.statistics import standard_deviations

METHOD_LABELS = {
    "linear": "first order (JCGM 100)",
    "second-order": "second order (JCGM 100 5.1.2)",
    "mc": "Monte Carlo (JCGM 101)",
    "lotus": "discrete LOTUS (paper eq. 7-9)",
}

_CSS = """
body { font-family: "DejaVu Sans", Arial, sans-serif; margin: 24px auto; max-width: 1000px;
       color: #222; font-size: 13px; }
h1 { font-size: 20px; margin-bottom: 2px; } h2 { font-size: 15px; margin-top: 22px;
     border-bottom: 1px solid #bbb; padding-bottom: 2px; }
table { border-collapse: collapse; margin: 6px 0; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: right; }
th { background: #f0f2f5; } td { white-space: nowrap; } td.l, th.l { text-align: left; }
figure { margin: 10px 0; page-break-inside: avoid; } figcaption { font-size: 12px; color: #444; }
img { max-width: 100%; border: 1px solid #ddd; } .warn { color: #a33; }
code { font-size: 12px; word-break: break-all; }
@page { size: A4; margin: 10mm; }
@media print { body { margin: 0; max-width: none; } h2 { page-break-after: avoid; } }
"""


@dataclass(frozen=True)
class ReportFigure:
    """A figure of the report: a PNG beside report.html, else an interactive HTML file.

    Attributes:
        title: Heading of the figure.
        caption: What it shows (inputs, units).
        png: File name of the PNG, or None.
        html: File name of the interactive figure (linked; shown where there is no PNG).
    """

    title: str
    caption: str
    png: str | None
    html: str | None


def _e(text: object) -> str:
    return html.escape(str(text))


def _fmt(value: float | None, fmt: str) -> str:
    return "undefined" if value is None else format(value, fmt)


def inputs_caption(settings: AnalysisSettings, dh_label: str) -> str:
    """Return the one-line statement of the inputs used in every caption."""
    joints = ", ".join(f"{v:g}" for v in settings.joints_deg)
    stage = ", ".join(f"{v:g}" for v in settings.stage_mm)
    js = ", ".join(f"{v:g}" for v in settings.joint_sigma_deg)
    ss = ", ".join(f"{v:g}" for v in settings.stage_sigma_um)
    method = METHOD_LABELS.get(settings.method, settings.method)
    if settings.method == "mc":
        method += f", {settings.samples:,} trials"
    return (
        f"{settings.robot.upper()}, joints ({joints}) deg, stage ({stage}) mm; "
        f"σ joints ({js}) deg {settings.joint_dist}, σ stage ({ss}) µm {settings.stage_dist}; "
        f"{method}; DH model {dh_label}"
    )


def _inputs_table(settings: AnalysisSettings) -> str:
    rows = []
    for i, name in enumerate(INPUT_NAMES):
        if i < 6:
            value, unit = settings.joints_deg[i], "deg"
            sigma, sunit, dist = settings.joint_sigma_deg[i], "deg", settings.joint_dist
        else:
            value, unit = settings.stage_mm[i - 6], "mm"
            sigma, sunit, dist = settings.stage_sigma_um[i - 6], "µm", settings.stage_dist
        rows.append(
            f"<tr><td class=l>{name}</td><td>{value:g} {unit}</td><td>{sigma:g} {sunit}</td>"
            f"<td class=l>{dist}</td></tr>"
        )
    return (
        "<table><tr><th class=l>input</th><th>nominal</th><th>standard uncertainty</th>"
        "<th class=l>distribution</th></tr>" + "".join(rows) + "</table>"
    )


def _results_table(result: UncertaintyResult) -> str:
    rows = []
    for a, axis in enumerate(AXIS_NAMES):
        nominal = result.nominal_position_m[a]
        low, high = (result.coverage_interval_95_m[a] - nominal) * 1e6
        rows.append(
            f"<tr><td class=l>{axis}</td><td>{nominal * 1e3:.4f}</td>"
            f"<td>{result.mean_m[a] * 1e3:.4f}</td><td>{result.std_m[a] * 1e6:.4g}</td>"
            f"<td>{_fmt(result.skewness[a], '.4f')}</td>"
            f"<td>{_fmt(result.excess_kurtosis[a], '.4f')}</td>"
            f"<td>[{low:+.4g}, {high:+.4g}]</td></tr>"
        )
    ell = result.ellipsoid_95
    axes = ", ".join(f"{s * 1e6:.4g}" for s in ell.semi_axes_m)
    return (
        "<table><tr><th class=l>axis</th><th>nominal (mm)</th><th>mean (mm)</th>"
        "<th>std (µm)</th><th>skewness</th><th>excess kurtosis</th>"
        "<th>95 % interval about nominal (µm)</th></tr>" + "".join(rows) + "</table>"
        f"<p>95 % coverage ellipsoid (JCGM 102), k = {ell.k:.4f}: semi-axes {axes} µm.</p>"
    )


def _first_order(result: UncertaintyResult) -> FirstOrder:
    if result.first_order is None:
        raise ValueError(f"the {result.method} result carries no first-order propagation")
    return result.first_order


def sensitivity_rows(
    settings: AnalysisSettings, result: UncertaintyResult
) -> list[tuple[str, str, list[tuple[float, float, float]]]]:
    """Return per input (name, "u unit", per axis (c_i, |c_i| u_i in µm, share)).

    ``c_i`` is in µm per deg for joints and µm per µm for the stage, from the first-order
    Jacobian at the nominal inputs; the share is of the first-order variance of the axis.
    """
    jac = _first_order(result).jacobian[:3]
    var = np.einsum("aj,j->a", jac**2, result.inputs.std**2)
    out = []
    for j, name in enumerate(INPUT_NAMES):
        joint = j < 6
        per_unit = math.pi / 180.0 * 1e6 if joint else 1.0  # d(um) per (deg | um)
        u = settings.joint_sigma_deg[j] if joint else settings.stage_sigma_um[j - 6]
        cells = []
        for a in range(3):
            c = float(jac[a, j]) * per_unit
            contribution = abs(c) * u
            share = (jac[a, j] * result.inputs.std[j]) ** 2 / var[a] if var[a] > 0 else 0.0
            cells.append((c, contribution, float(share)))
        out.append((name, f"{u:g} {'deg' if joint else 'µm'}", cells))
    return out


def _budget_table(settings: AnalysisSettings, result: UncertaintyResult) -> str:
    head = "".join(
        f"<th>c<sub>{a}</sub> (µm/unit)</th><th>|c<sub>{a}</sub>| u (µm)</th><th>share {a}</th>"
        for a in AXIS_NAMES
    )
    table = sensitivity_rows(settings, result)
    # Coefficients a 1e-9 of the largest are rounding noise of a zero: shown as 0.
    noise = 1e-9 * max((abs(c) for _, _, cells in table for c, _, _ in cells), default=0.0)

    def g(v: float) -> str:
        return "0" if abs(v) <= noise else f"{v:.4g}"

    rows = []
    for name, u, cells in table:
        tds = "".join(
            f"<td>{g(c)}</td><td>{g(cu)}</td><td>{100 * s:.1f} %</td>" for c, cu, s in cells
        )
        rows.append(f"<tr><td class=l>{name}</td><td>{u}</td>{tds}</tr>")
    std = standard_deviations(_first_order(result).covariance_m2) * 1e6
    total = "".join(f"<td></td><td><b>{s:.4g}</b></td><td>100 %</td>" for s in std)
    return (
        f"<table><tr><th class=l>input x<sub>i</sub></th><th>u(x<sub>i</sub>)</th>{head}</tr>"
        + "".join(rows)
        + f"<tr><td class=l><b>combined (first order)</b></td><td></td>{total}</tr></table>"
        "<p>c<sub>i</sub> = ∂(end point)/∂x<sub>i</sub> at the nominal inputs, in µm per "
        "deg (joints) or per µm (stage); |c<sub>i</sub>| u(x<sub>i</sub>) is the standard "
        "uncertainty contributed; shares of the first-order variance (JCGM 100 5.1.3).</p>"
    )


def _figure(fig: ReportFigure) -> str:
    if fig.png is not None:
        body = f'<img src="{_e(fig.png)}" alt="{_e(fig.title)}">'
    elif fig.html is not None:
        body = f'<iframe src="{_e(fig.html)}" style="width:100%;height:640px;border:0"></iframe>'
    else:
        body = "<p>(not available)</p>"
    link = f' (<a href="{_e(fig.html)}">interactive</a>)' if fig.html is not None else ""
    return (
        f"<figure><h2>{_e(fig.title)}</h2>{body}<figcaption>{_e(fig.caption)}{link}"
        "</figcaption></figure>"
    )


def report_html(
    settings: AnalysisSettings,
    result: UncertaintyResult,
    dh_label: str,
    figures: Sequence[ReportFigure],
    command: str,
    notes: Sequence[str] = (),
    now: dt.datetime | None = None,
) -> str:
    """Return the report page (self-contained HTML, images referenced beside it)."""
    stamp = (now or dt.datetime.now(dt.timezone.utc)).strftime("%Y-%m-%d %H:%M UTC")
    method = METHOD_LABELS.get(result.method, result.method)
    samples = "" if result.samples is None else f", {result.samples:,} "
    samples += (
        "" if result.samples is None else ("trials" if result.method == "mc" else "grid points")
    )
    warnings = "".join(f"<li class=warn>{_e(w)}</li>" for w in result.warnings)
    skipped = "".join(f"<li>{_e(n)}</li>" for n in notes)
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>augur report {stamp}: {_e(settings.robot.upper())} end-point uncertainty</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>Uncertainty of the stage end point: {_e(settings.robot.upper())} + 3-axis stage</h1>",
        f"<p>{stamp}; {_e(method)}{_e(samples)}; DH model {_e(dh_label)}; "
        "positions in the DH base frame of the paper's Table 1.</p>",
        "<h2>Inputs</h2>",
        _inputs_table(settings),
        "<h2>Results</h2>",
        _results_table(result),
        "<h2>Uncertainty budget with sensitivity coefficients</h2>",
        _budget_table(settings, result),
        *(_figure(f) for f in figures),
    ]
    if warnings:
        parts += ["<h2>Warnings</h2>", f"<ul>{warnings}</ul>"]
    if skipped:
        parts += ["<h2>Not in this bundle</h2>", f"<ul>{skipped}</ul>"]
    parts += [
        "<h2>Reproduce</h2>",
        f"<p><code>{_e(command)}</code></p>",
        "</body></html>",
    ]
    return "\n".join(parts)
