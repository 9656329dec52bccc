"""`bench slip`'s grid options: each replaces one axis, and out-of-range values are refused before anything runs."""

from __future__ import annotations

import numpy as np
import pytest

from tools.bench import slip
from tools.cli import build_parser


def run(argv: list[str]) -> int:
    args = build_parser().parse_args(["bench", "slip", *argv])
    return args.func(args)


@pytest.mark.parametrize(
    "argv",
    [
        ["--masses", "0.01"],
        ["--masses", "nan"],
        ["--frictions", "0.1,0.5"],
        ["--pulls", "1,2@3"],
        ["--pulls", ";"],
        ["--objects", "teapot"],
        ["--quick", "--masses", "0.2"],
    ],
)
def test_bad_grids_exit_2_without_running(argv, monkeypatch, capsys):
    monkeypatch.setattr(slip, "run", lambda **_: pytest.fail("ran despite bad input"))
    assert run(argv) == 2
    assert "coorgrasp bench slip: error:" in capsys.readouterr().err


def test_axes_replace_the_defaults(monkeypatch):
    seen = {}
    monkeypatch.setattr(slip, "run", lambda **kw: seen.update(kw))
    assert run(["--masses", "0.15,0.55", "--pulls", "none;1,0,0@6.8", "--objects", "sphere"]) == 0
    axes = seen["axes"]
    assert axes == {"objects": ("sphere",), "masses": (0.15, 0.55), "pulls": [None, "1,0,0@6.8"]}
    cases = slip.grid(**axes)
    # 1 object × 2 masses × 3 default frictions × 2 pulls, each with and without slip control at 10 Hz and with it
    # at 100 Hz
    assert len(cases) == 1 * 2 * len(slip.FRICTIONS) * 2 * 3
    assert {c.friction for c in cases} == set(slip.FRICTIONS)
    assert {c.pull for c in cases} == {None, "1,0,0@6.8"}


def fake_record(control: bool, truth: str, beyond: bool = False, **over) -> dict:
    """One run's record as `run_case` writes it (the fields `summarize` reads)."""
    return {
        "object": "box", "mass": 0.4, "friction": 0.4, "pull": None, "slip_control": control, "rate_hz": 10.0,
        "success": truth == "held", "pos_err_mm": 1.0, "rot_err_deg": 1.0, "outcome": truth,
        "truth_outcome": truth, "truth_slip_mm": 1.0 if truth == "held" else 40.0, "onset_s": None,
        "latency_periods": None, "at_limit": False, "required_grip_n": 10.0,
        "grip_bound_n": 18.0 if control else None, "beyond_bound": beyond, **over,
    }  # fmt: skip


def test_drops_beyond_the_grip_bound_are_counted_apart_and_the_frozen_lift_has_none():
    records = [
        fake_record(True, "held"),
        fake_record(True, "held"),
        fake_record(True, "dropped", beyond=True),
        fake_record(True, "dropped"),
        fake_record(False, "dropped"),
        fake_record(False, "held"),
    ]
    summary = slip.summarize(records)
    assert summary["with"]["dropped"] == 2 and summary["with"]["dropped_beyond_bound"] == 1
    assert summary["with"]["sr"] == 50.0 and summary["with"]["sr_within_bound"] == pytest.approx(200 / 3)
    assert summary["without"]["dropped_beyond_bound"] is None and summary["without"]["sr_within_bound"] is None
    table = slip.markdown(summary)
    assert "| with | 4 | 50.0 | 1.0 | 2 | 1 | 66.7 |" in table
    assert "| without | 2 | 50.0 | 1.0 | 1 | – | – |" in table


def test_latency_counts_unanswered_onsets_apart_and_at_the_runs_end():
    """p50/p99 over the answered onsets; the stricter pair takes an unanswered one as answered at the run's
    end (8 s − 5 s at 10 Hz: 30 periods); onsets met at the grip's bound are in neither."""
    onset = {"onset_s": 5.0, "end_s": 8.0}
    records = [
        *(fake_record(True, "held", latency_periods=v, **onset) for v in (0.0, 1.0, 2.0)),
        fake_record(True, "dropped", at_limit=True, **onset),
        fake_record(True, "slipped", **onset),  # never answered
        fake_record(False, "dropped", latency_periods=50.0, **onset),  # the frozen lift: not counted
        fake_record(True, "held", latency_periods=70.0, rate_hz=100.0, **onset),  # the other rate
    ]
    lat = slip.latency(records, 10.0)
    assert (lat["onsets"], lat["at_limit"], lat["unanswered"]) == (5, 1, 1)
    assert lat["p50"] == pytest.approx(1.0) and lat["p99"] == pytest.approx(np.percentile([0, 1, 2], 99))
    assert lat["p50_with_unanswered"] == pytest.approx(1.5)
    assert lat["p99_with_unanswered"] == pytest.approx(np.percentile([0, 1, 2, 30], 99))


def test_the_grid_plot_draws_every_panel(tmp_path):
    records = [
        fake_record(control, truth, beyond, rate_hz=rate, object=obj, outcome=told)
        for obj in ("box", "sphere")
        for control, rate in ((True, 10.0), (False, 10.0), (True, 100.0))
        for truth, beyond, told in (("held", False, "held"), ("dropped", True, "dropped"), ("slipped", False, "held"))
    ]
    for i, r in enumerate(records):  # three frictions, so every cell of the grid is a different run
        r["friction"] = (0.3, 0.4, 0.6)[i % 3]
    records[0].update(truth_outcome=None, truth_slip_mm=None, outcome=None)  # a run that never lifted
    png = slip.plot(records, tmp_path / "grid.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


@pytest.mark.parametrize("target", ["grid.svg", "no/such/folder/grid.png"])
def test_a_plot_that_cannot_be_written_is_refused_before_running(target, monkeypatch, tmp_path, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(slip, "run", lambda **_: pytest.fail("ran despite a bad --plot"))
    assert run(["--plot", target]) == 2
    assert "--plot" in capsys.readouterr().err
