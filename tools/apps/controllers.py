"""Build the controller for a method name: the same factory for dry runs and the robot."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from coorgrasp_rt.controller import GraspSequence, OpenLoopController
from coorgrasp_rt.coorgrasp import CoorGraspController, MpcConfig, finger_masks
from coorgrasp_rt.feedback import FeedbackConfig, FeedbackController
from coorgrasp_rt.guiding import GuidingPath
from coorgrasp_rt.kinematics import RobotKinematics
from coorgrasp_rt.slip import xc330_torque_limit
from coorgrasp_rt.types import JointLimits
from robot_description.models import HandModel, hand_prefix

METHODS = ("coorgrasp", "open-loop", "feedback", "no-arm", "independent-forces")
SLIP_METHODS = ("coorgrasp", "no-arm", "independent-forces")
"""Methods whose lift and hold run the slip control (the CoorGrasp controller and its ablations)."""

COMPLIANT_HAND_FINAL_FORCE: dict[str, float] = {"allegro": 5.0, "shadow": 5.0}
"""F_ub [N] the closed-loop methods use on the simulated Allegro and Shadow instead of the paper's 10 / 15 N.

Why: the paper's values go with the reference implementation's hand actuators (kp 5 N·m/rad); these
hands keep their Menagerie position gains (Allegro 1.0, Shadow 0.4–1.5, its distal pairs on one
tendon), so at 10 / 15 N the finger joints lag their command by 0.3–0.95 rad (measured), far outside
the small-deflection motion-contact model, and the forces' imbalance pushes the 0.1 kg objects
over the table (measured: 11.5 / 24.6 mm against open-loop's 5.0 / 6.0 mm). 5 N is about the
synthesised plans' grip (3 × the weight at the pads' μ = 0.5, ≈ 5.9 N in all); with it CoorGrasp
moves the objects less than open-loop. `hand_final_force` applies it under `--hand-gains menagerie` (with
the reference's kp 5 the paper's F_ub is kept); an explicit `MpcConfig` wins."""


def hand_final_force(hand: HandModel, hand_gains: str = "menagerie") -> float:
    """F_ub [N] for `hand`'s closed-loop controllers: the paper's value with the reference's gains
    (`hand_gains="reference"`), else capped for the compliant Menagerie hands."""
    if hand_gains == "reference":
        return hand.final_force
    return min(hand.final_force, COMPLIANT_HAND_FINAL_FORCE.get(hand.name, hand.final_force))


SIM_LEAP_CURRENT_LIMIT_MA = 1750
"""[mA] Current limit the simulated LEAP's XC330-M288-T motors run at (in process and over the wire): the
motor's maximum, ≈ 0.90 N·m. The paper's 8 N grip already loads the thumb's MCP joint with ≈ 0.43 N·m,
more than the real LEAP's default 350 mA (0.18 N·m) allows; slip control raises the grip up to this."""


def sim_joint_torque_limit(hand: HandModel) -> float | None:
    """τ_max [N·m] per joint of a simulated hand for slip control: the LEAP's XC330 at its current limit."""
    return xc330_torque_limit(SIM_LEAP_CURRENT_LIMIT_MA) if hand.name == "leap" else None


def build_controller(
    method: str,
    path: GuidingPath,
    sequence: GraspSequence,
    kinematics: RobotKinematics,
    limits: JointLimits,
    hand: HandModel,
    joint_stiffness: np.ndarray,
    mpc: MpcConfig | None = None,
    arm_max_velocities: tuple[float, ...] | None = None,
    solver: str | None = None,
    slip_control: bool | None = None,
    joint_torque_limit: float | None = None,
    hand_gains: str = "menagerie",
) -> Any:
    """The controller for `method`; `mpc` overrides the MPC settings (the method sets the ablation flags),
    `solver` the QP backend of `mpc` (or of the hand's defaults), `slip_control` its lift-and-hold mode,
    `joint_torque_limit` [N·m] the slip response's torque bound where `mpc` sets none, `hand_gains` the
    finger actuators the hand runs with (its F_ub: `hand_final_force`)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
    if method == "open-loop":
        return OpenLoopController(path, sequence)
    prefix = hand_prefix(hand.name)
    fingers = {f: tuple(prefix + j for j in joints) for f, joints in hand.fingers.items()}
    base = mpc or MpcConfig(final_force=hand_final_force(hand, hand_gains))
    if arm_max_velocities is not None and base.arm_max_velocities is None:
        base = dataclasses.replace(base, arm_max_velocities=tuple(arm_max_velocities))
    if solver is not None:
        base = dataclasses.replace(base, solver=solver)
    if slip_control is not None:
        base = dataclasses.replace(base, slip_control=slip_control)
    if joint_torque_limit is not None and base.joint_torque_limit is None:
        base = dataclasses.replace(base, joint_torque_limit=joint_torque_limit)
    if method == "feedback":
        masks = finger_masks(limits, fingers)
        config = FeedbackConfig(final_force=base.final_force, hand_max_velocity=base.hand_max_velocity)
        return FeedbackController(path, sequence, kinematics, limits, joint_stiffness, masks, config)
    config = dataclasses.replace(
        base, arm_motion=base.arm_motion and method != "no-arm", independent_forces=method == "independent-forces"
    )
    return CoorGraspController(path, sequence, kinematics, limits, joint_stiffness, fingers, config, name=method)
