"""The joint-space guiding path of paper §IV-A and §V, and servo-rate interpolation.

Pre-grasp → grasp over `approach_s`, grasp → squeeze over `grasp_s`, sampled at the control rate;
the pre-grasp is first pushed away from the grasp pose ×3 (Appendix C) and clipped to the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coorgrasp_rt.types import FloatArray, GraspPlan, JointLimits, frozen_array


def extrapolated_pregrasp(plan: GraspPlan, limits: JointLimits, scale: float = 3.0) -> FloatArray:
    """Appendix C: grasp + scale·(pre-grasp − grasp), within the joint limits."""
    q = plan.grasp + scale * (plan.pregrasp - plan.grasp)
    return np.clip(q, limits.lower, limits.upper)


@dataclass(frozen=True)
class GuidingPath:
    """Waypoints q̄_0 … q̄_T at the control period; q̄_0 is the (extrapolated) pre-grasp.

    `grasp_index` is the waypoint of the grasp pose, so waypoints after it belong to the
    grasp → squeeze segment, whose length is L_g (paper Appendix I.B: δF = F_ub / L_g).
    """

    waypoints: FloatArray
    control_period: float
    grasp_index: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoints", frozen_array(self.waypoints, (None, None), "waypoints"))
        if not 0 <= self.grasp_index < len(self.waypoints):
            raise ValueError(f"grasp_index {self.grasp_index} outside the path")

    @classmethod
    def from_plan(
        cls,
        plan: GraspPlan,
        limits: JointLimits,
        control_rate_hz: float = 10.0,
        approach_s: float = 2.0,
        grasp_s: float = 2.0,
        pregrasp_scale: float = 3.0,
    ) -> GuidingPath:
        if control_rate_hz <= 0 or approach_s <= 0 or grasp_s <= 0:
            raise ValueError("control rate and segment durations must be positive")
        dt = 1.0 / control_rate_hz
        start = extrapolated_pregrasp(plan, limits, pregrasp_scale)
        n_approach = max(1, round(approach_s * control_rate_hz))
        n_grasp = max(1, round(grasp_s * control_rate_hz))
        first = _linspace(start, plan.grasp, n_approach)
        second = _linspace(plan.grasp, plan.squeeze, n_grasp)[1:]
        return cls(np.vstack([first, second]), dt, grasp_index=n_approach)

    @property
    def length(self) -> int:
        return len(self.waypoints)

    @property
    def grasp_segment_length(self) -> int:
        """L_g: the number of waypoints from the grasp pose to the squeeze pose."""
        return self.length - 1 - self.grasp_index

    @property
    def start(self) -> FloatArray:
        return self.waypoints[0]

    @property
    def end(self) -> FloatArray:
        return self.waypoints[-1]

    def waypoint(self, index: int) -> FloatArray:
        """q̄ at `index`, held at the final waypoint past the end."""
        return self.waypoints[min(max(index, 0), self.length - 1)]


def _linspace(a: FloatArray, b: FloatArray, steps: int) -> FloatArray:
    """`steps` + 1 points from a to b inclusive."""
    s = np.linspace(0.0, 1.0, steps + 1)[:, None]
    return a[None, :] * (1.0 - s) + b[None, :] * s


@dataclass(frozen=True)
class ServoSegment:
    """Linear interpolation of the command between two control steps, sampled at the servo rate."""

    start: FloatArray
    end: FloatArray
    t0: float
    t1: float

    def at(self, time: float) -> FloatArray:
        if self.t1 <= self.t0:
            return np.array(self.end)
        s = min(max((time - self.t0) / (self.t1 - self.t0), 0.0), 1.0)
        return self.start + s * (self.end - self.start)

    def at_times(self, times: FloatArray) -> FloatArray:
        """`at` for each of `times` (one row each), element for element the same arithmetic."""
        times = np.asarray(times, dtype=float)
        if self.t1 <= self.t0:
            return np.repeat(np.asarray(self.end, dtype=float)[None, :], len(times), axis=0)
        s = np.clip((times - self.t0) / (self.t1 - self.t0), 0.0, 1.0)
        return self.start[None, :] + s[:, None] * (self.end - self.start)[None, :]
