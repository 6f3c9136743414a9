"""Headless Chromium for the dashboard tests (Debian ``chromium`` + the ``playwright`` package).

No ``playwright install``: the system Chromium is launched with ``CHROMIUM_ARGS``, with
which its software WebGL (SwiftShader) renders the scene without a GPU
(``app.dashboard.bench_browser`` holds them, and the timing that ``augur bench
--dashboard`` reports). Also runnable by hand to take a screenshot:
``python -m tests.app.browser URL OUT.png``.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

from app.dashboard.bench_browser import CHROMIUM, CHROMIUM_ARGS, chromium_missing_reason

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "canvas_png", "chromium_missing_reason"]

CANVAS = "canvas[data-engine]"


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
    from playwright.sync_api import sync_playwright

    url, out = argv[0], argv[1]
    width, height = (int(v) for v in (argv[2] if len(argv) > 2 else "1600x1000").split("x"))
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": width, "height": height})
        page.goto(url)
        wait_for_stable_canvas(page)
        page.screenshot(path=out)
        browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
