"""`coorgrasp dryrun`: one simulated grasp, wired from the same pieces a robot run uses.

Composition: plan (validated) → guiding path → controller → control loop over simulated devices
on a lockstep clock; every stream goes to one MCAP log, and the metrics are computed from that log.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time as wall
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from coorgrasp_rt import kernels
from coorgrasp_rt.controller import GraspSequence, SequenceConfig
from coorgrasp_rt.guiding import GuidingPath
from coorgrasp_rt.kinematics import RobotKinematics
from coorgrasp_rt.loop import ControlLoop, LoopConfig, LoopOutcome
from coorgrasp_rt.mpc import BACKENDS, DEFAULT_BACKEND
from coorgrasp_rt.outcome import GraspOutcome
from coorgrasp_rt.types import GraspPlan, JointLimits, PlanError, loads_plan, show
from planning.primitives import penetrations
from robot_description.models import (
    FLOATING_MAX_VELOCITY,
    HAND_GAINS,
    HANDS,
    effective_hand_gains,
    hand_joint_names,
    robot_model,
)
from robot_description.workspace import DEFAULT_OBJECT, DEFAULT_OBJECT_XY, DEFAULT_OBJECTS
from sim_backends.devices import LockstepClock, RealTimeLockstepClock, SimArm, SimGroundTruthTactile, SimHand
from sim_backends.pull import ObjectPull, schedule_pull
from sim_backends.scene import OBJECT_FRICTION_RANGE, OBJECT_MASS_RANGE
from sim_backends.tac3d_model import Tac3DModelConfig
from sim_backends.tac3d_sim import SimTac3DArray
from sim_backends.world import SimWorld
from tactile.filtering import FilterConfig
from tactile.pipeline import PipelineConfig, TactilePipeline
from tactile.source import PipelineContactSource
from tools.apps.controllers import METHODS, SLIP_METHODS, build_controller, sim_joint_torque_limit
from tools.apps.results import RunMetrics, StepTimes, TimeStats
from tools.apps.workspace import check_robot, run_object, sim_workspace, table_problem, validate_plan
from tools.logs.mcap_log import McapRecorder, MemoryRecorder, load_topics
from tools.logs.metrics import metrics_from_log, metrics_from_topics
from tools.logs.slip_truth import SlipTruth, response, slip_truth

TACTILE_SOURCES = ("tac3d", "ideal")
SETTLE_S = 0.1
GROUND_TRUTH_PERIOD_S = 0.02
GRIP_TRUTH_PERIOD_S = 0.005
"""[s] The object-in-fingertip record (`/sim/grip`, the slip ground truth) is finer: slip onset to the
controller's answer is counted in periods of a 100 Hz loop."""


class InputError(ValueError):
    """Bad user input (plan, object, option): reported with exit code 2, nothing simulated."""


@dataclass
class DryRunConfig:
    hand: str = "leap"
    object: str | None = None
    plan: Path | None = None
    offset: tuple[float, float] = (0.0, 0.0)
    seed: int = 0
    log: Path | None = None
    method: str = "coorgrasp"
    control_rate_hz: float = 10.0
    lift_height: float = 0.10
    max_duration_s: float = 30.0
    tactile: str = "tac3d"
    tactile_noise: float = 0.0
    video: Path | None = None
    arm: str | None = None  # "ur5e" or "floating" (the reference's 6-DoF base); None: the plan's
    # "memory": keep the streams in memory only (batch evaluation; no file). Joint states are then logged once
    # per control period, not at 100 Hz: nothing but a viewer reads them, and the reads split the physics.
    log_mode: str = "mcap"
    solver: str = DEFAULT_BACKEND  # the MPC's QP backend: "daqp" or "osqp"
    live: str | None = None  # "[HOST:]PORT": stream the log's channels to Foxglove; the run then goes at real time
    live_wait_s: float = 10.0  # with `live`: wait this long at most for a viewer before the run starts
    object_mass: float | None = None  # [kg] the simulated object's mass instead of the plan's (slip scenarios)
    object_friction: float | None = None  # its friction coefficient with the hand instead of the plan's
    pull: ObjectPull | None = None  # an external force on the object for a while (a tug during the hold)
    slip_control: bool = True  # CoorGrasp keeps closing the loop on touch during lift and hold
    hand_gains: str = "reference"  # floating hands' finger actuators and F_ub (`HAND_GAINS`); the UR5e ignores it
    stage_servo: bool = True  # each period's servo targets staged at once (False: a write per tick, as hardware gets)


def scenario_object(obj: Any, cfg: DryRunConfig) -> Any:
    """The run's object: the plan's, with the mass and friction the configuration overrides."""
    changes = {}
    if cfg.object_mass is not None:
        changes["mass"] = float(cfg.object_mass)
    if cfg.object_friction is not None:
        changes["friction"] = float(cfg.object_friction)
    return dataclasses.replace(obj, **changes) if changes else obj


@dataclass(frozen=True)
class DryRunResult:
    """What one simulated grasp achieved and how it ran; `to_json()` is what `coorgrasp dryrun --json` prints."""

    metrics: RunMetrics
    method: str
    hand: str
    object: str  # the object's kind
    offset_m: tuple[float, ...]
    plan: str  # where the plan came from (a file, the built-in plan, or planned)
    pregrasp_collides: bool  # the start pose already touched the object (offset too large for the plan)
    final_phase: str
    fault: str | None
    phase_start_s: dict[str, float]
    rate_hz: float
    solver: str
    kernels: str  # "c" or "numpy": which per-step arithmetic ran
    tactile: str
    tactile_noise: float
    controller_ms: StepTimes
    solve_ms: TimeStats
    fallbacks: int
    sim_time_s: float
    wall_time_s: float
    log: Path | None  # None for an in-memory run
    grasp: GraspOutcome | None = None  # what the controller told from touch (None: it never lifted)
    slip_truth: SlipTruth | None = None  # the simulator's ground truth of slip and outcome, to score it
    slip_control: bool = True
    scenario: dict[str, Any] | None = None  # object mass [kg], friction, pull as simulated

    @property
    def success(self) -> bool:
        return self.metrics.success

    @property
    def phase_switch_s(self) -> float | None:
        """When the approach handed over to the grasp (None if it never did)."""
        return self.phase_start_s.get("grasp")

    @property
    def realtime_factor(self) -> float | None:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else None

    def to_json(self) -> dict[str, Any]:
        """The documented `--json` object: these keys, in this order."""
        return {
            **self.metrics.to_json(),
            "method": self.method,
            "hand": self.hand,
            "object": self.object,
            "offset_m": list(self.offset_m),
            "plan": self.plan,
            "pregrasp_collides": self.pregrasp_collides,
            "final_phase": self.final_phase,
            "fault": self.fault,
            "phase_start_s": self.phase_start_s,
            "rate_hz": self.rate_hz,
            "solver": self.solver,
            "kernels": self.kernels,
            "tactile": self.tactile,
            "tactile_noise": self.tactile_noise,
            "controller_ms": self.controller_ms.to_json(),
            "phase_switch_s": self.phase_switch_s,
            "solve_ms": self.solve_ms.to_json(),
            "fallbacks": self.fallbacks,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "realtime_factor": self.realtime_factor,
            "log": None if self.log is None else str(self.log),
            "outcome": None if self.grasp is None else self.grasp.outcome,
            "slip_mm": None if self.grasp is None else self.grasp.slip_mm,
            "outcome_reason": None if self.grasp is None else self.grasp.reason,
            "slip_control": self.slip_control,
            "scenario": self.scenario,
            "slip_truth": None if self.slip_truth is None else self.slip_truth.to_json(),
        }


def joint_limits(world: SimWorld) -> JointLimits:
    return JointLimits(world.joint_names, world.lower, world.upper, world.arm_joint_names)


def builtin_plan_text(hand: str, object_name: str) -> str | None:
    resource = resources.files("tools") / "data" / f"plan_{hand}_{object_name}.json"
    return resource.read_text() if resource.is_file() else None


def load_plan_data(text: str, source: str) -> Any:
    try:
        return loads_plan(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{source}: not valid JSON ({exc})") from exc
    except PlanError as exc:  # a key given twice
        raise InputError(f"{source}: {exc}") from exc


def resolve_plan(cfg: DryRunConfig, world_for: Any) -> tuple[GraspPlan, SimWorld, str]:
    """Pick the object and plan for a run; validate the plan against the world (`tools.apps.workspace`)."""
    if cfg.hand not in HANDS:
        raise InputError(f"--hand {cfg.hand!r}: unknown (known: {', '.join(HANDS)})")
    object_name = cfg.object
    if cfg.plan is not None:
        try:
            text = Path(cfg.plan).read_text()
        except OSError as exc:
            raise InputError(f"--plan {cfg.plan}: {exc.strerror or exc}") from exc
        data = load_plan_data(text, str(cfg.plan))
        source = str(cfg.plan)
    else:
        object_name = object_name or DEFAULT_OBJECT
        text = builtin_plan_text(cfg.hand, object_name)
        data = load_plan_data(text, "built-in plan") if text is not None else None
        source = f"built-in plan for {object_name}" if text is not None else f"planned for {object_name}"
    # The plan's object, unless the user names another one (shape uncertainty on purpose).
    if object_name is not None and object_name not in DEFAULT_OBJECTS:
        raise InputError(f"--object {object_name!r}: unknown (known: {', '.join(DEFAULT_OBJECTS)})")
    try:
        obj = run_object(object_name, data)
    except PlanError as exc:
        raise InputError(f"{source}: {exc}") from exc
    arm = cfg.arm or (data.get("arm") if isinstance(data, dict) and isinstance(data.get("arm"), str) else "ur5e")
    if arm not in ("ur5e", "floating"):
        where = "--arm" if cfg.arm else f"{source}: plan field 'arm':"
        raise InputError(f"{where} {show(arm)} is unknown (known: ur5e, floating)")
    try:
        check_robot(data, cfg.hand, arm)  # before the world is built: a plan for another robot fails fast
    except PlanError as exc:
        raise InputError(f"{source}: {exc}") from exc
    obj = scenario_object(obj, cfg)
    note_gains_mismatch(data, cfg, arm, source)
    try:
        world = world_for(cfg.hand, obj, arm)
    except ValueError as exc:  # e.g. a hand that has no UR5e mount
        where = "" if cfg.arm else f"{source}: plan field 'arm': "  # the arm came from the plan
        raise InputError(f"{where}--hand {cfg.hand!r} on arm {arm!r}: {exc}") from exc
    limits = joint_limits(world)
    if data is None:
        if arm != "ur5e":
            raise InputError(f"no built-in plan for the {cfg.hand} hand on the {arm} base: give --plan FILE")
        from planning.primitives import PlanningError, plan_grasp

        try:
            plan = plan_grasp(world, obj, DEFAULT_OBJECT_XY, world.model.key("home").qpos[world.qpos_index])
        except PlanningError as exc:
            raise InputError(f"no plan for {object_name}: {exc}") from exc
    else:
        try:
            plan = validate_plan(data, limits, sim_workspace(cfg.hand, arm), obj)
        except PlanError as exc:
            raise InputError(f"{source}: {exc}") from exc
    if plan.hand != cfg.hand:
        raise InputError(f"{source}: plan field 'hand': plan is for {plan.hand!r}, run uses {cfg.hand!r}")
    return plan, world, source


def note_gains_mismatch(data: Any, cfg: DryRunConfig, arm: str, source: str) -> None:
    """Say on stderr when a plan verified under one `--hand-gains` (dataset builds record it) runs under the
    other: its verification (the open-loop lift) then says nothing about this run. Batch runs stay quiet:
    `bench grasps` warns once per dataset."""
    metadata = data.get("metadata") if isinstance(data, dict) else None
    verification = metadata.get("verification") if isinstance(metadata, dict) else None
    verified = verification.get("hand_gains") if isinstance(verification, dict) else None
    if cfg.log_mode == "memory" or not isinstance(verified, str):
        return
    running = effective_hand_gains(arm, cfg.hand_gains)
    if verified != running:
        print(
            f"coorgrasp dryrun: note: {source} was verified with --hand-gains {verified}; "
            f"this run uses --hand-gains {running}",
            file=sys.stderr,
        )


def make_controller(
    method: str,
    path: GuidingPath,
    sequence: GraspSequence,
    kinematics: RobotKinematics,
    limits: JointLimits,
    world: SimWorld,
    solver: str = DEFAULT_BACKEND,
    slip_control: bool = True,
) -> Any:
    """The controller for `method` with the simulated hand's true joint stiffness (paper Appendix I.A)."""
    if solver not in BACKENDS:
        raise InputError(f"--solver {solver!r}: unknown (known: {', '.join(BACKENDS)})")
    try:
        velocities = FLOATING_MAX_VELOCITY if world.arm == "floating" else None
        hand, kp = world.hand, world.kp
        return build_controller(
            method, path, sequence, kinematics, limits, hand, kp, arm_max_velocities=velocities, solver=solver,
            slip_control=slip_control, joint_torque_limit=sim_joint_torque_limit(hand), hand_gains=world.hand_gains,
        )  # fmt: skip
    except ValueError as exc:
        raise InputError(f"--method {method!r}: {exc}") from exc


def make_tactile(cfg: DryRunConfig, world: SimWorld, clock: LockstepClock, joint_names: tuple[str, ...]) -> Any:
    """The contact source of a run: simulated Tac3D frames through the pipeline, or ideal contacts.

    "ideal" reports every hand–object contact on any link (the paper's simulation study), with
    Gaussian force noise of std `tactile_noise` × ‖f‖ per axis (Table IV's definition);
    "tac3d" only what the fingertip sensors see, with the Table IV noise at `tactile_noise`.
    """
    if cfg.tactile == "ideal":
        return SimGroundTruthTactile(
            world, pads_only=False, name="ideal-tactile", noise_scale=cfg.tactile_noise, seed=cfg.seed
        )
    sensors = SimTac3DArray(world, Tac3DModelConfig(noise_scale=cfg.tactile_noise), seed=cfg.seed)
    clock.every(1.0 / sensors.frame_rate, sensors.capture)
    pipeline = TactilePipeline(
        list(sensors.mounts.values()),
        PipelineConfig(filter=FilterConfig(force_measurement_rel=max(0.1, cfg.tactile_noise))),
    )
    # Forward kinematics at the measured joint state places each sensor in the world.
    fk = RobotKinematics(robot_model(cfg.hand, world.arm), joint_names, world.prefix + world.hand.palm_body)
    links = sorted({m.link for m in sensors.mounts.values()})

    def link_poses(_time: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        fk.set_configuration(world.joint_positions())
        return {link: fk.body_pose(link)[::-1] for link in links}

    return PipelineContactSource(sensors, pipeline, link_poses, name="tac3d")


def validate_config(cfg: DryRunConfig) -> None:
    """Reject bad options before anything is built (InputError: exit code 2, nothing simulated)."""
    if cfg.method not in METHODS:
        raise InputError(f"--method {cfg.method!r}: unknown (known: {', '.join(METHODS)})")
    if not all(np.isfinite(cfg.offset)) or max(abs(v) for v in cfg.offset) > 0.1:
        raise InputError(f"--offset {cfg.offset}: each component must be finite and within ±0.1 m")
    if not (0 < cfg.control_rate_hz <= 500):
        raise InputError(f"--rate {cfg.control_rate_hz}: must be in (0, 500] Hz")
    if cfg.tactile not in TACTILE_SOURCES:
        raise InputError(f"--tactile {cfg.tactile!r}: unknown (known: {', '.join(TACTILE_SOURCES)})")
    if not (np.isfinite(cfg.tactile_noise) and 0 <= cfg.tactile_noise <= 2):
        raise InputError(f"--tactile-noise {cfg.tactile_noise}: must be within [0, 2]")
    if not (0 <= cfg.lift_height <= 0.3):
        raise InputError(f"--lift-height {cfg.lift_height}: must be within [0, 0.3] m")
    for name, value, (low, high), unit in (
        ("--object-mass", cfg.object_mass, OBJECT_MASS_RANGE, " kg"),
        ("--object-friction", cfg.object_friction, OBJECT_FRICTION_RANGE, ""),
    ):
        if value is not None and not (np.isfinite(value) and low <= value <= high):
            raise InputError(f"{name} {value}: must be within [{low:g}, {high:g}]{unit}")
    if cfg.pull is not None and cfg.pull.start > cfg.max_duration_s:
        raise InputError(f"--pull at {cfg.pull.start:g} s: after the run's end ({cfg.max_duration_s:g} s at most)")
    if cfg.hand_gains not in HAND_GAINS:
        raise InputError(f"--hand-gains {cfg.hand_gains!r}: unknown (known: {', '.join(HAND_GAINS)})")
    if cfg.log_mode not in ("mcap", "memory"):
        raise InputError(f"log mode {cfg.log_mode!r}: expected 'mcap' or 'memory'")
    if cfg.live is not None:
        from tools.logs.live import LiveError, parse_live

        try:
            parse_live(cfg.live)
        except LiveError as exc:
            raise InputError(str(exc)) from exc
        if cfg.log_mode != "mcap":
            raise InputError("--live streams the log's channels: it needs an MCAP log")


@dataclass(frozen=True)
class _Scene:
    """The validated plan's source and path, and the settled world it runs in."""

    plan_source: str
    world: SimWorld
    limits: JointLimits
    path: GuidingPath
    pregrasp_collides: bool


@dataclass(frozen=True)
class _Run:
    """What the control loop left behind: its outcome, the controller (solve statistics) and the times."""

    outcome: LoopOutcome
    controller: Any
    sim_time_s: float
    wall_time_s: float
    start_time_s: float = 0.0  # the simulator's time when the loop started (the pull's and the phases' origin)


def prepare_scene(cfg: DryRunConfig) -> _Scene:
    """Resolve the plan, put the robot at its path's start and the object (plus the offset) on the table, settle."""
    plan, world, plan_source = resolve_plan(
        cfg,
        lambda hand, obj, arm: SimWorld(hand, obj, arm=arm, visual=cfg.video is not None, hand_gains=cfg.hand_gains),
    )
    limits = joint_limits(world)
    path = GuidingPath.from_plan(plan, limits, cfg.control_rate_hz)
    object_xy = (
        float(plan.object_pose.position[0] + cfg.offset[0]),
        float(plan.object_pose.position[1] + cfg.offset[1]),
    )
    off_table = table_problem(*object_xy, sim_workspace(cfg.hand, world.arm))
    if off_table is not None:
        where = ", ".join(f"{v:g}" for v in object_xy)
        raise InputError(f"--offset {cfg.offset[0]:g},{cfg.offset[1]:g}: puts the object at ({where}), {off_table[1]}")
    world.reset(path.start, object_xy)
    start_collision = penetrations(world, path.start, object_xy)
    world.step(round(SETTLE_S / world.timestep))
    collides = bool(start_collision["object_pad"] > 0 or start_collision["object_other"] > 0)
    return _Scene(plan_source, world, limits, path, collides)


def run_config_message(cfg: DryRunConfig, scene: _Scene) -> dict[str, Any]:
    """The /run/config record: what the metrics (lift height) and `log info` read back."""
    spec = scene.world.object_spec
    return {
        "method": cfg.method,
        "hand": cfg.hand,
        "object": {"kind": spec.kind, "size": list(spec.size), "mass": spec.mass, "friction": spec.friction},
        "pull": None if cfg.pull is None else cfg.pull.to_json(),
        "slip_control": cfg.slip_control,
        "hand_gains": scene.world.hand_gains,
        "plan_source": scene.plan_source,
        "offset_m": list(cfg.offset),
        "seed": cfg.seed,
        "tactile": cfg.tactile,
        "tactile_noise": cfg.tactile_noise,
        "control_rate_hz": cfg.control_rate_hz,
        "lift_height_m": cfg.lift_height,
        "joint_names": list(scene.limits.names),
    }


def record_ground_truth(world: SimWorld, clock: LockstepClock, recorder: Any) -> None:
    """Log the object's pose and every contact now and every GROUND_TRUTH_PERIOD_S (the metrics' source)."""

    def log_ground_truth(t: float) -> None:
        pose = world.object_pose()
        recorder.record("/sim/object", t, {"position": pose.position.tolist(), "quaternion": pose.quaternion.tolist()})
        recorder.record("/sim/contacts", t, {"contacts": world.contact_messages()})

    log_ground_truth(world.time)
    clock.every(GROUND_TRUTH_PERIOD_S, log_ground_truth)


class GripTruthRecorder:
    """The loop's recorder, also logging the slip ground truth (`/sim/grip`) every GRIP_TRUTH_PERIOD_S from the
    lift's first control step on — the only part `slip_truth` reads. Sampling it from t = 0 took about a seventh
    of an episode's CPU. The first record is taken at that step's time, the state the grid sample there would
    have seen."""

    def __init__(self, recorder: Any, world: SimWorld, clock: LockstepClock) -> None:
        self.recorder = recorder
        self.world = world
        self.pad_links = sorted({world.model.body(world.model.geom_bodyid[g]).name for g in world.pad_geoms})
        self.active = False
        clock.every(GRIP_TRUTH_PERIOD_S, self._sample)

    def record(self, topic: str, time: float, message: dict) -> None:
        self.recorder.record(topic, time, message)
        if not self.active and topic == "/controller/step" and message.get("phase") == "lift":
            self.active = True
            self._log(time)

    def close(self) -> None:
        self.recorder.close()

    def _sample(self, time: float) -> None:
        if self.active:
            self._log(time)

    def _log(self, time: float) -> None:
        world, links = self.world, self.pad_links
        message = world.grip_record(links)
        self.recorder.record("/sim/grip", time, message)


def start_video(cfg: DryRunConfig, world: SimWorld, clock: LockstepClock) -> Any:
    """The MP4 recorder capturing on the clock, or None without `--video`."""
    if cfg.video is None:
        return None
    from tools.logs.video import VideoError, VideoRecorder

    try:
        video = VideoRecorder(world, cfg.video)
    except VideoError as exc:
        raise InputError(f"--video {cfg.video}: {exc}") from exc
    clock.every(1.0 / video.fps, video.capture)
    return video


def wire_stack(cfg: DryRunConfig, scene: _Scene, clock: LockstepClock, recorder: Any) -> tuple[Any, ControlLoop]:
    """The simulated arm and hand, the contact source, the grasp sequence and the controller in one loop."""
    world, limits = scene.world, scene.limits
    arm = SimArm(world, world.arm, world.arm_joint_names)
    hand = SimHand(world, cfg.hand, hand_joint_names(cfg.hand))
    kinematics = RobotKinematics(robot_model(cfg.hand, world.arm), limits.names, world.prefix + world.hand.palm_body)
    tactile = make_tactile(cfg, world, clock, limits.names)
    sequence = GraspSequence(kinematics, limits, 1.0 / cfg.control_rate_hz, SequenceConfig(lift_height=cfg.lift_height))
    controller = make_controller(
        cfg.method, scene.path, sequence, kinematics, limits, world, solver=cfg.solver, slip_control=cfg.slip_control
    )
    state_log_rate_hz = cfg.control_rate_hz if cfg.log_mode == "memory" else LoopConfig.state_log_rate_hz
    loop_config = LoopConfig(
        control_rate_hz=cfg.control_rate_hz,
        state_log_rate_hz=state_log_rate_hz,
        max_duration_s=cfg.max_duration_s,
        stage_servo=cfg.stage_servo,
    )
    loop = ControlLoop(arm, hand, tactile, clock, controller, limits, recorder, loop_config)
    return controller, loop


def run_grasp(cfg: DryRunConfig, scene: _Scene, recorder: Any) -> _Run:
    """Record the config, wire the stack on a lockstep clock and run the loop; the recorder is closed after."""
    world = scene.world
    video = None
    started = wall.perf_counter()
    try:
        recorder.record("/run/config", world.time, run_config_message(cfg, scene))
        clock = RealTimeLockstepClock(world) if cfg.live else LockstepClock(world)  # --live: watchable
        video = start_video(cfg, world, clock)
        start_time = world.time  # the loop's t0: the phase times' and the pull's origin
        if cfg.pull is not None:
            schedule_pull(clock, world, cfg.pull, origin=start_time)
        record_ground_truth(world, clock, recorder)
        controller, loop = wire_stack(cfg, scene, clock, GripTruthRecorder(recorder, world, clock))
        outcome = loop.run()
        sim_seconds = world.time
        recorder.record("/run/outcome", world.time, {"final_phase": outcome.final_phase.value, "fault": outcome.fault})
    finally:
        recorder.close()
        if video is not None:
            video.close()
    return _Run(outcome, controller, sim_seconds, wall.perf_counter() - started, start_time)


def applied_pull_s(pull: ObjectPull, run: _Run) -> float:
    """How long [s] the pull acted before the run ended: 0 when it was due after the end (nothing was pulled)."""
    elapsed = run.sim_time_s - run.start_time_s
    return float(min(max(elapsed - pull.start, 0.0), pull.duration))


def measure(cfg: DryRunConfig, scene: _Scene, run: _Run, recorder: Any, log_path: Path) -> DryRunResult:
    """The metrics from the run's log (or its in-memory streams) and the controller's timing, as the result."""
    if isinstance(recorder, MemoryRecorder):
        topics = dict(recorder.topics)
        metrics = metrics_from_topics(topics, "in-memory run")
    else:
        metrics = metrics_from_log(log_path)
        topics = load_topics(log_path)
    outcome = run.outcome
    truth = response(topics, slip_truth(topics), 1.0 / cfg.control_rate_hz)
    spec = scene.world.object_spec
    scenario = {
        "object_mass_kg": spec.mass,
        "object_friction": spec.friction,
        "pull": None if cfg.pull is None else {**cfg.pull.to_json(), "applied_s": applied_pull_s(cfg.pull, run)},
    }
    return DryRunResult(
        metrics=RunMetrics.of(metrics),
        method=cfg.method,
        hand=cfg.hand,
        object=scene.world.object_spec.kind,
        offset_m=tuple(cfg.offset),
        plan=scene.plan_source,
        pregrasp_collides=scene.pregrasp_collides,
        final_phase=outcome.final_phase.value,
        fault=outcome.fault,
        phase_start_s=outcome.phase_start,
        rate_hz=cfg.control_rate_hz,
        solver=cfg.solver,
        kernels=kernels.BACKEND,
        tactile=cfg.tactile,
        tactile_noise=cfg.tactile_noise,
        controller_ms=StepTimes.of(outcome.step_ms),
        solve_ms=TimeStats.of(getattr(run.controller, "solve_ms", [])),
        fallbacks=int(getattr(run.controller, "failures", 0)),
        sim_time_s=run.sim_time_s,
        wall_time_s=run.wall_time_s,
        log=log_path if cfg.log_mode == "mcap" else None,
        grasp=outcome.grasp,
        slip_truth=truth,
        slip_control=cfg.slip_control and cfg.method in SLIP_METHODS,
        scenario=scenario,
    )


def make_recorder(cfg: DryRunConfig, scene: _Scene, log_path: Path) -> McapRecorder:
    """The run's MCAP log with its Foxglove views (and, with `--live`, the WebSocket server streaming them)."""
    from tools.logs.foxglove_scene import robot_scene
    from tools.logs.live import LiveError, parse_live

    world = scene.world
    views = robot_scene(cfg.hand, world.arm, scene.limits.names, world.prefix + world.hand.palm_body)
    try:
        live = parse_live(cfg.live) if cfg.live is not None else None
        return McapRecorder(log_path, scene=views, live=live, live_wait_s=cfg.live_wait_s if live else 0.0)
    except LiveError as exc:
        raise InputError(str(exc)) from exc


def run_dryrun(cfg: DryRunConfig) -> DryRunResult:
    """Run one simulated grasp and return its result (`to_json()` is what `--json` prints)."""
    validate_config(cfg)
    scene = prepare_scene(cfg)
    log_path = Path(cfg.log) if cfg.log else Path("runs") / f"dryrun-{cfg.method}-{wall.strftime('%Y%m%d-%H%M%S')}.mcap"
    recorder = make_recorder(cfg, scene, log_path) if cfg.log_mode == "mcap" else MemoryRecorder()
    run = run_grasp(cfg, scene, recorder)
    return measure(cfg, scene, run, recorder, log_path)
