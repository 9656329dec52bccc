"""The study's reports: the paper's tables (SR and mean ± std of the errors over successes), Fig. 6 and
the markdown and JSON files of `coorgrasp bench grasps`, all from episode records (`tools.study.engine`).

`OUT/report.md`, `OUT/report.json`, `OUT/fig6.png` are rendered from the whole `OUT/episodes.jsonl`
(the final record per id); errors are left out, and so are episodes whose pre-grasp already collided.
Beside the paper's tables: the controller's own verdict (held / slipped / dropped, told from touch and
joints) against the simulator's, per noise scale.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coorgrasp_rt.outcome import OUTCOMES
from tools.study.claims import evaluate
from tools.study.claims import render as render_claims
from tools.study.spec import METHOD_ORDER, PAPER_HANDS
from tools.study.store import EPISODES_FILE, episodes_file, last_rate, read_records

METHOD_LABELS = {
    "open-loop": "Open-loop",
    "feedback": "Feedback control",
    "no-arm": "W/o arm motion",
    "independent-forces": "Independ. forces",
    "coorgrasp": "Ours (CoorGrasp)",
}
HAND_LABELS = {"shadow": "Shadow", "allegro": "Allegro", "leap": "LEAP"}
REPORT_MD, REPORT_JSON, FIG6_PNG = "report.md", "report.json", "fig6.png"
RESULT_KEYS = ("hand", "method", "offset_m", "noise", "episodes", "sr", "pos_mm_mean", "pos_mm_std")
RESULT_KEYS += ("rot_deg_mean", "rot_deg_std", "wrench_mean", "wrench_std")


def _mean_std(values: Iterable[float | None]) -> tuple[float | None, float | None]:
    data = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if data.size == 0:
        return None, None
    return float(data.mean()), float(data.std())


def summarize(results: Sequence[dict[str, Any]], by: Sequence[str] = ("method",)) -> list[dict[str, Any]]:
    """Rows per group of "ok" records: episodes, success rate [%], mean/std of the metrics over successes.

    Groups by record fields; "offset_m" is the offset's norm to 0.1 mm, so the directions of one
    distance pool. The std is the population std (paper §V).
    """
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for result in results:
        key = tuple(_group_value(result, k) for k in by)
        groups.setdefault(key, []).append(result)
    rows = []
    for key, members in groups.items():
        ok = [r for r in members if r["success"]]
        pos = _mean_std(r.get("pos_err_mm") for r in ok)
        rot = _mean_std(r.get("rot_err_deg") for r in ok)
        wrench = _mean_std(r.get("wrench") for r in ok)
        row = dict(zip(by, key, strict=True))
        row.update(
            episodes=len(members),
            sr=100.0 * len(ok) / len(members),
            pos_mm_mean=pos[0],
            pos_mm_std=pos[1],
            rot_deg_mean=rot[0],
            rot_deg_std=rot[1],
            wrench_mean=wrench[0],
            wrench_std=wrench[1],
            faults=sum(1 for r in members if r.get("fault")),
        )
        rows.append(row)
    return rows


def _group_value(record: dict[str, Any], key: str) -> Any:
    if key == "offset_m":
        return round(float(np.hypot(*record.get("offset", (0.0, 0.0)))), 4)
    return record.get(key)


def _pm(mean: float | None, std: float | None, digits: int) -> str:
    if mean is None:
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def markdown_table(rows: Sequence[dict[str, Any]], by: Sequence[str] = ("method",)) -> str:
    """The paper's table layout: SR, Pos. (mm), Rot. (°), Wrench as mean ± std."""
    header = [*by, "episodes", "SR (%)", "Pos. (mm)", "Rot. (°)", "Wrench"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [str(row[k]) for k in by] + [
            str(row["episodes"]),
            f"{row['sr']:.1f}",
            _pm(row["pos_mm_mean"], row["pos_mm_std"], 1),
            _pm(row["rot_deg_mean"], row["rot_deg_std"], 1),
            _pm(row["wrench_mean"], row["wrench_std"], 2),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _order(rows: list[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    def rank(row: dict[str, Any]) -> tuple:
        out = []
        for k in keys:
            v = row[k]
            if k == "method":
                out.append(METHOD_ORDER.index(v) if v in METHOD_ORDER else len(METHOD_ORDER))
            elif k == "hand":
                out.append(PAPER_HANDS.index(v) if v in PAPER_HANDS else len(PAPER_HANDS))
            out.append(v)
        return tuple(out)

    return sorted(rows, key=rank)


def outcome_scores(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per noise scale: the verdict told from touch against the simulator's (episodes that have both)."""
    rows = []
    for noise in sorted({r["noise"] for r in records}):
        pairs = [((r.get("slip_truth") or {}).get("outcome"), r.get("outcome")) for r in records if r["noise"] == noise]
        pairs = [(truth, told) for truth, told in pairs if truth in OUTCOMES and told in OUTCOMES]
        if not pairs:
            continue
        confusion = {truth: {told: 0 for told in OUTCOMES} for truth in OUTCOMES}
        for truth, told in pairs:
            confusion[truth][told] += 1
        correct = sum(confusion[o][o] for o in OUTCOMES)
        rows.append({"noise": noise, "episodes": len(pairs), "accuracy": correct / len(pairs), "confusion": confusion})
    return rows


def build_report(records: dict[str, dict[str, Any]], episodes_per_s: float | None = None) -> dict[str, Any]:
    """Table II, Fig. 6 and Table IV data from the final record per episode id."""
    all_records = list(records.values())
    ok = [r for r in all_records if r.get("status") == "ok"]
    kept = [r for r in ok if not r.get("pregrasp_collides")]
    counts = {
        "episodes": len(all_records),
        "completed": len(ok),
        "errors": len(all_records) - len(ok),
        "filtered_pregrasp_collides": len(ok) - len(kept),
        "evaluated": len(kept),
    }
    by_all = ("hand", "method", "offset_m", "noise")
    results = _order(summarize(kept, by=by_all), by_all)
    unperturbed = [r for r in kept if r["offset_m"] == 0 and r["noise"] == 0]
    table2 = _order(summarize(unperturbed, ("hand", "method")), ("hand", "method"))
    noise_free = [r for r in kept if r["noise"] == 0]
    fig6 = _order(summarize(noise_free, ("method", "offset_m")), ("method", "offset_m"))
    fig6_by_hand = _order(summarize(noise_free, ("hand", "method", "offset_m")), ("hand", "method", "offset_m"))
    table4 = []
    if any(r["noise"] > 0 for r in kept):
        subset = [r for r in kept if r["method"] == "coorgrasp"]
        table4 = _order(summarize(subset, ("noise", "offset_m")), ("noise", "offset_m"))
    report = {
        "results": [{k: row[k] for k in RESULT_KEYS} for row in results],
        "episodes_per_s": episodes_per_s,
        "counts": counts,
        "hands": [h for h in PAPER_HANDS if any(r["hand"] == h for r in kept)]
        + sorted({r["hand"] for r in kept} - set(PAPER_HANDS)),
        "table2": table2,
        "fig6": fig6,
        "fig6_by_hand": fig6_by_hand,
        "table4": table4,
        "outcome": outcome_scores(kept),
    }
    report["claims"] = [verdict.to_json() for verdict in evaluate(report)]
    return report


def _cells(row: dict[str, Any] | None) -> list[str]:
    if row is None:
        return ["—", "—", "—", "—"]
    return [
        f"{row['sr']:.1f} ({row['episodes']})",
        _pm(row["pos_mm_mean"], row["pos_mm_std"], 1),
        _pm(row["rot_deg_mean"], row["rot_deg_std"], 1),
        _pm(row["wrench_mean"], row["wrench_std"], 2),
    ]


def _method_label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def render_markdown(report: dict[str, Any]) -> str:
    c = report["counts"]
    lines = [
        "# coorgrasp bench grasps",
        "",
        f"{c['episodes']} episodes recorded: {c['completed']} completed, {c['errors']} errors (re-run to retry); "
        f"{c['filtered_pregrasp_collides']} filtered out (pre-grasp in collision at that offset); "
        f"{c['evaluated']} evaluated. SR (%) with the number of episodes in brackets; Pos. (mm), Rot. (°) "
        "and Wrench are mean ± std over successful episodes.",
    ]
    if report.get("episodes_per_s"):
        lines.append(f"Last pass: {report['episodes_per_s']:.2f} episodes/s.")
    hands = report["hands"]
    lines += ["", "## Table II: shape uncertainty (offset 0, no force noise)", ""]
    if report["table2"]:
        header = ["Method"] + [f"{HAND_LABELS.get(h, h)} {m}" for h in hands for m in ("SR", "Pos.", "Rot.", "Wrench")]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        index = {(r["hand"], r["method"]): r for r in report["table2"]}
        methods = [m for m in METHOD_ORDER if any(k[1] == m for k in index)]
        methods += sorted({k[1] for k in index} - set(METHOD_ORDER))
        for m in methods:
            cells = [_method_label(m)] + [x for h in hands for x in _cells(index.get((h, m)))]
            lines.append("| " + " | ".join(cells) + " |")
    else:
        lines.append("(no unperturbed, noise-free episodes)")
    lines += ["", "## Fig. 6: position uncertainty (noise 0, pooled over hands: " + ", ".join(hands) + ")", ""]
    if report["fig6"]:
        header = ["Method", "offset", "SR (%) (episodes)", "Pos. (mm)", "Rot. (°)", "Wrench"]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for r in report["fig6"]:
            lines.append(
                "| " + " | ".join([_method_label(r["method"]), f"{r['offset_m'] * 100:g} cm", *_cells(r)]) + " |"
            )
        lines += ["", f"![Fig. 6]({FIG6_PNG})"]
    else:
        lines.append("(no noise-free episodes)")
    by_hand = report.get("fig6_by_hand") or []
    if len(hands) > 1 and by_hand:
        lines += ["", "## Fig. 6 per hand (noise 0)", ""]
        header = ["Method", "offset"] + [
            f"{HAND_LABELS.get(h, h)} {m}" for h in hands for m in ("SR", "Pos.", "Rot.", "Wrench")
        ]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        index = {(r["hand"], r["method"], r["offset_m"]): r for r in by_hand}
        for r in report["fig6"]:
            m, d = r["method"], r["offset_m"]
            cells = [_method_label(m), f"{d * 100:g} cm"] + [x for h in hands for x in _cells(index.get((h, m, d)))]
            lines.append("| " + " | ".join(cells) + " |")
    if report["table4"]:
        lines += ["", "## Table IV: force-sensing noise (CoorGrasp, pooled over hands)", ""]
        header = ["Noise scale", "offset", "SR (%) (episodes)", "Pos. (mm)", "Rot. (°)", "Wrench"]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for r in report["table4"]:
            lines.append("| " + " | ".join([f"{r['noise']:g}", f"{r['offset_m'] * 100:g} cm", *_cells(r)]) + " |")
    if report.get("outcome"):
        lines += ["", "## The outcome told from touch against ground truth (all methods)", ""]
        header = ["Noise scale", "episodes", "accuracy (%)"] + [
            f"{truth} told {'/'.join(OUTCOMES)}" for truth in OUTCOMES
        ]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for r in report["outcome"]:
            told = ["/".join(str(r["confusion"][truth][o]) for o in OUTCOMES) for truth in OUTCOMES]
            lines.append(
                "| " + " | ".join([f"{r['noise']:g}", str(r["episodes"]), f"{100 * r['accuracy']:.1f}", *told]) + " |"
            )
    lines += render_claims(report.get("claims", []))
    return "\n".join(lines) + "\n"


def plot_fig6(report: dict[str, Any], output: Path) -> None:
    """Fig. 6: SR and the three error metrics per method, one bar per offset distance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = report["fig6"]
    methods = [m for m in METHOD_ORDER if any(r["method"] == m for r in rows)]
    methods += sorted({r["method"] for r in rows} - set(METHOD_ORDER))
    distances = sorted({r["offset_m"] for r in rows})
    index = {(r["method"], r["offset_m"]): r for r in rows}
    panels = [
        ("sr", None, "success rate [%]"),
        ("pos_mm_mean", "pos_mm_std", "object position error [mm]"),
        ("rot_deg_mean", "rot_deg_std", "object rotation error [°]"),
        ("wrench_mean", "wrench_std", "normalized wrench"),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(15, 4.2))
    x = np.arange(len(methods))
    width = 0.8 / max(1, len(distances))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (key, std_key, label) in zip(axes, panels, strict=True):
        for j, d in enumerate(distances):
            values = [index.get((m, d), {}).get(key) for m in methods]
            errs = [index.get((m, d), {}).get(std_key) if std_key else None for m in methods]
            heights = [np.nan if v is None else v for v in values]
            yerr = None if std_key is None else [0.0 if e is None else e for e in errs]
            ax.bar(
                x + (j - (len(distances) - 1) / 2) * width,
                heights,
                width,
                yerr=yerr,
                capsize=3,
                color=colors[j % len(colors)],
                label=f"{d * 100:g} cm",
                error_kw={"elinewidth": 0.8},
            )
        ax.set_xticks(x, [_method_label(m).replace(" (CoorGrasp)", "") for m in methods], rotation=30, ha="right")
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
        ax.set_ylim(bottom=0)
        if key == "sr":
            ax.set_ylim(0, 120)
            ax.set_yticks(range(0, 101, 20))
    axes[0].legend(title="object offset", fontsize=8, loc="upper center", ncol=len(distances))
    hands = ", ".join(HAND_LABELS.get(h, h) for h in report["hands"])
    fig.suptitle(f"Position uncertainty, averaged over hands ({hands}); mean ± std over successes")
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)


def write_report(out: Path, episodes_per_s: float | None = None) -> dict[str, Any]:
    """Render `OUT/report.md`, `OUT/report.json` and `OUT/fig6.png` from `OUT/episodes.jsonl` (or its `.gz`)."""
    records, _ = read_records(episodes_file(out) or out / EPISODES_FILE)
    if episodes_per_s is None:
        episodes_per_s = last_rate(out)
    report = build_report(records, episodes_per_s)
    report["markdown"] = render_markdown(report)
    (out / REPORT_MD).write_text(report["markdown"])
    (out / REPORT_JSON).write_text(json.dumps({k: v for k, v in report.items() if k != "markdown"}, indent=2) + "\n")
    if report["fig6"]:
        plot_fig6(report, out / FIG6_PNG)
    return report
