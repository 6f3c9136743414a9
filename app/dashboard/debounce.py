"""A redraw held back until its inputs rest: once, ``delay`` after the last request.

The PDF and budget figures are what a browser pays most for in a redraw (plotly lays out
four panels, their ticks and labels: 40-250 ms of the page's main thread each in a
browser without a GPU). The numbers and the scene follow every result; the figures are
drawn once the results rest, for the newest one: once after a typed value, once when a
dragged slider rests, and never in the middle of a drag.

How long "rest" is follows the results' own pace. Alone, a result is drawn
``FIGURE_DELAY_S`` later. In a stream (results less than ``STREAM_GAP_S`` apart), the
wait is twice the last gap, up to ``MAX_DELAY_S``: a slider dragged in a page that
software WebGL slows to a move every 0.5-0.9 s (headless Chromium here) had its
figures redrawn after every move, which blocked the page for 150-300 ms more each time
and slowed the next move further.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

FIGURE_DELAY_S = 0.3
"""Time without a new result before the figures of a lone result are drawn, s."""
STREAM_GAP_S = 1.5
"""Results closer than this (s) are one stream: a drag, a key held on a slider."""
MAX_DELAY_S = 1.5
"""The longest wait in a stream, s."""


def hold_delay(
    gap_s: float | None, delay_s: float = FIGURE_DELAY_S, stream_gap_s: float = STREAM_GAP_S
) -> float:
    """Return the wait (s) after a result that came ``gap_s`` after the one before.

    Args:
        gap_s: Seconds since the previous result; None for the first.
        delay_s: The wait after a lone result.
        stream_gap_s: Results at most this far apart are a stream; 0: none is.
    """
    if gap_s is None or gap_s > stream_gap_s or stream_gap_s <= 0.0:
        return delay_s
    return min(max(2.0 * gap_s, delay_s), max(MAX_DELAY_S, delay_s))


class Debounce:
    """Run ``draw`` once, after the last ``hold``, when the holds rest (``hold_delay``).

    Args:
        draw: Redraws with the newest state; runs on a timer thread.
        delay_s: Quiet time before it runs, after a lone hold.
        clock: Seconds, for the gaps between holds (``time.monotonic``).
        stream_gap_s: Holds at most this far apart (s) are a stream (``hold_delay``);
            0 takes every hold alone.
    """

    def __init__(
        self,
        draw: Callable[[], None],
        delay_s: float = FIGURE_DELAY_S,
        clock: Callable[[], float] = time.monotonic,
        stream_gap_s: float = STREAM_GAP_S,
    ) -> None:
        self._draw = draw
        self.delay_s = delay_s
        self.stream_gap_s = stream_gap_s
        self._clock = clock
        self._last_hold: float | None = None
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._idle = threading.Event()
        self._idle.set()
        self._closed = False

    def hold(self) -> None:
        """(Re)start the wait: ``draw`` runs ``hold_delay`` from now unless held again."""
        with self._lock:
            if self._closed:
                return
            now = self._clock()
            gap = None if self._last_hold is None else now - self._last_hold
            self._last_hold = now
            if self._timer is not None:
                self._timer.cancel()
            self._idle.clear()
            self._timer = threading.Timer(
                hold_delay(gap, self.delay_s, self.stream_gap_s), self._fire
            )
            self._timer.daemon = True
            self._timer.start()

    def _fire(self) -> None:
        with self._lock:
            if self._closed or self._timer is not threading.current_thread():
                return  # closed, or held again since this timer started
            self._timer = None
        try:
            self._draw()
        finally:
            with self._lock:
                if self._timer is None:
                    self._idle.set()

    def wait_idle(self, timeout: float) -> bool:
        """Block until no redraw is held back; False on timeout."""
        return self._idle.wait(timeout)

    def close(self) -> None:
        """Cancel a held-back redraw; later ``hold`` calls do nothing."""
        with self._lock:
            self._closed = True
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            self._idle.set()
