"""Headless Chromium for the dashboard tests (Debian ``chromium`` + the ``playwright`` package).

No ``playwright install``: the system Chromium is launched with ``CHROMIUM_ARGS``, with
which its software WebGL (SwiftShader) renders the scene without a GPU
(``app.dashboard.bench_browser`` holds them, and the timing that ``augur bench
--dashboard`` reports). Where Debian's ``chromium-headless-shell`` is installed, the
tests run that (``browser_executable``). Also runnable by hand to take a screenshot:
``python -m tests.app.browser URL OUT.png``.

Chromium's CPU is most of these tests' cost: a page load takes it about 10 CPU-seconds
(JavaScript, then the first frames), and every second a page stays open some tenths
more, as viser renders a frame a second when idle and for a quarter of a second after
each update, each rasterised in software by the GPU process. Tests that check what the
page does, not how it is laid out, therefore draw the 3-D canvas at half the window's
pixel density (``page_url``), which about halves the GPU process's share.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from app.dashboard.bench_browser import CHROMIUM, CHROMIUM_ARGS, chromium_missing_reason
from app.formats.export import HEADLESS_SHELL

__all__ = [
    "CHROMIUM",
    "CHROMIUM_ARGS",
    "browser_executable",
    "canvas_png",
    "chromium",
    "chromium_missing_reason",
    "page_url",
]


def browser_executable() -> str:
    """Return the Chromium the tests launch: Debian's ``chromium-headless-shell`` where it
    is on the path, else ``chromium``.

    The shell is the Blink, V8 and SwiftShader of ``chromium`` without a browser's user
    interface around them (Chrome's former headless mode, the one playwright itself runs
    headless; the reports' exports use it too, ``app.formats.export.HEADLESS_SHELL``). The
    three modules that open pages took 40-45 CPU-s on it where they took 56-58 on
    ``chromium``, back to back on 2026-12-22. ``augur bench --dashboard`` keeps
    ``chromium``, whose figures the README lists.
    """
    return shutil.which(HEADLESS_SHELL) or CHROMIUM


CANVAS = "canvas[data-engine]"
LOW_DPR = 0.5
"""The canvas's pixels per CSS pixel in tests that do not look at the layout (viser's
``?fixedDpr``): a quarter of the pixels to rasterise per frame. It also fixes the density,
which viser otherwise adapts to the frame rate (a page under load lowers it)."""


def page_url(port: int, dpr: float | None = LOW_DPR) -> str:
    """Return the dashboard's address on 127.0.0.1:``port``, its canvas at ``dpr``.

    Args:
        port: The viser server's port.
        dpr: viser's ``fixedDpr`` (canvas pixels per CSS pixel); None for viser's own,
            what a user gets (the browser's density, lowered when frames are slow).
            The canvas's pixel height is what the browser reports as its camera's
            ``image_height``, from which the dashboard sizes the PDF figure: a test of
            the layout keeps the user's density.
    """
    url = f"http://127.0.0.1:{port}/"
    return url if dpr is None else f"{url}?fixedDpr={dpr:g}"


@contextmanager
def chromium() -> Iterator[Any]:
    """Headless Chromium (a playwright ``Browser``), closed on exit.

    One per test module at most, not per session: while playwright's sync API runs, the
    thread that started it counts as inside a running asyncio loop, which would break any
    later test of the worker that starts one (``asyncio.run``).
    """
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=browser_executable(), headless=True, args=CHROMIUM_ARGS
        )
        try:
            yield browser
        finally:
            browser.close()


def canvas_png(page: Any) -> bytes:
    """Return a PNG screenshot of the 3-D canvas only (clipped page shot: no stability wait)."""
    box = page.locator(CANVAS).bounding_box()
    if box is None:
        raise RuntimeError("the 3-D canvas is not laid out")
    return bytes(page.screenshot(clip=box, animations="disabled"))


def wait_for_stable_canvas(page: Any, timeout_s: float = 60.0, interval_s: float = 1.0) -> bytes:
    """Wait until two canvas screenshots in a row are equal and not blank; return the PNG."""
    import io

    from PIL import Image

    deadline = time.monotonic() + timeout_s
    page.wait_for_selector(CANVAS, timeout=timeout_s * 1000)
    previous = b""
    while time.monotonic() < deadline:
        shot = canvas_png(page)
        gray = np.asarray(Image.open(io.BytesIO(shot)).convert("L"), dtype=np.int16)
        if shot == previous and int(gray.max()) - int(gray.min()) > 40:
            return shot
        previous = shot
        time.sleep(interval_s)
    raise TimeoutError(f"the 3-D view did not settle within {timeout_s} s")


def main(argv: list[str]) -> int:
    """Open ``argv[0]`` and save a full-page screenshot to ``argv[1]`` once the view settles."""
    url, out = argv[0], argv[1]
    width, height = (int(v) for v in (argv[2] if len(argv) > 2 else "1600x1000").split("x"))
    with chromium() as browser:
        page = browser.new_page(viewport={"width": width, "height": height})
        page.goto(url)
        wait_for_stable_canvas(page)
        page.screenshot(path=out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
