"""Lifting: raise the palm straight up with the arm while the hand command is held.

The palm target moves up at constant speed (height / duration), after a slow start: the first
`slow_height` at `slow_speed`, so that the object's load comes onto the grip over several control
periods instead of one (at 10 Hz the nominal 5 cm/s lifts 5 mm a period, which loaded a 0.4 kg
sphere's contacts to their cone within two periods, too fast for slip control to answer). The paper
does not give its lift's speed; every method here lifts with the same profile. Each control step the arm's increment
comes from damped least squares on the palm Jacobian at the commanded configuration (orientation kept).
"""

from __future__ import annotations

import math

import numpy as np

from coorgrasp_rt.kinematics import RobotKinematics, pose_error
from coorgrasp_rt.types import FloatArray


class PalmLift:
    """Cartesian lift of `height` [m] over `duration` [s], then hold the final command."""

    def __init__(self, kinematics: RobotKinematics, arm_index: np.ndarray, height: float, duration: float) -> None:
        if height < 0 or duration <= 0:
            raise ValueError("lift height must be ≥ 0 and duration > 0")
        self.kinematics = kinematics
        self.arm_index = arm_index
        self.height = height
        self.nominal_duration = duration
        self.slow_height = 0.0
        self.slow_speed = math.inf
        self._start_time: float | None = None
        self._start_position: FloatArray | None = None
        self._start_rotation: FloatArray | None = None
        self.delayed = 0.0  # [s] the lift has waited so far (`delay`)

    def slow_start(self, height: float, speed: float) -> None:
        """Rise the first `height` [m] (at most the whole lift) at `speed` [m/s] (at most the nominal speed)."""
        if not (height >= 0 and speed > 0):
            raise ValueError("slow start: height must be ≥ 0 and speed > 0")
        self.slow_height = min(height, self.height)
        self.slow_speed = min(speed, self.height / self.nominal_duration) if self.height > 0 else speed

    def _phases(self) -> tuple[float, float]:
        """(time of the slow start, time of the rest at the nominal speed) [s]."""
        slow_time = self.slow_height / self.slow_speed if self.slow_height > 0 else 0.0
        rest = self.height - self.slow_height
        rest_time = self.nominal_duration * (rest / self.height) if self.height > 0 else self.nominal_duration
        return slow_time, rest_time

    @property
    def duration(self) -> float:
        """The whole lift's time [s], the slow start included (waits not included)."""
        slow_time, rest_time = self._phases()
        return slow_time + rest_time

    def rise(self, elapsed: float) -> float:
        """Height [m] of the palm target `elapsed` s into the lift."""
        if elapsed <= 0.0:
            return 0.0
        slow_time, rest_time = self._phases()
        if elapsed < slow_time:
            return elapsed * self.slow_speed
        progress = min(max((elapsed - slow_time) / rest_time, 0.0), 1.0) if rest_time > 0 else 1.0
        return self.slow_height + (self.height - self.slow_height) * progress

    def start(self, time: float, q_d: FloatArray) -> None:
        self.kinematics.set_configuration(q_d)
        self._start_time = time
        self._start_position, self._start_rotation = self.kinematics.palm_pose()

    @property
    def started(self) -> bool:
        return self._start_time is not None

    def delay(self, seconds: float) -> None:
        """Shift the rest of the lift `seconds` later: the palm target stays where it is meanwhile."""
        if self._start_time is not None:
            self._start_time += seconds
            self.delayed += seconds

    def finished(self, time: float) -> bool:
        return self._start_time is not None and time - self._start_time >= self.duration

    def step(self, time: float, q_d: FloatArray, horizon: float) -> FloatArray:
        """The command for `time + horizon`: arm joints moved towards the rising palm target."""
        assert self._start_time is not None and self._start_position is not None
        target = self._start_position + np.array([0.0, 0.0, self.rise(time + horizon - self._start_time)])
        q = q_d.copy()
        for _ in range(2):  # two Gauss–Newton refinements keep the straight line tight
            self.kinematics.set_configuration(q)
            position, rotation = self.kinematics.palm_pose()
            error = -pose_error(position, rotation, target, self._start_rotation)
            J = self.kinematics.palm_jacobian()[:, self.arm_index]
            q[self.arm_index] += J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), error)
        return q
