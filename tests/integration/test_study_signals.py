"""A study stopped with `kill` keeps what finished and says how to resume; killed outright, it leaves no
worker running on (each local worker watches the process that started its pool)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

STUDY = ["--hands", "leap", "--methods", "open-loop,feedback", "--n", "3", "--offsets", "0", "--tactile", "ideal"]


def start(out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "bench", "grasps", *STUDY, "--workers", "2", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip


def wait_for_records(out: Path, n: int, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    episodes = out / "episodes.jsonl"
    while time.monotonic() < deadline:
        if episodes.is_file() and len(episodes.read_text().splitlines()) >= n:
            return
        time.sleep(0.2)
    pytest.fail(f"no {n} records in {timeout_s} s")


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def wait_group_gone(pgid: int, timeout_s: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not group_alive(pgid):
            return True
        time.sleep(0.2)
    return False


def test_sigterm_stops_like_ctrl_c_and_resumes(tmp_path):
    out = tmp_path / "study"
    proc = start(out)
    try:
        wait_for_records(out, 1)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "resume with:" in err and "bench grasps" in err
    assert wait_group_gone(proc.pid), "worker processes outlived the study"
    kept = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert kept and all(r["status"] == "ok" for r in kept)


def test_workers_end_when_the_study_is_killed_outright(tmp_path):
    out = tmp_path / "study"
    proc = start(out)
    try:
        wait_for_records(out, 1)
        proc.kill()  # SIGKILL: no handler runs; the workers must notice by themselves
        proc.wait(timeout=10)
        assert wait_group_gone(proc.pid), "orphaned workers kept running after SIGKILL"
    finally:
        if group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
