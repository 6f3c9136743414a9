"""STOP's own path: a press is taken on viser's event loop and run on threads of its own.

viser runs a plain ``def`` click callback on one thread pool shared by every control; a
browser that clicks "Save report bundle" many times (each waits for a render) can hold
all of it, and a STOP queued behind would reach the devices only when the pool frees up.
A stop button bound with :func:`on_stop` gets an ``async`` callback instead, which viser
awaits on its event loop as soon as the message arrives; it only hands the stop to a
small executor used for nothing else, so it starts at once whatever else runs.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import viser

_LOG = logging.getLogger(__name__)

# Two workers: a stop that waits on an unreachable device (its timeout is about a second)
# does not hold up the next press.
_STOP_EXECUTOR = ThreadPoolExecutor(max_workers=2, thread_name_prefix="augur-stop")


def run_stop(action: Callable[[], None]) -> Future[None]:
    """Run ``action`` on the stop executor now; an exception is logged, never lost."""
    future = _STOP_EXECUTOR.submit(action)
    future.add_done_callback(_log_failure)
    return future


def on_stop(button: viser.GuiButtonHandle, action: Callable[[], None]) -> None:
    """Make ``button`` run ``action`` on the stop path (never behind other callbacks)."""

    async def pressed(_event: viser.GuiEvent) -> None:
        run_stop(action)

    button.on_click(pressed)


def _log_failure(future: Future[None]) -> None:
    exc = future.exception()
    if exc is not None:
        _LOG.error("stop failed: %s", exc, exc_info=exc)
