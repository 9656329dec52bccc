"""The simulator's ground truth of a run's slip and outcome, to score what the controller told from touch.

Slip is the object sliding over the fingertips that held it: every `/sim/grip` record holds, per pad
link, the object's tangential speed relative to the link at their contact points (0 where they do not
touch; a fingertip rolling on the object moves both points alike and counts nothing). From the lift's
start on,

    slip(t) = median over the pad links touching the object at the lift's start of ∫ v_slide,link dt

(the median ignores one finger sliding over an object the others hold). `slip_mm` is its value at the
end of the run, `onset_s` the first time it reaches `ONSET_MM`. The outcome: `dropped`
when the object does not hang in the hand at the end (risen less than half the lift height, or no
hand contact), else `slipped` when slip_mm ≥ `SLIPPED_MM`, else `held`. These thresholds are the
controller's own (`coorgrasp_rt.outcome`), so both sides name the same thing.

Of a drop, `carry` says whether any grip the controller allows could have prevented it: the least grip that
carries the weight (and a pull) at the simulated friction with the contacts the hand had (`min_grip`, an LP)
against the controller's bound then (`SlipTruth.beyond_bound`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from coorgrasp_rt.mpc.balance import cone_generators
from coorgrasp_rt.outcome import GRAVITY, SLIPPED_MM

ONSET_MM = 1.0
"""Slip [mm] that counts as its onset. MuJoCo's soft contacts creep while the load comes on: a heavy object
that is held in the end may pass it (1.2–1.6 mm in `bench slip`), which then counts as an onset too."""
CARRY_FACETS = 32
"""Facets of the circumscribed cone in `min_grip` for the truth's carry test: its least grip is at most 0.5 %
below the true cone's, so a load it finds beyond the bound is beyond it for the true cone too."""


@dataclass(frozen=True)
class SlipTruth:
    """Ground truth of one run: outcome, largest slip [mm], onset time [s] (loop time base, None: none),
    and the controller's answer to it: its first grip-force increase from one period before the onset on
    (`response_s`) and that delay in control periods (`latency_periods`, 0 when it came first)."""

    outcome: str | None  # None: the run never lifted
    slip_mm: float | None
    onset_s: float | None
    response_s: float | None = None
    latency_periods: float | None = None
    at_limit: bool = False  # no answer because the grip already was at its bound (F_max or the torque limit)
    required_grip_n: float | None = None  # of a drop: the least Σ f_n that carries the load at the true μ (`carry`)
    grip_bound_n: float | None = None  # of a drop: the controller's grip bound then (None: no slip control)

    @property
    def beyond_bound(self) -> bool:
        """No grip within the controller's bound could have carried the load with the contacts it had."""
        return (
            self.required_grip_n is not None
            and self.grip_bound_n is not None
            and self.required_grip_n > self.grip_bound_n
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome,
            "slip_mm": self.slip_mm,
            "onset_s": self.onset_s,
            "response_s": self.response_s,
            "latency_periods": self.latency_periods,
            "at_limit": self.at_limit,
            "required_grip_n": _finite_or_none(self.required_grip_n),
            "carriable": None if self.required_grip_n is None else math.isfinite(self.required_grip_n),
            "grip_bound_n": self.grip_bound_n,
            "beyond_bound": self.beyond_bound,
        }


def _finite_or_none(value: float | None) -> float | None:
    """JSON has no infinity: a load no grip carries (`carriable` false) is written as null."""
    return value if value is not None and math.isfinite(value) else None


def response(topics: dict[str, list[Any]], truth: SlipTruth, period: float) -> SlipTruth:
    """`truth` with the slip controller's first F_des increase after the onset (from `/controller/step`).

    An increase counts from one period before the onset on (the controller may see the load coming before
    the object moves); the latency is max(0, response − onset) in periods. A grip already at its bound at
    the onset (F_des ≥ 99 % of the limit) cannot answer: `at_limit`, whatever the bound allows later (a
    torque bound rises as the forces shift). None without onset or answer.
    """
    if truth.onset_s is None:
        return truth
    steps = topics.get("/controller/step", [])
    if not steps:
        return truth
    t0 = steps[0].time
    previous = None
    at_onset_seen = False
    for record in steps:
        slip = record.message.get("slip")
        if not slip:
            continue
        f_des = float(slip["f_des"])
        t = record.time - t0
        if previous is not None and f_des > previous + 1e-6 and t >= truth.onset_s - period - 1e-9:
            latency = max(0.0, t - truth.onset_s) / period
            return dataclasses.replace(truth, response_s=t, latency_periods=round(latency, 3))
        if not at_onset_seen and t >= truth.onset_s - 1e-9:
            at_onset_seen = True
            if f_des >= 0.99 * float(slip.get("limit", math.inf)):
                return dataclasses.replace(truth, at_limit=True)
        previous = f_des
    return truth


def min_grip(frames: Any, load: Any, mu: float, facets: int = CARRY_FACETS) -> float:
    """The least Σ f_n [N] of contact forces inside friction cones μ (frames m × 3 × 3, rows [n; d; e], world)
    whose net force on the object is `load` [N, world]; inf when none exists (the contacts face away from it).

    Each force is a non-negative combination of the K edges of its circumscribed K-gon cone (μ / cos(π/K)), so
    the value is a lower bound on the true cone's: min 1ᵀλ s.t. Σ λ_ik R_iᵀ v_k = load, λ ≥ 0, an LP of mK
    variables and three equalities (HiGHS through scipy: scoring runs it at most twice a drop, never in the loop).
    """
    from scipy.optimize import linprog  # ~0.5 s at first import: only scoring needs it

    frames = np.asarray(frames, dtype=float).reshape(-1, 3, 3)
    w = np.asarray(load, dtype=float)
    m = len(frames)
    if m == 0:
        return 0.0 if not np.any(w) else math.inf
    edges = cone_generators(mu / math.cos(math.pi / facets), facets)  # the K-gon whose sides touch the μ circle
    M = np.einsum("mji,jk->imk", frames, edges).reshape(3, m * facets)  # world, contact-major columns
    result = linprog(np.ones(m * facets), A_eq=M, b_eq=w, bounds=(0, None), method="highs")
    return float(result.fun) if result.status == 0 else math.inf


def carry(topics: dict[str, list[Any]], lift_time: float) -> tuple[float | None, float | None]:
    """(required, bound) [N]: the least grip that carries the object's weight at the true friction with the
    contacts it had when the lift started, and its weight and a pull's force with those it had when the pull
    came on; beside it the controller's grip bound then (`limit` of its slip steps; None without slip control).
    Of the two moments, the one nearest its bound (or beyond it) is reported."""
    config = topics["/run/config"][0].message if topics.get("/run/config") else {}
    scene = topics["/sim/scene"][0].message if topics.get("/sim/scene") else {}  # `sim serve`'s, over the wire
    obj = config.get("object") or scene.get("object") or {}
    if "mass" not in obj or "friction" not in obj:
        return None, None
    weight = np.array([0.0, 0.0, float(obj["mass"]) * GRAVITY])
    steps = topics.get("/controller/step", [])
    contacts = topics.get("/sim/contacts", [])
    t0 = steps[0].time if steps else 0.0
    moments = [(lift_time, weight)]
    pull = config.get("pull")
    if pull:  # in process: scheduled from the loop's start
        moments.append((t0 + float(pull["start_s"]), weight - np.asarray(pull["force_n"], dtype=float)))
    for applied in topics.get("/sim/pull", []):  # over the wire: when `sim serve` applied it
        moments.append((applied.time, weight - np.asarray(applied.message["force_n"], dtype=float)))
    slip_steps = [r for r in steps if r.message.get("slip")]
    checks: list[tuple[float, float | None]] = []
    for time, load in moments:
        record = _last_before(contacts, time)
        touching = record.message["contacts"] if record is not None and record.time <= time + 1e-9 else []
        if not touching:  # nothing held it then (dropped before the pull): the other moment decides
            continue
        required = min_grip([c["frame"] for c in touching], load, float(obj["friction"]))
        step = _last_before(slip_steps, time)
        bound = float(step.message["slip"]["limit"]) if step is not None and step.time <= time + 1e-9 else None
        checks.append((required, bound))
    if not checks:
        return None, None
    return max(checks, key=lambda check: check[0] / check[1] if check[1] else check[0])


def slip_truth(topics: dict[str, list[Any]], pad_links: tuple[str, ...] | None = None) -> SlipTruth:
    """Ground truth from a run's channels (`/controller/step`, `/sim/grip`, `/sim/contacts`, `/sim/object`,
    `/run/config`, over the wire `/sim/scene` and `/sim/pull`); times are reported from the first control step,
    like the phase times."""
    steps = topics.get("/controller/step", [])
    grip = topics.get("/sim/grip", [])
    lift = next((r.time for r in steps if r.message["phase"] == "lift"), None)
    if not steps or not grip or lift is None:
        return SlipTruth(None, None, None)
    t0 = steps[0].time
    contacts = topics.get("/sim/contacts", [])
    at_lift = _last_before(contacts, lift)
    links = pad_links or tuple(grip[0].message["sliding"])
    touching = sorted({c["link"] for c in at_lift.message["contacts"]} & set(links)) if at_lift else []
    if not touching:
        return SlipTruth("dropped", None, None)
    reference = _last_before(grip, lift)
    assert reference is not None
    records = [r for r in grip if r.time >= reference.time]
    times = np.array([r.time for r in records])
    speeds = np.array([[r.message["sliding"].get(k, 0.0) for k in touching] for r in records])
    steps = np.diff(times, prepend=times[0])[:, None]
    distance = np.cumsum(0.5 * (speeds + np.vstack([speeds[:1], speeds[:-1]])) * steps, axis=0)  # trapezoids
    slips = np.median(distance, axis=1) * 1e3
    onset = next((float(t) for t, s in zip(times, slips, strict=True) if s >= ONSET_MM), None)
    outcome = _outcome(topics, float(slips[-1]))
    required, bound = carry(topics, lift) if outcome == "dropped" else (None, None)  # what a drop needs explained
    return SlipTruth(
        outcome=outcome,
        slip_mm=float(slips[-1]),
        onset_s=None if onset is None else onset - t0,
        required_grip_n=required,
        grip_bound_n=bound,
    )


def _last_before(records: list[Any], time: float) -> Any:
    before = [r for r in records if r.time <= time + 1e-9]
    return before[-1] if before else (records[0] if records else None)


def _outcome(topics: dict[str, list[Any]], slip_mm: float) -> str:
    objects = topics.get("/sim/object", [])
    config = topics["/run/config"][0].message if topics.get("/run/config") else {}
    lift_height = float(config.get("lift_height_m", 0.1))
    rise = objects[-1].message["position"][2] - objects[0].message["position"][2] if objects else 0.0
    final_contacts = topics.get("/sim/contacts", [])
    touching = bool(final_contacts and final_contacts[-1].message["contacts"])
    if (lift_height >= 0.01 and rise < 0.5 * lift_height) or not touching:
        return "dropped"
    return "slipped" if slip_mm >= SLIPPED_MM else "held"
