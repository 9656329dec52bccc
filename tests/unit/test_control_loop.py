"""ControlLoop timing: one stall is one missed deadline (the schedule re-anchors), states are read once."""

from __future__ import annotations

from collections import Counter

import numpy as np

from coorgrasp_rt.controller import StepResult
from coorgrasp_rt.loop import ControlLoop, LoopConfig
from coorgrasp_rt.types import HandState, JointLimits, Phase

NAMES = ("j0", "j1")


class FakeClock:
    """Wall-like time that only advances by sleeping, plus a stall injected into one control step."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, time: float) -> None:
        self.t = max(self.t, time)


class FakeHand:
    name = "hand"
    joint_names = NAMES

    def __init__(self) -> None:
        self.reads = 0
        self.writes = 0

    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def close(self) -> None: ...
    def hold(self, time: float) -> None: ...

    def read(self, time: float) -> HandState:
        self.reads += 1
        return HandState(time, NAMES, np.zeros(2), np.zeros(2), np.zeros(2))

    def write(self, time: float, command: object) -> None:
        self.writes += 1


class NoTactile:
    name = "tactile"

    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def close(self) -> None: ...

    def read(self, time: float) -> list:
        return []


class StallingController:
    """Holds still for `steps` steps; step `stall_at` takes `stall` seconds of (fake) wall time."""

    name = "stalling"

    def __init__(self, clock: FakeClock, steps: int, stall_at: int, stall: float) -> None:
        self.clock, self.steps, self.stall_at, self.stall = clock, steps, stall_at, stall
        self.count = 0

    def reset(self, observation: object, q_d: np.ndarray) -> None:
        self.q = np.array(q_d)

    def step(self, observation: object) -> StepResult:
        self.count += 1
        if self.count == self.stall_at:
            self.clock.t += self.stall
        phase = Phase.DONE if self.count >= self.steps else Phase.APPROACH
        return StepResult(self.q.copy(), phase)


class Recorder:
    def __init__(self) -> None:
        self.topics: Counter[str] = Counter()
        self.events: list[dict] = []

    def record(self, topic: str, time: float, message: dict) -> None:
        self.topics[topic] += 1
        if topic == "/loop/event":
            self.events.append(message)


def _run(stall: float, control_hz: float = 100.0, servo_hz: float = 125.0, log_hz: float = 100.0):
    clock = FakeClock()
    hand = FakeHand()
    recorder = Recorder()
    controller = StallingController(clock, steps=50, stall_at=10, stall=stall)
    limits = JointLimits(NAMES, np.full(2, -1.0), np.full(2, 1.0), ())
    config = LoopConfig(control_rate_hz=control_hz, servo_rate_hz=servo_hz, state_log_rate_hz=log_hz)
    loop = ControlLoop(None, hand, NoTactile(), clock, controller, limits, recorder, config, realtime=True)
    outcome = loop.run()
    return outcome, hand, recorder


def test_one_stall_is_one_missed_deadline_and_the_schedule_moves_on() -> None:
    outcome, hand, recorder = _run(stall=0.2)  # 20 periods lost at 100 Hz
    assert outcome.fault is None and outcome.final_phase is Phase.DONE
    assert outcome.deadline_misses == 1
    assert [e["event"] for e in recorder.events] == ["deadline_miss"]
    assert recorder.events[0]["late_ms"] > 100
    assert hand.writes == outcome.steps - 1  # one servo tick per period, no burst to catch up


def test_no_stall_no_miss() -> None:
    outcome, _, recorder = _run(stall=0.0)
    assert outcome.deadline_misses == 0 and not recorder.events


def test_state_is_read_once_per_period_when_logged_at_the_control_rate() -> None:
    outcome, hand, recorder = _run(stall=0.0)
    # the observation's read is logged; no second read for the log (one extra read before the loop starts)
    assert hand.reads == outcome.steps + 1
    assert recorder.topics["/hand/state"] == outcome.steps


def test_state_log_between_control_steps_keeps_its_rate() -> None:
    outcome, hand, recorder = _run(stall=0.0, control_hz=10.0, servo_hz=500.0, log_hz=100.0)
    assert recorder.topics["/hand/state"] == 10 * (outcome.steps - 1) + 1  # 100 Hz over the run's periods
    assert hand.reads == recorder.topics["/hand/state"] + 1
