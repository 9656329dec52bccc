"""`coorgrasp deploy`: the full stack on a robot — drivers → tactile → controller → drivers.

The same composition runs against real hardware and against `coorgrasp sim serve`'s emulators
(`dryrun --wire`): only the config's addresses differ. Before anything moves, the config and the
plan are validated, every device is connected and checked, the tactile sensors are zeroed, and a
person confirms (unless `--yes`). The robot is first brought slowly to the plan's start pose.
Any fault, Ctrl-C or SIGTERM ends in a safe hold: the arm stops (servo stop) and the hand holds.
"""

from __future__ import annotations

import json
import signal
import sys
import time as wall
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coorgrasp_rt.controller import GraspSequence, SequenceConfig
from coorgrasp_rt.guiding import GuidingPath
from coorgrasp_rt.kinematics import RobotKinematics
from coorgrasp_rt.loop import ControlLoop, LoopConfig
from coorgrasp_rt.slip import xc330_torque_limit
from coorgrasp_rt.types import GraspPlan, JointCommand, JointLimits, PlanError, loads_plan
from drivers.base import DeviceFault
from drivers.dynamixel.leap_hand import LeapHand
from drivers.tac3d.receiver import Tac3DReceiver
from drivers.ur.arm import UrArm
from robot_description.models import ARM_JOINTS, HAND_PREFIX, HANDS, joint_names, robot_model
from tactile.filtering import FilterConfig
from tactile.pipeline import PipelineConfig, TactilePipeline
from tools.apps import rt_process
from tools.apps.config import ConfigError, DeployConfig, load_config
from tools.apps.controllers import build_controller
from tools.apps.results import TimeStats
from tools.apps.workspace import Workspace, robot_workspace, validate_plan
from tools.logs.mcap_log import McapRecorder

ZERO_FRAMES = 30
START_ARM_SPEED = 0.2  # [rad/s] when moving to the start pose
START_HAND_SPEED = 0.5  # [rad/s]


class WallClock:
    """Monotonic wall time (the Tac3D receiver stamps frames in the same base)."""

    def now(self) -> float:
        return wall.monotonic()

    def sleep_until(self, time: float) -> None:
        remaining = time - wall.monotonic()
        if remaining > 0:
            wall.sleep(remaining)


class ReceiverContactSource:
    """TactileDevice over the Tac3D receiver: watchdog check, frames → pipeline → contacts."""

    def __init__(self, receiver: Tac3DReceiver, pipeline: TactilePipeline, link_poses: Any) -> None:
        self.receiver = receiver
        self.pipeline = pipeline
        self.link_poses = link_poses
        self.name = "tac3d"

    def configure(self) -> None:
        self.receiver.configure()

    def activate(self) -> None:
        self.receiver.activate()

    def deactivate(self) -> None:
        self.receiver.deactivate()

    def close(self) -> None:
        self.receiver.close()

    def read(self, time: float) -> list:
        self.receiver.check(time)
        return self.pipeline.process(self.receiver.drain(), self.link_poses(time), time)


@dataclass
class Stack:
    arm: UrArm
    hand: LeapHand
    tactile: ReceiverContactSource
    limits: JointLimits
    kinematics: RobotKinematics
    joint_stiffness: np.ndarray


def robot_limits(hand: str = "leap") -> JointLimits:
    model = robot_model(hand)
    names = joint_names(hand)
    ids = [model.joint(n).id for n in names]
    return JointLimits(names, model.jnt_range[ids, 0], model.jnt_range[ids, 1], ARM_JOINTS)


def joint_stiffness(cfg: DeployConfig, limits: JointLimits) -> tuple[np.ndarray, str]:
    """K_p per joint: the arm's from the model; the hand's from the calibration file, else config."""
    kp = _model_kp(robot_model(cfg.robot.hand), limits)
    source = "model actuator gains"
    if cfg.kp_file is not None:
        from calibration.kp import load_kp_calibration

        calibrated = load_kp_calibration(cfg.kp_file)
        for name, value in calibrated.items():
            if name in limits.names:
                kp[limits.index(name)] = value
        source = f"calibration {cfg.kp_file}"
    elif cfg.hand_kp is not None:
        kp[len(limits.arm_names) :] = cfg.hand_kp
        source = f"[controller].hand_kp = {cfg.hand_kp}"
    return kp, source


def _model_kp(model: Any, limits: JointLimits) -> np.ndarray:
    kp = np.zeros(len(limits.names))
    for i, name in enumerate(limits.names):
        jid = model.joint(name).id
        actuator = np.flatnonzero(model.actuator_trnid[:, 0] == jid)
        kp[i] = model.actuator_gainprm[actuator[0], 0]
    return kp


def build_stack(cfg: DeployConfig) -> Stack:
    limits = robot_limits(cfg.robot.hand)
    kinematics = RobotKinematics(
        robot_model(cfg.robot.hand), limits.names, HAND_PREFIX + HANDS[cfg.robot.hand].palm_body
    )
    kp, _ = joint_stiffness(cfg, limits)
    arm = UrArm(cfg.ur)
    hand = LeapHand(cfg.leap)
    if not cfg.sensors:
        raise ConfigError(f"{cfg.source}: [[tac3d.sensors]]: at least one sensor mount is needed")
    pipeline = TactilePipeline(list(cfg.sensors), PipelineConfig(filter=FilterConfig()))
    fk = RobotKinematics(robot_model(cfg.robot.hand), limits.names, HAND_PREFIX + HANDS[cfg.robot.hand].palm_body)
    links = sorted({m.link for m in cfg.sensors})
    unknown = [link for link in links if link not in fk.body_names]
    if unknown:
        raise ConfigError(f"{cfg.source}: tac3d.sensors: unknown link {unknown[0]!r} (links are named like leap/if_ds)")

    def link_poses(time: float) -> dict:
        q = np.concatenate([arm.read(time).position, hand.read(time).position])
        fk.set_configuration(q)
        return {link: fk.body_pose(link)[::-1] for link in links}

    tactile = ReceiverContactSource(Tac3DReceiver(cfg.tac3d), pipeline, link_poses)
    return Stack(arm, hand, tactile, limits, kinematics, kp)


def leap_torque_limit(cfg: DeployConfig) -> float:
    """τ_max [N·m] for slip control: what the XC330s give at the current they are capped at (mode 5: the lower of
    Goal Current and Current Limit; the LEAP's default 350 mA ≈ 0.18 N·m). `[controller].joint_torque_limit` wins."""
    return xc330_torque_limit(min(cfg.leap.goal_current_ma, cfg.leap.current_limit_ma))


def load_plan(path: Path, limits: JointLimits, workspace: Workspace) -> GraspPlan:
    """Read the plan and check it against the robot's joints and the world it runs in (`validate_plan`)."""
    try:
        data = loads_plan(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"--plan {path}: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--plan {path}: not valid JSON ({exc})") from exc
    try:
        return validate_plan(data, limits, workspace, None)
    except PlanError as exc:
        raise ConfigError(f"--plan {path}: {exc}") from exc


def move_to(stack: Stack, clock: WallClock, target: np.ndarray, period: float) -> None:
    """Bring the robot to `target` in a straight joint-space line at a gentle speed."""
    now = clock.now()
    q0 = np.concatenate([stack.arm.read(now).position, stack.hand.read(now).position])
    n_arm = len(stack.limits.arm_names)
    speed = np.where(np.arange(len(q0)) < n_arm, START_ARM_SPEED, START_HAND_SPEED)
    duration = max(float(np.max(np.abs(target - q0) / speed)), period)
    steps = int(np.ceil(duration / period))
    for k in range(1, steps + 1):
        q = q0 + (target - q0) * (k / steps)
        t = now + k * period
        stack.arm.write(t, JointCommand(t, stack.arm.joint_names, q[:n_arm]))
        stack.hand.write(t, JointCommand(t, stack.hand.joint_names, q[n_arm:]))
        clock.sleep_until(t)


def confirm(cfg: DeployConfig, plan_path: Path, out: Any = sys.stdout) -> bool:
    print(f"About to move the robot: UR at {cfg.ur.host}:{cfg.ur.rtde_port}, LEAP hand on {cfg.leap.port},", file=out)
    print(f"Tac3D on {cfg.tac3d.host}:{cfg.tac3d.port}; method {cfg.robot.method}; plan {plan_path}.", file=out)
    print("Keep the emergency stop within reach. Type 'move' to start: ", end="", file=out, flush=True)
    try:
        return input().strip().lower() == "move"
    except EOFError:
        return False


class NotConfirmed(RuntimeError):
    """The operator did not confirm: the run stops before anything moves."""


@dataclass(frozen=True)
class DeployResult:
    """How one grasp on the robot ran; `to_json()` is what `coorgrasp deploy --json` prints."""

    method: str
    final_phase: str
    fault: str | None
    phase_start_s: dict[str, float]
    steps: int
    deadline_misses: int
    fallbacks: int
    solve_ms: TimeStats
    rate_hz: float
    log_ms: TimeStats  # per control period, the control thread's time handing records to the log and live server
    device_counters: dict[str, Any]  # what the drivers rode out or dropped (`device_counters`)
    process: dict[str, Any]  # the scheduling the loop ran under (`rt_process.realtime`)
    log: Path
    outcome: str | None = None  # held / slipped / dropped, told from touch and joints (None: never lifted)
    slip_mm: float | None = None  # the estimated slip during lift and hold
    outcome_reason: str | None = None

    @property
    def phase_switch_s(self) -> float | None:
        """When the approach handed over to the grasp (None if it never did)."""
        return self.phase_start_s.get("grasp")

    @property
    def deadline_miss_rate(self) -> float:
        return self.deadline_misses / max(1, self.steps)

    def to_json(self) -> dict[str, Any]:
        """The documented `--json` object: these keys, in this order."""
        return {
            "method": self.method,
            "final_phase": self.final_phase,
            "fault": self.fault,
            "phase_start_s": self.phase_start_s,
            "phase_switch_s": self.phase_switch_s,
            "steps": self.steps,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_rate": self.deadline_miss_rate,
            "fallbacks": self.fallbacks,
            "solve_ms": self.solve_ms.to_json(),
            "rate_hz": self.rate_hz,
            "log_ms": self.log_ms.to_json(),
            "device_counters": self.device_counters,
            "process": self.process,
            "log": str(self.log),
            "outcome": self.outcome,
            "slip_mm": self.slip_mm,
            "outcome_reason": self.outcome_reason,
        }


@dataclass(frozen=True)
class _Prepared:
    """A deploy run before anything moves: the validated config and plan, the connected stack, the controller."""

    cfg: DeployConfig
    limits: JointLimits
    path: GuidingPath
    stack: Stack
    controller: Any


def prepare_deploy(config_path: Path, plan_path: Path) -> _Prepared:
    """Load and check the config and the plan against each other, build the device stack and the controller."""
    cfg = load_config(config_path)
    limits = robot_limits(cfg.robot.hand)
    plan = load_plan(plan_path, limits, robot_workspace(cfg))
    if plan.hand != cfg.robot.hand:
        raise ConfigError(f"--plan {plan_path}: plan field 'hand': {plan.hand!r}, the robot has {cfg.robot.hand!r}")
    stack = build_stack(cfg)
    path = GuidingPath.from_plan(plan, limits, cfg.robot.control_rate_hz)
    sequence = GraspSequence(
        stack.kinematics, limits, 1.0 / cfg.robot.control_rate_hz, SequenceConfig(lift_height=cfg.robot.lift_height)
    )
    controller = build_controller(
        cfg.robot.method, path, sequence, stack.kinematics, limits, HANDS[cfg.robot.hand], stack.joint_stiffness,
        cfg.controller, joint_torque_limit=leap_torque_limit(cfg),
    )  # fmt: skip
    return _Prepared(cfg, limits, path, stack, controller)


def operator_hooks(
    run: _Prepared, clock: WallClock, plan_path: Path, yes: bool, on_start: Callable[[], None] | None
) -> tuple[Callable[[], None], Callable[[], None]]:
    """The loop's two hooks: once configured, zero the sensors and ask the operator; once active, move to the start."""
    cfg, stack = run.cfg, run.stack

    def on_configured() -> None:
        # Zero the sensors while nothing touches them, then let a person confirm.
        stack.tactile.pipeline.start_zeroing(n_frames=ZERO_FRAMES)
        deadline = clock.now() + 5.0
        while stack.tactile.pipeline.zeroing():
            if clock.now() > deadline:
                raise DeviceFault("tac3d", f"zeroing did not get {ZERO_FRAMES} frames from every sensor in 5 s")
            stack.tactile.read(clock.now())
            wall.sleep(0.01)
        if not yes and not confirm(cfg, plan_path):
            raise NotConfirmed("not confirmed by the operator: nothing moved")

    def on_activated() -> None:
        move_to(stack, clock, run.path.start, 1.0 / cfg.robot.servo_rate_hz)
        if on_start is not None:
            on_start()

    return on_configured, on_activated


def run_deploy(
    config_path: Path,
    plan_path: Path,
    yes: bool = False,
    log: Path | None = None,
    on_start: Callable[[], None] | None = None,
    live: str | None = None,
    live_wait_s: float = 0.0,
) -> DeployResult:
    """Run one grasp on the configured robot; returns how it ran (raises ConfigError).

    `live` ("[HOST:]PORT"): a Foxglove WebSocket server streams the log's channels while the robot runs (it never
    holds up the loop); `live_wait_s` > 0 waits that long at most for a viewer before anything is configured.
    """
    run = prepare_deploy(config_path, plan_path)
    cfg, limits, stack, controller = run.cfg, run.limits, run.stack, run.controller
    clock = WallClock()
    log_path = log or Path(cfg.robot.log_dir) / f"deploy-{cfg.robot.method}-{wall.strftime('%Y%m%d-%H%M%S')}.mcap"
    recorder = make_recorder(cfg, limits, log_path, live, live_wait_s)
    recorder.record(
        "/run/config",
        clock.now(),
        {"method": cfg.robot.method, "hand": cfg.robot.hand, "config": str(config_path), "plan": str(plan_path),
         "control_rate_hz": cfg.robot.control_rate_hz, "lift_height_m": cfg.robot.lift_height,
         "kp_source": joint_stiffness(cfg, limits)[1], "joint_names": list(limits.names)},
    )  # fmt: skip
    loop = ControlLoop(
        stack.arm, stack.hand, stack.tactile, clock, controller, limits, recorder,
        LoopConfig(cfg.robot.control_rate_hz, cfg.robot.servo_rate_hz, max_duration_s=cfg.robot.max_duration_s),
        cfg.safety, realtime=True,
    )  # fmt: skip
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        # Entered after setup (what is frozen is never walked by a collection again) and before the devices
        # start their threads (they inherit the priority); see tools.apps.rt_process for the measurements.
        with rt_process.realtime(cfg.robot.gc_freeze, cfg.robot.realtime_priority) as process:
            recorder.record("/run/process", clock.now(), process)
            outcome = loop.run(*operator_hooks(run, clock, plan_path, yes, on_start))
    finally:
        signal.signal(signal.SIGTERM, previous)
        counters = device_counters(stack)
        recorder.record("/devices/counters", clock.now(), counters)
        recorder.close()
    grasp = outcome.grasp
    return DeployResult(
        method=cfg.robot.method,
        final_phase=outcome.final_phase.value,
        fault=outcome.fault,
        phase_start_s=outcome.phase_start,
        steps=outcome.steps,
        deadline_misses=outcome.deadline_misses,
        fallbacks=int(getattr(controller, "failures", 0)),
        solve_ms=TimeStats.of(getattr(controller, "solve_ms", [])),
        rate_hz=cfg.robot.control_rate_hz,
        log_ms=TimeStats.of(outcome.record_ms),
        device_counters=counters,
        process=process,
        log=Path(log_path),
        outcome=None if grasp is None else grasp.outcome,
        slip_mm=None if grasp is None else grasp.slip_mm,
        outcome_reason=None if grasp is None else grasp.reason,
    )


def make_recorder(
    cfg: DeployConfig, limits: JointLimits, log_path: Path, live: str | None, live_wait_s: float
) -> McapRecorder:
    """The run's MCAP log with its Foxglove views (link frames by FK of the measured joints, contacts, forces)."""
    from tools.logs.foxglove_scene import robot_scene
    from tools.logs.live import LiveError, parse_live

    hand = cfg.robot.hand
    views = robot_scene(hand, "ur5e", limits.names, HAND_PREFIX + HANDS[hand].palm_body, cfg.controller)
    try:
        address = parse_live(live) if live is not None else None
        return McapRecorder(log_path, scene=views, live=address, live_wait_s=live_wait_s if address else 0.0)
    except LiveError as exc:
        raise ConfigError(str(exc)) from exc


def device_counters(stack: Stack) -> dict[str, Any]:
    """What the drivers rode out or dropped (retries, CRC errors, rejected frames …), for the log."""
    counters: dict[str, Any] = {"leap_hand": dict(stack.hand.stats)}
    reader = stack.arm.reader
    if reader is not None:
        stats = reader.stats()
        counters["ur5e"] = {"packages": stats.packages, "gaps": stats.gaps, "max_interval_s": stats.max_interval}
    counters["tac3d"] = {k: v for k, v in stack.tactile.receiver.counters().items() if v}
    counters["tactile_pipeline"] = {k: v for k, v in stack.tactile.pipeline.counters().items() if v}
    return counters


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
