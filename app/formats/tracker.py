"""CSV and JSON exchange files of the next-steps tools (format: ``docs/tracker-format.md``).

- Encoder recordings: ``t_s,q1_rad,...,q6_rad``.
- Tracker measurements: ``x_mm,y_mm,z_mm`` in the tracker frame, optional ``id``, ``t_s``.
- Registration pairs: ``x_mm,y_mm,z_mm,q1_deg,...,q6_deg,sx_mm,sy_mm,sz_mm``, optional ``id``.
- Pose lists (where to measure): ``id,q1_deg,...,q6_deg,sx_mm,sy_mm,sz_mm``.
- Tracker-to-base transforms: JSON with ``rotation`` (3 x 3) and ``translation_m``.

Readers are strict: a header naming each column once, every row complete, every number
finite; lines starting with ``#`` and blank lines are skipped. A problem is reported as a
``FileFormatError`` (a ``ValueError``) naming the file, the line, the column and the bad
value. Files hold mm and deg where people read them; what the readers return is SI.
Writers refuse to replace an existing file unless ``force`` is set.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.formats.numbers import parse_decimal
from app.formats.units import DEG_TO_RAD, M_TO_MM, MM_TO_M, RAD_TO_DEG
from kinematics.registration import Registration, RigidTransform

RECORDING_COLUMNS: tuple[str, ...] = ("t_s",) + tuple(f"q{i}_rad" for i in range(1, 7))
POINT_COLUMNS: tuple[str, ...] = ("x_mm", "y_mm", "z_mm")
MEASUREMENT_OPTIONAL: tuple[str, ...] = ("id", "t_s")
PAIR_COLUMNS: tuple[str, ...] = (
    POINT_COLUMNS + tuple(f"q{i}_deg" for i in range(1, 7)) + ("sx_mm", "sy_mm", "sz_mm")
)
PAIR_OPTIONAL: tuple[str, ...] = ("id",)
POSE_COLUMNS: tuple[str, ...] = ("id",) + PAIR_COLUMNS[3:]
TRANSFORM_FORMAT = "augur-tracker-transform/1"
# The largest exchange file read: an hour's recording at the e-Series' 500 Hz is about
# 1.8 million rows of 7 numbers, some 270 MB; anything larger (or endless, like /dev/zero)
# is not one of these files and would only exhaust the memory.
MAX_FILE_BYTES = 512 * 1024 * 1024
# A UR joint turns +-360 deg; a reading beyond (with a rounding margin) is not an angle in rad.
MAX_JOINT_READING_RAD = 2.0 * math.pi * (1.0 + 1e-9)
# The UR streams at most 500 Hz (RTDE on an e-Series); a time step below 1 us is not
# the time of a reading and would make rates and drifts overflow.
MIN_TIME_STEP_S = 1e-6
MAX_JSON_BYTES = 16 * 1024 * 1024  # a transform file is a few hundred bytes
# A laser tracker stands metres from what it measures (the AT960 from 1.5 m up); points
# all within 10 mm of it are metres (or cm) written in an mm column.
MIN_TRACKER_DISTANCE_MM = 10.0


class FileFormatError(ValueError):
    """A malformed exchange file; the message names the file, line, column and value."""


@dataclass(frozen=True)
class Recording:
    """An encoder recording.

    Attributes:
        t_s: Shape (N,), strictly increasing times (s).
        q_rad: Shape (N, 6), joint readings (rad).
    """

    t_s: NDArray[np.float64]
    q_rad: NDArray[np.float64]


@dataclass(frozen=True)
class Measurements:
    """Tracker measurements in the tracker frame.

    Attributes:
        points_tracker_m: Shape (N, 3), in m.
        ids: N point names, or None when the file has no ``id`` column.
        t_s: Shape (N,), times (s), or None when the file has no ``t_s`` column.
        notes: Warnings about implausible values (e.g. metres in an mm column).
    """

    points_tracker_m: NDArray[np.float64]
    ids: tuple[str, ...] | None
    t_s: NDArray[np.float64] | None
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Pairs:
    """Tracker points with the pose at which each was measured.

    Attributes:
        points_tracker_m: Shape (N, 3), tracker-frame points (m).
        inputs: Shape (N, 9), joint angles (rad) then stage displacements (m).
        ids: N point names, or None.
        lines: N line numbers of the rows in the file, for messages.
        notes: Warnings about implausible values (e.g. metres in an mm column).
    """

    points_tracker_m: NDArray[np.float64]
    inputs: NDArray[np.float64]
    ids: tuple[str, ...] | None
    lines: tuple[int, ...] = ()
    notes: tuple[str, ...] = ()


# --- reading ------------------------------------------------------------------------------


def _lines(path: Path, text: str | None = None) -> Iterator[tuple[int, str]]:
    """Yield (line number, stripped line) of the data lines of ``path`` (or of ``text``)."""
    if text is None:
        text = read_text_file(path)
    if "\x00" in text:
        raise FileFormatError(f"{path}: holds NUL bytes; not a text file")
    for number, line in enumerate(text.lstrip("\ufeff").splitlines(), start=1):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            yield number, stripped


def read_text_file(path: Path, limit: int | None = None) -> str:
    """Return the UTF-8 text of ``path``, refusing a file larger than ``limit`` bytes.

    ``limit`` None is :data:`MAX_FILE_BYTES`.

    Reads at most ``limit + 1`` bytes, so an endless input (``/dev/zero``, a pipe that
    never closes its end) is refused instead of filling the memory.
    """
    limit = MAX_FILE_BYTES if limit is None else limit
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise FileFormatError(f"{path}: is a folder, not a file") from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise FileFormatError(
            f"{path}: larger than {limit // 2**20} MiB; not an augur exchange file"
        )
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FileFormatError(
            f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None


def _split(path: Path, number: int, line: str) -> list[str]:
    try:
        return [field.strip() for field in next(csv.reader([line]))]
    except csv.Error as exc:
        raise FileFormatError(f"{path} line {number}: not a CSV row ({exc})") from None


def _read_table(
    path: Path, required: Sequence[str], optional: Sequence[str] = (), text: str | None = None
) -> tuple[dict[str, int], list[tuple[int, list[str]]]]:
    """Return the column index of each name and the data rows with their line numbers."""
    lines = _lines(path, text)
    header = next(lines, None)
    if header is None:
        raise FileFormatError(f"{path}: empty file; expected a header {','.join(required)}")
    header_line, header_text = header
    names = _split(path, header_line, header_text)
    allowed = tuple(required) + tuple(optional)
    index: dict[str, int] = {}
    for position, name in enumerate(names):
        if name in index:
            raise FileFormatError(f"{path} line {header_line}: column {name!r} appears twice")
        if name not in allowed:
            raise FileFormatError(
                f"{path} line {header_line}: unknown column {name!r}; allowed: {', '.join(allowed)}"
            )
        index[name] = position
    missing = [name for name in required if name not in index]
    if missing:
        raise FileFormatError(
            f"{path} line {header_line}: missing column(s) {', '.join(missing)}; "
            f"the header must name {', '.join(required)}"
        )
    rows: list[tuple[int, list[str]]] = []
    for number, text in lines:
        fields = _split(path, number, text)
        if len(fields) != len(names):
            raise FileFormatError(
                f"{path} line {number}: expected {len(names)} fields ({','.join(names)}), "
                f"got {len(fields)}"
            )
        rows.append((number, fields))
    if not rows:
        raise FileFormatError(f"{path}: header but no data rows")
    return index, rows


def _number(path: Path, line: int, column: str, text: str) -> float:
    try:
        return parse_decimal(text)
    except ValueError as exc:
        raise FileFormatError(f"{path} line {line}, column {column}: {exc}") from None


def _numbers(
    path: Path, index: dict[str, int], rows: list[tuple[int, list[str]]], columns: Sequence[str]
) -> NDArray[np.float64]:
    out = np.empty((len(rows), len(columns)))
    for r, (line, fields) in enumerate(rows):
        for c, name in enumerate(columns):
            out[r, c] = _number(path, line, name, fields[index[name]])
    return out


def _check_increasing(
    path: Path, rows: list[tuple[int, list[str]]], t: NDArray[np.float64]
) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise FileFormatError(
            f"{path} line {rows[i][0]}, column t_s: {float(t[i])!r} does not increase on "
            f"the previous row's {float(t[i - 1])!r}"
        )
    small = np.flatnonzero(np.diff(t) < MIN_TIME_STEP_S)
    if small.size:
        i = int(small[0]) + 1
        raise FileFormatError(
            f"{path} line {rows[i][0]}, column t_s: {float(t[i])!r} is only "
            f"{float(t[i] - t[i - 1]):.3g} s after the previous row; readings are at least "
            f"{MIN_TIME_STEP_S:g} s apart (the UR streams at most 500 Hz)"
        )


def _check_joint_readings(
    path: Path, rows: list[tuple[int, list[str]]], q_rad: NDArray[np.float64]
) -> None:
    bad = np.argwhere(np.abs(q_rad) > MAX_JOINT_READING_RAD)
    if bad.size:
        r, j = (int(v) for v in bad[0])
        raise FileFormatError(
            f"{path} line {rows[r][0]}, column q{j + 1}_rad: {float(q_rad[r, j])!r} is not a "
            f"joint angle in rad; a UR joint reads within [-2 pi, 2 pi] = "
            f"[{-2 * math.pi:.6g}, {2 * math.pi:.6g}] rad"
        )


def _ids(
    path: Path, index: dict[str, int], rows: list[tuple[int, list[str]]]
) -> tuple[str, ...] | None:
    if "id" not in index:
        return None
    ids = tuple(fields[index["id"]] for _, fields in rows)
    seen: dict[str, int] = {}
    for (line, _), name in zip(rows, ids, strict=True):
        if not name:
            raise FileFormatError(f"{path} line {line}, column id: empty point id")
        if name in seen:
            raise FileFormatError(
                f"{path} line {line}, column id: {name!r} already used on line {seen[name]}"
            )
        seen[name] = line
    return ids


def _unit_notes(path: Path, points_mm: NDArray[np.float64]) -> tuple[str, ...]:
    """Return a warning when tracker points in mm are too close to the tracker to be mm."""
    farthest = float(np.linalg.norm(points_mm, axis=1).max())
    if farthest < MIN_TRACKER_DISTANCE_MM:
        return (
            f"{path}: every point is within {farthest:.3g} mm of the tracker; a tracker "
            "measures from metres away: are the x_mm,y_mm,z_mm columns in metres?",
        )
    return ()


def read_recording(path: str | Path, text: str | None = None) -> Recording:
    """Read an encoder recording ``t_s,q1_rad,...,q6_rad`` (at least 3 rows, t increasing).

    Args:
        path: The file, or only its name for messages when ``text`` is given.
        text: The file's content, or None to read ``path``.
    """
    p = Path(path)
    index, rows = _read_table(p, RECORDING_COLUMNS, (), text)
    values = _numbers(p, index, rows, RECORDING_COLUMNS)
    if len(rows) < 3:
        raise FileFormatError(f"{p}: {len(rows)} readings; a recording needs at least 3")
    _check_increasing(p, rows, values[:, 0])
    _check_joint_readings(p, rows, values[:, 1:])
    return Recording(t_s=values[:, 0], q_rad=values[:, 1:])


def read_measurements(path: str | Path, text: str | None = None) -> Measurements:
    """Read tracker measurements ``x_mm,y_mm,z_mm`` [``id``] [``t_s``] (tracker frame).

    Args:
        path: The file, or only its name for messages when ``text`` is given.
        text: The file's content (e.g. uploaded in the dashboard), or None to read ``path``.
    """
    p = Path(path)
    index, rows = _read_table(p, POINT_COLUMNS, MEASUREMENT_OPTIONAL, text)
    points_mm = _numbers(p, index, rows, POINT_COLUMNS)
    t_s = None
    if "t_s" in index:
        t_s = _numbers(p, index, rows, ("t_s",))[:, 0]
        _check_increasing(p, rows, t_s)
    return Measurements(
        points_tracker_m=points_mm * MM_TO_M,
        ids=_ids(p, index, rows),
        t_s=t_s,
        notes=_unit_notes(p, points_mm),
    )


def read_pairs(path: str | Path, text: str | None = None) -> Pairs:
    """Read registration pairs ``x_mm,y_mm,z_mm,q1_deg..q6_deg,sx_mm,sy_mm,sz_mm`` [``id``].

    Args:
        path: The file, or only its name for messages when ``text`` is given.
        text: The file's content (e.g. uploaded in the dashboard), or None to read ``path``.
    """
    p = Path(path)
    index, rows = _read_table(p, PAIR_COLUMNS, PAIR_OPTIONAL, text)
    values = _numbers(p, index, rows, PAIR_COLUMNS)
    inputs = _pose_inputs(values[:, 3:])
    return Pairs(
        points_tracker_m=values[:, :3] * MM_TO_M,
        inputs=inputs,
        ids=_ids(p, index, rows),
        lines=tuple(line for line, _ in rows),
        notes=_unit_notes(p, values[:, :3]),
    )


def _pose_inputs(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return (N, 9) rad/m from (N, 9) columns q1_deg..q6_deg, sx_mm..sz_mm."""
    return np.concatenate([values[:, :6] * DEG_TO_RAD, values[:, 6:] * MM_TO_M], axis=1)


def read_poses(path: str | Path, text: str | None = None) -> tuple[NDArray[np.float64], Pairs]:
    """Read a pose list ``id,q1_deg..q6_deg,sx_mm..sz_mm``; return poses (N, 9) and rows.

    The second value is a ``Pairs`` without points (shape (N, 0)) carrying the ids and
    line numbers, for messages.
    """
    p = Path(path)
    index, rows = _read_table(p, POSE_COLUMNS, (), text)
    poses = _pose_inputs(_numbers(p, index, rows, POSE_COLUMNS[1:]))
    ids = _ids(p, index, rows)
    rows_info = Pairs(np.empty((len(rows), 0)), poses, ids, tuple(line for line, _ in rows))
    return poses, rows_info


def _load_json(p: Path, text: str | None) -> object:
    """Return the parsed JSON of ``p`` (or of ``text``); a bad file is a FileFormatError."""
    return _json_document(p, read_text_file(p, MAX_JSON_BYTES) if text is None else text)


def _transform_arrays(p: Path, data: object) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (rotation (3, 3), translation (3,)) of a transform document, shapes checked."""
    if not isinstance(data, dict):
        raise FileFormatError(f"{p}: expected a JSON object with rotation and translation_m")
    for key in ("rotation", "translation_m"):
        if key not in data:
            raise FileFormatError(f"{p}: missing key {key!r}")
    rotation = np.array(
        [_json_numbers(p, "rotation", row, 3) for row in _json_list(p, "rotation", data, 3)]
    )
    translation = np.array(_json_numbers(p, "translation_m", data["translation_m"], 3))
    return rotation, translation


def read_transform(path: str | Path, text: str | None = None) -> RigidTransform:
    """Read a tracker-to-base transform JSON (``rotation`` 3 x 3, ``translation_m`` 3).

    Args:
        path: The file, or only its name for messages when ``text`` is given.
        text: The file's content, or None to read ``path``.
    """
    p = Path(path)
    rotation, translation = _transform_arrays(p, _load_json(p, text))
    try:
        return RigidTransform(rotation, translation)
    except ValueError as exc:
        raise FileFormatError(f"{p}: {exc}") from None


def _json_document(path: Path, text: str) -> Any:
    """Return the parsed JSON ``text`` of ``path``, or a FileFormatError naming the place."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(
            f"{path} line {exc.lineno}, column {exc.colno}: not valid JSON ({exc.msg})"
        ) from None
    except RecursionError:
        raise FileFormatError(f"{path}: JSON nested too deeply; not a transform file") from None


def _json_list(path: Path, key: str, data: dict[str, Any], count: int) -> list[Any]:
    value = data[key]
    if not isinstance(value, list) or len(value) != count:
        raise FileFormatError(f"{path}: {key} must be {count} rows of {count} numbers")
    return value


def _json_numbers(path: Path, key: str, value: Any, count: int) -> list[float]:
    """Return ``value`` as ``count`` finite numbers; true/false and strings are refused."""
    what = f"{path}: {key} must be {'3 rows of ' if key == 'rotation' else ''}{count} numbers"
    if not isinstance(value, list) or len(value) != count:
        raise FileFormatError(f"{what}, got {value!r:.60}")
    for v in value:
        # JSON true/false arrive as bool, a subclass of int: not a number here.
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FileFormatError(f"{what}; {json.dumps(v)[:40]} is not a finite number")
    return [float(v) for v in value]


# --- writing ------------------------------------------------------------------------------


def _open_new(path: Path, force: bool) -> io.TextIOWrapper:
    """Open ``path`` for writing; without ``force``, refuse to replace an existing file."""
    try:
        return open(path, "w" if force else "x", encoding="utf-8", newline="")  # noqa: SIM115
    except FileExistsError:
        raise FileFormatError(f"{path} exists; pass --force to overwrite it") from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot write: {exc}") from None


def _fmt(value: float) -> str:
    # repr is the shortest text that reads back to the same float.
    return repr(float(value))


def write_recording(
    path: str | Path, t_s: ArrayLike, q_rad: ArrayLike, *, force: bool = False
) -> None:
    """Write an encoder recording; ``t_s`` (N,) in s, ``q_rad`` (N, 6) in rad."""
    t = np.asarray(t_s, dtype=np.float64)
    q = np.asarray(q_rad, dtype=np.float64)
    if t.ndim != 1 or q.shape != (t.size, 6):
        raise ValueError(f"need t_s (N,) and q_rad (N, 6), got {t.shape} and {q.shape}")
    with _open_new(Path(path), force) as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(RECORDING_COLUMNS)
        for ti, qi in zip(t, q, strict=True):
            writer.writerow([_fmt(ti), *(_fmt(v) for v in qi)])


def write_measurements(
    path: str | Path,
    points_tracker_m: ArrayLike,
    *,
    ids: Sequence[str] | None = None,
    t_s: ArrayLike | None = None,
    force: bool = False,
) -> None:
    """Write tracker measurements (N, 3) m as ``x_mm,y_mm,z_mm`` with optional ``id``, ``t_s``."""
    pts = np.asarray(points_tracker_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    n = pts.shape[0]
    times = None if t_s is None else np.asarray(t_s, dtype=np.float64)
    if times is not None and times.shape != (n,):
        raise ValueError(f"t_s must have shape ({n},), got {times.shape}")
    if ids is not None and len(ids) != n:
        raise ValueError(f"ids must have {n} entries, got {len(ids)}")
    header = (["id"] if ids is not None else []) + list(POINT_COLUMNS)
    header += ["t_s"] if times is not None else []
    with _open_new(Path(path), force) as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        for i in range(n):
            row = [ids[i]] if ids is not None else []
            row += [_fmt(v * M_TO_MM) for v in pts[i]]
            row += [_fmt(times[i])] if times is not None else []
            writer.writerow(row)


def write_pairs(
    path: str | Path,
    points_tracker_m: ArrayLike,
    inputs: ArrayLike,
    *,
    ids: Sequence[str] | None = None,
    force: bool = False,
) -> None:
    """Write registration pairs: points (N, 3) m and inputs (N, 9) rad/m, in mm and deg."""
    pts = np.asarray(points_tracker_m, dtype=np.float64)
    x = np.asarray(inputs, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or x.shape != (pts.shape[0], 9):
        raise ValueError(f"need points (N, 3) and inputs (N, 9), got {pts.shape} and {x.shape}")
    if ids is not None and len(ids) != pts.shape[0]:
        raise ValueError(f"ids must have {pts.shape[0]} entries, got {len(ids)}")
    header = (["id"] if ids is not None else []) + list(PAIR_COLUMNS)
    with _open_new(Path(path), force) as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        for i in range(pts.shape[0]):
            row = [ids[i]] if ids is not None else []
            row += [_fmt(v * M_TO_MM) for v in pts[i]]
            row += [_fmt(v * RAD_TO_DEG) for v in x[i, :6]]
            row += [_fmt(v * M_TO_MM) for v in x[i, 6:]]
            writer.writerow(row)


def write_poses(
    path: str | Path, poses: ArrayLike, ids: Sequence[str], *, force: bool = False
) -> None:
    """Write a pose list: poses (N, 9) rad/m as ``id,q1_deg..q6_deg,sx_mm..sz_mm``."""
    x = np.asarray(poses, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 9 or len(ids) != x.shape[0]:
        raise ValueError(f"need poses (N, 9) and N ids, got {x.shape} and {len(ids)}")
    with _open_new(Path(path), force) as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(POSE_COLUMNS)
        for name, row in zip(ids, x, strict=True):
            writer.writerow(
                [
                    name,
                    *(_fmt(v * RAD_TO_DEG) for v in row[:6]),
                    *(_fmt(v * M_TO_MM) for v in row[6:]),
                ]
            )


def transform_document(
    transform: RigidTransform, registration: Registration | None = None, **extra: Any
) -> dict[str, Any]:
    """Return the JSON document of a transform (and its fit, when given)."""
    doc: dict[str, Any] = {
        "format": TRANSFORM_FORMAT,
        "maps": "tracker frame -> DH base frame: p_base = rotation . p_tracker + translation_m",
        "rotation": transform.rotation.tolist(),
        "translation_m": transform.translation_m.tolist(),
    }
    if registration is not None:
        doc["pairs"] = registration.pairs
        doc["rms_residual_m"] = registration.rms_residual_m
        doc["sigma_m"] = registration.sigma_m
        doc["residuals_m"] = registration.residual_norms_m.tolist()
    doc.update(extra)
    return doc


def write_transform(
    path: str | Path,
    transform: RigidTransform,
    registration: Registration | None = None,
    *,
    force: bool = False,
    **extra: Any,
) -> None:
    """Write a tracker-to-base transform JSON (read back by :func:`read_transform`)."""
    with _open_new(Path(path), force) as f:
        json.dump(transform_document(transform, registration, **extra), f, indent=2)
        f.write("\n")
