"""The `--live` server's front: listens at the operator's HOST:PORT and joins each viewer to the SDK's
Foxglove WebSocket server on a loopback port, renaming the subprotocol `foxglove.websocket.v1` (the
published spec's name, which many clients offer) to `foxglove.sdk.v1` (the only name the SDK accepts)
in the two handshake headers, then copying bytes both ways untouched, one thread per direction.

It runs as a process of its own (`python -m tools.logs.live_front HOST PORT BACKEND_PORT`; see
`tools.logs.live`) so that copying a viewer's messages never takes the run's interpreter lock. It prints
``port N`` (or ``error MESSAGE``) once, and exits when its stdin closes, i.e. with the run.
A slow viewer blocks only its own copying thread and backs up into the SDK's queue, which drops.
"""

from __future__ import annotations

import contextlib
import socket
import sys
import threading

SDK_SUBPROTOCOL = "foxglove.sdk.v1"
SPEC_SUBPROTOCOL = "foxglove.websocket.v1"
MAX_HEAD = 16384  # bytes of an HTTP upgrade request or response head
HANDSHAKE_TIMEOUT_S = 5.0


def _split_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """Read an HTTP head (up to the blank line) from `sock`: (head, bytes read past it)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk or len(data) > MAX_HEAD:
            raise OSError("incomplete or oversized WebSocket handshake")
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _rename_protocol(head: bytes, old: str, new: str) -> tuple[bytes, bool]:
    """Replace subprotocol `old` by `new` in the Sec-WebSocket-Protocol header when `new` is not offered too."""
    lines = head.split(b"\r\n")
    for i, line in enumerate(lines):
        name, sep, value = line.partition(b":")
        if sep and name.strip().lower() == b"sec-websocket-protocol":
            offered = [p.strip() for p in value.decode("latin-1").split(",")]
            if old in offered and new not in offered:
                renamed = ", ".join(new if p == old else p for p in offered)
                lines[i] = name + b": " + renamed.encode("latin-1")
                return b"\r\n".join(lines), True
    return head, False


class SubprotocolFront:
    """Accepts viewers at `host`:`port` and joins each to the SDK server on loopback `backend_port`."""

    def __init__(self, host: str, port: int, backend_port: int) -> None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.create_server((host, port), family=family)
        self.port = self.sock.getsockname()[1]
        self.backend_port = backend_port
        self._lock = threading.Lock()
        self._open: set[socket.socket] = set()
        self._closed = False
        threading.Thread(target=self._accept, name="live-accept", daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                viewer, _ = self.sock.accept()
            except OSError:
                return  # closed
            threading.Thread(target=self._join, args=(viewer,), name="live-viewer", daemon=True).start()

    def _join(self, viewer: socket.socket) -> None:
        upstream = None
        try:
            viewer.settimeout(HANDSHAKE_TIMEOUT_S)
            request, early = _split_head(viewer)
            request, renamed = _rename_protocol(request, SPEC_SUBPROTOCOL, SDK_SUBPROTOCOL)
            upstream = socket.create_connection(("127.0.0.1", self.backend_port), timeout=HANDSHAKE_TIMEOUT_S)
            upstream.sendall(request + early)
            response, rest = _split_head(upstream)
            if renamed:
                response, _ = _rename_protocol(response, SDK_SUBPROTOCOL, SPEC_SUBPROTOCOL)
            viewer.sendall(response + rest)
        except OSError:
            for s in (viewer, upstream):
                if s is not None:
                    s.close()
            return
        for s in (viewer, upstream):
            s.settimeout(None)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            if self._closed:
                viewer.close()
                upstream.close()
                return
            self._open.update((viewer, upstream))
        threading.Thread(target=self._pump, args=(viewer, upstream), name="live-up", daemon=True).start()
        self._pump(upstream, viewer)

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        """Copy bytes until either side closes, then close both (the SDK then drops that viewer)."""
        try:
            while chunk := source.recv(65536):
                sink.sendall(chunk)
        except OSError:
            pass
        for s in (source, sink):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
        with self._lock:
            self._open.difference_update((source, sink))

    def close(self) -> None:
        with self._lock:
            self._closed = True
            sockets = list(self._open)
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)  # wakes the accepting thread
        self.sock.close()
        for s in sockets:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)


def main(argv: list[str]) -> int:
    host, port, backend_port = argv[0], int(argv[1]), int(argv[2])
    try:
        front = SubprotocolFront(host, port, backend_port)
    except OSError as exc:
        print(f"error {exc.strerror or exc}", flush=True)
        return 1
    print(f"port {front.port}", flush=True)
    sys.stdin.read()  # until the run closes our stdin (or dies)
    front.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
