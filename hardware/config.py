"""The lab configuration: where the UR5 and the Zaber chain are, and how they are set up.

The file ``augur.toml`` (see ``assets/augur.example.toml``) uses the units written in each
key's name (deg, mm, um) because people edit it; :class:`LabConfig` holds SI values only
(rad, m). Every mistake in the file is reported with the file, the key and the bad value.
Command-line flags (``--ur-host``, ``--zaber``) override the file.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hardware.limits import (
    RTDE_STALE_AFTER_MAX_S,
    STAGE_AXES,
    STAGE_TRAVEL_M,
    UR5_JOINT_LIMITS_RAD,
    XLSM050A_TRAVEL_M,
    as_limits,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

# X-LSM050A native unit (Zaber product specifications): one microstep is 0.047625 um.
DEFAULT_MICROSTEP_M = 0.047625e-6
# Cautious defaults for moveJ: a tenth of the UR5's 3.15 rad/s joint speed.
DEFAULT_JOINT_SPEED_RAD_S = 0.3
DEFAULT_JOINT_ACCELERATION_RAD_S2 = 1.0

MAX_HOST_CHARS = 253
_HOST_RE = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9.\-]*[A-Za-z0-9])?$")


class ConfigError(ValueError):
    """A configuration mistake; the message names the source, the key and the value."""


@dataclass(frozen=True)
class AxisAddress:
    """Where one stage axis sits on the Zaber daisy chain.

    Attributes:
        device: Device address on the chain, 1-99 (the number shown by ``/renumber``).
        axis: Axis number on that device, 1-9 (1 for single-axis X-LSM devices).
    """

    device: int
    axis: int


@dataclass(frozen=True)
class ZaberSpec:
    """A parsed Zaber connection string.

    Attributes:
        kind: ``"serial"`` or ``"tcp"``.
        target: Serial device path (``/dev/ttyUSB0``, ``COM3``) or TCP host.
        port: TCP port, None for serial.
    """

    kind: str
    target: str
    port: int | None = None

    def __str__(self) -> str:
        return f"tcp://{self.target}:{self.port}" if self.kind == "tcp" else self.target


def parse_zaber_spec(spec: str) -> ZaberSpec:
    """Parse ``/dev/ttyUSB0``, ``COM3`` or ``tcp://host:port`` into a :class:`ZaberSpec`.

    Raises:
        ValueError: The string is neither a device path nor ``tcp://host:port`` with a
            port in 1-65535.
    """
    text = spec.strip()
    if text.startswith("tcp://"):
        rest = text[len("tcp://") :]
        host, sep, port_text = rest.rpartition(":")
        if not sep or not host or not port_text.isdigit():
            raise ValueError(f"Zaber connection {spec!r} must look like tcp://HOST:PORT")
        port = int(port_text)
        if not 1 <= port <= 65535:
            raise ValueError(f"Zaber TCP port {port} in {spec!r} is outside 1-65535")
        check_host(host, "Zaber TCP host")
        return ZaberSpec("tcp", host, port)
    if "://" in text:
        raise ValueError(
            f"Zaber connection {spec!r}: only tcp://HOST:PORT or a serial port path "
            "(e.g. /dev/ttyUSB0, COM3) is supported"
        )
    if not (text.startswith("/") or re.fullmatch(r"COM\d+", text, re.IGNORECASE)):
        raise ValueError(
            f"Zaber connection {spec!r} is neither a serial port path (/dev/ttyUSB0, COM3) "
            "nor tcp://HOST:PORT"
        )
    return ZaberSpec("serial", text)


def check_host(host: str, what: str) -> str:
    """Return ``host`` if it is a plausible host name or IPv4 address, else raise.

    A DNS name has at most 253 characters in labels of at most 63 (RFC 1035 2.3.4); a
    longer one makes the resolver raise UnicodeError deep in a connection thread.
    """
    if len(host) > MAX_HOST_CHARS:
        raise ValueError(
            f"{what} {host[:20]!r}... has {len(host)} characters; a host name has at most "
            f"{MAX_HOST_CHARS}"
        )
    if not _HOST_RE.match(host) or any(len(label) > 63 for label in host.split(".")):
        raise ValueError(f"{what} {host!r} is not a valid host name or IP address")
    return host


@dataclass(frozen=True)
class LabConfig:
    """Everything the live backends need; SI units throughout.

    Attributes:
        ur_host: Host name or IP of the UR controller, None when no arm is used.
        zaber: Zaber connection, None when no stages are used.
        zaber_axes: Chain address of stage x, y, z.
        microstep_m: Length of one native Zaber unit (microstep), m.
        ur_frequency_hz: RTDE receive rate, Hz (125 on CB3, up to 500 on e-Series).
        ur_stale_after_s: Silence of the controller after which the arm shows as lost, s;
            None for the default (0.25 s, or three samples at a slow rate).
        joint_limits_rad: Shape (6, 2) as nested tuples, allowed joint range, rad.
        stage_travel_m: Shape (3, 2) as nested tuples, allowed stage range, m.
        joint_speed_rad_s: moveJ joint speed, rad/s.
        joint_acceleration_rad_s2: moveJ joint acceleration, rad/s^2.
        joint_noise_sigma_rad: Standard uncertainty of one joint encoder reading, rad.
        stage_repeatability_m: Standard uncertainty of stage repeatability, m.
        stage_accuracy_m: Standard uncertainty of stage (position-dependent) accuracy, m.
        source: Where the values came from, for messages (file path or "defaults").
    """

    ur_host: str | None = None
    zaber: ZaberSpec | None = None
    zaber_axes: tuple[AxisAddress, AxisAddress, AxisAddress] = (
        AxisAddress(1, 1),
        AxisAddress(2, 1),
        AxisAddress(3, 1),
    )
    microstep_m: float = DEFAULT_MICROSTEP_M
    ur_frequency_hz: float = 125.0
    ur_stale_after_s: float | None = None
    joint_limits_rad: tuple[tuple[float, float], ...] = field(
        default_factory=lambda: tuple((float(lo), float(hi)) for lo, hi in UR5_JOINT_LIMITS_RAD)
    )
    stage_travel_m: tuple[tuple[float, float], ...] = field(
        default_factory=lambda: tuple((float(lo), float(hi)) for lo, hi in STAGE_TRAVEL_M)
    )
    joint_speed_rad_s: float = DEFAULT_JOINT_SPEED_RAD_S
    joint_acceleration_rad_s2: float = DEFAULT_JOINT_ACCELERATION_RAD_S2
    joint_noise_sigma_rad: float = 1e-5
    stage_repeatability_m: float = 2.5e-6
    stage_accuracy_m: float = 15e-6
    source: str = "defaults"

    def joint_limits(self) -> NDArray[np.float64]:
        """Return the joint limits as a (6, 2) array, rad."""
        return np.array(self.joint_limits_rad, dtype=np.float64)

    def stage_travel(self) -> NDArray[np.float64]:
        """Return the stage travel as a (3, 2) array, m."""
        return np.array(self.stage_travel_m, dtype=np.float64)


# --- file parsing -------------------------------------------------------------------------

_TOP_KEYS = {"ur", "zaber", "motion", "uncertainty"}
_UR_KEYS = {"host", "rtde_frequency_hz", "stale_after_ms", "joint_limits_deg"}
_ZABER_KEYS = {"connection", "microstep_um", "travel_mm", "axes"}
_MOTION_KEYS = {"joint_speed_deg_s", "joint_acceleration_deg_s2"}
_UNCERTAINTY_KEYS = {"joint_encoder_sigma_urad", "stage_repeatability_um", "stage_accuracy_um"}


class _Reader:
    """Typed access to one TOML table with errors naming ``source`` and the dotted key."""

    def __init__(self, source: str, table: Mapping[str, Any], prefix: str, keys: set[str]):
        self.source, self.table, self.prefix = source, table, prefix
        unknown = sorted(set(table) - keys)
        if unknown:
            raise ConfigError(
                f"{source}: unknown key {self._key(unknown[0])!r}; valid keys in "
                f"[{prefix or 'top level'}] are {', '.join(sorted(keys))}"
            )

    def _key(self, key: str) -> str:
        if not key:
            return self.prefix
        return f"{self.prefix}.{key}" if self.prefix else key

    def fail(self, key: str, value: object, expected: str) -> ConfigError:
        shown = repr(value)
        if len(shown) > 60:  # a pasted blob would drown the message
            shown = f"{shown[:40]}... ({len(shown)} characters)"
        return ConfigError(f"{self.source}: {self._key(key)} = {shown}: expected {expected}")

    def table_(self, key: str, keys: set[str]) -> _Reader | None:
        value = self.table.get(key)
        if value is None:
            return None
        if not isinstance(value, dict):
            raise self.fail(key, value, "a table")
        return _Reader(self.source, value, self._key(key), keys)

    def string(self, key: str) -> str | None:
        value = self.table.get(key)
        if value is not None and not isinstance(value, str):
            raise self.fail(key, value, "a string")
        return value

    def number(self, key: str, lo: float, hi: float, unit: str) -> float | None:
        value = self.table.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, value, f"a number in [{lo:g}, {hi:g}] {unit}")
        if not (math.isfinite(value) and lo <= value <= hi):
            raise self.fail(key, value, f"a number in [{lo:g}, {hi:g}] {unit}")
        return float(value)

    def ranges(self, key: str, n: int, unit: str) -> list[tuple[float, float]] | None:
        value = self.table.get(key)
        if value is None:
            return None
        expected = f"{n} pairs [lower, upper] in {unit}"
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(key, value, expected)
        out = []
        for row in value:
            if (
                not isinstance(row, list)
                or len(row) != 2
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in row)
            ):
                raise self.fail(key, value, expected)
            out.append((float(row[0]), float(row[1])))
        return out


def _axis_address(reader: _Reader, axis: str) -> AxisAddress:
    value = reader.table.get(axis)
    expected = "a table {device = 1-99, axis = 1-9}"
    if not isinstance(value, dict) or set(value) != {"device", "axis"}:
        raise reader.fail(axis, value, expected)
    device, number = value["device"], value["axis"]
    if not (isinstance(device, int) and not isinstance(device, bool) and 1 <= device <= 99):
        raise reader.fail(f"{axis}.device", device, "an integer in 1-99")
    if not (isinstance(number, int) and not isinstance(number, bool) and 1 <= number <= 9):
        raise reader.fail(f"{axis}.axis", number, "an integer in 1-9")
    return AxisAddress(device, number)


def config_from_mapping(data: Mapping[str, Any], source: str = "<config>") -> LabConfig:
    """Build a :class:`LabConfig` from parsed TOML (units as in the key names).

    Raises:
        ConfigError: Unknown key, wrong type or out-of-range value; the message names
            ``source``, the dotted key and the value.
    """
    top = _Reader(source, data, "", _TOP_KEYS)
    kwargs: dict[str, Any] = {"source": source}
    for name, keys, read in (
        ("ur", _UR_KEYS, _ur_settings),
        ("zaber", _ZABER_KEYS, _zaber_settings),
        ("motion", _MOTION_KEYS, _motion_settings),
        ("uncertainty", _UNCERTAINTY_KEYS, _uncertainty_settings),
    ):
        table = top.table_(name, keys)
        if table is not None:
            kwargs.update(read(table))
    return LabConfig(**kwargs)


def _scaled(reader: _Reader, key: str, lo: float, hi: float, unit: str, scale: float) -> Any:
    """Return ``reader.number(key, ...)`` times ``scale``, or None where the key is absent."""
    value = reader.number(key, lo, hi, unit)
    return None if value is None else value * scale


def _present(**values: Any) -> dict[str, Any]:
    return {k: v for k, v in values.items() if v is not None}


def _ur_settings(ur: _Reader) -> dict[str, Any]:
    host = ur.string("host")
    checked = None
    if host:
        try:
            checked = check_host(host, "UR host")
        except ValueError as exc:
            raise ur.fail("host", host, "a host name or IP address") from exc
    frequency = ur.number("rtde_frequency_hz", 1.0, 500.0, "Hz")
    # At least three RTDE samples (24 ms at 125 Hz), as URArm requires.
    stale_ms = ur.number(
        "stale_after_ms", 3e3 / (frequency or 125.0), 1e3 * RTDE_STALE_AFTER_MAX_S, "ms"
    )
    joint_limits = None
    limits = ur.ranges("joint_limits_deg", 6, "deg")
    if limits is not None:
        try:
            rad = as_limits(np.radians(limits), 6, "joint limits")
        except ValueError as exc:
            raise ur.fail("joint_limits_deg", limits, f"lower < upper ({exc})") from exc
        if np.any(np.abs(rad) > 2.0 * math.pi + 1e-9):
            raise ur.fail("joint_limits_deg", limits, "limits within [-360, 360] deg")
        joint_limits = tuple((float(lo), float(hi)) for lo, hi in rad)
    return _present(
        ur_host=checked,
        ur_frequency_hz=frequency,
        ur_stale_after_s=None if stale_ms is None else stale_ms / 1e3,
        joint_limits_rad=joint_limits,
    )


def _zaber_settings(zaber: _Reader) -> dict[str, Any]:
    conn = zaber.string("connection")
    spec = None
    if conn:
        try:
            spec = parse_zaber_spec(conn)
        except ValueError as exc:
            raise ConfigError(f"{zaber.source}: zaber.connection: {exc}") from exc
    microstep = _scaled(zaber, "microstep_um", 1e-4, 100.0, "um", 1e-6)
    travel_limits = None
    travel = zaber.ranges("travel_mm", 3, "mm")
    if travel is not None:
        try:
            travel_m = as_limits(np.array(travel) * 1e-3, 3, "stage travel")
        except ValueError as exc:
            raise zaber.fail("travel_mm", travel, f"lower < upper ({exc})") from exc
        # The configuration may narrow the X-LSM050A's travel, never widen it.
        if np.any(travel_m[:, 0] < -1e-12) or np.any(travel_m[:, 1] > XLSM050A_TRAVEL_M + 1e-12):
            raise zaber.fail(
                "travel_mm",
                travel,
                f"ranges within the X-LSM050A's travel [0, {XLSM050A_TRAVEL_M * 1e3:g}] mm",
            )
        travel_limits = tuple((float(lo), float(hi)) for lo, hi in travel_m)
    return _present(
        zaber=spec,
        microstep_m=microstep,
        stage_travel_m=travel_limits,
        zaber_axes=_zaber_axes(zaber.table_("axes", set(STAGE_AXES))),
    )


def _zaber_axes(axes: _Reader | None) -> tuple[AxisAddress, ...] | None:
    if axes is None:
        return None
    default = LabConfig().zaber_axes
    addresses = [
        _axis_address(axes, name) if name in axes.table else default[i]
        for i, name in enumerate(STAGE_AXES)
    ]
    if len(set(addresses)) != 3:
        raise axes.fail("", axes.table, "three different device/axis pairs")
    return tuple(addresses)


def _motion_settings(motion: _Reader) -> dict[str, Any]:
    # UR5 limits: 180 deg/s joint speed, and ur_rtde refuses accelerations above 40 rad/s^2.
    rad = math.pi / 180.0
    return _present(
        joint_speed_rad_s=_scaled(motion, "joint_speed_deg_s", 0.1, 180.0, "deg/s", rad),
        joint_acceleration_rad_s2=_scaled(
            motion, "joint_acceleration_deg_s2", 0.1, 2000.0, "deg/s^2", rad
        ),
    )


def _uncertainty_settings(unc: _Reader) -> dict[str, Any]:
    return _present(
        joint_noise_sigma_rad=_scaled(unc, "joint_encoder_sigma_urad", 0.0, 1e5, "urad", 1e-6),
        stage_repeatability_m=_scaled(unc, "stage_repeatability_um", 0.0, 1000.0, "um", 1e-6),
        stage_accuracy_m=_scaled(unc, "stage_accuracy_um", 0.0, 1000.0, "um", 1e-6),
    )


def load_config(path: str | Path) -> LabConfig:
    """Read ``augur.toml`` at ``path`` into a :class:`LabConfig`.

    Raises:
        ConfigError: The file is missing, unreadable, not TOML, or has a bad key or value.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ConfigError(f"configuration file {str(p)!r} does not exist") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read configuration file {str(p)!r}: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from exc
    return config_from_mapping(data, str(p))


# --- command line -------------------------------------------------------------------------


def existing_config_file(text: str) -> str:
    """Return ``text`` if it names a readable file (argparse ``type`` of ``--config``).

    Checked when the flags are read, so every command refuses a missing ``--config``
    (also those that only read it for a live backend), like every other missing file.
    """
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"configuration file {text!r} does not exist")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"configuration file {text!r} is not a file")
    try:
        load_config(path)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_hardware_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--config FILE``, ``--ur-host H`` and ``--zaber SPEC`` to ``parser``."""
    group = parser.add_argument_group("hardware")
    group.add_argument(
        "--config",
        type=existing_config_file,
        metavar="FILE",
        help="lab configuration (augur.toml; see assets/augur.example.toml)",
    )
    group.add_argument(
        "--ur-host",
        metavar="H",
        help="UR controller host or IP (overrides the file; '' = no arm)",
    )
    group.add_argument(
        "--zaber",
        metavar="SPEC",
        help="Zaber chain: serial port (/dev/ttyUSB0, COM3) or tcp://HOST:PORT "
        "(overrides the file; '' = no stages)",
    )


def config_from_args(args: argparse.Namespace) -> LabConfig:
    """Return the configuration from ``--config`` with ``--ur-host``/``--zaber`` applied.

    Raises:
        ConfigError: Bad file or bad flag value; the message names the flag and the value.
    """
    path = getattr(args, "config", None)
    config = load_config(path) if path else LabConfig()
    ur_host = getattr(args, "ur_host", None)
    if ur_host is not None:
        if ur_host == "":
            config = replace(config, ur_host=None)
        else:
            try:
                config = replace(config, ur_host=check_host(ur_host, "--ur-host"))
            except ValueError as exc:
                raise ConfigError(str(exc)) from exc
    zaber = getattr(args, "zaber", None)
    if zaber is not None:
        if zaber == "":
            config = replace(config, zaber=None)
        else:
            try:
                config = replace(config, zaber=parse_zaber_spec(zaber))
            except ValueError as exc:
                raise ConfigError(f"--zaber: {exc}") from exc
    return config
