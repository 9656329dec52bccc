"""Grasp controllers behind one interface, and the phase sequence shared by all of them.

Every controller turns an `Observation` into the next desired configuration q_d for all joints
(arm first). They differ only in how they traverse the guiding path; lifting and holding after the
grasp are common (`GraspSequence`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from coorgrasp_rt.guiding import GuidingPath
from coorgrasp_rt.kinematics import RobotKinematics
from coorgrasp_rt.lift import PalmLift
from coorgrasp_rt.outcome import GraspOutcome, OutcomeEstimator
from coorgrasp_rt.types import FloatArray, JointLimits, Observation, Phase


@dataclass
class StepResult:
    """What one control step decided: the next q_d, the phase it belongs to, and loggable details."""

    command: FloatArray
    phase: Phase
    info: dict[str, Any] = field(default_factory=dict)


class Controller(Protocol):
    name: str

    def reset(self, observation: Observation, q_d: FloatArray) -> None: ...
    def step(self, observation: Observation) -> StepResult: ...


@dataclass(frozen=True)
class SequenceConfig:
    """Timing of the phases after the grasp: lift height [m] and duration [s] (after a slow start, see
    `coorgrasp_rt.lift`; every method lifts alike, so their phases line up), then the hold [s]."""

    lift_height: float = 0.10
    lift_duration: float = 2.0  # at the nominal speed (0.1 m in 2 s: 5 cm/s); the slow start adds to it
    slow_lift_height: float = 0.01  # [m] the first centimetre …
    slow_lift_speed: float = 0.01  # [m/s] … at 1 cm/s: the grip takes the load over several periods
    hold_duration: float = 1.0
    max_lift_delay: float = 2.0  # [s] the lift may wait in all for the grip to catch up (slip control)


class GraspSequence:
    """Lift-and-hold logic shared by the controllers, driven by the control period."""

    def __init__(
        self, kinematics: RobotKinematics, limits: JointLimits, control_period: float, config: SequenceConfig
    ) -> None:
        arm_index = np.array([limits.index(n) for n in limits.arm_names], dtype=int)
        hand_index = np.array([limits.index(n) for n in limits.hand_names], dtype=int)
        self.lift = PalmLift(kinematics, arm_index, config.lift_height, config.lift_duration)
        self.lift.slow_start(config.slow_lift_height, config.slow_lift_speed)
        self.estimator = OutcomeEstimator(kinematics, hand_index, control_period, lift_height=config.lift_height)
        self.config = config
        self.control_period = control_period
        self.hold_started: float | None = None

    def step(self, time: float, q_d: FloatArray, observation: Observation | None = None) -> StepResult:
        """The lift or hold command for `time`; `observation` (this step's) feeds the outcome estimator."""
        result = self._command(time, q_d)
        if observation is not None:
            self.estimator.update(result.phase, observation, q_d)
        return result

    def _command(self, time: float, q_d: FloatArray) -> StepResult:
        if not self.lift.started:
            self.lift.start(time, q_d)
        if not self.lift.finished(time):
            return StepResult(self.lift.step(time, q_d, self.control_period), Phase.LIFT)
        if self.hold_started is None:
            self.hold_started = time
        if time - self.hold_started >= self.config.hold_duration:
            return StepResult(q_d, Phase.DONE)
        return StepResult(q_d, Phase.HOLD)

    def outcome(self) -> GraspOutcome | None:
        """Held, slipped or dropped, from touch and joints only (None if the lift never started)."""
        return self.estimator.outcome()

    def wait(self, seconds: float) -> bool:
        """Let the lift wait `seconds` (the arm holds still) if it is rising and its delay budget allows."""
        lift = self.lift
        if not lift.started or lift.delayed + seconds > self.config.max_lift_delay + 1e-9:
            return False
        lift.delay(seconds)
        return True


def grasp_outcome(controller: Controller) -> GraspOutcome | None:
    """What `controller` tells of its grasp at the end of a run (None: it has no lift-and-hold sequence)."""
    sequence = getattr(controller, "sequence", None)
    return sequence.outcome() if isinstance(sequence, GraspSequence) else None


class OpenLoopController:
    """Follow the guiding path kinematically (paper baseline 1), then lift."""

    name = "open-loop"

    def __init__(self, path: GuidingPath, sequence: GraspSequence) -> None:
        self.path = path
        self.sequence = sequence
        self.index = 0
        self.q_d = path.start.copy()

    def reset(self, observation: Observation, q_d: FloatArray) -> None:
        self.index = 0
        self.q_d = q_d.copy()

    def step(self, observation: Observation) -> StepResult:
        if self.index < self.path.length - 1:
            self.index += 1
            self.q_d = self.path.waypoint(self.index).copy()
            phase = Phase.APPROACH if self.index <= self.path.grasp_index else Phase.GRASP
            return StepResult(self.q_d, phase, {"waypoint": self.index})
        result = self.sequence.step(observation.time, self.q_d, observation)
        self.q_d = result.command
        return result
