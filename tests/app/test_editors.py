"""Who changed the shared inputs last, and a browser told when its edit was overwritten
(issue 11, item 8)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from app.dashboard.editors import CONFLICT_WINDOW_S, SharedEdits


@dataclass
class FakeClient:
    notifications: list[tuple[str, str]] = field(default_factory=list)

    def add_notification(self, title: str, body: str, **_: Any) -> None:
        self.notifications.append((title, body))


@dataclass
class Note:
    content: str = ""


@dataclass
class Event:
    client_id: int | None


def test_last_editor_is_shown_and_an_overwritten_browser_is_told() -> None:
    now = [1000.0]
    clients = {1: FakeClient(), 2: FakeClient()}
    note = Note()
    edits = SharedEdits(note, lambda: clients, clock=lambda: now[0])  # type: ignore[arg-type]
    edits.record(Event(1), "q2 (°)")  # type: ignore[arg-type]
    assert (
        "last changed by browser #1 (q2 (°))" in note.content and "all 2 browsers" in note.content
    )
    now[0] += 3.0
    edits.record(Event(2), "sx (mm)")  # type: ignore[arg-type]
    assert "browser #2 (sx (mm))" in note.content
    ((title, body),) = clients[1].notifications
    assert "Browser #2 changed sx (mm) 3 s after your change to q2 (°)" in body
    assert clients[2].notifications == []
    # Far apart in time, or the same browser again, or a preset from Python: no conflict.
    now[0] += CONFLICT_WINDOW_S + 1
    edits.record(Event(1), "q1 (°)")  # type: ignore[arg-type]
    edits.record(Event(1), "q3 (°)")  # type: ignore[arg-type]
    edits.record(Event(None), "q3 (°)")  # type: ignore[arg-type]
    assert len(clients[1].notifications) == 1 and clients[2].notifications == []
    assert "browser #1 (q3 (°))" in note.content


def test_the_dashboard_records_browser_edits(dashboard) -> None:  # type: ignore[no-untyped-def]
    from app.dashboard.app import Dashboard

    assert isinstance(dashboard, Dashboard)
    handle = dashboard.controls.joints[1]
    dashboard.edits.record(Event(7), str(handle.label))  # type: ignore[arg-type]
    assert "browser #7 (q2 (°))" in dashboard.edits.note.content
