"""At most one redraw per interval, always ending on the newest state (leading and trailing).

The PDF and budget figures are what a browser pays most for in a redraw (plotly lays out
four panels, their ticks and labels: 40-250 ms each in a browser without a GPU). While
a slider is dragged, results arrive faster than that; the numbers and the scene follow
every result, the figures at most once per ``FIGURE_INTERVAL_S``: drawn at once when
the last figures are older than that, otherwise once, ``interval`` after the last, for
the newest result then shown.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

FIGURE_INTERVAL_S = 0.5
"""Shortest time between two figure redraws, s."""


class Throttle:
    """Leading-and-trailing throttle of a redraw.

    Args:
        draw_pending: Redraws with the newest state; run on a timer thread when a
            redraw was held back (``due`` returned False).
        interval_s: Shortest time between two redraws.
        clock: Monotonic seconds (a test's clock).
    """

    def __init__(
        self,
        draw_pending: Callable[[], None],
        interval_s: float = FIGURE_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._draw_pending = draw_pending
        self.interval_s = interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self._last = -float("inf")
        self._timer: threading.Timer | None = None
        self._idle = threading.Event()
        self._idle.set()
        self._closed = False

    def due(self) -> bool:
        """Return whether to redraw now; if not, make sure a trailing redraw is on its way.

        A True answer counts as a redraw at this moment.
        """
        with self._lock:
            if self._closed:
                return False
            now = self._clock()
            wait = self._last + self.interval_s - now
            if wait <= 0.0 and self._timer is None:
                self._last = now
                return True
            if self._timer is None:
                self._idle.clear()
                self._timer = threading.Timer(max(wait, 0.0), self._fire)
                self._timer.daemon = True
                self._timer.start()
            return False

    def _fire(self) -> None:
        with self._lock:
            self._timer = None
            if self._closed:
                self._idle.set()
                return
            self._last = self._clock()
        try:
            self._draw_pending()
        finally:
            with self._lock:
                if self._timer is None:
                    self._idle.set()

    def wait_idle(self, timeout: float) -> bool:
        """Block until no redraw is held back; False on timeout."""
        return self._idle.wait(timeout)

    def close(self) -> None:
        """Cancel a held-back redraw; later ``due`` calls answer False."""
        with self._lock:
            self._closed = True
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            self._idle.set()
