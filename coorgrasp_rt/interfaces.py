"""Structural interfaces the control loop talks to: devices and the clock.

They live in the core so the loop can be typed against them without importing the driver layer;
`drivers.base` re-exports them beside the lifecycle machinery every driver uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from coorgrasp_rt.types import ArmState, ContactState, FloatArray, HandState, JointCommand


@runtime_checkable
class Device(Protocol):
    """Lifecycle shared by all devices: configure (connect, may read) → activate (may command)."""

    name: str

    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def close(self) -> None: ...


@runtime_checkable
class ArmDevice(Device, Protocol):
    """A position-controlled arm."""

    joint_names: tuple[str, ...]

    def read(self, time: float) -> ArmState: ...
    def write(self, time: float, command: JointCommand) -> None: ...
    def hold(self, time: float) -> None: ...


@runtime_checkable
class HandDevice(Device, Protocol):
    """A position-controlled (joint PD) multi-fingered hand."""

    joint_names: tuple[str, ...]

    def read(self, time: float) -> HandState: ...
    def write(self, time: float, command: JointCommand) -> None: ...
    def hold(self, time: float) -> None: ...


@runtime_checkable
class StagedServo(Protocol):
    """A simulated joint group that takes a whole control period of servo targets at once.

    `stage(times, positions)` has the same effect as `write` of row k at `times[k]` for every tick: the
    lockstep simulation applies each row before the physics steps of its tick. The loop uses it only when
    every commanded device has it (simulated devices), so hardware keeps one write per servo tick.
    """

    def stage(self, times: FloatArray, positions: FloatArray) -> None: ...


@runtime_checkable
class TactileDevice(Device, Protocol):
    """A source of contact states: tactile sensors, or ground truth in simulation."""

    def read(self, time: float) -> Sequence[ContactState]: ...


@runtime_checkable
class Clock(Protocol):
    """Time source of a control loop: wall time on hardware, simulated time in lockstep."""

    def now(self) -> float: ...
    def sleep_until(self, time: float) -> None: ...


@runtime_checkable
class Recorder(Protocol):
    """Sink for log records: `topic`, time [s] and a JSON-serialisable message."""

    def record(self, topic: str, time: float, message: dict) -> None: ...


class NullRecorder:
    """A recorder that drops everything (benchmarks, tests that do not look at logs)."""

    def record(self, topic: str, time: float, message: dict) -> None:
        return None
