"""In-process simulated arm, hand and tactile sensor over one `SimWorld`, and the lockstep clock.

The arm and hand are joint-space PD (MuJoCo position actuators with the model's own kp/kv): a
write sets the actuator targets, a read returns measured positions, velocities and actuator
forces; `stage` hands over a whole control period's servo targets at once, which the world applies
tick by tick as it steps (the loop's per-tick writes cost more than the physics they drive). The
tactile device reports MuJoCo's ground-truth contacts. The clock advances physics, so simulated
time runs as fast as the CPU allows while control code sees an ordinary clock.
"""

from __future__ import annotations

import dataclasses
import time as wall
from collections.abc import Callable, Sequence

import numpy as np

from coorgrasp_rt.types import ArmState, ContactState, HandState, JointCommand
from drivers.base import DeviceFault, Lifecycle, LifecycleDevice, LifecycleState
from sim_backends.world import SimWorld

_READ_STATES = (LifecycleState.CONFIGURED, LifecycleState.ACTIVE)


class _SimJointGroup(LifecycleDevice):
    """Shared logic of the simulated arm and hand: a named subset of the world's joints."""

    state_type: type = HandState

    def __init__(self, world: SimWorld, name: str, joint_names: Sequence[str]) -> None:
        self.world = world
        self.name = name
        self.joint_names = tuple(joint_names)
        self.index = np.array([world.joint_names.index(j) for j in self.joint_names])
        # the group's slices of the world's arrays, looked up once (read and write run every servo tick)
        self._qpos_index = world.qpos_index[self.index]
        self._dof_index = world.dof_index[self.index]
        self._lower = world.lower[self.index]
        self._upper = world.upper[self.index]
        self.lifecycle = Lifecycle(name)

    def read(self, time: float):
        self.lifecycle.require(*_READ_STATES)
        w = self.world
        return self.state_type(
            time=time,
            names=self.joint_names,
            position=w.data.qpos[self._qpos_index],
            velocity=w.data.qvel[self._dof_index],
            effort=w.joint_efforts()[self.index],
        )

    def write(self, time: float, command: JointCommand) -> None:
        self.lifecycle.require(LifecycleState.ACTIVE)
        if command.names != self.joint_names:
            raise DeviceFault(self.name, f"command joints {command.names} do not match {self.joint_names}")
        q = np.minimum(np.maximum(command.position, self._lower), self._upper)  # finite (JointCommand checks)
        self.world.set_command(self.index, q)

    def stage(self, times: np.ndarray, positions: np.ndarray) -> None:
        """A control period's servo targets at once, row k from `times[k]` on (the `StagedServo` interface): the
        same clipping and controls as a `write` per tick, without a command object and a call per tick."""
        self.lifecycle.require(LifecycleState.ACTIVE)
        times = np.asarray(times, dtype=float)
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (len(times), len(self.joint_names)):
            raise DeviceFault(
                self.name,
                f"staged targets of shape {positions.shape}, expected ({len(times)}, {len(self.joint_names)})",
            )
        if not (np.isfinite(positions.sum()) and np.isfinite(times.sum())):
            raise DeviceFault(self.name, "staged targets or times are not finite")
        q = np.minimum(np.maximum(positions, self._lower), self._upper)
        self.world.schedule_commands(self.index, times, q)

    def hold(self, time: float) -> None:
        """Keep the present command (hand) or stop where the arm is (arm)."""
        self.lifecycle.require(*_READ_STATES)


class SimArm(_SimJointGroup):
    """The simulated UR5e: PD position servo on each joint."""

    state_type = ArmState

    def hold(self, time: float) -> None:
        super().hold(time)
        self.world.set_command(self.index, self.world.joint_positions()[self.index])


class SimHand(_SimJointGroup):
    """The simulated LEAP hand: joint PD with the model's gains."""

    state_type = HandState


class SimGroundTruthTactile(LifecycleDevice):
    """Contact states straight from MuJoCo: only pad contacts (`pads_only`) or every contact.

    noise_scale > 0 adds the paper's Table IV sensing noise: on each axis of each contact force a
    Gaussian with standard deviation noise_scale × ‖f‖ (seeded by `seed`); positions and frames stay exact.
    """

    def __init__(
        self, world: SimWorld, pads_only: bool = False, name: str = "tactile", noise_scale: float = 0.0, seed: int = 0
    ) -> None:
        if not (np.isfinite(noise_scale) and noise_scale >= 0.0):
            raise ValueError(f"noise_scale must be finite and ≥ 0, got {noise_scale}")
        self.world = world
        self.pads_only = pads_only
        self.name = name
        self.noise_scale = float(noise_scale)
        self._rng = np.random.default_rng(seed)
        self.lifecycle = Lifecycle(name)

    def read(self, time: float) -> list[ContactState]:
        self.lifecycle.require(*_READ_STATES)
        contacts = self.world.contact_states(pads_only=self.pads_only)
        if self.noise_scale == 0.0:
            return contacts
        noisy = []
        for c in contacts:
            sigma = self.noise_scale * float(np.linalg.norm(c.force))
            force = c.force + self._rng.normal(0.0, sigma, 3) if sigma > 0.0 else c.force
            noisy.append(dataclasses.replace(c, force=force))
        return noisy


class LockstepClock:
    """Simulated time: `sleep_until` steps the physics; callbacks run every `period` of sim time."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self._callbacks: list[tuple[float, Callable[[float], None], list[float]]] = []

    def every(self, period: float, callback: Callable[[float], None]) -> None:
        self._callbacks.append((period, callback, [self.world.time]))

    def now(self) -> float:
        return self.world.time

    def sleep_until(self, time: float) -> None:
        world, data = self.world, self.world.data  # one physics step per pass: no attribute chains in here
        dt = world.timestep
        limit = time - 0.5 * dt
        while data.time < limit:
            world.step()
            now = data.time
            for period, callback, last in self._callbacks:
                if now - last[0] >= period - 0.5 * dt:
                    last[0] = now
                    callback(now)


class RealTimeLockstepClock(LockstepClock):
    """A lockstep clock that also keeps simulated time from running ahead of wall time (a dry run to watch live).

    Physics still advances only in `sleep_until`; it then waits until as much wall time has passed since
    the first call as simulated time has, so the control code sees the same clock, only slower.
    """

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world)
        self._origin: tuple[float, float] | None = None  # (sim time, wall time) of the first sleep

    def sleep_until(self, time: float) -> None:
        if self._origin is None:
            self._origin = (self.world.time, wall.monotonic())
        super().sleep_until(time)
        ahead = (self.world.time - self._origin[0]) - (wall.monotonic() - self._origin[1])
        if ahead > 0:
            wall.sleep(ahead)
