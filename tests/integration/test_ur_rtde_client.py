"""SDU's `ur_rtde` (PyPI `ur-rtde`) against `coorgrasp sim serve`, plus the controller behaviour it relies on.

Why: `ur_rtde` is the most used RTDE client and works against real UR controllers, so the simulated controller
must accept what it sends (trailing comma after the names, hard-coded input recipe ids, input packages without
start, ...). `sim serve` runs as a subprocess, started through the `coorgrasp` console script.

`ur_rtde` always connects to port 30004, so this module needs that port for itself: run it serially (no two
copies at once). A busy 30004 skips it with the reason; the server is stopped through its control socket and
killed if it does not stop. Raw-socket requests are written byte by byte from UR's RTDE guide, not with the
shared codec. What stays out of reach: `RTDEControlInterface` needs the Dashboard server (29999) and a controller
that runs its uploaded URScript, which the emulator does not have (see `test_control_interface_is_refused`).
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import random
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

rtde_receive = pytest.importorskip("rtde_receive", reason="needs the ur-rtde wheel (pip install ur-rtde==1.6.5)")
rtde_io = pytest.importorskip("rtde_io", reason="needs the ur-rtde wheel (pip install ur-rtde==1.6.5)")
rtde_control = pytest.importorskip("rtde_control", reason="needs the ur-rtde wheel (pip install ur-rtde==1.6.5)")

from coorgrasp_rt.types import JointCommand  # noqa: E402
from drivers.ur.arm import UrArm, UrArmConfig  # noqa: E402
from drivers.ur.rtde_client import RtdeClient, RtdeClientConfig, RtdeSample  # noqa: E402

HOST = "127.0.0.1"
RTDE_PORT = 30004  # fixed in ur_rtde
STARTUP_TIMEOUT_S = 120.0

# --- the simulated robot ---------------------------------------------------------------------------------


def _port_is_free(port: int, kind: int = socket.SOCK_STREAM) -> bool:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT leftovers do not count
        try:
            probe.bind((HOST, port))
        except OSError:
            return False
    return True


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((HOST, 0))
        return probe.getsockname()[1]


def _serve_command() -> list[str]:
    """The `coorgrasp` console script of this interpreter's environment (it survives moves of the CLI module)."""
    beside = Path(sys.executable).with_name("coorgrasp")
    script = str(beside) if beside.is_file() else shutil.which("coorgrasp")
    if script:
        return [script]
    for module in ("tools.cli", "tools.cli.__main__"):
        with contextlib.suppress(ModuleNotFoundError):
            if importlib.util.find_spec(module) is not None:
                return [sys.executable, "-m", module.removesuffix(".__main__")]
    pytest.skip("neither the coorgrasp console script nor tools.cli is installed")


def _control(address: str, request: dict, timeout: float = 5.0) -> dict:
    host, port = address.rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=timeout) as conn, conn.makefile("rw") as stream:
        stream.write(json.dumps(request) + "\n")
        stream.flush()
        return json.loads(stream.readline())


class SimServe:
    """A running `coorgrasp sim serve` subprocess and the endpoints it announced."""

    def __init__(self, proc: subprocess.Popen, endpoints: dict, stderr: Path) -> None:
        self.proc = proc
        self.endpoints = endpoints
        self.stderr = stderr
        self.secondary_port = int(endpoints["secondary"].rsplit(":", 1)[1])

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            raise AssertionError(f"sim serve exited ({self.proc.returncode}):\n{self.stderr.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Iterator[SimServe]:
    if not _port_is_free(RTDE_PORT):
        pytest.skip(f"TCP {HOST}:{RTDE_PORT} is in use (ur_rtde cannot use another port; run this module alone)")
    stderr = tmp_path_factory.mktemp("sim_serve") / "stderr.txt"
    command = [
        *_serve_command(),
        *("sim", "serve", "--rtde-port", str(RTDE_PORT), "--secondary-port", "0", "--control-port", "0"),
        *("--tac3d-port", str(_free_udp_port())),  # nobody listens there: keep the frames off 9988
    ]
    with stderr.open("w") as err:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=err, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(STARTUP_TIMEOUT_S)
    endpoints: dict | None = None
    try:
        if not lines or not lines[0].strip():
            raise AssertionError(f"sim serve announced nothing:\n{stderr.read_text()[-3000:]}")
        endpoints = json.loads(lines[0])
        assert endpoints["rtde"] == f"{HOST}:{RTDE_PORT}", endpoints
        server = SimServe(proc, endpoints, stderr)
        yield server
        server.check_alive()  # nothing the clients sent took it down
    finally:
        if endpoints is not None and proc.poll() is None:
            with contextlib.suppress(OSError, ValueError):
                _control(endpoints["control"], {"stop": True})
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        proc.stdout.close()
    assert proc.returncode == 0, stderr.read_text()[-3000:]


@pytest.fixture
def closers() -> Iterator[list]:
    items: list = []
    yield items
    for item in reversed(items):
        with contextlib.suppress(Exception):
            (item.disconnect if hasattr(item, "disconnect") else item.close)()


def receiver(closers: list, variables: list[str], frequency: float = 500.0):
    interface = rtde_receive.RTDEReceiveInterface(HOST, frequency, variables)
    closers.append(interface)
    return interface


def distinct_timestamps(interface, duration_s: float) -> list[float]:
    """Poll `getTimestamp()` for `duration_s` (a 0.2 ms pause between calls leaves the CPU to the others)."""
    seen: set[float] = set()
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        seen.add(interface.getTimestamp())
        time.sleep(0.0002)
    return sorted(seen)


# --- raw RTDE packages, from UR's RTDE guide ---------------------------------------------------------------------


def raw_connect(closers: list) -> socket.socket:
    sock = socket.create_connection((HOST, RTDE_PORT), timeout=2.0)
    closers.append(sock)
    return sock


def package(kind: bytes, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), kind[0]) + payload


def recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("closed by the controller")
        data += chunk
    return data


def recv_package(sock: socket.socket) -> tuple[bytes, bytes]:
    """(type letter, payload) of the next package."""
    header = recv_exact(sock, 3)
    size, kind = struct.unpack(">HB", header)
    return bytes([kind]), recv_exact(sock, size - 3)


def recv_reply(sock: socket.socket, kind: bytes, limit: int = 1000) -> bytes:
    """The payload of the next package of `kind`, skipping data packages already in flight."""
    for _ in range(limit):
        got, payload = recv_package(sock)
        if got == kind:
            return payload
        assert got == b"U", (got, payload)
    raise AssertionError(f"no {kind!r} reply")


def negotiate(sock: socket.socket, version: int) -> bool:
    sock.sendall(package(b"V", struct.pack(">H", version)))
    return recv_package(sock) == (b"V", b"\x01")


def setup_outputs(sock: socket.socket, names: bytes, frequency: float | None) -> bytes:
    head = b"" if frequency is None else struct.pack(">d", frequency)
    sock.sendall(package(b"O", head + names))
    return recv_reply(sock, b"O")


# --- ur_rtde's RTDEReceiveInterface ----------------------------------------------------------------------------


def test_receive_interface_streams_at_500_hz(sim, closers):
    interface = receiver(closers, ["timestamp", "actual_q"])
    assert interface.isConnected()
    stamps = distinct_timestamps(interface, 2.0)
    steps = np.diff(stamps)
    assert np.allclose(steps / 0.002, np.round(steps / 0.002), atol=1e-6)  # whole controller ticks of 2 ms
    assert np.isclose(np.min(steps), 0.002)  # consecutive packages 2 ms apart: the stream runs at 500 Hz
    # how many of them a polling reader sees depends on the machine's load (a loaded 2-core box saw
    # ≈ 370/s): the 2 ms steps show the rate, the count guards against a stream that stalls
    assert len(stamps) >= 500, f"{len(stamps) / 2:.0f} distinct timestamps per second"
    assert len(interface.getActualQ()) == 6 and all(np.isfinite(interface.getActualQ()))
    # the default recipe (every variable ur_rtde knows for a 5.15 controller) is accepted too
    everything = rtde_receive.RTDEReceiveInterface(HOST)
    closers.append(everything)
    assert everything.isConnected() and len(everything.getActualTCPPose()) == 6
    assert everything.getPayload() == 0.0 and everything.getRobotMode() == 7  # RUNNING
    sim.check_alive()


def test_actual_q_equals_the_simulated_joints_while_the_arm_moves(sim, closers):
    """ur_rtde's (timestamp, actual_q) equals what our own driver decodes for the same controller tick."""
    ours: dict[float, tuple[float, ...]] = {}

    def keep(sample: RtdeSample) -> None:
        ours[sample.values["timestamp"]] = sample.values["actual_q"]

    witness = RtdeClient(RtdeClientConfig(port=RTDE_PORT), ["timestamp", "actual_q"], on_sample=keep)
    closers.append(witness)
    witness.start()
    arm = UrArm(UrArmConfig(rtde_port=RTDE_PORT, secondary_port=sim.secondary_port))
    closers.append(arm)
    arm.configure()
    arm.activate()
    interface = receiver(closers, ["timestamp", "actual_q"])
    start = arm.read(0.0).position
    stop = threading.Event()

    def drive() -> None:  # a slow sine on the wrist, streamed at 500 Hz through the servo program
        t0 = time.monotonic()
        while not stop.is_set():
            q = start.copy()
            q[5] += 0.2 * np.sin(2 * np.pi * 0.5 * (time.monotonic() - t0))
            arm.write(0.0, JointCommand(0.0, arm.joint_names, q))
            time.sleep(0.002)

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    pairs = []
    end = time.monotonic() + 2.0
    try:
        while time.monotonic() < end:
            before = interface.getTimestamp()
            q = interface.getActualQ()
            if interface.getTimestamp() == before:  # no package landed in between
                pairs.append((before, tuple(q)))
            time.sleep(0.001)
    finally:
        stop.set()
        driver.join(2.0)
        arm.hold(0.0)
    time.sleep(0.05)
    matched = [(q, ours[stamp]) for stamp, q in pairs if stamp in ours]
    assert len(matched) >= 200, (len(pairs), len(matched))
    for theirs, mine in matched:
        assert theirs == tuple(mine)  # the same doubles, bit for bit
    wrist = np.array([q[5] for q, _ in matched])
    assert np.ptp(wrist) > 0.1, np.ptp(wrist)  # the joints really moved meanwhile


def test_garbage_on_30004_does_not_disturb_a_reader(sim, closers):
    interface = receiver(closers, ["timestamp", "actual_q"])
    rng = random.Random(11)
    done = threading.Event()

    def vandal() -> None:
        trial = 0
        while not done.is_set():
            with contextlib.suppress(OSError), socket.create_connection((HOST, RTDE_PORT), timeout=1.0) as bad:
                if trial % 3 == 0:
                    bad.sendall(bytes(rng.randrange(256) for _ in range(4096)))
                elif trial % 3 == 1:
                    bad.sendall(package(b"V", b"\x00\x02") + b"\xff\xff\x00garbage")  # valid, then broken framing
                else:
                    bad.sendall(b"\x00\x05")  # half a header, then a reset
                    bad.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            trial += 1
            time.sleep(0.02)

    thread = threading.Thread(target=vandal, daemon=True)
    thread.start()
    try:
        stamps = distinct_timestamps(interface, 1.5)
    finally:
        done.set()
        thread.join(2.0)
    assert len(stamps) >= 375, f"{len(stamps) / 1.5:.0f} distinct timestamps per second"  # ≥ 250 Hz of 500
    assert np.max(np.diff(stamps)) < 0.2
    assert interface.isConnected()
    sim.check_alive()


def test_unknown_variable_is_not_found_and_start_refused(sim, closers):
    with pytest.raises(RuntimeError, match=r"not found by the controller: \[no_such_variable\]"):
        rtde_receive.RTDEReceiveInterface(HOST, 500.0, ["timestamp", "no_such_variable"])
    sock = raw_connect(closers)
    assert negotiate(sock, 2)
    sock.sendall(package(b"v"))
    assert recv_package(sock) == (b"v", struct.pack(">IIII", 5, 15, 0, 0))
    # ur_rtde's shape (trailing comma), an unknown name, an empty entry and a newer controller's variable
    assert setup_outputs(sock, b"timestamp,no_such_variable,", 500.0) == b"\x00DOUBLE,NOT_FOUND"
    assert setup_outputs(sock, b"timestamp,,actual_q", 500.0) == b"\x00DOUBLE,NOT_FOUND,VECTOR6D"
    assert setup_outputs(sock, b"actual_current_as_torque", 500.0) == b"\x00NOT_FOUND"  # 5.23, not 5.15
    sock.sendall(package(b"S"))  # no valid output recipe: an error message, then the refusal
    kind, message = recv_package(sock)
    assert kind == b"M" and b"output recipe" in message[1 : 1 + message[0]] and message[-1] == 1  # ERROR
    assert recv_package(sock) == (b"S", b"\x00")
    assert setup_outputs(sock, b"timestamp,actual_q,", 500.0) == b"\x01DOUBLE,VECTOR6D"
    sock.sendall(package(b"S"))
    assert recv_package(sock) == (b"S", b"\x01")
    kind, payload = recv_package(sock)
    assert kind == b"U" and len(payload) == 1 + 8 + 48 and payload[0] == 1


def test_protocol_version_1_and_text_messages(sim, closers):
    old = raw_connect(closers)  # never negotiates: protocol 1
    assert setup_outputs(old, b"timestamp,actual_q", None) == b"DOUBLE,VECTOR6D"  # no frequency, no recipe id
    old.sendall(package(b"S"))
    assert recv_package(old) == (b"S", b"\x01")
    packages = [recv_package(old) for _ in range(20)]
    assert all(kind == b"U" and len(payload) == 8 + 48 for kind, payload in packages)  # no recipe id either
    stamps = np.array([struct.unpack_from(">d", payload)[0] for _, payload in packages])
    assert np.median(np.diff(stamps)) == pytest.approx(0.002)  # v1 streams at the controller's full rate
    v1 = raw_connect(closers)
    assert negotiate(v1, 1)
    assert not negotiate(v1, 2)  # the version stays what was negotiated
    v1.sendall(package(b"S"))
    kind, message = recv_package(v1)  # v1 layout: level byte, then the text
    assert kind == b"M" and message[0] == 1 and b"output recipe" in message[1:]
    assert recv_package(v1) == (b"S", b"\x00")
    v2 = raw_connect(closers)
    assert not negotiate(v2, 3)
    assert negotiate(v2, 2)
    text = package(b"M", b"\x05hello\x06client\x03")  # a client's INFO message: logged, never answered
    v2.sendall(text + package(b"V", b"\x00\x02"))
    assert recv_package(v2) == (b"V", b"\x01")


def test_pause_and_start_again(sim, closers):
    sock = raw_connect(closers)
    assert negotiate(sock, 2)
    assert setup_outputs(sock, b"timestamp", 125.0) == b"\x01DOUBLE"
    sock.sendall(package(b"S"))
    assert recv_package(sock) == (b"S", b"\x01")
    first = [struct.unpack(">Bd", recv_package(sock)[1])[1] for _ in range(5)]
    assert np.median(np.diff(first)) == pytest.approx(0.008)  # 125 Hz: every 4th tick of 2 ms
    sock.sendall(package(b"P"))
    assert recv_reply(sock, b"P") == b"\x01"
    sock.settimeout(0.1)
    with pytest.raises(TimeoutError):
        recv_package(sock)  # paused: nothing more
    sock.settimeout(2.0)
    sock.sendall(package(b"P"))
    assert recv_package(sock) == (b"P", b"\x01")  # pause is always accepted
    sock.sendall(package(b"S"))
    assert recv_package(sock) == (b"S", b"\x01")
    again = struct.unpack(">Bd", recv_package(sock)[1])[1]
    assert again > first[-1] + 0.1


def test_several_recipes(sim, closers):
    """ur_rtde's IO interface: 16 input recipes with ids 1..16 it assumes, sharing a register, no start."""
    io = rtde_io.RTDEIOInterface(HOST)
    closers.append(io)
    assert io.setInputIntRegister(18, 4242) and io.setInputDoubleRegister(19, -0.5)
    assert io.setStandardDigitalOut(1, True)  # accepted; the emulator simulates no digital I/O
    names = ["timestamp", "input_int_register_18", "input_double_register_19"]
    readback = RtdeClient(RtdeClientConfig(port=RTDE_PORT, frequency=125.0), names)
    closers.append(readback)
    readback.start()
    # ur_rtde's back-to-back small writes can wait for the controller's delayed ACK (Nagle): poll a while
    wanted = {"input_int_register_18": 4242, "input_double_register_19": -0.5}
    end = time.monotonic() + 1.0
    while (values := readback.reader().wait_for_sample(1.0).values) and time.monotonic() < end:
        if all(values[name] == value for name, value in wanted.items()):
            break
        time.sleep(0.01)
    assert {name: values[name] for name in wanted} == wanted
    other = raw_connect(closers)  # another connection cannot take a register the IO interface holds
    assert negotiate(other, 2)
    other.sendall(package(b"I", b"input_int_register_30,input_int_register_18"))
    kind, payload = recv_package(other)
    assert kind == b"M" and b"input_int_register_18" in payload
    assert recv_package(other) == (b"I", b"\x00INT32,IN_USE")
    other.sendall(package(b"I", b"input_int_register_30,"))
    assert recv_package(other) == (b"I", b"\x01INT32")  # input ids count from 1, apart from the output
    other.sendall(package(b"I", b"input_int_register_30,input_double_register_30"))
    assert recv_package(other) == (b"I", b"\x02INT32,DOUBLE")  # the same connection may name a register again
    # one output recipe per connection: a new setup replaces it
    assert setup_outputs(other, b"timestamp", 500.0) == b"\x01DOUBLE"
    assert setup_outputs(other, b"timestamp,input_int_register_30", 250.0) == b"\x01DOUBLE,INT32"
    other.sendall(package(b"U", struct.pack(">Bi", 1, -7)))  # input recipe 1, no start needed
    other.sendall(package(b"S"))
    assert recv_package(other) == (b"S", b"\x01")
    for _ in range(3):
        kind, payload = recv_package(other)
        assert kind == b"U" and len(payload) == 1 + 8 + 4
    stamp, register = struct.unpack(">xdi", payload)
    assert register == -7 and stamp > 0


def test_a_client_that_stops_reading_is_disconnected_without_stalling_others(sim, closers):
    interface = receiver(closers, ["timestamp", "actual_q"])
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32768)
    sock.settimeout(2.0)
    sock.connect((HOST, RTDE_PORT))
    closers.append(sock)
    assert negotiate(sock, 2)
    big = b"actual_q,actual_qd,target_q,target_qd,target_moment,actual_current,actual_TCP_pose,actual_TCP_speed,"
    big += b"actual_TCP_force,target_TCP_pose,joint_temperatures"  # ≈ 270 kB/s at 500 Hz
    assert setup_outputs(sock, big, 500.0)[0] == 1
    sock.sendall(package(b"S"))  # and never read again ...
    stamps = distinct_timestamps(interface, 4.0)  # ... while ur_rtde keeps reading
    assert len(stamps) >= 1000, f"{len(stamps) / 4:.0f} distinct timestamps per second"  # ≥ 250 Hz of 500
    assert np.max(np.diff(stamps)) < 0.2
    closed = False
    end = time.monotonic() + 10.0
    while not closed and time.monotonic() < end:  # what was queued, then the end: the controller hung up
        try:
            closed = not sock.recv(65536)
        except ConnectionResetError:
            closed = True
    assert closed, "the controller kept streaming to a client that stopped reading"
    assert interface.isConnected()
    sim.check_alive()


def test_control_interface_is_refused(sim):
    """RTDEControlInterface needs the Dashboard server and a controller that runs its URScript: neither is here."""
    if not _port_is_free(29999):
        pytest.skip("something listens on 29999; it would answer in the emulator's place")
    with pytest.raises(RuntimeError, match="dashboard"):
        rtde_control.RTDEControlInterface(HOST)
    sim.check_alive()
