"""The study's resumable store: `OUT/episodes.jsonl` (one record a line, flushed and fsync'ed) and
`OUT/run.json` (the configuration and one entry per pass). A finished folder may keep its episodes
gzip-compressed instead (`episodes.jsonl.gz`, e.g. committed beside its report); reading takes either.

The final record of an id is its last "ok" record, else its last error; lines that do not parse (a
run killed mid-write) are counted and skipped. A pass runs only the ids without an "ok" record.
"""

from __future__ import annotations

import gzip
import json
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from tools.logs.mcap_log import finite_json

EPISODES_FILE, RUN_FILE = "episodes.jsonl", "run.json"
EPISODES_GZ = EPISODES_FILE + ".gz"


def episodes_file(out: Path) -> Path | None:
    """`OUT/episodes.jsonl`, else `OUT/episodes.jsonl.gz`, whichever exists (None: neither)."""
    for name in (EPISODES_FILE, EPISODES_GZ):
        if (out / name).is_file():
            return out / name
    return None


class EpisodeLog:
    """`OUT/episodes.jsonl`: append one record a line, flushed and fsync'ed."""

    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = path.open("a", encoding="utf-8")

    def append(self, record: dict[str, Any]) -> None:
        """Write `record` as strict JSON. A NaN or inf in it (a bug upstream) must not end a study hours in:
        it is written as null, its path listed under `nonfinite_fields`, with a warning on stderr."""
        found: list[str] = []
        clean = finite_json(record, found)
        if found:
            clean["nonfinite_fields"] = found
            names = ", ".join(found)
            print(f"warning: episode {record.get('id')}: non-finite {names} written as null", file=sys.stderr)
        self._file.write(json.dumps(clean, allow_nan=False, default=str) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


def read_records(path: Path) -> tuple[dict[str, dict[str, Any]], int]:
    """The final record per id (an "ok" record beats an error) and the number of unreadable lines."""
    final: dict[str, dict[str, Any]] = {}
    bad = 0
    if not path.is_file():
        return final, 0
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", encoding="utf-8") as f:
        for line in f:
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                rid = record["id"]
            except (json.JSONDecodeError, KeyError, TypeError):
                bad += 1  # e.g. the last line of a run killed mid-write
                continue
            if record.get("status") == "ok" or final.get(rid, {}).get("status") != "ok":
                final[rid] = record
    return final, bad


def pending(ids: Iterable[str], records: dict[str, dict[str, Any]]) -> list[str]:
    """The ids still to run: those without an "ok" record."""
    return [i for i in ids if records.get(i, {}).get("status") != "ok"]


def record_pass(out: Path, config: dict[str, Any], entry: dict[str, Any]) -> None:
    """Write `config` to `OUT/run.json` and append one pass `entry` to its passes."""
    path = out / RUN_FILE
    try:
        data = json.loads(path.read_text()) if path.is_file() else {}
    except json.JSONDecodeError:
        data = {}
    data["config"] = config
    data.setdefault("passes", []).append(entry)
    path.write_text(json.dumps(data, indent=2) + "\n")


def last_rate(out: Path) -> float | None:
    """Episodes/s of the last pass in `OUT/run.json` that ran any (None if none did)."""
    try:
        passes = json.loads((out / RUN_FILE).read_text()).get("passes", [])
    except (OSError, json.JSONDecodeError):
        return None
    return next((p["episodes_per_s"] for p in reversed(passes) if p.get("episodes_per_s")), None)
