"""Files describing the robot's shape: the UR5 URDF and its collision meshes, the stage outline.

The outline of one X-LSM050A and of the stack on the flange (``assets/xlsm050a.toml``) is
read here, and laid out as boxes in the stage frame; the dashboard draws those boxes and
the planner checks them for collision. The UR5's URDF and SRDF come with
example-robot-data (meshes beside them).
"""

from __future__ import annotations

import importlib.metadata
import sys
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from kinematics.collision import CollisionModel, StageBox, build_collision_model
from kinematics.model import AugmentedRobot

URDF_RELATIVE = "cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
SRDF_RELATIVE = "cmeel.prefix/share/example-robot-data/robots/ur_description/srdf/ur5.srdf"
ASSETS_DIR = Path(__file__).resolve().parents[2] / "assets"
"""The repository's ``assets/`` folder (``augur serve --assets`` points elsewhere)."""
STAGE_GEOMETRY_FILE = "xlsm050a.toml"
MM = 1e-3


def ur5_urdf_path() -> Path:
    """Return the path of example-robot-data's ``ur5_robot.urdf`` (meshes beside it)."""
    dist = importlib.metadata.distribution("example-robot-data")
    path = Path(str(dist.locate_file(URDF_RELATIVE)))
    if not path.is_file():
        raise FileNotFoundError(f"example-robot-data has no UR5 URDF at {path}")
    return path


@dataclass(frozen=True)
class StageGeometry:
    """Display outline of one X-LSM050A and of the stack parts, in m.

    Attributes:
        body: (length, width, height) of the stage body without carriage.
        carriage: (length, width, height) of the carriage.
        motor: (length, side) of the in-line motor.
        plate: (x, y, z) size of the flange adapter plate.
        bracket: (x, y, z) size of the angle bracket holding the z stage.
    """

    body: tuple[float, float, float]
    carriage: tuple[float, float, float]
    motor: tuple[float, float]
    plate: tuple[float, float, float]
    bracket: tuple[float, float, float]


def load_stage_geometry(assets_dir: Path | None = None) -> StageGeometry:
    """Read the stage outline (mm in the file, m returned) from ``xlsm050a.toml``.

    Args:
        assets_dir: Folder holding the file; default the repository's ``assets/``.

    Raises:
        FileNotFoundError: naming the path looked at and the ``--assets`` flag.
    """
    source = (assets_dir if assets_dir is not None else ASSETS_DIR) / STAGE_GEOMETRY_FILE
    if not source.is_file():
        raise FileNotFoundError(
            f"stage geometry {source} not found; pass the folder holding "
            f"{STAGE_GEOMETRY_FILE} with --assets DIR"
        )
    with open(source, "rb") as handle:
        data = tomllib.load(handle)
    try:
        return _geometry_from(data, source)
    except KeyError as exc:
        raise ValueError(f"{source}: missing key {exc}") from exc


def _geometry_from(data: dict[str, Any], source: Path) -> StageGeometry:
    st, stack = data["stage"], data["stack"]

    def triple(values: list[float]) -> tuple[float, float, float]:
        if len(values) != 3:
            raise ValueError(f"{source}: expected three sizes in mm, got {values}")
        return (values[0] * MM, values[1] * MM, values[2] * MM)

    return StageGeometry(
        body=triple([st["body_length_mm"], st["body_width_mm"], st["body_height_mm"]]),
        carriage=triple(
            [st["carriage_length_mm"], st["carriage_width_mm"], st["carriage_height_mm"]]
        ),
        motor=(st["motor_length_mm"] * MM, st["motor_side_mm"] * MM),
        plate=triple(stack["adapter_plate_mm"]),
        bracket=triple(stack["z_bracket_mm"]),
    )


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the stage frame: centre (3,) and size (3,) in m, a colour key."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    color: str


def stack_layout(
    geometry: StageGeometry, travel_m: NDArray[np.float64], stage_m: NDArray[np.float64]
) -> dict[str, Box]:
    """Return the boxes of the three stacked stages for displacements ``stage_m`` (3,) m.

    Stacked outward from the flange (+z of the stage frame): adapter plate, the x stage
    (body along x), the y stage on the x carriage (body along y), and the z stage standing
    on the y carriage on an angle bracket (body along z). Each carriage sits at
    ``travel_low - travel_span / 2 + s`` from its body centre, so it moves by exactly the
    stage displacement. ``travel_m`` has shape (3, 2).
    """
    bl, bw, bh = geometry.body
    cl, cw, ch = geometry.carriage
    ml, ms = geometry.motor
    px, py, pz = geometry.plate
    kx, ky, kz = geometry.bracket
    span = travel_m[:, 1] - travel_m[:, 0]
    offs = [float(stage_m[i] - travel_m[i, 0] - span[i] / 2) for i in range(3)]
    boxes: dict[str, Box] = {"plate": Box((0.0, 0.0, pz / 2), (px, py, pz), "plate")}
    # x stage: body along x on the plate.
    z = pz
    boxes["x_body"] = Box((0.0, 0.0, z + bh / 2), (bl, bw, bh), "body")
    boxes["x_motor"] = Box((-(bl + ml) / 2, 0.0, z + ms / 2), (ml, ms, ms), "motor")
    z += bh
    x_c = offs[0]
    boxes["x_carriage"] = Box((x_c, 0.0, z + ch / 2), (cl, cw, ch), "carriage")
    z += ch
    # y stage: body along y, centred on the x carriage.
    boxes["y_body"] = Box((x_c, 0.0, z + bh / 2), (bw, bl, bh), "body")
    boxes["y_motor"] = Box((x_c, -(bl + ml) / 2, z + ms / 2), (ms, ml, ms), "motor")
    z += bh
    y_c = offs[1]
    boxes["y_carriage"] = Box((x_c, y_c, z + ch / 2), (cw, cl, ch), "carriage")
    z += ch
    # z stage: an angle bracket on the y carriage, the body standing along z behind it.
    boxes["z_bracket"] = Box((x_c, y_c, z + ky / 2), (kx, cl, ky), "bracket")
    z += ky
    body_y = y_c - cl / 2 + bh / 2
    boxes["z_body"] = Box((x_c, body_y, z + bl / 2), (bw, bh, bl), "body")
    boxes["z_motor"] = Box((x_c, body_y, z + bl + ml / 2), (ms, ms, ml), "motor")
    boxes["z_carriage"] = Box(
        (x_c, body_y + bh / 2 + ch / 2, z + bl / 2 + offs[2]), (cw, ch, cl), "carriage"
    )
    return boxes


# Which part of the stack each box of ``stack_layout`` rides on (see its docstring).
_BOX_CARRIERS = {
    "plate": "stage",
    "x_body": "stage",
    "x_motor": "stage",
    "x_carriage": "sx",
    "y_body": "sx",
    "y_motor": "sx",
    "y_carriage": "sy",
    "z_bracket": "sy",
    "z_body": "sy",
    "z_motor": "sy",
    "z_carriage": "sz",
}


def stage_boxes(geometry: StageGeometry, travel_m: NDArray[np.float64]) -> tuple[StageBox, ...]:
    """Return the stack's boxes for the collision model: laid out at zero travel, each with
    the part it rides on, so that the model's stage joints move them."""
    layout = stack_layout(geometry, travel_m, np.zeros(3))
    return tuple(
        StageBox(name=name, carrier=_BOX_CARRIERS[name], center_m=box.center, size_m=box.size)
        for name, box in layout.items()
    )


def ur5_srdf_path() -> Path:
    """Return the path of example-robot-data's ``ur5.srdf``."""
    dist = importlib.metadata.distribution("example-robot-data")
    path = Path(str(dist.locate_file(SRDF_RELATIVE)))
    if not path.is_file():
        raise FileNotFoundError(f"example-robot-data has no UR5 SRDF at {path}")
    return path


def never_colliding_links(srdf: Path) -> tuple[tuple[str, str], ...]:
    """Return the link pairs an SRDF's ``disable_collisions`` entries exclude."""
    root = ET.parse(srdf).getroot()
    return tuple(
        (str(e.get("link1")), str(e.get("link2"))) for e in root.iter("disable_collisions")
    )


def load_collision_model(
    robot: AugmentedRobot, geometry: StageGeometry, floor_z_m: float = 0.0
) -> CollisionModel:
    """Return the collision model: UR5 URDF meshes, SRDF exclusions and the stage boxes.

    The meshes are those of the UR5; for another arm (UR5e) the caller should not use them
    (``URDF_ROBOT`` in the dashboard decides the same for drawing).
    """
    urdf = ur5_urdf_path()
    package_dir = str(urdf.parents[4])
    with warnings.catch_warnings():
        # pinocchio warns about the URDF's deprecated tags; not ours to fix.
        warnings.simplefilter("ignore", DeprecationWarning)
        arm = pin.buildModelFromUrdf(str(urdf))
        arm_geometry = pin.buildGeomFromUrdf(
            arm, str(urdf), pin.GeometryType.COLLISION, package_dirs=[package_dir]
        )
    return build_collision_model(
        arm,
        arm_geometry,
        never_colliding_links(ur5_srdf_path()),
        robot,
        stage_boxes(geometry, robot.stage.travel_m),
        floor_z_m,
    )
