"""`coorgrasp sim serve`: the simulated robot over the real wire protocols, in real time.

One MuJoCo world steps in real time and one Tac3D sender per fingertip streams frames to a receiver
port. With the LEAP hand (`--hand leap`, the default: UR5e + LEAP, the paper's robot) a UR controller
answers RTDE (and takes the servo program on its secondary port) and a Dynamixel bus of 16 XC330 motors
answers on a pseudo-terminal. Unmodified clients (UR's RTDE client, the ROBOTIS SDK, the Tac3D SDK) talk
to it as to the real devices. A small JSON-lines control socket on loopback injects faults and stops the
server; a ground-truth MCAP log (object pose and contacts, stamped with the monotonic wall clock so it
lines up with a deploy log) is written when asked.

`--hand allegro`: the Allegro Hand v4 on the floating base (as the simulation study uses it; no UR arm,
so no RTDE) with its CAN firmware (`sim_backends.allegro_firmware`) and the Tac3D senders. CAN between
processes is the catch: python-can's `virtual` bus exists inside one process only, and SocketCAN's `vcan`
needs root (not available here). python-can's `udp_multicast` interface works between processes without
root, so that is the bus: the endpoint line's `"can"` gives `interface`, `channel` (the IPv4 group
239.74.163.2) and `options` (`port`: a free UDP port per server, so two servers do not hear each other;
`hop_limit` 0: frames never leave this host — with python-can's default of 1 they go out on the LAN,
500 of 500 frames counted on eth0 here). Pass those to `AllegroHandConfig(interface=, channel=,
bus_options=)`. Limits, said plainly: it is python-can's own datagram format, not a CAN adapter (the
driver code is the same, the wire is not); it needs the `msgpack` package (the CLI says so when it is
missing); a host on the local network that sends to that group and port can inject frames (the group is
joined on the default interface); and there is no `deploy` for the Allegro (hardware deploy is LEAP-only).
Faults: `allegro-drop`, `allegro-corrupt` (the firmware's) and the Tac3D ones.
"""

from __future__ import annotations

import json
import signal
import socket
import sys
import threading
import time as wall
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from coorgrasp_rt.guiding import GuidingPath
from coorgrasp_rt.loop import contact_message
from coorgrasp_rt.types import GraspPlan, JointLimits, ObjectSpec, PlanError, loads_plan
from robot_description.models import floating_home
from robot_description.workspace import DEFAULT_OBJECT, DEFAULT_OBJECT_XY, DEFAULT_OBJECTS
from sim_backends.allegro_firmware import FAULTS as ALLEGRO_FAULTS
from sim_backends.allegro_firmware import AllegroFirmware
from sim_backends.dxl_bus import FAULTS as DXL_FAULTS
from sim_backends.dxl_bus import DxlBusEmulator
from sim_backends.pull import PULL_DURATION_S, ObjectPull, schedule_pull
from sim_backends.realtime import RealtimeWorld
from sim_backends.rtde_server import FAULTS as RTDE_FAULTS
from sim_backends.rtde_server import RtdeServer
from sim_backends.scene import OBJECT_FRICTION_RANGE, OBJECT_MASS_RANGE
from sim_backends.tac3d_sender import FAULTS as TAC3D_FAULTS
from sim_backends.tac3d_sender import Tac3DSenders
from sim_backends.tac3d_sim import SimTac3DArray
from sim_backends.world import SimWorld
from tools.apps import rt_process
from tools.apps.workspace import check_robot, run_object
from tools.logs.mcap_log import McapRecorder

FAULTS = RTDE_FAULTS + DXL_FAULTS + TAC3D_FAULTS
"""Faults of the LEAP robot (`--hand leap`), the ones `dryrun --wire --fault` knows."""
HAND_FAULTS = {"leap": FAULTS, "allegro": ALLEGRO_FAULTS + TAC3D_FAULTS}
"""Faults `inject` accepts, by hand."""
TRUTH_PERIOD_S = 0.02
GRIP_PERIOD_S = 0.005  # the slip ground truth is finer (onset to answer counted in 100 Hz periods)
CAN_GROUP = "239.74.163.2"  # python-can's default IPv4 group for udp_multicast (administratively scoped)


class ServeError(ValueError):
    """Bad options for the simulated robot."""


@dataclass(frozen=True)
class ServeOptions:
    hand: str = "leap"
    object: str | None = None  # a built-in object's name; None: the plan's object, else the box
    plan: Path | None = None
    offset: tuple[float, float] = (0.0, 0.0)
    host: str = "127.0.0.1"
    rtde_port: int = 30004
    secondary_port: int = 30002
    dxl_link: Path | None = None
    tac3d_port: int = 9988
    control_port: int = 0
    truth_log: Path | None = None
    seed: int = 0
    fixed_object: bool = False  # hold the object where it is (a calibration fixture)
    realtime_priority: int = 0  # SCHED_FIFO for the emulator's threads (0 = normal scheduling), tools.apps.rt_process
    object_mass: float | None = None  # [kg] instead of the built-in object's (slip scenarios)
    object_friction: float | None = None  # its friction with the hand instead of the built-in object's


@dataclass(frozen=True)
class SensorMount:
    """One simulated Tac3D sensor: its serial, the link it sits on and its sensor → link transform (4 × 4)."""

    sn: str
    link: str
    transform: list[list[float]]


@dataclass(frozen=True)
class Tac3DEndpoint:
    """Where the simulated sensors send (`port`), from which (host, port) each sends, and their mounts."""

    port: int
    senders: tuple[tuple[str, int], ...]
    mounts: tuple[SensorMount, ...]

    @property
    def serials(self) -> tuple[str, ...]:
        return tuple(m.sn for m in self.mounts)


@dataclass(frozen=True)
class ServeEndpoints:
    """Where to connect to `sim serve`; its first stdout line is `to_json()` (with `process` there only).

    Addresses are "host:port". The LEAP robot has `rtde`, `secondary` and `dxl` (the bus's pseudo-terminal),
    the Allegro `can` (python-can settings, see `can_transport`); both have `tac3d` and `control`.
    """

    hand: str
    tac3d: Tac3DEndpoint
    control: str  # the JSON-lines control socket (faults, stop)
    rtde: str | None = None
    secondary: str | None = None
    dxl: str | None = None
    can: dict[str, Any] | None = None
    process: dict[str, Any] | None = None  # the announcing process's scheduling (`rt_process.realtime`)

    def to_json(self) -> dict[str, Any]:
        devices: dict[str, Any] = {"hand": self.hand}
        if self.rtde is not None:
            devices.update(rtde=self.rtde, secondary=self.secondary)
        if self.dxl is not None:
            devices["dxl"] = self.dxl
        if self.can is not None:
            devices["can"] = self.can
        tac = self.tac3d
        devices["tac3d"] = {
            "port": tac.port,
            "senders": [list(a) for a in tac.senders],
            "serials": list(tac.serials),
            "mounts": [{"sn": m.sn, "link": m.link, "transform": m.transform} for m in tac.mounts],
        }
        devices["control"] = self.control
        if self.process is not None:
            devices["process"] = self.process
        return devices

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ServeEndpoints:
        """The announce line read back (by the process that started the server)."""
        tac = data["tac3d"]
        return cls(
            hand=data["hand"],
            tac3d=Tac3DEndpoint(
                port=int(tac["port"]),
                senders=tuple((str(h), int(p)) for h, p in tac["senders"]),
                mounts=tuple(SensorMount(m["sn"], m["link"], m["transform"]) for m in tac["mounts"]),
            ),
            control=data["control"],
            rtde=data.get("rtde"),
            secondary=data.get("secondary"),
            dxl=data.get("dxl"),
            can=data.get("can"),
            process=data.get("process"),
        )


def can_transport() -> dict[str, Any]:
    """python-can settings of an Allegro CAN bus between processes (see the module docstring)."""
    try:
        import msgpack  # noqa: F401  (python-can's udp_multicast packs every frame with it)
    except ImportError:
        raise ServeError(
            "--hand allegro: the Allegro's CAN bus has to reach another process; python-can's 'virtual' bus is "
            "in-process only and SocketCAN (vcan) needs root, so sim serve uses python-can's 'udp_multicast' "
            "interface, which needs the msgpack package: pip install msgpack"
        ) from None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("", 0))
        port = probe.getsockname()[1]
    return {"interface": "udp_multicast", "channel": CAN_GROUP, "options": {"port": port, "hop_limit": 0}}


def plan_text(options: ServeOptions) -> str | None:
    """The plan the robot starts from: `--plan`'s text, else the built-in one for the hand and object (None:
    there is none)."""
    if options.plan is None:
        from tools.apps.dryrun import builtin_plan_text

        return builtin_plan_text(options.hand, options.object or DEFAULT_OBJECT)
    try:
        return Path(options.plan).read_text()
    except OSError as exc:
        raise ServeError(f"--plan {options.plan}: {exc.strerror or exc}") from exc


def plan_data(text: str | None) -> Any:
    """The plan's parsed JSON (None without a plan)."""
    if text is None:
        return None
    try:
        return loads_plan(text)
    except json.JSONDecodeError as exc:
        raise ServeError(f"plan: not JSON: {exc}") from exc
    except PlanError as exc:  # a key given twice
        raise ServeError(f"plan: {exc}") from exc


def served_object(options: ServeOptions, data: Any) -> ObjectSpec:
    """The object on the table (`run_object`: `--object`'s, else the plan's, else the box, as in the dry run),
    with the mass and friction the options override."""
    try:
        return scenario_object(run_object(options.object, data), options)
    except PlanError as exc:
        raise ServeError(f"plan: {exc}") from exc


def scenario_object(obj: ObjectSpec, options: ServeOptions) -> ObjectSpec:
    """`obj` with the mass and friction the options override (each within the dry run's range)."""
    for name, value, (low, high) in (
        ("--object-mass", options.object_mass, OBJECT_MASS_RANGE),
        ("--object-friction", options.object_friction, OBJECT_FRICTION_RANGE),
    ):
        if value is not None and not low <= value <= high:
            raise ServeError(f"{name} {value}: must be within [{low:g}, {high:g}]")
    changes = {"mass": options.object_mass, "friction": options.object_friction}
    return replace(obj, **{k: float(v) for k, v in changes.items() if v is not None})


def start_pose(options: ServeOptions, world: SimWorld, data: Any) -> tuple[np.ndarray, tuple[float, float]]:
    """The robot's start configuration (the plan's extrapolated pre-grasp) and the object's xy.

    `data`: the parsed plan (`plan_data`); the Allegro, which has no built-in plan, starts open at the floating
    base's home over the object's default place.
    """
    limits = JointLimits(world.joint_names, world.lower, world.upper, world.arm_joint_names)
    if data is None and world.arm == "floating":
        xy = DEFAULT_OBJECT_XY
        return floating_home(options.hand), (xy[0] + options.offset[0], xy[1] + options.offset[1])
    if data is None:
        name = options.object or DEFAULT_OBJECT
        raise ServeError(f"no built-in plan for the {options.hand} hand and a {name}: give --plan")
    try:
        plan = GraspPlan.from_json(data, limits)
    except PlanError as exc:
        raise ServeError(f"plan: {exc}") from exc
    path = GuidingPath.from_plan(plan, limits)
    xy = plan.object_pose.position[:2] if plan.object_pose is not None else np.array(DEFAULT_OBJECT_XY)
    return path.start, (float(xy[0] + options.offset[0]), float(xy[1] + options.offset[1]))


class SimServer:
    """All emulators over one real-time world; `endpoints` says where to connect."""

    def __init__(self, options: ServeOptions, rtde_frequency_limit: float = 500.0) -> None:
        if options.hand not in HAND_FAULTS:
            raise ServeError(
                f"--hand {options.hand!r}: no wire-level emulators for it (known: {', '.join(HAND_FAULTS)})"
            )
        if options.object is not None and options.object not in DEFAULT_OBJECTS:
            raise ServeError(f"--object {options.object!r}: unknown (known: {', '.join(DEFAULT_OBJECTS)})")
        if not 0 <= options.realtime_priority <= rt_process.MAX_PRIORITY:
            raise ServeError(f"--realtime-priority {options.realtime_priority}: expected 0…99 (0 = normal scheduling)")
        self.options = options
        self.can = can_transport() if options.hand == "allegro" else None
        arm = "floating" if options.hand == "allegro" else "ur5e"
        data = plan_data(plan_text(options))
        try:
            check_robot(data, options.hand, arm)  # a plan for another robot, named before its joints fail
        except PlanError as exc:
            raise ServeError(f"plan: {exc}") from exc
        self.object = served_object(options, data)
        self.world = SimWorld(options.hand, self.object, arm=arm)
        q0, object_xy = start_pose(options, self.world, data)
        self.world.reset(q0, object_xy)
        self.world.step(round(0.1 / self.world.timestep))  # let the object settle
        self.rt = RealtimeWorld(self.world)
        self.truth = McapRecorder(options.truth_log) if options.truth_log else None
        self._closed = False
        self._stopping = threading.Event()
        self.rtde: RtdeServer | None = None
        self.dxl: DxlBusEmulator | None = None
        self.allegro: AllegroFirmware | None = None
        self.tac3d: Tac3DSenders | None = None
        self.dxl_path: str | None = None
        self._control: socket.socket | None = None
        try:
            self._start_devices(options, rtde_frequency_limit)
        except BaseException:
            self.close()
            raise
        self.pulls: list[dict[str, Any]] = []
        self._control_thread = threading.Thread(target=self._serve_control, name="sim-control", daemon=True)
        self._control_thread.start()
        self.rt.start()

    def _start_devices(self, options: ServeOptions, rtde_frequency_limit: float) -> None:
        if options.hand == "leap":
            self.rtde = RtdeServer(
                self.rt, options.host, options.rtde_port, options.secondary_port, frequency_limit=rtde_frequency_limit
            )
            self.dxl = DxlBusEmulator(self.rt)
            self.dxl_path = self.dxl.port
            if options.dxl_link is not None:
                link = Path(options.dxl_link)
                if link.is_symlink() or link.exists():
                    link.unlink()
                link.symlink_to(self.dxl.port)
                self.dxl_path = str(link)
        else:
            assert self.can is not None
            self.allegro = AllegroFirmware(
                self.can["channel"], interface=self.can["interface"], world=self.rt, bus_options=self.can["options"]
            )
        self.sensors = SimTac3DArray(self.world, seed=options.seed)
        self.tac3d = Tac3DSenders(
            self.rt, self.sensors, target=(options.host, options.tac3d_port), source_host=options.host
        )
        if self.truth is not None:  # the scene once (what scoring needs of the object), then the state
            scene = {"object": {"kind": self.object.kind, "mass": self.object.mass, "friction": self.object.friction}}
            self.truth.record("/sim/scene", wall.monotonic(), scene)
            self.rt.every(TRUTH_PERIOD_S, self._log_truth)
            pads = sorted({self.world.model.body(self.world.model.geom_bodyid[g]).name for g in self.world.pad_geoms})
            self.rt.every(GRIP_PERIOD_S, lambda _t: self._log_grip(pads))
        if options.fixed_object:
            adr, dof = self.world.object_qpos, self.world.object_dof
            held = self.world.data.qpos[adr : adr + 7].copy()

            def hold_object(_t: float) -> None:  # teleport back every step: an immovable fixture
                self.world.data.qpos[adr : adr + 7] = held
                self.world.data.qvel[dof : dof + 6] = 0.0

            self.rt.every(self.world.timestep, hold_object)
        self._control = socket.create_server((options.host, options.control_port))
        self._control.settimeout(0.2)

    @property
    def endpoints(self) -> ServeEndpoints:
        """Where to connect: RTDE, secondary and Dynamixel (LEAP) or CAN (Allegro), Tac3D, control."""
        host = self.options.host
        assert self.tac3d is not None and self._control is not None
        tac3d = Tac3DEndpoint(
            port=self.options.tac3d_port,
            senders=tuple((str(h), int(p)) for h, p in self.tac3d.addresses.values()),
            mounts=tuple(SensorMount(m.sn, m.link, m.transform.tolist()) for m in self.sensors.mounts.values()),
        )
        return ServeEndpoints(
            hand=self.options.hand,
            tac3d=tac3d,
            control=f"{host}:{self._control.getsockname()[1]}",
            rtde=f"{host}:{self.rtde.port}" if self.rtde is not None else None,
            secondary=f"{host}:{self.rtde.secondary_port}" if self.rtde is not None else None,
            dxl=self.dxl_path if self.dxl is not None else None,
            can=self.can,
        )

    def _log_truth(self, _sim_time: float) -> None:
        assert self.truth is not None
        stamp = wall.monotonic()
        pose = self.world.object_pose()
        self.truth.record(
            "/sim/object", stamp, {"position": pose.position.tolist(), "quaternion": pose.quaternion.tolist()}
        )
        self.truth.record(
            "/sim/contacts", stamp, {"contacts": [contact_message(c) for c in self.world.contact_states()]}
        )

    def _log_grip(self, pads: list[str]) -> None:
        """The object's sliding over every fingertip: the slip ground truth (`tools.logs.slip_truth`)."""
        assert self.truth is not None
        with self.rt.lock:
            grip = self.world.grip_record(pads)
        self.truth.record("/sim/grip", wall.monotonic(), grip)

    def pull(self, force: Any, duration_s: Any = PULL_DURATION_S) -> dict[str, Any]:
        """Pull on the object with `force` [N] (world x, y, z) from now for `duration_s` of simulated time."""
        try:
            pull = ObjectPull(tuple(float(f) for f in force), 0.0, float(duration_s))  # type: ignore[arg-type]
        except (TypeError, ValueError) as exc:
            raise ServeError(f"pull: {exc}") from None
        with self.rt.lock:
            schedule_pull(self.rt, self.world, pull, origin=self.world.time)
            record = {"force_n": list(pull.force), "duration_s": pull.duration, "sim_time": self.world.time}
            if self.truth is not None:
                self.truth.record("/sim/pull", wall.monotonic(), record)
        self.pulls.append(record)
        return record

    def inject(self, fault: str) -> None:
        known = HAND_FAULTS[self.options.hand]
        if fault not in known:
            raise ServeError(f"unknown fault {fault!r} for the {self.options.hand} hand (known: {', '.join(known)})")
        if fault in RTDE_FAULTS and self.rtde is not None:
            self.rtde.inject(fault)
        elif fault in DXL_FAULTS and self.dxl is not None:
            self.dxl.inject(fault)
        elif fault in ALLEGRO_FAULTS and self.allegro is not None:
            self.allegro.inject(fault)
        elif self.tac3d is not None:
            self.tac3d.inject(fault)

    def _serve_control(self) -> None:
        while not self._stopping.is_set():
            try:
                conn, _ = self._control.accept()
            except (TimeoutError, OSError):
                continue
            with conn, conn.makefile("rw") as stream:
                for line in stream:
                    try:
                        request = json.loads(line)
                        if "inject" in request:
                            self.inject(str(request["inject"]))
                            reply = {"ok": True, "injected": request["inject"], "time": wall.monotonic()}
                        elif "pull" in request:
                            pulled = self.pull(request["pull"], request.get("duration_s", PULL_DURATION_S))
                            reply = {"ok": True, "pulled": pulled, "time": wall.monotonic()}
                        elif request.get("stop"):
                            reply = {"ok": True}
                            self._stopping.set()
                        else:
                            known = "{'inject': NAME}, {'pull': [FX, FY, FZ]} or {'stop': true}"
                            reply = {"ok": False, "error": f"expected {known}"}
                    except (ValueError, TypeError) as exc:
                        reply = {"ok": False, "error": str(exc)}
                    stream.write(json.dumps(reply) + "\n")
                    stream.flush()
                    if self._stopping.is_set():
                        return

    def wait(self) -> None:
        while not self._stopping.is_set():
            if self.rt.error is not None:
                raise RuntimeError(f"physics thread died: {self.rt.error}")
            self._stopping.wait(0.2)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stopping.set()
        for part in (self.tac3d, self.dxl, self.rtde, self.allegro):
            if part is None:
                continue
            try:
                part.close()
            except Exception as exc:  # keep closing the others
                print(f"sim serve: closing {type(part).__name__}: {exc}", file=sys.stderr)
        self.rt.stop()
        if self._control is not None:
            self._control.close()
        if self.truth is not None:
            self.truth.close()
        if self.options.dxl_link is not None and Path(self.options.dxl_link).is_symlink():
            Path(self.options.dxl_link).unlink()


def serve(options: ServeOptions, announce: bool = True) -> int:
    """Run until SIGINT/SIGTERM or a stop request; print the endpoints as one JSON line first."""
    server = SimServer(options)

    def stop(signum: int, frame: Any) -> None:
        server._stopping.set()

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        # Frozen once set up: a gen-2 collection of the world's objects paused this process for up to 68 ms,
        # and the bus did not answer meanwhile. The priority reaches the threads the server already runs.
        with rt_process.realtime(gc_freeze=True, priority=options.realtime_priority) as process:
            if announce:
                print(json.dumps(replace(server.endpoints, process=process).to_json()), flush=True)
            server.wait()
    finally:
        server.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def control_request(address: str, request: dict[str, Any], timeout: float = 2.0) -> dict[str, Any]:
    host, port = address.rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=timeout) as conn, conn.makefile("rw") as stream:
        stream.write(json.dumps(request) + "\n")
        stream.flush()
        return json.loads(stream.readline())
