"""Who may open the dashboard: a token, like Jupyter's, checked before viser sees a request.

A server bound to a loopback address (127.0.0.0/8, ``localhost``, ``::1``) is open to this
machine's users without a token unless one is given. Any other address needs one: a
browser presents it once as ``?token=...`` in the URL that ``augur serve`` prints, and
gets it back as a cookie (HttpOnly, SameSite=Strict, one name per port), so the page's
assets and its websocket are let in too. A request without a valid token gets
``403 Forbidden`` and nothing of the GUI, both for plain HTTP and for the websocket
handshake. An optional second token opens the dashboard read-only: such a browser sees
everything and may press STOP, nothing else (:mod:`app.dashboard.guard` enforces that per
message).

Two further checks close what a token alone leaves open: a websocket handshake whose
``Origin`` is another site is refused (a page on the internet must not drive a browser's
open dashboard), and without a token the ``Host`` must be a loopback name (no DNS
rebinding onto a loopback server).

How it is attached: viser (1.1.1) passes its own HTTP handler to ``websockets``'
``serve(..., process_request=...)`` when the server starts. :func:`open_server` wraps that
argument for the duration of the ``ViserServer`` constructor, so every request meets the
check first and viser's handler only sees the ones let in.
"""

from __future__ import annotations

import dataclasses
import hmac
import http
import ipaddress
import secrets
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from typing import Any
from urllib.parse import parse_qs, urlsplit

import viser
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from app.dashboard import page_head
from app.dashboard.guard import EDITOR, VIEWER, MessageGuard, Role

_PATCH_LOCK = threading.Lock()

ProcessRequest = Callable[[Any, Request], Any]


def is_loopback(host: str) -> bool:
    """Return True when ``host`` names only this machine (127.0.0.0/8, ::1, localhost)."""
    name = host.strip("[]").lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    """Return a fresh random token (32 url-safe characters, 192 bits)."""
    return secrets.token_urlsafe(24)


@dataclass(frozen=True)
class Access:
    """The access rule of one server.

    Attributes:
        token: Opens the dashboard with full control; None: no token needed (loopback).
        view_token: Opens it read-only; None: no read-only access.
        port: The port served, naming the cookie (cookies do not separate ports).
        loopback_only: The server is bound to a loopback address: without a token, the
            ``Host`` a browser used must then be a loopback name too.
    """

    token: str | None
    view_token: str | None = None
    port: int = 0
    loopback_only: bool = True

    @property
    def cookie_name(self) -> str:
        return f"augur-token-{self.port}"

    def role(self, request: Request) -> Role | None:
        """Return the role ``request`` is let in with, None when it is refused."""
        presented = _presented_tokens(request, self.cookie_name)
        if self.token is None:
            return EDITOR if not self.loopback_only or _host_is_loopback(request) else None
        if any(_same(t, self.token) for t in presented):
            return EDITOR
        if self.view_token is not None and any(_same(t, self.view_token) for t in presented):
            return VIEWER
        return None

    def check(self, request: Request) -> Response | None:
        """Return the 403 response for a refused request, None for one let in."""
        if _is_websocket(request) and not _same_origin(request):
            return _forbidden("a page from another site may not open this dashboard")
        if self.role(request) is None:
            return _forbidden(
                "a valid token is needed: open the URL that augur serve printed "
                "(http://HOST:PORT/?token=...)"
            )
        return None

    def wrap(self, inner: ProcessRequest | None) -> ProcessRequest:
        """Return viser's request handler ``inner`` behind this check."""

        def process_request(connection: Any, request: Request) -> Any:
            refused = self.check(request)
            if refused is not None:
                return refused
            response = None if inner is None else inner(connection, request)
            token = _query_token(request)
            if isinstance(response, Response) and token is not None and self.role(request):
                response.headers["Set-Cookie"] = (
                    f"{self.cookie_name}={token}; Path=/; HttpOnly; SameSite=Strict"
                )
            return response

        return process_request


def open_server(host: str, port: int, access: Access) -> tuple[viser.ViserServer, MessageGuard]:
    """Start a viser server whose every request passes ``access`` and every message the gate.

    The cookie is named after the port actually bound (a busy port moves up). Until the
    rule is attached, right after viser's constructor returns, every request is refused.

    Returns:
        The server and its message gate (to let viewers press the stop buttons).
    """
    import websockets.asyncio.server as ws_server

    with _PATCH_LOCK, _recording_serve(ws_server) as seen:
        server = viser.ViserServer(host=host, port=port, verbose=False)
    bound = dataclasses.replace(access, port=server.get_port())
    # The websockets server reads process_request for each new connection.
    # The page carries augur's head script (page_head), behind the same check.
    seen["server"].process_request = bound.wrap(page_head.wrap(seen["process_request"]))
    guard = MessageGuard(server, role_of=lambda cid: _role_of_client(server, bound, cid))

    def tell_viewers(client: viser.ClientHandle) -> None:
        if _role_of_client(server, bound, client.client_id) == VIEWER:
            client.add_notification(
                "Read-only view",
                "You see everything and may press STOP; other changes are not applied.",
                with_close_button=True,
            )

    server.on_client_connect(tell_viewers)
    return server, guard


@contextmanager
def _recording_serve(ws_server: Any) -> Iterator[dict[str, Any]]:
    """Record the ``websockets`` server viser starts and viser's own request handler."""
    seen: dict[str, Any] = {}
    original = ws_server.serve

    def serve(handler: Any, *args: Any, **kwargs: Any) -> Any:
        seen["process_request"] = kwargs.get("process_request")
        kwargs["process_request"] = lambda _conn, _req: _forbidden("the server is starting")
        started = original(handler, *args, **kwargs)
        seen["server"] = started.server  # the last call is the one that bound its port
        return started

    ws_server.serve = serve
    try:
        yield seen
    finally:
        ws_server.serve = original


def _role_of_client(server: viser.ViserServer, access: Access, client_id: int) -> Role:
    connection = server._websock_server._live_connections.get(client_id)
    request = getattr(connection, "request", None)
    if request is None:
        return VIEWER  # unknown: least privilege
    return access.role(request) or VIEWER


def _same(presented: str, expected: str) -> bool:
    return hmac.compare_digest(presented.encode(), expected.encode())


def _query_token(request: Request) -> str | None:
    values = parse_qs(urlsplit(request.path).query).get("token")
    return values[0] if values else None


def _presented_tokens(request: Request, cookie_name: str) -> list[str]:
    tokens = []
    query = _query_token(request)
    if query is not None:
        tokens.append(query)
    header = request.headers.get("Authorization", "")
    if header.lower().startswith("token "):
        tokens.append(header[6:].strip())
    for raw in request.headers.get_all("Cookie"):
        try:
            cookie = SimpleCookie(raw)
        except CookieError:
            continue
        if cookie_name in cookie:
            tokens.append(cookie[cookie_name].value)
    return tokens


def _is_websocket(request: Request) -> bool:
    return request.headers.get("Upgrade", "").lower() == "websocket"


def _host_is_loopback(request: Request) -> bool:
    host = request.headers.get("Host", "")
    name = host.rsplit(":", 1)[0] if not host.startswith("[") else host.split("]")[0] + "]"
    return is_loopback(name)


def _same_origin(request: Request) -> bool:
    origin = request.headers.get("Origin")
    if origin is None:
        return True  # not a browser: the token (or loopback) decides
    return urlsplit(origin).netloc.lower() == request.headers.get("Host", "").lower()


def _forbidden(why: str) -> Response:
    body = f"403 Forbidden: {why}\n".encode()
    headers = Headers(
        [("Content-Type", "text/plain; charset=utf-8"), ("Content-Length", str(len(body)))]
    )
    return Response(http.HTTPStatus.FORBIDDEN, "Forbidden", headers, body)
