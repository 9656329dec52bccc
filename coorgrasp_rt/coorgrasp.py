"""The CoorGrasp controller (paper §IV): approach MPC → balance-triggered switch → grasp MPC → lift.

Every control step merges the sensed contacts per link, computes contact Jacobians at the desired
configuration q_d (and at the measured q for K_s, Eq. 7), runs the balance test (Eq. 20–21) during
the approach, and solves one QP: the approaching MPC (Eq. 9–12, arm free to re-centre the palm) or
the grasping MPC (Eq. 13–18, arm fixed, Σ f_n = F_des of Eq. 19). The ablations of the paper are
options: `arm_motion=False` (without arm motion) and `independent_forces=True` (equal desired force
per contact instead of the wrench-balancing allocation). A failed solve holds the last command and
is counted; after `max_consecutive_failures` the controller aborts with `ControllerAbort`.
"""

from __future__ import annotations

import time as wall
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from coorgrasp_rt.contact import OBJECT_STIFFNESS_SIM, motion_contact_stiffness, pending_contact_force
from coorgrasp_rt.contact_sets import ContactSet, merge_by_link
from coorgrasp_rt.controller import GraspSequence, StepResult
from coorgrasp_rt.guiding import GuidingPath
from coorgrasp_rt.kinematics import RobotKinematics, pose_error
from coorgrasp_rt.mpc import (
    BACKENDS,
    DEFAULT_BACKEND,
    ApproachInputs,
    BalanceSolver,
    GraspInputs,
    SolverFailure,
    approach_force_limit,
    balance_test,
    build_approach_qp,
    build_grasp_qp,
    default_facets,
    desired_force,
    grasp_joint_weights,
    make_solver,
)
from coorgrasp_rt.types import FloatArray, JointLimits, Observation, Phase

LAG_COMPENSATION_PERIOD = 0.05
"""[s] Below this control period (above 20 Hz) the grasping MPC accounts for fingers still settling on
their last command. Measured on the default box grasp: at 100 Hz without it the forces overshoot
(‖w̄‖ before lifting 0.39–0.59, 1.9–2.5 mm object motion), with it 0.05–0.06 and 0.6–0.9 mm; at
10 Hz the fingers settle within a period and both ways give ≈ 0.6 mm."""


class ControllerAbort(RuntimeError):
    """The controller cannot go on safely (e.g. the solver keeps failing)."""


@dataclass(frozen=True)
class MpcConfig:
    """Hyper-parameters (paper Appendix I.B and the reference implementation; SI units)."""

    final_force: float = 8.0  # F_ub [N]: LEAP 8, Allegro 10, Shadow 15
    mu: float = 0.3  # μ̂: 0.3 in simulation, 0.7 on the real LEAP
    balance_threshold: float = 0.2  # ε_b
    object_stiffness: float = OBJECT_STIFFNESS_SIM  # K_o [N/m]: 1e5 sim, 1e4 real
    approach_force: float = 0.2  # F_appr [N]
    hand_max_velocity: float = 0.5  # [rad/s] per-step bound on finger joints
    arm_max_velocity: float = 0.25  # [rad/s] per-step bound on arm joints (approach only)
    arm_max_velocities: tuple[float, ...] | None = None  # per arm joint [m/s or rad/s], overrides the above
    arm_motion: bool = True  # False: the "without arm motion" ablation
    independent_forces: bool = False  # True: the "independent forces" ablation
    grasp_timeout: float = 3.0  # [s] in the grasping phase before lifting regardless
    max_consecutive_failures: int = 5
    solve_budget: float = 0.02  # [s] time limit per solve (at most 40 % of the control period)
    facets: int | None = None  # polyhedral cone facets (None: the backend's default, DAQP 96, OSQP 32)
    solver: str = DEFAULT_BACKEND  # QP backend: "daqp" (dense active set) or "osqp" (ADMM)
    # grasp phase: add the force still to come from fingers that lag their command (see
    # `pending_contact_force`); None: on when the control period is shorter than LAG_COMPENSATION_PERIOD
    lag_compensation: bool | None = None

    def __post_init__(self) -> None:
        for name in ("final_force", "mu", "balance_threshold", "object_stiffness", "approach_force"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MpcConfig.{name} must be positive")
        if self.solver not in BACKENDS:
            raise ValueError(f"MpcConfig.solver must be one of {', '.join(BACKENDS)}, got {self.solver!r}")


def finger_masks(limits: JointLimits, fingers: dict[str, tuple[str, ...]]) -> dict[str, np.ndarray]:
    """Boolean joint masks per finger (joint names as in `limits`)."""
    masks = {}
    for finger, joints in fingers.items():
        mask = np.zeros(len(limits.names), dtype=bool)
        for joint in joints:
            mask[limits.index(joint)] = True
        masks[finger] = mask
    return masks


class CoorGraspController:
    """The paper's controller and its two ablations behind the `Controller` interface."""

    def __init__(
        self,
        path: GuidingPath,
        sequence: GraspSequence,
        kinematics: RobotKinematics,
        limits: JointLimits,
        joint_stiffness: FloatArray,
        fingers: dict[str, tuple[str, ...]],
        config: MpcConfig | None = None,
        name: str = "coorgrasp",
    ) -> None:
        self.name = name
        self.path = path
        self.sequence = sequence
        self.kin = kinematics
        self.limits = limits
        self.config = config or MpcConfig()
        self.kp = np.asarray(joint_stiffness, dtype=float)
        self.n = len(limits.names)
        self.arm_mask = np.zeros(self.n, dtype=bool)
        self.arm_mask[: len(limits.arm_names)] = True
        self.fingers = finger_masks(limits, fingers)
        dt = path.control_period
        self.dt = dt
        self.max_step = np.where(self.arm_mask, self.config.arm_max_velocity * dt, self.config.hand_max_velocity * dt)
        if self.config.arm_max_velocities is not None:
            arm_velocities = np.asarray(self.config.arm_max_velocities, dtype=float)
            if arm_velocities.shape != (int(self.arm_mask.sum()),):
                raise ValueError(f"arm_max_velocities: expected {int(self.arm_mask.sum())} values")
            self.max_step[self.arm_mask] = arm_velocities * dt
        self.approach_max_step = (
            self.max_step if self.config.arm_motion else np.where(self.arm_mask, 0.0, self.max_step)
        )
        self.delta_force = self.config.final_force / max(1, path.grasp_segment_length)
        # Each solve gets a deadline (a share of the control period): an iterate that is feasible
        # by then is used (OSQP: see OsqpSolver.accept_unconverged), otherwise the step falls back to
        # holding the command — so one slow cold start cannot make the loop miss its period.
        budget = min(self.config.solve_budget, 0.4 * dt)
        self.approach_solver = make_solver(self.config.solver, time_limit=budget)
        self.grasp_solver = make_solver(self.config.solver, time_limit=budget)
        self.balance_solver = BalanceSolver()  # warm-started across approach steps
        self.facets = self.config.facets if self.config.facets is not None else default_facets(self.config.solver)
        lag = self.config.lag_compensation
        self.lag_compensation = dt < LAG_COMPENSATION_PERIOD if lag is None else lag
        # Optional hook that sees every QP before it is solved (benchmarks record closed-loop instances).
        self.qp_observer: Callable[[Any], None] | None = None
        self.reset_state(path.start)

    def reset_state(self, q_d: FloatArray) -> None:
        self.phase = Phase.APPROACH
        self.q_d = np.array(q_d, dtype=float)
        self.u_prev = np.zeros(self.n)
        self.index = 0
        self.f_des = 0.0
        self.grasp_started: float | None = None
        self.failures = 0
        self.consecutive_failures = 0
        self.solve_ms: list[float] = []
        self.switch_time: float | None = None
        self.start_time: float | None = None

    def reset(self, observation: Observation, q_d: FloatArray) -> None:
        self.reset_state(q_d)
        self.start_time = observation.time
        self.approach_solver.reset()
        self.grasp_solver.reset()

    # -- helpers ----------------------------------------------------------------------------------
    def _measured(self, observation: Observation) -> FloatArray:
        arm = observation.arm.position if observation.arm is not None else np.zeros(0)
        return np.concatenate([arm, observation.hand.position])

    def _contact_jacobians(self, contacts: ContactSet, q: FloatArray) -> FloatArray:
        self.kin.set_configuration(q)
        if contacts.m == 0:
            return np.zeros((0, self.n))
        return self.kin.contact_jacobians(list(contacts.links), contacts.positions, contacts.frames)

    def _fingers_in_contact(self, contacts: ContactSet) -> np.ndarray:
        mask = np.zeros(self.n, dtype=bool)
        for link in contacts.links:
            chain = np.zeros(self.n, dtype=bool)
            chain[self.kin.supporting_joints(link)] = True
            for finger_mask in self.fingers.values():
                if np.any(chain & finger_mask):
                    mask |= finger_mask
        return mask

    def _guide(self) -> FloatArray:
        return self.path.waypoint(self.index + 1)

    # -- the two MPC phases ------------------------------------------------------------------------
    def _approach_increment(self, contacts: ContactSet, q_meas: FloatArray) -> tuple[FloatArray, FloatArray]:
        guide = self._guide()
        self.kin.set_configuration(guide)
        palm_target = self.kin.palm_pose()
        J_d = self._contact_jacobians(contacts, self.q_d)
        palm_p, palm_R = self.kin.palm_pose()
        palm_J = self.kin.palm_jacobian()
        J_q = self._contact_jacobians(contacts, q_meas)
        K_s = motion_contact_stiffness(J_d, J_q, self.kp, self.config.object_stiffness)
        inputs = ApproachInputs(
            q_desired=self.q_d,
            guide_next=guide,
            u_prev=self.u_prev,
            w_guide=np.where(self.arm_mask, 0.0, 1.0),
            palm_jacobian=palm_J,
            palm_error=pose_error(palm_p, palm_R, *palm_target),
            contact_jacobian=J_d,
            stiffness=K_s,
            forces=contacts.stacked_forces,
            q_lower=self.limits.lower,
            q_upper=self.limits.upper,
            max_step=self.approach_max_step,
            force_limit=approach_force_limit(contacts.normal_sum, self.config.approach_force),
        )
        qp = build_approach_qp(inputs)
        if self.qp_observer is not None:
            self.qp_observer(qp)
        solution = self.approach_solver.solve(qp)
        return solution.increments, solution.forces

    def _grasp_increment(self, contacts: ContactSet, q_meas: FloatArray) -> tuple[FloatArray, FloatArray]:
        if contacts.m == 0:
            # Nothing to allocate forces to: the hand keeps following the guide, the arm stays.
            step = np.clip(self._guide() - self.q_d, -self.max_step, self.max_step)
            return np.where(self.arm_mask, 0.0, step), np.zeros(0)
        hand_only = ~self.arm_mask
        J_d = self._contact_jacobians(contacts, self.q_d) * hand_only
        J_q = self._contact_jacobians(contacts, q_meas) * hand_only
        K_s = motion_contact_stiffness(J_d, J_q, self.kp, self.config.object_stiffness)
        forces = contacts.stacked_forces
        if self.lag_compensation:
            forces = forces + pending_contact_force(K_s, J_d, J_q, self.kp, forces, self.q_d, q_meas, hand_only)
        w_guide, w_vel = grasp_joint_weights(self.arm_mask, self._fingers_in_contact(contacts))
        extra: dict[str, Any] = {"facets": self.facets}
        if self.config.independent_forces:
            # Equal desired normal force per contact replaces the wrench-balancing allocation.
            extra["normal_force_targets"] = np.full(contacts.m, self.f_des / contacts.m)
            extra["w_wrench"] = 0.0
        inputs = GraspInputs(
            q_desired=self.q_d,
            guide_next=self._guide(),
            u_prev=self.u_prev,
            w_guide=w_guide,
            contact_positions=contacts.positions,
            contact_frames=contacts.frames,
            contact_jacobian=J_d,
            stiffness=K_s,
            forces=forces,
            desired_total_force=self.f_des,
            q_lower=self.limits.lower,
            q_upper=self.limits.upper,
            max_step=np.where(self.arm_mask, 0.0, self.max_step),
            arm_mask=self.arm_mask,
            mu=self.config.mu,
            w_vel=w_vel,
            **extra,
        )
        qp = build_grasp_qp(inputs)
        if self.qp_observer is not None:
            self.qp_observer(qp)
        solution = self.grasp_solver.solve(qp)
        return solution.increments, solution.forces

    # -- the phase machine -------------------------------------------------------------------------
    def step(self, observation: Observation) -> StepResult:
        time = observation.time
        if self.phase in (Phase.LIFT, Phase.HOLD, Phase.DONE):
            result = self.sequence.step(time, self.q_d)
            self.q_d = result.command
            self.phase = result.phase
            return result
        contacts = merge_by_link(observation.contacts)
        q_meas = self._measured(observation)
        info: dict = {"n_contacts": contacts.m, "links": list(contacts.links), "normal_sum": contacts.normal_sum}
        started = wall.perf_counter()
        if self.phase is Phase.APPROACH:
            balance = balance_test(contacts.positions, contacts.frames, self.balance_solver, mu=self.config.mu)
            info["balance"] = balance.wrench_norm
            exhausted = self.index >= self.path.length - 1
            if (contacts.m >= 2 and balance.wrench_norm < self.config.balance_threshold) or exhausted:
                self.phase = Phase.GRASP
                self.grasp_started = time
                self.switch_time = time
                self.f_des = contacts.normal_sum
                info["switch"] = "balanced" if not exhausted else "path exhausted"
        if self.phase is Phase.GRASP:
            self.f_des = desired_force(contacts.normal_sum, self.f_des, self.config.final_force, self.delta_force)
            info["f_des"] = self.f_des
            reached = self.f_des >= self.config.final_force
            timed_out = self.grasp_started is not None and time - self.grasp_started >= self.config.grasp_timeout
            if reached or timed_out:
                info["lift_reason"] = "F_des reached F_ub" if reached else "grasp timeout"
                self.phase = Phase.LIFT
                result = self.sequence.step(time, self.q_d)
                self.q_d = result.command
                result.info.update(info)
                return result
        try:
            if self.phase is Phase.APPROACH:
                u, predicted = self._approach_increment(contacts, q_meas)
            else:
                u, predicted = self._grasp_increment(contacts, q_meas)
            self.consecutive_failures = 0
            info["fallback"] = False
        except SolverFailure as exc:
            self.failures += 1
            self.consecutive_failures += 1
            info["fallback"] = True
            info["solver_failure"] = str(exc)
            if self.consecutive_failures > self.config.max_consecutive_failures:
                raise ControllerAbort(f"{self.consecutive_failures} solver failures in a row: {exc}") from exc
            u, predicted = np.zeros(self.n), np.zeros(0)
        elapsed_ms = (wall.perf_counter() - started) * 1e3
        self.solve_ms.append(elapsed_ms)
        info["solve_ms"] = elapsed_ms
        info["measured_forces"] = contacts.forces.tolist()
        info["predicted_forces"] = np.asarray(predicted).reshape(-1, 3).tolist()
        self.q_d = self.q_d + u
        self.u_prev = u
        self.index += 1
        return StepResult(self.q_d.copy(), self.phase, info)
