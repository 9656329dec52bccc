"""A headless Foxglove viewer for `bench wire`: subscribes to every channel of a live run and counts what arrives.

Speaks `foxglove.websocket.v1` (the published spec: serverInfo, advertise, subscribe, binary Message Data)
with the `websockets` package. `spawn` runs it in a process of its own, as a real viewer is: in the run's
process its Python work would compete with the control loop for the interpreter lock and skew the count.
`python -m tools.bench.live_viewer URL` prints {"counts": {topic: n}, "error": …, "cpu_s": …, "wall_s": …} when the
server closes: `cpu_s` is the viewer process's CPU time while connected and `wall_s` how long that was, so `bench wire`
can load the machine as much again without a viewer.
"""

from __future__ import annotations

import asyncio
import json
import resource
import subprocess
import sys
import threading
from collections import Counter
from typing import Any

import websockets

SUBPROTOCOL = "foxglove.websocket.v1"


class CountingViewer:
    """Connects to `url` (retrying until `connect_timeout_s`), subscribes to all channels, counts messages per topic."""

    def __init__(self, url: str, connect_timeout_s: float = 60.0) -> None:
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.counts: Counter[str] = Counter()
        self.error: str | None = None
        self.connected_s = 0.0
        self.cpu_s = 0.0  # the process's CPU time while connected
        self.advertised = 0  # channels the server advertised (a topic may have no messages, e.g. /loop/event)
        self._thread = threading.Thread(target=self._main, name="bench-viewer", daemon=True)

    def start(self) -> CountingViewer:
        self._thread.start()
        return self

    def join(self, timeout_s: float = 30.0) -> dict[str, int]:
        """Wait for the server to close the connection (the run ended); the counts per topic."""
        self._thread.join(timeout_s)
        return dict(self.counts)

    def _main(self) -> None:
        try:
            asyncio.run(self._run())
        except Exception as exc:  # reported with the counts, never raised into the run
            self.error = f"{type(exc).__name__}: {exc}"

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.connect_timeout_s
        while True:
            try:
                ws = await websockets.connect(self.url, subprotocols=[SUBPROTOCOL], max_size=None)
                break
            except OSError:
                if loop.time() > deadline:
                    raise
                await asyncio.sleep(0.05)
        topics: dict[int, str] = {}
        connected, cpu_at_connect = loop.time(), _cpu_s()
        async with ws:
            try:
                async for frame in ws:
                    if isinstance(frame, str):
                        message = json.loads(frame)
                        if message.get("op") == "advertise":
                            subscriptions = []
                            for channel in message["channels"]:
                                sub_id = len(topics)
                                topics[sub_id] = channel["topic"]
                                subscriptions.append({"id": sub_id, "channelId": channel["id"]})
                            self.advertised = len(topics)
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                    elif frame[:1] == b"\x01":
                        self.counts[topics.get(int.from_bytes(frame[1:5], "little"), "?")] += 1
            except websockets.ConnectionClosed:
                pass
        self.connected_s = loop.time() - connected
        self.cpu_s = _cpu_s() - cpu_at_connect


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def spawn(url: str) -> subprocess.Popen:
    """Start a viewer process on `url`; `collect` its counts once the run has ended."""
    return subprocess.Popen([sys.executable, "-m", "tools.bench.live_viewer", url], stdout=subprocess.PIPE, text=True)


def collect(process: subprocess.Popen, timeout_s: float = 30.0) -> dict[str, Any]:
    """{"counts": {topic: n}, "error", "cpu_s", "wall_s"} of a viewer process (it ends when the server closes)."""
    try:
        out, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        out, _ = process.communicate()
    try:
        return json.loads(out.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return {"counts": {}, "error": f"viewer exited with {process.returncode} and no report"}


if __name__ == "__main__":
    viewer = CountingViewer(sys.argv[1]).start()
    counts = viewer.join(timeout_s=600.0)
    print(
        json.dumps(
            {
                "counts": counts,
                "advertised": viewer.advertised,
                "error": viewer.error,
                "cpu_s": viewer.cpu_s,
                "wall_s": viewer.connected_s,
            }
        )
    )
