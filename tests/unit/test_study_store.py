"""The study's episode store: strict JSON even when a record carries a NaN or inf."""

from __future__ import annotations

import json
import math

from tools.study.store import EPISODES_FILE, EpisodeLog, read_records


def test_a_non_finite_value_is_written_as_null_and_named(tmp_path, capsys) -> None:
    log = EpisodeLog(tmp_path / EPISODES_FILE)
    log.append({"id": "a", "status": "ok", "pos_err_mm": 1.5})
    log.append({"id": "b", "status": "ok", "slip_truth": {"required_grip_n": math.inf, "trace": [1.0, math.nan]}})
    log.close()
    lines = (tmp_path / EPISODES_FILE).read_text().splitlines()
    first, second = (json.loads(line) for line in lines)  # strict: json.loads accepts no bare NaN/Infinity here
    assert "NaN" not in lines[1] and "Infinity" not in lines[1]
    assert first == {"id": "a", "status": "ok", "pos_err_mm": 1.5}
    assert second["slip_truth"] == {"required_grip_n": None, "trace": [1.0, None]}
    assert second["nonfinite_fields"] == ["slip_truth.required_grip_n", "slip_truth.trace[1]"]
    assert "episode b" in capsys.readouterr().err
    records, unreadable = read_records(tmp_path / EPISODES_FILE)
    assert sorted(records) == ["a", "b"] and unreadable == 0
