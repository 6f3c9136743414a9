"""A script of augur's at the top of the dashboard's page, run before viser's own code.

Some choices are made once, when viser's client creates the 3-D view's WebGL context,
before the page has opened its websocket: a script the server sends later comes too late
for them. The one made here is multisampling. Under software WebGL (Chrome's SwiftShader,
Mesa's llvmpipe: no GPU) a multisampled frame shades every covered pixel four times; the
dashboard's 3-D view took 200-230 ms a frame at 1920 x 1080 with it and 110-150 ms
without, which is what decides how long a slider drag blocks the page. So under a software
renderer the context is created without multisampling (edges are drawn aliased); with a
GPU nothing changes. ``?antialias`` in the page's address keeps multisampling anyway.

How it is attached: :func:`wrap` wraps viser's HTTP handler (which serves its client as
one ``index.html``) so that the page it returns carries :data:`HEAD_JS` as the first
element of its ``<head>``; :func:`app.dashboard.access.open_server` puts it in every
server's request path.
"""

from __future__ import annotations

import gzip
import threading
from collections.abc import Callable
from typing import Any

from websockets.http11 import Request, Response

from app.dashboard.scene import RENDERER_NAME_JS, SOFTWARE_RENDERERS

ProcessRequest = Callable[[Any, Request], Any]

MULTISAMPLING_LOG = "augur: multisampling"
"""How the script's console line starts: ``... off (software WebGL "NAME")`` or ``... on``."""

HEAD_JS = """
(() => {
  if (new URLSearchParams(window.location.search).has("antialias")) {
    console.info("LOG on (?antialias)");
    return;
  }
  const name = NAME;
  if (!new RegExp("RENDERERS", "i").test(name)) {
    console.info(`LOG on ("${name}")`);
    return;
  }
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, attributes) {
    if (type === "webgl2" || type === "webgl") {
      attributes = Object.assign({}, attributes, { antialias: false });
    }
    return getContext.call(this, type, attributes);
  };
  console.info(`LOG off (software WebGL "${name}")`);
})();
""".replace("RENDERERS", SOFTWARE_RENDERERS).replace("LOG", MULTISAMPLING_LOG)
HEAD_JS = HEAD_JS.replace("NAME", RENDERER_NAME_JS)

_TAG = f"<script>{HEAD_JS}</script>".encode()
_PAGES = ("/", "/index.html")


def with_head_script(html: bytes) -> bytes:
    """Return ``html`` with :data:`HEAD_JS` as the first element of its ``<head>``.

    Raises:
        ValueError: for a page without a ``<head>`` (not viser's page).
    """
    start = html.find(b"<head")
    end = html.find(b">", start) if start >= 0 else -1
    if end < 0:
        raise ValueError("the page has no <head> to put augur's script in")
    return html[: end + 1] + _TAG + html[end + 1 :]


class _Pages:
    """The page with the script, made once for each body viser serves (plain, gzip)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._made: dict[tuple[str, bytes], bytes] = {}

    def body(self, encoding: str, served: bytes) -> bytes:
        key = (encoding, served)
        with self._lock:
            made = self._made.get(key)
        if made is None:
            if encoding == "gzip":
                made = gzip.compress(with_head_script(gzip.decompress(served)), mtime=0)
            else:
                made = with_head_script(served)
            with self._lock:
                self._made[key] = made
        return made


def wrap(inner: ProcessRequest | None) -> ProcessRequest:
    """Return viser's request handler ``inner``, its page served with :data:`HEAD_JS`."""
    pages = _Pages()

    def process_request(connection: Any, request: Request) -> Any:
        response = None if inner is None else inner(connection, request)
        if not isinstance(response, Response) or response.status_code != 200:
            return response
        if request.path.partition("?")[0] not in _PAGES:
            return response
        if not response.headers.get("Content-Type", "").startswith("text/html"):
            return response
        encoding = response.headers.get("Content-Encoding", "identity")
        if encoding not in ("gzip", "identity"):
            return response  # not one viser makes: served as it is
        body = pages.body(encoding, bytes(response.body))
        headers = response.headers.copy()
        del headers["Content-Length"]  # websockets' Headers adds a value on assignment
        headers["Content-Length"] = str(len(body))
        return Response(response.status_code, response.reason_phrase, headers, body)

    return process_request
