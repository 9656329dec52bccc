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

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from coorgrasp_rt.contact import contact_frame_rows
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


_XYZ = np.arange(3)  # a contact's three constraint rows from its address


@dataclass
class _CommandSchedule:
    """Per servo tick (its end time [s]): the actuator controls and per-joint targets staged for it."""

    times: FloatArray
    ctrl: FloatArray
    targets: FloatArray
    current: int = -1  # the tick whose controls are applied (-1: none yet)
    ends: list[float] = field(init=False, repr=False)  # `times` as floats, for the per-step comparisons

    def __post_init__(self) -> None:
        self.ends = self.times.tolist()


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
        self._schedule: _CommandSchedule | None = None  # staged servo ticks (`schedule_commands`)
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
        self._body_masks: dict[tuple[str, ...], list[bool]] = {}  # body-name lists → body-id masks, made once
        self._elliptic = self.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
        hand_bodies = {self.model.body(self.prefix + self.hand.palm_body).id}
        hand_bodies.update(b for b, name in enumerate(self._body_names) if name.startswith(self.prefix))
        self.hand_bodies = frozenset(hand_bodies)
        # Plain lists for the per-contact loops of the ground truth (a handful of contacts, sampled every 5 ms:
        # numpy's per-call cost on arrays that small is several times the work).
        self._is_hand_body = [b in hand_bodies for b in range(self.model.nbody)]
        self._is_object_geom = [g in self.object_geoms for g in range(self.model.ngeom)]
        self._geom_body = self.model.geom_bodyid.tolist()
        self.pad_geoms = {self.model.geom(self.prefix + pad_geom_name(f)).id: f for f in self.hand.pads}
        self._force6 = np.zeros(6)
        self._half_step = 0.5 * self.model.opt.timestep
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
        """Advance physics by `n` steps, applying each staged servo tick's controls before its steps."""
        if self._schedule is None:
            mujoco.mj_step(self.model, self.data, nstep=n)
            return
        model, data, apply, mj_step = self.model, self.data, self._apply_schedule, mujoco.mj_step
        for _ in range(n):
            apply()
            mj_step(model, data)

    def _apply_schedule(self) -> None:
        """Set the controls of the tick the next step belongs to: the first tick ending after the step's midpoint
        (a per-tick writer writes tick k, then steps while the time is short of its end by more than half a step)."""
        schedule = self._schedule
        assert schedule is not None
        threshold = self.data.time + self._half_step
        ends = schedule.ends
        last = len(ends)
        k = max(schedule.current, 0)
        while k < last and ends[k] <= threshold:
            k += 1
        if k == last:  # past the last staged tick: its controls stay, as after a last write
            self._schedule = None
            return
        if k != schedule.current:  # a new tick (a tick of several physics steps keeps its row)
            self.data.ctrl[:] = schedule.ctrl[k]
            self._target[:] = schedule.targets[k]
            schedule.current = k

    def schedule_commands(self, index: np.ndarray, times: FloatArray, targets: FloatArray) -> None:
        """Stage joint targets for the coming servo ticks ending at `times` [s] (row k for tick k): what
        `set_command` at each tick would do, applied by `step`. Groups staging the same ticks share one schedule;
        any `set_command` cancels it."""
        index = np.arange(len(self.joint_names))[index]
        times = np.asarray(times, dtype=float)
        schedule = self._schedule
        if schedule is None or schedule.current >= 0 or not np.array_equal(schedule.times, times):
            rows = len(times)
            ctrl = np.repeat(self.data.ctrl[None, :], rows, axis=0)
            schedule = self._schedule = _CommandSchedule(times.copy(), ctrl, np.repeat(self._target[None, :], rows, 0))
        schedule.targets[:, index] = targets
        direct, direct_actuators, groups = self._route(index)
        schedule.ctrl[:, direct_actuators] = schedule.targets[:, direct]
        for act, members in groups:
            # the same sum as `set_command` (c₁q₁ + c₂q₂ + …, in order), so both paths give the same controls
            schedule.ctrl[:, act] = (schedule.targets[:, members] * self.actuator_coef[members]).sum(axis=1)

    def joint_positions(self) -> FloatArray:
        return self.data.qpos[self.qpos_index].copy()

    def joint_velocities(self) -> FloatArray:
        return self.data.qvel[self.dof_index].copy()

    def joint_efforts(self) -> FloatArray:
        if not self._tendon_groups:
            return self.data.actuator_force[self.actuator_index].copy()
        return self.data.actuator_force[self.actuator_index] * self.actuator_coef

    def set_command(self, index: np.ndarray, q_d: FloatArray) -> None:
        """Joint targets from now on (cancels any staged ticks)."""
        self._schedule = None
        self._target[index] = q_d
        if not self._tendon_groups:
            self.data.ctrl[self.actuator_index[index]] = q_d
            return
        index = np.arange(len(self.joint_names))[index]
        direct, direct_actuators, groups = self._route(index)
        self.data.ctrl[direct_actuators] = self._target[direct]
        for act, members in groups:
            self.data.ctrl[act] = float((self._target[members] * self.actuator_coef[members]).sum())

    def _route(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[tuple[int, np.ndarray]]]:
        """Commanded joints → (their directly actuated joints, those joints' actuators, the tendons they share)."""
        key = index.tobytes()
        routing = self._routing.get(key)
        if routing is None:  # devices command the same joints every tick: route them once
            given = set(index.tolist())
            direct = index[~self.coupled[index]]
            groups = [(a, m) for a, m in self._tendon_groups.items() if given.intersection(m.tolist())]
            routing = self._routing[key] = (direct, self.actuator_index[direct], groups)
        return routing

    def command(self) -> FloatArray:
        out = self.data.ctrl[self.actuator_index].copy()
        if self._tendon_groups:
            out[self.coupled] = self._target[self.coupled]
        return out

    def set_object_force(self, force: FloatArray) -> None:
        """Apply an external force [N] (world frame) at the object's centre of mass until changed."""
        self.data.xfrc_applied[self.object_body, :3] = force
        self.data.xfrc_applied[self.object_body, 3:] = 0.0

    def grip_record(self, bodies: list[str]) -> dict[str, dict]:
        """The slip ground truth's sample (`/sim/grip`): per named body, the object's fastest tangential speed over
        it at their contact points [m/s] (`sliding`), and the mean of those tangential velocities in the body's
        own frame [m/s] (`sliding_velocity`, [0, 0, 0] where they do not touch). Integrated, the speed gives the
        path the contact slid (a trembling contact adds up), the velocity the net displacement of the object over
        the pad (`tools.logs.slip_truth`).

        The velocities are MuJoCo's own: an elliptic-cone contact's constraint rows are its frame's axes, so rows 1
        and 2 of `efc_vel` (J·q̇ at the contact point: geom2's motion relative to geom1's) are the relative
        tangential velocity. Contacts without friction rows (frictionless, or no constraint) are left to
        `_kinematic_sliding`. The study logs this every 5 ms from the lift on, so it reads the contact arrays once
        and loops over the few contacts in plain Python."""
        speeds = dict.fromkeys(bodies, 0.0)
        velocities = {name: [0.0, 0.0, 0.0] for name in bodies}
        record = {"sliding": speeds, "sliding_velocity": velocities}
        data = self.data
        ncon = data.ncon
        if ncon == 0:
            return record
        contact = data.contact
        rows, body_of, _, object_first = self._object_contacts(contact, ncon, self._wanted_mask(bodies))
        if not rows:
            return record
        names = self._body_names
        vectors: dict[int, list[list[float]]] = {}  # body → the world-frame velocities at its contacts
        kinematic: list[tuple[int, int]] = []  # (row, body) of contacts without friction rows
        address, dims, efc_vel = contact.efc_address[:ncon].tolist(), contact.dim[:ncon].tolist(), data.efc_vel
        for i, body, first in zip(rows, body_of, object_first, strict=True):
            if not (self._elliptic and dims[i] >= 3 and address[i] >= 0):
                kinematic.append((i, body))
                continue
            t1, t2 = float(efc_vel[address[i] + 1]), float(efc_vel[address[i] + 2])
            speed = math.sqrt(t1 * t1 + t2 * t2)
            name = names[body]
            if speed > speeds[name]:
                speeds[name] = speed
            if first:  # the object over the body: geom2 − geom1 when the object is geom2
                t1, t2 = -t1, -t2
            _, _, _, d1, d2, d3, e1, e2, e3 = contact.frame[i].tolist()
            vectors.setdefault(body, []).append([t1 * d1 + t2 * e1, t1 * d2 + t2 * e2, t1 * d3 + t2 * e3])
        if kinematic:  # from the bodies' motion
            found, found_bodies = np.array(kinematic).T
            tangential = self._kinematic_sliding(found, found_bodies)
            for body, vector in zip(found_bodies.tolist(), tangential.tolist(), strict=True):
                speed = math.sqrt(sum(v * v for v in vector))
                if speed > speeds[names[body]]:
                    speeds[names[body]] = speed
                vectors.setdefault(body, []).append(vector)
        for body, found_vectors in vectors.items():
            n = len(found_vectors)
            mean = [sum(v[k] for v in found_vectors) / n for k in range(3)]
            r = data.xmat[body].tolist()  # row-major: the body's axes are its columns
            velocities[names[body]] = [r[k] * mean[0] + r[k + 3] * mean[1] + r[k + 6] * mean[2] for k in range(3)]
        return record

    def _object_contacts(
        self, contact: object, ncon: int, body_mask: list[bool]
    ) -> tuple[list[int], list[int], list[int], list[bool]]:
        """The contacts between the object and a body in `body_mask` (by body id): their rows, those bodies,
        their geoms, and whether the object is the contact's geom1."""
        is_object, geom_body = self._is_object_geom, self._geom_body
        rows, bodies, geoms, object_first = [], [], [], []
        for i, (g1, g2) in enumerate(contact.geom[:ncon].tolist()):  # type: ignore[attr-defined]
            first, second = is_object[g1], is_object[g2]
            if first != second:  # the object and something else (not the object twice, not neither)
                other = g2 if first else g1
                body = geom_body[other]
                if body_mask[body]:
                    rows.append(i)
                    bodies.append(body)
                    geoms.append(other)
                    object_first.append(first)
        return rows, bodies, geoms, object_first

    def _wanted_mask(self, bodies: list[str]) -> list[bool]:
        """Body ids → whether the body is one of `bodies` (looked up once per list)."""
        key = tuple(bodies)
        mask = self._body_masks.get(key)
        if mask is None:
            wanted = {self._body_ids[name] for name in bodies}
            mask = self._body_masks[key] = [b in wanted for b in range(self.model.nbody)]
        return mask

    def _kinematic_sliding(self, rows: np.ndarray, body_ids: np.ndarray) -> np.ndarray:
        """Tangential velocity (world, m × 3) of the object over each body at contacts `rows`, from the bodies'
        spatial velocities."""
        object_v = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, self.object_body, object_v, 0)
        body_v = np.zeros((len(rows), 6))
        for i, body in enumerate(body_ids.tolist()):
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, body, body_v[i], 0)
        points = self.data.contact.pos[rows]
        normals = self.data.contact.frame[rows, :3]
        v_object = object_v[3:] + cross_rows(object_v[:3], points - self.data.xpos[self.object_body])
        v_body = body_v[:, 3:] + cross_rows(body_v[:, :3], points - self.data.xpos[body_ids])
        relative = v_object - v_body
        return relative - normals * (relative * normals).sum(axis=1, keepdims=True)

    def object_pose(self) -> Pose:
        adr = self.object_qpos
        return Pose(self.data.qpos[adr : adr + 3].copy(), self.data.qpos[adr + 3 : adr + 7].copy())

    def _hand_object_arrays(self) -> tuple[np.ndarray, ...]:
        """Every active hand–object contact as arrays: hand geom and body ids, world positions, normals into the
        object and the force [N] the hand applies on the object (world frame), in contact order."""
        model, data = self.model, self.data
        ncon = data.ncon
        empty = np.zeros(0, dtype=int)
        if ncon == 0:
            return empty, empty, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
        contact = data.contact
        found, bodies, geoms, object_first = self._object_contacts(contact, ncon, self._is_hand_body)
        if not found:
            return empty, empty, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
        rows = np.array(found)
        frames = contact.frame[rows].reshape(-1, 3, 3)
        # The contact frame's first axis points from geom1 to geom2, and the contact force is the one geom1
        # exerts on geom2 in that frame (normal component ≥ 0: repulsion). An elliptic cone's constraint rows
        # are that frame's axes, so its force is `efc_force` as is (what mj_contactForce copies out).
        address, dims = contact.efc_address[:ncon].tolist(), contact.dim[:ncon].tolist()
        rowed = [self._elliptic and dims[i] >= 3 and address[i] >= 0 for i in found]
        local = np.zeros((len(found), 3))
        direct = [j for j, r in enumerate(rowed) if r]
        if direct:
            local[direct] = data.efc_force[np.array([address[found[j]] for j in direct])[:, None] + _XYZ]
        for j in (j for j, r in enumerate(rowed) if not r):
            mujoco.mj_contactForce(model, data, found[j], self._force6)
            local[j] = self._force6[:3]
        force_world = np.matmul(frames.transpose(0, 2, 1), local[:, :, None])[:, :, 0]
        normals = frames[:, 0].copy()
        if any(object_first):  # geom1 is the object: flip both, to describe the hand on the object
            flip = np.array(object_first)
            normals[flip] = -normals[flip]
            force_world[flip] = -force_world[flip]
        return np.array(geoms), np.array(bodies), contact.pos[rows], normals, force_world

    def hand_object_contacts(self) -> list[GroundTruthContact]:
        """Every active hand–object contact with the force the hand applies on the object."""
        geoms, bodies, positions, normals, forces = self._hand_object_arrays()
        return [
            GroundTruthContact(
                link=self._body_names[b], geom=self._geom_names[g], position=p, normal=n, force_world=f, geom_id=g
            )
            for g, b, p, n, f in zip(geoms.tolist(), bodies.tolist(), positions, normals, forces, strict=True)
        ]

    def _contact_state_arrays(
        self, pads_only: bool
    ) -> tuple[list[str], list[str | None], FloatArray, FloatArray, FloatArray]:
        """Links, sensors, positions (m × 3), frames [n; d; e] (m × 3 × 3, n into the object) and frame forces
        (m × 3) of the contacts, batched (the same floats as a frame and a product per contact)."""
        geoms, bodies, positions, normals, forces = self._hand_object_arrays()
        sensors = [self.pad_geoms.get(g) for g in geoms.tolist()]
        links = [self._body_names[b] for b in bodies.tolist()]
        if pads_only:
            keep = [i for i, sensor in enumerate(sensors) if sensor is not None]
            sensors, links = [sensors[i] for i in keep], [links[i] for i in keep]
            positions, normals, forces = positions[keep], normals[keep], forces[keep]
        rows = [contact_frame_rows(*n) for n in normals.tolist()]
        frames = np.array(rows).reshape(-1, 3, 3)
        local = np.matmul(frames, forces[:, :, None])[:, :, 0]  # the same floats as `frame @ f` per contact
        return links, sensors, positions, frames, local

    def contact_states(self, pads_only: bool = False) -> list[ContactState]:
        """Ground-truth contacts as controller-facing states (frame rows [n; d; e], n into the object)."""
        links, sensors, positions, frames, forces = self._contact_state_arrays(pads_only)
        time = self.time
        return [
            ContactState(time=time, link=link, position=p, frame=frame, force=f, sensor=sensor)
            for link, sensor, p, frame, f in zip(links, sensors, positions, frames, forces, strict=True)
        ]

    def contact_messages(self, pads_only: bool = False) -> list[dict]:
        """`contact_states` as log messages (the loop's `contact_message` fields), without the state objects."""
        links, sensors, positions, frames, forces = self._contact_state_arrays(pads_only)
        return [
            {"link": link, "sensor": sensor, "position": p, "frame": frame, "force": f}
            for link, sensor, p, frame, f in zip(
                links, sensors, positions.tolist(), frames.tolist(), forces.tolist(), strict=True
            )
        ]
