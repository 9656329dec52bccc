"""The grasp's outcome told from touch and joint data alone: held, slipped (and how far) or dropped.

A robot has no ground truth: at the end of a run `deploy` must say by itself whether the object was
lifted and held. `OutcomeEstimator` is fed every lift and hold step (the observation and the command
in force) and never sees the simulator. What it uses:

* the load L = ‖Σ R_iᵀ f_i‖ the contacts carry and its vertical part, and Σ f_n;
* the fingertips' heights from forward kinematics at the *measured* joints;
* the hand's tracking error ‖q_d − q‖ (the grip's deflection: fingers that close on nothing lose it).

Dropped: at the end nothing presses (Σ f_n below `MIN_GRIP_N`), or the fingers closed past where
the object held them (deflection below `CLOSED_FRACTION` of the lift's), or the hand carries less
than `LOST_LOAD_FRACTION` of the load it carried (L_ref: at the end of the lift or of the hold,
whichever is less, so a tug on at either end does not count; nothing carried at all is a drop too,
unless the run lifts less than `NO_LIFT_M`: the table then carries the object, as it should).

Slip distance, from what is observable:
* before lift-off (L first reaching 90 % of L_ref, moved back by the sensing lag) the object rests on
  the table, so fingertips that rise meanwhile slide along it: their rise (median over the fingers
  touching at the lift's start);
* in the hold (palm at rest), a hand that holds up clearly less than the weight lets the object fall:
  each burst below (1 − `LOAD_DEADBAND`) of W = L_ref,z from rest, v̇ = g (1 − L_z / W), integrated twice.
  That model has gravity as the only other force, so a burst counts only while it fits a fall: the load
  change points down (its horizontal part no larger than its vertical one: else a sideways pull), and the
  contacts slide — a grip that held the weight still (ratio ρ_ref = ‖L_ref‖ / Σ f_n) can let it fall only
  once it spends that much of its friction again (sliding friction is μ Σ f_n ≥ ρ_ref Σ f_n), so a load
  clearly below ρ_ref Σ f_n (by more than its noise) on a grip that kept its force is the object held up
  by something else (an upward tug);
* a carrying contact that lets go while the load is beyond the μ̂ cone marks slip; its extent is the
  centres of pressure's travel above `DRIFT_FLOOR` meanwhile.
A tug that the grasp partly resists (it slides, then holds, no contact lost) leaves no trace in forces
or joints beyond what it did to the load: that slip is not observable (see docs/controller.md).
`slipped` when the estimate reaches `SLIPPED_MM`, else `held`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from coorgrasp_rt.contact_sets import merge_by_link
from coorgrasp_rt.kinematics import RobotKinematics
from coorgrasp_rt.slip import SlipConfig, SlipDetector, SlipSignal, net_force
from coorgrasp_rt.types import FloatArray, Observation, Phase

SLIPPED_MM = 5.0
"""Slip [mm] from which an object that is still held counts as `slipped` (the same threshold scores
the simulator's ground truth, `tools.logs.slip_truth`). Lifting a heavy object in compliant fingers
slides 1–3 mm anyway, and the estimate is good to about ±2 mm: 5 mm is a slip the estimate resolves."""
MIN_GRIP_N = 0.2
NO_LIFT_M = 0.01
"""[m] A lift lower than this leaves the object on the table (the ground truth reads it so too): the hand
is then not expected to carry it, only to keep its grip."""
CLOSED_FRACTION = 0.3
LOST_LOAD_FRACTION = 0.3
LIFTOFF_FRACTION = 0.9
LOAD_DEADBAND = 0.15
"""Share of the weight the carried load may miss (sensing error, the lift's own accelerations) before
the object counts as falling."""
GRAVITY = 9.81
SENSING_LAG_S = 0.06
"""[s] How late the tactile pipeline's forces are (`tactile.filtering`: time constant ≈ 0.06 s at 30 fps)."""
DRIFT_FLOOR = 0.03
"""[m/s] Centre-of-pressure speed over a pad that load changes alone reach (in stick, 99th percentile at 10 Hz)."""
OUTCOMES = ("held", "slipped", "dropped")


@dataclass(frozen=True)
class GraspOutcome:
    """The verdict (`held`, `slipped`, `dropped`), the estimated slip [mm], why, and the figures behind it."""

    outcome: str
    slip_mm: float
    reason: str
    evidence: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise ValueError(f"GraspOutcome.outcome must be one of {', '.join(OUTCOMES)}, got {self.outcome!r}")

    def to_json(self) -> dict[str, object]:
        return {"outcome": self.outcome, "slip_mm": self.slip_mm, "reason": self.reason, "evidence": self.evidence}


@dataclass
class _Sample:
    time: float
    phase: Phase
    normal_sum: float
    load: FloatArray  # net force on the object [N], world
    tips: dict[str, float]  # fingertip heights [m] of the links in contact
    deflection: float  # ‖q_d − q‖ over the hand [rad]
    signal: SlipSignal


class OutcomeEstimator:
    """Collects the lift and hold steps of one run; `outcome()` gives the verdict (None before the lift).

    `sensing_lag_s`: how late the contact forces arrive (the tactile filter's time constant plus half a
    frame); the lift-off time read from the load is moved back by it. `lift_height`: the commanded lift [m]
    (None: unknown, taken as a real lift).
    """

    def __init__(
        self,
        kinematics: RobotKinematics,
        hand_index: np.ndarray,
        period: float,
        slip: SlipConfig | None = None,
        sensing_lag_s: float = SENSING_LAG_S,
        lift_height: float | None = None,
    ) -> None:
        self.lift_height = lift_height
        self.kinematics = kinematics
        self.hand_index = np.asarray(hand_index, dtype=int)
        self.period = period
        self.sensing_lag_s = sensing_lag_s
        self.configure(slip or SlipConfig())
        self.samples: list[_Sample] = []

    def configure(self, slip: SlipConfig) -> None:
        """Use the controller's friction estimate and margin (before the lift starts)."""
        self.slip = slip
        self.detector = SlipDetector(slip, self.period)

    def update(self, phase: Phase, observation: Observation, q_d: FloatArray) -> None:
        """One lift or hold step: the observation and the command in force."""
        contacts = merge_by_link(observation.contacts)
        arm = observation.arm.position if observation.arm is not None else np.zeros(0)
        q = np.concatenate([arm, observation.hand.position])
        self.kinematics.set_configuration(q)
        tips, pads = {}, np.zeros((contacts.m, 3))
        for i, link in enumerate(contacts.links):
            origin, rotation = self.kinematics.body_pose(link)
            tips[link] = float(origin[2])
            pads[i] = rotation.T @ (contacts.positions[i] - origin)
        deflection = float(np.linalg.norm((np.asarray(q_d) - q)[self.hand_index]))
        load = net_force(contacts.frames, contacts.forces)
        lifting = phase is Phase.LIFT
        signal = self.detector.update(
            observation.time, contacts.links, contacts.frames, contacts.forces, pads, lifting=lifting
        )
        self.samples.append(_Sample(observation.time, phase, contacts.normal_sum, load, tips, deflection, signal))

    def outcome(self) -> GraspOutcome | None:
        samples = self.samples
        if not samples:
            return None
        load_ref, ratio_ref = self._reference_load(samples)
        carried = float(np.linalg.norm(load_ref))
        end = samples[-1]
        liftoff = self._liftoff(samples, carried)
        slip_lift = self._lift_slip(samples, liftoff)
        slip_fall = self._fall(samples, load_ref, ratio_ref, liftoff, self.slip.noise_sigmas)
        slip_drift, saturated, lost = self._disturbance(samples, liftoff)
        slip_mm = 1e3 * (slip_lift + slip_fall + slip_drift)
        evidence = {
            "carried_n": carried,
            "final_load_n": float(np.linalg.norm(end.load)),
            "final_grip_n": end.normal_sum,
            "grip_deflection_rad": samples[0].deflection,
            "final_deflection_rad": end.deflection,
            "liftoff_s": -1.0 if liftoff is None else liftoff - samples[0].time,
            "slip_lift_mm": 1e3 * slip_lift,
            "slip_fall_mm": 1e3 * slip_fall,
            "slip_drift_mm": 1e3 * slip_drift,
            "saturated_s": saturated,
            "contacts_lost": float(lost),
        }
        if end.normal_sum < MIN_GRIP_N:
            return GraspOutcome("dropped", slip_mm, "no contact left at the end", evidence)
        if samples[0].deflection > 0 and end.deflection < CLOSED_FRACTION * samples[0].deflection:
            return GraspOutcome("dropped", slip_mm, "the fingers closed past the object", evidence)
        lifted = self.lift_height is None or self.lift_height >= NO_LIFT_M
        if lifted and (carried < MIN_GRIP_N or evidence["final_load_n"] < LOST_LOAD_FRACTION * carried):
            return GraspOutcome("dropped", slip_mm, "the hand carries no load at the end", evidence)
        if not lifted:
            verdict = "slipped" if slip_mm >= SLIPPED_MM else "held"
            return GraspOutcome(verdict, slip_mm, "no lift commanded: the grip still holds the object", evidence)
        if slip_mm >= SLIPPED_MM:
            return GraspOutcome("slipped", slip_mm, "slip seen and stopped: the object is still carried", evidence)
        return GraspOutcome("held", slip_mm, "the load was carried without slip", evidence)

    @staticmethod
    def _reference_load(samples: list[_Sample]) -> tuple[FloatArray, float]:
        """L_ref: the load the hand carried at the end of the lift or at the end of the hold, whichever is
        smaller (a tug that is on at either end adds to the load; the object's weight is the lesser), and
        the tangential-to-normal ratio the contacts carried it with (medians over the last tenth)."""
        candidates = []
        for phase in (Phase.LIFT, Phase.HOLD):
            chosen = [s for s in samples if s.phase is phase]
            if chosen:
                tail = chosen[-max(1, len(chosen) // 10) :]
                load = np.median([s.load for s in tail], axis=0)
                candidates.append((load, float(np.median([_ratio(s) for s in tail]))))
        if not candidates:
            return samples[-1].load, _ratio(samples[-1])
        return min(candidates, key=lambda candidate: float(np.linalg.norm(candidate[0])))

    def _liftoff(self, samples: list[_Sample], carried: float) -> float | None:
        """When the object left the table [s]: the load first reaching 90 % of L_ref, moved back by the
        sensing lag (interpolated between steps); None if it never did."""
        threshold = LIFTOFF_FRACTION * carried
        if carried < MIN_GRIP_N:
            return None
        for previous, sample in itertools.pairwise(samples):
            now, before = float(np.linalg.norm(sample.load)), float(np.linalg.norm(previous.load))
            if now >= threshold:
                share = (threshold - before) / (now - before) if now > before else 1.0
                crossing = previous.time + min(max(share, 0.0), 1.0) * (sample.time - previous.time)
                return max(samples[0].time, crossing - self.sensing_lag_s)
        return None

    @staticmethod
    def _lift_slip(samples: list[_Sample], liftoff: float | None) -> float:
        """Rise [m] of the touching fingertips before lift-off: the object still rests, so they slide along it."""
        first = samples[0]
        if not first.tips:
            return 0.0
        end_time = samples[-1].time if liftoff is None else liftoff
        rises = []
        for link, start in first.tips.items():
            times = [s.time for s in samples if link in s.tips]
            heights = [s.tips[link] for s in samples if link in s.tips]
            if times and times[-1] >= end_time - 1e-9:
                rises.append(float(np.interp(end_time, times, heights)) - start)
            elif times:  # the finger left the object before lift-off: it slid all the way it rose
                rises.append(heights[-1] - start)
        return max(0.0, float(np.median(rises))) if rises else 0.0

    @staticmethod
    def _fall(
        samples: list[_Sample], load_ref: FloatArray, ratio_ref: float, liftoff: float | None, sigmas: float
    ) -> float:
        """Distance [m] the object fell, in the hold (palm at rest), while the hand held up clearly less than
        its weight (by more than `sigmas` σ of the load's noise), the load change pointing down and the
        contacts not clearly sticking (‖L‖ + kσ_L ≥ `ratio_ref` Σ f_n): each such burst from rest,
        v̇ = g (1 − L_z / W); over once the hand holds it again or the burst stops fitting a fall."""
        weight = float(load_ref[2])
        if weight <= MIN_GRIP_N or liftoff is None:
            return 0.0
        velocity = distance = 0.0
        held = [s for s in samples if s.time >= liftoff and s.phase is not Phase.LIFT]  # the palm at rest
        for previous, sample in itertools.pairwise(held):
            dt = sample.time - previous.time
            margin = sigmas * sample.signal.noise
            share = (sample.load[2] + margin) / weight  # a shortfall beyond the noise only
            sideways = float(np.linalg.norm(sample.load[:2] - load_ref[:2])) - margin
            downward = weight - float(sample.load[2])
            if (
                not (dt > 0 and math.isfinite(dt))
                or sample.normal_sum < MIN_GRIP_N
                or not 0.0 <= share < 1.0 - LOAD_DEADBAND  # below 0 the hand holds the object down: pulled up
                or sideways > downward  # pulled sideways
                or float(np.linalg.norm(sample.load)) + margin < ratio_ref * sample.normal_sum  # they stick
            ):
                velocity = 0.0
                continue
            velocity += GRAVITY * (1.0 - share) * dt
            distance += velocity * dt
        return distance

    def _disturbance(self, samples: list[_Sample], liftoff: float | None) -> tuple[float, float, int]:
        """Once carried: carrying contacts lost, the time [s] the load used more than the μ̂ cone, and — when a
        contact did let go — the centres of pressure's travel [m] above `DRIFT_FLOOR` meanwhile: a load the
        grasp resists moves them too, so only a grasp that broke somewhere counts as slipping."""
        if liftoff is None:
            return 0.0, 0.0, 0
        travel = saturated = 0.0
        lost = 0
        carried = [s for s in samples if s.time >= liftoff]
        for previous, sample in itertools.pairwise(carried):
            dt = sample.time - previous.time
            signal = sample.signal
            if signal.slipping is not None:
                lost += 1
            if signal.ratio >= self.slip.mu and dt > 0:
                saturated += dt
                travel += max(0.0, signal.drift - DRIFT_FLOOR) * dt
        return (travel if lost else 0.0), saturated, lost


def _ratio(sample: _Sample) -> float:
    """‖L‖ / Σ f_n of one step as measured (0 with nothing pressing)."""
    return float(np.linalg.norm(sample.load)) / sample.normal_sum if sample.normal_sum >= MIN_GRIP_N else 0.0
