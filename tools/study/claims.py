"""The paper's claims about its simulation study (§V-A, Table II, Fig. 6, Table IV), tested on a report.

Each claim is a set of comparisons between two cells of a table (method × hand × offset, or noise
scale). A comparison of means counts as a difference only beyond two standard errors (over the
successful episodes; for success rates the binomial standard error): `holds`, `fails`, or
`within noise`. A claim is `confirmed` when every comparison holds, `refuted` when one fails, and
`not shown` when none fails but some are within noise. "Similar" (Table II's claim 1) holds within the tolerances of
`SIMILAR`; "not much affected" (Table IV) within those of `NOISE_TOLERANCE`. These tolerances are
this module's reading of the paper's words, stated beside every verdict.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

OURS = "coorgrasp"
BASELINES = ("open-loop", "feedback", "independent-forces")  # Table II's claim 2: "other baselines"
ALL_METHODS = ("open-loop", "feedback", "no-arm", "independent-forces", OURS)
MOVEMENT = ("pos_mm", "rot_deg")
METRICS = ("sr", "pos_mm", "rot_deg", "wrench")
LOWER_IS_BETTER = {"sr": False, "pos_mm": True, "rot_deg": True, "wrench": True}
SIMILAR = {"sr": 3.0, "pos_mm": 1.0, "rot_deg": 1.0, "wrench": 0.03}
NOISE_TOLERANCE = {"sr": 2.0, "pos_mm": 1.0}  # "not affected much": SR down ≤ 2 points, position up ≤ 1 mm
UNITS = {"sr": "%", "pos_mm": "mm", "rot_deg": "°", "wrench": ""}
Z = 2.0  # standard errors a difference must exceed


@dataclass(frozen=True)
class Comparison:
    text: str
    outcome: str  # holds / fails / within noise


@dataclass
class Verdict:
    claim: str
    scope: str
    comparisons: list[Comparison] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        outcomes = [c.outcome for c in self.comparisons]
        if not outcomes:
            return "no data"
        if "fails" in outcomes:
            return f"refuted ({outcomes.count('fails')} of {len(outcomes)} comparisons fail)"
        if all(o == "holds" for o in outcomes):
            return "confirmed"
        return f"not shown ({outcomes.count('holds')} of {len(outcomes)} hold, the rest within noise)"

    def to_json(self) -> dict[str, Any]:
        return {
            "claim": self.claim,
            "scope": self.scope,
            "verdict": self.verdict,
            "comparisons": [{"text": c.text, "outcome": c.outcome} for c in self.comparisons],
        }


def _value(row: dict[str, Any], metric: str) -> float | None:
    return row.get("sr") if metric == "sr" else row.get(f"{metric}_mean")


def _se(row: dict[str, Any], metric: str) -> float:
    n = max(1, int(row["episodes"]))
    if metric == "sr":
        p = row["sr"] / 100.0
        return 100.0 * math.sqrt(max(p * (1 - p), 0.25 / n) / n)  # floor: p = 0 or 1 still has uncertainty
    successes = max(1, round(row["sr"] / 100.0 * n))
    std = row.get(f"{metric}_std") or 0.0
    return std / math.sqrt(successes)


def _fmt(metric: str, value: float) -> str:
    digits = 2 if metric == "wrench" else 1
    return f"{value:.{digits}f}{UNITS[metric]}"


def _beyond(gap: float, se: float) -> str:
    """A gap in favour (> 0) or against, judged against Z standard errors."""
    return "holds" if gap > Z * se else "fails" if gap < -Z * se else "within noise"


def better(a: dict[str, Any], b: dict[str, Any], metric: str, a_name: str, b_name: str) -> Comparison:
    """Is `a` better than `b` on `metric`, beyond Z standard errors?"""
    va, vb = _value(a, metric), _value(b, metric)
    if va is None or vb is None:
        return Comparison(f"{metric}: {a_name} or {b_name} has no successful episode", "within noise")
    gap = (vb - va) if LOWER_IS_BETTER[metric] else (va - vb)
    se = math.hypot(_se(a, metric), _se(b, metric))
    outcome = _beyond(gap, se)
    text = f"{metric} {a_name} {_fmt(metric, va)} vs {b_name} {_fmt(metric, vb)} (2 SE {_fmt(metric, Z * se)})"
    return Comparison(text, outcome)


def similar(
    a: dict[str, Any], b: dict[str, Any], metric: str, a_name: str, b_name: str, tolerance: float
) -> Comparison:
    """Are `a` and `b` within `tolerance` on `metric`? Beyond it but within Z standard errors is not shown."""
    va, vb = _value(a, metric), _value(b, metric)
    if va is None or vb is None:
        return Comparison(f"{metric}: {a_name} or {b_name} has no successful episode", "within noise")
    se = math.hypot(_se(a, metric), _se(b, metric))
    gap = abs(va - vb)
    outcome = "holds" if gap <= tolerance else "within noise" if gap <= Z * se else "fails"
    text = f"{metric} {a_name} {_fmt(metric, va)} vs {b_name} {_fmt(metric, vb)} (tolerance {_fmt(metric, tolerance)})"
    return Comparison(text, outcome)


def _index(rows: Iterable[dict[str, Any]], *keys: str) -> dict[tuple, dict[str, Any]]:
    return {tuple(r[k] for k in keys): r for r in rows}


def _label(method: str) -> str:
    return {"coorgrasp": "ours", "no-arm": "w/o arm", "independent-forces": "indep."}.get(method, method)


def table2_claims(report: dict[str, Any]) -> list[Verdict]:
    """§V-A.1, per hand: Table II's four claims."""
    index = _index(report.get("table2", []), "hand", "method")
    out = []
    for hand in report.get("hands", []):
        cells = {m: index.get((hand, m)) for m in ALL_METHODS}
        if cells[OURS] is None:
            continue
        ours = cells[OURS]
        similar_arm = Verdict("T2.1 ours performs similarly to the baseline without arm motion", hand)
        if cells["no-arm"] is not None:
            similar_arm.comparisons += [
                similar(ours, cells["no-arm"], m, "ours", "w/o arm", SIMILAR[m]) for m in METRICS
            ]
        best = Verdict("T2.2 ours is better than open-loop, feedback control and independent forces", hand)
        for other in BASELINES:
            if cells[other] is not None:
                best.comparisons += [better(ours, cells[other], m, "ours", _label(other)) for m in METRICS]
        feedback_sr = Verdict("T2.3 tactile-feedback methods succeed more often than open-loop", hand)
        unbalanced = Verdict("T2.4 unbalanced forces move the object more than open-loop", hand)
        if cells["open-loop"] is not None:
            for method in ("feedback", "no-arm", "independent-forces", OURS):
                if cells[method] is not None:
                    feedback_sr.comparisons.append(
                        better(cells[method], cells["open-loop"], "sr", _label(method), "open-loop")
                    )
            for method in ("feedback", "independent-forces"):
                if cells[method] is not None:
                    unbalanced.comparisons += [
                        better(cells["open-loop"], cells[method], m, "open-loop", _label(method)) for m in MOVEMENT
                    ]
        out += [similar_arm, best, feedback_sr, unbalanced]
    return out


def _change(zero: dict[str, Any], moved: dict[str, Any], metric: str) -> tuple[float, float] | None:
    """The degradation from 0 cm to the offset (SR points lost, or mm of position error gained) and its SE."""
    va, vb = _value(zero, metric), _value(moved, metric)
    if va is None or vb is None:
        return None
    change = (va - vb) if metric == "sr" else (vb - va)
    return change, math.hypot(_se(zero, metric), _se(moved, metric))


def degrades_less(
    mine: tuple[float, float] | None, theirs: tuple[float, float] | None, metric: str, other: str
) -> Comparison:
    """Is our degradation smaller than `other`'s, beyond Z standard errors?"""
    what = "SR drop" if metric == "sr" else "position error rise"
    if mine is None or theirs is None:
        return Comparison(f"{what}: no successful episode to compare with {other}", "within noise")
    gap = theirs[0] - mine[0]
    se = math.hypot(mine[1], theirs[1])
    outcome = _beyond(gap, se)
    text = f"{what} ours {_fmt(metric, mine[0])} vs {other} {_fmt(metric, theirs[0])} (2 SE {_fmt(metric, Z * se)})"
    return Comparison(text, outcome)


def fig6_claims(report: dict[str, Any]) -> list[Verdict]:
    """§V-A.2, per hand and pooled: Fig. 6's three claims (the largest offset against 0 cm)."""
    scopes: list[tuple[str, dict[tuple, dict[str, Any]]]] = []
    by_hand = _index(report.get("fig6_by_hand", []), "hand", "method", "offset_m")
    for hand in report.get("hands", []):
        scopes.append((hand, {(m, d): r for (h, m, d), r in by_hand.items() if h == hand}))
    scopes.append(("pooled", _index(report.get("fig6", []), "method", "offset_m")))
    out = []
    for scope, cells in scopes:
        distances = sorted({d for _, d in cells if d > 0})
        if not distances or (OURS, 0.0) not in cells or (OURS, distances[-1]) not in cells:
            continue
        d = distances[-1]
        ours_zero, ours_moved = cells[(OURS, 0.0)], cells[(OURS, d)]
        best = Verdict(f"F6.1 at {d * 100:g} cm ours has the highest SR and the lowest movements and wrench", scope)
        least = Verdict("F6.2 ours degrades least from 0 cm", scope)
        arm = Verdict("F6.3 without arm motion degrades more than ours", scope)
        for other in ALL_METHODS:
            if other == OURS or (other, d) not in cells:
                continue
            best.comparisons += [better(ours_moved, cells[(other, d)], m, "ours", _label(other)) for m in METRICS]
            if (other, 0.0) not in cells:
                continue
            for metric in ("sr", "pos_mm"):
                mine = _change(ours_zero, ours_moved, metric)
                theirs = _change(cells[(other, 0.0)], cells[(other, d)], metric)
                comparison = degrades_less(mine, theirs, metric, _label(other))
                least.comparisons.append(comparison)
                if other == "no-arm":
                    arm.comparisons.append(comparison)
        out += [best, least, arm]
    return out


def table4_claims(report: dict[str, Any]) -> list[Verdict]:
    """Appendix, pooled: noise ≤ 0.2 hardly matters; 0.5 moves the object clearly more."""
    index = {r["noise"]: r for r in report.get("table4", []) if r["offset_m"] == 0}
    if 0.0 not in index or len(index) < 2:
        return []
    base = index[0.0]
    small = Verdict(
        "T4.1 force noise up to 0.2 hardly affects the grasp (SR −2 points, position +1 mm at most)", "pooled"
    )
    large = Verdict("T4.2 at noise 0.5 the object moves clearly more", "pooled")
    for noise, row in sorted(index.items()):
        if 0.0 < noise <= 0.2:
            small.comparisons += [
                similar(row, base, m, f"noise {noise:g}", "noise 0", NOISE_TOLERANCE[m]) for m in ("sr", "pos_mm")
            ]
        elif noise >= 0.5:
            large.comparisons.append(better(base, row, "pos_mm", "noise 0", f"noise {noise:g}"))
    return [v for v in (small, large) if v.comparisons]


def evaluate(report: dict[str, Any]) -> list[Verdict]:
    """Every claim the report has the cells for."""
    return table2_claims(report) + fig6_claims(report) + table4_claims(report)


def render(claims: list[dict[str, Any]]) -> list[str]:
    """Markdown lines from `Verdict.to_json()`s: a table of verdicts, then what stands behind each that is not
    confirmed (the comparisons that did not hold)."""
    if not claims:
        return []
    lines = [
        "",
        "## Against the paper's claims",
        "",
        "A difference counts beyond 2 standard errors; the tolerances and rules are in `tools/study/claims.py`.",
        "",
        "| claim | scope | verdict |",
        "|---|---|---|",
    ]
    lines += [f"| {c['claim']} | {c['scope']} | {c['verdict']} |" for c in claims]
    for c in claims:
        if c["verdict"] == "confirmed":
            continue
        lines += ["", f"**{c['claim']} — {c['scope']}: {c['verdict']}.**", ""]
        lines += [f"- {x['outcome']}: {x['text']}" for x in c["comparisons"] if x["outcome"] != "holds"]
    return lines
