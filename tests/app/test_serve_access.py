"""``augur serve`` on a lab network: who may connect, and a clean stop on SIGTERM/SIGINT.

The SIGINT run is also the check of a real start as a user makes it at a terminal: its
printed URL serves the page and its first result is reported before Ctrl+C.

Nothing here binds a non-loopback address: the rules for one are checked on the functions
that decide them, and the served process runs on 127.0.0.1 against the Zaber emulator.
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from app.cli import main
from app.cli.errors import UsageError
from app.cli.serve import access_for, access_lines
from app.dashboard.rawclient import RawClient
from hardware.emulators.zaber import ZaberChainEmulator
from tests.hardware.emulator_process import wait_for

REPO = Path(__file__).resolve().parents[2]


def _args(host: str, token: str | None = None, view: str | None = None, motion: bool = False):
    return argparse.Namespace(host=host, token=token, view_token=view, allow_motion=motion)


def test_loopback_needs_no_token_a_lab_address_gets_one(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("AUGUR_TOKEN", raising=False)
    local = access_for(_args("127.0.0.1"))
    assert local.token is None and local.loopback_only
    assert access_lines(local, "127.0.0.1", 8080) == [
        "augur dashboard: http://127.0.0.1:8080",
        "access: this machine only (loopback), no token",
    ]
    lab = access_for(_args("0.0.0.0", motion=True))
    assert lab.token is not None and len(lab.token) >= 32
    lines = access_lines(lab, "0.0.0.0", 8080)
    assert lines[0] == f"augur dashboard: http://127.0.0.1:8080/?token={lab.token}"
    assert lines[-1].startswith("access: anyone who can reach this port, with the token")
    assert access_for(_args("0.0.0.0")).token != lab.token  # a new one each start


def test_token_from_the_environment_and_a_view_token(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AUGUR_TOKEN", "from-env")
    access = access_for(_args("192.0.2.10", view="viewers"))
    assert (access.token, access.view_token) == ("from-env", "viewers")
    lines = access_lines(access, "192.0.2.10", 8080)
    assert "read-only view:  http://192.0.2.10:8080/?token=viewers" in lines
    assert access_for(_args("192.0.2.10", token="explicit")).token == "explicit"
    with pytest.raises(UsageError, match="must differ"):
        access_for(_args("192.0.2.10", token="same", view="same"))


def test_motion_on_a_lab_address_without_a_token_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    status = main(
        ["serve", "--host", "0.0.0.0", "--token", "", "--allow-motion", "--port", "0"]
        + ["--reports-dir", str(tmp_path)]
    )
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and "refusing --allow-motion on 0.0.0.0 without a token" in line
    # Without motion it is allowed, with a warning line (checked on the function only).
    access = access_for(_args("0.0.0.0", token=""))
    assert access.token is None and not access.loopback_only  # any Host is let in then
    assert access_lines(access, "0.0.0.0", 8080)[-1].startswith("WARNING: access: anyone")


def _serves_the_page_then_its_first_result(
    proc: subprocess.Popen[str], lines: list[str], deadline: float
) -> int:
    """The real port's URL serves the page; then the first analysis is reported, fast.

    Returns:
        The port served.
    """
    urls = [re.match(r"augur dashboard: (http://127\.0\.0\.1:(\d+))$", ln) for ln in lines]
    ((url, port),) = [m.groups() for m in urls if m is not None and m.group(2) != "0"]
    with urllib.request.urlopen(url, timeout=10.0) as response:
        assert response.status == 200 and b"<html" in response.read(2000).lower()
    assert proc.stdout is not None
    first = None
    while first is None and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        first = re.match(r"first analysis \((\S+)\) computed in (\d+) ms$", line.strip())
    # The kernels the first analysis needs are loaded before the URL is printed, so it
    # runs compiled code from the start: tens of ms on a quiet machine (the target is
    # 300 ms), 1.7 s seen with the suite beside three other test runs (load 10). A
    # compile inside it took 10-30 s on this machine: 5 s is generous and still tells.
    assert first is not None, "augur serve did not report its first analysis"
    assert int(first.group(2)) < 5000
    return int(port)


@pytest.mark.slow
@pytest.mark.emulator
@pytest.mark.parametrize(
    ("sig", "motion"),
    [(signal.SIGTERM, True), (signal.SIGINT, True), (signal.SIGTERM, False)],
    ids=["SIGTERM-allow-motion", "SIGINT-allow-motion", "SIGTERM-read-only"],
)
def test_termination_stops_motion_then_disconnects(
    tmp_path: Path, sig: signal.Signals, motion: bool
) -> None:
    events: list[tuple[float, str]] = []
    chain = ZaberChainEmulator(
        "127.0.0.1", 0, on_event=lambda text: events.append((time.monotonic(), text))
    ).start()
    command = [sys.executable, "-m", "app", "serve", "--port", "0", "--backend", "live"]
    command += ["--zaber", f"tcp://127.0.0.1:{chain.port}", "--reports-dir", str(tmp_path)]
    command += ["--no-png-figures"] + (["--allow-motion"] if motion else [])
    proc = subprocess.Popen(
        command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        assert proc.stdout is not None
        lines = []
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line.rstrip())
            if not line or line.startswith("reports go to"):
                break
        assert any(re.match(r"augur dashboard: http://127\.0\.0\.1:\d+$", ln) for ln in lines)
        if sig == signal.SIGINT:  # as a user at the terminal: the page, then Ctrl+C
            port = _serves_the_page_then_its_first_result(proc, lines, deadline)
            # Tabs closed while their panels are drawn (five: two or three of viser's
            # "Queued a ... on a closed connection" warnings each run, before they were
            # quieted); the terminal stays clean (below).
            for _ in range(5):
                with RawClient(port) as client:
                    client.send_camera()
        wait_for(lambda: any("get pos" in text for _, text in events), 10.0, "stage polling")
        signalled = time.monotonic()
        proc.send_signal(sig)
        assert proc.wait(timeout=20.0) == 0
        out = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        chain.close()
    after = [text for t, text in events if t >= signalled]
    stops = [i for i, text in enumerate(after) if "stop" in text and "request" in text]
    gone = [i for i, text in enumerate(after) if text == "client disconnected"]
    assert gone, "the chain was not disconnected"
    if motion:
        assert stops and stops[0] < gone[0]  # stopped first, then disconnected
        assert "augur serve: STOP sent to the machine" in out
    else:
        assert not stops  # it never moved anything: no stop to someone else's program
    assert "Warning" not in out
    assert out.strip().endswith("augur serve: stopped")
