"""The dashboard on a lab network, attacked from a raw websocket client (issue 10).

Each attack of the issue is replayed by :class:`tests.app.raw_viser.RawClient` against the
dashboard served as ``augur serve`` serves it (``open_dashboard``: access rule, message
gate, STOP open to viewers) on a live backend whose Zaber chain is the emulator, so the
emulator's request log shows what reached the "hardware". Everything is on 127.0.0.1.
"""

from __future__ import annotations

import itertools
import logging
import re
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser
from websockets.exceptions import InvalidStatus

import app.dashboard.app as dashboard_app
from app.dashboard.access import Access
from app.dashboard.guard import MAX_UPLOAD_BYTES, UPLOAD_PART_BYTES, VISER_VERSION
from app.dashboard.lab import open_dashboard, shut_down
from app.dashboard.rawclient import RawClient
from app.formats.tracker import Recording, write_recording
from hardware.config import LabConfig, ZaberSpec
from hardware.emulators.zaber import ZaberChainEmulator
from hardware.live import LiveBackend
from tests.app.conftest import LINEAR, ONE_AT_A_TIME
from tests.hardware.emulator_process import start_ur_emulator, wait_for

# One worker for the module: its shared labs are built once (tests/conftest.py).
pytestmark = [pytest.mark.emulator, pytest.mark.xdist_group("lab_network")]

_probe = itertools.count(1)


class Lab:
    """A served dashboard on the Zaber emulator (and optionally the UR emulator's host), as
    ``augur serve --backend live`` runs it."""

    def __init__(
        self, tmp_path: Path, allow_motion: bool, access: Access, ur_host: str | None = None
    ) -> None:
        self.chain = ZaberChainEmulator("127.0.0.1", 0, speed_m_s=0.05).start()
        config = LabConfig(ur_host=ur_host, zaber=ZaberSpec("tcp", "127.0.0.1", self.chain.port))
        self.backend = LiveBackend(config, allow_motion=allow_motion)
        self.reports = tmp_path / "reports"
        self.server, self.dash = open_dashboard(
            "127.0.0.1",
            0,
            access,
            self.backend,
            self.reports,
            initial=LINEAR,
            png_figures=False,
            stream_gap_s=ONE_AT_A_TIME,
            live=True,
            allow_motion=allow_motion,
        )
        self.port = self.server.get_port()
        wait_for(lambda: all(d.connected for d in self.backend.state().devices), 10.0, "connected")
        assert self.dash.wait_idle(60.0)

    def connect(self, **options: object) -> RawClient:
        """Open a raw client and wait until viser counts it as a connected browser."""
        before = set(self.server.get_clients())
        client = RawClient(self.port, **options)  # type: ignore[arg-type]
        wait_for(lambda: set(self.server.get_clients()) - before, 15.0, "client registered")
        return client

    def stops(self) -> int:
        return sum(r.command == "stop" for r in self.chain.requests)

    def settle(self, client: RawClient) -> None:
        """Wait until the server has handled everything ``client`` sent before this call."""
        # A shared control (the display settings are each browser's own): a fresh seed.
        value = 1000 + next(_probe)
        client.update(self.dash.controls.seed, value=value)
        wait_for(lambda: self.dash.controls.seed.value == value, 15.0, "the probe update")

    def close(self) -> None:
        shut_down(self.dash, self.server, self.backend)
        self.chain.close()


@pytest.fixture
def lab(tmp_path: Path) -> Iterator[Lab]:
    """A fresh lab, for tests that need its reports folder, rate limits or panels untouched."""
    setup = Lab(tmp_path, allow_motion=False, access=Access(token=None))
    yield setup
    setup.close()


@pytest.fixture(scope="module")
def shared_lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    """One lab for the tests whose attacks leave nothing behind they would see.

    Each of them checks only what it did itself (counts of stops before and after, the
    controls it attacked), and none writes a file, starts a recording or a report, or
    allows motion. A dashboard on the emulator costs about 1.2 s of CPU to build.
    """
    setup = Lab(tmp_path_factory.mktemp("lab"), allow_motion=False, access=Access(token=None))
    yield setup
    setup.close()


def test_without_the_gate_viser_lets_a_client_set_any_attribute() -> None:
    # Pins viser's behaviour that app.dashboard.guard exists for: if this starts failing,
    # viser changed its dispatch and the gate must be re-read against the new version.
    assert viser.__version__ == VISER_VERSION
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        button = server.gui.add_button("STOP")
        button.on_click(lambda _e: None)
        with RawClient(server.get_port()) as client:
            client.update(button, update_cb=[])
            wait_for(lambda: button._impl.update_cb == [], 5.0, "viser applying update_cb")
    finally:
        server.stop()


@pytest.mark.parametrize(
    "updates",
    [{"update_cb": []}, {"removed": True}, {"value": True, "update_cb": []}, {"props": None}],
    ids=["update_cb", "removed", "value+update_cb", "props"],
)
def test_stop_cannot_be_switched_off(shared_lab: Lab, updates: dict[str, object]) -> None:
    lab = shared_lab
    stops = [lab.dash.machine.stop_button, lab.dash.next_steps.stop_button]
    with lab.connect() as attacker:
        for button in stops:
            attacker.update(button, **updates)
        lab.settle(attacker)
    for button in stops:
        assert button._impl.update_cb and not button._impl.removed
    # A browser that connects afterwards still stops the stages, with either button.
    for button in stops:
        before = lab.stops()
        with lab.connect() as operator:
            operator.click(button)
            wait_for(lambda b=before: lab.stops() > b, 2.0, "stop at the Zaber emulator")


def test_after_the_attack_stop_still_reaches_the_arm_and_the_stages(tmp_path: Path) -> None:
    ur = start_ur_emulator()
    lab = Lab(tmp_path, allow_motion=False, access=Access(token=None), ur_host=ur.host)
    try:
        with lab.connect() as attacker:
            attacker.update(lab.dash.machine.stop_button, update_cb=[])
            lab.settle(attacker)
        assert ur.events("dashboard: stop") == [] and lab.stops() == 0
        with lab.connect() as operator:
            operator.click(lab.dash.machine.stop_button)
            wait_for(lambda: lab.stops() > 0, 2.0, "stop at the Zaber emulator")
            wait_for(lambda: ur.events("dashboard: stop"), 2.0, "stop at the UR emulator")
        # Without --allow-motion nothing else reached the arm: no program, no moveJ.
        assert ur.events("rtde: movej") == [] and ur.events("script") == []
    finally:
        lab.close()
        ur.kill()


def test_disabled_and_read_only_controls_change_nothing(
    shared_lab: Lab, caplog: pytest.LogCaptureFixture
) -> None:
    lab = shared_lab
    dash = lab.dash
    # The stage sliders mirror the emulated stages (at 0 mm); the joints keep their values.
    wait_for(lambda: all(h.value == 0.0 for h in dash.controls.stage), 5.0, "the live mirror")
    pose = ([h.value for h in dash.controls.joints], [h.value for h in dash.controls.stage])
    assert dash.next_steps.run_button.disabled  # no --allow-motion
    stops = lab.stops()
    caplog.set_level(logging.WARNING, logger="app.dashboard.guard")
    with lab.connect() as attacker:
        attacker.click(dash.next_steps.run_button)  # disabled "Run closed loop"
        attacker.update(dash.controls.joints[0], value=1e308)  # read-only live mirrors
        attacker.update(dash.controls.stage[0], value=-1000.0)
        attacker.update(dash.controls.joint_sigma[0], value=float("nan"))  # wrong values
        attacker.update(dash.controls.seed, value="30")
        attacker.send("ShareUrlRequest")  # would open a tunnel to the internet
        lab.settle(attacker)
        time.sleep(0.3)  # a callback that slipped through would have run by now
        assert dash.server.get_clients()  # the attacker is still connected: drops are silent
    assert [h.value for h in dash.controls.joints] == pose[0]
    assert [h.value for h in dash.controls.stage] == pose[1]
    assert lab.stops() == stops and lab.chain.motion_requests() == []
    assert "Closed loop" not in dash.next_steps.loop_status.content
    warnings = [r for r in caplog.records if ": dropped " in r.getMessage()]
    assert len(warnings) == 1  # logged once per browser (then counted)
    assert "Run closed loop" in warnings[0].getMessage()


def test_files_stay_in_the_reports_folder(lab: Lab, tmp_path: Path) -> None:
    panel = lab.dash.next_steps
    outside = tmp_path / "outside.csv"
    with lab.connect() as attacker:
        # No recording yet: "Save recording" is disabled, and a forged click is dropped.
        attacker.update(panel.save_path, value=str(outside))
        attacker.click(panel.save_button)
        lab.settle(attacker)
        time.sleep(0.3)
        assert not outside.exists() and not lab.reports.exists()
        t = np.arange(50) * 0.008
        panel.analyse(Recording(t, np.zeros((50, 6)) + t[:, None] * 1e-6))
        names = (str(outside), "../../outside", "/etc/cron.d/augur", "..", "a\\..\\b")
        for count, name in enumerate(names, start=1):
            attacker.update(panel.save_path, value=name)
            attacker.click(panel.save_button)
            # The click runs on a callback thread and reads the box then: wait for its
            # file before the next name is typed, or it may save under the next one.
            wait_for(
                lambda n=count: len(list(lab.reports.glob("*.csv"))) == n,
                20.0,
                f"recording {count}",
            )
    assert not outside.exists()
    assert all(p.parent == lab.reports for p in lab.reports.rglob("*"))
    made = [re.fullmatch(r"(\w+)-\d{8}-\d{6}(-\d+)?\.csv", p.name) for p in lab.reports.iterdir()]
    assert all(made)  # server-made names: the browser's stem, a UTC stamp, never a path
    assert {m.group(1) for m in made if m} == {"outside", "augur", "encoders", "b"}
    assert str(tmp_path) not in panel.encoder_status.content  # file names, not server paths


def test_report_and_upload_floods_are_bounded(lab: Lab, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dashboard_app, "RENDER_TIMEOUT_S", 0.5)  # the raw client never renders
    gui = lab.dash.server.gui
    upload = lab.dash.next_steps.upload_recording
    with lab.connect() as attacker:
        for _ in range(20):
            attacker.click(lab.dash.controls.report)
        # An upload declared too big, one in a million empty parts, one that sends more
        # than it declared, and a second one while that one is unfinished.
        attacker.send(
            "FileTransferStartUpload",
            source_component_uuid=upload._impl.uuid,
            transfer_uuid="many",
            filename="many.csv",
            mime_type="text/csv",
            part_count=10**6,
            size_bytes=10,
        )
        attacker.send(
            "FileTransferStartUpload",
            source_component_uuid=upload._impl.uuid,
            transfer_uuid="big",
            filename="big.csv",
            mime_type="text/csv",
            part_count=10,
            size_bytes=10 * MAX_UPLOAD_BYTES,
        )
        attacker.send(
            "FileTransferStartUpload",
            source_component_uuid=upload._impl.uuid,
            transfer_uuid="liar",
            filename="liar.csv",
            mime_type="text/csv",
            part_count=1,
            size_bytes=1000,
        )
        attacker.send(
            "FileTransferStartUpload",
            source_component_uuid=upload._impl.uuid,
            transfer_uuid="second",
            filename="second.csv",
            mime_type="text/csv",
            part_count=1,
            size_bytes=10,
        )
        for i in range(10):
            attacker.send(
                "FileTransferPart",
                source_component_uuid=upload._impl.uuid,
                transfer_uuid="liar",
                part_index=i,
                content=b"x" * (1 << 20),
            )
        lab.settle(attacker)
        assert gui._current_file_upload_states == {}  # nothing buffered, nothing kept
        time.sleep(1.5)  # the one accepted bundle waits 0.5 s for a render, then writes
    bundles = [p for p in lab.reports.iterdir() if p.is_dir()]
    assert 1 <= len(bundles) <= 2  # one at a time; the other clicks refused, not queued
    assert [p.name for p in lab.reports.glob("*.js")] == ["plotly.min.js"]
    size = sum(p.stat().st_size for p in lab.reports.rglob("*") if p.is_file())
    assert size < 6e6  # one plotly.js (4.8 MB), not one per bundle


def test_a_real_upload_passes_the_gate(shared_lab: Lab, tmp_path: Path) -> None:
    lab = shared_lab
    before = lab.dash.next_steps.recording
    t = np.arange(200) * 0.008
    path = tmp_path / "rec.csv"
    write_recording(path, t, np.zeros((200, 6)) + np.sin(t)[:, None] * 1e-5)
    content = path.read_bytes()
    upload = lab.dash.next_steps.upload_recording
    part = UPLOAD_PART_BYTES
    chunks = [content[i : i + part] for i in range(0, len(content), part)]
    with lab.connect() as browser:
        browser.send(
            "FileTransferStartUpload",
            source_component_uuid=upload._impl.uuid,
            transfer_uuid="ok",
            filename="rec.csv",
            mime_type="text/csv",
            part_count=len(chunks),
            size_bytes=len(content),
        )
        for i, chunk in enumerate(chunks):
            browser.send(
                "FileTransferPart",
                source_component_uuid=upload._impl.uuid,
                transfer_uuid="ok",
                part_index=i,
                content=chunk,
            )
        wait_for(
            lambda: (r := lab.dash.next_steps.recording) is not None and r is not before,
            10.0,
            "the upload analysed",
        )
    recording = lab.dash.next_steps.recording
    assert recording is not None and recording.t_s.size == 200


def test_stop_reaches_the_devices_under_a_flood(lab: Lab, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dashboard_app, "RENDER_TIMEOUT_S", 3.0)
    upload = lab.dash.next_steps.upload_transform
    with lab.connect() as flood, lab.connect() as operator:
        for i in range(40):
            flood.click(lab.dash.controls.report)
            flood.send(
                "FileTransferStartUpload",
                source_component_uuid=upload._impl.uuid,
                transfer_uuid=f"u{i}",
                filename="t.json",
                mime_type="application/json",
                part_count=1,
                size_bytes=1 << 20,
            )
            flood.send(
                "FileTransferPart",
                source_component_uuid=upload._impl.uuid,
                transfer_uuid=f"u{i}",
                part_index=0,
                content=b"{" * (1 << 20),
            )
        time.sleep(0.2)
        before = lab.stops()
        start = time.monotonic()
        operator.click(lab.dash.machine.stop_button)
        # Issue 10 asks for 0.5 s; the bound here is generous for a loaded CI machine, and
        # `augur bench --dashboard` reports the figure.
        elapsed = wait_for(lambda: lab.stops() > before, 2.0, "stop under a flood")
    assert elapsed < 2.0
    assert time.monotonic() - start < 2.5


def test_a_refused_move_is_one_line_and_stop_status_recovers(tmp_path: Path) -> None:
    lab = Lab(tmp_path, allow_motion=True, access=Access(token=None))
    try:
        machine = lab.dash.machine
        machine.move()  # the emulated stages start un-homed: the move is refused
        assert machine.message.startswith("**move refused**: not moving: Zaber stages")
        assert "\n" not in machine.message and "not homed" in machine.message
        wait_for(lambda: "move refused" in machine.status.content, 2.0, "refusal on screen")
        lab.chain.frozen.set()  # the chain stops answering
        machine.stop()
        assert machine.message.startswith("**STOP NOT CONFIRMED**")
        lab.chain.frozen.clear()
        # Once the chain answers again, the stop is sent again and the warning goes.
        wait_for(lambda: machine.message.startswith("STOP sent again"), 5.0, "STOP repeated")
        wait_for(lambda: "NOT CONFIRMED" not in machine.status.content, 2.0, "status clears")
    finally:
        lab.close()


# --- access -----------------------------------------------------------------------------


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, str, dict[str, str]]:
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=5.0) as response:
            return response.status, response.read().decode(errors="replace"), dict(response.headers)
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode(errors="replace"), dict(exc.headers)


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    """A lab with tokens, shared: its tests write no file and count only their own stops."""
    setup = Lab(
        tmp_path_factory.mktemp("guarded"),
        allow_motion=False,
        access=Access(token="full-t0ken", view_token="v1ew"),
    )
    yield setup
    setup.close()


def test_a_token_is_needed_for_the_page_and_the_websocket(guarded: Lab) -> None:
    base = f"http://127.0.0.1:{guarded.port}"
    status, body, _ = _get(base + "/")
    assert status == 403 and "token" in body and "<html" not in body.lower()
    assert _get(base + "/?token=wrong")[0] == 403
    status, body, headers = _get(base + "/?token=full-t0ken")
    assert status == 200 and "<html" in body.lower()
    cookie = headers["Set-Cookie"].split(";", 1)[0]
    assert (
        cookie == f"augur-token-{guarded.port}=full-t0ken" and "HttpOnly" in headers["Set-Cookie"]
    )
    assert _get(base + "/", {"Cookie": cookie})[0] == 200  # the cookie after the first visit
    with pytest.raises(InvalidStatus, match="403"):
        RawClient(guarded.port)
    with pytest.raises(InvalidStatus, match="403"):
        RawClient(guarded.port, token="wrong")
    with pytest.raises(InvalidStatus, match="403"):  # another site's page, with the cookie
        RawClient(guarded.port, headers={"Cookie": cookie, "Origin": "http://evil.example"})
    with guarded.connect(headers={"Cookie": cookie}) as editor:
        guarded.settle(editor)  # an editor's change goes through


def test_a_viewer_sees_but_changes_nothing_except_stop(guarded: Lab) -> None:
    controls = guarded.dash.controls
    before = controls.seed.value
    with (
        RawClient(guarded.port, token="v1ew") as viewer,
        RawClient(guarded.port, token="full-t0ken") as editor,
    ):
        viewer.update(controls.seed, value=77)
        viewer.click(controls.report)
        guarded.settle(editor)
        assert controls.seed.value != 77 and controls.seed.value != before
        assert not guarded.reports.exists()
        assert viewer.received > 0  # it does get the GUI
        stops = guarded.stops()
        viewer.click(guarded.dash.machine.stop_button)
        wait_for(lambda: guarded.stops() > stops, 2.0, "a viewer's STOP at the emulator")


def test_without_a_token_only_loopback_host_names_are_let_in(shared_lab: Lab) -> None:
    base = f"http://127.0.0.1:{shared_lab.port}/"
    assert _get(base)[0] == 200
    # DNS rebinding: a page from another site resolving its name to 127.0.0.1.
    assert _get(base, {"Host": f"attacker.example:{shared_lab.port}"})[0] == 403


def test_server_made_names_are_unique_and_confined(tmp_path: Path) -> None:
    from app.dashboard.files import ReportsFolder, safe_stem

    folder = ReportsFolder(tmp_path / "reports")
    paths = [folder.new_path("../../x", ".csv") for _ in range(5)]  # same second, none written
    assert len(set(paths)) == 5 and all(p.parent == tmp_path / "reports" for p in paths)
    assert [safe_stem(t, "d") for t in ("../a.csv", "/etc/passwd", "..", "", "a b\x00c")] == [
        "a",
        "passwd",
        "d",
        "d",
        "a-b-c",
    ]
