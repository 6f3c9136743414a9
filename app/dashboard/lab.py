"""The dashboard as ``augur serve`` runs it on a lab network: behind the access rule and the
message gate, STOP open to every viewer, and one shutdown path that stops what may move.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import viser

from app.dashboard.access import Access, open_server
from app.dashboard.app import Dashboard
from hardware.base import Backend, BackendError

LEFT_BROWSER_WARNING = r"Queued a \w+ on a closed connection"
"""What viser warns of each message queued to a browser that has gone (a closed tab, a
lost network): on a dashboard, any browser may leave while its panels are drawn or an
update is on its way, and nothing is lost (the server's state is what it was)."""


def quiet_left_browsers() -> None:
    """Keep viser's warnings of messages to a browser that has left out of the terminal.

    Left in, a user of ``augur serve`` saw lines like ``UserWarning: Queued a
    GuiFolderMessage on a closed connection ...`` with a line of viser's source, each time
    a tab was closed while the dashboard drew it, as if something had failed.
    """
    warnings.filterwarnings("ignore", message=LEFT_BROWSER_WARNING, category=UserWarning)


def open_dashboard(
    host: str, port: int, access: Access, backend: Backend, reports_dir: Path, **options: Any
) -> tuple[viser.ViserServer, Dashboard]:
    """Serve the dashboard behind ``access`` and the message gate; STOP open to viewers.

    ``options`` go to :class:`app.dashboard.app.Dashboard`. A browser that leaves is not
    warned of (``quiet_left_browsers``).
    """
    quiet_left_browsers()
    server, guard = open_server(host, port, access)
    try:
        dashboard = Dashboard(server, backend, reports_dir, **options)
    except BaseException:
        server.stop()
        raise
    # A stop must work for everyone who can see the machine, read-only viewers included.
    guard.allow_stop(dashboard.machine.stop_button)
    guard.allow_stop(dashboard.next_steps.stop_button)
    return server, dashboard


def shut_down(
    dashboard: Dashboard | None, server: viser.ViserServer | None, backend: Backend
) -> None:
    """Stop what this server may have set moving, then disconnect and stop serving.

    With motion allowed, every axis gets a stop first (the closed loop's thread is told to
    end too); without, nothing is sent: the server never moved anything and must not stop
    a program someone runs from the pendant.
    """
    if backend.motion_allowed:
        try:
            if dashboard is not None:
                dashboard.next_steps.stop_loop()  # ends a closed loop, then stops the machine
            else:
                backend.stop()
            print("augur serve: STOP sent to the machine", flush=True)
        except BackendError as exc:
            print(f"augur serve: STOP NOT CONFIRMED: {exc}", flush=True)
    if dashboard is not None:
        dashboard.close()
    if server is not None:
        server.stop()
    backend.close()
