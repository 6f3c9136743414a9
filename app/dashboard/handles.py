"""Setting a GUI handle's value with its type checked: the one place that needs an ignore."""

from __future__ import annotations

from typing import TypeVar

import viser

T = TypeVar("T")


def set_value(handle: viser.GuiInputHandle[T], value: T) -> None:
    """Set ``handle``'s value (runs its update callbacks, syncs every browser).

    viser defines the ``value`` setter apart from its getter, so type checkers see the
    property as read-only; this is the one place that says otherwise.
    """
    handle.value = value  # type: ignore[misc]
