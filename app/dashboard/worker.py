"""A single worker thread that coalesces requests: the newest request wins.

GUI callbacks in viser run in a thread pool, possibly concurrently, and a Monte Carlo
analysis takes longer than the interval between two slider events. Every callback
therefore only *submits* its request here. One thread takes the newest pending request,
computes it and hands the outcome to ``deliver``; requests that were overtaken while
waiting are dropped without being computed. Versions increase with every submission and
``deliver`` is only called with increasing versions, so a stale result can never be shown
after a newer one.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

RequestT = TypeVar("RequestT")
ResultT = TypeVar("ResultT")

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Outcome(Generic[RequestT, ResultT]):
    """What the worker hands to ``deliver``.

    Attributes:
        version: The submission counter of the request (1 for the first).
        request: The request as submitted.
        result: The computed result, None when ``error`` is set.
        error: The exception ``compute`` raised, None on success.
    """

    version: int
    request: RequestT
    result: ResultT | None
    error: Exception | None


class CoalescingWorker(Generic[RequestT, ResultT]):
    """Run ``compute`` on the newest submitted request in one background thread.

    Args:
        compute: Turns a request into a result; may raise, the exception is delivered.
        deliver: Receives each ``Outcome`` in the worker thread, in increasing version
            order. It must not call ``submit`` synchronously and wait for the result.
        name: Thread name, for debugging.
    """

    def __init__(
        self,
        compute: Callable[[RequestT], ResultT],
        deliver: Callable[[Outcome[RequestT, ResultT]], None],
        name: str = "augur-analysis",
    ) -> None:
        self._compute = compute
        self._deliver = deliver
        self._cond = threading.Condition()
        self._pending: tuple[int, RequestT] | None = None
        self._submitted = 0
        self._finished = 0
        self._busy = False
        self._closing = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, request: RequestT) -> int:
        """Queue ``request``, replacing any request still waiting; return its version."""
        with self._cond:
            if self._closing:
                raise RuntimeError("the analysis worker is closed")
            self._submitted += 1
            self._pending = (self._submitted, request)
            self._cond.notify_all()
            return self._submitted

    @property
    def latest_version(self) -> int:
        """Return the version of the newest submission (0 before the first)."""
        with self._cond:
            return self._submitted

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until every submitted request is computed or dropped; False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._pending is None and not self._busy, timeout=timeout
            )

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread after the request in progress; pending requests are dropped."""
        with self._cond:
            self._closing = True
            self._pending = None
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._closing)
                if self._closing:
                    self._cond.notify_all()
                    return
                assert self._pending is not None
                version, request = self._pending
                self._pending = None
                self._busy = True
            try:
                result: ResultT | None = self._compute(request)
                error: Exception | None = None
            except Exception as exc:  # delivered to the GUI as a message, never swallowed
                result, error = None, exc
            try:
                if version > self._finished:
                    self._finished = version
                    self._deliver(Outcome(version, request, result, error))
            except Exception:
                # A failing display update must not kill the only analysis thread.
                _LOG.exception("showing analysis %d failed", version)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
