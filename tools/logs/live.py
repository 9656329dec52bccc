"""`--live [HOST:]PORT`: a Foxglove WebSocket server streaming a run's channels as the log gets them.

The server is the SDK's (`foxglove.start_server`) on the recorder's own context, so it sees exactly
the channels and messages the MCAP file gets. It never blocks the caller: `log` hands each message
to a bounded per-viewer queue (`BACKLOG` messages) that the SDK's own threads drain to the socket;
a viewer that falls behind loses its oldest messages, one that stops reading altogether is
disconnected by the SDK once its control queue fills, and the run goes on either way.

The SDK's server speaks the protocol under its current subprotocol name `foxglove.sdk.v1` only; the
same protocol's older name `foxglove.websocket.v1` (the published spec's, still what many clients
offer) it refuses at the handshake. So the SDK server listens on a loopback port of its own and a
front (`tools.logs.live_front`) listens at HOST:PORT: it renames the subprotocol in the two handshake
headers of a client that offers only the older name and then copies bytes both ways untouched. The
front is a process of its own: its copying threads, in the run's process, would take the interpreter
lock from the control loop for every message a viewer gets.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time as wall
from dataclasses import dataclass
from typing import Any

import foxglove

DEFAULT_HOST = "127.0.0.1"  # loopback unless a host is given: a robot's data stays on the robot PC
BACKLOG = 1024  # messages buffered per viewer (≈ 3 s of a run's streams) before the oldest are dropped
SETTLE_S = 0.3  # after a viewer's first subscription, how long to wait for the rest of its subscriptions
FRONT_START_TIMEOUT_S = 10.0


class LiveError(ValueError):
    """A bad `--live` address, or a server that cannot listen there."""


@dataclass(frozen=True)
class LiveAddress:
    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"


def parse_live(text: str) -> LiveAddress:
    """'8765', 'HOST:8765' or '[::1]:8765' → LiveAddress; port 0 picks a free one."""
    text = text.strip()
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = DEFAULT_HOST, text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise LiveError(f"--live {text!r}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= number <= 65535:
        raise LiveError(f"--live {text!r}: port must be within 0…65535")
    return LiveAddress(host, number)


class _Listener:
    """Counts subscriptions (called on the SDK's threads: only bookkeeping here)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subscriptions = 0
        self.last = 0.0
        self.first = threading.Event()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscriptions += 1
            self.last = wall.monotonic()
        self.first.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscriptions -= 1


class LiveServer:
    """The WebSocket server of one run (`foxglove.websocket.v1` and `foxglove.sdk.v1`), on `context`."""

    def __init__(self, context: foxglove.Context, address: LiveAddress, name: str = "coorgrasp") -> None:
        self.listener = _Listener()
        try:
            self.server = foxglove.start_server(
                name=name, host="127.0.0.1", port=0, context=context,
                server_listener=self.listener, message_backlog_size=BACKLOG,
            )  # fmt: skip
        except Exception as exc:  # the SDK raises its own error types
            raise LiveError(f"--live {address.host}:{address.port}: cannot start the server ({exc})") from exc
        try:
            self.front, port = _start_front(address, self.server.port)
        except LiveError:
            self.server.stop()
            raise
        self.address = LiveAddress(address.host, port)

    @property
    def port(self) -> int:
        return self.address.port

    def wait_for_viewer(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` for a viewer to subscribe (then `SETTLE_S` for its other subscriptions)."""
        if timeout_s <= 0 or not self.listener.first.wait(timeout_s):
            return False
        while True:
            with self.listener.lock:
                quiet = wall.monotonic() - self.listener.last
            if quiet >= SETTLE_S:
                return True
            wall.sleep(SETTLE_S - quiet)

    def stop(self, linger_s: float = 0.5) -> None:
        """Give viewers `linger_s` to receive what is queued, then stop the server."""
        if self.listener.subscriptions > 0 and linger_s > 0:
            wall.sleep(linger_s)
        self.server.stop()
        self.front.terminate()
        try:
            self.front.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self.front.kill()
            self.front.wait()


def _start_front(address: LiveAddress, backend_port: int) -> tuple[subprocess.Popen, int]:
    """Start the front process listening at `address` for the SDK server on `backend_port`; (process, its port)."""
    command = [sys.executable, "-m", "tools.logs.live_front", address.host, str(address.port), str(backend_port)]
    front = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    # The front ends when its stdin closes, so it goes with this process however that ends.
    reply: list[str] = []
    reader = threading.Thread(target=lambda: reply.append(front.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    reader.start()
    reader.join(FRONT_START_TIMEOUT_S)
    line = reply[0].strip() if reply else ""
    kind, _, value = line.partition(" ")
    if kind == "port" and value.isdigit():
        return front, int(value)
    front.kill()
    front.wait()
    reason = value if kind == "error" else f"the front process did not start ({line or 'no answer'})"
    raise LiveError(f"--live {address.host}:{address.port}: cannot listen ({reason})")


def announce(server: LiveServer, wait_s: float) -> None:
    """Tell the operator (stderr: `--json` output stays clean) where to point Foxglove."""
    waiting = f"; waiting up to {wait_s:g} s for a viewer" if wait_s > 0 else ""
    print(f"live: Foxglove WebSocket on {server.address}{waiting}", file=sys.stderr, flush=True)
