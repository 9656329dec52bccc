"""Typed parts of the composition roots' results: the grasp metrics and solver timing they share.

Each root returns a frozen dataclass; `to_json()` gives the documented `--json` keys, in their order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from coorgrasp_rt.metrics import GraspMetrics


@dataclass(frozen=True)
class RunMetrics:
    """Paper §V metrics of one run; `wrench` is None when no contact was measured before the lift."""

    success: bool
    pos_err_mm: float
    rot_err_deg: float
    wrench: float | None
    lift_m: float

    @classmethod
    def of(cls, metrics: GraspMetrics) -> RunMetrics:
        """From the log's metrics, a non-finite wrench (nothing measured) as None."""
        wrench = metrics.wrench if math.isfinite(metrics.wrench) else None
        return cls(metrics.success, metrics.pos_err_mm, metrics.rot_err_deg, wrench, metrics.lift_achieved_m)

    def to_json(self) -> dict[str, Any]:
        return {
            "success": self.success,
            "pos_err_mm": self.pos_err_mm,
            "rot_err_deg": self.rot_err_deg,
            "wrench": self.wrench,
            "lift_m": self.lift_m,
        }


@dataclass(frozen=True)
class TimeStats:
    """Median, p99 and max of per-step times of a run [ms], e.g. QP solves or logging (all 0 when there were none)."""

    median: float
    p99: float
    max: float

    @classmethod
    def of(cls, samples_ms: Sequence[float]) -> TimeStats:
        data = np.array(samples_ms or [0.0])
        return cls(float(np.median(data)), float(np.percentile(data, 99)), float(np.max(data)))

    def to_json(self) -> dict[str, float]:
        return {"median": self.median, "p99": self.p99, "max": self.max}


@dataclass(frozen=True)
class StepTimes:
    """The control loop's time per step of a run [ms] (all 0 when it ran none)."""

    median: float
    max: float

    @classmethod
    def of(cls, samples_ms: Sequence[float]) -> StepTimes:
        data = np.array(samples_ms) if samples_ms else np.zeros(1)
        return cls(float(np.median(data)), float(np.max(data)))

    def to_json(self) -> dict[str, float]:
        return {"median": self.median, "max": self.max}
