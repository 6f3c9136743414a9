"""The figure debounce: one redraw, after the requests rest, never in the middle of a burst."""

from __future__ import annotations

import threading
import time

from app.dashboard.debounce import Debounce


def test_a_burst_gives_one_redraw_after_its_last_request() -> None:
    drawn: list[float] = []
    debounce = Debounce(lambda: drawn.append(time.monotonic()), delay_s=0.15)
    last = 0.0
    for _ in range(10):  # a drag: a request every 50 ms, closer than the delay
        debounce.hold()
        last = time.monotonic()
        time.sleep(0.05)
        assert drawn == []  # nothing while the burst goes on
    assert debounce.wait_idle(5.0)
    assert len(drawn) == 1
    assert drawn[0] - last >= 0.15 - 0.01


def test_each_rested_request_gets_its_own_redraw() -> None:
    drawn: list[int] = []
    debounce = Debounce(lambda: drawn.append(1), delay_s=0.05)
    for _ in range(3):
        debounce.hold()
        assert debounce.wait_idle(5.0)
    assert drawn == [1, 1, 1]


def test_close_cancels_a_held_back_redraw() -> None:
    drawn = threading.Event()
    debounce = Debounce(drawn.set, delay_s=0.1)
    debounce.hold()
    debounce.close()
    assert debounce.wait_idle(1.0)
    assert not drawn.wait(0.3)
    debounce.hold()  # after close: nothing
    assert not drawn.wait(0.3)
