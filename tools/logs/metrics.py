"""Paper §V metrics of one run, computed from its MCAP log (ground truth from the simulator)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coorgrasp_rt.metrics import WRENCH_WINDOW_S, GraspMetrics, grasp_metrics, wrench_of_contacts
from tools.logs.mcap_log import load_topics


class LogError(ValueError):
    """A log that lacks what the metrics need."""


def phase_starts(steps: list) -> dict[str, float]:
    starts: dict[str, float] = {}
    for record in steps:
        starts.setdefault(record.message["phase"], record.time)
    return starts


def metrics_from_log(path: str | Path, height_tolerance: float = 0.03) -> GraspMetrics:
    return metrics_from_topics(load_topics(path), str(path), height_tolerance)


def metrics_from_logs(run_log: str | Path, truth_log: str | Path, height_tolerance: float = 0.03) -> GraspMetrics:
    """A wire-level run: phases from the run's log, ground truth from the simulator's log (same clock)."""
    topics = load_topics(run_log)
    truth = load_topics(truth_log)
    for topic in ("/sim/object", "/sim/contacts"):
        topics[topic] = truth.get(topic, [])
    return metrics_from_topics(topics, f"{run_log} + {truth_log}", height_tolerance)


def metrics_from_topics(topics: dict, source: str, height_tolerance: float = 0.03) -> GraspMetrics:
    if not topics.get("/sim/object") or "/run/config" not in topics:
        raise LogError(f"{source}: no /sim/object or /run/config channel (not a simulated run?)")
    config = topics["/run/config"][0].message
    objects = topics["/sim/object"]
    times = np.array([r.time for r in objects])
    positions = np.array([r.message["position"] for r in objects], dtype=float)
    quaternions = np.array([r.message["quaternion"] for r in objects], dtype=float)
    starts = phase_starts(topics.get("/controller/step", []))
    contacts = topics.get("/sim/contacts", [])
    lift = starts.get("lift")
    if lift is not None:  # only the window before the lift is averaged: the rest need not be computed
        contacts = [r for r in contacts if lift - WRENCH_WINDOW_S <= r.time < lift]
    wrench_times = np.array([r.time for r in contacts])
    values = [wrench_of_contacts(r.message["contacts"]) for r in contacts]
    wrench_values = np.array([np.nan if v is None else v for v in values], dtype=float)
    return grasp_metrics(
        times,
        positions,
        quaternions,
        lift_start=starts.get("lift"),
        hold_start=starts.get("hold"),
        lift_height=float(config["lift_height_m"]),
        wrench_times=wrench_times,
        wrench_values=wrench_values,
        height_tolerance=height_tolerance,
        window=WRENCH_WINDOW_S,
    )
