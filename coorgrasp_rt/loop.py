"""The control loop: controller at the control rate, linear interpolation to the servo rate.

The clock is injected (lockstep simulated time or wall time), so the same loop drives simulated
and real devices. Hardware gets one write per servo tick; simulated devices (`StagedServo`) get a
period's interpolated targets at once and apply them tick by tick as physics steps, which gives the
same run bit for bit at a fraction of the Python cost (`LoopConfig.stage_servo = False` turns it off).
Any device fault, safety violation or timeout ends the run in a safe hold (arm
stopped, hand holding its command) and is recorded; the log keeps everything up to it.
"""

from __future__ import annotations

import math
import time as wall
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from coorgrasp_rt.controller import Controller, grasp_outcome
from coorgrasp_rt.guiding import ServoSegment
from coorgrasp_rt.interfaces import ArmDevice, Clock, HandDevice, Recorder, StagedServo, TactileDevice
from coorgrasp_rt.outcome import GraspOutcome
from coorgrasp_rt.safety import SafetyLimits, SafetyViolation, check_command
from coorgrasp_rt.types import ContactState, FloatArray, JointCommand, JointLimits, JointState, Observation, Phase


@dataclass(frozen=True)
class LoopConfig:
    """Rates [Hz] and the longest run [s] before the loop gives up with a timeout fault."""

    control_rate_hz: float = 10.0
    servo_rate_hz: float = 500.0
    state_log_rate_hz: float = 100.0
    max_duration_s: float = 30.0
    stage_servo: bool = True  # simulated devices get a period's servo targets at once (False: a write per tick)

    def __post_init__(self) -> None:
        if not (0 < self.control_rate_hz <= self.servo_rate_hz):
            raise ValueError("need 0 < control rate ≤ servo rate")
        if not (math.isfinite(self.max_duration_s) and self.max_duration_s > 0):
            raise ValueError("max_duration_s must be positive")


@dataclass
class LoopOutcome:
    """How a run ended: the last phase, a fault message if any, and per-step timing [ms]."""

    final_phase: Phase
    steps: int
    fault: str | None = None
    step_ms: list[float] = field(default_factory=list)
    phase_start: dict[str, float] = field(default_factory=dict)
    deadline_misses: int = 0
    record_ms: list[float] = field(default_factory=list)  # per control period: time spent handing records to the log
    grasp: GraspOutcome | None = None  # held / slipped / dropped, told from touch (None: never lifted)


def contact_message(contact: ContactState) -> dict:
    return {
        "link": contact.link,
        "sensor": contact.sensor,
        "position": contact.position.tolist(),
        "frame": contact.frame.tolist(),
        "force": contact.force.tolist(),
    }


def state_message(state: JointState) -> dict:
    return {
        "names": list(state.names),
        "position": state.position.tolist(),
        "velocity": state.velocity.tolist(),
        "effort": state.effort.tolist(),
    }


class _TimedRecorder:
    """The loop's recorder, with the time its `record` calls take summed until `lap()`: what logging (file and
    live server) costs the control thread each period, reported beside the deadline misses."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder
        self.spent_s = 0.0

    def record(self, topic: str, time: float, message: dict) -> None:
        started = wall.perf_counter()
        try:
            self.recorder.record(topic, time, message)
        finally:
            self.spent_s += wall.perf_counter() - started

    def lap(self) -> float:
        """Milliseconds spent since the last lap."""
        spent, self.spent_s = self.spent_s, 0.0
        return spent * 1e3


class ControlLoop:
    """Runs one grasp: observe → controller → checked command → servo interpolation, until DONE."""

    def __init__(
        self,
        arm: ArmDevice | None,
        hand: HandDevice,
        tactile: TactileDevice,
        clock: Clock,
        controller: Controller,
        limits: JointLimits,
        recorder: Recorder,
        config: LoopConfig | None = None,
        safety: SafetyLimits | None = None,
        realtime: bool = False,
    ) -> None:
        self.arm = arm
        self.hand = hand
        self.tactile = tactile
        self.clock = clock
        self.controller = controller
        self.limits = limits
        self.recorder = _TimedRecorder(recorder)
        self.config = config or LoopConfig()
        self.safety = safety or SafetyLimits()
        self.realtime = realtime
        self.n_arm = len(limits.arm_names)
        self.arm_names = limits.arm_names
        self.hand_names = limits.hand_names
        if tuple(limits.names[: self.n_arm]) != tuple(self.arm_names):
            raise ValueError("JointLimits must list the arm joints first")

    def _devices(self) -> list:
        return [d for d in (self.arm, self.hand, self.tactile) if d is not None]

    def _observe(self, time: float) -> Observation:
        arm_state = self.arm.read(time) if self.arm is not None else None
        hand_state = self.hand.read(time)
        contacts = tuple(self.tactile.read(time))
        return Observation(time=time, arm=arm_state, hand=hand_state, contacts=contacts)

    def _write(self, time: float, q: FloatArray) -> None:
        if self.arm is not None:
            self.arm.write(time, JointCommand(time, self.arm_names, q[: self.n_arm]))
        self.hand.write(time, JointCommand(time, self.hand_names, q[self.n_arm :]))

    def _stage(self, times: FloatArray, q: FloatArray) -> None:
        if self.arm is not None:
            self.arm.stage(times, q[:, : self.n_arm])
        self.hand.stage(times, q[:, self.n_arm :])

    def _record_state(self, time: float, arm: JointState | None, hand: JointState) -> None:
        if arm is not None:
            self.recorder.record("/arm/state", time, state_message(arm))
        self.recorder.record("/hand/state", time, state_message(hand))

    def _hold(self, time: float) -> None:
        for device in (self.arm, self.hand):
            if device is None:
                continue
            try:
                device.hold(time)
            except Exception as exc:  # a dead link cannot hold; the device's own watchdog must
                self.recorder.record(
                    "/loop/event", time, {"event": "hold_failed", "device": device.name, "error": str(exc)}
                )

    def run(
        self,
        on_configured: Callable[[], None] | None = None,
        on_activated: Callable[[], None] | None = None,
    ) -> LoopOutcome:
        """Configure, activate, control until DONE or a fault, then deactivate and close every device.

        `on_configured` runs once all devices may read (e.g. sensor zeroing, a confirmation prompt),
        `on_activated` once they may command (e.g. a slow move to the start pose); an exception from
        either ends the run like any fault.
        """
        cfg = self.config
        control_dt = 1.0 / cfg.control_rate_hz
        servo_dt = 1.0 / cfg.servo_rate_hz
        ticks = max(1, round(control_dt / servo_dt))
        log_dt = 1.0 / cfg.state_log_rate_hz
        # Simulated devices take each period's servo targets at once (`StagedServo`); hardware gets a write per tick.
        commanded = [d for d in (self.arm, self.hand) if d is not None]
        staged = cfg.stage_servo and all(isinstance(d, StagedServo) for d in commanded)
        outcome = LoopOutcome(final_phase=Phase.APPROACH, steps=0)
        try:
            for device in self._devices():
                device.configure()
            if on_configured is not None:
                on_configured()
            for device in self._devices():
                device.activate()
            if on_activated is not None:
                on_activated()
            t0 = self.clock.now()
            time = t0
            observation = self._observe(time)
            q_cmd = np.concatenate(
                [observation.arm.position if observation.arm is not None else np.zeros(0), observation.hand.position]
            )
            self.controller.reset(observation, q_cmd)
            next_log = time
            while True:
                observation = self._observe(time)
                if time >= next_log - 1e-9:  # the state just read is the one to log: no second read
                    self._record_state(time, observation.arm, observation.hand)
                    next_log = max(next_log + log_dt, time + 0.5 * log_dt)
                started = wall.perf_counter()
                result = self.controller.step(observation)
                elapsed_ms = (wall.perf_counter() - started) * 1e3
                outcome.step_ms.append(elapsed_ms)
                outcome.steps += 1
                if result.phase.value not in outcome.phase_start:
                    outcome.phase_start[result.phase.value] = time - t0
                outcome.final_phase = result.phase
                self.recorder.record(
                    "/controller/step",
                    time,
                    {
                        "phase": result.phase.value,
                        "step_ms": elapsed_ms,
                        "q_d": np.asarray(result.command).tolist(),
                        **result.info,
                    },
                )
                self.recorder.record(
                    "/contacts", time, {"contacts": [contact_message(c) for c in observation.contacts]}
                )
                if result.phase is Phase.DONE:
                    break
                q_next = check_command(np.asarray(result.command, dtype=float), q_cmd, self.limits, self.safety)
                segment = ServoSegment(q_cmd, q_next, time, time + control_dt)
                if staged:  # tick k ends at time + k·servo_dt (the same floats as the per-tick sum below)
                    tick_times = time + servo_dt * np.arange(1, ticks + 1)
                    self._stage(tick_times, segment.at_times(tick_times))
                for k in range(1, ticks + 1):
                    tick_time = time + k * servo_dt
                    # between control steps the state is read only for the log; the last tick's state is
                    # the next observation's (read and logged there)
                    log_here = k < ticks and tick_time >= next_log - 1e-9
                    if not staged:
                        self._write(tick_time, segment.at(tick_time))
                    elif not log_here and k < ticks:
                        continue  # staged: physics runs on to the next tick that logs, or the period's end
                    self.clock.sleep_until(tick_time)
                    if log_here:
                        arm_state = self.arm.read(tick_time) if self.arm is not None else None
                        self._record_state(tick_time, arm_state, self.hand.read(tick_time))
                        next_log = max(next_log + log_dt, tick_time + 0.5 * log_dt)
                q_cmd = q_next
                outcome.record_ms.append(self.recorder.lap())
                deadline = time + control_dt
                time = deadline
                if self.realtime:
                    late = self.clock.now() - deadline
                    if late > 0.5 * control_dt:
                        # Overrun: count it and start the next period now, as ros2_control does, instead of
                        # running the lost periods back to back (one stall would then count as many misses
                        # and send a burst of commands).
                        outcome.deadline_misses += 1
                        self.recorder.record(
                            "/loop/event", deadline, {"event": "deadline_miss", "late_ms": round(late * 1e3, 3)}
                        )
                        time = self.clock.now()
                        next_log = min(next_log, time)
                if time - t0 > cfg.max_duration_s:
                    raise TimeoutError(f"run exceeded {cfg.max_duration_s:.1f} s in phase {result.phase.value}")
        except (SafetyViolation, TimeoutError, RuntimeError, ValueError, OSError, KeyboardInterrupt) as exc:
            if isinstance(exc, KeyboardInterrupt):
                outcome.fault = "interrupted by the user"
            else:
                outcome.fault = f"{type(exc).__name__}: {exc}"
            outcome.final_phase = Phase.FAULT
            self.recorder.record("/loop/fault", self.clock.now(), {"fault": outcome.fault})
            self._hold(self.clock.now())
        finally:
            for device in self._devices():
                for action in (device.deactivate, device.close):
                    try:
                        action()
                    except Exception as exc:  # e.g. deactivate on a device that never activated
                        self.recorder.record(
                            "/loop/event",
                            self.clock.now(),
                            {"event": "shutdown", "device": device.name, "error": str(exc)},
                        )
        outcome.grasp = grasp_outcome(self.controller)
        if outcome.grasp is not None:
            self.recorder.record("/controller/outcome", self.clock.now(), outcome.grasp.to_json())
        return outcome
