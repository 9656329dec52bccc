"""Synthesise Tac3D frames from the loads on a pad: Hertz-like pressure patch, linear-elastic gel,
the paper's force noise (Table IV), and fault knobs (latency, dropped frames, stuck markers).

Pure numpy, no MuJoCo: the MuJoCo world hands over the contacts on each pad (in the sensor frame)
and gets back what the real sensor would send. Deterministic for a given seed.

Model (all defaults in `Tac3DModelConfig`):

* **Patch.** A load with normal component F_n = max(-F_z, 0) (pressing gives F_z < 0, see below)
  presses a circular patch of Hertz radius a = (3 F_n R* / (4 E*))^(1/3), floored at
  `min_patch_radius` so a light touch still reaches at least one marker (the floor, 1 mm, exceeds the
  largest marker-to-point distance inside the grid, pitch/√2). R* = 10 mm is the effective radius of
  curvature of object and pad, E* = E / (1 - ν²) the gel's plane-strain modulus. With the defaults
  a ≈ 2.7 mm at 1 N, 5.4 mm at 8 N.
* **Weights.** Marker i (rest position r_i) gets w_i ∝ sqrt(1 - |r_i - c|² / a²) (the Hertz pressure
  profile sampled at the markers), tilted slightly so the weights' centroid is exactly the load point c
  (see `marker_weights`), normalised so Σ w_i = 1 over the markers the patch reaches: the
  pad always carries the whole load (a patch hanging over the edge piles its load onto the markers on
  the pad). A load whose patch reaches no marker (point well outside the grid) is not sensed.
* **Tangential force** is spread with the same weights: f_i = w_i F (3-vector), so Σ f_i = F exactly.
* **Gel.** Winkler (bed-of-springs) layer of thickness h = 2 mm, E = 0.3 MPa, ν = 0.5 (soft silicone):
  normal stiffness per area k_n = E / h = 1.5e8 Pa/m, shear k_t = G / h = 5e7 Pa/m with G = E / (2(1 + ν)).
  Marker displacement u_i = (f_i / A_cell) / k, component-wise (k_t on x, y and k_n on z), A_cell =
  pitch² = 1 mm². 0.1 N on one marker moves it 0.67 mm in, 2 mm sideways. positions = rest + u;
  normals are the normals of the surface z = u_z(x, y) (finite differences on the grid).
* **Noise (Table IV).** For each load, σ = noise_scale · |F| per axis. With ``noise_spread="patch"``
  (default) one draw ε ~ N(0, σ² I₃) per load per frame is spread with the load's own weights
  (marker i gets w_i ε): the resultant gets exactly the paper's noise and the pressure *shape* is kept,
  as in the paper's simulation study, which perturbed only the contact force. With
  ``"independent"`` each marker gets its own draw with σ_i = σ w_i / ‖w‖₂, which gives the resultant
  the same N(0, σ² I₃) but a noisy pressure shape. `marker_noise_std` adds a further per-marker,
  per-axis floor everywhere (default 0, which keeps the resultant noise at exactly the spec).
  Displacements (and so positions and normals) follow from the noisy forces, as on the real sensor,
  where the forces are computed from the displacements.
* **Bias.** `force_bias_std` draws a constant per-marker offset once (a drifting, un-zeroed sensor).
* **Frames.** `synthesize` makes one frame now. `poll` runs the sensor's clock at `frame_rate`
  (default 30 fps: the low end of the real Tac3D's 30–60 fps, i.e. 3 frames per 10 Hz control step,
  enough for the filter to average while keeping the simulation cost of 4 sensors small), drops each
  frame with `drop_probability` (its index is still used up, as a receiver would see a gap), and
  releases frames `latency` seconds after capture through a `DelayLine`; timestamps stay the capture
  time. `stuck_markers` freeze all their fields at the values of the first frame synthesised.

Sign convention: forces (input loads, marker forces, resultant) are the force the object applies on
the pad, in the sensor frame (z = outward pad normal), so pressing gives a negative z component.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from coorgrasp_rt.tactile_frame import N_MARKERS, PadGeometry, TactileFrame
from coorgrasp_rt.types import FloatArray, frozen_array
from sim_backends.vector import cross_rows

T = TypeVar("T")


@dataclass(frozen=True)
class PadLoad:
    """One contact on a pad: point `position` [m] in the sensor frame (z ignored: projected onto the
    pad plane) and `force_on_pad` [N], the force the object applies on the pad (pressing: z < 0).

    `surface_normal` (optional, sensor frame, pointing from the pad into the object): the object's
    surface orientation at the contact. The gel conforms to the object inside the contact patch, so
    the markers there report this normal instead of the flat pad's; without it they report the
    normals of the indented flat surface.
    """

    position: FloatArray
    force_on_pad: FloatArray
    surface_normal: FloatArray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", frozen_array(self.position, (3,), "position"))
        object.__setattr__(self, "force_on_pad", frozen_array(self.force_on_pad, (3,), "force_on_pad"))
        if self.surface_normal is not None:
            normal = frozen_array(self.surface_normal, (3,), "surface_normal")
            length = float(np.linalg.norm(normal))
            if not (np.isfinite(length) and length > 0):
                raise ValueError("surface_normal must be a finite non-zero vector")
            object.__setattr__(self, "surface_normal", frozen_array(normal / length, (3,), "surface_normal"))


LoadLike = PadLoad | tuple[ArrayLike, ArrayLike]


@dataclass(frozen=True)
class Tac3DModelConfig:
    """Parameters of the synthetic Tac3D; see the module docstring for the model and the defaults."""

    sn: str = "SIM-TAC3D-0"
    geometry: PadGeometry = field(default_factory=PadGeometry)
    frame_rate: float = 30.0  # [Hz]
    effective_radius: float = 0.010  # R* [m], object/pad curvature in the Hertz radius
    gel_modulus: float = 0.3e6  # E [Pa]
    gel_poisson: float = 0.5  # ν
    gel_thickness: float = 2.0e-3  # h [m]
    min_patch_radius: float = 1.0e-3  # [m]
    noise_scale: float = 0.0  # Table IV: σ = noise_scale · |F| per axis
    noise_spread: str = "patch"  # "patch" | "independent"
    marker_noise_std: float = 0.0  # [N] per marker, per axis, everywhere
    force_bias_std: float = 0.0  # [N] per marker, per axis, drawn once
    latency: float = 0.0  # [s] from capture to delivery
    drop_probability: float = 0.0
    stuck_markers: frozenset[int] = frozenset()
    max_catch_up: int = 10  # poll() synthesises at most this many overdue frames per call

    def __post_init__(self) -> None:
        object.__setattr__(self, "stuck_markers", frozenset(int(i) for i in self.stuck_markers))
        positive = ("frame_rate", "effective_radius", "gel_modulus", "gel_thickness", "min_patch_radius")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Tac3DModelConfig.{name}: expected a positive number, got {value!r}")
        for name in ("noise_scale", "marker_noise_std", "force_bias_std", "latency"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"Tac3DModelConfig.{name}: expected a non-negative number, got {value!r}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f"Tac3DModelConfig.drop_probability: expected [0, 1), got {self.drop_probability!r}")
        if not 0.0 <= self.gel_poisson < 0.5 + 1e-12:
            raise ValueError(f"Tac3DModelConfig.gel_poisson: expected [0, 0.5], got {self.gel_poisson!r}")
        if self.noise_spread not in ("patch", "independent"):
            raise ValueError(f"Tac3DModelConfig.noise_spread: 'patch' or 'independent', got {self.noise_spread!r}")
        bad = [i for i in self.stuck_markers if not 0 <= i < N_MARKERS]
        if bad:
            raise ValueError(f"Tac3DModelConfig.stuck_markers: indices out of range {sorted(bad)}")
        if self.max_catch_up < 1:
            raise ValueError("Tac3DModelConfig.max_catch_up: expected at least 1")

    @property
    def plane_strain_modulus(self) -> float:
        """E* = E / (1 - ν²) [Pa]."""
        return self.gel_modulus / (1.0 - self.gel_poisson**2)

    @property
    def normal_stiffness(self) -> float:
        """k_n = E / h [Pa/m]: normal pressure per unit indentation."""
        return self.gel_modulus / self.gel_thickness

    @property
    def shear_stiffness(self) -> float:
        """k_t = G / h [Pa/m] with G = E / (2 (1 + ν)): shear stress per unit tangential displacement."""
        return self.gel_modulus / (2.0 * (1.0 + self.gel_poisson)) / self.gel_thickness


class DelayLine(Generic[T]):
    """Items released `delay` seconds after they were pushed, in push order."""

    def __init__(self, delay: float) -> None:
        if not (math.isfinite(delay) and delay >= 0):
            raise ValueError(f"DelayLine: delay must be a non-negative number of seconds, got {delay!r}")
        self.delay = float(delay)
        self._queue: deque[tuple[float, T]] = deque()

    def push(self, time: float, item: T) -> None:
        self._queue.append((time + self.delay, item))

    def pop(self, time: float) -> list[T]:
        """Every item due at or before `time` [s]."""
        out: list[T] = []
        while self._queue and self._queue[0][0] <= time + 1e-12:
            out.append(self._queue.popleft()[1])
        return out

    def __len__(self) -> int:
        return len(self._queue)


class Tac3DModel:
    """One synthetic Tac3D: `synthesize(time, loads)` for a frame now, `poll(time, loads)` for a stream."""

    def __init__(self, config: Tac3DModelConfig | None = None, seed: int | np.random.Generator | None = 0) -> None:
        self.config = config or Tac3DModelConfig()
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        geometry = self.config.geometry
        self._rest = np.array(geometry.rest_positions)
        self._xy = self._rest[:, :2].copy()
        self._compliance = (
            np.array(
                [
                    1.0 / self.config.shear_stiffness,
                    1.0 / self.config.shear_stiffness,
                    1.0 / self.config.normal_stiffness,
                ]
            )
            / geometry.cell_area
        )  # displacement [m] per marker force [N]
        self._bias = (
            self.rng.normal(0.0, self.config.force_bias_std, (N_MARKERS, 3)) if self.config.force_bias_std > 0 else None
        )
        self._stuck = np.array(sorted(self.config.stuck_markers), dtype=np.intp)
        self._stuck_values: dict[str, np.ndarray] | None = None
        self._unloaded: TactileFrame | None = None  # the frame of an untouched pad, when it is deterministic
        self._delay: DelayLine[TactileFrame] = DelayLine(self.config.latency)
        self._next_capture: float | None = None
        self.index = 0
        self.dropped = 0
        self.skipped = 0
        self.unseen_loads = 0

    def reset_bias(self) -> None:
        """Forget the drawn force bias (what a `$C` zeroing does to the real sensor's offsets)."""
        self._bias = None
        self._unloaded = None

    # -- pressure model ---------------------------------------------------------------------------------------
    def patch_radius(self, normal_load: float) -> float:
        """Contact patch radius [m] for a normal load [N]: Hertz a = (3 F R* / 4 E*)^(1/3), floored."""
        load = max(float(normal_load), 0.0)
        hertz = (3.0 * load * self.config.effective_radius / (4.0 * self.config.plane_strain_modulus)) ** (1.0 / 3.0)
        return max(hertz, self.config.min_patch_radius)

    def marker_weights(self, position: ArrayLike, normal_load: float) -> FloatArray:
        """Per-marker share (400,) of a load at `position` (pad frame): sums to 1, or all 0 if unseen.

        The sampled Hertz profile is tilted by a linear factor 1 + g · (r_i - c) so that the weights'
        centroid is exactly the load point c (sampling on the 1 mm grid alone is off by up to ≈ 50 µm);
        skipped where that would make a weight negative or the patch spans too few markers.
        """
        centre = np.asarray(position, dtype=np.float64)[:2]
        a = self.patch_radius(normal_load)
        d = self._xy - centre
        s = 1.0 - (d[:, 0] ** 2 + d[:, 1] ** 2) / (a * a)
        np.maximum(s, 0.0, out=s)
        w = np.sqrt(s)
        total = w.sum()
        if not total > 0:
            return w
        w /= total
        moment = w @ d  # centroid offset from c
        second = (d * w[:, None]).T @ d
        det = second[0, 0] * second[1, 1] - second[0, 1] * second[1, 0]
        if det > 1e-12 * max(float(np.trace(second)), 1e-30) ** 2:
            (sxx, sxy), (syx, syy) = second
            g = -np.array([syy * moment[0] - sxy * moment[1], sxx * moment[1] - syx * moment[0]]) / det
            tilt = 1.0 + d @ g
            tilted = w * tilt
            tilted_total = float(tilted.sum())
            if tilt.min() >= 0.0 and tilted_total > 0:  # a tilt that zeroes every pressed marker keeps w as is
                w = tilted / tilted_total
        return w

    # -- frames -----------------------------------------------------------------------------------------------
    def marker_forces(self, loads: Iterable[LoadLike], weights: Sequence[FloatArray] | None = None) -> FloatArray:
        """Noisy marker forces (400 × 3) [N] for `loads`, before bias and stuck markers.

        `weights`: the loads' `marker_weights`, when the caller has them already."""
        cfg = self.config
        forces = np.zeros((N_MARKERS, 3))
        for k, load in enumerate(loads):
            if not isinstance(load, PadLoad):
                load = PadLoad(*load)
            force = load.force_on_pad
            w = weights[k] if weights is not None else self.marker_weights(load.position, -force[2])
            if not w.any():
                self.unseen_loads += 1
                continue
            sigma = cfg.noise_scale * float(np.linalg.norm(force))
            if sigma > 0 and cfg.noise_spread == "patch":
                force = force + self.rng.normal(0.0, sigma, 3)
            forces += w[:, None] * force
            if sigma > 0 and cfg.noise_spread == "independent":
                sigma_i = sigma * w / float(np.linalg.norm(w))
                forces += self.rng.standard_normal((N_MARKERS, 3)) * sigma_i[:, None]
        if cfg.marker_noise_std > 0:
            forces += self.rng.normal(0.0, cfg.marker_noise_std, (N_MARKERS, 3))
        return forces

    def _conform(self, normals: FloatArray, loads: list[PadLoad], weights: list[FloatArray]) -> None:
        """Inside each contact patch the gel takes the object's surface orientation (in place)."""
        if all(load.surface_normal is None for load in loads):
            return
        surface = np.zeros((N_MARKERS, 3))
        for load, w in zip(loads, weights, strict=True):
            if load.surface_normal is not None:
                surface += w[:, None] * load.surface_normal
        length = np.linalg.norm(surface, axis=1)
        inside = length > 0
        normals[inside] = surface[inside] / length[inside, None]

    def synthesize(self, time: float, loads: Iterable[LoadLike] = ()) -> TactileFrame:
        """The frame the sensor captures at `time` [s] under `loads` (noise, bias, stuck markers applied)."""
        cfg = self.config
        loads = [load if isinstance(load, PadLoad) else PadLoad(*load) for load in loads]
        if not loads and cfg.marker_noise_std == 0 and self._unloaded is not None:
            # nothing touches the pad and nothing is random: the unloaded frame again (its arrays are read-only)
            frame = replace(self._unloaded, index=self.index, timestamp=time)
        else:
            frame = self._frame(time, loads)
            if not loads and cfg.marker_noise_std == 0:
                self._unloaded = frame
        self.index += 1
        return frame

    def _frame(self, time: float, loads: list[PadLoad]) -> TactileFrame:
        cfg = self.config
        geometry = cfg.geometry
        weights = [self.marker_weights(load.position, -load.force_on_pad[2]) for load in loads]
        forces = self.marker_forces(loads, weights)
        if self._bias is not None:
            forces += self._bias
        displacements = forces * self._compliance
        positions = self._rest + displacements
        uz = displacements[:, 2].reshape(geometry.rows, geometry.cols)
        grad_y, grad_x = np.gradient(uz, geometry.pitch)
        normals = np.column_stack([-grad_x.ravel(), -grad_y.ravel(), np.ones(N_MARKERS)])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        self._conform(normals, loads, weights)
        fields = {"positions": positions, "displacements": displacements, "normals": normals, "forces": forces}
        if self._stuck.size:
            if self._stuck_values is None:
                self._stuck_values = {name: value[self._stuck].copy() for name, value in fields.items()}
            for name, value in fields.items():
                value[self._stuck] = self._stuck_values[name]
        return TactileFrame(
            sn=cfg.sn,
            index=self.index,
            timestamp=time,
            positions=positions,
            displacements=displacements,
            normals=normals,
            forces=forces,
            resultant_force=forces.sum(axis=0),
            resultant_moment=cross_rows(positions, forces).sum(axis=0),
        )

    def poll(self, time: float, loads: Sequence[LoadLike] = ()) -> list[TactileFrame]:
        """Frames delivered by `time` [s]: captures every due frame period with `loads` held since the last
        call, drops some, delays the rest by `latency`. The first call starts the sensor's clock."""
        period = 1.0 / self.config.frame_rate
        if self._next_capture is None:
            self._next_capture = time
        due = math.floor((time - self._next_capture) / period + 1e-9) + 1
        if due > self.config.max_catch_up:
            skip = due - self.config.max_catch_up
            self._next_capture += skip * period
            self.skipped += skip
        while self._next_capture <= time + 1e-9:
            capture = self._next_capture
            self._next_capture = capture + period
            dropped = self.config.drop_probability > 0 and self.rng.random() < self.config.drop_probability
            if dropped:
                self.index += 1
                self.dropped += 1
                continue
            self._delay.push(capture, self.synthesize(capture, loads))
        return self._delay.pop(time)
