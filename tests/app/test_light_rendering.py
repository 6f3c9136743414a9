"""Each browser's light-rendering box through the message gate, as ``augur serve`` runs it.

The box is a control of one browser's own GUI (``client.gui``): the gate lets that
browser, editor or viewer, set its value (it changes only its own view) and nothing else
on it, and no other browser can reach it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from app.dashboard.access import Access
from app.dashboard.rawclient import RawClient
from tests.app.test_lab_network import Lab
from tests.hardware.emulator_process import wait_for

pytestmark = pytest.mark.emulator


@pytest.fixture
def guarded(tmp_path: Path) -> Iterator[Lab]:
    setup = Lab(tmp_path, allow_motion=False, access=Access(token="full-t0ken", view_token="v1ew"))
    yield setup
    setup.close()


def _box_of(lab: Lab, client: RawClient, known: set[int]):  # type: ignore[no-untyped-def]
    wait_for(lambda: set(lab.dash.light_boxes) - known, 5.0, "the browser's light box")
    (client_id,) = set(lab.dash.light_boxes) - known
    return client_id, lab.dash.light_boxes[client_id]


def test_a_browser_sets_its_own_light_box_and_only_its_value(guarded: Lab) -> None:
    with RawClient(guarded.port, token="v1ew") as viewer:
        _, box = _box_of(guarded, viewer, set())
        viewer.update(box, value=True)
        wait_for(lambda: box.value is True, 5.0, "a viewer's own box ticked")
        viewer.update(box, disabled=True, value=False)  # more than a value: dropped
        viewer.update(box, value="yes")  # not a flag: dropped
        viewer.update(box, value=False)
        wait_for(lambda: box.value is False, 5.0, "the box unticked")
        assert box.disabled is False


def test_no_browser_reaches_another_browser_s_box(guarded: Lab) -> None:
    with RawClient(guarded.port, token="full-t0ken") as first:
        first_id, first_box = _box_of(guarded, first, set())
        with RawClient(guarded.port, token="full-t0ken") as second:
            _, second_box = _box_of(guarded, second, {first_id})
            second.update(first_box, value=True)
            second.update(second_box, value=True)
            wait_for(lambda: second_box.value is True, 5.0, "its own box ticked")
            guarded.settle(second)
            assert first_box.value is False
