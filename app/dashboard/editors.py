"""Who changed the shared inputs last: the analysis is one state for every browser.

Every browser sees and edits the same pose, sigmas and method (it is one machine). So that
two people never overwrite each other silently, each browser is named by its number, the
panel says which browser changed which input last and when, and a browser whose edit was
overwritten by another browser within ``CONFLICT_WINDOW_S`` is told so.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import viser

CONFLICT_WINDOW_S = 10.0
"""Edits from two browsers this close together are reported as a conflict."""


@dataclass(frozen=True)
class Edit:
    """One change of a shared input from a browser."""

    client_id: int
    label: str
    at: float  # time.time()


class SharedEdits:
    """The record of the last edit, shown in ``note`` (a markdown handle).

    Args:
        note: Markdown handle that shows the last edit.
        clients: Returns the connected browsers by id (``server.get_clients``).
        clock: The time source, for tests.
    """

    def __init__(
        self,
        note: viser.GuiMarkdownHandle,
        clients: Callable[[], dict[int, viser.ClientHandle]],
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.note = note
        self._clients = clients
        self._clock = clock
        self._lock = threading.Lock()
        self.last: Edit | None = None

    def record(self, event: viser.GuiEvent, label: str) -> None:  # type: ignore[type-arg]
        """Note that browser ``event.client_id`` changed input ``label`` (Python edits skip)."""
        if event.client_id is None:
            return  # a preset, a reset or the live machine: not a browser's edit
        edit = Edit(event.client_id, label, self._clock())
        with self._lock:
            previous, self.last = self.last, edit
        count = len(self._clients())
        stamp = time.strftime("%H:%M:%S", time.gmtime(edit.at))
        self.note.content = (
            f"*Shared inputs (all {count} browser{'s' if count != 1 else ''} see them): last "
            f"changed by browser #{edit.client_id} ({label}) at {stamp} UTC.*"
        )
        if (
            previous is not None
            and previous.client_id != edit.client_id
            and edit.at - previous.at < CONFLICT_WINDOW_S
        ):
            self._tell_overwritten(previous, edit)

    def _tell_overwritten(self, previous: Edit, edit: Edit) -> None:
        client = self._clients().get(previous.client_id)
        if client is None:
            return
        client.add_notification(
            "Another browser changed the inputs",
            f"Browser #{edit.client_id} changed {edit.label} "
            f"{edit.at - previous.at:.0f} s after your change to {previous.label}; "
            "the results are for the inputs as they are now.",
            auto_close_seconds=12.0,
            color="yellow",
        )
