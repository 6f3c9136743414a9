"""STOP latency at the device, quiet and under a flood (``augur bench --dashboard``).

The dashboard is served as ``augur serve`` serves it, on a live backend whose stages are
the Zaber emulator on 127.0.0.1. A raw websocket client presses STOP; the time is taken
from sending the press to the emulator receiving ``stop``. Under a flood, a second client
has first clicked "Save report bundle" 40 times without ever answering the render request
and started 40 uploads of 1 MiB (issue 10 measured 21 s there before STOP had its own path).
"""

from __future__ import annotations

import statistics
import tempfile
import threading
import time
from pathlib import Path

from app.dashboard.access import Access
from app.dashboard.bench import quiet_viser
from app.dashboard.lab import open_dashboard, shut_down
from app.dashboard.rawclient import RawClient
from hardware.config import LabConfig, ZaberSpec
from hardware.emulators.zaber import ZaberChainEmulator
from hardware.live import LiveBackend

PRESSES = 5


class _StopClock:
    """Wakes when the emulator receives a ``stop``."""

    def __init__(self) -> None:
        self.event = threading.Event()

    def on_event(self, text: str) -> None:
        if text.startswith("request") and " stop" in text:
            self.event.set()


def _press(operator: RawClient, button: object, clock: _StopClock) -> float:
    clock.event.clear()
    start = time.perf_counter()
    operator.click(button)
    if not clock.event.wait(30.0):
        raise TimeoutError("STOP did not reach the Zaber emulator within 30 s")
    return time.perf_counter() - start


def _flood(client: RawClient, report: object, upload_uuid: str) -> None:
    for i in range(40):
        client.click(report)
        client.send(
            "FileTransferStartUpload",
            source_component_uuid=upload_uuid,
            transfer_uuid=f"flood-{i}",
            filename="flood.json",
            mime_type="application/json",
            part_count=1,
            size_bytes=1 << 20,
        )
        client.send(
            "FileTransferPart",
            source_component_uuid=upload_uuid,
            transfer_uuid=f"flood-{i}",
            part_index=0,
            content=b"{" * (1 << 20),
        )


def bench_stop() -> list[tuple[str, list[float]]]:
    """Return (label, STOP latencies in s) quiet and under the flood."""
    clock = _StopClock()
    chain = ZaberChainEmulator("127.0.0.1", 0, on_event=clock.on_event).start()
    backend = LiveBackend(LabConfig(zaber=ZaberSpec("tcp", "127.0.0.1", chain.port)), False)
    with tempfile.TemporaryDirectory() as tmp:
        server, dash = open_dashboard(
            "127.0.0.1", 0, Access(token=None), backend, Path(tmp), png_figures=False, live=True
        )
        try:
            deadline = time.monotonic() + 10.0
            while backend.state().stage_m is None and time.monotonic() < deadline:
                time.sleep(0.05)
            dash.wait_idle(60.0)
            with RawClient(server.get_port()) as operator, RawClient(server.get_port()) as flood:
                time.sleep(0.5)  # both counted as browsers (first camera message)
                stop = dash.machine.stop_button
                quiet = [_press(operator, stop, clock) for _ in range(PRESSES)]
                upload = dash.next_steps.upload_transform._impl.uuid
                _flood(flood, dash.controls.report, upload)
                time.sleep(0.2)
                flooded = []
                for _ in range(PRESSES):
                    flooded.append(_press(operator, stop, clock))
                    time.sleep(0.1)
            # The bundle the flood got made ends (saved, its download to a browser that
            # has left dropped) before the server stops, not among the printed rows.
            dash.report_limits.wait_done(60.0)
        finally:
            shut_down(dash, server, backend)
            chain.close()
    return [("STOP, quiet", quiet), ("STOP, 40 report clicks + 40 uploads", flooded)]


def print_stop_bench() -> None:
    """Print the STOP figures with the flooded/quiet ratio."""
    with quiet_viser():
        results = bench_stop()
    base = statistics.median(results[0][1])
    print("\nSTOP at the device (Zaber emulator), from a raw websocket client")
    for label, times in results:
        median = statistics.median(times)
        print(
            f"  {label:<40} median {median * 1e3:7.1f} ms, max {max(times) * 1e3:7.1f} ms   "
            f"{median / base:5.1f} x quiet   (target < 500 ms)"
        )
