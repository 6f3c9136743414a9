"""The coalescing worker: newest request wins, stale results are never delivered."""

from __future__ import annotations

import threading

import pytest

from app.dashboard.worker import CoalescingWorker, Outcome


def test_requests_submitted_while_busy_collapse_to_the_newest() -> None:
    release = threading.Event()
    started = threading.Event()
    computed: list[int] = []
    delivered: list[Outcome[int, int]] = []

    def compute(request: int) -> int:
        computed.append(request)
        started.set()
        release.wait(5.0)
        return request * 10

    worker: CoalescingWorker[int, int] = CoalescingWorker(compute, delivered.append)
    try:
        assert worker.submit(1) == 1
        assert started.wait(5.0)
        for request in (2, 3, 4):
            worker.submit(request)
        release.set()
        assert worker.wait_idle(5.0)
    finally:
        worker.close()
    # 2 and 3 were overtaken while 1 was running: never computed, never shown.
    assert computed == [1, 4]
    assert [o.version for o in delivered] == [1, 4]
    assert [o.result for o in delivered] == [10, 40]


def test_errors_are_delivered_and_the_worker_keeps_running() -> None:
    delivered: list[Outcome[int, int]] = []

    def compute(request: int) -> int:
        if request < 0:
            raise ValueError(f"bad request {request}")
        return request

    worker: CoalescingWorker[int, int] = CoalescingWorker(compute, delivered.append)
    try:
        worker.submit(-1)
        assert worker.wait_idle(5.0)
        worker.submit(7)
        assert worker.wait_idle(5.0)
    finally:
        worker.close()
    assert isinstance(delivered[0].error, ValueError) and delivered[0].result is None
    assert delivered[1].result == 7 and delivered[1].error is None


def test_a_failing_display_does_not_kill_the_worker() -> None:
    seen: list[int] = []

    def deliver(outcome: Outcome[int, int]) -> None:
        seen.append(outcome.version)
        if outcome.version == 1:
            raise RuntimeError("display failed")

    worker: CoalescingWorker[int, int] = CoalescingWorker(lambda r: r, deliver)
    try:
        worker.submit(1)
        assert worker.wait_idle(5.0)
        worker.submit(2)
        assert worker.wait_idle(5.0)
    finally:
        worker.close()
    assert seen == [1, 2]


def test_submit_after_close_is_refused() -> None:
    worker: CoalescingWorker[int, int] = CoalescingWorker(lambda r: r, lambda o: None)
    worker.close()
    with pytest.raises(RuntimeError, match="closed"):
        worker.submit(1)
