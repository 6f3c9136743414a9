"""A simulated Leica AT960 laser tracker watching the stage end point.

No Python library talks to an AT960 (labs export its measurements as CSV; see
``docs/tracker-format.md``), so in simulation this module supplies the data: readings at
10 Hz (the rate of the paper's setup, section 2.3) of the true end point, expressed in the
tracker's own frame, with per-coordinate Gaussian noise of the standard uncertainty the
AT960's MPE implies at the tracker-to-target distance (``kinematics.tracker_compare``:
``u = (15 um + 6 um/m * d) / sqrt(3)``).

The truth comes from a pose source: for :class:`hardware.sim.SimulatedBackend` its
error-free ``true_pose()``, otherwise the backend's reported state. ``joint_offset_rad``
makes the simulated arm differ from the nominal model by fixed joint-angle errors, as a
real, uncalibrated UR5 does, so that a model-based approach misses the target and the
closed loop has something to correct.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.base import Backend, BackendError, TruePoseSource
from kinematics.chain import build_chain, end_pose
from kinematics.frames import zyx_euler_matrix
from kinematics.inputs import InputModel, sample_deviations
from kinematics.model import AugmentedRobot
from kinematics.parameters import MODEL_NAMES, SI_UNITS, end_position, parameter_vector
from kinematics.registration import RigidTransform
from kinematics.tracker_compare import (
    AT960_MPE_CONSTANT_M,
    AT960_MPE_PER_M,
    tracker_standard_uncertainty_m,
)

AT960_RATE_HZ = 10.0

# A tracker on a tripod about 2.8 m from the robot base (paper, section 2.3), turned to
# face the robot and slightly out of level, so that no axis of the two frames coincides.
DEFAULT_TRACKER2BASE = RigidTransform(
    zyx_euler_matrix(200.0, 0.8, -0.5),
    np.array([2.4, 1.4, 0.3]),
)

PoseSource = Callable[[], tuple[NDArray[np.float64], NDArray[np.float64]]]


@dataclass(frozen=True)
class TrackerReadings:
    """Readings of the tracker.

    Attributes:
        points_tracker_m: Shape (n, 3), measured points in the tracker frame (m).
        t_s: Shape (n,), time of each reading (s; ``time.monotonic()`` in real time,
            a virtual clock otherwise).
        distance_m: Shape (n,), tracker-to-target distance of each reading (m).
    """

    points_tracker_m: NDArray[np.float64]
    t_s: NDArray[np.float64]
    distance_m: NDArray[np.float64]


@runtime_checkable
class Tracker(Protocol):
    """What the closed loop needs of a laser tracker (simulated here; a real one would
    wrap the vendor's interface the same way)."""

    name: str
    rate_hz: float

    def measure(self, count: int = 1) -> TrackerReadings:
        """Return ``count`` consecutive readings in the tracker frame."""
        ...

    def standard_uncertainty_m(self, distance_m: float) -> float:
        """Return the per-coordinate standard uncertainty (m) of a reading at a distance."""
        ...


def backend_pose_source(backend: Backend) -> PoseSource:
    """Return a callable giving the pose (joints rad (6,), stage m (3,)) to observe.

    A :class:`hardware.base.TruePoseSource` (the simulation) gives its error-free pose;
    any other backend its latest reported state.
    """
    if isinstance(backend, TruePoseSource):
        return backend.true_pose

    def reported() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        state = backend.state()
        if state.joints_rad is None or state.stage_m is None:
            raise BackendError(f"{backend.name}: no joint or stage reading for the tracker")
        return np.asarray(state.joints_rad, float), np.asarray(state.stage_m, float)

    return reported


class SimulatedTracker:
    """A simulated AT960 measuring the stage end point in its own frame.

    Args:
        robot: The model used to place the end point (with ``joint_offset_rad`` added).
        pose_source: Callable returning (joints rad (6,), stage m (3,)), the true pose.
        tracker2base: ``p_base = R p_tracker + t``: where the tracker stands.
        rate_hz: Reading rate, Hz (10 in the paper).
        mpe_constant_m: MPE constant term (m), 15e-6 for an AT960.
        mpe_per_m: MPE distance term (m/m), 6e-6 for an AT960.
        noise_scale: Multiplies the noise's standard deviation (1: the MPE-derived ``u``;
            0: exact readings).
        joint_offset_rad: Shape (6,), fixed errors of the simulated arm's joints (rad).
        realtime: Wait for each 1 / rate_hz slot (True) or return at once with
            timestamps on a virtual clock (False, for tests).
        seed: Seed of the noise generator.
    """

    def __init__(
        self,
        robot: AugmentedRobot,
        pose_source: PoseSource,
        tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
        *,
        rate_hz: float = AT960_RATE_HZ,
        mpe_constant_m: float = AT960_MPE_CONSTANT_M,
        mpe_per_m: float = AT960_MPE_PER_M,
        noise_scale: float = 1.0,
        joint_offset_rad: ArrayLike | None = None,
        realtime: bool = True,
        seed: int | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 1000.0):
            raise ValueError(f"tracker rate_hz must be in (0, 1000], got {rate_hz}")
        if not (math.isfinite(noise_scale) and 0.0 <= noise_scale <= 100.0):
            raise ValueError(f"noise_scale must be in [0, 100], got {noise_scale}")
        offset = np.zeros(6) if joint_offset_rad is None else np.asarray(joint_offset_rad, float)
        if offset.shape != (6,) or not np.all(np.abs(offset) <= 0.1):
            raise ValueError(
                f"joint_offset_rad must be 6 angles within +/-0.1 rad, got {offset.tolist()}"
            )
        # Validate the MPE terms once, here, rather than on the first reading.
        tracker_standard_uncertainty_m(0.0, mpe_constant_m, mpe_per_m)
        self.name = "simulated Leica AT960"
        self.robot = robot
        self.tracker2base = tracker2base
        self.rate_hz = float(rate_hz)
        self.mpe_constant_m = float(mpe_constant_m)
        self.mpe_per_m = float(mpe_per_m)
        self.noise_scale = float(noise_scale)
        self.joint_offset_rad = offset
        self.realtime = realtime
        self._pose_source = pose_source
        self._base2tracker = tracker2base.inverse()
        self._chain = build_chain(robot)
        self._data = self._chain.new_data()
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._next_slot_s = time.monotonic()
        self._virtual_s = 0.0

    def standard_uncertainty_m(self, distance_m: float) -> float:
        """Return the per-coordinate standard uncertainty (m) of a reading at a distance (m)."""
        return float(
            tracker_standard_uncertainty_m(distance_m, self.mpe_constant_m, self.mpe_per_m)
        )

    def true_point_tracker_m(self) -> NDArray[np.float64]:
        """Return shape (3,): the error-free end point in the tracker frame (m)."""
        q, s = self._pose_source()
        x = np.concatenate([np.asarray(q, float) + self.joint_offset_rad, np.asarray(s, float)])
        _, p_base = end_pose(self._chain, self._data, x)
        return self._base2tracker.apply(p_base)

    def measure(self, count: int = 1) -> TrackerReadings:
        """Return ``count`` consecutive readings (blocks ``count / rate_hz`` s in real time).

        Raises:
            ValueError: ``count`` below 1 or above 10000.
        """
        if not 1 <= count <= 10_000:
            raise ValueError(f"reading count must be in [1, 10000], got {count}")
        points = np.empty((count, 3))
        times = np.empty(count)
        dist = np.empty(count)
        period = 1.0 / self.rate_hz
        with self._lock:
            for i in range(count):
                if self.realtime:
                    now = time.monotonic()
                    self._next_slot_s = max(self._next_slot_s + period, now)
                    time.sleep(max(0.0, self._next_slot_s - now))
                    times[i] = self._next_slot_s
                else:
                    self._virtual_s += period
                    times[i] = self._virtual_s
                truth = self.true_point_tracker_m()
                dist[i] = float(np.linalg.norm(truth))
                u = self.noise_scale * self.standard_uncertainty_m(dist[i])
                points[i] = truth + self._rng.normal(0.0, u, size=3)
        return TrackerReadings(points, times, dist)


def _noisy_tracker_points(
    p_base: NDArray[np.float64],
    tracker2base: RigidTransform,
    rng: np.random.Generator,
    mpe_constant_m: float,
    mpe_per_m: float,
    noise_scale: float,
) -> TrackerReadings:
    """Return base-frame points (N, 3) as noisy tracker readings at 10 Hz timestamps."""
    if not (math.isfinite(noise_scale) and 0.0 <= noise_scale <= 100.0):
        raise ValueError(f"noise scale must be in [0, 100], got {noise_scale}")
    truth = tracker2base.inverse().apply(p_base)
    dist = np.linalg.norm(truth, axis=1)
    u = noise_scale * tracker_standard_uncertainty_m(dist, mpe_constant_m, mpe_per_m)
    points = truth + rng.standard_normal(truth.shape) * u[:, None]
    return TrackerReadings(points, np.arange(len(points)) / AT960_RATE_HZ, dist)


def simulate_measurements(
    robot: AugmentedRobot,
    inputs: InputModel,
    count: int,
    rng: np.random.Generator,
    tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
    *,
    mpe_constant_m: float = AT960_MPE_CONSTANT_M,
    mpe_per_m: float = AT960_MPE_PER_M,
    noise_scale: float = 1.0,
) -> TrackerReadings:
    """Return ``count`` tracker readings of a machine whose errors follow ``inputs``.

    Each reading is a new approach to the nominal pose: the joint and stage errors are
    drawn from the input model (as the propagation assumes), the end point placed by the
    model, and the tracker's noise added in its own frame. When the model is right, the
    readings are what ``augur tracker compare`` should find consistent with it.

    Args:
        robot: The augmented robot.
        inputs: Nominal pose and input distributions (rad, m).
        count: Number of readings, in [1, 1e6].
        rng: The random generator.
        tracker2base: Where the tracker stands.
        mpe_constant_m: MPE constant term (m).
        mpe_per_m: MPE distance term (m/m).
        noise_scale: Multiplies the tracker noise.
    """
    if not 1 <= count <= 1_000_000:
        raise ValueError(f"count must be in [1, 1000000], got {count}")
    # Imported here, not with the module: batch_full is numba's (about 0.4 s of CPU to
    # import), and the dashboard imports this module at its start for the calibration
    # and the next steps, which simulate readings only when the user asks.
    from kinematics.batch_full import sampled_positions

    truth = sampled_positions(robot, inputs, sample_deviations(inputs, count, rng))
    return _noisy_tracker_points(truth, tracker2base, rng, mpe_constant_m, mpe_per_m, noise_scale)


def simulate_pairs(
    robot: AugmentedRobot,
    inputs: InputModel,
    count: int,
    rng: np.random.Generator,
    tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
    *,
    joint_spread_rad: float = math.radians(20.0),
    mpe_constant_m: float = AT960_MPE_CONSTANT_M,
    mpe_per_m: float = AT960_MPE_PER_M,
    noise_scale: float = 1.0,
) -> tuple[NDArray[np.float64], TrackerReadings]:
    """Return registration poses (count, 9) and the tracker's readings at each.

    Poses scatter about the nominal: joints uniformly within ``joint_spread_rad`` (inside
    the joint limits), stages uniformly over their travel. At each, the machine misses
    the commanded pose by errors drawn from ``inputs`` and the tracker adds its noise, so
    a registration's residuals show both.

    Args:
        robot: The augmented robot.
        inputs: Nominal pose (the centre) and the input distributions.
        count: Number of pairs, in [3, 10000].
        rng: The random generator.
        tracker2base: Where the tracker stands.
        joint_spread_rad: Half-width of the joint scatter (rad), in (0, pi].
        mpe_constant_m: MPE constant term (m).
        mpe_per_m: MPE distance term (m/m).
        noise_scale: Multiplies the tracker noise.
    """
    if not 3 <= count <= 10_000:
        raise ValueError(f"pair count must be in [3, 10000], got {count}")
    if not 0.0 < joint_spread_rad <= math.pi:
        raise ValueError(f"joint_spread_rad must be in (0, pi], got {joint_spread_rad}")
    limits = robot.limits
    low = np.concatenate(
        [np.maximum(inputs.nominal[:6] - joint_spread_rad, limits[:6, 0]), limits[6:, 0]]
    )
    high = np.concatenate(
        [np.minimum(inputs.nominal[:6] + joint_spread_rad, limits[:6, 1]), limits[6:, 1]]
    )
    poses = rng.uniform(low, high, (count, 9))
    from kinematics.batch_full import sampled_positions  # numba's: see simulate_measurements

    truth = sampled_positions(robot, inputs, sample_deviations(inputs, count, rng), poses)
    readings = _noisy_tracker_points(
        truth, tracker2base, rng, mpe_constant_m, mpe_per_m, noise_scale
    )
    return poses, readings


# --- a machine with a true geometry, for calibration ---------------------------------------

# Typical size of the geometric errors of a UR5 against its nominal table (metrology
# notes: the factory calibration moves the tool by 1-2 mm): 1 mm per length, 0.05 deg per
# angle, as standard deviations of the draw.
TRUE_LENGTH_SIGMA_M = 1e-3
TRUE_ANGLE_SIGMA_RAD = math.radians(0.05)


def draw_true_geometry(
    names: tuple[str, ...] | list[str],
    rng: np.random.Generator,
    *,
    length_sigma_m: float = TRUE_LENGTH_SIGMA_M,
    angle_sigma_rad: float = TRUE_ANGLE_SIGMA_RAD,
) -> dict[str, float]:
    """Return name -> a random true deviation (SI) for model parameters (Gaussian).

    Args:
        names: Model parameter names of ``kinematics.parameters`` (lengths in m, angles
            in rad; a scale error is drawn at 1e-4, 100 ppm).
        rng: The random generator.
        length_sigma_m: Standard deviation of each length error (m), >= 0.
        angle_sigma_rad: Standard deviation of each angle error (rad), >= 0.
    """
    for value, what in ((length_sigma_m, "length"), (angle_sigma_rad, "angle")):
        if not (math.isfinite(value) and 0.0 <= value <= 0.1):
            raise ValueError(f"{what} sigma must be in [0, 0.1] (SI), got {value}")
    sigma = {"m": length_sigma_m, "rad": angle_sigma_rad, "1": 1e-4}
    truth: dict[str, float] = {}
    for name in names:
        if name not in MODEL_NAMES or name == "dT":
            raise ValueError(f"{name!r} is not a geometric model parameter")
        truth[name] = float(rng.normal(0.0, sigma[SI_UNITS[name]]))
    return truth


def simulate_calibration_points(
    robot: AugmentedRobot,
    truth: dict[str, float],
    poses: ArrayLike,
    rng: np.random.Generator,
    tracker2base: RigidTransform = DEFAULT_TRACKER2BASE,
    *,
    mpe_constant_m: float = AT960_MPE_CONSTANT_M,
    mpe_per_m: float = AT960_MPE_PER_M,
    noise_scale: float = 1.0,
) -> TrackerReadings:
    """Return the tracker's readings of a machine with true deviations at given poses.

    The end point is placed by ``kinematics.parameters`` with ``truth`` (name -> SI) added
    to the nominal geometry, the poses read exactly (the joint and stage readings are
    what the pairs record), and the tracker adds its noise ``u = MPE(d) / sqrt(3)`` per
    coordinate in its own frame.

    Args:
        robot: The nominal model.
        truth: The machine's true deviations (SI), e.g. from ``draw_true_geometry``.
        poses: Shape (N, 9), joints (rad) and stage (m).
        rng: The random generator.
        tracker2base: Where the tracker stands.
        mpe_constant_m: MPE constant term (m).
        mpe_per_m: MPE distance term (m/m).
        noise_scale: Multiplies the tracker noise.
    """
    x = np.asarray(poses, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 9 or not np.all(np.isfinite(x)):
        raise ValueError(f"poses must be a finite (N, 9) array, got shape {x.shape}")
    vectors = parameter_vector(x[:, :6], x[:, 6:], truth)
    return _noisy_tracker_points(
        end_position(robot, vectors), tracker2base, rng, mpe_constant_m, mpe_per_m, noise_scale
    )
