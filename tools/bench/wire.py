"""`coorgrasp bench wire`: real-time figures of the wire-level stack, each measured over loopback.

RTDE stream period error at 500 Hz (the client's receive period, with the emulated controller in its own
process, as `sim serve` runs it, and the emulator's own send lateness), full-hand Dynamixel sync-write +
sync-read cycles per second on a pseudo-terminal, Tac3D frame latency (capture → receiver), and the missed
control deadlines of `dryrun --wire` at the chosen MPC rate (`runs` of them: one run is ~600 cycles, and
one pause of a virtual machine by its host costs 2–4 of them, so a single run's rate is noisy) — with `viewer`, as
many runs again streaming `--live` to a headless Foxglove viewer subscribed to every channel, and as many with no
viewer but a process burning as much CPU as the viewer just took (`tools.bench.cpu_load`), interleaved. On a
2-core machine the viewer shares the cores with the two wire processes; the third arm tells that CPU apart from
any cost of the server itself, and every run reports the control thread's time in the log's `record` calls
(`log_ms`, the server included) per period.

The RTDE and dry-run parts use the wire dry run's process settings (`realtime_priority`, SCHED_FIFO where
permitted, 0 = normal scheduling; see `tools.apps.rt_process`); the report says what took effect.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np


def run(
    json_output: bool = False,
    duration_s: float = 3.0,
    rate_hz: float = 100.0,
    dryrun: bool = True,
    runs: int = 1,
    realtime_priority: int | None = None,
    viewer: bool = True,
) -> dict[str, Any]:
    from tools.apps.wire_dryrun import DEFAULT_PRIORITY
    from tools.bench import dxl as bench_dxl
    from tools.bench import rtde as bench_rtde
    from tools.bench import tac3d as bench_tac3d

    if runs < 1:
        raise ValueError(f"runs must be at least 1, got {runs}")
    priority = DEFAULT_PRIORITY if realtime_priority is None else realtime_priority
    report: dict[str, Any] = {
        "rtde": bench_rtde.measure(duration_s=duration_s, frequency=500.0, realtime_priority=priority),
        "dynamixel": bench_dxl.measure(duration_s=duration_s),
        "tac3d": bench_tac3d.measure(duration_s=duration_s),
    }
    if dryrun:
        plain, viewed, loaded = [], [], []
        for _ in range(runs):  # interleaved, so all arms see the same machine
            plain.append(_wire_dryrun(rate_hz, priority, viewer=False))
            if viewer:
                viewed.append(_wire_dryrun(rate_hz, priority, viewer=True))
                loaded.append(_wire_dryrun(rate_hz, priority, viewer=False, load_share=_viewer_share(viewed[-1])))
        report["dryrun_wire"] = _summary(plain, rate_hz)
        if viewer:
            report["dryrun_wire_viewed"] = _summary(viewed, rate_hz)
            report["dryrun_wire_cpu_matched"] = _summary(loaded, rate_hz)
    if json_output:
        print(json.dumps(report, indent=2, default=str))
    else:
        print(format_report(report))
    return report


def _viewer_share(entry: dict[str, Any]) -> float:
    """The share of one core the viewer of a viewed run took while connected."""
    seen = entry.get("viewer") or {}
    return float(seen.get("cpu_s") or 0.0) / max(1e-3, float(seen.get("wall_s") or 0.0))


def _wire_dryrun(rate_hz: float, priority: int, viewer: bool, load_share: float = 0.0) -> dict[str, Any]:
    """One wire dry run; with `viewer`, it streams `--live` to a headless viewer process subscribed to every channel;
    with `load_share`, a process burns that share of one core throughout."""
    import socket

    from tools.apps.wire_dryrun import run_wire_dryrun
    from tools.bench import cpu_load, live_viewer

    live, watcher = None, None
    if viewer:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        live, watcher = f"127.0.0.1:{port}", live_viewer.spawn(f"ws://127.0.0.1:{port}")
    load = cpu_load.spawn(load_share) if load_share > 0 else None
    try:
        result = run_wire_dryrun(
            rate_hz=rate_hz, realtime_priority=priority, live=live, live_wait_s=30.0 if live else 0
        )
    finally:
        if load is not None:
            cpu_load.stop(load)
    run = result.deploy
    entry: dict[str, Any] = {
        "steps": run.steps,
        "deadline_misses": run.deadline_misses,
        "deadline_miss_rate": run.deadline_miss_rate,
        "success": result.success,
        "fault": run.fault,
        "scheduling": (run.process or {}).get("scheduling"),
        "log_ms": run.log_ms.to_json(),
        "load_share": round(load_share, 3),
    }
    if watcher is not None:
        seen = live_viewer.collect(watcher)
        counts = seen.get("counts") or {}
        entry["viewer"] = {
            "channels": len(counts), "advertised": seen.get("advertised"),
            "messages": sum(counts.values()), "error": seen.get("error"),
            "cpu_s": seen.get("cpu_s"), "wall_s": seen.get("wall_s"),
        }  # fmt: skip
    return entry


def _summary(each: list[dict[str, Any]], rate_hz: float) -> dict[str, Any]:
    steps = sum(r["steps"] or 0 for r in each)
    misses = sum(r["deadline_misses"] or 0 for r in each)
    rates = [r["deadline_miss_rate"] or 0.0 for r in each]
    return {
        "rate_hz": rate_hz,
        "runs": each,
        "steps": steps,
        "deadline_misses": misses,
        "deadline_miss_rate": misses / max(1, steps),
        "deadline_miss_rate_range": [min(rates), max(rates)],
        "deadline_misses_median": float(np.median([r["deadline_misses"] or 0 for r in each])),
        "success": all(r["success"] for r in each),
        "fault": next((r["fault"] for r in each if r["fault"]), None),
        "scheduling": each[0]["scheduling"],
        "log_ms_p99_max": max(r["log_ms"]["p99"] for r in each),
        "log_ms_median": float(sorted(r["log_ms"]["median"] for r in each)[len(each) // 2]),
    }


def _get(d: dict[str, Any], *keys: str) -> Any:
    for key in keys:
        if key in d:
            return d[key]
    return None


def format_report(report: dict[str, Any]) -> str:
    r, x, t = report["rtde"], report["dynamixel"], report["tac3d"]
    scheduling = (r.get("client_process") or {}).get("scheduling", "normal scheduling")
    lines = [
        f"wire-level figures (loopback, this machine; {scheduling})",
        f"  RTDE 500 Hz period error   p50 {_fmt(_get(r, 'period_error_p50_ms'))} ms, "
        f"p99 {_fmt(_get(r, 'period_error_p99_ms'))} ms (target ≤ 1 ms); lost {_get(r, 'lost_packages')}; "
        f"emulator send lateness p99 {_fmt(_get(r, 'send_late_p99_ms'))} ms",
        f"  Dynamixel full-hand cycles {_fmt(_get(x, 'cycles_per_s'))} /s (target ≥ 200)",
        f"  Tac3D frame latency        p50 {_fmt(_get(t, 'latency_p50_ms'))} ms, "
        f"p99 {_fmt(_get(t, 'latency_p99_ms'))} ms",
    ]
    if "dryrun_wire" in report:
        d = report["dryrun_wire"]
        low, high = d.get("deadline_miss_rate_range") or [d["deadline_miss_rate"]] * 2
        spread = (
            f", runs {100 * low:.1f}–{100 * high:.1f} %, median {d['deadline_misses_median']:g} a run"
            if len(d.get("runs", [])) > 1
            else ""
        )
        lines.append(
            f"  dryrun --wire at {d['rate_hz']:g} Hz   missed deadlines {d['deadline_misses']} of {d['steps']} "
            f"({100 * (d['deadline_miss_rate'] or 0):.2f} %{spread}; target < 1 %); {_log_cost(d)}"
        )
    if "dryrun_wire_viewed" in report:
        d = report["dryrun_wire_viewed"]
        seen = [r.get("viewer") or {} for r in d["runs"]]
        channels = max((v.get("channels", 0) for v in seen), default=0)
        advertised = max((v.get("advertised") or 0 for v in seen), default=0)
        lines.append(
            f"    … with a live viewer        missed deadlines {d['deadline_misses']} of {d['steps']} "
            f"({100 * (d['deadline_miss_rate'] or 0):.2f} %, median {d['deadline_misses_median']:g}); {_log_cost(d)}; "
            "viewer got "
            f"{sum(v.get('messages', 0) for v in seen)} messages on {channels} of {advertised} advertised channels, "
            f"using {_mean_share(d['runs']):.0%} of a core"
        )
    if "dryrun_wire_cpu_matched" in report:
        d = report["dryrun_wire_cpu_matched"]
        lines.append(
            f"    … no viewer, as much CPU    missed deadlines {d['deadline_misses']} of {d['steps']} "
            f"({100 * (d['deadline_miss_rate'] or 0):.2f} %, median {d['deadline_misses_median']:g}); {_log_cost(d)}"
        )
    return "\n".join(lines)


def _log_cost(d: dict[str, Any]) -> str:
    return f"logging {1e3 * d['log_ms_median']:.0f} µs/period (p99 ≤ {1e3 * d['log_ms_p99_max']:.0f} µs)"


def _mean_share(runs: list[dict[str, Any]]) -> float:
    shares = [_viewer_share(r) for r in runs if r.get("viewer")]
    return sum(shares) / max(1, len(shares))


def _fmt(value: Any) -> str:
    return "—" if value is None else f"{float(value):.2f}"
