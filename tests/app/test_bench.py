"""``augur bench --dashboard`` prints its own rows, not the servers' banners between them."""

from __future__ import annotations

import threading
import warnings

import pytest
import viser

from app.dashboard.bench import quiet_viser


def test_viser_s_banner_stop_line_and_left_client_warnings_stay_out_of_the_table(
    capsys: pytest.CaptureFixture[str],
) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    # What viser prints whatever its ``verbose`` says (so the check below can fail).
    assert f"127.0.0.1:{server.get_port()}" in capsys.readouterr().out
    with quiet_viser():
        server.stop()
    assert capsys.readouterr().out == ""

    left = "Queued a GuiUpdateMessage on a closed connection (e.g. via a handle owned by ..."
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with quiet_viser():
            warnings.warn(left, UserWarning, stacklevel=1)
            warnings.warn("another warning", UserWarning, stacklevel=1)
        warnings.warn(left, UserWarning, stacklevel=1)
    # Only viser's note of a client that left is dropped, and only inside.
    assert [str(w.message) for w in caught] == ["another warning", left]


def test_wait_done_returns_once_the_bundles_being_made_are_done() -> None:
    from app.dashboard.files import ReportLimits

    limits = ReportLimits(per_minute=10, concurrent=2)
    assert limits.wait_done(0.0)  # none being made
    started, finish = threading.Event(), threading.Event()

    def make(_client: object) -> str:
        started.set()
        finish.wait(5.0)
        return "bundle"

    worker = threading.Thread(target=limits.run, args=(None, make))
    worker.start()
    started.wait(5.0)
    assert not limits.wait_done(0.05)  # one still being made
    assert limits.refusal() is None  # the slot wait_done took is back: a second one starts
    limits.release()
    threading.Timer(0.1, finish.set).start()
    assert limits.wait_done(5.0)
    worker.join(5.0)
    assert limits.refusal() is None and limits.refusal() is None  # both slots back
