"""viser's property type hints evaluated once per class, not once per handle.

viser 1.1 gives every GUI control and scene node handle the type hints of its props
class (``_prop_hints`` in ``viser._assignable_props_api``), through ``typing.get_type_hints``
called anew for each handle: each call evaluates every annotation of the class again. A
dashboard makes about 220 handles and each browser's own controls and display about 80
more, so these evaluations were 6 % of the CPU of the dashboard tests here (a tenth of a
second of each dashboard, and of each browser's welcome). viser keeps a per-class cache
of the same function for its own use (``viser._gui_api.get_type_hints_cached``);
``evaluate_once`` makes the handles use it. The hints are the same dictionaries, read
only (``tests/app/test_prop_hints.py`` compares them). Where viser is laid out otherwise
(another version), its own function is left in place.
"""

from __future__ import annotations

import importlib
import typing


def evaluate_once() -> bool:
    """Make viser's handles take their props' type hints from its per-class cache.

    Returns:
        Whether they now do.
    """
    try:
        api = importlib.import_module("viser._assignable_props_api")
        gui = importlib.import_module("viser._gui_api")
    except ImportError:
        return False
    cached = getattr(gui, "get_type_hints_cached", None)
    current = getattr(api, "get_type_hints", None)
    if cached is None or current not in (typing.get_type_hints, cached):
        return False
    api.get_type_hints = cached  # type: ignore[attr-defined]
    return True
