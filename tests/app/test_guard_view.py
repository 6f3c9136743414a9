"""The message gate and the per-browser view: a browser's own controls pass, and a value
the gate refuses is told to that browser and put back (issue 11, items 6 and 8)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import viser
import viser._messages as vm

from app.dashboard.guard import MessageGuard
from app.dashboard.rawclient import RawClient
from hardware.sim import SimulatedBackend
from tests.app.conftest import plain_dashboard
from tests.hardware.emulator_process import wait_for


def test_own_controls_pass_and_refused_values_are_put_back(tmp_path: Path) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    MessageGuard(server)
    backend = SimulatedBackend(seed=4)
    dash = plain_dashboard(server, backend, tmp_path)
    try:
        assert dash.wait_idle(60.0)
        with RawClient(server.get_port()) as raw:
            wait_for(lambda: len(dash.views) == 1, 10.0, "the browser's view panel")
            (client_id, view) = next(iter(dash.views.items()))
            client = server.get_clients()[client_id]
            told: list[str] = []
            sent: list[Any] = []
            client.add_notification = lambda title, body="", **_: told.append(f"{title}: {body}")  # type: ignore[method-assign,assignment,misc]
            queue = client._websock_connection.queue_message
            client._websock_connection.queue_message = lambda m: (sent.append(m), queue(m))  # type: ignore[method-assign,assignment,func-returns-value]

            raw.update(view.follow, value=True)  # the browser's own checkbox (client.gui)
            wait_for(lambda: view.follow.value is True, 5.0, "the own control to change")

            sx = dash.controls.stage[0]
            before = sx.value
            raw.update(sx, value=60.0)  # typed beyond the 50.8 mm travel
            wait_for(lambda: bool(told), 5.0, "the refusal to be told")
            time.sleep(0.3)
            assert sx.value == before
            assert (
                "sx (mm): 60.0 is outside [0.0, 50.8]" in told[0] and f"kept {before!r}" in told[0]
            )
            back = [
                m for m in sent if isinstance(m, vm.GuiUpdateMessage) and m.uuid == sx._impl.uuid
            ]
            assert back and back[-1].updates == {"value": before}
    finally:
        dash.close()
        server.stop()
        backend.close()
