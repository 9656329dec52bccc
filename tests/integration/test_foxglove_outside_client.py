"""Live dry runs seen by Foxglove's own WebSocket client: every channel of the log advertised, every message counted.

The viewer is `@foxglove/ws-protocol`'s `FoxgloveClient` (with the `ws` package) under Node, pinned in
`tests/foxglove_client/` — a client nobody on this project wrote, unlike the spec-based one of
`test_foxglove_live.py`. `count.mjs` subscribes to every channel as it is advertised and prints, when the run's
server closes, the advertised topics and the messages it got per topic; they are checked against the run's MCAP
log, JSON and well-known-schema (protobuf) channels alike.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tools.logs.foxglove_scene import TOPICS
from tools.logs.mcap_log import KNOWN_TOPICS, load_topics

ROOT = Path(__file__).resolve().parents[2]
CLIENT = ROOT / "tests" / "foxglove_client"
NODE = shutil.which("node")
RUN_TIMEOUT_S = 300.0  # a run takes 10–15 s here; a hang fails instead of blocking
VIEWER_TIMEOUT_S = 60.0  # after the run: the viewer sees the server close and prints its counts

NPM_TIMEOUT_S = 300.0

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(NODE is None, reason="needs Node.js (`node`) for Foxglove's own client"),
]


@pytest.fixture(scope="module", autouse=True)
def foxglove_client() -> None:
    """Install the pinned client (`npm ci`, from its lock file) if missing; skip only without npm or a registry."""
    if (CLIENT / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        return
    npm = shutil.which("npm")
    if npm is None:
        pytest.skip("Foxglove's client is not installed and there is no npm: `npm ci --prefix tests/foxglove_client`")
    done = subprocess.run(
        [npm, "ci", "--prefix", str(CLIENT), "--no-audit", "--no-fund", "--loglevel=error"],
        capture_output=True, text=True, timeout=NPM_TIMEOUT_S,
    )  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"`npm ci --prefix tests/foxglove_client` failed (no registry?): {done.stderr.strip()[-300:]}")


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def watched_run(tmp_path: Path, *options: str) -> tuple[dict, dict, Path]:
    """`coorgrasp dryrun OPTIONS --live PORT --live-wait 30` with FoxgloveClient started first:
    (the run's --json result, what the viewer saw: {"advertised": [...], "counts": {...}}, the log)."""
    log = tmp_path / "live.mcap"
    port = free_tcp_port()
    viewer = subprocess.Popen(
        [NODE, str(CLIENT / "count.mjs"), f"ws://127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        run = subprocess.run(
            [sys.executable, "-m", "tools.cli", "dryrun", *options, "--live", str(port), "--live-wait", "30",
             "--log", str(log), "--json"],
            cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        out, err = viewer.communicate(timeout=VIEWER_TIMEOUT_S)
    finally:
        if viewer.poll() is None:
            viewer.kill()
            viewer.communicate()
    assert viewer.returncode == 0, f"count.mjs exited with {viewer.returncode}: {err}"
    return json.loads(run.stdout), json.loads(out.strip().splitlines()[-1]), log


def logged_counts(log: Path) -> Counter[str]:
    """Messages per topic in the log, every channel (the mcap package's reader; `load_topics` reads JSON only)."""
    counts: Counter[str] = Counter()
    with open(log, "rb") as f:
        for _, channel, _ in make_reader(f).iter_messages(log_time_order=False):
            counts[channel.topic] += 1
    json_counts = {topic: len(records) for topic, records in load_topics(log).items()}
    assert json_counts == {t: n for t, n in counts.items() if t in json_counts}  # the project's reader agrees
    return counts


def assert_viewer_got_the_log(seen: dict, logged: Counter[str]) -> None:
    advertised = set(seen["advertised"])
    assert set(logged) <= advertised, f"logged but never advertised: {sorted(set(logged) - advertised)}"
    assert set(seen["counts"]) <= advertised
    declared = set(KNOWN_TOPICS) | set(TOPICS)
    assert declared <= advertised, f"declared but not advertised: {sorted(declared - advertised)}"
    for topic in sorted(advertised | set(logged)):
        got, want = seen["counts"].get(topic, 0), logged[topic]
        if topic in declared:  # channel from the start: the viewer subscribed before its first message
            assert got == want, f"{topic}: the viewer got {got} messages, the log has {want}"
        else:  # channel on first use (docs/foxglove.md): live viewers miss what came before they subscribed
            assert got <= want, f"{topic}: the viewer got {got} messages, the log has only {want}"


def test_in_process_dry_run(tmp_path):
    result, seen, log = watched_run(tmp_path)
    assert result["success"] and result["fault"] is None
    logged = logged_counts(log)
    for topic in (
        "/tf", "/tf/sim", "/joint_states", "/scene/robot", "/scene/object", "/scene/contacts", "/scene/sim_contacts",
        "/controller/scalars", "/controller/step", "/contacts", "/arm/state", "/hand/state", "/sim/object",
        "/sim/contacts", "/run/config", "/run/outcome",
    ):  # fmt: skip
        assert logged[topic] > 0, topic
    assert_viewer_got_the_log(seen, logged)


def test_wire_dry_run(tmp_path):
    result, seen, log = watched_run(tmp_path, "--wire")
    assert result["success"] and result["fault"] is None
    logged = logged_counts(log)
    for topic in (
        "/tf", "/joint_states", "/scene/robot", "/scene/contacts", "/controller/scalars", "/controller/step",
        "/contacts", "/arm/state", "/hand/state", "/run/config",
    ):  # fmt: skip
        assert logged[topic] > 0, topic
    # The deploy process streams (docs/foxglove.md): the simulator's ground truth stays in sim serve's own log, and
    # the views marked "simulation only" are not drawn. Their channels are declared, so advertised, but neither the
    # deploy's log nor the viewer has a message on them.
    for topic in ("/sim/object", "/sim/contacts", "/sim/grip", "/tf/sim", "/scene/object", "/scene/sim_contacts"):
        assert logged[topic] == 0 and seen["counts"].get(topic, 0) == 0, topic
    assert_viewer_got_the_log(seen, logged)
