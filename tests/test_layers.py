"""The import layers of the tree, read from the source (no module is imported).

``cli`` and ``dashboard`` -> ``workflows`` -> ``formats`` -> ``hardware`` -> ``kinematics``:
a module may import its own package and any package to its right, never one to its left;
``cli`` and ``dashboard`` never import each other, except that ``augur serve`` (a command)
starts the dashboard. ``kinematics`` imports no GUI, vendor SDK or plotting library.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("app.cli", "app.dashboard", "app.workflows", "app.formats", "hardware", "kinematics")
# Index of the layer a package sits in; cli and dashboard share the top.
RANK = {
    "app.cli": 0,
    "app.dashboard": 0,
    "app.workflows": 1,
    "app.formats": 2,
    "hardware": 3,
    "kinematics": 4,
}
# The one downward-sideways edge: ``augur serve`` runs the dashboard.
ALLOWED_SIDEWAYS = {("app.cli", "app.dashboard")}
KINEMATICS_FORBIDDEN = ("viser", "plotly", "rtde_receive", "rtde_control", "zaber_motion")


def _package_of(module: str) -> str | None:
    for layer in LAYERS:
        if module == layer or module.startswith(layer + "."):
            return layer
    return None


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            # ``from app import cli`` names a package too.
            found.extend((node.lineno, f"{node.module}.{alias.name}") for alias in node.names)
    return found


def _sources() -> list[Path]:
    return sorted(
        p for top in ("app", "hardware", "kinematics") for p in (ROOT / top).rglob("*.py")
    )


def _violations(path: Path, root: Path = ROOT) -> list[str]:
    here = _package_of(_module_name(path, root))
    if here is None:
        return []
    bad = []
    for line, target in _imports(path):
        there = _package_of(target)
        if there is None or there == here:
            continue
        upward = RANK[there] < RANK[here]
        sideways = RANK[there] == RANK[here] and (here, there) not in ALLOWED_SIDEWAYS
        if upward or sideways:
            bad.append(f"{path.relative_to(root)}:{line} ({here}) imports {target} ({there})")
    return bad


def test_every_package_is_in_a_layer() -> None:
    unplaced = [
        _module_name(p)
        for p in _sources()
        if _package_of(_module_name(p)) is None and _module_name(p) not in ("app", "app.__main__")
    ]
    assert unplaced == [], f"modules outside the layers: {unplaced}"


def test_imports_go_one_way() -> None:
    bad = [v for p in _sources() for v in _violations(p)]
    assert bad == [], "\n".join(bad)


def test_kinematics_imports_no_gui_or_vendor_sdk() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {target}"
        for p in (ROOT / "kinematics").rglob("*.py")
        for line, target in _imports(p)
        if target.split(".")[0] in KINEMATICS_FORBIDDEN
    ]
    assert bad == [], "\n".join(bad)


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from app.cli.errors import UsageError\n", "imports app.cli.errors"),
        ("import viser\nfrom app.dashboard import scene\n", "imports app.dashboard"),
    ],
)
def test_the_checker_catches_an_upward_import(tmp_path: Path, source: str, expected: str) -> None:
    # A workflow that imports the command line or the dashboard must be reported.
    module = tmp_path / "app" / "workflows" / "bad.py"
    module.parent.mkdir(parents=True)
    module.write_text(source)
    found = _violations(module, root=tmp_path)
    assert any(expected in v for v in found), found
