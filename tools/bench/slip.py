"""`coorgrasp bench slip`: slip-aware lift and hold, measured over mass × friction × pull.

Every case is one in-process dry run (simulated Tac3D, built-in plans) of the CoorGrasp controller,
run with slip control and with the paper's frozen hand; the slip-controlled ones run again at 100 Hz.
From each run: success (paper §V), the simulator's slip of the object in the fingertips during lift and
hold and its onset, the controller's first grip-force increase after that onset, and the controller's
own verdict (held / slipped / dropped, from touch and joints) against the simulator's, and whether any grip
within the controller's bound could have carried the load at the simulated friction (`SlipTruth.beyond_bound`).
Reported: success rate and mean slip with and without slip control (and without the drops beyond the
bound), the latency from slip onset to the force increase in control periods (p50, p99) at 10 and 100 Hz,
the outcome's confusion table and accuracy, and the two targets' cells (0.4 kg at μ 0.4; the normal 0.1 kg
cases).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coorgrasp_rt.outcome import OUTCOMES
from tools.logs.mcap_log import finite_json

OBJECTS = ("box", "cylinder", "sphere")
MASSES = (0.1, 0.25, 0.4, 0.7)
FRICTIONS = (0.3, 0.4, 0.6)
PULLS = (None, "0,0,-2@7.4")
"""None, and a 2 N downward tug for 0.5 s starting 6.6 s in (the default grasp holds from 7.2 s to 8.3 s)."""
RATES = (10.0, 100.0)
QUICK = {"objects": ("box",), "masses": (0.1, 0.4), "frictions": (0.4,), "pulls": (None,)}
NORMAL_MASS, NORMAL_MIN_FRICTION = 0.1, 0.5


@dataclass(frozen=True)
class SlipCase:
    """One dry run of the grid (picklable: it crosses to a worker process)."""

    object: str
    mass: float
    friction: float
    pull: str | None
    slip_control: bool
    rate_hz: float


def grid(
    objects: Sequence[str] = OBJECTS,
    masses: Sequence[float] = MASSES,
    frictions: Sequence[float] = FRICTIONS,
    pulls: Sequence[str | None] = PULLS,
) -> list[SlipCase]:
    """Every scenario with and without slip control at 10 Hz, and with it at 100 Hz (for the latency)."""
    cases = []
    for obj in objects:
        for mass in masses:
            for friction in frictions:
                for pull in pulls:
                    cases.append(SlipCase(obj, mass, friction, pull, True, RATES[0]))
                    cases.append(SlipCase(obj, mass, friction, pull, False, RATES[0]))
                    cases.append(SlipCase(obj, mass, friction, pull, True, RATES[1]))
    return cases


CARRY_FIELDS = ("required_grip_n", "carriable", "grip_bound_n", "required_torque_nm", "torque_limit_nm")
"""Of a drop, what carrying it needed beside the controller's bounds (`tools.logs.slip_truth.carry`)."""


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """Run one case in process (in a worker); its record: the case, the metrics, outcome and truth."""
    from sim_backends.pull import parse_pull
    from tools.apps.dryrun import DryRunConfig, run_dryrun

    cfg = DryRunConfig(
        object=case["object"],
        object_mass=case["mass"],
        object_friction=case["friction"],
        pull=parse_pull(case["pull"]) if case["pull"] else None,
        slip_control=case["slip_control"],
        control_rate_hz=case["rate_hz"],
        log_mode="memory",
    )
    result = run_dryrun(cfg)
    truth = result.slip_truth
    scored = None if truth is None else truth.to_json()
    grasp = result.grasp
    return {
        **case,
        "success": result.success,
        "pos_err_mm": result.metrics.pos_err_mm,
        "rot_err_deg": result.metrics.rot_err_deg,
        "fault": result.fault,
        "outcome": None if grasp is None else grasp.outcome,
        "slip_mm": None if grasp is None else grasp.slip_mm,
        "evidence": None if grasp is None else grasp.evidence,
        "truth_outcome": None if truth is None else truth.outcome,
        "truth_slip_mm": None if truth is None else truth.slip_mm,
        "truth_path_mm": None if truth is None else truth.path_mm,  # the path slid: jitter included
        "onset_s": None if truth is None else truth.onset_s,
        "latency_periods": None if truth is None else truth.latency_periods,
        "at_limit": False if truth is None else truth.at_limit,
        **{key: scored[key] if scored else None for key in CARRY_FIELDS},
        "beyond_bound": False if truth is None else truth.beyond_bound,
        "end_s": result.phase_start_s.get("done", result.sim_time_s),  # the run's end, loop time base
        "wall_time_s": result.wall_time_s,
    }


def _rate(records: Sequence[dict[str, Any]]) -> float | None:
    return 100.0 * float(np.mean([r["success"] for r in records])) if records else None


def _mean(values: Sequence[float | None]) -> float | None:
    data = [v for v in values if v is not None]
    return float(np.mean(data)) if data else None


def side(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Success rate [%] and the mean slip [mm] of the objects still carried at the end (a drop's
    "slip" is the whole fall), with the number of runs and drops; of the drops, those no grip within the
    controller's bound could have prevented (`SlipTruth.beyond_bound`), and the success rate without them."""
    carried = [r["truth_slip_mm"] for r in records if r["truth_outcome"] in ("held", "slipped")]
    bounded = any(r["slip_control"] for r in records)  # the frozen lift has no grip bound of its own: None
    return {
        "sr": _rate(records),
        "slip_mm_mean": _mean(carried),
        "runs": len(records),
        "dropped": sum(r["truth_outcome"] == "dropped" for r in records),
        "dropped_beyond_bound": (
            sum(r["truth_outcome"] == "dropped" and bool(r.get("beyond_bound")) for r in records) if bounded else None
        ),
        "sr_within_bound": _rate([r for r in records if not r.get("beyond_bound")]) if bounded else None,
    }


def latency(records: Sequence[dict[str, Any]], rate_hz: float) -> dict[str, Any]:
    """p50 / p99 of the onset → first force increase latency [control periods] of the slip-controlled runs,
    over the answered onsets; and `p50_with_unanswered` / `p99_with_unanswered`, where an onset never answered
    counts as answered at the run's end (a lower bound on a latency it never had), so that silence does not
    read better than a late answer. Onsets met with the grip at its bound are counted apart in both."""
    slipped = [r for r in records if r["slip_control"] and r["rate_hz"] == rate_hz and r["onset_s"] is not None]
    values = [r["latency_periods"] for r in slipped if r["latency_periods"] is not None]
    capped = sum(1 for r in slipped if r["latency_periods"] is None and r["at_limit"])
    silent = [
        max(0.0, (float(r["end_s"]) - float(r["onset_s"])) * rate_hz)
        for r in slipped
        if r["latency_periods"] is None and not r["at_limit"] and r.get("end_s") is not None
    ]
    out: dict[str, Any] = {
        "p50": None,
        "p99": None,
        "onsets": len(slipped),
        "at_limit": capped,  # no increase possible: the grip was at F_max or the torque limit already
        "unanswered": len(slipped) - len(values) - capped,
        "p50_with_unanswered": None,
        "p99_with_unanswered": None,
    }
    if values:
        out.update(p50=float(np.percentile(values, 50)), p99=float(np.percentile(values, 99)))
    if values or silent:
        strict = [*values, *silent]
        out.update(
            p50_with_unanswered=float(np.percentile(strict, 50)), p99_with_unanswered=float(np.percentile(strict, 99))
        )
    return out


def confusion(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Counts of (ground truth → the controller's verdict) over the runs that lifted."""
    table = {truth: dict.fromkeys(OUTCOMES, 0) for truth in OUTCOMES}
    for r in records:
        if r["truth_outcome"] in table and r["outcome"] in OUTCOMES:
            table[r["truth_outcome"]][r["outcome"]] += 1
    return table


def accuracy(records: Sequence[dict[str, Any]]) -> float | None:
    judged = [r for r in records if r["truth_outcome"] in OUTCOMES and r["outcome"] in OUTCOMES]
    return float(np.mean([r["outcome"] == r["truth_outcome"] for r in judged])) if judged else None


def cell(records: Sequence[dict[str, Any]], mass: float | None, friction: float | None, **match: Any) -> dict:
    """With / without slip control on the 10 Hz runs of one mass and friction (None: any)."""
    chosen = [
        r
        for r in records
        if r["rate_hz"] == RATES[0]
        and (mass is None or r["mass"] == mass)
        and (friction is None or r["friction"] == friction)
        and all(r[k] == v for k, v in match.items())
    ]
    out = {}
    for label, control in (("with", True), ("without", False)):
        runs = [r for r in chosen if r["slip_control"] is control]
        out[label] = {
            **side(runs),
            "pos_err_mm": _mean([r["pos_err_mm"] for r in runs if r["success"]]),
            "rot_err_deg": _mean([r["rot_err_deg"] for r in runs if r["success"]]),
        }
    return out


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The documented `--json` object (see the module docstring), plus the target cells and the table."""
    ten = [r for r in records if r["rate_hz"] == RATES[0]]
    normal = [r for r in ten if r["mass"] == NORMAL_MASS and r["friction"] >= NORMAL_MIN_FRICTION]
    return {
        "with": side([r for r in ten if r["slip_control"]]),
        "without": side([r for r in ten if not r["slip_control"]]),
        "outcome_accuracy": accuracy(records),
        "latency_periods": {f"{rate:g}": latency(records, rate) for rate in RATES},
        "confusion": confusion(records),
        "targets": {
            "heavy_0.4kg_mu0.4": cell(records, 0.4, 0.4),
            "normal_0.1kg_mu0.5+": cell(normal, None, None),
        },
        "cases": list(records),
    }


def _fmt(value: Any, spec: str = ".1f") -> str:
    return "–" if value is None else format(value, spec)


def _bound_cell(side_: dict[str, Any]) -> str:
    """The drops beyond the grip bound and the SR without them (the frozen lift has no bound: –)."""
    beyond = side_["dropped_beyond_bound"]
    return f"{'–' if beyond is None else beyond} | {_fmt(side_['sr_within_bound'])}"


def markdown(summary: dict[str, Any]) -> str:
    """The report as markdown tables (what docs/results.md shows)."""
    accuracy_ = summary["outcome_accuracy"]
    lines = [
        "| slip control | runs | SR (%) | slip (mm, carried) | dropped | beyond the grip bound | SR within it (%) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label in ("with", "without"):
        s = summary[label]
        lines.append(
            f"| {label} | {s['runs']} | {_fmt(s['sr'])} | {_fmt(s['slip_mm_mean'])} | {s['dropped']} | "
            f"{_bound_cell(s)} |"
        )
    lines += [
        "",
        "| target cell | slip control | runs | SR (%) | slip (mm) | pos. (mm) | rot. (°) | beyond the grip bound |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, c in summary["targets"].items():
        for label in ("with", "without"):
            s = c[label]
            beyond = "–" if s["dropped_beyond_bound"] is None else s["dropped_beyond_bound"]
            lines.append(
                f"| {name} | {label} | {s['runs']} | {_fmt(s['sr'])} | {_fmt(s['slip_mm_mean'])} | "
                f"{_fmt(s['pos_err_mm'])} | {_fmt(s['rot_err_deg'])} | {beyond} |"
            )
    lines += [
        "",
        "| rate | slip onsets | answered | at the force limit | unanswered | latency p50 (periods) | p99 "
        "| p50, p99 with the unanswered at the run's end |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for rate, lat in summary["latency_periods"].items():
        answered = lat["onsets"] - lat["unanswered"] - lat["at_limit"]
        lines.append(
            f"| {rate} Hz | {lat['onsets']} | {answered} | {lat['at_limit']} | {lat['unanswered']} | "
            f"{_fmt(lat['p50'], '.2f')} | {_fmt(lat['p99'], '.2f')} | "
            f"{_fmt(lat['p50_with_unanswered'], '.2f')}, {_fmt(lat['p99_with_unanswered'], '.2f')} |"
        )
    lines += ["", "| truth ↓ / told → | " + " | ".join(OUTCOMES) + " |", "|---" * (len(OUTCOMES) + 1) + "|"]
    for truth, row in summary["confusion"].items():
        lines.append(f"| {truth} | " + " | ".join(str(row[o]) for o in OUTCOMES) + " |")
    lines += [
        "",
        f"outcome accuracy: {_fmt(None if accuracy_ is None else 100 * accuracy_)} %",
    ]
    return "\n".join(lines) + "\n"


OUTCOME_COLOURS = {
    "held": "#4caf50", "slipped": "#ffb300", "dropped": "#e53935", "beyond": "#9e9e9e", "never lifted": "#eceff1",
}  # fmt: skip
PANELS = (("with slip control, 10 Hz", True, RATES[0]), ("frozen lift, 10 Hz", False, RATES[0]),
          ("with slip control, 100 Hz", True, RATES[1]))  # fmt: skip


def plot(records: Sequence[dict[str, Any]], output: str | Path) -> Path:
    """The grid at a glance (PNG): per panel (slip control at 10 Hz, the frozen lift, slip control at 100 Hz)
    one cell per object × mass (rows) and friction × pull (columns), coloured by the simulator's outcome,
    grey for a drop beyond the grip bound, pale for a run that never lifted; the cell says the slip [mm] or ✕
    (– for no lift), and a black frame marks a verdict from touch that differs from the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    rows = sorted({(r["object"], r["mass"]) for r in records}, key=lambda k: (OBJECTS.index(k[0]), k[1]))
    cols = sorted({(r["friction"], r["pull"] or "") for r in records})
    index = {(r["object"], r["mass"], r["friction"], r["pull"] or "", r["slip_control"], r["rate_hz"]): r
             for r in records}  # fmt: skip
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 0.42 * len(rows) + 2.2), sharey=True)
    for ax, (title, control, rate) in zip(axes, PANELS, strict=True):
        chosen = [r for r in records if r["slip_control"] is control and r["rate_hz"] == rate]
        wrong: list[tuple[int, int]] = []  # framed after every cell is drawn, so no neighbour covers a frame
        for i, (obj, mass) in enumerate(rows):
            for j, (mu, pull) in enumerate(cols):
                r = index.get((obj, mass, mu, pull, control, rate))
                if r is None:
                    continue
                truth = r["truth_outcome"] or "never lifted"  # a fault before the lift, or a run that failed
                colour = OUTCOME_COLOURS["beyond" if r.get("beyond_bound") else truth]
                ax.add_patch(Rectangle((j, i), 1, 1, facecolor=colour, edgecolor="white", lw=1.0))
                if r["outcome"] is not None and r["outcome"] != r["truth_outcome"]:
                    wrong.append((j, i))
                slip_mm = r["truth_slip_mm"]
                label = "✕" if truth == "dropped" else ("–" if slip_mm is None else f"{slip_mm:.1f}")
                ax.text(j + 0.5, i + 0.5, label, ha="center", va="center", fontsize=7)
        for j, i in wrong:
            ax.add_patch(Rectangle((j + 0.04, i + 0.04), 0.92, 0.92, fill=False, edgecolor="black", lw=2.0))
        sr = _rate(chosen)
        ax.set_title(f"{title}\nSR {_fmt(sr)} % of {len(chosen)}", fontsize=9)
        ax.set_xlim(0, len(cols))
        ax.set_ylim(len(rows), 0)
        ax.set_xticks([j + 0.5 for j in range(len(cols))])
        ax.set_xticklabels([f"μ {mu:g}\n{'tug' if pull else 'no pull'}" for mu, pull in cols], fontsize=7)
        ax.set_yticks([i + 0.5 for i in range(len(rows))])
        ax.set_yticklabels([f"{obj} {mass:g} kg" for obj, mass in rows], fontsize=7)
        ax.tick_params(length=0)
    shown = [n for n in OUTCOME_COLOURS if n != "never lifted" or any(r["truth_outcome"] is None for r in records)]
    legend = [Patch(color=OUTCOME_COLOURS[n], label=n if n != "beyond" else "dropped, beyond the grip bound")
              for n in shown]  # fmt: skip
    legend.append(Patch(facecolor="white", edgecolor="black", lw=2.0, label="told otherwise from touch"))
    fig.legend(handles=legend, loc="lower center", ncol=len(legend), fontsize=8, frameon=False)
    fig.suptitle("bench slip: the simulator's outcome (slip in mm over the fingertips)", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    path = Path(output)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(
    workers: int = 2,
    quick: bool = False,
    json_output: bool = False,
    progress: bool = True,
    axes: dict[str, Any] | None = None,
    plot_path: str | Path | None = None,
) -> dict[str, Any]:
    """Run the grid (the quick one, or the default with `axes` — objects, masses, frictions, pulls — replaced,
    e.g. a held-out grid) on `workers` processes; print the report (and draw `plot` into `plot_path`);
    return the summary."""
    from tools.study.executor import Executor, Failed, Progress

    cases = grid(**QUICK) if quick else grid(**(axes or {}))
    records: list[dict[str, Any]] = []
    bar = Progress(len(cases), enabled=progress, label="bench slip", unit="run")  # on stderr: --json stays clean
    try:
        with Executor(run_case, workers, preload=("tools.apps.dryrun",)) as executor:
            for (case,), outcome in executor.run([(asdict(c),) for c in cases], bar, ordered=True):
                if isinstance(outcome, Failed):
                    raise RuntimeError(f"bench slip: case {case} failed: {outcome.message}")
                records.append(outcome)
    finally:
        bar.close()
    summary = summarize(records)
    if plot_path is not None:
        plot(records, plot_path)
    if json_output:
        keys = ("with", "without", "outcome_accuracy", "latency_periods", "confusion", "targets", "cases")
        print(json.dumps(finite_json({k: summary[k] for k in keys}), indent=2, allow_nan=False, default=float))
    else:
        print(markdown(summary), end="")
    return summary
