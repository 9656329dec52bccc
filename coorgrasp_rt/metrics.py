"""Evaluation metrics of paper §V, on arrays taken from a run's log.

success: the object reached the desired height and stayed there through the hold; position
error: final position vs. initial + lift; rotation error: angle between final and initial
orientation; normalized wrench ‖w̄‖ (Eq. 2) of the ground-truth contact forces, averaged over the
last `window` seconds before lifting.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coorgrasp_rt.contact import normalized_wrench_norm
from coorgrasp_rt.types import FloatArray

WRENCH_WINDOW_S = 0.5
"""The wrench metric averages the contacts of this long [s] before the lift starts."""


@dataclass(frozen=True)
class GraspMetrics:
    success: bool
    pos_err_mm: float
    rot_err_deg: float
    wrench: float
    lift_achieved_m: float


def quaternion_angle_deg(q_a: FloatArray, q_b: FloatArray) -> float:
    """Angle [deg] of the rotation between two unit quaternions [w, x, y, z]."""
    dot = abs(float(np.dot(q_a, q_b)) / (np.linalg.norm(q_a) * np.linalg.norm(q_b)))
    return float(np.degrees(2.0 * np.arccos(min(1.0, dot))))


def wrench_of_contacts(contacts: Sequence[dict]) -> float | None:
    """‖w̄‖ of one instant's contacts given as dicts with world `position`, `frame` and `force`."""
    if not contacts:
        return None
    positions = np.array([c["position"] for c in contacts], dtype=float)
    frames = np.array([c["frame"] for c in contacts], dtype=float)
    forces = np.array([c["force"] for c in contacts], dtype=float)
    if float(np.sum(np.abs(forces))) < 1e-9:
        return None
    return float(normalized_wrench_norm(positions, frames, forces))


def grasp_metrics(
    object_times: FloatArray,
    object_positions: FloatArray,
    object_quaternions: FloatArray,
    lift_start: float | None,
    hold_start: float | None,
    lift_height: float,
    wrench_times: FloatArray,
    wrench_values: FloatArray,
    height_tolerance: float = 0.03,
    window: float = WRENCH_WINDOW_S,
) -> GraspMetrics:
    """Metrics of one run; `wrench_values` may hold NaN where no contact existed."""
    p0, q0 = object_positions[0], object_quaternions[0]
    pf, qf = object_positions[-1], object_quaternions[-1]
    desired = p0 + np.array([0.0, 0.0, lift_height])
    rise = object_positions[:, 2] - p0[2]
    success = False
    if lift_start is not None and hold_start is not None:
        in_hold = object_times >= hold_start
        success = bool(np.any(in_hold) and np.all(rise[in_hold] >= lift_height - height_tolerance))
    wrench = float("nan")
    if lift_start is not None:
        sel = (wrench_times >= lift_start - window) & (wrench_times < lift_start) & np.isfinite(wrench_values)
        if np.any(sel):
            wrench = float(np.mean(wrench_values[sel]))
    return GraspMetrics(
        success=success,
        pos_err_mm=float(np.linalg.norm(pf - desired) * 1e3),
        rot_err_deg=quaternion_angle_deg(qf, q0),
        wrench=wrench,
        lift_achieved_m=float(rise[-1]),
    )
