"""Staged servo periods: the world applies a period's targets tick by tick exactly as one write per tick would."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coorgrasp_rt.guiding import ServoSegment
from coorgrasp_rt.interfaces import StagedServo
from coorgrasp_rt.types import JointCommand
from drivers.base import DeviceFault
from robot_description.models import ARM_JOINTS, hand_joint_names
from sim_backends.devices import LockstepClock, SimArm, SimHand

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "floating_hands" / "plans"


def _devices(world):
    arm = SimArm(world, "ur5e", ARM_JOINTS)
    hand = SimHand(world, "leap", hand_joint_names())
    for device in (arm, hand):
        device.configure()
        device.activate()
    return arm, hand


def test_segment_at_times_is_at_element_for_element() -> None:
    rng = np.random.default_rng(3)
    start, end = rng.normal(size=7), rng.normal(size=7)
    segment = ServoSegment(start, end, 0.3, 0.4)
    times = 0.3 + 0.002 * np.arange(1, 51)
    rows = segment.at_times(times)
    for row, time in zip(rows, times, strict=True):
        assert np.array_equal(row, segment.at(float(time)))
    assert np.array_equal(ServoSegment(start, end, 1.0, 1.0).at_times(times)[3], end)


@pytest.mark.parametrize("physics_steps_per_tick", [1, 2])
def test_staged_ticks_match_a_write_per_tick(leap_world_factory, physics_steps_per_tick: int) -> None:
    """Same state bit for bit after a period staged at once as after 50 writes, with 1 or 2 physics steps per tick."""
    finals = []
    for staged in (False, True):
        world = leap_world_factory("cylinder")
        world.model.opt.timestep = 0.002 / physics_steps_per_tick
        world.reset(world.model.key("home").qpos[world.qpos_index], (-0.1, 0.5))
        arm, hand = _devices(world)
        assert isinstance(arm, StagedServo) and isinstance(hand, StagedServo)
        clock = LockstepClock(world)
        q0 = world.joint_positions()
        q1 = q0 + np.r_[np.full(6, 0.05), np.full(len(q0) - 6, 0.3)]  # the fingers past their limits: clipped
        t0 = clock.now()
        segment = ServoSegment(q0, q1, t0, t0 + 0.1)
        times = t0 + 0.002 * np.arange(1, 51)
        if staged:
            rows = segment.at_times(times)
            arm.stage(times, rows[:, :6])
            hand.stage(times, rows[:, 6:])
            clock.sleep_until(float(times[24]))  # a stop half way (the loop's state logs) changes nothing
            clock.sleep_until(float(times[-1]))
        else:
            for time in times:
                q = segment.at(float(time))
                arm.write(float(time), JointCommand(float(time), ARM_JOINTS, q[:6]))
                hand.write(float(time), JointCommand(float(time), hand.joint_names, q[6:]))
                clock.sleep_until(float(time))
        finals.append((world.data.qpos.copy(), world.data.ctrl.copy(), world.command(), world.time))
    for a, b in zip(*finals, strict=True):
        assert np.array_equal(a, b)


def test_a_write_cancels_what_was_staged(leap_world_factory) -> None:
    world = leap_world_factory("cylinder")
    world.reset(world.model.key("home").qpos[world.qpos_index], (-0.1, 0.5))
    _, hand = _devices(world)
    clock = LockstepClock(world)
    t0, q = clock.now(), world.joint_positions()
    times = t0 + 0.002 * np.arange(1, 6)
    hand.stage(times, np.repeat(q[None, 6:] + 0.1, 5, axis=0))
    hold = q[6:] - 0.05
    hand.write(t0, JointCommand(t0, hand.joint_names, hold))
    clock.sleep_until(float(times[-1]))
    np.testing.assert_array_equal(world.command()[6:], np.clip(hold, world.lower[6:], world.upper[6:]))


def test_stage_refuses_bad_targets(leap_world_factory) -> None:
    world = leap_world_factory("cylinder")
    world.reset(world.model.key("home").qpos[world.qpos_index], (-0.1, 0.5))
    _, hand = _devices(world)
    times = np.array([0.002, 0.004])
    with pytest.raises(DeviceFault, match="shape"):
        hand.stage(times, np.zeros((2, 3)))
    bad = np.zeros((2, len(hand.joint_names)))
    bad[1, 2] = np.nan
    with pytest.raises(DeviceFault, match="finite"):
        hand.stage(times, bad)


def _topics(stage_servo: bool, **overrides) -> dict:
    from tools.apps.dryrun import DryRunConfig, prepare_scene, run_grasp
    from tools.logs.mcap_log import MemoryRecorder

    cfg = DryRunConfig(tactile="ideal", log_mode="memory", stage_servo=stage_servo, **overrides)
    recorder = MemoryRecorder()
    run_grasp(cfg, prepare_scene(cfg), recorder)
    return dict(recorder.topics)


@pytest.mark.parametrize(
    "overrides",
    [
        {"hand": "shadow", "plan": EXAMPLES / "shadow-sphere.json", "offset": (0.0, 0.02)},  # tendons, floating base
        {"hand": "leap", "object": "box", "method": "feedback"},  # the UR5e arm
    ],
    ids=["shadow", "leap-ur5e"],
)
def test_a_dry_run_logs_the_same_staged_or_tick_by_tick(overrides: dict) -> None:
    """Every logged message of a whole grasp is identical, but the controller's own timing."""
    per_tick, staged = _topics(False, **overrides), _topics(True, **overrides)
    assert per_tick.keys() == staged.keys()
    for topic in per_tick:
        a, b = per_tick[topic], staged[topic]
        assert len(a) == len(b), topic
        for x, y in zip(a, b, strict=True):
            assert x.time == y.time, topic
            mx, my = x.message, y.message
            if topic == "/controller/step":
                mx, my = ({k: v for k, v in m.items() if not k.endswith("_ms")} for m in (mx, my))
            assert mx == my, topic
