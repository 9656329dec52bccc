"""The world a plan runs in (the table, what the robot can reach) and the check of a plan against it.

A dry run checks plans against the simulated scene (`sim_workspace`: the table of `robot_description.workspace`
and the reach of the robot model); a robot run against the table its config's ``[workspace]`` gives
(by default the simulated one: plans are made in that frame, the robot base's). `validate_plan` is the
one entry point both use. It refuses, naming the plan field, the bound and the fix: a plan for another
hand or arm, unknown keys (free-form data belongs under ``metadata``), non-finite numbers, joints
outside their limits (`GraspPlan.from_json`), an object that is off the table, does not rest on it or
is beyond the fingertips' reach.

Reach comes from the robot model's forward kinematics, not from a datasheet: `REACH_SAMPLES`
configurations uniform in the joint ranges, and the farthest point of any hand geom (its centre plus
its bounding radius). On the UR5e that is the distance from the shoulder (the base joint's anchor),
≈ 1.17 m (the flange alone reaches ≈ 0.97 m; the datasheet's 0.85 m is to the wrist); on the floating
base ≈ 0.21 m from the palm's origin, which the base moves within its slide joints' ranges. A sampled
maximum is a slight under-estimate (≈ 1 cm); the object's own radius is added to it.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from coorgrasp_rt.types import GraspPlan, JointLimits, ObjectSpec, PlanError, parse_object, show
from robot_description.models import (
    FLOATING_BASE_BODY,
    FLOATING_JOINTS,
    arm_joint_names,
    hand_prefix,
    joint_names,
    robot_model,
)
from robot_description.workspace import (
    DEFAULT_OBJECT,
    DEFAULT_OBJECTS,
    MAX_OBJECT_SIZE,
    TABLE_TOP_Z,
    SceneError,
    object_radius,
    rest_heights,
    table_extents,
    validate_object,
)

if TYPE_CHECKING:
    from tools.apps.config import DeployConfig

ARMS = ("ur5e", "floating")
REACH_SAMPLES = 4096
REST_TOLERANCE = 0.01
"""[m] how far the plan's object centre may be from a resting height (planners round, perception errs)."""


@dataclass(frozen=True)
class Reach:
    """Where the hand can touch: within `radius` [m] of `centre` (the UR5e's shoulder), or on the floating
    base within `radius` of the palm's origin, which moves within `box` (base_x, base_y, base_z ranges [m])."""

    arm: str
    radius: float
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    box: tuple[tuple[float, float], ...] = ()


@functools.cache
def reach(hand: str, arm: str) -> Reach:
    """The hand's reach on `arm`, from the compiled robot model (sampled forward kinematics; cached)."""
    model = robot_model(hand, arm)
    data = mujoco.MjData(model)
    prefix = hand_prefix(hand)
    bodies = {b for b in range(model.nbody) if model.body(b).name.startswith(prefix)}
    geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies])
    rbound = model.geom_rbound[geoms]
    names = joint_names(hand, arm)
    if arm == "floating":
        names = names[len(FLOATING_JOINTS) :]  # the base's pose does not change the palm-to-fingertip distance
    joints = [model.joint(n) for n in names]
    qpos = np.array([j.qposadr[0] for j in joints])
    lower, upper = (model.jnt_range[[j.id for j in joints], k] for k in (0, 1))
    samples = np.random.default_rng(0).uniform(lower, upper, size=(REACH_SAMPLES, len(names)))
    if arm == "ur5e":
        anchor_joint = model.joint(arm_joint_names(arm)[0]).id
    else:
        palm = model.body(FLOATING_BASE_BODY).id
    farthest = 0.0
    for q in samples:
        data.qpos[:] = model.qpos0
        data.qpos[qpos] = q
        mujoco.mj_kinematics(model, data)
        origin = data.xanchor[anchor_joint] if arm == "ur5e" else data.xpos[palm]
        farthest = max(farthest, float(np.max(np.linalg.norm(data.geom_xpos[geoms] - origin, axis=1) + rbound)))
    if arm == "ur5e":
        return Reach(arm, farthest, tuple(float(v) for v in data.xanchor[anchor_joint]))
    base = [model.joint(n) for n in FLOATING_JOINTS[:3]]
    return Reach(
        arm, farthest, box=tuple((float(model.jnt_range[j.id, 0]), float(model.jnt_range[j.id, 1])) for j in base)
    )


@functools.cache
def model_limits(hand: str, arm: str) -> JointLimits:
    """The commanded joints of `hand` on `arm` and their limits, from the robot model (cached)."""
    model = robot_model(hand, arm)
    names = joint_names(hand, arm)
    ids = [model.joint(n).id for n in names]
    return JointLimits(names, model.jnt_range[ids, 0], model.jnt_range[ids, 1], arm_joint_names(arm))


@dataclass(frozen=True)
class Workspace:
    """The robot (hand and arm) a plan must be for, the table top [m] it must put the object on, the reach."""

    hand: str
    arm: str
    table_x: tuple[float, float]
    table_y: tuple[float, float]
    table_top_z: float
    reach: Reach
    table_source: str = "the simulated table"


def sim_workspace(hand: str, arm: str) -> Workspace:
    """The simulated scene's world for `hand` on `arm`."""
    table_x, table_y = table_extents()
    return Workspace(hand, arm, table_x, table_y, TABLE_TOP_Z, reach(hand, arm))


def robot_workspace(cfg: DeployConfig) -> Workspace:
    """The configured robot's world: the LEAP on the UR5e, the `[workspace]` table (default: the simulated one)."""
    w = cfg.workspace
    given = isinstance(cfg.raw.get("workspace"), Mapping)
    source = f"[workspace] of {cfg.source}" if given else f"the simulated table; {cfg.source} has no [workspace]"
    hand = cfg.robot.hand
    return Workspace(hand, "ur5e", w.table_x, w.table_y, w.table_top_z, reach(hand, "ur5e"), source)


def check_robot(data: Any, run_hand: str, run_arm: str) -> None:
    """The plan's `hand` and `arm` are the run's (checked before its joints, whose names would differ).

    A plan without an arm (null) is checked by its joint names alone.
    """
    if not isinstance(data, Mapping):
        return  # GraspPlan.from_json names the root
    hand, arm = data.get("hand"), data.get("arm")
    if isinstance(hand, str) and hand != run_hand:
        raise PlanError(
            "hand",
            f"the plan is for the {show(hand)} hand, this run has the {run_hand!r} hand: "
            "use a plan for this hand or run the plan's (dry run: --hand, or leave it out)",
        )
    if isinstance(arm, str) and arm not in ARMS:
        raise PlanError("arm", f"{show(arm)} is unknown (known: {', '.join(ARMS)})")
    if isinstance(arm, str) and arm != run_arm:
        raise PlanError(
            "arm",
            f"the plan is for the {arm!r} arm, this run has the {run_arm!r} arm: "
            "use a plan for this arm or run the plan's (dry run: --arm, or leave it out)",
        )


def check_object(obj: ObjectSpec) -> None:
    """The object can be simulated (`validate_object`), as a PlanError naming its field."""
    try:
        validate_object(obj)
    except SceneError as exc:
        raise PlanError(exc.field, str(exc)) from exc


def run_object(name: str | None, data: Any) -> ObjectSpec:
    """The object a run simulates: the built-in one `name` names (already checked to be one), else the plan's
    own object (checked to be simulable; PlanError otherwise), else the default box. Shared by the dry run and
    `sim serve`, so that a plan runs on the same object in process and over the wire."""
    if name is not None:
        return DEFAULT_OBJECTS[name]
    if isinstance(data, Mapping) and isinstance(data.get("object"), Mapping):
        obj = parse_object(data["object"])
        check_object(obj)
        return obj
    return DEFAULT_OBJECTS[DEFAULT_OBJECT]


def table_problem(x: float, y: float, workspace: Workspace) -> tuple[int, str] | None:
    """(axis, explanation) if the point (x, y) is not over the table top, else None."""
    for axis, (value, (lo, hi)) in enumerate(((x, workspace.table_x), (y, workspace.table_y))):
        if not lo <= value <= hi:
            name = "xy"[axis]
            return axis, f"outside the table ({name} in [{lo:g}, {hi:g}] m, {workspace.table_source})"
    return None


def check_placement(position: Any, obj: ObjectSpec | None, workspace: Workspace) -> None:
    """The object at `position` [m] rests on the table and its nearest point is within the hand's reach.

    An unknown object (None: a robot run of a plan without one) may rest up to `MAX_OBJECT_SIZE` high
    and counts as a point for the reach.
    """
    p = np.asarray(position, dtype=float)
    where = "object_pose.position"
    fix = "put the object on the table, or express the plan in the robot base's frame"
    problem = table_problem(p[0], p[1], workspace)
    if problem is not None:
        axis, why = problem
        raise PlanError(f"{where}[{axis}]", f"= {p[axis]:g}: {why}; {fix}")
    low, high = rest_heights(obj) if obj is not None else (0.0, MAX_OBJECT_SIZE)
    kind = obj.kind if obj is not None else "object"
    top = workspace.table_top_z
    z_lo, z_hi = top + low - REST_TOLERANCE, top + high + REST_TOLERANCE
    if not z_lo <= p[2] <= z_hi:
        raise PlanError(
            f"{where}[2]",
            f"= {p[2]:g}: the {kind} does not rest on the table there (its centre rests at z in "
            f"[{z_lo:.3f}, {z_hi:.3f}] m: table top {top:g} m, {workspace.table_source}); {fix}",
        )
    r, radius = workspace.reach, object_radius(obj) if obj is not None else 0.0
    if r.arm == "ur5e":
        distance = float(np.linalg.norm(p - r.centre))
        if distance > r.radius + radius:
            centre = ", ".join(f"{c:g}" for c in r.centre)
            raise PlanError(
                where,
                f"= {show(p.tolist())}: {distance:.3f} m from the UR5e's shoulder at ({centre}), beyond its reach "
                f"({r.radius:.3f} m to the fingertips + {radius:.3f} m object radius); move the object closer",
            )
        return
    for axis, (lo, hi) in enumerate(r.box):
        lo, hi = lo - r.radius - radius, hi + r.radius + radius
        if not lo <= p[axis] <= hi:
            raise PlanError(
                f"{where}[{axis}]",
                f"= {p[axis]:g}: beyond the floating base's reach ({'xyz'[axis]} in [{lo:.3f}, {hi:.3f}] m: "
                f"{FLOATING_JOINTS[axis]} range [{r.box[axis][0]:g}, {r.box[axis][1]:g}] m ± {r.radius:.3f} m "
                f"hand ± {radius:.3f} m object radius)",
            )


def validate_plan(data: Any, limits: JointLimits, workspace: Workspace, obj: ObjectSpec | None) -> GraspPlan:
    """Parse decoded plan JSON and check it against the world it will run in; raises PlanError.

    `obj` is the object the run puts on the table when the plan has none (the plan's own object, when
    it has one, is what its pose describes and is checked instead); None: unknown (a robot run).
    """
    check_robot(data, workspace.hand, workspace.arm)
    plan = GraspPlan.from_json(data, limits)
    if plan.object is not None:
        check_object(plan.object)
    check_placement(plan.object_pose.position, plan.object or obj, workspace)
    return plan


def validate_sim_plan(data: Any, obj: ObjectSpec) -> GraspPlan:
    """Validate a plan against the simulated world of its own hand and arm (null: the UR5e), as a data
    set's plans are run; `obj` is what is simulated when the plan has no object. Raises PlanError."""
    if not isinstance(data, Mapping):
        raise PlanError("<root>", f"expected a JSON object, got {type(data).__name__}")
    hand, arm = data.get("hand"), data.get("arm")
    if not isinstance(hand, str):
        raise PlanError("hand", f"expected a string, got {show(hand)}" if "hand" in data else "missing")
    if arm is not None and not isinstance(arm, str):
        raise PlanError("arm", f"expected a string or null, got {show(arm)}")
    arm = arm or "ur5e"
    check_robot(data, hand, arm)
    try:
        limits = model_limits(hand, arm)
    except (KeyError, ValueError) as exc:  # an unknown hand, a hand without a UR5e mount
        raise PlanError("arm" if data.get("arm") else "hand", str(exc).strip("'\"")) from exc
    return validate_plan(data, limits, sim_workspace(hand, arm), obj)
