"""viser's handles take their props' type hints from one evaluation per class."""

from __future__ import annotations

import typing

import viser

from app.dashboard import prop_hints
from tests.app.conftest import simulated_dashboard


def test_every_handle_of_a_dashboard_has_the_hints_of_its_props_class(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from viser import _assignable_props_api

    assert prop_hints.evaluate_once()
    assert prop_hints.evaluate_once()  # again: still the cache, not refused
    assert _assignable_props_api.get_type_hints is viser._gui_api.get_type_hints_cached  # type: ignore[attr-defined]
    # A server made after it (one made before keeps the hints its handles evaluated).
    with simulated_dashboard(tmp_path, seed=3) as dashboard:
        _check(dashboard.server)


def _check(server: viser.ViserServer) -> None:
    handles = [*server.scene._handle_from_node_name.values()]
    handles += [*server.gui._gui_input_handle_from_uuid.values()]  # type: ignore[attr-defined]
    by_class: dict[type, dict[str, object]] = {}
    for handle in handles:
        props = type(handle._impl.props)  # type: ignore[attr-defined]
        hints = handle._prop_hints  # type: ignore[attr-defined]
        # What viser evaluated for each handle before: the class's hints, evaluated now.
        assert hints == typing.get_type_hints(props), props
        # Evaluated once: every handle of a class has the very same dictionary.
        assert by_class.setdefault(props, hints) is hints, props
    assert len(handles) > 100 and len(by_class) > 10
