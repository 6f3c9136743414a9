"""Closed-loop fine positioning of the stage end point on tracker feedback.

The system of the paper's introduction: the arm goes near a target point, the laser
tracker measures where the end point is, the remaining error is mapped from the base frame
into the stage axes (through the flange orientation and the stage squareness) and the
stage corrects it; repeat until the error is within a tolerance, or stop and say why
(travel exhausted, noise floor, no progress, iteration limit).

``run_fine_positioning`` is the loop itself, over any ``Backend`` and ``Tracker``; the
command line (``augur finepos``) and the dashboard's Next steps panel both run it. The
decisions are ``kinematics.fine_positioning``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.base import Backend, BackendError, MachineState, MotionReporting
from hardware.tracker import Tracker
from kinematics.fine_positioning import (
    FineStep,
    decide,
    noise_floor_m,
    stage_axes_base,
    stage_for_target,
    travel_violation,
)
from kinematics.model import AugmentedRobot
from kinematics.registration import RigidTransform

# Stage X-LSM050A repeatability 3 um (paper 2.2), read as a standard deviation per axis.
DEFAULT_STAGE_REPEATABILITY_M = 3e-6
SETTLE_TIMEOUT_S = 60.0
_POLL_S = 0.01

StepCallback = Callable[[FineStep], None]


@dataclass(frozen=True)
class FinePositioningRun:
    """The outcome of a closed-loop run.

    Attributes:
        target_base_m: Shape (3,), the target in the DH base frame (m).
        joints_rad: Shape (6,), the approach joints held during the loop (rad).
        steps: Every measurement, the first right after the approach.
        reason: One of ``kinematics.fine_positioning.STOP_REASONS`` or ``"stopped"``.
        message: The reason in a sentence.
        tolerance_m: The wanted error (m).
        noise_floor_m: The 95 % radius the loop cannot resolve (m).
        tracker_u_m: Per-coordinate standard uncertainty of one reading (m).
        elapsed_s: Wall time of the run (s).
    """

    target_base_m: NDArray[np.float64]
    joints_rad: NDArray[np.float64]
    steps: tuple[FineStep, ...]
    reason: str
    message: str
    tolerance_m: float
    noise_floor_m: float
    tracker_u_m: float
    elapsed_s: float

    @property
    def converged(self) -> bool:
        """Return True when the loop reached its tolerance."""
        return self.reason == "converged"

    @property
    def final_error_m(self) -> float:
        """Return the last measured error length (m)."""
        return self.steps[-1].error_norm_m if self.steps else math.inf


def wait_until_settled(
    backend: Backend,
    joints_rad: NDArray[np.float64],
    stage_m: NDArray[np.float64],
    *,
    timeout_s: float = SETTLE_TIMEOUT_S,
    stop: threading.Event | None = None,
) -> None:
    """Block until the machine has reached a commanded pose and stands still.

    Call it right after the move is sent. A :class:`hardware.base.MotionReporting`
    backend (the simulation) is asked directly. Otherwise the readings must be near the
    target (1e-3 rad, 0.2 mm: loose, since a stage's reading differs from its command by
    its accuracy error) and unchanged over three new readings of each device taken after
    the call (1e-4 rad, 0.5 um: above encoder noise, below any motion).

    Raises:
        BackendError: Not settled within ``timeout_s``, or a device lost.
    """
    deadline = time.monotonic() + timeout_s
    stillness = _Stillness(joints_rad, stage_m, time.monotonic())
    while True:
        if stop is not None and stop.is_set():
            return
        if time.monotonic() > deadline:
            raise BackendError(f"{backend.name}: the move did not finish within {timeout_s:g} s")
        if isinstance(backend, MotionReporting):
            if not backend.is_moving():
                return
        elif stillness.settled(backend.state(), backend.name):
            return
        time.sleep(_POLL_S)


class _Stillness:
    """Whether a live machine stands at a commanded pose, from its successive readings.

    Only readings taken after the move was sent count, each device's newer than the one
    before: a device is read at its own rate (the Zaber stages every 50 ms, slower on a
    loaded machine), and the same reading seen at three polls 10 ms apart, or a reading
    from before the command, looked like a machine at rest before a small stage move
    (within the 0.2 mm of "near") had begun; the loop then measured the old position.
    """

    def __init__(self, joints_rad: NDArray[np.float64], stage_m: NDArray[np.float64], since: float):
        self.joints_rad, self.stage_m = joints_rad, stage_m
        self.times = (since, since)
        self.previous: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.still = 0

    def settled(self, state: MachineState, name: str) -> bool:
        """Take ``state`` in; return True once three new readings in a row were unchanged."""
        if state.joints_rad is None or state.stage_m is None:
            raise BackendError(f"{name}: lost the joint or stage reading")
        times = (state.joints_time_s, state.stage_time_s)
        if not all(t is not None and t > last for t, last in zip(times, self.times, strict=True)):
            return False  # nothing new from one of the devices yet
        self.times = (float(times[0] or 0.0), float(times[1] or 0.0))
        q, s = np.asarray(state.joints_rad), np.asarray(state.stage_m)
        near = np.abs(q - self.joints_rad).max() < 1e-3 and np.abs(s - self.stage_m).max() < 2e-4
        if near and self.previous is not None:
            unchanged = (
                np.abs(q - self.previous[0]).max() < 1e-4
                and np.abs(s - self.previous[1]).max() < 5e-7
            )
            self.still = self.still + 1 if unchanged else 0
        self.previous = (q, s)
        return self.still >= 3


def run_fine_positioning(
    backend: Backend,
    tracker: Tracker,
    robot: AugmentedRobot,
    tracker2base: RigidTransform,
    target_base_m: ArrayLike,
    joints_rad: ArrayLike,
    *,
    tolerance_m: float,
    max_iterations: int = 10,
    readings: int = 10,
    gain: float = 1.0,
    stage_repeatability_m: float = DEFAULT_STAGE_REPEATABILITY_M,
    on_step: StepCallback | None = None,
    stop: threading.Event | None = None,
    settle_timeout_s: float = SETTLE_TIMEOUT_S,
) -> FinePositioningRun:
    """Approach the target with the arm, then correct with the stage on tracker readings.

    Args:
        backend: The machine; must allow motion.
        tracker: The tracker watching the end point.
        robot: The model (its stage mounting and squareness map errors into stage axes).
        tracker2base: The registration mapping tracker readings into the DH base frame.
        target_base_m: Shape (3,), the target in the DH base frame (m).
        joints_rad: Shape (6,), the approach joints (rad), held during the loop.
        tolerance_m: Wanted error length (m), > 0.
        max_iterations: Stage corrections allowed.
        readings: Tracker readings averaged per measurement (10 Hz each).
        gain: Share of the measured error corrected per step, (0, 1].
        stage_repeatability_m: Per-axis stage repeatability (m), for the noise floor.
        on_step: Called with each measurement (e.g. to update a plot).
        stop: Set it to end the run after the current step; the stage stops.
        settle_timeout_s: Longest wait for a move (s).

    Raises:
        ValueError: The target needs stage travel the stage does not have at these joints
            (move the arm closer), or bad arguments.
        MotionNotAllowedError: The backend does not allow motion.
        BackendError: A device failed during the run.
    """
    start = time.monotonic()
    target = np.asarray(target_base_m, dtype=np.float64)
    q = np.asarray(joints_rad, dtype=np.float64)
    if not (math.isfinite(tolerance_m) and tolerance_m > 0.0):
        raise ValueError(f"tolerance must be a positive length, got {tolerance_m} m")
    if not 1 <= readings <= 1000:
        raise ValueError(f"readings per measurement must be in [1, 1000], got {readings}")
    stage = stage_for_target(robot, q, target)
    violation = travel_violation(stage, robot.stage.travel_m)
    if violation is not None:
        raise ValueError(f"the target is out of the stage's reach from these joints: {violation}")
    axes = stage_axes_base(robot, q)
    backend.move_to(q, stage)
    wait_until_settled(backend, q, stage, timeout_s=settle_timeout_s, stop=stop)

    steps: list[FineStep] = []
    floor = math.inf
    u = math.nan
    reason, message = "stopped", "stopped by the operator"
    for iteration in range(max_iterations + 1):
        if stop is not None and stop.is_set():
            backend.stop()
            break
        measured = tracker.measure(readings)
        if iteration == 0:
            u = tracker.standard_uncertainty_m(float(measured.distance_m.mean()))
            floor = noise_floor_m(u, readings, stage_repeatability_m)
        p_base = tracker2base.apply(measured.points_tracker_m.mean(axis=0))
        error = target - p_base
        step = FineStep(iteration, stage.copy(), p_base, error, float(np.linalg.norm(error)))
        steps.append(step)
        if on_step is not None:
            on_step(step)
        decision = decide(
            steps,
            axes,
            robot.stage.travel_m,
            tolerance_m=tolerance_m,
            noise_floor=floor,
            max_iterations=max_iterations,
            gain=gain,
        )
        if decision.reason is not None:
            reason, message = decision.reason, decision.message
            break
        assert decision.next_stage_m is not None
        stage = decision.next_stage_m
        backend.move_to(q, stage)
        wait_until_settled(backend, q, stage, timeout_s=settle_timeout_s, stop=stop)
    return FinePositioningRun(
        target_base_m=target,
        joints_rad=q,
        steps=tuple(steps),
        reason=reason,
        message=message,
        tolerance_m=tolerance_m,
        noise_floor_m=floor,
        tracker_u_m=u,
        elapsed_s=time.monotonic() - start,
    )


def run_document(run: FinePositioningRun) -> dict[str, Any]:
    """Return the JSON of ``augur finepos --json`` (SI units)."""
    return {
        "reason": run.reason,
        "message": run.message,
        "converged": run.converged,
        # None, not inf/nan (invalid JSON), when the run stopped before measuring.
        "final_error_m": run.final_error_m if run.steps else None,
        "tolerance_m": run.tolerance_m,
        "noise_floor_m": run.noise_floor_m if run.steps else None,
        "tracker_u_m": run.tracker_u_m if run.steps else None,
        "corrections": run.steps[-1].iteration if run.steps else 0,
        "target_base_m": run.target_base_m.tolist(),
        "joints_rad": run.joints_rad.tolist(),
        "elapsed_s": run.elapsed_s,
        "steps": [
            {
                "iteration": s.iteration,
                "stage_m": s.stage_m.tolist(),
                "measured_base_m": s.measured_base_m.tolist(),
                "error_base_m": s.error_base_m.tolist(),
                "error_norm_m": s.error_norm_m,
            }
            for s in run.steps
        ],
    }
