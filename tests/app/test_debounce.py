"""The figure debounce: one redraw, after the requests rest, never in the middle of a burst."""

from __future__ import annotations

import threading
import time

from app.dashboard.debounce import Debounce


def test_a_burst_gives_one_redraw_after_its_last_request() -> None:
    delay, margin = 0.15, 0.03
    drawn: list[float] = []
    debounce = Debounce(lambda: drawn.append(time.monotonic()), delay_s=delay)
    held: list[float] = []
    for _ in range(10):  # a drag: a request every 50 ms, closer than the delay
        held.append(time.monotonic())
        debounce.hold()
        time.sleep(0.05)
    assert debounce.wait_idle(5.0)
    # A loaded machine may stall this thread longer than the delay between two requests:
    # such a rest ends its burst, and its timer may then redraw (or, stalled as well, find
    # itself held again). Without stalls: exactly one redraw, at the end.
    rests = sum(b - a > delay - margin for a, b in zip(held, held[1:], strict=False))
    assert 1 <= len(drawn) <= 1 + rests, (held, drawn)
    assert max(drawn) - held[-1] >= delay  # the last request's redraw, after the delay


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
