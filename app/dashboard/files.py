"""Files the dashboard writes: only inside the reports folder, under names the server makes.

A browser chooses at most a file-name stem (sanitised: letters, digits, ``-``, ``_``,
``.``; no path); the server adds a UTC time stamp and never overwrites. What was written
goes back to the browser that asked as a download; the screen shows file names, never
server paths. Report bundles share one ``plotly.min.js`` at the top of the reports folder
(4.8 MB once instead of per bundle), and their number and concurrency are limited.
"""

from __future__ import annotations

import datetime as dt
import io
import re
import threading
import time
import zipfile
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import viser

from app.formats.report import shared_plotly_js

STEM_MAX_CHARS = 48
BUNDLES_PER_MINUTE = 6
"""Report bundles accepted per minute, from all browsers together."""
CONCURRENT_RENDERS = 1
"""Report bundles rendered at once (each holds figures and a rendered image in memory)."""

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")
T = TypeVar("T")


def safe_stem(text: object, default: str) -> str:
    """Return a file-name stem made from what a browser typed: no folders, no tricks.

    Only the last path component counts, a known suffix (``.csv``) is dropped, anything
    but letters, digits, ``-``, ``_`` and ``.`` becomes ``-``, leading dots go (no hidden
    files, no ``..``), and the result is at most ``STEM_MAX_CHARS`` long; an empty result
    gives ``default``.
    """
    name = str(text).replace("\\", "/").rsplit("/", 1)[-1]
    name = re.sub(r"\.(csv|json|txt|zip)$", "", name, flags=re.IGNORECASE)
    name = _UNSAFE.sub("-", name).lstrip(".-")[:STEM_MAX_CHARS].rstrip(".-")
    return name or default


class ReportsFolder:
    """The one folder the dashboard writes into.

    Args:
        root: The reports folder (created when first written).
    """

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._lock = threading.Lock()
        self._reserved: set[Path] = set()  # handed out, maybe not written yet

    def new_path(self, stem: object, suffix: str, default: str = "augur") -> Path:
        """Return a path nobody has or was given: ``root/<stem>-<UTC stamp>[-n]<suffix>``.

        Two saves in the same second (from two browsers, or two clicks) get two names,
        even before either file is written.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        base = f"{safe_stem(stem, default)}-{stamp}"
        with self._lock:
            self._reserved = {p for p in self._reserved if not p.exists()}
            for n in range(1, 1000):
                path = self.root / (base + ("" if n == 1 else f"-{n}") + suffix)
                if not path.exists() and path not in self._reserved:
                    self._reserved.add(path)
                    return path
        raise RuntimeError(f"no free file name for {base}{suffix} in {self.root}")

    def shared_plotly_js(self) -> Path:
        """Write ``plotly.min.js`` into the reports folder once; return its path."""
        with self._lock:
            return shared_plotly_js(self.root)


def bundle_zip(folder: Path, plotly_js: Path | None) -> bytes:
    """Return a zip of a bundle folder (and the shared plotly.js beside it, as on disk)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(folder.iterdir()):
            if path.is_file():
                archive.write(path, f"{folder.name}/{path.name}")
        if plotly_js is not None and plotly_js.is_file():
            archive.write(plotly_js, plotly_js.name)
    return buffer.getvalue()


def send_download(client: viser.ClientHandle | None, name: str, content: bytes) -> None:
    """Offer ``content`` to ``client``'s browser as a download called ``name``."""
    if client is not None:
        client.send_file_download(name, content)


class ReportLimits:
    """At most ``per_minute`` bundles a minute and ``concurrent`` at once, with a message.

    Args:
        per_minute: Bundles accepted in any 60 s window.
        concurrent: Bundles being made at once; a click beyond is refused, not queued.
        clock: ``time.monotonic`` (tests may pass another).
    """

    def __init__(
        self,
        per_minute: int = BUNDLES_PER_MINUTE,
        concurrent: int = CONCURRENT_RENDERS,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.per_minute = per_minute
        self._concurrent = concurrent
        self._slots = threading.BoundedSemaphore(concurrent)
        self._recent: deque[float] = deque()
        self._lock = threading.Lock()
        self._clock = clock

    def refusal(self) -> str | None:
        """Take a slot and return None, or return why a new bundle is refused now."""
        with self._lock:
            now = self._clock()
            while self._recent and now - self._recent[0] >= 60.0:
                self._recent.popleft()
            if len(self._recent) >= self.per_minute:
                wait = 60.0 - (now - self._recent[0])
                return (
                    f"at most {self.per_minute} report bundles a minute; try again in {wait:.0f} s"
                )
            if not self._slots.acquire(blocking=False):
                return "a report bundle is being saved; try again when it is done"
            self._recent.append(now)
        return None

    def release(self) -> None:
        self._slots.release()

    def wait_done(self, timeout_s: float) -> bool:
        """Block until no bundle is being made; False if one still is after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        taken = 0
        try:
            while taken < self._concurrent:
                if not self._slots.acquire(timeout=max(deadline - time.monotonic(), 0.0)):
                    return False
                taken += 1
            return True
        finally:
            for _ in range(taken):
                self._slots.release()

    def run(
        self, client: viser.ClientHandle | None, make: Callable[[viser.ClientHandle | None], T]
    ) -> T | None:
        """Run ``make(client)`` if the limits allow, else tell ``client`` why not."""
        refusal = self.refusal()
        if refusal is not None:
            if client is not None:
                client.add_notification(
                    "Report not saved", refusal, color="yellow", auto_close_seconds=8.0
                )
            return None
        try:
            return make(client)
        finally:
            self.release()
