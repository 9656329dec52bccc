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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from coorgrasp_rt.outcome import SLIPPED_MM

ONSET_MM = 1.0
"""Slip [mm] that counts as its onset (the soft contacts' creep under load stays well below)."""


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

    def to_json(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome,
            "slip_mm": self.slip_mm,
            "onset_s": self.onset_s,
            "response_s": self.response_s,
            "latency_periods": self.latency_periods,
            "at_limit": self.at_limit,
        }


def response(topics: dict[str, list[Any]], truth: SlipTruth, period: float) -> SlipTruth:
    """`truth` with the slip controller's first F_des increase after the onset (from `/controller/step`).

    An increase counts from one period before the onset on (the controller may see the load coming before
    the object moves); the latency is max(0, response − onset) in periods. None without onset or answer.
    """
    if truth.onset_s is None:
        return truth
    steps = topics.get("/controller/step", [])
    if not steps:
        return truth
    t0 = steps[0].time
    previous = None
    at_onset = None
    for record in steps:
        slip = record.message.get("slip")
        if not slip:
            continue
        f_des = float(slip["f_des"])
        t = record.time - t0
        if at_onset is None and t >= truth.onset_s - 1e-9:
            at_onset = slip
        if previous is not None and f_des > previous + 1e-6 and t >= truth.onset_s - period - 1e-9:
            latency = max(0.0, t - truth.onset_s) / period
            return SlipTruth(truth.outcome, truth.slip_mm, truth.onset_s, t, round(latency, 3))
        previous = f_des
    capped = at_onset is not None and float(at_onset["f_des"]) >= 0.99 * float(at_onset.get("limit", float("inf")))
    return SlipTruth(truth.outcome, truth.slip_mm, truth.onset_s, at_limit=capped)


def slip_truth(topics: dict[str, list[Any]], pad_links: tuple[str, ...] | None = None) -> SlipTruth:
    """Ground truth from a run's channels (`/controller/step`, `/sim/grip`, `/sim/contacts`, `/sim/object`,
    `/run/config`); times are reported from the first control step, like the phase times."""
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
    return SlipTruth(
        outcome=_outcome(topics, float(slips[-1])),
        slip_mm=float(slips[-1]),
        onset_s=None if onset is None else onset - t0,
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
