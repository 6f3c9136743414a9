"""``augur serve``: the dashboard in a browser (viser), on the simulated or the live backend."""

from __future__ import annotations

import argparse
import gc
import os
import signal
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from app.cli.arguments import whole_number
from app.cli.commands import help_of
from app.cli.errors import UsageError
from app.cli.warming import Warming, start_warming

if TYPE_CHECKING:
    from app.dashboard.access import Access
    from app.dashboard.app import Dashboard
    from hardware.base import Backend

DEFAULT_PORT = 8080


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``serve`` subcommand."""
    from hardware.config import add_hardware_arguments

    parser = subparsers.add_parser(
        "serve",
        help=help_of("serve"),
        description="Serve the dashboard: the UR5 and stage in 3-D with the live 95 % "
        "ellipsoid, pose and sigma sliders, PDF plots, statistics and report bundles.",
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1, this machine only; 0.0.0.0 serves the "
        "lab network and then needs a token)",
    )
    parser.add_argument(
        "--token",
        default=None,
        help="token a browser needs (in the printed URL, then a cookie); default "
        "$AUGUR_TOKEN, else a new random one on a non-loopback --host, none on loopback; "
        "'' switches it off (refused with --allow-motion on a non-loopback host)",
    )
    parser.add_argument(
        "--view-token",
        default=None,
        help="a second token for read-only viewers: they see everything and may press "
        "STOP, nothing else",
    )
    parser.add_argument(
        "--port",
        type=whole_number,
        default=DEFAULT_PORT,
        help=f"port (default {DEFAULT_PORT}; a busy port moves to the next "
        "free one, the real URL is printed)",
    )
    parser.add_argument(
        "--backend",
        choices=("sim", "live"),
        default="sim",
        help="simulated machine (default) or the live UR + Zaber hardware",
    )
    parser.add_argument(
        "--allow-motion",
        action="store_true",
        help="live backend: allow the dashboard to move (and home) the machine",
    )
    parser.add_argument(
        "--reports-dir",
        type=Path,
        default=Path("augur-reports"),
        help="where report bundles are saved (default ./augur-reports)",
    )
    parser.add_argument(
        "--no-png-figures",
        action="store_true",
        help="report bundles: skip the PNG export of the figures (needs a "
        "Chrome/Chromium for kaleido); HTML is always written",
    )
    parser.add_argument(
        "--assets",
        type=Path,
        default=None,
        metavar="DIR",
        help="folder with the stage geometry xlsm050a.toml (default: the repository's assets/)",
    )
    parser.add_argument(
        "--budget",
        type=Path,
        default=None,
        metavar="FILE",
        help="start with this uncertainty budget (TOML, as augur analyze --budget); "
        "the σ tab can load another",
    )
    add_hardware_arguments(parser)
    parser.set_defaults(func=run)


def served_urls(host: str, port: int) -> list[str]:
    """Return the URLs a browser can use for a server bound to ``host``:``port``."""
    if host not in ("0.0.0.0", "::", ""):
        return [f"http://{host}:{port}"]
    urls = [f"http://127.0.0.1:{port}"]
    address = lab_address()
    if address is not None:
        urls.append(f"http://{address}:{port}")
    return urls


def lab_address() -> str | None:
    """Return this machine's address on its default-route network, None if it has none.

    Connecting a UDP socket sends nothing; it only makes the kernel choose the interface.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.0.2.1", 9))  # TEST-NET-1 (RFC 5737), never routed for real
            address = str(probe.getsockname()[0])
        except OSError:
            return None
    return None if address.startswith("127.") or address == "0.0.0.0" else address


def check_listen_address(host: str) -> None:
    """Raise UsageError unless ``host`` is an address this machine can listen on.

    viser binds in a background thread and a failure there leaves the command silent
    and never listening; binding a throw-away socket first turns it into one line.
    """
    try:
        infos = socket.getaddrinfo(
            host or None, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )
    except (socket.gaierror, UnicodeError) as exc:
        raise UsageError(
            f"--host {host!r} is not an IP address or known host name ({exc})"
        ) from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        try:
            probe.bind(address)
        except OSError as exc:
            raise UsageError(
                f"--host {host}: cannot listen there ({exc.strerror or exc}); use an address "
                "of this machine, 127.0.0.1 or 0.0.0.0"
            ) from None


def backend_opener(args: argparse.Namespace) -> tuple[Callable[[str], Backend], bool]:
    """Return (a function opening a backend by kind, whether live hardware is configured)."""
    from hardware.config import ConfigError, config_from_args
    from hardware.factory import open_backend

    try:
        config = config_from_args(args)
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc

    def opener(kind: str) -> Backend:
        return open_backend(kind, config, args.allow_motion)

    return opener, config.ur_host is not None or config.zaber is not None


def open_backend_for(args: argparse.Namespace) -> Backend:
    """Return the backend named by ``--backend``, configured from the hardware flags."""
    from hardware.base import BackendError

    opener, _ = backend_opener(args)
    try:
        return opener(args.backend)
    except (BackendError, ValueError) as exc:
        raise UsageError(f"cannot open the {args.backend} backend: {exc}") from exc


def access_for(args: argparse.Namespace) -> Access:
    """Return who may open the dashboard, from --host, --token, $AUGUR_TOKEN, --view-token.

    Raises:
        UsageError: --allow-motion on a non-loopback host with the token switched off, or
            a view token equal to the full one.
    """
    from app.dashboard.access import Access, is_loopback, new_token

    token = args.token if args.token is not None else os.environ.get("AUGUR_TOKEN")
    loopback = is_loopback(args.host)
    if token == "" and not loopback and args.allow_motion:
        raise UsageError(
            f"refusing --allow-motion on {args.host} without a token: anyone who can reach "
            "the port could move the machine (drop --token '' to get a generated token)"
        )
    if token is None and (not loopback or args.view_token):
        token = new_token()
    view = args.view_token or None
    if view is not None and view == token:
        raise UsageError("--view-token must differ from the full-access token")
    return Access(token=token or None, view_token=view, loopback_only=loopback)


def access_lines(access: Access, host: str, port: int) -> list[str]:
    """Return the startup lines: the URL(s) and who can reach the dashboard and how."""
    from app.dashboard.access import is_loopback

    suffix = "" if access.token is None else f"/?token={access.token}"
    lines = [f"augur dashboard: {url}{suffix}" for url in served_urls(host, port)]
    if access.view_token is not None:
        lines += [
            f"read-only view:  {url}/?token={access.view_token}" for url in served_urls(host, port)
        ]
    if access.token is not None:
        reach = "this machine" if is_loopback(host) else "anyone who can reach this port"
        lines.append(f"access: {reach}, with the token in the URL (kept in a cookie after)")
    elif is_loopback(host):
        lines.append("access: this machine only (loopback), no token")
    else:
        lines.append(
            f"WARNING: access: anyone who can reach {host}:{port}, no token "
            "(view and change settings; motion is off)"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    """Start the server, print its URL(s) and serve until SIGINT or SIGTERM.

    Python's cyclic garbage collector is off while the server starts: its imports and
    its dashboard allocate millions of objects that live as long as the process, which
    the collector traversed again and again (400 collections, finding about 2 000
    objects of garbage in all) for 0.5-0.9 s of CPU, a fifth of the start. Once the
    dashboard is built, what is alive is frozen (``gc.freeze``: later collections skip
    it, and the start's little garbage stays) and collection resumes; also at once where
    the kernels must be built or compiled first, and wherever the start fails.
    """
    collecting = gc.isenabled()
    gc.disable()
    try:
        return _serve(args, collecting)
    finally:
        if collecting:
            gc.enable()  # also where the start failed, in a process that goes on (tests)


def _serve(args: argparse.Namespace, collecting: bool) -> int:
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port} is not a port number (0-65535)")
    check_listen_address(args.host)
    warming = _start_warming(collecting)  # where needed first, beside the imports and checks
    from app.dashboard.geometry import load_stage_geometry

    try:
        load_stage_geometry(args.assets)  # fail in one line before anything starts
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    budget = None
    if args.budget is not None:
        from app.formats.budget import read_budget

        budget = read_budget(args.budget)  # a ValueError is one line, exit 2
    access = access_for(args)
    backend = open_backend_for(args)
    opener, live_configured = backend_opener(args)
    stopping = threading.Event()
    _on_termination(stopping)
    from app.dashboard.lab import open_dashboard, shut_down

    server = dashboard = None
    try:
        warming.ready_for_first_analysis()  # no first analysis, and no URL, before that
        server, dashboard = open_dashboard(
            args.host,
            args.port,
            access,
            backend,
            args.reports_dir,
            png_figures=not args.no_png_figures,
            live=args.backend == "live",
            allow_motion=args.allow_motion,
            assets_dir=args.assets,
            open_backend=opener if live_configured else None,
        )
        if budget is not None:
            dashboard.use_budget(budget, str(args.budget))
        _collect_from_here(collecting)
        port = server.get_port()
        if port != args.port and args.port != 0:
            print(f"port {args.port} was busy; serving on {port}")
        for line in access_lines(access, args.host, port):
            print(line, flush=True)
        print(f"reports go to {args.reports_dir.resolve()}; Ctrl+C stops.", flush=True)
        _print_first_analysis(dashboard)
        if not stopping.is_set():  # a signal during start-up: no kernels to load now
            from app.dashboard.plan_panel import load_first_search_libraries

            warming.finish_in_background(then=load_first_search_libraries)
        while not stopping.wait(1.0):
            pass
    except KeyboardInterrupt:
        pass  # a second Ctrl+C during start-up: the same clean path
    finally:
        shut_down(dashboard, server, dashboard.backend if dashboard is not None else backend)
        warming.stop()  # after the machine's STOP, which must not wait for a kernel
    print("augur serve: stopped", flush=True)
    return 0


def _start_warming(collecting: bool) -> Warming:
    """Start the kernels' warm-up where the first analysis needs it (``start_warming``).

    A compile on its thread makes garbage for tens of seconds: the collector runs again
    for it (only a start without one gains from having it off; a module to build is
    built with the collector on, ``warming._build_module``).
    """
    warming = start_warming("serve")
    if warming.needed_first and collecting:
        gc.enable()
    return warming


def _collect_from_here(collecting: bool) -> None:
    """Freeze the objects alive now (the start's, alive until the exit: no collection walks
    them again) and let the collector run again if it ran before ``run``."""
    gc.freeze()
    if collecting:
        gc.enable()


def _print_first_analysis(dashboard: Dashboard) -> None:
    """Wait (a minute at most) for the dashboard's first result and say how long it took."""
    if dashboard.wait_idle(60.0) and dashboard.shown is not None:
        result = dashboard.shown.computed.result
        ms = result.elapsed_s * 1e3
        print(f"first analysis ({result.method}) computed in {ms:.0f} ms", flush=True)


def _on_termination(stopping: threading.Event) -> None:
    """Make SIGTERM and SIGINT (Ctrl+C) both end the serve loop through the same path."""

    def handler(signum: int, _frame: object) -> None:
        stopping.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, handler)
