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
    replace_inputs,
)
from coorgrasp_rt.slip import GripGovernor, SlipConfig, SlipDetector
from coorgrasp_rt.types import FloatArray, JointLimits, Observation, Phase

LAG_COMPENSATION_PERIOD = 0.05
"""[s] Below this control period (above 20 Hz) the grasping MPC accounts for fingers still settling on
their last command. Measured on the default box grasp: at 100 Hz without it the forces overshoot
(‖w̄‖ before lifting 0.39–0.59, 1.9–2.5 mm object motion), with it 0.05–0.06 and 0.6–0.9 mm; at
10 Hz the fingers settle within a period and both ways give ≈ 0.6 mm."""


SQUEEZE_TOLERANCE = 0.05
"""During a slip-controlled lift and hold the hand moves only while Σ f_n is more than this share off F_des:
re-allocating a grip that is already right lets the tangential load creep from contact to contact (at
100 Hz measured: two contacts drifting to their friction limit and the object sliding 6 mm in the hold)."""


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
    # lift and hold (coorgrasp_rt.slip): keep closing the loop on touch; False: the paper's frozen hand
    slip_control: bool = True
    slip_max_force: float | None = None  # F_max [N]; None: 2.5 × final_force
    joint_torque_limit: float | None = None  # τ_max [N·m] per hand joint (XC330: xc330_torque_limit); None: none
    slip_rise_rate: float = 40.0  # [N/s] fastest rise of F_des
    slip_margin: float = 0.8  # κ: share of the μ̂ friction cone the carried load may use

    def __post_init__(self) -> None:
        positive = ("final_force", "mu", "balance_threshold", "object_stiffness", "approach_force")
        bounds = ("hand_max_velocity", "arm_max_velocity", "grasp_timeout", "solve_budget")  # inf/NaN: no bound
        for name in (*positive, *bounds):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < float("inf"):
                raise ValueError(f"MpcConfig.{name} must be a positive finite number, got {value!r}")
        velocities = self.arm_max_velocities
        if velocities is not None and not all(
            not isinstance(v, bool) and isinstance(v, int | float) and 0 < v < float("inf") for v in velocities
        ):
            raise ValueError(f"MpcConfig.arm_max_velocities must be positive finite numbers, got {velocities!r}")
        failures = self.max_consecutive_failures
        if isinstance(failures, bool) or not isinstance(failures, int) or failures < 1:
            raise ValueError(f"MpcConfig.max_consecutive_failures must be a positive integer, got {failures!r}")
        facets = self.facets
        if facets is not None and (isinstance(facets, bool) or not isinstance(facets, int) or not 3 <= facets <= 1024):
            raise ValueError(f"MpcConfig.facets must be an integer in [3, 1024] (or unset), got {facets!r}")
        if self.solver not in BACKENDS:
            raise ValueError(f"MpcConfig.solver must be one of {', '.join(BACKENDS)}, got {self.solver!r}")
        self._check_slip()

    def _check_slip(self) -> None:
        if not isinstance(self.slip_control, bool):
            raise ValueError(f"MpcConfig.slip_control must be true or false, got {self.slip_control!r}")
        for name in ("slip_max_force", "joint_torque_limit", "slip_rise_rate"):
            value = getattr(self, name)
            if value is None and name != "slip_rise_rate":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < float("inf"):
                raise ValueError(f"MpcConfig.{name} must be a positive finite number, got {value!r}")
        margin = self.slip_margin
        if isinstance(margin, bool) or not isinstance(margin, int | float) or not 0 < margin <= 1:
            raise ValueError(f"MpcConfig.slip_margin must be within (0, 1], got {margin!r}")

    def slip_config(self) -> SlipConfig:
        """The slip detector's and governor's settings (F_max defaults to 2.5 F_ub)."""
        max_force = self.slip_max_force if self.slip_max_force is not None else 2.5 * self.final_force
        return SlipConfig(
            mu=self.mu,
            margin=self.slip_margin,
            max_force=max(max_force, self.final_force),
            joint_torque_limit=self.joint_torque_limit,
            rise_rate=self.slip_rise_rate,
        )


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
        sequence.estimator.configure(self.config.slip_config())  # judge the outcome with the controller's μ̂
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
        self.slip_detector: SlipDetector | None = None
        self.governor: GripGovernor | None = None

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
    def _approach_increment(self, contacts: ContactSet, q_meas: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
        """(u, predicted forces, whether the force bound had to be relaxed to Σ f_n,t for the step to be feasible)."""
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
        try:
            solution = self.approach_solver.solve(qp)
            return solution.increments, solution.forces, False
        except SolverFailure:
            if not inputs.force_limit < contacts.normal_sum:
                raise
            # Pressing harder than the bound allows (a finger met the moved object early, or a noisy reading)
            # and the joints cannot bring the force down that far in one step, least of all without the arm:
            # bound the force at what it is now instead, so that u = 0 is feasible and the approach goes on
            # rather than holding until the controller aborts.
            relaxed = replace_inputs(inputs, force_limit=contacts.normal_sum)
            solution = self.approach_solver.solve(build_approach_qp(relaxed))
            return solution.increments, solution.forces, True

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
    # -- lift and hold ----------------------------------------------------------------------------
    def _lift_and_hold(self, observation: Observation, info: dict | None = None) -> StepResult:
        """The shared lift/hold command; with slip control the hand then follows F_des of the governor."""
        result = self.sequence.step(observation.time, self.q_d, observation)
        if info:
            result.info.update(info)
        if self.config.slip_control and result.phase is not Phase.DONE:
            self._slip_step(observation, result)
        self.q_d = result.command
        self.phase = result.phase
        return result

    def _slip_step(self, observation: Observation, result: StepResult) -> None:
        """Detect slip from this step's contacts and, while the governor is engaged, squeeze (grasping MPC)."""
        contacts = merge_by_link(observation.contacts)
        q_meas = self._measured(observation)
        self.kin.set_configuration(q_meas)
        pads = np.zeros((contacts.m, 3))
        for i, link in enumerate(contacts.links):
            origin, rotation = self.kin.body_pose(link)
            pads[i] = rotation.T @ (contacts.positions[i] - origin)
        if self.governor is None:
            slip = self.config.slip_config()
            self.slip_detector = self.slip_detector or SlipDetector(slip, self.dt)
            self.governor = GripGovernor(slip, contacts.normal_sum, self.dt)
        assert self.slip_detector is not None
        lifting = result.phase is Phase.LIFT
        signal = self.slip_detector.update(
            observation.time, contacts.links, contacts.frames, contacts.forces, pads, lifting=lifting
        )
        J_q = self._contact_jacobians(contacts, q_meas) * ~self.arm_mask
        torque = float(np.max(np.abs(J_q.T @ contacts.stacked_forces))) if contacts.m else None
        f_des = self.governor.update(signal, torque)
        limit = self.governor.limit(signal.normal_sum, torque)
        reachable = min(signal.demand, limit)
        short = contacts.m > 0 and reachable > 1.05 * signal.normal_sum + 0.1
        waiting = result.phase is Phase.LIFT and short and self.sequence.wait(self.dt)
        if waiting:  # slip-aware lift: the arm holds still until the grip has caught up with the load
            result.command = np.where(self.arm_mask, self.q_d, result.command)
        result.info["slip"] = {
            **signal.to_json(),
            "f_des": f_des,
            "engaged": self.governor.engaged,
            "torque": torque,
            "limit": limit,
            "threshold": self.slip_detector.config.margin * signal.mu,  # κ μ̂: ρ⁺ at or above it is incipient slip
            "max_force": self.governor.config.max_force,  # F_max
            "torque_limit": self.governor.config.joint_torque_limit,  # τ_max per hand joint (None: unbounded)
            "lift_wait": waiting,
        }
        settled = abs(signal.normal_sum - f_des) <= SQUEEZE_TOLERANCE * f_des
        self.u_prev = np.zeros(self.n)
        if not self.governor.engaged or contacts.m == 0 or settled:
            return  # the hand holds its command while the grip is where the governor wants it
        try:
            u = self._squeeze_increment(contacts, q_meas, np.asarray(result.command, dtype=float), f_des)
        except SolverFailure as exc:  # hold the lift's command; the next step tries again
            self.failures += 1
            result.info["solver_failure"] = str(exc)
            return
        result.command = np.where(self.arm_mask, result.command, result.command + u)
        self.u_prev = u

    def _squeeze_increment(
        self, contacts: ContactSet, q_meas: FloatArray, q_command: FloatArray, f_des: float
    ) -> FloatArray:
        """Hand increments to Σ f_n = F_des inside the cone, keeping the net wrench the hand applies now."""
        hand_only = ~self.arm_mask
        J_d = self._contact_jacobians(contacts, q_command) * hand_only
        J_q = self._contact_jacobians(contacts, q_meas) * hand_only
        K_s = motion_contact_stiffness(J_d, J_q, self.kp, self.config.object_stiffness)
        measured = contacts.stacked_forces
        forces = measured
        if self.lag_compensation:
            forces = forces + pending_contact_force(K_s, J_d, J_q, self.kp, forces, q_command, q_meas, hand_only)
        _, w_vel = grasp_joint_weights(self.arm_mask, self._fingers_in_contact(contacts))
        inputs = GraspInputs(
            q_desired=q_command,
            guide_next=q_command,
            u_prev=self.u_prev,
            w_guide=np.zeros(self.n),
            contact_positions=contacts.positions,
            contact_frames=contacts.frames,
            contact_jacobian=J_d,
            stiffness=K_s,
            forces=forces,
            desired_total_force=f_des,
            q_lower=self.limits.lower,
            q_upper=self.limits.upper,
            max_step=np.where(self.arm_mask, 0.0, self.max_step),
            arm_mask=self.arm_mask,
            mu=self.slip_detector.mu if self.slip_detector is not None else self.config.mu,
            facets=self.facets,
            w_vel=w_vel,
            w_tangential_force=(0.0, 0.0, 0.0),  # the tangential forces carry the load: not penalised
            wrench_target_forces=measured,
        )
        qp = build_grasp_qp(inputs)
        if self.qp_observer is not None:
            self.qp_observer(qp)
        solution = self.grasp_solver.solve(qp)
        return np.where(self.arm_mask, 0.0, solution.increments)

    def step(self, observation: Observation) -> StepResult:
        time = observation.time
        if self.phase in (Phase.LIFT, Phase.HOLD, Phase.DONE):
            return self._lift_and_hold(observation)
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
                return self._lift_and_hold(observation, info)
            if self.config.slip_control:  # the slip detector learns the sensing noise before the lift
                self.slip_detector = self.slip_detector or SlipDetector(self.config.slip_config(), self.dt)
                self.slip_detector.prime(contacts.links, contacts.frames, contacts.forces)
        try:
            if self.phase is Phase.APPROACH:
                u, predicted, relaxed = self._approach_increment(contacts, q_meas)
                if relaxed:
                    info["approach_force_bound"] = "relaxed to the present Σ f_n: the step could not lower it"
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
