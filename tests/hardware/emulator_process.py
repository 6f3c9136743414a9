"""Test helpers: run the UR emulator in its own process and wait for conditions.

ur_rtde's constructors hold the GIL while connecting, so the UR emulator cannot be a thread
of the test process. Each test uses its own 127.0.0.x address because ur_rtde's ports are
fixed; an address whose ports are still taken (a leftover from a crashed run) is skipped.
"""

from __future__ import annotations

import itertools
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from hardware.live import LiveBackend

REPO = Path(__file__).resolve().parents[2]
READY = "Ctrl-C stops"


def _host_numbers() -> Iterator[int]:
    """Host numbers for this process's UR tests, none shared with another xdist worker.

    Worker w of W takes every W-th number from an offset of the run's pid (the controller's
    for a worker), which keeps two concurrent runs apart; before, each worker counted up
    from its own pid's offset and ran into the next worker's numbers after a few tests.
    """
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    index = int(worker[2:]) if worker and worker[2:].isdigit() else 0
    count = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    run = os.getppid() if worker else os.getpid()
    return (20 + run % 50 * 4 + index + count * k for k in itertools.count())


# Host numbers handed out to UR tests (127.0.0.2 to 127.0.0.251).
_HOSTS = _host_numbers()

# The controller silence (LabConfig.ur_stale_after_s) for tests that run a whole workflow
# on the emulator and are not about loss: a real controller streams without a gap, but the
# emulator is a Python process on two cores the suite keeps 90 % busy. Measured in full
# runs (2026-12-21): its stream thread waited 0.1-0.2 s on the run queue, or for its GIL,
# mostly in its first half second, and one CI run lost the arm after 0.3 s of silence
# under the default 0.25 s. Loss detection itself is tested at the default (test_ur).
EMULATOR_STALE_AFTER_S = 2.0


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Poll ``condition`` until true; return the seconds it took, fail after the timeout."""
    start = time.monotonic()
    while not condition():
        if time.monotonic() - start > timeout_s:
            pytest.fail(f"{what} not within {timeout_s} s")
        time.sleep(0.005)
    return time.monotonic() - start


class UrEmulatorProcess:
    """``python -m hardware.emulators.ur`` on one loopback address, its output collected."""

    def __init__(self, host: str, extra_args: Sequence[str] = ()) -> None:
        self.host = host
        self.extra_args = list(extra_args)
        self._lines: list[str] = []
        self._lock = threading.Lock()
        self.proc: subprocess.Popen[str] | None = None

    def start(self, timeout_s: float = 15.0) -> UrEmulatorProcess:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hardware.emulators.ur", "--host", self.host, *self.extra_args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=REPO,
            env=env,
        )
        threading.Thread(target=self._collect, args=(self.proc,), daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while not any(READY in line for line in self.lines()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(
                    f"UR emulator on {self.host} did not start:\n" + "\n".join(self.lines())
                )
            time.sleep(0.01)
        return self

    def _collect(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            with self._lock:
                self._lines.append(line.rstrip("\n"))

    def lines(self) -> list[str]:
        with self._lock:
            return list(self._lines)

    def events(self, prefix: str) -> list[str]:
        """Return output lines whose event starts with ``prefix`` (e.g. ``"rtde: movej"``)."""
        tag = "ur-emulator: "
        return [
            line[len(tag) :]
            for line in self.lines()
            if line.startswith(tag) and line[len(tag) :].startswith(prefix)
        ]

    def kill(self) -> None:
        """Kill the process at once (the controller vanishes, as on a cable pull)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5.0)


def start_ur_emulator(extra_args: Sequence[str] = ()) -> UrEmulatorProcess:
    """Start a UR emulator on the next free 127.0.0.x address."""
    last_error: RuntimeError | None = None
    for _ in range(5):
        host = f"127.0.0.{next(_HOSTS) % 250 + 2}"
        try:
            return UrEmulatorProcess(host, extra_args).start()
        except RuntimeError as exc:  # address still in use: try the next one
            last_error = exc
    raise RuntimeError(f"no free loopback address for the UR emulator: {last_error}")


def stages_homed(backend: LiveBackend) -> bool:
    """Whether ``backend``'s stages report every axis homed and none moving."""
    reading = None if backend.stages is None else backend.stages.reading()
    return reading is not None and all(reading.homed) and not any(reading.busy)


@contextmanager
def emulated_lab() -> Iterator[LiveBackend]:
    """A motion-enabled live backend on both emulators, ready for a whole workflow.

    The UR emulator in its own process and a Zaber chain emulator (50 mm/s), both on
    loopback; yielded once both devices are connected, ur_rtde's script runs and the
    stages are homed; closed, and the emulators stopped, on exit. The controller may be
    silent for ``EMULATOR_STALE_AFTER_S``.
    """
    from hardware.config import LabConfig, ZaberSpec
    from hardware.emulators.zaber import ZaberChainEmulator
    from hardware.live import LiveBackend

    ur = start_ur_emulator()
    stages = ZaberChainEmulator("127.0.0.1", 0, speed_m_s=0.05).start()
    try:
        config = LabConfig(
            ur_host=ur.host,
            zaber=ZaberSpec("tcp", "127.0.0.1", stages.port),
            joint_speed_rad_s=1.0,
            joint_acceleration_rad_s2=8.0,
            ur_stale_after_s=EMULATOR_STALE_AFTER_S,
        )
        with LiveBackend(config, allow_motion=True) as backend:
            # Upper bounds only (each returns once it holds): a loaded run of the whole suite
            # has taken seconds to connect and to home.
            wait_for(lambda: backend.state().healthy, 30.0, "both devices connected")
            wait_for(
                lambda: backend.arm is not None and backend.arm.motion_ready(), 30.0, "UR script"
            )
            backend.home_stages()
            wait_for(lambda: stages_homed(backend), 30.0, "homing")
            yield backend
    finally:
        stages.close()
        ur.kill()


def unused_ur_host() -> str:
    """Return a loopback address on which nothing listens on the RTDE port now.

    Checked, since another run on the machine may serve an emulator there.
    """
    for _ in range(250):
        host = f"127.0.0.{next(_HOSTS) % 250 + 2}"
        try:
            with socket.create_connection((host, 30004), timeout=1.0):
                continue  # taken
        except ConnectionRefusedError:
            return host
    raise RuntimeError("no loopback address without a UR emulator on it")
