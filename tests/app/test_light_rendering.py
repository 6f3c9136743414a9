"""Each browser's light-rendering box through the message gate, as ``augur serve`` runs it.

The box is a control of one browser's own GUI (``client.gui``): the gate lets that
browser, editor or viewer, set its value (it changes only its own view) and nothing else
on it, and no other browser can reach it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.dashboard.access import Access
from app.dashboard.rawclient import RawClient
from tests.app.conftest import simulated_dashboard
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
        viewer.update(box, value=False)
        wait_for(lambda: box.value is False, 5.0, "a viewer's own box unticked")
        viewer.update(box, disabled=True, value=True)  # more than a value: dropped
        viewer.update(box, value="yes")  # not a flag: dropped
        viewer.update(box, value=True)
        wait_for(lambda: box.value is True, 5.0, "the box ticked")
        assert box.disabled is False


def test_no_browser_reaches_another_browser_s_box(guarded: Lab) -> None:
    with RawClient(guarded.port, token="full-t0ken") as first:
        first_id, first_box = _box_of(guarded, first, set())
        with RawClient(guarded.port, token="full-t0ken") as second:
            _, second_box = _box_of(guarded, second, {first_id})
            # Every box starts ticked (light): the second browser tries to untick both.
            second.update(first_box, value=False)
            second.update(second_box, value=False)
            wait_for(lambda: second_box.value is False, 5.0, "its own box unticked")
            guarded.settle(second)
            assert first_box.value is True


def test_the_software_renderers_are_told_from_gpus() -> None:
    import re

    from app.dashboard.scene import SOFTWARE_RENDERERS

    software = [
        "ANGLE (Google, Vulkan 1.3.0 (SwiftShader Device (Subzero) (0x0000C0DE)), "
        "SwiftShader driver)",
        "llvmpipe (LLVM 15.0.6, 256 bits)",
        "Microsoft Basic Render Driver",
    ]
    gpus = [
        "ANGLE (NVIDIA, NVIDIA GeForce RTX 3060 (0x00002503) Direct3D11 vs_5_0 ps_5_0, D3D11)",
        "Mesa Intel(R) UHD Graphics 620 (KBL GT2)",
        "AMD Radeon Pro 5500M OpenGL Engine",
        "",  # the name hidden (resist fingerprinting): full rendering, as before
    ]
    assert all(re.search(SOFTWARE_RENDERERS, name, re.IGNORECASE) for name in software)
    assert not any(re.search(SOFTWARE_RENDERERS, name, re.IGNORECASE) for name in gpus)


def test_every_browser_starts_light_until_its_page_says_it_has_a_gpu(guarded: Lab) -> None:
    with RawClient(guarded.port, token="full-t0ken") as browser:
        _, box = _box_of(guarded, browser, set())
        assert box.value is True  # a raw client runs no script: it stays light
        browser.update(box, value=False)  # what the page's script does on a GPU
        wait_for(lambda: box.value is False, 5.0, "the box unticked")


def test_the_line_grid_has_viser_s_cells_and_sections() -> None:
    from app.dashboard.scene import GRID_CELL_COLOR, GRID_SECTION_COLOR, grid_segments

    points, colors = grid_segments(half_m=1.0, cell_m=0.1, section_m=0.5)
    assert points.shape == colors.shape == (42, 2, 3)
    along_y = points[np.isclose(points[:, 0, 0], points[:, 1, 0])]  # x fixed: lines along y
    along_x = points[np.isclose(points[:, 0, 1], points[:, 1, 1])]
    expected = [round(-1.0 + 0.1 * k, 1) for k in range(21)]
    assert sorted(np.round(along_y[:, 0, 0], 6)) == expected
    assert sorted(np.round(along_x[:, 0, 1], 6)) == expected
    assert np.allclose(np.abs(along_y[:, :, 1]), 1.0) and np.allclose(points[..., 2], -0.001)
    fixed = np.where(np.isclose(points[:, 0, 0], points[:, 1, 0]), points[:, 0, 0], points[:, 0, 1])
    section = np.all(colors == GRID_SECTION_COLOR, axis=(1, 2))
    assert sorted(np.round(fixed[section], 6)) == sorted(2 * [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert {tuple(c[0]) for c in colors} == {GRID_CELL_COLOR, GRID_SECTION_COLOR}


def _last_grid(client: RawClient) -> str | None:
    """The kind of node last made at ``/grid`` for ``client`` (its updates aside)."""
    made = ("LineSegmentsMessage", "GridMessage")
    found = [m["type"] for m in list(client.messages) if m.get("name") == "/grid"]
    found = [kind for kind in found if kind in made]
    return found[-1] if found else None


def test_a_light_browser_gets_the_grid_as_lines_and_the_full_look_gets_viser_s(
    tmp_path: Path,
) -> None:
    with simulated_dashboard(tmp_path, seed=3) as dash:
        with RawClient(dash.server.get_port(), keep=True) as browser:
            wait_for(lambda: dash.light_boxes, 10.0, "the browser's light box")
            (box,) = dash.light_boxes.values()
            wait_for(lambda: _last_grid(browser) is not None, 10.0, "the browser's grid")
            assert _last_grid(browser) == "LineSegmentsMessage"
            browser.update(box, value=False)
            wait_for(lambda: _last_grid(browser) == "GridMessage", 10.0, "viser's grid")
            browser.update(box, value=True)
            wait_for(lambda: _last_grid(browser) == "LineSegmentsMessage", 10.0, "the lines")
