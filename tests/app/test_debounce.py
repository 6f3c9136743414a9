"""The figure debounce: one redraw, after the requests rest, never in the middle of a burst."""

from __future__ import annotations

import threading
import time

import pytest

from app.dashboard.debounce import (
    FIGURE_DELAY_S,
    MAX_DELAY_S,
    STREAM_GAP_S,
    Debounce,
    hold_delay,
)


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


def test_the_wait_follows_the_pace_of_a_stream_and_stays_short_for_a_lone_result() -> None:
    assert hold_delay(None) == FIGURE_DELAY_S  # the first result
    assert hold_delay(STREAM_GAP_S + 0.01) == FIGURE_DELAY_S  # a typed value, after a rest
    assert hold_delay(0.05) == FIGURE_DELAY_S  # a fast drag: the short wait is enough
    assert hold_delay(0.5) == pytest.approx(1.0)  # a slow page's drag: twice the gap
    assert hold_delay(1.2) == MAX_DELAY_S  # bounded
    assert hold_delay(0.5, delay_s=2.0) == 2.0  # never shorter than the lone wait
    # No streams (a caller that waits for each result before the next): every one alone.
    assert hold_delay(0.5, stream_gap_s=0.0) == FIGURE_DELAY_S
    assert hold_delay(0.5, stream_gap_s=0.4) == FIGURE_DELAY_S


def test_a_slow_stream_is_not_redrawn_between_its_results() -> None:
    """Results 0.6 s apart (a page that software WebGL slows): from the second on, one
    redraw, at the end (the first is a lone result until the second comes).

    The gaps are read off a clock the test sets; the waits are real (1.2 s each here,
    against 0.45 s of real time between the holds: the fixed 0.3 s wait redrew each).
    """
    now = [0.0]
    drawn: list[float] = []
    held: list[float] = []
    debounce = Debounce(lambda: drawn.append(time.monotonic()), clock=lambda: now[0])
    for _ in range(5):
        held.append(time.monotonic())
        debounce.hold()
        time.sleep(0.45)
        now[0] += 0.6
    assert debounce.wait_idle(10.0)
    late = [t for t in drawn if t > held[1]]
    assert len(late) == 1 and late[0] - held[-1] >= 1.2 - 0.05, (held, drawn)
