"""Slip-aware lift and hold: incipient slip from touch, and the grip force that answers it.

The paper lifts with the hand command frozen at F_ub; this closes the loop on touch instead
(docs/controller.md, "Slip-aware lift and hold", has the derivation).

Detector (`SlipDetector`): per control step, from the merged contacts only,
  L   = ‖Σ_i R_iᵀ f_i‖            the load the hand carries (net force on the object, world) [N]
  ρ   = L / Σ_i f_n,i              the grasp's tangential-to-normal ratio: the share of the friction cone
                                   the load uses (for the load to be carried, ρ ≤ μ at the contacts)
  L̇                                the shear rate, over a window of ≥ `rate_window` s
  L⁺  = L + max(L̇, 0) · lead       the load one response time ahead (the arm is still raising it)
  F_need = L⁺ / (κ μ̂)              the total normal force that keeps ρ at κ μ̂ (κ < 1: a margin)
Incipient slip is ρ⁺ = L⁺ / Σ f_n reaching κ μ̂. Slip itself shows as a contact lost while the
load was carried, or, while the arm rises, as the load falling a quarter below its peak with the
contacts still pressing (the hand slides up the object instead of taking it along). Then μ̂ is
lowered to the ratio the grasp held at its peak load (at most to μ̂ / 2): the demand becomes
Σ f_n / κ at the load it failed at. The centres of pressure's speed over the pads is
reported too (telemetry, not used to decide).

Sensing noise: every decision uses the evidence only beyond `noise_sigmas` (k) standard deviations
of the measurement noise. `NoiseFloor` estimates σ from the median |second difference| of the net
force, the normal sum and each contact's normal force over the last `noise_window` s. `prime` feeds
it the grasping phase's steps; from the end of that phase on, the noise is also known relative to
the forces (ν, as the paper's noise is), and each σ is at most ν times the forces' scale, so the
load coming on in a lift (a signal that bends within the window) cannot inflate it. The load is
taken as L − kσ_L, its rate as L̇ − k√2 σ_L / Δt, the normal sum as Σ f_n + kσ_N, and F_need as
L⁺ / (κ μ̂) − kσ_N, so that it exceeds the grip only on incipient slip. A fall of the load must
clear kσ_L too, and a contact lost counts only if its last normal force stood above kσ of its own
noise. Without noise σ ≈ 0; with the paper's Table IV noise (σ = 0.1–0.5 |f| per axis) the load of a
light object is within the noise, and the lift stays frozen instead of answering noise.

Governor (`GripGovernor`): F_des follows max(F_0, F_need), F_0 the grip the lift started with,
  rising at most `rise_rate`·dt per step, bounded by F_max and by the joints' torque limit
  (τ scales with the force: F ≤ Σ f_n · τ_max / max_j |τ_j|), and coming down at `fall_rate` only
  after the demand has stayed below F_des for `steady_s`; a bound that falls below F_des (the load moved
  torque onto a joint) is obeyed in the same step, never below F_0. The CoorGrasp controller turns F_des into
  finger motions with its grasping MPC (Σ f_n = F_des, friction cone, net wrench kept).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from coorgrasp_rt.types import FloatArray

XC330_NM_PER_AMPERE = 0.93 / 1.80
"""Dynamixel XC330-M288-T (the LEAP's motors): stall torque 0.93 N·m at 1.80 A (5 V), ≈ 0.52 N·m/A."""


def xc330_torque_limit(current_limit_ma: float) -> float:
    """Joint torque [N·m] an XC330-M288-T delivers at `current_limit_ma` (350 mA, the LEAP's default: 0.18 N·m)."""
    return XC330_NM_PER_AMPERE * current_limit_ma / 1000.0


@dataclass(frozen=True)
class SlipConfig:
    """Detector and governor settings; forces [N], rates [N/s], times [s], speeds [m/s]."""

    mu: float = 0.3  # μ̂, the grasping MPC's friction estimate
    margin: float = 0.8  # κ: the load may use this share of the μ̂ cone
    max_force: float = 20.0  # F_max
    joint_torque_limit: float | None = None  # τ_max [N·m] per hand joint; None: unbounded
    rise_rate: float = 20.0
    fall_rate: float = 4.0
    steady_s: float = 0.3
    lead_s: float = 0.1  # how far ahead the load is extrapolated (≈ the response's lag)
    rate_window: float = 0.1
    drift_window: float = 0.2
    min_normal_force: float = 0.2  # below this Σ f_n nothing is carried (no ratio)
    load_drop: float = 0.25  # while lifting, a load this share below its peak (contacts still pressing) is slip
    noise_sigmas: float = 3.0  # k: evidence must clear k σ of the measurement noise (0: take readings as exact)
    noise_window: float = 1.0  # the noise estimate's window

    def __post_init__(self) -> None:
        positive = ("mu", "margin", "max_force", "rise_rate", "fall_rate", "lead_s", "rate_window", "drift_window")
        for name in (*positive, "noise_window"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SlipConfig.{name} must be positive, got {value!r}")
        if not (math.isfinite(self.noise_sigmas) and self.noise_sigmas >= 0):
            raise ValueError(f"SlipConfig.noise_sigmas must be finite and ≥ 0, got {self.noise_sigmas!r}")
        if self.margin > 1:
            raise ValueError(f"SlipConfig.margin must be within (0, 1], got {self.margin}")
        if self.joint_torque_limit is not None and not self.joint_torque_limit > 0:
            raise ValueError(f"SlipConfig.joint_torque_limit must be positive or None, got {self.joint_torque_limit}")


@dataclass(frozen=True)
class SlipSignal:
    """What the detector saw at one step (SI units); `slipping` names the evidence of actual slip, if any."""

    time: float
    n_contacts: int
    normal_sum: float
    load: float
    load_rate: float
    ratio: float  # ρ (0 when nothing presses)
    predicted_ratio: float  # ρ⁺
    demand: float  # F_need
    mu: float  # the friction estimate in use (μ̂, or lower once slip was seen)
    incipient: bool
    slipping: str | None = None
    drift: float = 0.0  # fastest centre-of-pressure motion over a pad [m/s]
    noise: float = 0.0  # σ_L, the load's measurement noise [N]

    def to_json(self) -> dict[str, object]:
        return {
            "load": self.load,
            "load_rate": self.load_rate,
            "ratio": self.ratio,
            "predicted_ratio": self.predicted_ratio,
            "demand": self.demand,
            "mu": self.mu,
            "incipient": self.incipient,
            "slipping": self.slipping,
            "drift": self.drift,
            "noise": self.noise,
        }


def net_force(frames: FloatArray, forces: FloatArray) -> FloatArray:
    """Σ_i R_iᵀ f_i: the net force [N] the contacts apply on the object, world frame (frames rows [n; d; e])."""
    if len(forces) == 0:
        return np.zeros(3)
    return np.einsum("mij,mi->j", np.asarray(frames), np.asarray(forces))


MAD_TO_SIGMA_D2 = 1.0 / (0.6745 * math.sqrt(6.0))
"""σ of white noise from the median |second difference| (x_k − 2x_{k−1} + x_{k−2} has std √6 σ, and
the median of a normal's absolute value is 0.6745 of its std)."""


class NoiseFloor:
    """White measurement noise σ on a sampled signal (one or more axes), from the median |Δ²x| over a window.

    A signal smooth over three samples (a force ramp, the load coming on in a lift) adds next to nothing to
    the second difference, and the median ignores the few samples where it bends (a contact, a slip).
    Written here because it is five lines on numpy; no filtering library estimates noise this way.
    """

    def __init__(self, window: float, period: float) -> None:
        self._samples: deque[FloatArray] = deque(maxlen=max(3, round(window / period) + 2))

    def update(self, value: FloatArray | float) -> float:
        """Add one sample (all axes at one time); σ over the window (0 until three samples are in)."""
        self._samples.append(np.atleast_1d(np.asarray(value, dtype=float)))
        if len(self._samples) < 3:
            return 0.0
        x = np.array(self._samples)
        return _median(np.abs(x[2:] - 2.0 * x[1:-1] + x[:-2])) * MAD_TO_SIGMA_D2


def _median(values: FloatArray) -> float:
    """`np.median` of all of `values` (the same float, NaN if any is NaN) at a tenth of its cost on a few dozen
    values: the noise floors take several medians every control step."""
    ordered = np.sort(values, axis=None)  # NaN sorts last
    n = ordered.size
    if n == 0 or math.isnan(ordered[-1]):
        return math.nan
    middle = n // 2
    return float(ordered[middle]) if n % 2 else (float(ordered[middle - 1]) + float(ordered[middle])) / 2.0


def _force_scale(forces: FloatArray) -> float:
    """√(Σ_i ‖f_i‖²): per-axis noise σ = ν ‖f_i‖ on each contact gives the net force and Σ f_n σ = ν times this."""
    return float(np.sqrt(np.sum(forces * forces))) if len(forces) else 0.0


def _pressed(last: tuple[float, float] | None, sigmas: float) -> bool:
    """Whether a link's last (f_n, σ) pressed beyond `sigmas` σ of its noise."""
    return last is not None and last[0] > sigmas * last[1]


class SlipDetector:
    """Incipient and actual slip from one step's contacts; see the module docstring."""

    def __init__(self, config: SlipConfig, period: float) -> None:
        self.config = config
        self.period = period
        self.mu = config.mu
        self.peak_load = 0.0
        self._history: deque[tuple[float, float]] = deque()
        self._pads: dict[str, deque[tuple[float, FloatArray]]] = {}
        self._carrying: set[str] = set()
        self._last_ratio = 0.0
        self._peak_ratio = 0.0  # ρ when the load was at its peak: what the grasp held before letting go
        self._falling = False
        self._load_noise = NoiseFloor(config.noise_window, period)
        self._normal_noise = NoiseFloor(config.noise_window, period)
        self._link_noise: dict[str, NoiseFloor] = {}
        self._link_normal: dict[str, tuple[float, float]] = {}  # link → (its last f_n, its noise σ)
        self._relative_noise: float | None = None  # ν = σ_L / √(Σ‖f_i‖²) at the end of priming

    def prime(self, links: tuple[str, ...], frames: FloatArray, forces: FloatArray) -> None:
        """Feed one step's contacts to the noise estimate only (the grasping phase, before the lift); the
        last one sets ν, the noise relative to the forces."""
        forces = np.asarray(forces, dtype=float).reshape(-1, 3)
        sigma_load, _ = self._noise(links, net_force(frames, forces), forces, primed=False)
        scale = _force_scale(forces)
        if scale > 0:
            self._relative_noise = sigma_load / scale

    def _noise(
        self, links: tuple[str, ...], net: FloatArray, forces: FloatArray, primed: bool = True
    ) -> tuple[float, float]:
        """σ of the load and of the normal sum after this step; remembers each link's f_n and its σ. Once
        primed, each σ is the lower of the window's and ν times the forces' scale (the window's median is
        inflated by a signal that bends within it, never deflated)."""
        nu = self._relative_noise if primed else None
        sigma_load = self._load_noise.update(net)
        sigma_normal = self._normal_noise.update(float(forces[:, 0].sum()) if len(forces) else 0.0)
        if nu is not None:
            scale = _force_scale(forces)
            sigma_load, sigma_normal = min(sigma_load, nu * scale), min(sigma_normal, nu * scale)
        for link, f in zip(links, forces, strict=True):
            floor = self._link_noise.setdefault(link, NoiseFloor(self.config.noise_window, self.period))
            sigma = floor.update(float(f[0]))
            if nu is not None:
                sigma = min(sigma, nu * float(np.linalg.norm(f)))
            self._link_normal[link] = (float(f[0]), sigma)
        return sigma_load, sigma_normal

    def update(
        self,
        time: float,
        links: tuple[str, ...],
        frames: FloatArray,
        forces: FloatArray,
        pad_positions: FloatArray | None = None,
        lifting: bool = False,
    ) -> SlipSignal:
        """One step: merged contacts (links, frames m × 3 × 3, forces m × 3 [f_n, f_d, f_e]), optionally the
        contact positions in their links' frames (m × 3, drift telemetry), and whether the arm is raising the
        hand now (a load that falls meanwhile is slip)."""
        cfg = self.config
        k = cfg.noise_sigmas
        forces = np.asarray(forces, dtype=float).reshape(-1, 3)
        normal_sum = float(forces[:, 0].sum()) if len(forces) else 0.0
        net = net_force(frames, forces)
        raw_load = float(np.linalg.norm(net))
        last_normal = dict(self._link_normal)  # before this step: what the links lost now last pressed with
        sigma_load, sigma_normal = self._noise(links, net, forces)
        rate, span = self._rate(time, raw_load)
        load = max(raw_load - k * sigma_load, 0.0)  # the load beyond the noise
        rise = rate - (k * math.sqrt(2.0) * sigma_load / span if span > 0 else 0.0)
        predicted = load + max(rise, 0.0) * max(cfg.lead_s, self.period)
        pressing = normal_sum >= cfg.min_normal_force
        grip = normal_sum + k * sigma_normal
        ratio = load / grip if pressing else 0.0
        predicted_ratio = predicted / grip if pressing else 0.0
        # a carrying contact gone counts only if it pressed clearly above its own noise (not a flicker)
        lost = sorted(link for link in self._carrying - set(links) if _pressed(last_normal.get(link), k))
        for link in set(self._link_normal) - set(links):
            del self._link_normal[link]
        slipping = f"contact lost: {', '.join(lost)}" if lost else None
        if slipping is None and lifting and pressing and self.peak_load >= cfg.min_normal_force:
            fallen = raw_load + k * sigma_load < (1.0 - cfg.load_drop) * self.peak_load
            if fallen and not self._falling:
                slipping = f"load fell to {raw_load:.2f} N from {self.peak_load:.2f} N while lifting"
            self._falling = fallen
        if slipping is not None and self._peak_ratio > 0:
            # the grasp let go at the ratio it had: its friction is below μ̂ (learnt down to μ̂ / 2 at most),
            # so the demand L / (κ μ) asks for Σ f_n / κ at the load it failed at
            self.mu = max(0.5 * cfg.mu, min(self.mu, self._peak_ratio))
        if pressing and load >= self.peak_load:
            self._peak_ratio = ratio
        self.peak_load = max(self.peak_load, load) if pressing else self.peak_load
        carried = pressing and load >= max(cfg.min_normal_force, 0.5 * self.peak_load)
        self._carrying = set(links) if carried else self._carrying & set(links)
        self._last_ratio = ratio
        threshold = cfg.margin * self.mu
        return SlipSignal(
            time=time,
            n_contacts=len(links),
            normal_sum=normal_sum,
            load=raw_load,
            load_rate=rate,
            ratio=ratio,
            predicted_ratio=predicted_ratio,
            demand=max(predicted / threshold - k * sigma_normal, 0.0),  # above Σ f_n exactly when incipient
            mu=self.mu,
            incipient=pressing and predicted_ratio >= threshold,
            slipping=slipping,
            drift=self._drift(time, links, pad_positions),
            noise=sigma_load,
        )

    def _rate(self, time: float, load: float) -> tuple[float, float]:
        """dL/dt over the last `rate_window` (at least one period), and the time it spans [s]."""
        window = max(self.config.rate_window, self.period)
        history = self._history
        history.append((time, load))
        while len(history) > 2 and time - history[1][0] >= window - 1e-9:
            history.popleft()
        t0, l0 = history[0]
        span = time - t0
        return ((load - l0) / span, span) if span > 1e-9 else (0.0, 0.0)

    def _drift(self, time: float, links: tuple[str, ...], pad_positions: FloatArray | None) -> float:
        """Fastest centre-of-pressure motion over its pad [m/s], over `drift_window` (telemetry only: the
        simulated pads' centre of pressure jumps by millimetres between frames without any slip)."""
        if pad_positions is None:
            return 0.0
        window = max(self.config.drift_window, self.period)
        fastest = 0.0
        for link, position in zip(links, np.asarray(pad_positions, dtype=float).reshape(-1, 3), strict=True):
            track = self._pads.setdefault(link, deque())
            track.append((time, position))
            while len(track) > 2 and time - track[1][0] >= window - 1e-9:
                track.popleft()
            t0, p0 = track[0]
            if time - t0 > 1e-9:
                fastest = max(fastest, float(np.linalg.norm(position - p0)) / (time - t0))
        for link in set(self._pads) - set(links):
            del self._pads[link]
        return fastest


class GripGovernor:
    """F_des during lift and hold: the grip the lift started with, raised to the detector's demand."""

    def __init__(self, config: SlipConfig, base_force: float, period: float) -> None:
        self.config = config
        self.base = max(float(base_force), 0.0)
        self.period = period
        self.f_des = self.base
        self.first_increase: float | None = None  # when F_des first rose above the base [s]
        self.peak = self.base
        self._calm_since: float | None = None

    @property
    def engaged(self) -> bool:
        """True while F_des is above the lift's grip: the hand then follows the grasping MPC."""
        return self.f_des > self.base + 1e-6

    def limit(self, normal_sum: float, max_joint_torque: float | None) -> float:
        """The highest F_des allowed: F_max, and the force at which the most loaded joint reaches τ_max."""
        cfg = self.config
        cap = cfg.max_force
        if cfg.joint_torque_limit is not None and max_joint_torque is not None and max_joint_torque > 1e-6:
            cap = min(cap, normal_sum * cfg.joint_torque_limit / max_joint_torque)
        return max(cap, self.base)

    def update(self, signal: SlipSignal, max_joint_torque: float | None = None) -> float:
        """F_des for the next step from this step's signal and the largest |τ_j| the contacts load a joint with."""
        cfg, dt = self.config, self.period
        limit = self.limit(signal.normal_sum, max_joint_torque)
        target = min(max(self.base, signal.demand), limit)
        if self.f_des > limit:  # the bound fell below the grip (the load moved torque onto a joint): obey it now
            self._calm_since = None
            new = limit
        elif target >= self.f_des:
            self._calm_since = None
            new = min(target, self.f_des + cfg.rise_rate * dt)
        else:
            if self._calm_since is None:
                self._calm_since = signal.time
            steady = signal.time - self._calm_since >= cfg.steady_s - 1e-9
            new = max(target, self.f_des - cfg.fall_rate * dt) if steady else self.f_des
        if new > self.base + 1e-6 and self.first_increase is None:
            self.first_increase = signal.time
        self.f_des = new
        self.peak = max(self.peak, new)
        return new
