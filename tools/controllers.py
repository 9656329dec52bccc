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
from coorgrasp_rt.types import JointLimits
from sim_backends.models import HandModel, hand_prefix

METHODS = ("coorgrasp", "open-loop", "feedback", "no-arm", "independent-forces")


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
) -> Any:
    """The controller for `method`; `mpc` overrides the MPC settings (the method sets the ablation flags),
    `solver` the QP backend of `mpc` (or of the hand's defaults)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
    if method == "open-loop":
        return OpenLoopController(path, sequence)
    prefix = hand_prefix(hand.name)
    fingers = {f: tuple(prefix + j for j in joints) for f, joints in hand.fingers.items()}
    base = mpc or MpcConfig(final_force=hand.final_force)
    if arm_max_velocities is not None and base.arm_max_velocities is None:
        base = dataclasses.replace(base, arm_max_velocities=tuple(arm_max_velocities))
    if solver is not None:
        base = dataclasses.replace(base, solver=solver)
    if method == "feedback":
        masks = finger_masks(limits, fingers)
        config = FeedbackConfig(final_force=base.final_force, hand_max_velocity=base.hand_max_velocity)
        return FeedbackController(path, sequence, kinematics, limits, joint_stiffness, masks, config)
    config = dataclasses.replace(
        base, arm_motion=base.arm_motion and method != "no-arm", independent_forces=method == "independent-forces"
    )
    return CoorGraspController(path, sequence, kinematics, limits, joint_stiffness, fingers, config, name=method)
