"""A redraw held back until its inputs rest: once, ``delay`` after the last request.

The PDF and budget figures are what a browser pays most for in a redraw (plotly lays out
four panels, their ticks and labels: 40-250 ms of the page's main thread each in a
browser without a GPU). The numbers and the scene follow every result; the figures are
drawn ``FIGURE_DELAY_S`` after the last result, for the newest one: once after a typed
value, once when a dragged slider rests, and never in the middle of a drag.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

FIGURE_DELAY_S = 0.3
"""Time without a new result before the figures are drawn, s."""


class Debounce:
    """Run ``draw`` once, ``delay_s`` after the last ``hold``.

    Args:
        draw: Redraws with the newest state; runs on a timer thread.
        delay_s: Quiet time before it runs.
    """

    def __init__(self, draw: Callable[[], None], delay_s: float = FIGURE_DELAY_S) -> None:
        self._draw = draw
        self.delay_s = delay_s
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._idle = threading.Event()
        self._idle.set()
        self._closed = False

    def hold(self) -> None:
        """(Re)start the wait: ``draw`` runs ``delay_s`` from now unless held again."""
        with self._lock:
            if self._closed:
                return
            if self._timer is not None:
                self._timer.cancel()
            self._idle.clear()
            self._timer = threading.Timer(self.delay_s, self._fire)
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
