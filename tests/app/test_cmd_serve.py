"""``augur serve``: flags, the printed URLs, one-line errors, its icons and its kernels' warm-up."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from app.cli import build_parser, main
from app.cli.serve import served_urls


def test_flags_and_defaults() -> None:
    args = build_parser().parse_args(["serve"])
    assert (args.host, args.port, args.backend, args.allow_motion) == (
        "127.0.0.1",
        8080,
        "sim",
        False,
    )
    assert args.reports_dir == Path("augur-reports")
    args = build_parser().parse_args(
        [
            "serve",
            "--backend",
            "live",
            "--allow-motion",
            "--ur-host",
            "10.0.0.5",
            "--zaber",
            "/dev/ttyUSB0",
        ]
    )
    assert args.backend == "live" and args.allow_motion and args.ur_host == "10.0.0.5"


def test_urls_for_loopback_and_all_interfaces() -> None:
    assert served_urls("127.0.0.1", 8081) == ["http://127.0.0.1:8081"]
    urls = served_urls("0.0.0.0", 8081)
    assert urls[0] == "http://127.0.0.1:8081"
    assert all(re.fullmatch(r"http://[\d.]+:8081", u) for u in urls)


def test_a_bad_port_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--port", "70000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["augur serve: error: --port 70000 is not a port number (0-65535)"]


# A real ``augur serve`` in a process of its own, its printed URL, the page it serves, its
# first result and its stop on Ctrl+C (SIGINT): the SIGINT case of
# ``tests/app/test_serve_access.py::test_termination_stops_motion_then_disconnects``,
# which starts that process anyway (each start costs 4-5 s of CPU).


def test_missing_stage_geometry_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import gc

    assert main(["serve", "--port", "0", "--assets", str(tmp_path)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "xlsm050a.toml not found" in line and "--assets" in line
    assert gc.isenabled()  # off during a start only: this process goes on


@pytest.mark.parametrize(
    ("host", "message"),
    [
        ("999.0.0.1", "--host '999.0.0.1' is not an IP address or known host name"),
        ("192.0.2.77", "--host 192.0.2.77: cannot listen there"),  # TEST-NET-1, not ours
    ],
)
def test_an_address_not_on_this_machine_is_one_line(
    capsys: pytest.CaptureFixture[str], host: str, message: str
) -> None:
    # Before the check, viser failed to bind in its thread: nothing printed, never listening.
    assert main(["serve", "--host", host, "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_the_command_exits_with_mains_status_after_freezing_the_heap(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import app.cli as cli

    calls: list[str] = []
    monkeypatch.setattr(cli, "main", lambda: calls.append("main") or 2)
    monkeypatch.setattr(cli.gc, "freeze", lambda: calls.append("freeze"))
    # Here the watchdog would end this test process: only that it is armed, after the work.
    monkeypatch.setattr(
        cli.faulthandler,
        "dump_traceback_later",
        lambda seconds, exit: calls.append(f"watchdog {seconds} {exit}"),
    )
    with pytest.raises(SystemExit) as exited:
        cli.entry()
    assert exited.value.code == 2
    assert calls == ["main", "freeze", f"watchdog {cli.EXIT_LIMIT_S} True"]  # the work first


_STUCK_AT_EXIT = """
import threading
import app.cli as cli

def never_ends() -> None:
    threading.Event().wait()

def main() -> int:
    threading.Thread(target=never_ends, name="stuck", daemon=False).start()
    print("done", flush=True)
    return 0

cli.EXIT_LIMIT_S = 1.0
cli.main = main
cli.entry()
"""


def test_a_teardown_that_never_ends_is_ended_with_every_thread_s_stack() -> None:
    # A thread that is no daemon keeps the interpreter's teardown waiting for good; the
    # child is given ten seconds (its watchdog fires after one), where without the watchdog
    # ``subprocess.run`` raises ``TimeoutExpired`` and the test fails.
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _STUCK_AT_EXIT], capture_output=True, text=True, timeout=10
    )
    assert out.stdout == "done\n"
    assert out.returncode == 1
    assert "Timeout (0:00:01)!" in out.stderr and "never_ends" in out.stderr


def test_viser_icons_from_one_opened_zip_are_viser_s_own() -> None:
    import viser
    from viser import _gui_api, _gui_handles, _icons

    from app.dashboard import icons

    assert icons.read_once()
    assert _gui_api.svg_from_icon is icons.svg_from_icon  # type: ignore[attr-defined]
    assert _gui_handles.svg_from_icon is icons.svg_from_icon  # type: ignore[attr-defined]
    for name in (viser.Icon.HAND_STOP, viser.Icon.FILE_EXPORT, viser.Icon.PLAYER_PLAY):
        assert icons.svg_from_icon(name) == _icons.svg_from_icon(name)
        assert icons.svg_from_icon(name).lstrip().startswith("<svg")


def test_the_warm_up_waits_for_the_first_result_unless_the_first_analysis_needs_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import threading

    from app.cli.warming import Warming
    from kinematics import kernels

    started: list[threading.Event] = []
    release = threading.Event()

    def fake_warm(stop: threading.Event) -> float:
        started.append(stop)
        release.wait(10.0)
        return 0.0

    monkeypatch.setattr(kernels, "warm", fake_warm)
    later = Warming(needed_first=False)
    later.ready_for_first_analysis()  # nothing to wait for
    assert not started
    later.finish_in_background()
    later.finish_in_background()  # once only
    release.set()
    later.stop()  # joined: the thread has ended
    assert len(started) == 1 and started[0].is_set()
    stopped = Warming(needed_first=False)
    stopped.stop()
    stopped.finish_in_background()  # a stop before the first result: nothing loads
    assert len(started) == 1
    first = Warming(needed_first=True)
    first.ready_for_first_analysis()
    assert len(started) == 2


def test_what_a_first_action_loads_follows_the_kernels_on_the_warm_up_thread(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import threading

    from app.cli.warming import Warming
    from kinematics import kernels

    order: list[str] = []
    monkeypatch.setattr(kernels, "warm", lambda stop: order.append("kernels") or 0.0)

    def then() -> None:
        order.append(f"then on {threading.current_thread().name}")

    later = Warming(needed_first=False)
    later.finish_in_background(then=then)
    later.stop()
    assert order == ["kernels", "then on augur-warm"]
    order.clear()
    first = Warming(needed_first=True)  # every kernel loaded before the first analysis
    first.ready_for_first_analysis()
    first.finish_in_background(then=then)
    first.stop()
    assert order == ["kernels", "then on augur-warm"]  # the kernels not loaded twice
    order.clear()
    stopped = Warming(needed_first=False)
    stopped.stop()
    stopped.finish_in_background(then=then)
    assert order == []


def test_the_warm_up_waits_for_the_process_beside_the_build_and_a_stop_ends_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``Warming`` loads the kernels once the process that compiled some of them beside the
    module's build has ended (else it would compile them too), and a stop (Ctrl+C during
    a first start) ends that process rather than wait for its compile."""
    import subprocess
    import sys
    import time

    from app.cli.warming import Warming
    from kinematics import kernels

    warmed_at: list[float] = []
    monkeypatch.setattr(kernels, "warm", lambda stop: warmed_at.append(time.monotonic()) or 0.0)
    beside = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.5)"])
    first = Warming(needed_first=True, beside=beside)
    first.ready_for_first_analysis()
    assert beside.poll() == 0 and len(warmed_at) == 1  # ended by itself, then the warm-up
    long = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    stopped = Warming(needed_first=False, beside=long)
    t0 = time.monotonic()
    stopped.stop()
    assert long.poll() is not None and time.monotonic() - t0 < 10.0
    stopped.finish_in_background()  # after a stop: nothing loads
    assert len(warmed_at) == 1


def test_a_module_build_starts_the_process_beside_it_first(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from app.cli import warming
    from kinematics import aot, kernels

    order: list[str] = []
    monkeypatch.setattr(warming, "announce_compiling", lambda command: True)
    monkeypatch.setattr(warming, "compile_beside_build", lambda: order.append("beside"))
    monkeypatch.setattr(warming, "_build_module", lambda command: order.append("build"))
    monkeypatch.setattr(aot, "unavailable", lambda: None)
    monkeypatch.setattr(kernels, "cached", lambda: True)
    warming.start_warming("serve")
    assert order == ["beside", "build"]
    order.clear()
    monkeypatch.setattr(warming, "announce_compiling", lambda command: False)
    warming.start_warming("serve")  # nothing to build: nothing beside it
    assert order == []


def test_a_stopped_warm_up_loads_no_kernel_beyond_the_monte_carlo_s(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import threading

    from kinematics import analysis, kernels

    calls: list[str] = []
    monkeypatch.setattr(analysis, "analyze", lambda *a, **k: calls.append("analyze"))
    monkeypatch.setattr(kernels, "build_ahead_of_time", lambda: calls.append("build"))
    stop = threading.Event()
    stop.set()
    kernels.warm(stop)
    assert calls == ["build"]  # then stopped, before the first analysis of the warm-up
