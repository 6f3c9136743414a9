"""The dashboard's page carries augur's head script, which turns multisampling off under
software WebGL only (``app.dashboard.page_head``).

What the server serves is read over HTTP from a served dashboard on 127.0.0.1; what the
script decides is run in headless Chromium (skipped with the reason where it is missing)
on a small page with the script in its head, served by playwright's own router (no
socket): under Chromium's SwiftShader, under a renderer name made to read as a GPU, and
with ``?antialias``. The dashboard's own 3-D view is checked in ``test_browser_e2e.py``.
"""

from __future__ import annotations

import gzip
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from app.dashboard import page_head
from app.dashboard.page_head import HEAD_JS, MULTISAMPLING_LOG, with_head_script
from tests.app.conftest import BLANK_PAGES, simulated_dashboard

PAGE = b"<!doctype html><html><head><title>t</title></head><body><canvas></canvas></body></html>"


def test_the_script_is_the_first_element_of_the_head() -> None:
    html = with_head_script(b'<html lang="en"><head data-x="1"><meta charset="utf-8" /></head>')
    assert html == (
        b'<html lang="en"><head data-x="1"><script>'
        + HEAD_JS.encode()
        + b'</script><meta charset="utf-8" /></head>'
    )
    with pytest.raises(ValueError, match="no <head>"):
        with_head_script(b"<html><body></body></html>")


def _viser_like(body: bytes, gzipped: bool) -> Any:
    """An HTTP handler that answers every path as viser does: ``body``, maybe gzipped."""

    def inner(_connection: Any, request: Request) -> Response:
        payload = gzip.compress(body) if gzipped else body
        headers = Headers(
            **{
                "Content-Type": "text/html; charset=utf-8",
                "Content-Length": str(len(payload)),
                "Content-Encoding": "gzip" if gzipped else "identity",
            }
        )
        return Response(200, "OK", headers, payload)

    return inner


def _get(handler: Any, path: str) -> Response:
    response = handler(None, Request(path, Headers()))
    assert isinstance(response, Response)
    return response


@pytest.mark.parametrize("gzipped", [False, True])
def test_the_page_gets_the_script_and_its_length_other_paths_do_not(gzipped: bool) -> None:
    handler = page_head.wrap(_viser_like(PAGE, gzipped))
    for path in ("/", "/index.html", "/?token=abc"):
        response = _get(handler, path)
        body = gzip.decompress(response.body) if gzipped else response.body
        assert body == with_head_script(PAGE)
        assert response.headers.get_all("Content-Length") == [str(len(response.body))]
    # Another file of the same type (viser serves only its page, but any other path is
    # passed through as it is).
    assert _get(handler, "/other.html").body == (gzip.compress(PAGE) if gzipped else PAGE)


def test_a_refused_or_missing_page_is_passed_through() -> None:
    missing = Response(404, "NOT FOUND", Headers(), b"NOT FOUND")
    assert page_head.wrap(lambda _c, _r: missing)(None, Request("/", Headers())) is missing
    assert page_head.wrap(lambda _c, _r: None)(None, Request("/", Headers())) is None


def test_the_served_dashboard_page_carries_the_script(tmp_path: Path) -> None:
    with simulated_dashboard(tmp_path, seed=3, served=True) as dash:
        url = f"http://127.0.0.1:{dash.server.get_port()}/"
        with urllib.request.urlopen(url, timeout=30) as answer:
            html = answer.read()
    head = html[html.find(b"<head") :]
    assert head[head.find(b">") + 1 :].startswith(b"<script>" + HEAD_JS.encode())


# What viser's client does when it mounts its 3-D view (R3F's default: multisampled).
CONTEXT_JS = """() => {
  const gl = document.querySelector("canvas").getContext("webgl2", { antialias: true });
  return gl.getContextAttributes().antialias;
}"""
# Make the WebGL renderer's name read as a GPU's (before the head script runs).
GPU_NAME_JS = """
for (const proto of [WebGLRenderingContext.prototype, WebGL2RenderingContext.prototype]) {
  const getParameter = proto.getParameter;
  proto.getParameter = function (p) {
    return p === 0x9246 ? "ANGLE (NVIDIA, NVIDIA GeForce RTX 3060)" : getParameter.call(this, p);
  };
}
"""


# Count the reads of the renderer's name (UNMASKED_RENDERER_WEBGL).
COUNT_READS_JS = """
window.__reads = 0;
for (const proto of [WebGLRenderingContext.prototype, WebGL2RenderingContext.prototype]) {
  const getParameter = proto.getParameter;
  proto.getParameter = function (p) {
    if (p === 0x9246) window.__reads += 1;
    return getParameter.call(this, p);
  };
}
"""


@contextmanager
def _page(
    browser: Any, query: str = "", init: str | None = None
) -> Iterator[tuple[Any, list[str]]]:
    """A page of ``PAGE`` with the head script, at 127.0.0.1:9/``query`` through
    playwright's router (no socket), ``init`` run before it; and its console's lines."""
    page = browser.new_page()
    console: list[str] = []
    page.on("console", lambda message: console.append(message.text))
    try:
        if init is not None:
            page.add_init_script(init)
        page.route(
            "http://127.0.0.1:9/**",
            lambda route: route.fulfill(
                body=with_head_script(PAGE), content_type="text/html; charset=utf-8"
            ),
        )
        page.goto(f"http://127.0.0.1:9/{query}")
        yield page, console
    finally:
        page.close()


@pytest.mark.browser
@BLANK_PAGES
@pytest.mark.parametrize(
    ("query", "gpu", "antialias", "says"),
    [
        ("", False, False, "off (software WebGL"),
        ("?antialias", False, True, "on (?antialias)"),
        ("", True, True, 'on ("ANGLE (NVIDIA'),
    ],
)
def test_multisampling_is_off_under_software_webgl_only(
    browser: Any, query: str, gpu: bool, antialias: bool, says: str
) -> None:
    with _page(browser, query, GPU_NAME_JS if gpu else None) as (page, console):
        assert page.evaluate(CONTEXT_JS) is antialias
        lines = [line for line in console if line.startswith(MULTISAMPLING_LOG)]
        assert lines and lines[0].startswith(f"{MULTISAMPLING_LOG} {says}"), console


@pytest.mark.browser
@BLANK_PAGES
def test_the_renderer_is_read_once_a_page_for_both_scripts(browser: Any) -> None:
    """The head script reads the WebGL renderer; the light box's check reuses what it read."""
    from app.dashboard.scene import _DETECT_SOFTWARE_JS, RENDERER_LOG

    with _page(browser, init=COUNT_READS_JS) as (page, console):
        page.evaluate(_DETECT_SOFTWARE_JS)
        assert page.evaluate("window.__reads") == 1
        said = [line for line in console if line.startswith(RENDERER_LOG)]
        assert said and "SwiftShader" in said[0], console
