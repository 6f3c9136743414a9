"""Parse a UR controller's factory kinematic calibration from the primary interface.

The primary interface (TCP 30001) streams messages framed as ``int32 length`` (header
included, big-endian) + ``uint8 type``. A ROBOT_STATE message (type 16) carries
sub-packages framed the same way; sub-package type 5, KinematicsInfo, has the payload
``>6I6d6d6d6dI``: checksum[6], DH theta[6], a[6], d[6], alpha[6], calibration_status
(documented as uint8 but sent as uint32), 225 bytes with its header (UR "Client
Interfaces" primary/secondary interface documentation, versions 3.x/5.x).

Pure functions over bytes: no sockets here (the reader is :func:`hardware.ur.read_calibration`).
The calibrated values are valid DH parameters even when d2/d3 are hundreds of metres (a
near-parallel-axes artefact of the DH convention), so magnitudes are not range-checked.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# The UR controller's fixed ports, defined here once for the client (hardware.ur) and the
# emulator (hardware.emulators.ur). UR fixes them (ur_rtde's constructors take no port),
# so only the host is configurable.
RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003
PRIMARY_PORT = 30001

MESSAGE_ROBOT_STATE = 16
SUBPACKAGE_KINEMATICS_INFO = 5
KINEMATICS_INFO_FORMAT = ">6I6d6d6d6dI"
KINEMATICS_INFO_SIZE = 5 + struct.calcsize(KINEMATICS_INFO_FORMAT)  # 225 with header
_HEADER = struct.Struct(">iB")
# A message longer than this is a framing error, not data (ROBOT_STATE is ~1.2 kB).
_MAX_MESSAGE_BYTES = 1 << 20


@dataclass(frozen=True)
class UrCalibration:
    """The controller's calibrated DH parameters of the six joints, SI units.

    Attributes:
        delta_theta: Shape (6,), joint-angle offsets, rad (the nominal DH theta are zero,
            so these are the calibration corrections).
        a: Shape (6,), calibrated DH link lengths a_i, m (full values, not deltas).
        d: Shape (6,), calibrated DH link offsets d_i, m (full values, not deltas).
        alpha: Shape (6,), calibrated DH link twists alpha_i, rad (full values).
        checksums: The six per-joint calibration checksums reported by the controller.
        calibration_status: The controller's calibration status word.
    """

    delta_theta: NDArray[np.float64]
    a: NDArray[np.float64]
    d: NDArray[np.float64]
    alpha: NDArray[np.float64]
    checksums: tuple[int, ...] = ()
    calibration_status: int = 0


class CalibrationParseError(ValueError):
    """The bytes are not a well-formed primary-interface message or KinematicsInfo."""


def parse_kinematics_info(payload: bytes) -> UrCalibration:
    """Decode a KinematicsInfo sub-package payload (without its 5-byte header).

    Raises:
        CalibrationParseError: Wrong length or a non-finite value.
    """
    expected = struct.calcsize(KINEMATICS_INFO_FORMAT)
    if len(payload) != expected:
        raise CalibrationParseError(
            f"KinematicsInfo payload must be {expected} bytes, got {len(payload)}"
        )
    values = struct.unpack(KINEMATICS_INFO_FORMAT, payload)
    checksums = tuple(int(v) for v in values[0:6])
    theta, a, d, alpha = (np.array(values[6 + 6 * i : 12 + 6 * i]) for i in range(4))
    for name, arr in (("theta", theta), ("a", a), ("d", d), ("alpha", alpha)):
        if not np.all(np.isfinite(arr)):
            raise CalibrationParseError(f"KinematicsInfo {name} is not finite: {arr.tolist()}")
    return UrCalibration(theta, a, d, alpha, checksums, int(values[30]))


def encode_kinematics_info(cal: UrCalibration) -> bytes:
    """Return the KinematicsInfo sub-package (with header) for ``cal``; inverse of parsing."""
    checksums = cal.checksums or (0,) * 6
    payload = struct.pack(
        KINEMATICS_INFO_FORMAT,
        *checksums,
        *np.asarray(cal.delta_theta, dtype=float),
        *np.asarray(cal.a, dtype=float),
        *np.asarray(cal.d, dtype=float),
        *np.asarray(cal.alpha, dtype=float),
        cal.calibration_status,
    )
    return _HEADER.pack(KINEMATICS_INFO_SIZE, SUBPACKAGE_KINEMATICS_INFO) + payload


def split_messages(buffer: bytes) -> tuple[list[tuple[int, bytes]], bytes]:
    """Split a byte stream into complete (type, body) messages and the unconsumed rest.

    Raises:
        CalibrationParseError: A length field is impossible (stream out of sync).
    """
    messages = []
    offset = 0
    while len(buffer) - offset >= _HEADER.size:
        length, kind = _HEADER.unpack_from(buffer, offset)
        if not _HEADER.size <= length <= _MAX_MESSAGE_BYTES:
            raise CalibrationParseError(f"primary-interface message length {length} is invalid")
        if len(buffer) - offset < length:
            break
        messages.append((kind, buffer[offset + _HEADER.size : offset + length]))
        offset += length
    return messages, buffer[offset:]


def iter_subpackages(body: bytes) -> Iterator[tuple[int, bytes]]:
    """Yield (type, payload) of each sub-package of a ROBOT_STATE message body.

    Raises:
        CalibrationParseError: A sub-package length runs past the message.
    """
    offset = 0
    while offset < len(body):
        if len(body) - offset < _HEADER.size:
            raise CalibrationParseError("truncated sub-package header in ROBOT_STATE message")
        length, kind = _HEADER.unpack_from(body, offset)
        if length < _HEADER.size or offset + length > len(body):
            raise CalibrationParseError(
                f"sub-package type {kind} length {length} runs past the message "
                f"({len(body) - offset} bytes left)"
            )
        yield kind, body[offset + _HEADER.size : offset + length]
        offset += length


def find_calibration(kind: int, body: bytes) -> UrCalibration | None:
    """Return the calibration in one primary-interface message, None if it has none."""
    if kind != MESSAGE_ROBOT_STATE:
        return None
    for sub_kind, payload in iter_subpackages(body):
        if sub_kind == SUBPACKAGE_KINEMATICS_INFO:
            return parse_kinematics_info(payload)
    return None
