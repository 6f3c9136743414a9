"""Faults put into the simulated backend, for the tests of what shows them."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from hardware.sim import SimulatedBackend


def stop_with_a_fault(sim: SimulatedBackend, monkeypatch: pytest.MonkeyPatch) -> None:
    """End ``sim``'s thread as its own fault would (the division by zero it once had).

    Its step raises; a move makes the thread tick (at rest it sleeps); returns once the
    thread has ended. The thread's traceback, expected here, is not printed.
    """

    def fault(dt: float) -> None:
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(sim, "_step", fault)
    monkeypatch.setattr(threading, "excepthook", lambda args: None)
    joints, stage = sim.true_pose()
    sim.move_to(joints + 0.1, np.asarray(stage))
    sim._thread.join(timeout=10.0)
    assert not sim._thread.is_alive()
