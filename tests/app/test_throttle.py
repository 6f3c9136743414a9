"""The figure throttle: at once when idle, then at most once per interval, ending on the newest."""

from __future__ import annotations

import threading
import time

from app.dashboard.throttle import Throttle


def test_the_first_redraw_is_at_once_and_a_burst_gives_one_trailing_redraw() -> None:
    drawn = []
    throttle = Throttle(lambda: drawn.append(time.monotonic()), interval_s=0.2)
    start = time.monotonic()
    assert throttle.due()  # nothing drawn yet: now
    for _ in range(20):  # a drag: every result inside the interval is held back
        assert not throttle.due()
    assert throttle.wait_idle(5.0)
    assert len(drawn) == 1  # one trailing redraw for the twenty
    assert drawn[0] - start >= 0.2 - 0.01
    throttle.close()


def test_after_a_quiet_interval_the_next_redraw_is_at_once_again() -> None:
    now = [0.0]
    drawn: list[float] = []
    throttle = Throttle(lambda: drawn.append(now[0]), interval_s=0.5, clock=lambda: now[0])
    assert throttle.due()
    now[0] = 0.6
    assert throttle.due()
    now[0] = 0.7
    assert not throttle.due()  # held back; the timer fires 0.4 s later (real time)
    assert throttle.wait_idle(5.0)
    assert drawn == [0.7]
    throttle.close()


def test_close_cancels_a_held_back_redraw() -> None:
    drawn = threading.Event()
    throttle = Throttle(drawn.set, interval_s=0.2)
    assert throttle.due()
    assert not throttle.due()
    throttle.close()
    assert throttle.wait_idle(1.0)
    assert not drawn.wait(0.4)
    assert not throttle.due()
