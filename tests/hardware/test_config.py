"""The lab configuration file and the command-line overrides."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from hardware.config import (
    AxisAddress,
    ConfigError,
    LabConfig,
    ZaberSpec,
    add_hardware_arguments,
    config_from_args,
    load_config,
    parse_zaber_spec,
)

EXAMPLE = Path(__file__).resolve().parents[2] / "assets" / "augur.example.toml"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "augur.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_example_file_loads_in_si_units() -> None:
    config = load_config(EXAMPLE)
    assert config.ur_host == "192.168.1.10"
    assert config.zaber == ZaberSpec("serial", "/dev/ttyUSB0")
    assert config.zaber_axes == (AxisAddress(1, 1), AxisAddress(2, 1), AxisAddress(3, 1))
    assert config.microstep_m == pytest.approx(0.047625e-6, rel=1e-12)
    np.testing.assert_allclose(config.stage_travel(), [[0.0, 0.0508]] * 3, rtol=1e-12)
    np.testing.assert_allclose(config.joint_limits(), [[-2 * math.pi, 2 * math.pi]] * 6)
    assert config.joint_speed_rad_s == pytest.approx(math.radians(17))
    assert config.joint_noise_sigma_rad == pytest.approx(10e-6)


def test_a_lab_set_controller_silence_is_read_in_seconds(tmp_path: Path) -> None:
    assert load_config(EXAMPLE).ur_stale_after_s is None  # commented out: the default
    config = load_config(_write(tmp_path, "[ur]\nstale_after_ms = 800\n"))
    assert config.ur_stale_after_s == pytest.approx(0.8, rel=1e-15)


def test_missing_sections_keep_defaults(tmp_path: Path) -> None:
    config = load_config(_write(tmp_path, '[zaber]\nconnection = "tcp://127.0.0.1:55550"\n'))
    assert config.ur_host is None
    assert config.zaber == ZaberSpec("tcp", "127.0.0.1", 55550)
    assert config.microstep_m == LabConfig().microstep_m


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[ur]\nhost = 3\n", r"ur\.host = 3: expected a string"),
        ("[ur]\nhost = 'a b'\n", r"ur\.host = 'a b'"),
        ("[zabr]\n", r"unknown key 'zabr'"),
        ("[zaber]\nmicrostep = 1\n", r"unknown key 'zaber\.microstep'"),
        ("[zaber]\nmicrostep_um = 'x'\n", r"zaber\.microstep_um = 'x': expected a number"),
        ("[zaber]\nmicrostep_um = -1\n", r"zaber\.microstep_um = -1"),
        ("[zaber]\nconnection = 'tcp://h:70000'\n", r"port 70000 .* outside 1-65535"),
        ("[zaber]\nconnection = 'udp://h:1'\n", r"only tcp://HOST:PORT"),
        ("[zaber]\nconnection = 'ttyUSB0'\n", r"neither a serial port path"),
        ("[zaber]\ntravel_mm = [[0, 50], [0, 50]]\n", r"zaber\.travel_mm .* 3 pairs"),
        ("[zaber]\ntravel_mm = [[0, 50], [0, 50], [50, 0]]\n", r"lower < upper"),
        ("[zaber.axes]\nx = {device = 0, axis = 1}\n", r"zaber\.axes\.x\.device = 0"),
        ("[zaber.axes]\ny = {device = 1, axis = 1}\n", r"three different device/axis pairs"),
        ("[ur]\njoint_limits_deg = [[-400, 400]]\n", r"ur\.joint_limits_deg .* 6 pairs"),
        ("[ur]\njoint_limits_deg = [" + "[-400, 400], " * 6 + "]\n", r"within \[-360, 360\] deg"),
        ("[motion]\njoint_speed_deg_s = 1000\n", r"motion\.joint_speed_deg_s = 1000"),
        ("[ur]\nrtde_frequency_hz = true\n", r"ur\.rtde_frequency_hz = True"),
        ("[ur]\nstale_after_ms = 6000\n", r"ur\.stale_after_ms = 6000: expected .*\[24, 5000\] ms"),
        ("[ur]\nstale_after_ms = 10\n", r"ur\.stale_after_ms = 10: expected .*\[24, 5000\] ms"),
        (
            "[ur]\nrtde_frequency_hz = 10\nstale_after_ms = 250\n",
            r"ur\.stale_after_ms = 250: expected a number in \[300, 5000\] ms",
        ),
        ("[ur\n", r"not valid TOML"),
    ],
)
def test_malformed_files_name_the_key_and_value(tmp_path: Path, text: str, match: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"does not exist"):
        load_config(tmp_path / "nope.toml")


def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_hardware_arguments(parser)
    return parser.parse_args(argv)


def test_command_line_overrides_the_file(tmp_path: Path) -> None:
    path = _write(tmp_path, "[ur]\nhost = 'robot'\n[zaber]\nconnection = '/dev/ttyUSB0'\n")
    config = config_from_args(
        _args(["--config", str(path), "--ur-host", "127.0.0.7", "--zaber", "tcp://127.0.0.1:1234"])
    )
    assert config.ur_host == "127.0.0.7"
    assert config.zaber == ZaberSpec("tcp", "127.0.0.1", 1234)
    disabled = config_from_args(_args(["--config", str(path), "--ur-host", "", "--zaber", ""]))
    assert disabled.ur_host is None and disabled.zaber is None


def test_bad_flags_are_reported_with_the_flag() -> None:
    with pytest.raises(ConfigError, match=r"--zaber: .*port 0"):
        config_from_args(_args(["--zaber", "tcp://127.0.0.1:0"]))
    with pytest.raises(ConfigError, match=r"--ur-host 'a/b'"):
        config_from_args(_args(["--ur-host", "a/b"]))


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("/dev/ttyUSB0", ZaberSpec("serial", "/dev/ttyUSB0")),
        ("COM3", ZaberSpec("serial", "COM3")),
        ("tcp://10.0.0.5:55550", ZaberSpec("tcp", "10.0.0.5", 55550)),
    ],
)
def test_zaber_specs_round_trip(spec: str, expected: ZaberSpec) -> None:
    parsed = parse_zaber_spec(spec)
    assert parsed == expected
    assert str(parsed) == spec
