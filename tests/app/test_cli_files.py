"""Files against hostile content and outputs that cannot be written (issue 11, items 13-14)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from app.cli import main
from app.formats.tracker import FileFormatError, read_recording, read_transform
from hardware.config import ConfigError, config_from_mapping

HEADER = "t_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad\n"


def error_of(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """Run ``augur argv``; assert exit 2 and one error line without traceback; return it."""
    try:
        status = main(list(argv))
    except SystemExit as exc:
        status = exc.code
    captured = capsys.readouterr()
    assert status == 2, captured
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    return lines[0]


def recording(tmp_path: Path, rows: list[str], name: str = "rec.csv") -> Path:
    path = tmp_path / name
    path.write_text(HEADER + "".join(row + "\n" for row in rows))
    return path


# --- item 13: one line, exit 2, for every file that is not what it should be -------------------


def test_huge_joint_readings_are_refused_naming_line_and_column(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    rows = [f"{0.002 * i},0,0,0,0,0,0" for i in range(5)]
    rows[3] = "0.006,1.7e308,0,0,0,0,0"
    path = recording(tmp_path, rows)
    line = error_of(capsys, "encoders", "analyze", str(path))
    assert "line 5, column q1_rad: 1.7e+308 is not a joint angle in rad" in line


def test_subnormal_time_steps_are_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = recording(tmp_path, [f"{i * 5e-324!r},0,1e-5,0,0,0,0" for i in range(5)])
    line = error_of(capsys, "encoders", "analyze", str(path))
    assert "line 3, column t_s" in line and "at least 1e-06 s apart" in line


def test_csv_field_over_the_csv_limit(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = recording(tmp_path, ['"' + "1" * (csv.field_size_limit() + 10) + '",0,0,0,0,0,0'])
    line = error_of(capsys, "encoders", "analyze", str(path))
    assert "line 2: not a CSV row (field larger than field limit" in line


def test_endless_input_is_refused_not_read_to_the_end(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("app.formats.tracker.MAX_FILE_BYTES", 1 << 20)
    line = error_of(capsys, "encoders", "analyze", "/dev/zero")
    assert line.endswith("/dev/zero: larger than 1 MiB; not an augur exchange file")


def test_nul_bytes_are_not_text(tmp_path: Path) -> None:
    path = tmp_path / "nul.csv"
    path.write_bytes(b"\x00" * 100)
    with pytest.raises(FileFormatError, match="NUL bytes"):
        read_recording(path)


def test_deeply_nested_transform_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(FileFormatError, match="nested too deeply"):
        read_transform(path)


@pytest.mark.parametrize("bad", ["true", "false", '"1"', "null"])
def test_transform_rotation_must_be_numbers(tmp_path: Path, bad: str) -> None:
    path = tmp_path / "t.json"
    rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    text = json.dumps({"rotation": rotation, "translation_m": [0, 0, 0]})
    path.write_text(text.replace("[1, 0, 0]", f"[{bad}, 0, 0]", 1))
    with pytest.raises(FileFormatError, match=f"{bad} is not a finite number"):
        read_transform(path)


def test_a_true_rotation_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    c, s = math.cos(0.3), math.sin(0.3)
    path.write_text(
        json.dumps({"rotation": [[c, -s, 0], [s, c, 0], [0, 0, 1]], "translation_m": [1, 2, 3]})
    )
    assert read_transform(path).translation_m.tolist() == [1.0, 2.0, 3.0]


def _html_commands(tmp_path: Path) -> list[list[str]]:
    rec = recording(tmp_path, [f"{0.002 * i},{1e-5 * (i % 3)},0,0,0,0,0" for i in range(20)])
    assert main(["tracker", "simulate", "--out", str(tmp_path / "m.csv"), "--count", "30"]) == 0
    assert (
        main(["tracker", "simulate", "--out", str(tmp_path / "m2.csv"), "--count", "2",
              "--write-transform", str(tmp_path / "t.json")])
        == 0
    )  # fmt: skip
    return [
        ["encoders", "analyze", str(rec)],
        ["tracker", "compare", str(tmp_path / "m.csv"), "--transform", str(tmp_path / "t.json"),
         "--method", "linear"],
        ["finepos", "--target-mm", "-600,-200,300", "--max-iterations", "1"],
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("where", "message"),
    [
        ("nodir/x.html", "the folder '{tmp}/nodir' does not exist"),
        ("", "is a folder; give a file name"),
        ("EMPTY", "--html is empty; give a file name"),
        ("exists.html", "exists; pass --force to overwrite it"),
    ],
)
def test_html_outputs_are_checked_before_the_work(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, where: str, message: str
) -> None:
    (tmp_path / "exists.html").write_text("old")
    commands = _html_commands(tmp_path)
    capsys.readouterr()
    target = "" if where == "EMPTY" else str(tmp_path / where)
    for argv in commands:
        line = error_of(capsys, *argv, "--html", target)
        assert message.format(tmp=tmp_path) in line, line
    assert (tmp_path / "exists.html").read_text() == "old"


def test_html_figures_load_plotly_js_from_beside_them(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each --html page (and ``augur map --out``) names one script, the plotly.min.js
    written beside it once: plotly's own bundle, not its CDN, which a lab PC without
    internet cannot reach (the page stayed blank there)."""
    import re

    from plotly.offline import get_plotlyjs

    from hardware.sim import SimulatedBackend

    kwdefaults = SimulatedBackend.__init__.__kwdefaults__  # as in the test below
    monkeypatch.setitem(kwdefaults, "joint_speed_rad_s", 3.0)
    monkeypatch.setitem(kwdefaults, "stage_speed_m_s", 10 * kwdefaults["stage_speed_m_s"])
    commands = [[*argv, "--readings", "1"] if argv[0] == "finepos" else argv
                for argv in _html_commands(tmp_path)]  # fmt: skip
    pages = []
    for i, argv in enumerate(commands):
        pages.append(tmp_path / f"f{i}.html")
        # finepos stops after its one iteration unconverged (exit 1), its plot written.
        assert main([*argv, "--html", str(pages[-1])]) == (1 if argv[0] == "finepos" else 0)
    pages.append(tmp_path / "map.html")
    plane = ["--plane", "z=300", "--extent=-1200,600,-600,600", "--grid", "3"]
    monkeypatch.setattr("app.formats.export._kaleido_pngs", lambda *a, **k: None)
    assert main(["map", *plane, "--out", str(pages[-1])]) == 0
    capsys.readouterr()
    for page in pages:
        scripts = re.findall(r'<script[^>]* src="([^"]+)"', page.read_text(encoding="utf-8"))
        assert scripts == ["plotly.min.js"], (page.name, scripts)
    assert (tmp_path / "plotly.min.js").read_text(encoding="utf-8") == get_plotlyjs()


def test_html_write_failure_is_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hardware.sim import SimulatedBackend

    # finepos must get as far as writing its plot: the simulated arm at 3 rad/s (the UR5's
    # top speed is 3.15) and one tracker reading a step get there in a fraction of the 5 s.
    kwdefaults = SimulatedBackend.__init__.__kwdefaults__
    monkeypatch.setitem(kwdefaults, "joint_speed_rad_s", 3.0)
    monkeypatch.setitem(kwdefaults, "stage_speed_m_s", 10 * kwdefaults["stage_speed_m_s"])
    commands = [[*argv, "--readings", "1"] if argv[0] == "finepos" else argv
                for argv in _html_commands(tmp_path)]  # fmt: skip
    capsys.readouterr()

    def refuse(self: Path, *args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "write_text", refuse)
    for argv in commands:
        assert main([*argv, "--html", str(tmp_path / "f.html")]) == 2
        err = capsys.readouterr().err  # finepos prints its steps on stderr first
        assert "Traceback" not in err
        assert err.strip().splitlines()[-1].endswith("f.html: cannot write: Permission denied")


@pytest.mark.parametrize("host", ["a" * 100_000, "a" * 64 + ".lab", "x." * 130])
def test_overlong_ur_host_is_a_config_error(host: str) -> None:
    with pytest.raises(ConfigError, match="ur.host = .*expected a host name") as exc:
        config_from_mapping({"ur": {"host": host}}, "augur.toml")
    assert len(str(exc.value)) < 200


# --- item 14: a recording is never lost --------------------------------------------------------


def test_record_checks_the_output_before_recording(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("recorded although the output cannot be written")

    monkeypatch.setattr("app.cli.encoders.record_joints", never)
    out = tmp_path / "nodir" / "x.csv"
    line = error_of(capsys, "encoders", "record", "--seconds", "60", "--out", str(out))
    assert f"--out {out}: the folder" in line and "does not exist" in line


def test_readings_are_saved_beside_when_the_output_fails(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import app.cli.encoders as encoders

    real = encoders.write_recording
    out = tmp_path / "x.csv"

    def fails_on_out(path: Path, *args: object, **kwargs: object) -> None:
        if Path(path) == out:
            raise OSError(28, "No space left on device")
        real(path, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(encoders, "write_recording", fails_on_out)
    monkeypatch.chdir(tmp_path)
    argv = ["encoders", "record", "--seconds", "0.3", "--seed", "1", "--out", str(out)]
    assert main(argv) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "No space left on device" in last and "readings are saved in" in last
    saved = Path(last.rsplit("saved in ", 1)[1])
    assert saved.parent == tmp_path and saved.name.startswith("x-rescued-")
    count = int(last.split("; the ")[1].split()[0])
    assert count > 10 and read_recording(saved).t_s.size == count
