"""`coorgrasp dryrun --wire`: start the wire-level emulators and deploy against them, in one command.

`coorgrasp sim serve` runs in a child process (its own interpreter, as a robot's controllers are
their own machines); this process runs exactly what `coorgrasp deploy` runs, with a generated
config pointing at the emulators' endpoints. A fault can be injected at a time after the control
loop starts (`--fault NAME@SECONDS`). The metrics combine this run's log with the simulator's
ground-truth log (both stamped with the monotonic clock).
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time as wall
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from robot_description.workspace import DEFAULT_OBJECT
from sim_backends.pull import ObjectPull
from tools.apps.controllers import SIM_LEAP_CURRENT_LIMIT_MA
from tools.apps.deploy import DeployResult, run_deploy
from tools.apps.results import RunMetrics
from tools.apps.sim_serve import FAULTS, ServeEndpoints, control_request
from tools.logs.mcap_log import load_topics
from tools.logs.metrics import LogError, metrics_from_logs
from tools.logs.slip_truth import SlipTruth, response, slip_truth

SERVE_TIMEOUT_S = 60.0
DEFAULT_PRIORITY = 10
"""SCHED_FIFO priority of both processes of a wire dry run when permitted (see `tools.apps.rt_process`): a dry
run stands in for a robot PC and its controllers, which run their loops at real-time priority."""


class WireError(RuntimeError):
    """The emulators could not be started or reached."""


@dataclass(frozen=True)
class WireDryRunResult:
    """A deploy against the emulators plus the simulator's ground truth; `to_json()` is `dryrun --wire --json`."""

    deploy: DeployResult  # what `coorgrasp deploy` reported for the run
    wall_time_s: float
    server_process: dict[str, Any] | None  # the emulators' scheduling (`rt_process.realtime`)
    injected: dict[str, Any] | None  # the fault, when, and the server's reply (None without `--fault`)
    metrics: RunMetrics | None  # None when the logs lacked what the metrics need (`metrics_error` says why)
    metrics_error: str | None
    object: str
    offset_m: tuple[float, ...]
    hand: str = "leap"
    slip_truth: SlipTruth | None = None  # the simulator's ground truth of slip and outcome, to score the deploy's
    scenario: dict[str, Any] | None = None  # object mass, friction and pull as asked for

    @property
    def success(self) -> bool:
        return self.metrics is not None and self.metrics.success

    def to_json(self) -> dict[str, Any]:
        """The documented `--json` object: the deploy's keys, then these, in this order."""
        data = {**self.deploy.to_json(), "wall_time_s": self.wall_time_s, "server_process": self.server_process}
        if self.injected is not None:
            data["injected"] = self.injected
        if self.metrics is not None:
            data.update(self.metrics.to_json())
        else:
            data.update(success=False, metrics_error=self.metrics_error)
        data.update(wire=True, object=self.object, offset_m=list(self.offset_m), hand=self.hand)
        data.update(scenario=self.scenario, slip_truth=None if self.slip_truth is None else self.slip_truth.to_json())
        return data


def parse_fault(text: str) -> tuple[str, float]:
    name, _, at = text.partition("@")
    if name not in FAULTS:
        raise ValueError(f"--fault {text!r}: unknown fault {name!r} (known: {', '.join(FAULTS)})")
    try:
        seconds = float(at)
    except ValueError:
        raise ValueError(f"--fault {text!r}: expected NAME@SECONDS, e.g. rtde-drop@2.5") from None
    if not 0 <= seconds <= 60:
        raise ValueError(f"--fault {text!r}: SECONDS must be within [0, 60]")
    return name, seconds


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wire_config(
    endpoints: ServeEndpoints,
    method: str,
    rate_hz: float,
    lift_height: float,
    tac3d_stale_after: float = 0.1,
    realtime_priority: int = 0,
    slip_control: bool = True,
) -> str:
    """TOML for `deploy` against the emulators (sim values of μ̂, K_o and the LEAP's kp)."""
    if endpoints.rtde is None or endpoints.secondary is None or endpoints.dxl is None:
        raise WireError(f"sim serve runs the {endpoints.hand} hand: deploy needs the LEAP robot (RTDE, Dynamixel)")
    rtde_host, rtde_port = endpoints.rtde.rsplit(":", 1)
    _, secondary = endpoints.secondary.rsplit(":", 1)
    tac = endpoints.tac3d
    lines = [
        "[robot]",
        'hand = "leap"',
        f'method = "{method}"',
        f"control_rate_hz = {rate_hz}",
        "servo_rate_hz = 125.0",
        f"lift_height = {lift_height}",
        f"realtime_priority = {realtime_priority}",
        "",
        "[controller]",
        "mu = 0.3",
        "object_stiffness = 1e5",
        "hand_kp = 3.0",
        f"slip_control = {'true' if slip_control else 'false'}",
        "",
        "[ur]",
        f'host = "{rtde_host}"',
        f"rtde_port = {rtde_port}",
        f"secondary_port = {secondary}",
        "frequency = 500.0",
        # 80 ms without a data package faults the link (UrArm's default is 40 ms): two processes share
        # two cores here, and a stall must still be caught well within 100 ms.
        "stall_timeout_s = 0.08",
        "",
        "[leap]",
        f'port = "{endpoints.dxl}"',
        "set_latency_timer = false",
        # 2 attempts × 40 ms (default 2 × 20 ms; still ≤ 90 ms, so a dead bus is seen within 100 ms): this
        # machine is a VM that its host pauses for 13–53 ms now and then, which a 20 ms attempt and its retry
        # do not always ride out. A real LEAP on its own PC keeps the default.
        "rx_timeout_s = 0.04",
        # The in-process simulation (like the paper's) has no motor current cap; raise the LEAP's
        # default 350 mA (≈ 0.18 N·m per joint) to the XC330's maximum (≈ 0.90 N·m, what slip control
        # bounds itself by in process: `SIM_LEAP_CURRENT_LIMIT_MA`) so the emulated bus does not bind
        # either and both runs see the same physics. On a real LEAP the cap stays a deployment decision.
        f"current_limit_ma = {SIM_LEAP_CURRENT_LIMIT_MA}",
        f"goal_current_ma = {SIM_LEAP_CURRENT_LIMIT_MA}",
        "",
        "[tac3d]",
        'host = "127.0.0.1"',
        f"port = {tac.port}",
        f"stale_after = {tac3d_stale_after}",
        "allowed_senders = [" + ", ".join(f'"{h}:{p}"' for h, p in tac.senders) + "]",
    ]
    for mount in tac.mounts:
        rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in mount.transform)
        lines += [
            "",
            "[[tac3d.sensors]]",
            f'sn = "{mount.sn}"',
            f'link = "{mount.link}"',
            f"transform = [{rows}]",
        ]
    return "\n".join(lines) + "\n"


def run_wire_dryrun(
    method: str = "coorgrasp",
    object_name: str | None = None,
    plan: Path | None = None,
    offset: tuple[float, float] = (0.0, 0.0),
    rate_hz: float = 10.0,
    lift_height: float = 0.10,
    fault: tuple[str, float] | None = None,
    log: Path | None = None,
    seed: int = 0,
    realtime_priority: int = DEFAULT_PRIORITY,
    live: str | None = None,
    live_wait_s: float = 0.0,
    object_mass: float | None = None,
    object_friction: float | None = None,
    pull: ObjectPull | None = None,
    slip_control: bool = True,
) -> WireDryRunResult:
    """Start `sim serve`, deploy against it, and combine both logs into the run's metrics.

    `live` / `live_wait_s`: the deploy's Foxglove WebSocket server (see `run_deploy`); the simulator's ground truth
    stays in its own log.

    `realtime_priority`: SCHED_FIFO priority of both processes (0 = normal scheduling); where it is not
    permitted each process runs normally and `result.deploy.process` / `result.server_process` say so.
    """
    if not 0 <= realtime_priority <= 99:
        raise ValueError(f"--realtime-priority {realtime_priority}: expected 0…99 (0 = normal scheduling)")
    plan_path = plan or Path(str(resources.files("tools") / "data" / f"plan_leap_{object_name or DEFAULT_OBJECT}.json"))
    check_wire_plan(plan_path)
    with tempfile.TemporaryDirectory(prefix="coorgrasp-wire-") as tmp:
        tmpdir = Path(tmp)
        truth = tmpdir / "truth.mcap"
        command = [
            sys.executable, "-m", "tools.cli", "sim", "serve", "--plan", str(plan_path),
            "--offset", f"{offset[0]},{offset[1]}", "--rtde-port", "0", "--secondary-port", "0",
            "--tac3d-port", str(free_udp_port()), "--control-port", "0", "--truth-log", str(truth),
            "--seed", str(seed), "--realtime-priority", str(realtime_priority),
        ]  # fmt: skip
        if object_name is not None:  # else `sim serve` takes the plan's object, as the dry run in process does
            command += ["--object", object_name]
        for flag, value in (("--object-mass", object_mass), ("--object-friction", object_friction)):
            if value is not None:
                command += [flag, repr(float(value))]
        server = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        timers: list[threading.Timer] = []  # the pull's and the fault's requests to `sim serve`, still to come
        try:
            endpoints = _read_endpoints(server)
            config = tmpdir / "robot.toml"
            toml = wire_config(endpoints, method, rate_hz, lift_height, realtime_priority=realtime_priority,
                               slip_control=slip_control)  # fmt: skip
            config.write_text(toml)
            injected: dict[str, Any] = {}
            pulled: dict[str, Any] = {}

            def request_later(seconds: float, message: dict[str, Any], reply: dict[str, Any]) -> None:
                """Send `message` to `sim serve` `seconds` from now; a server already gone (the run ended on
                a fault first) leaves `reply` empty instead of a traceback from the timer's thread."""

                def send() -> None:
                    with contextlib.suppress(OSError):
                        reply.update(control_request(endpoints.control, message))

                timer = threading.Timer(seconds, send)
                timer.daemon = True
                timers.append(timer)
                timer.start()

            def start_fault_timer() -> None:
                if pull is not None:  # the pull's T counts from the loop's start, as in process
                    request_later(pull.start, {"pull": list(pull.force), "duration_s": pull.duration}, pulled)
                if fault is not None:
                    request_later(fault[1], {"inject": fault[0]}, injected)

            started = wall.perf_counter()
            deployed = run_deploy(
                config, plan_path, yes=True, log=log, on_start=start_fault_timer, live=live, live_wait_s=live_wait_s
            )
            wall_time_s = wall.perf_counter() - started
            injection = None if fault is None else {"fault": fault[0], "at_s": fault[1], **injected}
        finally:
            for timer in timers:  # a request still to come has no run left to act on
                timer.cancel()
            _stop(server, endpoints if "endpoints" in locals() else None)
        metrics, metrics_error, slip = None, None, None
        try:
            metrics = RunMetrics.of(metrics_from_logs(deployed.log, truth))
        except LogError as exc:
            metrics_error = str(exc)
        served = object_name or DEFAULT_OBJECT
        if metrics_error is None:
            topics = load_topics(deployed.log)
            topics.update({k: v for k, v in load_topics(truth).items() if k.startswith("/sim/")})
            slip = response(topics, slip_truth(topics), 1.0 / rate_hz)
            scene = topics.get("/sim/scene")
            if scene:  # the object `sim serve` put on the table (the plan's, unless --object named one)
                served = str(scene[0].message.get("object", {}).get("kind", served))
    return WireDryRunResult(
        deploy=deployed,
        wall_time_s=wall_time_s,
        server_process=endpoints.process,
        injected=injection,
        metrics=metrics,
        metrics_error=metrics_error,
        object=served,
        offset_m=tuple(offset),
        slip_truth=slip,
        scenario={
            "object_mass_kg": object_mass,
            "object_friction": object_friction,
            "pull": None if pull is None else {**pull.to_json(), "applied": pulled or None},
        },
    )


def check_wire_plan(path: Path) -> None:
    """A plan the wire-level robot can run (the UR5e with the LEAP), checked before `sim serve` starts so that a
    bad one is the user's input error, not a server that failed to start; ValueError says why."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"--plan {path}: {exc.strerror or exc}") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"--plan {path}: not a JSON plan ({exc})") from exc
    if not isinstance(data, dict):
        return  # the deploy's validation names what is wrong with it
    for field, robot in (("hand", "leap"), ("arm", "ur5e")):
        value = data.get(field)
        if isinstance(value, str) and value != robot:
            raise ValueError(
                f"--plan {path}: plan field {field!r}: the plan is for the {value!r} {field}; over the wire the "
                "robot is the UR5e with the LEAP hand (run this plan in process, without --wire)"
            )


def _read_endpoints(server: subprocess.Popen) -> ServeEndpoints:
    deadline = wall.monotonic() + SERVE_TIMEOUT_S
    assert server.stdout is not None
    line = ""
    while wall.monotonic() < deadline:
        line = server.stdout.readline()
        if line.strip().startswith("{"):
            return ServeEndpoints.from_json(json.loads(line))
        if server.poll() is not None:
            break
    err = server.stderr.read() if server.stderr is not None and server.poll() is not None else ""
    raise WireError(f"sim serve did not start: {line.strip() or err.strip()[-2000:]}")


def _stop(server: subprocess.Popen, endpoints: ServeEndpoints | None) -> None:
    if server.poll() is None and endpoints is not None:
        with contextlib.suppress(OSError):  # already gone: wait() below reaps it
            control_request(endpoints.control, {"stop": True})
    try:
        server.wait(timeout=10)
    except subprocess.TimeoutExpired:
        server.terminate()
        try:
            server.wait(timeout=5)
        except subprocess.TimeoutExpired:
            server.kill()
