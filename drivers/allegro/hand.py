"""Allegro Hand v4 driver on python-can: the host-side joint PD loop turning targets into SET_TORQUE frames.

The Allegro's firmware takes PWM per joint (SET_TORQUE, PWM = torque · 1200, capped at ±1200) and reports joint
angles (FINGER_POSE); position control is the host's job. One thread (`allegro-pd`) receives every frame and,
at `control_rate_hz` (≈ 333 Hz), computes τ = kp·(q_d − q) − kd·q̇ per joint, clips it to ±`torque_limit`
and sends the four SET_TORQUE frames. q̇ is a low-passed finite difference of the poses; the hand measures no
torque, so `effort` reports the last commanded torque.

Lifecycle: configure() opens the bus, asks HAND_INFO (RTR) and sets the pose period (SET_PERIOD), then waits
for all four fingers' poses; CONFIGURED may read. activate() sets the targets to the present pose and sends
SYSTEM_ON; only then does the loop send torques. deactivate() sends zero torques and SYSTEM_OFF (a
torque-controlled hand cannot hold without its host loop); close() also stops the pose stream and the thread.
`hold(time)` keeps the present targets.

Validation and link loss: a FINGER_POSE frame of the wrong length or with an angle outside the joint range ±
`position_margin_rad` is a fault. The loop checks every tick that each finger's latest pose is younger than
`pose_timeout_s` (90 ms by default, at most 100 ms); when it is not (or on any fault) it sends zero torques once
and stops commanding, and the next `read`/`write`/`hold` raises `DeviceFault`. Bound: the fault is set within
`pose_timeout_s` plus one control period (3 ms) of the last pose frame, i.e. ≤ 93 ms after the link went quiet
with the defaults (measured 90–95 ms); the DeviceFault comes at the caller's next call.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time as wall
from dataclasses import dataclass
from typing import Any

import numpy as np

from coorgrasp_rt.types import HandState, JointCommand
from drivers.allegro import codec as ac
from drivers.base import DeviceFault, Lifecycle, LifecycleState

_READ_STATES = (LifecycleState.CONFIGURED, LifecycleState.ACTIVE)
DEFAULT_JOINT_NAMES = tuple(f"allegro/{f}j{j}" for f in ("ff", "mf", "rf", "th") for j in range(4))
"""Menagerie `wonik_allegro` joint names (ffj0…thj3) with an `allegro/` prefix, in CAN order."""
# Joint ranges of Menagerie's wonik_allegro right hand [rad], joints 0…3 of index/middle/ring, then thumb.
_FINGER = ((-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618))
_THUMB = ((0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719))
DEFAULT_LOWER = tuple(r[0] for r in _FINGER * 3 + _THUMB)
DEFAULT_UPPER = tuple(r[1] for r in _FINGER * 3 + _THUMB)


@dataclass(frozen=True)
class AllegroHandConfig:
    """CAN channel and PD settings; validated at construction.

    `interface`/`channel`/`bitrate` go to `can.Bus`, as do `bus_options` (interface-specific keywords, e.g.
    `{"port": 43113, "hop_limit": 0}` for python-can's `udp_multicast`, the transport `sim serve --hand
    allegro` offers); given as a mapping, kept as sorted (name, value) pairs so the config stays immutable.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    bus_options: Any = ()
    device_id: int = 0
    joint_names: tuple[str, ...] = DEFAULT_JOINT_NAMES
    lower: tuple[float, ...] = DEFAULT_LOWER
    upper: tuple[float, ...] = DEFAULT_UPPER
    kp: tuple[float, ...] = (0.6,) * 16  # N·m/rad
    kd: tuple[float, ...] = (0.03,) * 16  # N·m·s/rad
    torque_limit: float = 0.7  # N·m (PWM 840)
    control_rate_hz: float = 333.0
    pose_period_ms: int = 3
    pose_timeout_s: float = 0.090
    reply_timeout_s: float = 0.200
    position_margin_rad: float = 0.3
    velocity_filter: float = 0.3  # weight of the newest finite difference
    name: str = "allegro_hand"

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"AllegroHandConfig.{name}: {why}")

        if not self.interface or not isinstance(self.channel, str | int):
            raise bad("interface/channel", "need a python-can interface name and a channel")
        options = dict(self.bus_options)
        reserved = sorted({"interface", "channel", "bitrate"} & set(options))
        if reserved or not all(isinstance(k, str) and k.isidentifier() for k in options):
            raise bad("bus_options", f"needs keyword names other than interface/channel/bitrate, got {sorted(options)}")
        object.__setattr__(self, "bus_options", tuple(sorted(options.items())))
        if self.bitrate <= 0:
            raise bad("bitrate", "must be positive")
        if not 0 <= self.device_id <= ac.MAX_DEVICE_ID:
            raise bad("device_id", f"must be within 0…{ac.MAX_DEVICE_ID}")
        for name in ("joint_names", "lower", "upper", "kp", "kd"):
            value = tuple(getattr(self, name))
            object.__setattr__(self, name, value)
            if len(value) != ac.NUM_JOINTS:
                raise bad(name, f"needs {ac.NUM_JOINTS} entries, got {len(value)}")
        if len(set(self.joint_names)) != ac.NUM_JOINTS:
            raise bad("joint_names", "must be unique")
        if any(
            not (math.isfinite(lo) and math.isfinite(hi) and lo < hi)
            for lo, hi in zip(self.lower, self.upper, strict=True)
        ):
            raise bad("lower/upper", "need finite lower < upper for every joint")
        if any(not (math.isfinite(k) and k >= 0) for k in self.kp + self.kd):
            raise bad("kp/kd", "must be finite and non-negative")
        if not 0 < self.torque_limit <= ac.PWM_LIMIT / ac.PWM_PER_TORQUE:
            raise bad("torque_limit", f"must be in (0, {ac.PWM_LIMIT / ac.PWM_PER_TORQUE}] (PWM cap)")
        if not 50 <= self.control_rate_hz <= 1000:
            raise bad("control_rate_hz", "must be within 50…1000 Hz")
        if not 1 <= self.pose_period_ms <= 50:
            raise bad("pose_period_ms", "must be within 1…50 ms")
        if not self.pose_period_ms / 1000 * 3 <= self.pose_timeout_s <= 0.100:
            raise bad("pose_timeout_s", "must be ≤ 100 ms and at least three pose periods")
        for name in ("reply_timeout_s", "position_margin_rad"):
            if not getattr(self, name) > 0:
                raise bad(name, "must be positive")
        if not 0 < self.velocity_filter <= 1:
            raise bad("velocity_filter", "must be in (0, 1]")


class AllegroHand:
    """The Allegro hand as a `HandDevice` (see the module docstring)."""

    def __init__(self, config: AllegroHandConfig | None = None) -> None:
        self.config = config or AllegroHandConfig()
        cfg = self.config
        self.name = cfg.name
        self.joint_names = cfg.joint_names
        self.lifecycle = Lifecycle(self.name)
        self._lower = np.array(cfg.lower)
        self._upper = np.array(cfg.upper)
        self._kp = np.array(cfg.kp)
        self._kd = np.array(cfg.kd)
        self._lock = threading.Lock()
        self._q = np.zeros(ac.NUM_JOINTS)
        self._qd = np.zeros(ac.NUM_JOINTS)
        self._pose_time = np.full(len(ac.FINGERS), -math.inf)
        self._target: np.ndarray | None = None
        self._torque = np.zeros(ac.NUM_JOINTS)
        self._commanding = False
        self._fault: str | None = None
        self._hand_info: ac.HandInfo | None = None
        self._info_event = threading.Event()
        self._bus = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.stats = {"pose_frames": 0, "torque_ticks": 0, "ignored_frames": 0}

    @property
    def hand_info(self) -> ac.HandInfo | None:
        return self._hand_info

    # --- lifecycle ------------------------------------------------------------------------------------

    def configure(self) -> None:
        self.lifecycle.require(LifecycleState.UNCONFIGURED)
        import can

        cfg = self.config
        try:
            self._bus = can.Bus(
                interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate, **dict(cfg.bus_options)
            )
        except Exception as exc:  # python-can raises CanError, OSError, ImportError by backend
            raise DeviceFault(self.name, f"cannot open CAN {cfg.interface}:{cfg.channel}: {exc}") from exc
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="allegro-pd", daemon=True)
        self._thread.start()
        try:
            self._send(ac.encode_request(ac.Command.HAND_INFO, cfg.device_id))
            if not self._info_event.wait(cfg.reply_timeout_s):
                raise DeviceFault(self.name, f"no HAND_INFO reply within {cfg.reply_timeout_s * 1e3:.0f} ms")
            self._send(ac.encode_set_period(cfg.pose_period_ms, device_id=cfg.device_id))
            deadline = wall.monotonic() + cfg.reply_timeout_s
            while wall.monotonic() < deadline and not np.all(np.isfinite(self._pose_time)):
                wall.sleep(0.002)
            if not np.all(np.isfinite(self._pose_time)):
                missing = [ac.FINGERS[f] for f in range(4) if not math.isfinite(self._pose_time[f])]
                raise DeviceFault(self.name, f"no FINGER_POSE for {', '.join(missing)} after SET_PERIOD")
            self._check()
        except BaseException:
            self._shutdown()
            raise
        self.lifecycle.configure()

    def activate(self) -> None:
        self.lifecycle.require(LifecycleState.CONFIGURED)
        self._check()
        with self._lock:
            self._target = self._q.copy()
        self._send(ac.encode_system_on(self.config.device_id))
        with self._lock:
            self._commanding = True
        self.lifecycle.activate()

    def deactivate(self) -> None:
        self.lifecycle.require(LifecycleState.ACTIVE)
        self._stop_torque()
        self.lifecycle.deactivate()

    def close(self) -> None:
        if self._bus is not None:
            self._stop_torque()
            with contextlib.suppress(DeviceFault):
                self._send(ac.encode_set_period(0, device_id=self.config.device_id))
        self._shutdown()
        self.lifecycle.close()

    # --- HandDevice -----------------------------------------------------------------------------------

    def read(self, time: float) -> HandState:
        self.lifecycle.require(*_READ_STATES)
        self._check()
        with self._lock:
            q, qd, effort = self._q.copy(), self._qd.copy(), self._torque.copy()
        return HandState(time=time, names=self.joint_names, position=q, velocity=qd, effort=effort)

    def write(self, time: float, command: JointCommand) -> None:
        self.lifecycle.require(LifecycleState.ACTIVE)
        self._check()
        if command.names != self.joint_names:
            raise DeviceFault(self.name, f"command joints {command.names} do not match {self.joint_names}")
        target = np.clip(np.asarray(command.position, dtype=float), self._lower, self._upper)
        with self._lock:
            self._target = target

    def hold(self, time: float) -> None:
        """Keep the present targets (the PD loop keeps running)."""
        self.lifecycle.require(*_READ_STATES)
        self._check()

    # --- internals ------------------------------------------------------------------------------------

    def _check(self) -> None:
        with self._lock:
            fault = self._fault
        if fault is not None:
            raise DeviceFault(self.name, fault)

    def _set_fault(self, message: str) -> None:
        with self._lock:
            if self._fault is None:
                self._fault = message

    def _send(self, frame: ac.CanFrame) -> None:
        try:
            self._bus.send(ac.to_can_message(frame))
        except Exception as exc:  # can.CanError and backend errors
            self._set_fault(f"CAN send failed: {exc}")
            raise DeviceFault(self.name, f"CAN send failed: {exc}") from exc

    def _stop_torque(self) -> None:
        with self._lock:
            was = self._commanding
            self._commanding = False
        if was:
            try:
                for frame in ac.encode_torques([0.0] * ac.NUM_JOINTS, self.config.device_id):
                    self._send(frame)
                self._send(ac.encode_system_off(self.config.device_id))
            except DeviceFault:
                pass

    def _shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._bus is not None:
            with contextlib.suppress(Exception):  # already shut down
                self._bus.shutdown()
            self._bus = None

    def _run(self) -> None:
        period = 1.0 / self.config.control_rate_hz
        next_tick = wall.monotonic()
        bus = self._bus
        while not self._stop.is_set():
            try:
                message = bus.recv(timeout=max(0.0, next_tick - wall.monotonic()))
            except Exception as exc:  # the interface went away
                self._set_fault(f"CAN receive failed: {exc}")
                message = None
                wall.sleep(period)
            if message is not None:
                self._receive(message)
            now = wall.monotonic()
            if now >= next_tick:
                self._tick(now)
                next_tick += period
                if now - next_tick > 5 * period:
                    next_tick = now

    def _receive(self, message) -> None:
        cfg = self.config
        try:
            frame = ac.from_can_message(message)
        except ac.AllegroCodecError:
            self.stats["ignored_frames"] += 1
            return
        if frame.device_id != cfg.device_id or frame.is_remote:
            self.stats["ignored_frames"] += 1
            return
        command = frame.command
        if ac.Command.FINGER_POSE <= command < ac.Command.FINGER_POSE + len(ac.FINGERS):
            try:
                finger, angles = ac.decode_finger_pose(frame)
            except ac.AllegroCodecError as exc:
                self._set_fault(f"malformed FINGER_POSE frame ({len(frame.data)} bytes): {exc}")
                return
            self._update_pose(finger, np.array(angles))
        elif command == ac.Command.HAND_INFO:
            try:
                self._hand_info = ac.decode_hand_info(frame)
            except ac.AllegroCodecError as exc:
                self._set_fault(f"malformed HAND_INFO: {exc}")
                return
            self._info_event.set()
        else:
            self.stats["ignored_frames"] += 1

    def _update_pose(self, finger: int, angles: np.ndarray) -> None:
        cfg = self.config
        sl = slice(4 * finger, 4 * finger + 4)
        lo, hi = self._lower[sl] - cfg.position_margin_rad, self._upper[sl] + cfg.position_margin_rad
        if np.any(angles < lo) or np.any(angles > hi):
            self._set_fault(f"implausible {ac.FINGERS[finger]} pose {np.round(angles, 3).tolist()} rad")
            return
        now = wall.monotonic()
        with self._lock:
            dt = now - self._pose_time[finger]
            if math.isfinite(dt) and dt > 1e-4:
                raw = (angles - self._q[sl]) / dt
                a = cfg.velocity_filter
                self._qd[sl] = (1 - a) * self._qd[sl] + a * raw
            self._q[sl] = angles
            self._pose_time[finger] = now
        self.stats["pose_frames"] += 1

    def _tick(self, now: float) -> None:
        cfg = self.config
        with self._lock:
            stale_check = self._commanding or math.isfinite(self._pose_time.min())
            age = now - self._pose_time.min()
            if stale_check and age > cfg.pose_timeout_s and self._fault is None:
                self._fault = f"no FINGER_POSE for {age * 1e3:.0f} ms (limit {cfg.pose_timeout_s * 1e3:.0f} ms)"
            if not self._commanding:
                return
            if self._fault is not None:
                self._commanding = False
                torque = np.zeros(ac.NUM_JOINTS)
            else:
                torque = self._kp * (self._target - self._q) - self._kd * self._qd
                torque = np.clip(torque, -cfg.torque_limit, cfg.torque_limit)
            self._torque = torque
        try:
            for frame in ac.encode_torques(torque.tolist(), cfg.device_id):
                self._bus.send(ac.to_can_message(frame))
            self.stats["torque_ticks"] += 1
        except Exception as exc:  # can.CanError
            self._set_fault(f"CAN send failed: {exc}")


__all__ = ["DEFAULT_JOINT_NAMES", "AllegroHand", "AllegroHandConfig"]
