"""`coorgrasp log plot RUN.mcap` and `log compare A.mcap B.mcap …`: the paper's Fig. 11 panels.

Panels, all against run time [s], with the lift moment (first `/controller/step` in phase "lift")
as a vertical dotted line:
1. contact normal force per link [N] — sensed contacts (`/contacts`), summed per link;
2. phase-transition criterion ‖w̄‖ of the balance test with ε_b = 0.2 dashed — computed for every
   method alike with `coorgrasp_rt.mpc.balance.balance_test` on the sensed contacts of each control
   step (the controller logs it only while it runs the test); logged values are drawn as dots;
3. hand-base (palm) adjustment [mm] — palm position change from the start, by forward kinematics
   of `/arm/state` on `robot_description.models.robot_model`; the y axis is scaled to the adjustments
   before lifting (the 10 cm lift runs off the top);
4. undesired object movement — position change [mm] (after the lift moment, minus the palm's own
   motion since the lift) and rotation [°] from the start (`/sim/object`);
5. normalized wrench ‖w̄‖ of the ground-truth contact forces (`/sim/contacts`,
   `coorgrasp_rt.metrics.wrench_of_contacts`);
6. with slip control (beyond the paper; steps that carry `slip`), lift and hold: the sensed grip Σ f_n,
   the governor's F_des, its bound and the detector's demand [N], and on the right axis the predicted
   ratio ρ⁺ against the incipient-slip threshold κ μ̂; slip the detector saw is marked, and the title
   gives the outcome told from touch (`/controller/outcome`) beside the simulator's (`/sim/grip`).
`compare` draws one force panel per log (columns) and overlays the other panels, one colour per
method (legend from each log's `/run/config` method).
"""

from __future__ import annotations

import math
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

BALANCE_THRESHOLD = 0.2  # ε_b (paper Appendix I.B)


@dataclass
class RunSeries:
    """The time series of one log that the panels need (NaN where a value does not exist)."""

    label: str
    t0: float
    lift: float | None
    forces: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # link → (t, f_n)
    balance: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))
    balance_logged: tuple[np.ndarray, np.ndarray] | None = None  # what the controller logged
    palm: tuple[np.ndarray, np.ndarray] | None = None  # (t, (N, 3) mm)
    object_pos: tuple[np.ndarray, np.ndarray] | None = None  # (t, mm)
    object_rot: tuple[np.ndarray, np.ndarray] | None = None  # (t, deg)
    wrench: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))
    slip: dict[str, np.ndarray] | None = None  # lift and hold with slip control: "t", "f_des", "limit", …
    slip_events: tuple[np.ndarray, list[str]] | None = None  # (t, what the detector saw) where it saw slip
    verdict: str | None = None  # the outcome from touch, and the simulator's where it has one


SLIP_FIELDS = ("f_des", "limit", "demand", "predicted_ratio", "threshold")


def _short(link: str) -> str:
    names = {"if_ds": "index", "mf_ds": "middle", "rf_ds": "ring", "th_ds": "thumb"}
    tail = link.split("/")[-1]
    return names.get(tail, tail)


def _palm_series(arm_records: list[Any], t0: float) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        from coorgrasp_rt.kinematics import RobotKinematics
        from robot_description.models import HAND_PREFIX, LEAP, robot_model

        names = arm_records[0].message["names"]
        kin = RobotKinematics(robot_model("leap"), names, HAND_PREFIX + LEAP.palm_body)
    except Exception as exc:  # model not loadable (no MENAGERIE_ROOT): leave the panel empty
        print(f"coorgrasp log plot: palm panel skipped ({exc})", file=sys.stderr)
        return None
    times, pos = [], []
    for r in arm_records[:: max(1, len(arm_records) // 400)]:
        kin.set_configuration(np.asarray(r.message["position"], float))
        pos.append(kin.palm_pose()[0])
        times.append(r.time - t0)
    p = np.array(pos)
    return np.array(times), (p - p[0]) * 1e3


def load_series(path: str | Path) -> RunSeries:
    """Read one log into `RunSeries`; raises ValueError if it has no controller steps."""
    from coorgrasp_rt.metrics import quaternion_angle_deg, wrench_of_contacts
    from tools.logs.mcap_log import load_topics

    topics = load_topics(path)
    steps = topics.get("/controller/step", [])
    if not steps:
        raise ValueError(f"{path}: no /controller/step messages (not a run log?)")
    config = topics.get("/run/config", [])
    label = config[0].message.get("method", Path(path).stem) if config else Path(path).stem
    t0 = steps[0].time
    lift = next((r.time - t0 for r in steps if r.message.get("phase") == "lift"), None)
    s = RunSeries(label=str(label), t0=t0, lift=lift)

    contact_records = topics.get("/contacts") or topics.get("/sim/contacts", [])
    per_link: dict[str, list[tuple[float, float]]] = defaultdict(list)
    links = sorted({c["link"] for r in contact_records for c in r.message.get("contacts", [])})
    for r in contact_records:
        sums = dict.fromkeys(links, 0.0)
        for c in r.message.get("contacts", []):
            sums[c["link"]] += float(c["force"][0])
        for link, value in sums.items():
            per_link[link].append((r.time - t0, value))
    s.forces = {_short(k): (np.array(v)[:, 0], np.array(v)[:, 1]) for k, v in per_link.items() if v}

    # The criterion over the whole run, the same way for every method: the balance test on the sensed
    # contacts of each control step. Where the controller itself logged it (approach phase of
    # coorgrasp), those values are kept too and drawn as markers.
    from coorgrasp_rt.mpc.balance import balance_test

    bt, bv = [], []
    for r in topics.get("/contacts", []):
        cs = r.message.get("contacts", [])
        value = np.nan
        if cs:
            value = balance_test([c["position"] for c in cs], [c["frame"] for c in cs]).wrench_norm
        bt.append(r.time - t0)
        bv.append(value if math.isfinite(value) else np.nan)
    s.balance = (np.array(bt), np.array(bv, float))
    logged = [(r.time - t0, r.message["balance"]) for r in steps if isinstance(r.message.get("balance"), int | float)]
    if logged:
        s.balance_logged = (np.array([v[0] for v in logged]), np.array([v[1] for v in logged], float))

    arm = topics.get("/arm/state", [])
    if arm:
        s.palm = _palm_series(arm, t0)

    obj = topics.get("/sim/object", [])
    if obj:
        t = np.array([r.time - t0 for r in obj])
        p = np.array([r.message["position"] for r in obj], float)
        q = np.array([r.message["quaternion"] for r in obj], float)
        dp = (p - p[0]) * 1e3
        if s.lift is not None and s.palm is not None:
            # Undesired movement: after the lift moment, subtract the palm's own motion since then.
            tp, pp = s.palm
            lift_palm = np.array([np.interp(s.lift, tp, pp[:, i]) for i in range(3)])
            carried = np.stack([np.interp(t, tp, pp[:, i]) for i in range(3)], axis=1) - lift_palm
            dp = dp - np.where((t >= s.lift)[:, None], carried, 0.0)
        s.object_pos = (t, np.linalg.norm(dp, axis=1))
        s.object_rot = (t, np.array([quaternion_angle_deg(qi, q[0]) for qi in q]))

    _slip_series(s, topics, t0)

    truth = topics.get("/sim/contacts", [])
    wt, wv = [], []
    for r in truth:
        w = wrench_of_contacts(r.message.get("contacts", []))
        wt.append(r.time - t0)
        wv.append(np.nan if w is None else w)
    s.wrench = (np.array(wt), np.array(wv, float))
    return s


def _slip_series(s: RunSeries, topics: dict[str, list[Any]], t0: float) -> None:
    """Panel 6's series from the steps that carry slip telemetry, and the verdicts for its title."""
    records = [r for r in topics.get("/controller/step", []) if isinstance(r.message.get("slip"), dict)]
    if not records:
        return
    series = {"t": np.array([r.time - t0 for r in records])}
    for name in SLIP_FIELDS:
        series[name] = np.array([r.message["slip"].get(name, np.nan) for r in records], dtype=float)
    s.slip = series
    seen = [(r.time - t0, str(r.message["slip"]["slipping"])) for r in records if r.message["slip"].get("slipping")]
    if seen:
        s.slip_events = (np.array([t for t, _ in seen]), [what for _, what in seen])
    told = topics.get("/controller/outcome", [])
    parts = []
    if told:
        parts.append(f"from touch: {told[-1].message['outcome']}, {float(told[-1].message['slip_mm']):.1f} mm")
    if topics.get("/sim/grip"):
        from tools.logs.slip_truth import slip_truth

        truth = slip_truth(topics)
        if truth.outcome is not None:
            slid = "" if truth.slip_mm is None else f", {truth.slip_mm:.1f} mm"
            parts.append(f"simulator: {truth.outcome}{slid}")
    s.verdict = " · ".join(parts) or None


def _slip_panel(ax: Any, s: RunSeries) -> None:
    """Grip [N] and the governor's targets during lift and hold; ρ⁺ against κ μ̂ on a twin axis."""
    assert s.slip is not None
    series = s.slip
    t = series["t"]
    names = sorted(s.forces)
    if names:
        times = s.forces[names[0]][0]
        grip = np.sum([s.forces[name][1] for name in names], axis=0)
        after = times >= t[0]
        ax.plot(times[after], grip[after], color="k", lw=1.3, label="Σ f_n sensed")
    ax.plot(t, series["f_des"], color="tab:blue", lw=1.3, label="F_des")
    ax.plot(t, series["limit"], color="tab:red", ls="--", lw=1, label="grip bound")
    top = (
        1.6 * float(np.nanmax(series["limit"])) if np.any(np.isfinite(series["limit"])) else None
    )  # room for the legend
    ax.plot(t, np.minimum(series["demand"], top or np.inf), color="0.5", ls=":", lw=1, label="demand (clipped)")
    if s.slip_events is not None:
        at = np.interp(s.slip_events[0], t, series["f_des"])
        ax.plot(s.slip_events[0], at, "v", color="tab:red", ms=6, label="slip seen")
    ax.set_ylabel("grip [N]")
    if top:
        ax.set_ylim(0, top)
    twin = ax.twinx()
    twin.plot(t, series["predicted_ratio"], color="tab:purple", lw=1, alpha=0.8, label="ρ⁺")
    twin.plot(t, series["threshold"], color="tab:purple", ls="--", lw=1, label="κ μ̂")
    twin.set_ylabel("ρ⁺ = L⁺ / Σ f_n", color="tab:purple")
    threshold = series["threshold"][np.isfinite(series["threshold"])]
    twin.set_ylim(0, max(0.5, 2.5 * float(np.max(threshold))) if threshold.size else 1.0)  # a lost grip's ρ⁺ runs off
    handles = ax.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    ax.legend(handles[0] + more[0], handles[1] + more[1], fontsize=7, ncol=4, loc="upper left", framealpha=0.9)
    ax.set_title(
        f"lift and hold with slip control — {s.verdict}" if s.verdict else "lift and hold with slip control", fontsize=9
    )


def _lift_line(ax: Any, s: RunSeries, color: str = "k") -> None:
    if s.lift is not None:
        ax.axvline(s.lift, color=color, ls=":", lw=1.4)


def _zoom_before_lift(ax: Any, t: np.ndarray, values: np.ndarray, lift: float | None) -> None:
    """Scale the y axis to the adjustments before lifting; the lift itself runs off the top."""
    if lift is None or not np.any(t < lift):
        return
    before = values[t < lift]
    lo, hi = float(np.nanmin(before)), float(np.nanmax(before))
    span = max(2.0, hi - lo)
    ax.set_ylim(lo - 0.3 * span, hi + 0.3 * span)
    if float(np.nanmax(np.abs(values))) > hi + 0.3 * span:
        ax.text(0.99, 0.95, "lift motion off scale ↑", transform=ax.transAxes, ha="right", va="top", fontsize=8)


def _force_panel(ax: Any, s: RunSeries) -> None:
    for name, (t, f) in sorted(s.forces.items()):
        ax.plot(t, f, lw=1.3, label=name)
    ax.set_ylabel("normal force [N]")
    if s.forces:
        ax.legend(fontsize=8, ncol=2, loc="upper left")
    else:
        ax.text(0.5, 0.5, "no contacts", transform=ax.transAxes, ha="center")


def plot_run(path: str | Path, output: str | Path) -> RunSeries:
    """The five Fig. 11 panels of one run, stacked, into `output` (PNG); a sixth for slip control."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = load_series(path)
    panels = 5 if s.slip is None else 6
    fig, axes = plt.subplots(panels, 1, figsize=(8, 11 if panels == 5 else 13), sharex=True)
    _force_panel(axes[0], s)
    axes[0].set_title(f"{s.label}: {Path(path).name}")
    t, b = s.balance
    axes[1].plot(t, b, color="tab:purple", lw=1.3, label="‖w̄‖ balance test on sensed contacts")
    if s.balance_logged is not None:
        axes[1].plot(*s.balance_logged, "o", color="k", ms=3, label="logged by the controller")
    axes[1].axhline(BALANCE_THRESHOLD, color="tab:red", ls="--", lw=1, label="ε_b = 0.2")
    axes[1].set_ylabel("phase criterion ‖w̄‖")
    axes[1].set_ylim(bottom=0)
    axes[1].legend(fontsize=8, loc="upper right")
    if s.palm is not None:
        t, p = s.palm
        for i, axis in enumerate("xyz"):
            axes[2].plot(t, p[:, i], lw=1.3, label=f"Δ{axis}")
        axes[2].plot(t, np.linalg.norm(p, axis=1), "k", lw=1, alpha=0.6, label="|Δp|")
        axes[2].legend(fontsize=8, ncol=4, loc="upper left")
        _zoom_before_lift(axes[2], t, p, s.lift)
    else:
        axes[2].text(0.5, 0.5, "no arm state / model", transform=axes[2].transAxes, ha="center")
    axes[2].set_ylabel("palm adjustment [mm]")
    if s.object_pos is not None and s.object_rot is not None:
        axes[3].plot(*s.object_pos, color="tab:blue", lw=1.3, label="position")
        axes[3].set_ylabel("object movement [mm]", color="tab:blue")
        twin = axes[3].twinx()
        twin.plot(*s.object_rot, color="tab:orange", lw=1.3, label="rotation")
        twin.set_ylabel("object rotation [°]", color="tab:orange")
        _lift_line(twin, s)
    else:
        axes[3].text(0.5, 0.5, "no object pose in the log", transform=axes[3].transAxes, ha="center")
    axes[4].plot(*s.wrench, color="tab:green", lw=1.3)
    axes[4].set_ylabel("normalized wrench ‖w̄‖")
    axes[4].set_ylim(bottom=0)
    if s.slip is not None:
        _slip_panel(axes[5], s)
    axes[-1].set_xlabel("time since the first control step [s]   (dotted: lift)")
    for ax in axes:
        _lift_line(ax, s)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return s


def plot_compare(paths: list[str | Path], output: str | Path) -> list[RunSeries]:
    """Fig. 11 across methods: force panels side by side, the rest overlaid (one colour per log)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.gridspec import GridSpec

    runs = [load_series(p) for p in paths]
    n = len(runs)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig = plt.figure(figsize=(max(8, 3.6 * n), 12))
    gs = GridSpec(6, n, figure=fig, height_ratios=[1.2, 1, 1, 1, 1, 1])
    force_axes = []
    for i, s in enumerate(runs):
        ax = fig.add_subplot(gs[0, i], sharey=force_axes[0] if force_axes else None)
        _force_panel(ax, s)
        ax.set_title(s.label, color=colors[i % len(colors)])
        _lift_line(ax, s, colors[i % len(colors)])
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        force_axes.append(ax)
        if i:
            ax.set_ylabel("")
    rows = [fig.add_subplot(gs[r, :]) for r in range(1, 6)]
    for ax in rows[1:]:
        ax.sharex(rows[0])
    palm_sets: list[tuple[np.ndarray, np.ndarray, float | None]] = []
    for i, s in enumerate(runs):
        c = colors[i % len(colors)]
        rows[0].plot(*s.balance, color=c, lw=1.3, label=s.label)
        if s.palm is not None:
            rows[1].plot(s.palm[0], np.linalg.norm(s.palm[1], axis=1), color=c, lw=1.3, label=s.label)
            palm_sets.append((s.palm[0], np.linalg.norm(s.palm[1], axis=1), s.lift))
        if s.object_pos is not None and s.object_rot is not None:
            rows[2].plot(*s.object_pos, color=c, lw=1.3, label=s.label)
            rows[3].plot(*s.object_rot, color=c, lw=1.3, label=s.label)
        rows[4].plot(*s.wrench, color=c, lw=1.3, label=s.label)
        for ax in rows:
            _lift_line(ax, s, c)
    rows[0].axhline(BALANCE_THRESHOLD, color="tab:red", ls="--", lw=1, label="ε_b = 0.2")
    if palm_sets:
        t_all = np.concatenate([p[0] for p in palm_sets])
        v_all = np.concatenate([p[1] for p in palm_sets])
        lifts = [p[2] for p in palm_sets if p[2] is not None]
        _zoom_before_lift(rows[1], t_all, v_all, min(lifts) if lifts else None)
    labels = [
        "phase criterion ‖w̄‖",
        "palm adjustment |Δp| [mm]",
        "object movement [mm]",
        "object rotation [°]",
        "normalized wrench ‖w̄‖",
    ]
    for ax, label in zip(rows, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", ncol=n + 1)
    rows[0].set_ylim(bottom=0)
    rows[4].set_ylim(bottom=0)
    rows[-1].set_xlabel("time since the first control step [s]   (dotted: lift, in each method's colour)")
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return runs
