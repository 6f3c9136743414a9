"""Record the joint encoders at standstill: what ``augur encoders record`` and the dashboard's
Next steps panel both run."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from app.formats.tracker import Recording
from hardware.base import Backend, BackendError

# A backend that delivers no new joint reading for this long has stopped streaming (RTDE
# keeps returning the last values after a connection loss; see hardware notes).
STALE_AFTER_S = 1.0
# Polling at 0.5 ms catches every reading of a 500 Hz e-Series stream.
POLL_S = 0.0005
# A live backend may still be connecting when the recording is asked for.
FIRST_READING_TIMEOUT_S = 5.0
MAX_SECONDS = 3600.0

ProgressCallback = Callable[[float, float, int], None]
"""Called as ``progress(elapsed_s, total_s, readings)`` while recording."""


def _wait_for_first_reading(backend: Backend, timeout_s: float) -> None:
    """Block until the backend has a joint reading; BackendError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while backend.state().joints_time_s is None:
        if time.monotonic() > deadline:
            raise BackendError(
                f"{backend.name}: no joint reading within {timeout_s:g} s; is the arm connected?"
            )
        time.sleep(0.01)


class _Collector:
    """Keeps each new joint reading of a backend; raises when they stop coming."""

    def __init__(self, backend: Backend, stale_after_s: float) -> None:
        self.backend = backend
        self.stale_after_s = stale_after_s
        self.times: list[float] = []
        self.readings: list[np.ndarray] = []
        self.last_time: float | None = None
        self.last_new = time.monotonic()

    def poll(self, now: float) -> None:
        """Take the backend's reading if it is new (``now`` from ``time.monotonic``)."""
        state = self.backend.state()
        name, count = self.backend.name, len(self.times)
        if state.joints_rad is None or state.joints_time_s is None:
            if now - self.last_new > self.stale_after_s:
                raise BackendError(f"{name}: lost the joint readings after {count} readings")
        elif self.last_time is None or state.joints_time_s > self.last_time:
            self.last_time = state.joints_time_s
            self.last_new = now
            self.times.append(state.joints_time_s)
            self.readings.append(np.array(state.joints_rad, dtype=np.float64))
        elif now - self.last_new > self.stale_after_s:
            raise BackendError(
                f"{name}: no new joint reading for {now - self.last_new:.1f} s "
                f"after {count} readings; is the arm still connected?"
            )


def record_joints(
    backend: Backend,
    seconds: float,
    *,
    progress: ProgressCallback | None = None,
    stop: threading.Event | None = None,
    stale_after_s: float = STALE_AFTER_S,
    first_reading_timeout_s: float = FIRST_READING_TIMEOUT_S,
) -> Recording:
    """Return every new joint reading the backend delivers during ``seconds`` s.

    The clock starts at the backend's first joint reading, so a live arm still
    connecting does not eat into the recording.

    Args:
        backend: Any backend; only ``state()`` is used (nothing moves).
        seconds: Recording time (s), in (0, 3600].
        progress: Called about five times a second with (elapsed s, total s, readings).
        stop: Set it to end the recording early (the readings so far are returned).
        stale_after_s: Give up when no new reading arrives for this long (s).
        first_reading_timeout_s: Give up when the arm gives no reading at all this long.

    Returns:
        ``t_s`` from the first reading (s) and ``q_rad`` (N, 6).

    Raises:
        ValueError: ``seconds`` out of range.
        BackendError: The arm is not connected, stops streaming, or gave fewer than 3
            readings.
    """
    if not (math.isfinite(seconds) and 0.0 < seconds <= MAX_SECONDS):
        raise ValueError(f"--seconds must be in (0, {MAX_SECONDS:g}] s, got {seconds}")
    _wait_for_first_reading(backend, first_reading_timeout_s)
    collector = _Collector(backend, stale_after_s)
    start = time.monotonic()
    next_report = start
    while True:
        now = time.monotonic()
        if now - start >= seconds or (stop is not None and stop.is_set()):
            break
        collector.poll(now)
        if progress is not None and now >= next_report:
            progress(now - start, seconds, len(collector.times))
            next_report = now + 0.2
        time.sleep(POLL_S)
    times, readings = collector.times, collector.readings
    if progress is not None:
        progress(min(time.monotonic() - start, seconds), seconds, len(times))
    if len(times) < 3:
        raise BackendError(f"{backend.name}: only {len(times)} joint readings in {seconds} s")
    t = np.array(times)
    return Recording(t_s=t - t[0], q_rad=np.array(readings))
