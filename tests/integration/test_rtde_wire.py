"""The real RTDE client and UR arm driver against the simulated UR controller over loopback.

Golden bytes are written by hand from UR's RTDE guide (not produced by the shared codec); the rest runs
`drivers.ur.arm.UrArm` / `drivers.ur.rtde_client.RtdeClient` against `sim_backends.rtde_server.RtdeServer`
on ephemeral ports, with every socket, thread and the physics thread cleaned up by fixture finalizers.
"""

from __future__ import annotations

import random
import socket
import struct
import threading
import time

import numpy as np
import pytest

from coorgrasp_rt.types import JointCommand
from drivers.base import ArmDevice, DeviceFault, LifecycleError
from drivers.ur import servo_program as sp
from drivers.ur.arm import UrArm, UrArmConfig
from drivers.ur.rtde_client import RtdeClient, RtdeClientConfig, RtdeError
from robot_description.models import ARM_JOINTS
from sim_backends.realtime import RealtimeWorld
from sim_backends.rtde_server import RtdeServer

# --- fixtures ------------------------------------------------------------------------------------------


@pytest.fixture(autouse=True)
def no_threads_left_behind():
    yield
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        left = [t.name for t in threading.enumerate() if t.name.startswith(("rtde-", "sim-physics"))]
        if not left:
            return
        time.sleep(0.01)
    raise AssertionError(f"threads still running after the test: {left}")


@pytest.fixture(scope="module")
def world(leap_world_factory):
    return leap_world_factory("box")


@pytest.fixture
def rt(world):
    home = world.model.key("home").qpos[world.qpos_index]
    world.reset(home, (-0.10, 0.50))
    realtime = RealtimeWorld(world)
    realtime.start()
    yield realtime
    realtime.stop()
    assert realtime.error is None


@pytest.fixture
def server(rt):
    srv = RtdeServer(rt, port=0, secondary_port=0)
    yield srv
    srv.close()


@pytest.fixture
def closers():
    items = []
    yield items
    for item in reversed(items):
        item.close()


@pytest.fixture
def make_arm(server, closers):
    def make(**overrides) -> UrArm:
        config = UrArmConfig(rtde_port=server.port, secondary_port=server.secondary_port, **overrides)
        arm = UrArm(config)
        closers.append(arm)
        return arm

    return make


@pytest.fixture
def active_arm(make_arm):
    arm = make_arm()
    arm.configure()
    arm.activate()
    return arm


def raw_connect(server: RtdeServer, closers) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=2.0)
    closers.append(sock)
    return sock


def recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    return data


def recv_package(sock: socket.socket) -> bytes:
    header = recv_exact(sock, 3)
    size = struct.unpack(">H", header[:2])[0]
    return header + recv_exact(sock, size - 3)


def servo_to(arm: UrArm, target: np.ndarray, duration: float, hold_s: float = 0.0) -> None:
    """Stream a linear ramp from the present position to `target` at 500 Hz, then hold it."""
    start = arm.read(0.0).position
    t0 = time.monotonic()
    while True:
        s = (time.monotonic() - t0) / duration
        q = start + (target - start) * min(s, 1.0)
        arm.write(0.0, JointCommand(0.0, ARM_JOINTS, q))
        if s >= 1.0 + hold_s / duration:
            return
        time.sleep(0.002)


# --- golden bytes and UR's protocol expectations ------------------------------------------------------------


def test_handshake_golden_bytes(server, closers):
    sock = raw_connect(server, closers)
    sock.sendall(bytes.fromhex("0005560002"))  # request protocol version 2
    assert recv_package(sock) == bytes.fromhex("00045601")
    sock.sendall(bytes.fromhex("000376"))  # get controller version
    assert recv_package(sock) == bytes.fromhex("001376 00000005 0000000F 00000000 00000000")
    # setup outputs at 125 Hz (40 5F 40 00 … is 125.0): one unknown name → NOT_FOUND, recipe id 0
    names = b"timestamp,robot_mode,no_such_output"
    sock.sendall(struct.pack(">HB", 3 + 8 + len(names), 0x4F) + bytes.fromhex("405F400000000000") + names)
    types = b"DOUBLE,INT32,NOT_FOUND"
    assert recv_package(sock) == struct.pack(">HB", 3 + 1 + len(types), 0x4F) + b"\x00" + types
    names = b"timestamp,robot_mode"
    sock.sendall(struct.pack(">HB", 3 + 8 + len(names), 0x4F) + bytes.fromhex("405F400000000000") + names)
    assert recv_package(sock) == bytes.fromhex("00104F01") + b"DOUBLE,INT32"
    sock.sendall(bytes.fromhex("000353"))  # start
    assert recv_package(sock) == bytes.fromhex("00045301")
    packages = [recv_package(sock) for _ in range(9)]
    for package in packages:  # 3 header + recipe id + double + int32 = 16 bytes
        assert package[:4] == bytes.fromhex("00105501")
        assert package[12:16] == bytes.fromhex("00000007")  # robot_mode RUNNING
    stamps = [struct.unpack(">d", p[4:12])[0] for p in packages]
    steps = np.diff(stamps) / 0.002  # controller ticks of 2 ms between packages: 4 at 125 Hz (more if one is late)
    assert np.allclose(steps, np.round(steps), atol=1e-6) and np.median(np.round(steps)) == 4
    sock.sendall(bytes.fromhex("000350"))  # pause: the reply may follow data packages already in flight
    for _ in range(100):
        package = recv_package(sock)
        if package[2] != 0x55:
            break
    assert package == bytes.fromhex("00045001")


def test_text_message_layout_and_refusals(server, closers):
    sock = raw_connect(server, closers)
    sock.sendall(bytes.fromhex("0005560002"))
    assert recv_package(sock) == bytes.fromhex("00045601")
    sock.sendall(bytes.fromhex("0005560001"))  # protocol 1 is refused
    assert recv_package(sock) == bytes.fromhex("00045600")
    sock.sendall(bytes.fromhex("000353"))  # start without an output recipe: error message, then refusal
    message = recv_package(sock)
    assert message[2] == 0x4D
    n_msg = message[3]
    text = message[4 : 4 + n_msg]
    n_src = message[4 + n_msg]
    source = message[5 + n_msg : 5 + n_msg + n_src]
    level = message[5 + n_msg + n_src]
    assert len(message) == 6 + n_msg + n_src == struct.unpack(">H", message[:2])[0]
    assert b"output recipe" in text and source == b"RTDE" and level == 1  # ERROR
    assert recv_package(sock) == bytes.fromhex("00045300")
    # frequency above the controller's 500 Hz (1000.0 = 40 8F 40 00 …): refused with recipe id 0
    sock.sendall(struct.pack(">HB", 3 + 8 + 9, 0x4F) + bytes.fromhex("408F400000000000") + b"timestamp")
    assert recv_package(sock)[2] == 0x4D
    assert recv_package(sock) == bytes.fromhex("000A4F00") + b"DOUBLE"


def test_negotiation_not_found_and_in_use(server, closers):
    config = RtdeClientConfig(port=server.port, frequency=125.0)
    bad = RtdeClient(config, ["timestamp", "actual_q", "bogus_variable"])
    closers.append(bad)
    with pytest.raises(RtdeError, match=r"bogus_variable \(NOT_FOUND\)"):
        bad.start()
    first = RtdeClient(config, ["timestamp"], inputs=[["input_int_register_30", "input_double_register_30"]])
    closers.append(first)
    first.start()
    assert first.controller_version is not None and first.controller_version.major == 5
    second = RtdeClient(config, ["timestamp"], inputs=[["input_double_register_30"]])
    closers.append(second)
    with pytest.raises(RtdeError, match=r"input_double_register_30 \(IN_USE\).*controlled by another RTDE client"):
        second.start()
    first.close()
    time.sleep(0.1)  # the server releases the registers when it sees the disconnect
    third = RtdeClient(config, ["timestamp"], inputs=[["input_double_register_30"]])
    closers.append(third)
    third.start()
    third.commander(0).send({"input_double_register_30": 1.5})
    deadline = time.monotonic() + 1.0
    while server.input_register("input_double_register_30") != 1.5 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.input_register("input_double_register_30") == 1.5


def test_streaming_rates_and_reader_cannot_command(server, closers):
    fast = RtdeClient(RtdeClientConfig(port=server.port, frequency=500.0), ["timestamp", "actual_q"])
    slow = RtdeClient(RtdeClientConfig(port=server.port, frequency=125.0), ["timestamp", "actual_TCP_pose"])
    for client in (fast, slow):
        closers.append(client)
        client.start()
    time.sleep(1.0)
    fast_stats, slow_stats = fast.reader().stats(), slow.reader().stats()
    assert 430 <= fast_stats.packages <= 520, fast_stats
    assert 110 <= slow_stats.packages <= 130, slow_stats
    # Gaps (a package later than 1.5 periods) depend on the machine's load; 10 % still shows the stream.
    assert fast_stats.gaps <= 50 and slow_stats.gaps <= 12
    sample = slow.reader().sample()
    assert len(sample.values["actual_TCP_pose"]) == 6
    with pytest.raises(RtdeError, match="no input recipe"):
        fast.commander()
    reader = fast.reader()
    assert not any(hasattr(reader, attr) for attr in ("send", "write", "commander"))


def test_tcp_pose_matches_the_world(server, rt, closers):
    client = RtdeClient(RtdeClientConfig(port=server.port), ["actual_TCP_pose", "actual_q"])
    closers.append(client)
    client.start()
    pose = np.array(client.reader().wait_for_sample(1.0).values["actual_TCP_pose"])
    with rt.lock:
        site = rt.world.model.site("attachment_site").id
        position = rt.world.data.site_xpos[site].copy()
        rotation = rt.world.data.site_xmat[site].reshape(3, 3).copy()
    assert np.allclose(pose[:3], position, atol=1e-4)
    angle = np.linalg.norm(pose[3:])
    axis = pose[3:] / angle
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # Rodrigues
    assert np.allclose(R, rotation, atol=1e-3)


# --- the arm driver ------------------------------------------------------------------------------------


def test_connect_failure_is_a_device_fault():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens there now
    arm = UrArm(UrArmConfig(rtde_port=port, connect_timeout_s=0.5))
    assert isinstance(arm, ArmDevice) and arm.joint_names == ARM_JOINTS
    with pytest.raises(DeviceFault, match="cannot connect"):
        arm.configure()
    arm.close()
    with pytest.raises(ValueError, match="stall_timeout_s"):
        UrArmConfig(stall_timeout_s=0.5)
    with pytest.raises(ValueError, match="gain"):
        UrArmConfig(gain=5.0)


def test_lifecycle_permissions_and_refused_commands(make_arm, server):
    arm = make_arm()
    with pytest.raises(LifecycleError):
        arm.read(0.0)
    arm.configure()
    state = arm.read(0.0)
    assert state.names == ARM_JOINTS and np.all(np.isfinite(state.position))
    command = JointCommand(0.0, ARM_JOINTS, state.position)
    with pytest.raises(LifecycleError):
        arm.write(0.0, command)  # configured may read, not command
    arm.activate()
    assert server.program is not None and server.program.version == sp.PROGRAM_VERSION
    with pytest.raises(DeviceFault, match="do not match"):
        arm.write(0.0, JointCommand(0.0, ("a", "b", "c", "d", "e", "f"), state.position))
    far = state.position + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    with pytest.raises(DeviceFault, match=r"wrist_3_joint target is 1\.000 rad from the measured"):
        arm.write(0.0, JointCommand(0.0, ARM_JOINTS, far))
    outside = state.position.copy()
    outside[2] = 3.5
    with pytest.raises(DeviceFault, match=r"elbow_joint = 3\.5000 rad not in"):
        arm.write(0.0, JointCommand(0.0, ARM_JOINTS, outside))
    time.sleep(0.05)
    assert server.program_state == sp.ProgramState.IDLE  # nothing refused reached the program
    assert np.allclose(arm.read(0.0).position, state.position, atol=1e-3)
    arm.deactivate()
    with pytest.raises(LifecycleError):
        arm.write(0.0, command)


def test_servo_commands_move_the_arm(active_arm, server):
    arm = active_arm
    start = arm.read(0.0).position
    target = start + np.array([0.10, -0.05, 0.05, 0.0, 0.1, -0.1])
    servo_to(arm, target, duration=0.5, hold_s=0.6)  # the simulated joint PD lags a ramp by ~0.3 s
    state = arm.read(0.0)
    assert np.max(np.abs(state.position - target)) < 5e-3, state.position - target
    assert np.max(np.abs(state.velocity)) < 0.05
    sample = arm.reader.sample()
    assert np.allclose(sample.values["target_q"], target, atol=1e-9)
    assert sample.values[sp.OUT_STATE] == sp.ProgramState.SERVOING
    assert 0 <= arm.sequence - sample.values[sp.OUT_LAST_SEQUENCE] <= 10
    # hold: the program stops the arm and leaves servo mode; writing again resumes servoing
    arm.hold(0.0)
    time.sleep(0.05)
    assert server.program_state == sp.ProgramState.STOPPED
    held = arm.read(0.0).position
    time.sleep(0.1)
    assert np.allclose(arm.read(0.0).position, held, atol=1e-3)
    servo_to(arm, start, duration=0.3, hold_s=0.1)
    assert server.program_state == sp.ProgramState.SERVOING
    assert np.allclose(arm.reader.sample().values["target_q"], start, atol=1e-9)


def test_watchdog_stops_the_arm_when_commands_stop(active_arm, server):
    arm = active_arm
    start = arm.read(0.0).position
    velocity = np.array([0.5, 0, 0, 0, 0, 0])  # rad/s on the base joint
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.3:
        arm.write(0.0, JointCommand(0.0, ARM_JOINTS, start + velocity * (time.monotonic() - t0 + 0.01)))
        time.sleep(0.002)
    last_write = time.monotonic()
    assert arm.read(0.0).velocity[0] > 0.3  # moving
    while server.program_state != sp.ProgramState.WATCHDOG:
        assert time.monotonic() - last_write < 0.5, "watchdog did not trip"
        time.sleep(0.002)
    tripped = time.monotonic() - last_write
    # On the controller's clock the 100 ms watchdog trips in the first iteration that finds the program
    # without a new command for longer than that. Seen from the test thread, scheduling on a loaded host adds
    # to the trip time, so the wall-clock bound only rules out a trip before the limit or far after it.
    stale = server.watchdog_stale_s
    assert stale is not None and stale[0] <= 0.1 < stale[1], stale
    assert 0.09 <= tripped <= 0.4, tripped
    time.sleep(0.3)
    position = arm.reader.sample().values["actual_q"]
    time.sleep(0.1)
    assert np.allclose(arm.reader.sample().values["actual_q"], position, atol=1e-3)  # stopped
    with pytest.raises(DeviceFault, match="watchdog stopped the arm"):
        arm.read(0.0)
    # the latch holds until servo mode is left; hold + fresh commands resume
    arm.hold(0.0)
    time.sleep(0.02)
    servo_to(arm, np.asarray(position), duration=0.1)
    assert server.program_state == sp.ProgramState.SERVOING


def _time_to_fault(arm: UrArm, inject, limit_s: float = 1.0) -> tuple[float, str]:
    """Keep the driver reading and writing at 500 Hz; return (seconds from `inject()` to DeviceFault, message)."""
    q = arm.read(0.0).position
    for _ in range(50):
        arm.write(0.0, JointCommand(0.0, ARM_JOINTS, q))
        arm.read(0.0)
        time.sleep(0.002)
    t0 = time.monotonic()
    inject()
    while time.monotonic() - t0 < limit_s:
        try:
            arm.read(0.0)
            arm.write(0.0, JointCommand(0.0, ARM_JOINTS, q))
        except DeviceFault as exc:
            assert exc.device == "ur5e"
            return time.monotonic() - t0, str(exc)
        time.sleep(0.001)
    raise AssertionError("no DeviceFault")


def test_dropped_connection_is_detected_and_server_keeps_serving(active_arm, server, closers):
    elapsed, message = _time_to_fault(active_arm, lambda: server.inject("rtde-drop"))
    assert elapsed < 0.1, elapsed
    assert "connection lost" in message or "closed by the controller" in message
    with pytest.raises(DeviceFault):
        active_arm.write(0.0, JointCommand(0.0, ARM_JOINTS, np.zeros(6)))
    # the program's watchdog stops the arm now that commands stopped
    deadline = time.monotonic() + 1.0
    while server.program_state != sp.ProgramState.WATCHDOG and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.program_state == sp.ProgramState.WATCHDOG
    again = RtdeClient(RtdeClientConfig(port=server.port), ["timestamp"], inputs=[list(sp.INPUT_REGISTERS)])
    closers.append(again)
    again.start()  # registers were released by the drop
    assert again.reader().wait_for_sample(1.0).values["timestamp"] > 0


def test_stalled_stream_is_detected_within_50_ms(active_arm, server, make_arm):
    """40 ms stall timeout + the last package's age + polling slack. The hosts these tests run on pause now and
    then for 13–23 ms (docs/results.md), which can land in the window: up to three attempts, each with a
    fresh driver; a driver that is slow to see the stall is slow every time."""
    arm, times = active_arm, []
    for _ in range(3):
        elapsed, message = _time_to_fault(arm, lambda: server.inject("rtde-stall"))
        assert "stalled" in message
        times.append(elapsed)
        if elapsed <= 0.05 + 0.01:
            break
        server.clear("rtde-stall")
        arm.close()  # its session holds the input registers a fresh driver needs
        arm = make_arm()
        arm.configure()
        arm.activate()
    assert min(times) <= 0.05 + 0.01, times


@pytest.mark.parametrize(
    ("fault", "pattern"),
    [
        ("protective-stop", r"safety_mode 3 \(PROTECTIVE_STOP\)"),
        ("emergency-stop", r"safety_mode 7 \(ROBOT_EMERGENCY_STOP\)"),
        ("rtde-nan", "non-finite value in actual_q"),
    ],
)
def test_safety_stops_and_invalid_data_are_faults(active_arm, server, fault, pattern):
    elapsed, message = _time_to_fault(active_arm, lambda: server.inject(fault))
    assert elapsed < 0.1
    import re

    assert re.search(pattern, message), message


def test_program_version_mismatch_and_missing_program(make_arm, server):
    no_program = make_arm(upload_program=False, handshake_timeout_s=0.2)
    no_program.configure()
    with pytest.raises(DeviceFault, match=r"version mismatch: the controller reports 0"):
        no_program.activate()
    no_program.close()
    text = sp.render_program().replace(f"version={sp.PROGRAM_VERSION} ", "version=99 ", 1)
    sp.upload_program("127.0.0.1", server.secondary_port, text)
    deadline = time.monotonic() + 1.0
    while server.program is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.program is not None and server.program.version == 99
    old = make_arm(upload_program=False, handshake_timeout_s=0.3)
    old.configure()
    with pytest.raises(DeviceFault, match=r"controller reports 99 .* needs 1"):
        old.activate()


def test_secondary_port_rejects_foreign_scripts(server):
    sp.upload_program("127.0.0.1", server.secondary_port, "def foo():\n  movej([0, 0, 0, 0, 0, 0])\nend\n")
    deadline = time.monotonic() + 1.0
    while not any("rejected" in e for e in server.events) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert any("script rejected" in e for e in server.events)
    assert server.program is None


def test_garbage_client_does_not_break_another(server, closers):
    good = RtdeClient(RtdeClientConfig(port=server.port), ["timestamp", "actual_q"])
    closers.append(good)
    good.start()
    time.sleep(0.2)
    before = good.reader().stats()
    rng = random.Random(7)
    for trial in range(6):
        bad = raw_connect(server, closers)
        if trial % 3 == 0:
            bad.sendall(bytes(rng.randrange(256) for _ in range(4096)))
        elif trial % 3 == 1:
            bad.sendall(bytes.fromhex("0005560002") + b"\xff\xff\x00garbage")  # valid, then broken framing
        else:
            bad.sendall(bytes.fromhex("0005"))  # half a header, then vanish
            bad.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        bad.close()
    time.sleep(0.5)
    after = good.reader().stats()
    good.reader().check()
    assert after.packages - before.packages >= 200  # ≈ 350 in 0.7 s at 500 Hz
    assert after.gaps - before.gaps <= 15
    assert server.client_count == 1


def test_a_client_that_stops_draining_is_disconnected(server, closers):
    sock = raw_connect(server, closers)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32768)
    sock.sendall(bytes.fromhex("0005560002"))
    assert recv_package(sock) == bytes.fromhex("00045601")
    names = ",".join(["actual_q", "actual_qd", "target_q", "target_qd", "target_moment", "actual_current"]).encode()
    names += b",actual_TCP_pose,actual_TCP_speed,actual_TCP_force,target_TCP_pose,joint_temperatures"
    sock.sendall(struct.pack(">HB", 3 + 8 + len(names), 0x4F) + struct.pack(">d", 500.0) + names)
    assert recv_package(sock)[3] == 1
    sock.sendall(bytes.fromhex("000353"))  # start, then never read again (≈ 0.5 MB/s of data packages)
    deadline = time.monotonic() + 10.0
    while server.client_count and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.client_count == 0
