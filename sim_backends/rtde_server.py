"""A simulated UR controller: the RTDE server (TCP 30004) and the secondary interface (30002) over a RealtimeWorld.

Why: the real arm driver (`drivers.ur.arm.UrArm`) and third-party RTDE clients (SDU's `ur_rtde`, UR's Python
client) run unmodified against this emulator in wire-level dry runs and integration tests. It answers the RTDE
requests the way UR's RTDE guide describes the controller, not the way one particular client happens to talk:

- Protocol versions 1 and 2 (a connection speaks 1 until a request for 2 is accepted). Version 1: output setup
  without a frequency (the controller's full rate), its reply without a recipe id, output data packages without
  a recipe id, controller text messages as level byte + text. Version 2: output setup with a frequency, replies
  and output data packages with the recipe id, text messages as length-prefixed message and source + level.
  Input setup replies and input data packages carry the recipe id in both versions; text messages from the
  client use the length-prefixed layout in both (as the guide and UR's Python client have it). Emulator choice
  (UR documents no renegotiation): once a version is accepted, a request for another version is refused.
- Setup names are comma separated; one trailing separator is ignored (ur_rtde and older URCL send
  "timestamp,actual_q,"). Any other name the controller does not know, an empty one included, is answered
  `NOT_FOUND` and makes the recipe invalid (recipe id 0). The variables known are the guide's, gated by the
  emulated controller version (5.15.0.0 for e-Series, 3.15.8.0 when `frequency_limit` is 125 like a CB3), so
  e.g. `actual_current_as_torque` (5.23) is `NOT_FOUND`; `input_*` registers can also be read back as outputs.
  The guide's 2048-byte limit on a names list is not enforced (a package above 16 kB ends the connection).
- One output recipe per connection ("the CON only supports one output recipe"): a new setup replaces it, a
  valid one is answered with recipe id 1 (emulator choice: UR does not say which id a replacement gets), an
  invalid one leaves none. The v2 frequency must be in [1, `frequency_limit`] Hz, otherwise the recipe is refused
  with an error text message; packages go out every floor(`frequency_limit` / frequency) controller ticks, as the
  guide says (so 300 Hz on a 500 Hz controller streams at 500 Hz, 200 Hz at 250 Hz).
- Input recipes: up to 255 per connection with ids 1, 2, … counted apart from the output recipe (ur_rtde's
  IO and control interfaces hard-code these ids); one variable may appear in several recipes of the same
  connection, another connection's variable is `IN_USE` until that connection closes. Input data packages take
  effect whether or not the stream is started (ur_rtde's RTDEIOInterface never sends start).
- Start is refused (0) without a valid output recipe; pause is always accepted. A duplicate name in a recipe is
  refused with recipe id 0 and an error text message (emulator choice). Each request gets exactly one reply of
  its own type, in order; the controller sends text messages only for refusals and protocol errors (ur_rtde
  reads exactly one package per request, so an unasked-for message in a successful handshake would derail it).
- Streaming: one controller thread ticks at `frequency_limit` (2 ms at 500 Hz) of wall time, on absolute
  deadlines, and sends each started client the newest state at its divider; packages are built `send_lead_s`
  (0.8 ms) ahead and sent on the deadline (see `_tick_loop`).
  Missed ticks are skipped, as a controller short of time does, so `timestamp` (tick × period) then jumps.
  `send_lateness()` gives the recent ticks' send times relative to their deadlines (the emulator's own pacing,
  apart from anything the network or the client adds). A client whose
  unsent backlog exceeds 256 kB (it stopped draining) is disconnected, as a real controller does; sends never
  block, so neither the other clients nor the physics wait for it.
- The servo program: a script uploaded on the secondary port is accepted if its first line is a
  `coorgrasp_servo` header (`drivers.ur.servo_program.parse_header`); a real controller would instead run the
  text as URScript. The emulator executes the same register semantics every controller tick: servoj sets the
  arm joints' position targets, stopj holds the present position, the watchdog stops the arm when the
  sequence counter stops changing. A program with another version publishes its version and heartbeat but
  commands nothing (the driver's handshake must catch the mismatch). A non-finite servoj target ends the
  program (a URScript runtime error would). Any other URScript (ur_rtde's `rtde_control` script included) is
  rejected: the emulator does not interpret URScript. There is no Dashboard server (29999).
- Outputs served from the world (under `rt.lock`): timestamp, actual_q/qd, target_q, target_moment and
  actual_current (the actuator torques; actual_current = torque / `NOMINAL_TORQUE_CONSTANT`, a placeholder,
  not a UR figure), actual_TCP_pose (the `attachment_site` pose in the world frame, which is the arm's base
  frame here, as [x, y, z, rx, ry, rz] with a rotation vector), robot_mode, safety_mode, runtime_state,
  robot_status_bits, speed_scaling, the output registers and the read-back of the input registers; every other
  known output (I/O, voltages, temperatures, payload, …) is served as zeros. Digital and analog I/O and the
  speed slider are not simulated: their inputs are stored and have no effect.

Faults (`inject(name)`, undone by `clear(name)` or `clear()`): "rtde-drop" closes every RTDE connection
abruptly (TCP reset; the server keeps listening), "rtde-stall" stops sending data packages while sockets stay
open and requests are still answered, "rtde-nan" puts NaN into actual_q, "protective-stop" and
"emergency-stop" switch safety_mode (3 / 7) and stop the program and the arm.

Garbage from one client (framing errors) closes only that connection; every other client keeps streaming.
Binds loopback by default; `port=0` / `secondary_port=0` pick free ports (see `port`, `secondary_port`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import selectors
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import mujoco
import numpy as np

from drivers.ur import rtde_codec as codec
from drivers.ur import servo_program as sp
from drivers.ur.rtde_codec import PackageType, Recipe, RtdeValue
from robot_description.models import ARM_JOINTS
from sim_backends.realtime import RealtimeWorld

_log = logging.getLogger(__name__)

FAULTS = ("rtde-drop", "rtde-stall", "rtde-nan", "protective-stop", "emergency-stop")
NOMINAL_TORQUE_CONSTANT = 10.0  # N·m/A, emulator placeholder for actual_current
MAX_BACKLOG = 256 * 1024
MAX_SCRIPT = 1 << 20
TCP_SITE = "attachment_site"

# Values of the standard status outputs (UR's RTDE guide / client library constants).
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL = 1
SAFETY_PROTECTIVE_STOP = 3
SAFETY_ROBOT_EMERGENCY_STOP = 7
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
STATUS_POWER_ON = 1 << 0
STATUS_PROGRAM_RUNNING = 1 << 1

_ZERO: dict[str, RtdeValue] = {
    "BOOL": False,
    "UINT8": 0,
    "UINT32": 0,
    "UINT64": 0,
    "INT32": 0,
    "DOUBLE": 0.0,
    "VECTOR3D": (0.0, 0.0, 0.0),
    "VECTOR6D": (0.0,) * 6,
    "VECTOR6INT32": (0,) * 6,
    "VECTOR6UINT32": (0,) * 6,
}

E_SERIES_VERSION = codec.ControllerVersion(5, 15, 0, 0)
CB3_VERSION = codec.ControllerVersion(3, 15, 8, 0)
SUPPORTED_PROTOCOLS = (1, 2)
MAX_INPUT_RECIPES = 255  # recipe id 0 is reserved for "refused"
OUTPUT_RECIPE_ID = 1  # the controller supports one output recipe per connection

_Since = tuple[tuple[int, ...] | None, tuple[int, ...] | None]  # first (CB3, e-Series) version; None: never
_ALWAYS: _Since = ((3, 4), (5, 0))
_UPPER_REGISTERS: _Since = ((3, 9), (5, 3))

# Variables the controller knows beyond the codec's tables, from UR's RTDE guide (name: type, introduced in).
_EXTRA_OUTPUTS: dict[str, tuple[str, _Since]] = {
    "elbow_velocity": ("VECTOR3D", ((3, 5), (5, 0))),
    "analog_io_types": ("UINT32", _ALWAYS),
    "standard_analog_input0": ("DOUBLE", _ALWAYS),
    "standard_analog_input1": ("DOUBLE", _ALWAYS),
    "standard_analog_output0": ("DOUBLE", _ALWAYS),
    "standard_analog_output1": ("DOUBLE", _ALWAYS),
    "io_current": ("DOUBLE", _ALWAYS),
    "euromap67_input_bits": ("UINT32", _ALWAYS),
    "euromap67_output_bits": ("UINT32", _ALWAYS),
    "euromap67_24V_voltage": ("DOUBLE", _ALWAYS),
    "euromap67_24V_current": ("DOUBLE", _ALWAYS),
    "tool_mode": ("UINT32", _ALWAYS),
    "tool_analog_input_types": ("UINT32", _ALWAYS),
    "tool_analog_input0": ("DOUBLE", _ALWAYS),
    "tool_analog_input1": ("DOUBLE", _ALWAYS),
    "tool_output_voltage": ("INT32", _ALWAYS),
    "tool_output_current": ("DOUBLE", _ALWAYS),
    "tool_temperature": ("DOUBLE", _ALWAYS),
    "tcp_force_scalar": ("DOUBLE", _ALWAYS),
    "tool_output_mode": ("UINT8", _ALWAYS),
    "tool_digital_output0_mode": ("UINT8", _ALWAYS),
    "tool_digital_output1_mode": ("UINT8", _ALWAYS),
    "payload": ("DOUBLE", ((3, 11), (5, 5, 1))),
    "payload_cog": ("VECTOR3D", ((3, 11), (5, 5, 1))),
    "payload_inertia": ("VECTOR6D", ((3, 15), (5, 11))),
    "script_control_line": ("UINT32", ((3, 14), (5, 9))),
    "ft_raw_wrench": ("VECTOR6D", (None, (5, 9))),
    "actual_current_as_torque": ("VECTOR6D", (None, (5, 23))),
    **{f"output_bit_register_{n}": ("BOOL", _UPPER_REGISTERS) for n in range(64, 128)},
    **{f"input_bit_register_{n}": ("BOOL", _UPPER_REGISTERS) for n in range(64, 128)},
}
_EXTRA_INPUTS: dict[str, tuple[str, _Since]] = {
    "standard_analog_output_mask": ("UINT8", _ALWAYS),
    "standard_analog_output_type": ("UINT8", _ALWAYS),
    "standard_analog_output_0": ("DOUBLE", _ALWAYS),
    "standard_analog_output_1": ("DOUBLE", _ALWAYS),
    "external_force_torque": ("VECTOR6D", ((3, 3), (5, 0))),
    **{f"input_bit_register_{n}": ("BOOL", _UPPER_REGISTERS) for n in range(64, 128)},
}
_GATED: dict[str, _Since] = {
    "safety_status": ((3, 10), (5, 4)),
    "elbow_position": ((3, 5), (5, 0)),
    **{
        f"{kind}_{io}_register_{n}": _UPPER_REGISTERS
        for kind in ("input", "output")
        for io in ("int", "double")
        for n in range(24, 48)
    },
}


def _available(since: _Since, version: codec.ControllerVersion) -> bool:
    first = since[0] if version.major < 5 else since[1]
    return first is not None and (version.major, version.minor, version.bugfix) >= first


def controller_variables(version: codec.ControllerVersion) -> tuple[dict[str, str], dict[str, str]]:
    """(outputs, inputs): every RTDE variable a controller of `version` knows, with its type.

    The outputs include the read-back of the input registers (`input_int_register_X` and friends), as on a
    real controller; a variable introduced in a later version than `version` is left out (so `NOT_FOUND`).
    """
    outputs = {**codec.OUTPUT_VARIABLES}
    outputs.update({n: t for n, t in codec.INPUT_VARIABLES.items() if n.startswith("input_")})
    inputs = {**codec.INPUT_VARIABLES}
    for table, extra in ((outputs, _EXTRA_OUTPUTS), (inputs, _EXTRA_INPUTS)):
        for name, (rtde_type, since) in extra.items():
            if _available(since, version):
                table[name] = rtde_type
    for table in (outputs, inputs):
        for name, since in _GATED.items():
            if name in table and not _available(since, version):
                del table[name]
    return outputs, inputs


def _split_names(raw: bytes) -> list[str]:
    """Variable names of a setup request: comma separated, one trailing separator ignored (ur_rtde sends one).

    Never fails: bytes that are not ASCII decode to names no controller knows, so they answer `NOT_FOUND`.
    """
    text = raw.decode("latin-1")
    if text.endswith(","):
        text = text[:-1]
    return text.split(",")


def rotation_vector(xmat: np.ndarray) -> np.ndarray:
    """Axis-angle vector (angle in [0, π]) of a 3 × 3 rotation matrix given row-major (MuJoCo's xmat)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(xmat, dtype=float).reshape(9))
    if quat[0] < 0:
        quat = -quat
    s = float(np.linalg.norm(quat[1:]))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, float(quat[0]))
    return quat[1:] / s * angle


def _sleep_until(deadline: float) -> None:
    """Sleep until `time.perf_counter()` reaches `deadline` (returns at once if it has)."""
    remaining = deadline - time.perf_counter()
    if remaining > 0:
        time.sleep(remaining)


# --- the servo program's semantics ---------------------------------------------------------------------


class ServoExecutor:
    """The register semantics of `coorgrasp_servo.urscript`, one program iteration per `cycle` call.

    Mirrors the script line by line: an iteration that ran servoj blocks for `servo_t`, any other for one
    controller step; `stale` adds the previous iteration's duration when the sequence counter did not change.
    `speaks` is False for a program of another version (then only the version and heartbeat are published).
    """

    def __init__(self, params: sp.ServoParams, sequence: int, step_time: float) -> None:
        self.params = params
        self.speaks = params.version == sp.PROGRAM_VERSION
        self.step_time = step_time
        self.last_seq = sequence
        self.last_executed = sequence
        self.stale = 0.0
        self.state = sp.ProgramState.IDLE
        self.beat = 0
        self.busy_until = -math.inf
        self.last_time: float | None = None
        # (before, at) the iteration that tripped the watchdog: controller seconds without a new command
        self.stale_at_trip: tuple[float, float] | None = None

    def cycle(self, now: float, seq: int, mode: int, q: tuple[float, ...]) -> str | None:
        """One iteration at controller time `now` [s]: the motion call it makes ("servoj", "stopj" or None).

        Ticks while the previous iteration still blocks (servoj for `servo_t`) do nothing. `stale` grows by
        the time since the previous iteration (on a real controller that is the iteration's own duration).
        """
        if now < self.busy_until - 1e-9:
            return None
        elapsed = self.step_time if self.last_time is None else now - self.last_time
        self.last_time = now
        action: str | None = None
        duration = self.step_time
        if self.speaks:
            if seq != self.last_seq:
                self.last_seq = seq
                self.stale = 0.0
            else:
                self.stale += elapsed
            if mode == sp.Mode.SERVO:
                if self.state == sp.ProgramState.WATCHDOG:
                    pass
                elif self.stale > self.params.watchdog_s:
                    action = "stopj"
                    self.state = sp.ProgramState.WATCHDOG
                    self.stale_at_trip = (self.stale - elapsed, self.stale)
                else:
                    self.state = sp.ProgramState.SERVOING
                    self.last_executed = seq
                    action = "servoj"
                    duration = self.params.servo_t
            else:
                if self.state == sp.ProgramState.SERVOING:
                    action = "stopj"
                self.state = sp.ProgramState.STOPPED if mode == sp.Mode.STOP else sp.ProgramState.IDLE
        self.beat = 0 if self.beat >= 1_000_000_000 else self.beat + 1
        self.busy_until = now + duration
        return action

    def outputs(self) -> dict[str, int]:
        return {
            sp.OUT_VERSION: self.params.version,
            sp.OUT_LAST_SEQUENCE: self.last_executed,
            sp.OUT_STATE: int(self.state),
            sp.OUT_HEARTBEAT: self.beat,
        }


# --- connections -----------------------------------------------------------------------------------------


@dataclass
class _OutputRecipe:
    """The connection's output recipe: a package every `divider` controller ticks, the first on the next tick."""

    recipe: Recipe
    divider: int
    due: int = 0  # ticks until the next package


@dataclass
class _Client:
    sock: socket.socket
    peer: str
    reader: codec.PacketReader = field(
        default_factory=lambda: codec.PacketReader(max_size=16384, known_types_only=False)
    )
    lock: threading.Lock = field(default_factory=threading.Lock)
    backlog: bytearray = field(default_factory=bytearray)
    output: _OutputRecipe | None = None
    inputs: dict[int, Recipe] = field(default_factory=dict)
    next_input_id: int = 1
    protocol: int = 1  # until a request for another version is accepted
    negotiated: bool = False
    started: bool = False
    dead: bool = False
    sent: int = 0

    def send(self, data: bytes) -> bool:
        """Queue and send what the socket takes now; a client that stopped draining gets shut down."""
        with self.lock:
            if self.dead:
                return False
            self.backlog += data
            try:
                n = self.sock.send(self.backlog)
                del self.backlog[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._kill()
                return False
            if len(self.backlog) > MAX_BACKLOG:
                _log.warning("RTDE client %s stopped draining; disconnecting it", self.peer)
                self._kill()
                return False
            return True

    def _kill(self) -> None:
        self.dead = True
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)  # the I/O thread sees EOF and cleans up


@dataclass
class _Script:
    sock: socket.socket
    data: bytearray = field(default_factory=bytearray)
    opened: float = field(default_factory=time.monotonic)


class RtdeServer:
    """Simulated UR controller over `rt`; starts serving in the constructor, `close()` stops everything."""

    def __init__(
        self,
        rt: RealtimeWorld,
        host: str = "127.0.0.1",
        port: int = 30004,
        secondary_port: int = 30002,
        frequency_limit: float = 500.0,
        joint_names: tuple[str, ...] = ARM_JOINTS,
        script_idle_timeout_s: float = 2.0,
        send_lead_s: float = 0.0008,
    ) -> None:
        if not (math.isfinite(frequency_limit) and 1.0 <= frequency_limit <= 1000.0):
            raise ValueError(f"frequency_limit must be in [1, 1000] Hz, got {frequency_limit}")
        if not (math.isfinite(send_lead_s) and 0.0 <= send_lead_s < 1.0 / frequency_limit):
            raise ValueError(f"send_lead_s must be in [0, one period), got {send_lead_s}")
        self.send_lead_s = float(send_lead_s)
        self._send_lateness: deque[float] = deque(maxlen=4096)
        self.rt = rt
        self.frequency_limit = float(frequency_limit)
        self.period = 1.0 / self.frequency_limit
        self.script_idle_timeout_s = script_idle_timeout_s
        world = rt.world
        self.arm_index = np.array([world.joint_names.index(j) for j in joint_names])
        self.site_id = world.model.site(TCP_SITE).id
        self.controller_version = CB3_VERSION if frequency_limit <= 125.0 else E_SERIES_VERSION
        self.output_variables, self.input_variables = controller_variables(self.controller_version)

        self._lock = threading.Lock()
        self._clients: list[_Client] = []
        self._scripts: dict[socket.socket, _Script] = {}
        self._owners: dict[str, _Client] = {}
        self._inputs: dict[str, RtdeValue] = {name: _ZERO[t] for name, t in self.input_variables.items()}
        self._program: sp.ServoParams | None = None
        self._executor: ServoExecutor | None = None
        self._out_registers: dict[str, int] = {}
        self._faults: set[str] = set()
        self._drop_pending = False
        self.events: list[str] = []
        self.ticks = 0
        self.skipped_ticks = 0
        self.packages_sent = 0

        self._listener = self._listen(host, port)
        try:
            self._secondary = self._listen(host, secondary_port)
        except OSError:
            self._listener.close()
            raise
        self.host = host
        self.port = self._listener.getsockname()[1]
        self.secondary_port = self._secondary.getsockname()[1]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, "rtde")
        self._selector.register(self._secondary, selectors.EVENT_READ, "secondary")
        self._selector.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._running = threading.Event()
        self._running.set()
        self._t0 = time.perf_counter()
        self._io_thread = threading.Thread(target=self._io_loop, name="rtde-server-io", daemon=True)
        self._tick_thread = threading.Thread(target=self._tick_loop, name="rtde-server-controller", daemon=True)
        self._io_thread.start()
        self._tick_thread.start()

    @staticmethod
    def _listen(host: str, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            sock.close()
            raise
        sock.listen(8)
        sock.setblocking(False)
        return sock

    # --- public knobs ------------------------------------------------------------------------------

    def inject(self, fault: str) -> None:
        """Switch a fault on (see FAULTS); "rtde-drop" acts once, the others last until `clear`."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        self.events.append(f"inject {fault}")
        if fault == "rtde-drop":
            with self._lock:
                self._drop_pending = True
            self._wake()
            return
        with self.rt.lock:  # the controller tick reads faults and program state under this lock
            with self._lock:
                self._faults.add(fault)
            if fault in ("protective-stop", "emergency-stop"):
                self._stop_program(f"{fault} injected")

    def clear(self, fault: str | None = None) -> None:
        with self._lock:
            if fault is None:
                self._faults.clear()
            else:
                self._faults.discard(fault)

    @property
    def faults(self) -> frozenset[str]:
        return frozenset(self._faults)

    @property
    def program(self) -> sp.ServoParams | None:
        """Parameters of the program running now, None when no program runs."""
        return self._program

    @property
    def program_state(self) -> sp.ProgramState | None:
        executor = self._executor
        return None if executor is None else executor.state

    @property
    def watchdog_stale_s(self) -> tuple[float, float] | None:
        """Controller time [s] without a new command before and at the iteration that last tripped the watchdog."""
        executor = self._executor
        return None if executor is None else executor.stale_at_trip

    @property
    def client_count(self) -> int:
        with self._lock:
            return len(self._clients)

    def input_register(self, name: str) -> RtdeValue:
        return self._inputs[name]

    def close(self) -> None:
        if not self._running.is_set():
            return
        self._running.clear()
        self._wake()
        for thread in (self._tick_thread, self._io_thread):
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        self._selector.close()
        for client in list(self._clients):
            client.sock.close()
        self._clients.clear()
        for sock in list(self._scripts):
            sock.close()
        self._scripts.clear()
        for sock in (self._listener, self._secondary, self._wake_r, self._wake_w):
            sock.close()

    def __enter__(self) -> RtdeServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    # --- the I/O thread: accept, requests, scripts ------------------------------------------------------

    def _io_loop(self) -> None:
        while self._running.is_set():
            try:
                events = self._selector.select(timeout=0.1)
            except OSError:
                if not self._running.is_set():
                    return
                raise
            for key, _ in events:
                kind = key.data
                try:
                    if kind == "wake":
                        try:
                            while self._wake_r.recv(4096):
                                pass
                        except BlockingIOError:
                            pass
                    elif kind == "rtde":
                        self._accept_rtde()
                    elif kind == "secondary":
                        self._accept_script()
                    elif isinstance(kind, _Client):
                        self._read_client(kind)
                    elif isinstance(kind, _Script):
                        self._read_script(kind)
                except Exception:  # one bad connection never takes the server down
                    _log.exception("RTDE emulator: error while serving a connection")
                    if isinstance(kind, _Client):
                        self._drop_client(kind, abrupt=False)
                    elif isinstance(kind, _Script):
                        self._end_script(kind)
            with self._lock:
                drop, self._drop_pending = self._drop_pending, False
            if drop:
                for client in list(self._clients):
                    self._drop_client(client, abrupt=True)
            now = time.monotonic()
            for script in list(self._scripts.values()):
                if now - script.opened > self.script_idle_timeout_s:
                    self._finish_script(script)

    def _accept_rtde(self) -> None:
        try:
            sock, addr = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 64 * 1024)
        client = _Client(sock, f"{addr[0]}:{addr[1]}")
        with self._lock:
            self._clients.append(client)
        self._selector.register(sock, selectors.EVENT_READ, client)

    def _drop_client(self, client: _Client, abrupt: bool) -> None:
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
            for name in [n for n, owner in self._owners.items() if owner is client]:
                del self._owners[name]
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(client.sock)
        with client.lock:
            client.dead = True
            if abrupt:
                with contextlib.suppress(OSError):
                    client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            client.sock.close()

    def _read_client(self, client: _Client) -> None:
        try:
            chunk = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk or client.dead:
            self._drop_client(client, abrupt=False)
            return
        try:
            packets = client.reader.feed(chunk)
        except codec.RtdeProtocolError as exc:
            _log.info("RTDE client %s sent garbage (%s); closing it", client.peer, exc)
            self._message(client, f"protocol error, closing the connection: {exc}", codec.MessageLevel.ERROR)
            self._drop_client(client, abrupt=False)
            return
        for packet in packets:
            try:
                self._handle(client, packet)
            except codec.RtdeProtocolError as exc:
                self._message(client, f"bad {self._type_name(packet.type)} package: {exc}", codec.MessageLevel.ERROR)

    @staticmethod
    def _type_name(package_type: int) -> str:
        try:
            return PackageType(package_type).name
        except ValueError:
            return f"type {package_type}"

    def _message(self, client: _Client, text: str, level: codec.MessageLevel) -> None:
        """Send a controller text message in the layout of the connection's protocol version."""
        raw = text.encode("utf-8")[:250]
        if client.protocol == 1:  # v1, controller to client: level byte, then the text up to the package's end
            client.send(codec.encode_packet(PackageType.TEXT_MESSAGE, bytes([int(level)]) + raw))
            return
        text = raw.decode("utf-8", errors="ignore")
        client.send(codec.encode_text_message(codec.TextMessage(text, "RTDE", level)))

    def _handle(self, client: _Client, packet: codec.Packet) -> None:
        """Answer a request with exactly one reply of its type; a bad data or text package raises instead."""
        T = PackageType
        t = packet.type
        if t == T.REQUEST_PROTOCOL_VERSION:
            self._negotiate(client, packet.payload)
        elif t == T.GET_URCONTROL_VERSION:
            client.send(codec.encode_controller_version_reply(self.controller_version))
        elif t == T.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(client, packet.payload)
        elif t == T.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(client, packet.payload)
        elif t == T.CONTROL_PACKAGE_START:
            ok = client.output is not None
            if not ok:
                self._message(client, "start refused: no valid output recipe is set up", codec.MessageLevel.ERROR)
            client.started = client.started or ok
            client.send(codec.encode_accepted_reply(T.CONTROL_PACKAGE_START, ok))
        elif t == T.CONTROL_PACKAGE_PAUSE:  # always accepted
            client.started = False
            client.send(codec.encode_accepted_reply(T.CONTROL_PACKAGE_PAUSE, True))
        elif t == T.DATA_PACKAGE:
            recipe_id = codec.data_package_recipe_id(packet)  # inputs carry their recipe id in v1 and v2
            recipe = client.inputs.get(recipe_id)
            if recipe is None:
                raise codec.RtdeProtocolError(f"no input recipe {recipe_id} on this connection")
            values = recipe.decode(packet)
            with self.rt.lock:
                self._inputs.update(values)
        elif t == T.TEXT_MESSAGE:
            message = codec.decode_text_message(packet)  # from the client: the v2 layout in either version
            _log.info("RTDE client %s says (%s): %s", client.peer, message.source, message.message)
        else:
            self._message(client, f"unsupported package type {t}", codec.MessageLevel.WARNING)

    def _negotiate(self, client: _Client, payload: bytes) -> None:
        if len(payload) != 2:
            message = f"protocol version request of {len(payload)} bytes, expected 2"
            self._message(client, message, codec.MessageLevel.ERROR)
            client.send(codec.encode_protocol_version_reply(False))
            return
        version = struct.unpack(">H", payload)[0]
        ok = version in SUPPORTED_PROTOCOLS and (not client.negotiated or version == client.protocol)
        if ok:
            client.protocol = version
            client.negotiated = True
        client.send(codec.encode_protocol_version_reply(ok))

    def _setup_reply(self, client: _Client, kind: PackageType, recipe_id: int, types: list[str]) -> bytes:
        """A setup reply; the v1 output setup reply has no recipe id."""
        reply = codec.encode_setup_reply(kind, recipe_id, types)
        if kind == PackageType.CONTROL_PACKAGE_SETUP_OUTPUTS and client.protocol == 1:
            return codec.encode_packet(kind, reply[codec.HEADER_SIZE + 1 :])
        return reply

    @staticmethod
    def _duplicates(names: list[str]) -> str | None:
        """An error text if a recipe names a variable more than once (refused: an emulator choice)."""
        twice = sorted({n for n in names if names.count(n) > 1})
        return f"recipe names {', '.join(twice)} more than once" if twice else None

    def _setup_outputs(self, client: _Client, payload: bytes) -> None:
        kind = PackageType.CONTROL_PACKAGE_SETUP_OUTPUTS
        frequency = self.frequency_limit  # v1 has no frequency field: the controller's full rate
        if client.protocol == 2:
            frequency = struct.unpack_from(">d", payload)[0] if len(payload) >= 8 else math.nan
            payload = payload[8:]
        names = _split_names(payload)
        types = [self.output_variables.get(name, codec.NOT_FOUND) for name in names]
        ok = codec.NOT_FOUND not in types
        if ok and (error := self._duplicates(names)):
            self._message(client, error, codec.MessageLevel.ERROR)
            ok = False
        if not (math.isfinite(frequency) and 1.0 <= frequency <= self.frequency_limit):
            self._message(
                client,
                f"output frequency {frequency:g} Hz is outside [1, {self.frequency_limit:g}] Hz",
                codec.MessageLevel.ERROR,
            )
            ok = False
        if ok:
            divider = max(1, math.floor(self.frequency_limit / frequency + 1e-9))
            client.output = _OutputRecipe(Recipe(OUTPUT_RECIPE_ID, tuple(names), tuple(types)), divider)
        else:
            client.output = None  # the new recipe replaces the old one, and it is invalid
        client.send(self._setup_reply(client, kind, OUTPUT_RECIPE_ID if ok else 0, types))

    def _setup_inputs(self, client: _Client, payload: bytes) -> None:
        kind = PackageType.CONTROL_PACKAGE_SETUP_INPUTS
        names = _split_names(payload)
        with self._lock:
            types = []
            for name in names:
                rtde_type = self.input_variables.get(name, codec.NOT_FOUND)
                owner = self._owners.get(name)
                if rtde_type != codec.NOT_FOUND and owner is not None and owner is not client:
                    rtde_type = codec.IN_USE
                types.append(rtde_type)
            error = None
            if codec.IN_USE in types:
                held = ", ".join(n for n, t in zip(names, types, strict=True) if t == codec.IN_USE)
                error = f"{held} is currently controlled by another RTDE client"
            elif codec.NOT_FOUND not in types:
                error = self._duplicates(names)
                if error is None and client.next_input_id > MAX_INPUT_RECIPES:
                    error = f"no more than {MAX_INPUT_RECIPES} input recipes on one connection"
            recipe_id = 0
            if error is None and codec.NOT_FOUND not in types:
                recipe_id = client.next_input_id
                client.next_input_id += 1
                for name in names:
                    self._owners[name] = client
                client.inputs[recipe_id] = Recipe(recipe_id, tuple(names), tuple(types))
        if error is not None:
            self._message(client, error, codec.MessageLevel.ERROR)
        client.send(self._setup_reply(client, kind, recipe_id, types))

    # --- the secondary interface: program upload ---------------------------------------------------------

    def _accept_script(self) -> None:
        try:
            sock, _ = self._secondary.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        script = _Script(sock)
        self._scripts[sock] = script
        self._selector.register(sock, selectors.EVENT_READ, script)

    def _read_script(self, script: _Script) -> None:
        try:
            chunk = script.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if chunk:
            script.data += chunk
            if len(script.data) > MAX_SCRIPT:
                self.events.append("script rejected: larger than 1 MiB")
                self._end_script(script)
            return
        self._finish_script(script)

    def _end_script(self, script: _Script) -> None:
        self._scripts.pop(script.sock, None)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(script.sock)
        script.sock.close()

    def _finish_script(self, script: _Script) -> None:
        data = bytes(script.data)
        self._end_script(script)
        if not data:
            return
        try:
            text = data.decode("utf-8")
            params = sp.parse_header(text)
            if f"def {sp.PROGRAM_NAME}():" not in text:
                raise sp.ServoProgramError(f"no 'def {sp.PROGRAM_NAME}():' in the script")
        except (UnicodeDecodeError, sp.ServoProgramError) as exc:
            self.events.append(f"script rejected: {exc}")
            _log.warning("RTDE emulator: rejected a script on the secondary port: %s", exc)
            return
        self.load_program(params)

    def load_program(self, params: sp.ServoParams) -> None:
        """Start a program (what an accepted upload does): the previous one stops first."""
        with self.rt.lock:
            self._stop_program("replaced by a new program")
            seq = int(self._inputs[sp.IN_SEQUENCE])  # type: ignore[arg-type]
            self._executor = ServoExecutor(params, seq, self.period)
            self._program = params
            self._out_registers.update(self._executor.outputs())
        self.events.append(f"program started: version {params.version}")

    def _stop_program(self, reason: str) -> None:
        """Stop the running program and hold the arm where it is (caller holds rt.lock)."""
        if self._executor is None:
            return
        self._hold_arm()
        self._executor = None
        self._program = None
        self.events.append(f"program stopped: {reason}")

    # --- the controller thread -----------------------------------------------------------------------

    def _hold_arm(self) -> None:
        world = self.rt.world
        world.set_command(self.arm_index, world.joint_positions()[self.arm_index])

    def _tick_loop(self) -> None:
        """Controller ticks on absolute deadlines t0 + k·period: build ahead, send on the deadline.

        Each tick sleeps until `send_lead_s` before its deadline, runs the program and encodes every client's
        package from the newest state (the world steps in 2 ms, so the state is the same one it would be at the
        deadline, or one step older), then sleeps again until the deadline itself and only sends. So the send
        time carries the sleep's wake-up jitter alone, not the varying cost of building the packages (0.1–0.5 ms)
        nor a wait for the world lock. Deadlines come from the tick count, never from the previous wake-up, so
        lateness does not accumulate. A tick found late by a whole period or more is skipped (`skipped_ticks`),
        as a controller short of time does; the timestamp then jumps. No busy-wait: under SCHED_FIFO
        a 1 ms sleep wakes about a tenth of a millisecond late at p99 (docs/results.md), well inside the 1 ms p99
        budget, while spinning even the last 0.3 ms of each 2 ms period would cost a sixth of a core.
        """
        period = self.period
        tick = int((time.perf_counter() - self._t0) / period) + 1
        ticks = 1  # controller periods since the previous tick that ran
        while self._running.is_set():
            deadline = self._t0 + tick * period
            _sleep_until(deadline - self.send_lead_s)
            late = time.perf_counter() - deadline
            if late >= period:  # woke a whole tick (or more) late: skip the ticks missed
                missed = int(late / period)
                self.skipped_ticks += missed
                tick += missed
                ticks += missed
                deadline += missed * period
            try:
                outgoing = self._tick(tick, ticks)
            except Exception:  # the controller loop must survive anything one tick does
                _log.exception("RTDE emulator: controller tick failed")
                outgoing = []
            _sleep_until(deadline)
            if outgoing:
                self._send_lateness.append(time.perf_counter() - deadline)
            for client, package in outgoing:
                if client.send(package):
                    client.sent += 1
                    self.packages_sent += 1
            tick += 1
            ticks = 1

    def send_lateness(self) -> list[float]:
        """How late [s] after its tick's deadline each recent tick started sending (the newest 4096 ticks)."""
        return list(self._send_lateness)

    def _tick(self, tick: int, ticks: int) -> list[tuple[_Client, bytes]]:
        """One controller tick: run the program, snapshot the state, encode each due package (not sent yet)."""
        stamp = tick * self.period
        with self.rt.lock:
            faults = frozenset(self._faults)
            self._run_program(stamp)
            values = self._snapshot(stamp, faults)
        self.ticks += 1
        if "rtde-stall" in faults:
            return []
        with self._lock:
            clients = [c for c in self._clients if c.started and not c.dead]
        outgoing = []
        for client in clients:
            output = client.output
            if output is None:
                continue
            output.due -= ticks
            if output.due > 0:
                continue
            output.due = output.divider
            recipe = output.recipe
            row = {n: values.get(n, _ZERO[t]) for n, t in zip(recipe.names, recipe.types, strict=True)}
            package = recipe.encode(row)
            if client.protocol == 1:  # v1 data packages carry no recipe id
                package = codec.encode_packet(PackageType.DATA_PACKAGE, package[codec.HEADER_SIZE + 1 :])
            outgoing.append((client, package))
        return outgoing

    def _run_program(self, stamp: float) -> None:
        executor = self._executor
        if executor is None:
            return
        if self._faults & {"protective-stop", "emergency-stop"}:
            self._stop_program("safety stop")
            return
        inputs = self._inputs
        q = tuple(float(inputs[name]) for name in sp.IN_Q)  # type: ignore[arg-type]
        action = executor.cycle(stamp, int(inputs[sp.IN_SEQUENCE]), int(inputs[sp.IN_MODE]), q)  # type: ignore[arg-type]
        if action == "servoj":
            if not all(math.isfinite(v) for v in q):
                self.events.append("runtime error: servoj target is not finite")
                self._out_registers.update(executor.outputs())
                self._stop_program("servoj target is not finite")
                return
            world = self.rt.world
            target = np.clip(np.asarray(q), world.lower[self.arm_index], world.upper[self.arm_index])
            world.set_command(self.arm_index, target)
        elif action == "stopj":
            self._hold_arm()
        self._out_registers.update(executor.outputs())

    def _snapshot(self, stamp: float, faults: frozenset[str]) -> dict[str, RtdeValue]:
        world = self.rt.world
        idx = self.arm_index
        q = world.joint_positions()[idx]
        if "rtde-nan" in faults:
            q = q.copy()
            q[0] = math.nan
        effort = world.joint_efforts()[idx]
        data = world.data
        pose = tuple(data.site_xpos[self.site_id].tolist()) + tuple(rotation_vector(data.site_xmat[self.site_id]))
        if "emergency-stop" in faults:
            safety = SAFETY_ROBOT_EMERGENCY_STOP
        elif "protective-stop" in faults:
            safety = SAFETY_PROTECTIVE_STOP
        else:
            safety = SAFETY_NORMAL
        running = self._executor is not None
        values: dict[str, RtdeValue] = {
            "timestamp": stamp,
            "actual_q": tuple(q.tolist()),
            "actual_qd": tuple(world.joint_velocities()[idx].tolist()),
            "target_q": tuple(world.command()[idx].tolist()),
            "target_moment": tuple(effort.tolist()),
            "actual_current": tuple((effort / NOMINAL_TORQUE_CONSTANT).tolist()),
            "actual_TCP_pose": pose,
            "robot_mode": ROBOT_MODE_RUNNING,
            "safety_mode": safety,
            "safety_status": safety,
            "runtime_state": RUNTIME_PLAYING if running else RUNTIME_STOPPED,
            "robot_status_bits": STATUS_POWER_ON | (STATUS_PROGRAM_RUNNING if running else 0),
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
            "actual_execution_time": 0.1,
        }
        values.update(self._inputs)  # the input registers' read-back outputs
        values.update(self._out_registers)
        return values
