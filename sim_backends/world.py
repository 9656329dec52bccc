"""One simulated world: MjModel + MjData with named accessors for joints, object and contacts.

Devices (arm, hand, tactile) and the lockstep clock share one `SimWorld`; only the clock advances
physics, so control code never steps the simulation itself.

Commanded joints and actuators: every commanded joint (`joint_names(hand, arm)`) is driven either by
its own position actuator or, for the Shadow's coupled finger joints (J2 and J1 of the index, middle,
ring and little fingers), by one position actuator on a fixed tendon L = Σ cᵢ qᵢ (Menagerie: L = J2 +
J1, c = 1). Plans and commands still give one target per joint; the tendon actuator's control is
Σ cᵢ q_d,ᵢ, so a coupled pair reaches its targets when nothing opposes it, and contact or joint limits
decide the split otherwise (the real hand's under-actuation). `command()` returns the per-joint
targets; `kp`/`kv` of a coupled joint are the tendon actuator's gains × cᵢ² (its diagonal joint
stiffness), `joint_efforts()` its share cᵢ·F of the tendon force F.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from coorgrasp_rt.contact import contact_frame
from coorgrasp_rt.types import ContactState, FloatArray, ObjectSpec, Pose
from robot_description.models import (
    HANDS,
    arm_joint_names,
    effective_hand_gains,
    hand_prefix,
    joint_names,
    pad_geom_name,
)
from robot_description.workspace import object_half_height
from sim_backends.scene import OBJECT_BODY, OBJECT_GEOM, SceneKey, scene_model
from sim_backends.vector import cross_rows


@dataclass(frozen=True)
class GroundTruthContact:
    """A hand–object contact from MuJoCo: link, world position, normal into the object, force [N]."""

    link: str
    geom: str
    position: FloatArray
    normal: FloatArray
    force_world: FloatArray
    geom_id: int = -1  # the hand geom's id (geoms of some models have no names)


class SimWorld:
    """The MuJoCo scene for one hand and object, with the robot's joints addressed by name."""

    def __init__(
        self,
        hand: str,
        obj: ObjectSpec,
        object_xy: tuple[float, float] | None = None,
        arm: str = "ur5e",
        visual: bool = False,
        hand_gains: str = "menagerie",
    ) -> None:
        self.hand = HANDS[hand]
        self.arm = arm
        self.hand_gains = effective_hand_gains(arm, hand_gains)  # what the finger actuators run at
        self.prefix = hand_prefix(hand)
        self.object_spec = obj
        self.visual = visual  # with the robot's visual meshes (for rendering)
        self.model = scene_model(SceneKey(hand, obj, arm, visual, self.hand_gains))
        self.data = mujoco.MjData(self.model)
        self.joint_names = joint_names(hand, arm)
        self.arm_joint_names = arm_joint_names(arm)
        joints = [self.model.joint(n) for n in self.joint_names]
        self.qpos_index = np.array([j.qposadr[0] for j in joints])
        self.dof_index = np.array([j.dofadr[0] for j in joints])
        actuation = [self._actuator_for(n) for n in self.joint_names]
        self.actuator_index = np.array([a for a, _ in actuation])
        self.actuator_coef = np.array([c for _, c in actuation])
        tendon = self.model.actuator_trntype[self.actuator_index] == mujoco.mjtTrn.mjTRN_TENDON
        self.coupled = tendon  # joints that share a tendon actuator
        # Per tendon actuator: the commanded joints it drives and their coefficients.
        self._tendon_groups = {
            int(a): np.flatnonzero(self.actuator_index == a) for a in np.unique(self.actuator_index[tendon])
        }
        self._routing: dict[bytes, tuple] = {}  # set_command's joints → (direct joints, their actuators, tendons)
        self._target = np.zeros(len(self.joint_names))
        gain2 = self.actuator_coef**2
        self.kp = self.model.actuator_gainprm[self.actuator_index, 0].copy() * gain2
        self.kv = -self.model.actuator_biasprm[self.actuator_index, 2].copy() * gain2
        self.lower = self.model.jnt_range[[j.id for j in joints], 0].copy()
        self.upper = self.model.jnt_range[[j.id for j in joints], 1].copy()
        self.object_body = self.model.body(OBJECT_BODY).id
        self.object_geom = self.model.geom(OBJECT_GEOM).id
        self.object_geoms = frozenset(
            g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] == self.object_body
        )
        object_joint = self.model.joint("object_free")
        self.object_qpos = object_joint.qposadr[0]
        self.object_dof = object_joint.dofadr[0]
        self._body_names = [self.model.body(b).name for b in range(self.model.nbody)]  # named access is slow
        self._geom_names = [self.model.geom(g).name for g in range(self.model.ngeom)]
        self._body_ids = {name: b for b, name in enumerate(self._body_names)}
        self._is_object_geom = np.zeros(self.model.ngeom, dtype=bool)
        self._is_object_geom[list(self.object_geoms)] = True
        hand_bodies = {self.model.body(self.prefix + self.hand.palm_body).id}
        hand_bodies.update(b for b, name in enumerate(self._body_names) if name.startswith(self.prefix))
        self.hand_bodies = frozenset(hand_bodies)
        self.pad_geoms = {self.model.geom(self.prefix + pad_geom_name(f)).id: f for f in self.hand.pads}
        self._force6 = np.zeros(6)
        if object_xy is not None:
            self.place_object(object_xy)
        mujoco.mj_forward(self.model, self.data)

    def _actuator_for(self, joint: str) -> tuple[int, float]:
        """The position actuator driving `joint` and the joint's coefficient in its transmission.

        A joint actuator of its own (coefficient 1), else the one actuator on a fixed tendon that
        contains the joint (coefficient: the joint's tendon coefficient).
        """
        model = self.model
        jid = model.joint(joint).id
        matches = np.flatnonzero(
            (model.actuator_trnid[:, 0] == jid) & (model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT)
        )
        if len(matches) == 1:
            return int(matches[0]), 1.0
        if len(matches) == 0:
            found = []
            for act in np.flatnonzero(model.actuator_trntype == mujoco.mjtTrn.mjTRN_TENDON):
                tendon = model.actuator_trnid[act, 0]
                adr, num = model.tendon_adr[tendon], model.tendon_num[tendon]
                for w in range(adr, adr + num):
                    if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT and model.wrap_objid[w] == jid:
                        found.append((int(act), float(model.wrap_prm[w])))
            if len(found) == 1:
                return found[0]
            matches = np.array([a for a, _ in found])
        raise ValueError(f"joint {joint!r} has {len(matches)} position actuators, expected 1")

    @property
    def tendon_groups(self) -> dict[int, np.ndarray]:
        """Tendon actuator id → indices (into `joint_names`) of the coupled joints it drives."""
        return dict(self._tendon_groups)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def reset(self, q: FloatArray, object_xy: tuple[float, float]) -> None:
        """Put the robot at `q` (commands too) and the object upright at `object_xy` on the table."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qpos_index] = q
        if self._tendon_groups:
            self.set_command(np.arange(len(self.joint_names)), q)
        else:
            self.data.ctrl[self.actuator_index] = q
        self.place_object(object_xy)
        mujoco.mj_forward(self.model, self.data)

    def place_object(self, object_xy: tuple[float, float], yaw: float = 0.0) -> None:
        z = object_half_height(self.object_spec) + 1e-4
        adr = self.object_qpos
        self.data.qpos[adr : adr + 3] = [object_xy[0], object_xy[1], z]
        self.data.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.data.qvel[self.object_dof : self.object_dof + 6] = 0.0

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def joint_positions(self) -> FloatArray:
        return self.data.qpos[self.qpos_index].copy()

    def joint_velocities(self) -> FloatArray:
        return self.data.qvel[self.dof_index].copy()

    def joint_efforts(self) -> FloatArray:
        if not self._tendon_groups:
            return self.data.actuator_force[self.actuator_index].copy()
        return self.data.actuator_force[self.actuator_index] * self.actuator_coef

    def set_command(self, index: np.ndarray, q_d: FloatArray) -> None:
        if not self._tendon_groups:
            self.data.ctrl[self.actuator_index[index]] = q_d
            return
        index = np.arange(len(self.joint_names))[index]
        self._target[index] = q_d
        key = index.tobytes()
        routing = self._routing.get(key)
        if routing is None:  # devices command the same joints every tick: route them once
            given = set(index.tolist())
            direct = index[~self.coupled[index]]
            groups = [(a, m) for a, m in self._tendon_groups.items() if given.intersection(m.tolist())]
            routing = self._routing[key] = (direct, self.actuator_index[direct], groups)
        direct, direct_actuators, groups = routing
        self.data.ctrl[direct_actuators] = self._target[direct]
        for act, members in groups:
            self.data.ctrl[act] = float(self.actuator_coef[members] @ self._target[members])

    def command(self) -> FloatArray:
        out = self.data.ctrl[self.actuator_index].copy()
        if self._tendon_groups:
            out[self.coupled] = self._target[self.coupled]
        return out

    def set_object_force(self, force: FloatArray) -> None:
        """Apply an external force [N] (world frame) at the object's centre of mass until changed."""
        self.data.xfrc_applied[self.object_body, :3] = force
        self.data.xfrc_applied[self.object_body, 3:] = 0.0

    def object_in_bodies(self, bodies: list[str]) -> dict[str, list[float]]:
        """The object's origin [m] in the frame of each named body: constant while the object sticks to it."""
        out = {}
        origin = self.data.xpos[self.object_body]
        for name in bodies:
            body = self._body_ids[name]
            rotation = self.data.xmat[body].reshape(3, 3)
            out[name] = (rotation.T @ (origin - self.data.xpos[body])).tolist()
        return out

    def sliding_speeds(self, bodies: list[str]) -> dict[str, float]:
        """Per named body: the fastest tangential speed [m/s] of the object over it at their contact points
        (0 where they do not touch). Rolling moves both points alike: only sliding counts."""
        out = dict.fromkeys(bodies, 0.0)
        ncon = self.data.ncon
        if ncon == 0:
            return out
        # The study logs this every 5 ms from the lift on: contacts are picked with array views, each body's
        # velocity is taken once, and the relative velocities of all contacts are computed in one batch.
        wanted = {self._body_ids[name]: name for name in bodies}
        geoms = self.data.contact.geom[:ncon]
        first_is_object = self._is_object_geom[geoms[:, 0]]
        other = np.where(first_is_object, geoms[:, 1], np.where(self._is_object_geom[geoms[:, 1]], geoms[:, 0], -1))
        touching = [(i, int(self.model.geom_bodyid[g])) for i, g in enumerate(other.tolist()) if g >= 0]
        touching = [(i, body) for i, body in touching if body in wanted]
        if not touching:
            return out
        object_v = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, self.object_body, object_v, 0)
        velocities: dict[int, np.ndarray] = {}
        for _, body in touching:
            if body not in velocities:
                velocities[body] = np.zeros(6)
                mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, body, velocities[body], 0)
        rows = [i for i, _ in touching]
        body_ids = [body for _, body in touching]
        points = self.data.contact.pos[rows]
        normals = self.data.contact.frame[rows, :3]
        body_v = np.array([velocities[b] for b in body_ids])
        v_object = object_v[3:] + cross_rows(object_v[:3], points - self.data.xpos[self.object_body])
        v_body = body_v[:, 3:] + cross_rows(body_v[:, :3], points - self.data.xpos[body_ids])
        relative = v_object - v_body
        tangential = relative - normals * (relative * normals).sum(axis=1, keepdims=True)
        for body, speed in zip(body_ids, np.sqrt((tangential * tangential).sum(axis=1)).tolist(), strict=True):
            out[wanted[body]] = max(out[wanted[body]], speed)
        return out

    def object_pose(self) -> Pose:
        adr = self.object_qpos
        return Pose(self.data.qpos[adr : adr + 3].copy(), self.data.qpos[adr + 3 : adr + 7].copy())

    def hand_object_contacts(self) -> list[GroundTruthContact]:
        """Every active hand–object contact with the force the hand applies on the object."""
        out: list[GroundTruthContact] = []
        model, data = self.model, self.data
        ncon = data.ncon
        if ncon == 0:
            return out
        # Logged every 20 ms and read by the simulated sensors: contacts are picked from the contact arrays
        # (as in `sliding_speeds`) instead of one `MjContact` object each.
        geoms = data.contact.geom[:ncon]
        object_first = self._is_object_geom[geoms[:, 0]]
        other = np.where(object_first, geoms[:, 1], np.where(self._is_object_geom[geoms[:, 1]], geoms[:, 0], -1))
        positions, frames = data.contact.pos, data.contact.frame
        for i, geom in enumerate(other.tolist()):
            if geom < 0:
                continue
            body = int(model.geom_bodyid[geom])
            if body not in self.hand_bodies:
                continue
            mujoco.mj_contactForce(model, data, i, self._force6)
            frame = frames[i].reshape(3, 3)
            # The contact frame's first axis points from geom1 to geom2, and mj_contactForce gives
            # the force geom1 exerts on geom2 in that frame (normal component ≥ 0: repulsion).
            force_world = frame.T @ self._force6[:3]
            normal = frame[0].copy()
            if object_first[i]:
                # geom1 is the object: flip both so they describe the hand acting on the object.
                normal = -normal
                force_world = -force_world
            out.append(
                GroundTruthContact(
                    link=self._body_names[body],
                    geom=self._geom_names[geom],
                    position=positions[i].copy(),
                    normal=normal,
                    force_world=force_world,
                    geom_id=geom,
                )
            )
        return out

    def contact_states(self, pads_only: bool = False) -> list[ContactState]:
        """Ground-truth contacts as controller-facing states (frame rows [n; d; e], n into the object)."""
        states = []
        for contact in self.hand_object_contacts():
            geom = contact.geom_id if contact.geom_id >= 0 else self.model.geom(contact.geom).id
            if pads_only and geom not in self.pad_geoms:
                continue
            frame = contact_frame(contact.normal)
            states.append(
                ContactState(
                    time=self.time,
                    link=contact.link,
                    position=contact.position,
                    frame=frame,
                    force=frame @ contact.force_world,
                    sensor=self.pad_geoms.get(geom),
                )
            )
        return states
