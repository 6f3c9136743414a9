"""The command line against hostile input (issue 11, items 10-16): one line, exit 2."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from app.cli import build_parser, main
from app.cli.arguments import is_number_word, parse_numbers
from app.cli.errors import UsageError
from app.formats.numbers import parse_decimal, parse_integer
from app.workflows.resources import MC_BYTES_PER_TRIAL, max_monte_carlo_trials

POSE = "-30,-60,90,-120,-90,0"


def error_of(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """Run ``augur argv``; assert exit 2 and one error line on stderr, return it."""
    try:
        status = main(list(argv))
    except SystemExit as exc:  # argparse's own errors exit from parse_args
        status = exc.code
    assert status == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    return lines[0]


# --- item 10: negative numbers in the natural form -------------------------------------------


def test_negative_lists_are_values_not_options(capsys: pytest.CaptureFixture[str]) -> None:
    spaced = ["analyze", "--json", "--method", "linear", "--joints-deg", POSE]
    assert main(spaced) == 0
    natural = json.loads(capsys.readouterr().out)
    assert main(["analyze", "--json", "--method", "linear", f"--joints-deg={POSE}"]) == 0
    equals = json.loads(capsys.readouterr().out)
    assert natural["nominal_position_m"] == equals["nominal_position_m"]


@pytest.mark.parametrize(
    ("command", "flag", "value"),
    [
        ("finepos", "--target-mm", "-600,-200,300"),
        ("finepos", "--stage-start-mm", "-1,0,0"),
        ("analyze", "--stage-mm", "-1,0,0"),
        ("analyze", "--joint-sigma-deg", "-0.1,0,0,0,0,0"),
    ],
)
def test_every_number_list_flag_takes_a_leading_minus(command: str, flag: str, value: str) -> None:
    required = ["--target-mm", "0,0,0"] if command == "finepos" else []
    args = build_parser(command).parse_args([command, *required, flag, value])
    assert getattr(args, flag[2:].replace("-", "_")) == value


def test_negative_sigma_is_refused_quoting_the_value(capsys: pytest.CaptureFixture[str]) -> None:
    line = error_of(capsys, "analyze", "--method", "linear", "--joint-sigma-deg", "-0.1,0,0,0,0,0")
    assert "--joint-sigma-deg" in line and "-0.1" in line and "negative" in line


def test_number_words() -> None:
    assert is_number_word("-30,-60,90") and is_number_word("-1e-3") and is_number_word("-.5")
    assert not is_number_word("--force") and not is_number_word("-h") and not is_number_word("-")


# --- item 16: ASCII decimals only, bounded values, named flags -------------------------------


@pytest.mark.parametrize(
    "text", ["١٢", "１２", "1_0", "nan", "inf", "-infinity", "0x10", "", "1e999"]
)
def test_only_finite_ascii_decimals_are_numbers(text: str) -> None:
    with pytest.raises(ValueError, match="not a|too large"):
        parse_decimal(text)


def test_ascii_decimals_read_exactly() -> None:
    assert parse_decimal(" -1.5e-3 ") == -1.5e-3 and parse_decimal(".5") == 0.5
    assert parse_integer("1e6") == 1_000_000 and parse_integer("-7") == -7
    with pytest.raises(ValueError):
        parse_integer("1.5")
    with pytest.raises(UsageError, match="--stage-mm"):
        parse_numbers("１,2,3", 3, "--stage-mm")


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--joint-sigma-deg", "1e308"], "--joint-sigma-deg: 1e+308 is above 10"),
        (["--joint-sigma-deg", "1e6"], "--joint-sigma-deg: 1e+06 is above 10"),
        (["--stage-sigma-um", "5e4"], "--stage-sigma-um: 50000 is above 1000"),
        (["--seed", "-1"], "argument --seed: '-1' is outside [0,"),
        (["--samples", "1_0"], "argument --samples: '1_0' is not a whole number"),
        (["--ndig", "١"], "argument --ndig"),
        (["--joints-deg", "١,0,0,0,0,0"], "--joints-deg: '١' is not a number"),
    ],
)
def test_implausible_or_foreign_values_are_refused(
    capsys: pytest.CaptureFixture[str], flags: list[str], expected: str
) -> None:
    line = error_of(capsys, "analyze", "--method", "mc", "--samples", "1000", *flags)
    assert expected in line


def test_the_help_states_the_sigma_bounds(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["analyze", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "each in [0, 10]" in text and "each in [0, 1000]" in text


def test_no_numpy_warning_reaches_the_user(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import app.cli.analyze

    real = app.cli.analyze.run_analysis

    def warning_analysis(*args: object, **kwargs: object) -> object:
        with np.errstate(all="warn"):
            np.ones(2) / np.zeros(2)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr("app.cli.analyze.run_analysis", warning_analysis)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning leaking out of main would raise
        assert main(["analyze", "--method", "linear"]) == 0
    err = capsys.readouterr().err
    assert "RuntimeWarning" not in err and "np.ones" not in err
    assert err.count("\n") == 1 and "floating-point problem (divide by zero" in err


# --- item 12: no more trials than the memory holds -------------------------------------------


def test_trials_beyond_memory_are_refused_saying_how_many_fit(
    capsys: pytest.CaptureFixture[str],
) -> None:
    limit = max_monte_carlo_trials()
    assert limit is not None and limit > 1_000_000
    line = error_of(capsys, "analyze", "--samples", "1e12", "--seed", "1")
    assert "--samples 1000000000000" in line
    fits = int(line.rsplit("--samples ", 1)[1].rstrip(")"))
    # The stated limit is what the free memory holds (it drifts a little between calls).
    assert fits == pytest.approx(limit, rel=0.05)


def test_memory_limit_arithmetic() -> None:
    assert max_monte_carlo_trials(4 * MC_BYTES_PER_TRIAL * 1000) == 3000


# --- item 11: a missing --config is an error everywhere ---------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["analyze", "--method", "linear"],
        ["status"],
        ["encoders", "record", "--seconds", "1", "--out", "x.csv"],
        ["finepos", "--target-mm", "-600,-200,300"],
        ["serve"],
    ],
)
def test_missing_config_file_is_an_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: list[str]
) -> None:
    missing = tmp_path / "nope.toml"
    line = error_of(capsys, *argv, "--config", str(missing))
    assert f"argument --config: configuration file {str(missing)!r} does not exist" in line


def test_bad_config_file_is_an_error_before_any_work(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    bad = tmp_path / "augur.toml"
    bad.write_text("[zaber]\ntravel_mm = 3\n")
    line = error_of(capsys, "analyze", "--method", "linear", "--config", str(bad))
    assert "zaber.travel_mm = 3" in line
    assert error_of(capsys, "analyze", "--config", str(tmp_path)).endswith(
        f"{str(tmp_path)!r} is not a file (see augur analyze --help)"
    )


# --- item 16: file values and messages -------------------------------------------------------


@pytest.mark.parametrize(
    "travel", ["[[0, 50.8], [0, 60], [0, 50.8]]", "[[-1, 50], [0, 50], [0, 50]]"]
)
def test_travel_beyond_the_stage_is_refused(tmp_path: Path, travel: str) -> None:
    from hardware.config import ConfigError, load_config

    path = tmp_path / "augur.toml"
    path.write_text(f"[zaber]\ntravel_mm = {travel}\n")
    with pytest.raises(ConfigError, match=r"travel \[0, 50.8\] mm"):
        load_config(path)
    path.write_text("[zaber]\ntravel_mm = [[0, 50.8], [5, 40], [0, 25]]\n")
    assert load_config(path).stage_travel_m[1] == pytest.approx((0.005, 0.040))


def test_metres_in_mm_columns_are_warned_about(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from app.formats.tracker import read_measurements

    assert main(["tracker", "simulate", "--out", str(tmp_path / "mm.csv"), "--count", "5"]) == 0
    assert read_measurements(tmp_path / "mm.csv").notes == ()
    metres = tmp_path / "m.csv"
    metres.write_text("x_mm,y_mm,z_mm\n2.1,0.5,0.3\n2.1,0.5,0.30001\n")
    (note,) = read_measurements(metres).notes
    assert "are the x_mm,y_mm,z_mm columns in metres?" in note


def test_empty_out_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    line = error_of(capsys, "encoders", "record", "--seconds", "1", "--out", "")
    assert line.endswith("--out is empty; give a file name")
    line = error_of(capsys, "tracker", "simulate", "--out", "")
    assert line.endswith("--out is empty; give a file name")


def test_status_puts_an_unreachable_device_on_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    # Nothing listens on 127.3.7.9 (loopback, never used by the emulators).
    assert main(["status", "--ur-host", "127.3.7.9", "--zaber", "", "--timeout", "0.5"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "NOT CONNECTED" in captured.err
