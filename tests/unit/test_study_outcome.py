"""The study report's outcome table: the verdict told from touch counted against the simulator's."""

from __future__ import annotations

import pytest

from tools.study.report import outcome_scores, render_markdown


def record(noise: float, truth: str | None, told: str | None) -> dict:
    return {"noise": noise, "outcome": told, "slip_truth": None if truth is None else {"outcome": truth}}


def test_confusion_and_accuracy_per_noise_scale() -> None:
    records = [record(0.0, "held", "held")] * 3 + [record(0.0, "slipped", "held"), record(0.0, "dropped", "dropped")]
    records += [record(0.1, "held", "slipped"), record(0.1, "held", "held"), record(0.1, None, "held")]
    records += [record(0.2, "held", None)]  # never lifted: no verdict, not counted
    rows = outcome_scores(records)
    assert [r["noise"] for r in rows] == [0.0, 0.1]
    zero, noisy = rows
    assert zero["episodes"] == 5 and zero["accuracy"] == pytest.approx(4 / 5)
    assert zero["confusion"]["slipped"] == {"held": 1, "slipped": 0, "dropped": 0}
    assert noisy["episodes"] == 2 and noisy["accuracy"] == pytest.approx(0.5)
    counts = ("episodes", "completed", "errors", "filtered_pregrasp_collides", "evaluated")
    report = {"counts": dict.fromkeys(counts, 0)}
    report |= {"hands": [], "table2": [], "fig6": [], "table4": [], "outcome": rows}
    md = render_markdown(report)
    assert "| 0 | 5 | 80.0 | 3/0/0 | 1/0/0 | 0/0/1 |" in md
    assert "| 0.1 | 2 | 50.0 | 1/1/0 | 0/0/0 | 0/0/0 |" in md
