"""Static exports of reports: figure PNGs through kaleido, page PDFs through Chromium.

Both need a Chrome or Chromium on the machine (kaleido 1.x drives the installed one; no
browser is downloaded). :func:`chrome_path` finds it, Debian's headless shell first; where
there is none, the exports return a note saying what was skipped instead of raising.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import plotly.graph_objects as go

PNG_SCALE = 2
"""Pixel density of exported PNGs: 2 prints sharply at the figure's layout size."""
PDF_TIMEOUT_S = 60.0
HEADLESS_SHELL = "chromium-headless-shell"
"""Debian's package (and command) of Chromium's rendering engine without a browser's user
interface around it: what the exports need, and lighter to start. Four figures' PNGs,
byte for byte the same as through ``chromium``, took 3.0-3.6 s and 0.5 CPU-s in the
browser instead of 4.2-4.7 s and 1.8 CPU-s (2026-12-22)."""


@dataclass(frozen=True)
class Export:
    """What an export wrote and what it skipped.

    Attributes:
        files: Names of the files written.
        notes: One sentence per file skipped, saying why.
    """

    files: tuple[str, ...]
    notes: tuple[str, ...]


def chrome_path() -> str | None:
    """Return the Chrome or Chromium the exports drive, None if there is none.

    ``$BROWSER_PATH`` where set (kaleido's own choice of browser, kept), else
    ``chromium-headless-shell`` where it is on the path, else the browser kaleido finds.
    """
    shell = shutil.which(HEADLESS_SHELL)
    if shell is not None and "BROWSER_PATH" not in os.environ:
        return shell
    try:
        from choreographer.browsers.chromium import Chromium
    except ImportError:
        return None
    return Chromium.find_browser(skip_local=False)


def missing_reason() -> str | None:
    """Return why static export cannot run here, None when it can."""
    try:
        import kaleido  # noqa: F401
    except ImportError:
        return "kaleido is not installed (pip install 'kaleido>=1')"
    if chrome_path() is None:
        return "no Chrome or Chromium found (install chromium, e.g. apt-get install chromium)"
    return None


def write_pngs(figures: Mapping[str, go.Figure], folder: Path) -> Export:
    """Write ``folder/<name>.png`` of every figure in one kaleido session (one browser start).

    Each figure is exported at its layout width and height, ``PNG_SCALE`` times denser.
    """
    names = [f"{name}.png" for name in figures]
    reason = missing_reason()
    if reason is not None:
        return Export((), tuple(f"{name} skipped: {reason}" for name in names))
    try:
        _kaleido_pngs([(figure, folder / f"{name}.png") for name, figure in figures.items()])
    except Exception as exc:  # kaleido and choreographer raise their own types
        return Export(
            (), tuple(f"{name} skipped: the static export failed ({exc})" for name in names)
        )
    return Export(tuple(names), ())


KALEIDO_OPTIONS: dict[str, object] = {"mathjax": False}
"""What kaleido's page loads besides the plotly.js installed with plotly: nothing.

Left unset (as ``plotly.io.write_image`` leaves it unless ``plotly.io.defaults.mathjax``
names a file), kaleido's page loads MathJax from cdnjs.cloudflare.com at every export: a
request off the lab network that no figure of augur needs (none has LaTeX text)."""


def _kaleido_pngs(figures: list[tuple[go.Figure, Path]], scale: float = PNG_SCALE) -> None:
    """Write each figure as PNG at its layout size (plotly's default size where it has
    none) times ``scale``, in one kaleido session (one browser start); raise on failure."""
    import kaleido
    import plotly.io as pio

    specs = [
        {
            "fig": figure.to_dict(),
            "path": path,
            "opts": {
                "format": "png",
                "width": figure.layout.width or pio.defaults.default_width,
                "height": figure.layout.height or pio.defaults.default_height,
                "scale": scale,
            },
        }
        for figure, path in figures
    ]
    kaleido.write_fig_from_object_sync(specs, kopts={**KALEIDO_OPTIONS, "path": chrome_path()})


def write_png(figure: go.Figure, path: Path, scale: float = 1.0) -> None:
    """Write one figure as ``path`` (PNG) at its layout size times ``scale``; raise on
    failure, with kaleido's or choreographer's error, or saying what is missing."""
    reason = missing_reason()
    if reason is not None:
        raise RuntimeError(reason)
    _kaleido_pngs([(figure, path)], scale)


def html_to_pdf(html: Path, pdf: Path) -> Export:
    """Print the page ``html`` to ``pdf`` with headless Chromium (A4, backgrounds kept)."""
    chrome = chrome_path()
    if chrome is None:
        return Export((), (f"{pdf.name} skipped: no Chrome or Chromium found to print it",))
    command = [
        chrome,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--no-pdf-header-footer",
        "--run-all-compositor-stages-before-draw",
        "--virtual-time-budget=10000",
        f"--print-to-pdf={pdf}",
        html.resolve().as_uri(),
    ]
    try:
        subprocess.run(command, capture_output=True, timeout=PDF_TIMEOUT_S, check=True)  # noqa: S603 - a fixed argument list, no shell
    except (OSError, subprocess.SubprocessError) as exc:
        return Export((), (f"{pdf.name} skipped: Chromium could not print the page ({exc})",))
    if not pdf.exists() or pdf.stat().st_size == 0:
        return Export((), (f"{pdf.name} skipped: Chromium wrote no PDF",))
    return Export((pdf.name,), ())
