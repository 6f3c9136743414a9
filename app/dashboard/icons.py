"""viser's button icons read from one opened zip file, not from a new opening each.

viser 1.1 keeps its 4 285 Tabler icons in one zip file and opens it again for every icon
it has not served yet (``viser._icons.svg_from_icon``): each opening reads the zip's whole
directory, about 30 ms of CPU, so the dashboard's icons cost 0.2-0.3 s of every start of
``augur serve`` (and of every process that builds a dashboard). ``read_once`` gives
viser's modules a function that opens the file once per process and returns the same
text, icon for icon (``tests/app/test_cmd_serve.py`` compares them). Where viser is laid
out otherwise (another version), its own function is left in place.
"""

from __future__ import annotations

import threading
import zipfile
from functools import cache
from types import ModuleType

# The viser modules that call ``svg_from_icon`` by the name they imported it under.
_CALLERS = ("viser._gui_api", "viser._gui_handles")
_LOCK = threading.Lock()
_opened: list[zipfile.ZipFile] = []


def read_once() -> bool:
    """Make viser read its icons from one opened zip file; return whether it now does."""
    import importlib

    from viser import _icons

    try:
        callers: list[ModuleType] = [importlib.import_module(name) for name in _CALLERS]
    except ImportError:
        return False
    path = getattr(_icons, "ICONS_DIR", None)
    if path is None or not (path / "tabler-icons.zip").is_file():
        return False
    if not all(getattr(module, "svg_from_icon", None) is not None for module in callers):
        return False
    for module in callers:
        module.svg_from_icon = svg_from_icon  # type: ignore[attr-defined]
    return True


@cache
def svg_from_icon(icon_name: str) -> str:
    """Return the SVG text of a Tabler icon, as ``viser._icons.svg_from_icon`` does."""
    from viser import _icons

    with _LOCK:  # one ZipFile is not safe to read from several threads at once
        if not _opened:
            _opened.append(zipfile.ZipFile(_icons.ICONS_DIR / "tabler-icons.zip"))
        with _opened[0].open(f"{icon_name}.svg") as icon_file:
            return icon_file.read().decode("utf-8")
