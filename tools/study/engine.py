"""The episode engine: one `EpisodeSpec` (as a dict) → its record; the study's only call of the dry run.

A record is the spec's fields plus status "ok" and the metrics, or status "error" and the message
of what the episode raised: an episode never raises, so one broken episode cannot end a batch.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

SPEC_KEYS = ("id", "hand", "method", "grasp", "object", "plan", "plan_sha256", "offset", "offset_m", "direction")


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def base_record(spec: dict[str, Any]) -> dict[str, Any]:
    """The fields of a record that say which episode it is."""
    record = {k: spec[k] for k in SPEC_KEYS}
    record.update(noise=spec["noise"], seed=spec["seed"], tactile=spec["tactile"])
    for key in ("object_mass", "object_friction", "pull"):  # slip scenarios, only where set
        if spec.get(key) is not None:
            record[key] = spec[key]
    record["hand_gains"] = spec.get("hand_gains") or "menagerie"  # older specs have none: they ran these
    if spec.get("slip_control") is False:  # only where off: records of the default stay as they were
        record["slip_control"] = False
    record["offset"] = list(spec["offset"])
    return record


def error_record(spec: dict[str, Any], message: str) -> dict[str, Any]:
    """The record of an episode that raised or whose worker died."""
    record = base_record(spec)
    record.update(status="error", error=message, finished_at=time.time())
    return record


def run_spec(spec: dict[str, Any], log_dir: str | None = None, log_name: str | None = None) -> dict[str, Any]:
    """Run one episode (in a worker); returns its record, status "ok" or "error".

    The log is kept as `log_dir/log_name` (default `<id>.mcap`) when `log_dir` is given, else the
    streams stay in memory.
    """
    from sim_backends.pull import parse_pull
    from tools.apps.dryrun import DryRunConfig, run_dryrun

    started = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="coorgrasp-episode-") as tmp:
            log = Path(log_dir or tmp) / (log_name or f"{spec['id']}.mcap")
            cfg = DryRunConfig(
                hand=spec["hand"],
                plan=Path(spec["plan"]),
                offset=tuple(spec["offset"]),
                seed=spec["seed"],
                log=log,
                method=spec["method"],
                tactile=spec["tactile"],
                tactile_noise=spec["noise"],
                log_mode="mcap" if log_dir else "memory",  # a file only when asked to keep it
                object_mass=spec.get("object_mass"),
                object_friction=spec.get("object_friction"),
                pull=parse_pull(spec["pull"]) if spec.get("pull") else None,
                hand_gains=spec.get("hand_gains") or "menagerie",
                slip_control=spec.get("slip_control", True),
            )
            result = run_dryrun(cfg).to_json()
    except Exception as exc:  # an episode that raises is an error record, not a dead run
        tb = traceback.format_exception(exc)
        return error_record(spec, f"{type(exc).__name__}: {exc} | {''.join(tb[-3:]).strip()}"[:2000])
    record = base_record(spec)
    record.update(
        status="ok",
        success=bool(result["success"]),
        pos_err_mm=_finite_or_none(result["pos_err_mm"]),
        rot_err_deg=_finite_or_none(result["rot_err_deg"]),
        wrench=_finite_or_none(result["wrench"]),
        lift_m=_finite_or_none(result["lift_m"]),
        pregrasp_collides=bool(result["pregrasp_collides"]),
        fault=result["fault"],
        final_phase=result["final_phase"],
        fallbacks=result["fallbacks"],
        phase_switch_s=result["phase_switch_s"],
        solve_ms=result["solve_ms"],
        object_kind=result["object"],
        sim_time_s=result["sim_time_s"],
        wall_time_s=result["wall_time_s"],
        episode_s=time.perf_counter() - started,
        log=str(log) if log_dir else None,
        outcome=result["outcome"],
        slip_mm=result["slip_mm"],
        slip_truth=result["slip_truth"],
        worker=os.getpid(),
        finished_at=time.time(),
    )
    return record
