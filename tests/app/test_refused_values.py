"""A refused typed value: a message naming it, and the control back at the last good value
(issue 11, item 6)."""

from __future__ import annotations

import pytest

from app.dashboard.app import Dashboard
from tests.app.conftest import LINEAR, settle


@pytest.mark.parametrize(
    ("handle", "index", "value", "quoted"),
    [
        ("stage", 0, 60.0, "sx = 60 mm is outside its valid range [0, 50.8] mm"),
        ("joints", 0, 400.0, "q1 = 400 deg is outside"),
        ("joint_sigma", 1, -0.1, "σ q2 (°): -0.1 is negative"),
        ("stage_sigma", 2, float("nan"), "sz"),
    ],
)
def test_refused_value_is_named_and_the_control_goes_back(
    dashboard: Dashboard, handle: str, index: int, value: float, quoted: str
) -> None:
    good = LINEAR.replace(joint_sigma_deg=(0.1, 0.1, 0.1, 0.1, 0.1, 0.05))
    settle(dashboard, good)
    shown = dashboard.shown
    control = getattr(dashboard.controls, handle)[index]
    before = control.value
    control.value = value  # what a browser sends when the box is typed into
    assert dashboard.wait_idle(30.0)
    assert quoted in dashboard.message.content and "refused" in dashboard.message.content
    assert control.value == before  # back at the last good value, not clamped, not kept
    assert dashboard.controls.read() == good and dashboard.shown is shown
    # The next good edit is analysed and clears the message.
    dashboard.controls.stage[1].value = 30.0
    assert dashboard.wait_idle(30.0)
    assert dashboard.message.content == ""
    assert dashboard.shown is not None and dashboard.shown.computed.settings.stage_mm[1] == 30.0
    settle(dashboard, LINEAR)
