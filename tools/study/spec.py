"""Episode specs: what one simulated grasp episode is, its stable id, and the episodes of a study configuration.

An episode is hand × method × plan × object offset × force-noise scale × seed × sensing; `plan_episodes`
expands a `GraspsConfig` into them (the protocol is in `tools.study.grasps`), `builtin_spec` makes
one on a built-in plan (the `bench offsets` / `bench tactile-noise` presets).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

NOISE_METHOD = "coorgrasp"
"""Noise scales > 0 run this method only, unperturbed (paper Table IV: CoorGrasp, setting of §V-A.1)."""
PAPER_HANDS = ("shadow", "allegro", "leap")  # the paper's column order
METHOD_ORDER = ("open-loop", "feedback", "no-arm", "independent-forces", "coorgrasp")


class BenchError(ValueError):
    """Bad input (hands, methods, dataset, options): exit code 2, nothing is run."""


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything a worker needs to run one episode (picklable, JSON-able)."""

    id: str
    hand: str
    method: str
    grasp: str
    object: str
    plan: str  # absolute path of the plan file
    plan_sha256: str
    offset: tuple[float, float]
    offset_m: float
    direction: int  # index of the planar direction (0 for the unperturbed object)
    noise: float
    seed: int
    tactile: str = "tac3d"
    object_mass: float | None = None  # [kg] slip scenarios (`--object-mass`); None: the plan's
    object_friction: float | None = None  # None: the plan's
    pull: str | None = None  # "FX,FY,FZ@T" (`--pull`); None: no pull
    hand_gains: str = "menagerie"  # floating hands' finger actuators (`--hand-gains`); older stores ran these
    slip_control: bool = True  # CoorGrasp's slip-aware lift and hold (False: the paper's frozen lift)


def clean(value: float) -> float:
    """`value` rounded to 6 digits, -0.0 as 0.0: ids and records do not depend on float noise."""
    return round(float(value), 6) + 0.0


def episode_id(
    hand: str,
    method: str,
    plan_sha256: str,
    offset: Sequence[float],
    noise: float,
    seed: int,
    tactile: str,
    scenario: dict[str, Any] | None = None,
) -> str:
    """Stable id of an episode: hash of what determines it (not of paths or run order). The slip scenario
    (mass, friction, pull) enters only where set, so the ids of plain episodes stay what they were; so does
    ``hand_gains`` (only when "reference": "menagerie" episodes keep the ids they had before the option) and
    ``slip_control`` (only when off)."""
    key: dict[str, Any] = {
        "hand": hand,
        "method": method,
        "plan": plan_sha256,
        "offset": [clean(offset[0]), clean(offset[1])],
        "noise": clean(noise),
        "seed": int(seed),
        "tactile": tactile,
    }
    default = {"hand_gains": "menagerie", "slip_control": True}  # what episodes ran before the options: ids stay
    key.update({k: v for k, v in (scenario or {}).items() if v is not None and default.get(k) != v})
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def make_spec(
    entry: Any,
    method: str,
    offset: Sequence[float] = (0.0, 0.0),
    noise: float = 0.0,
    seed: int = 0,
    tactile: str = "tac3d",
    distance: float | None = None,
    direction: int = 0,
    object_mass: float | None = None,
    object_friction: float | None = None,
    pull: str | None = None,
    hand_gains: str = "menagerie",
    slip_control: bool = True,
) -> EpisodeSpec:
    """The episode of one grasp (a `tools.study.dataset.GraspEntry`) under one method and perturbation.

    `distance` is the offset's nominal length (the study's `--offsets` value; default its norm).
    `hand_gains` only applies to floating-base plans: on the UR5e it is recorded as "menagerie"; `slip_control`
    only to the CoorGrasp family (`SLIP_METHODS`): the other methods record it on, their episodes are the same.
    """
    from tools.apps.controllers import SLIP_METHODS

    offset = (clean(offset[0]), clean(offset[1]))
    hand_gains = hand_gains if plan_arm(str(entry.plan)) == "floating" else "menagerie"
    slip_control = bool(slip_control) or method not in SLIP_METHODS
    scenario = {
        "object_mass": object_mass, "object_friction": object_friction, "pull": pull, "hand_gains": hand_gains,
        "slip_control": slip_control,
    }  # fmt: skip
    return EpisodeSpec(
        episode_id(entry.hand, method, entry.plan_sha256, offset, noise, seed, tactile, scenario),
        entry.hand,
        method,
        entry.id,
        entry.object,
        str(entry.plan),
        entry.plan_sha256,
        offset,
        clean(math.hypot(*offset) if distance is None else distance),
        direction,
        clean(noise),
        int(seed),
        tactile,
        object_mass,
        object_friction,
        pull,
        hand_gains,
        slip_control,
    )


@functools.cache
def plan_arm(path: str) -> str:
    """The `arm` field of the plan file at `path` ("ur5e" where absent or unreadable, as the dry run reads it)."""
    try:
        arm = json.loads(Path(path).read_text()).get("arm")
    except (OSError, ValueError, AttributeError):
        return "ur5e"
    return arm if isinstance(arm, str) else "ur5e"


def builtin_spec(
    method: str,
    object_name: str = "box",
    offset: Sequence[float] = (0.0, 0.0),
    noise: float = 0.0,
    seed: int = 0,
    tactile: str = "tac3d",
    hand: str = "leap",
) -> EpisodeSpec:
    """The episode of the built-in plan of `hand` for `object_name` (`tools/data/plan_<hand>_<object>.json`)."""
    from tools.study.dataset import builtin_grasps

    entries = builtin_grasps([hand])
    entry = next((e for e in entries if e.object == object_name), None)
    if entry is None:
        known = ", ".join(e.object for e in entries) or "none"
        raise BenchError(f"object {object_name!r}: no built-in {hand} plan (known: {known})")
    return make_spec(entry, method, offset, noise, seed, tactile)


def planar_offsets(distance: float, directions: int) -> list[tuple[float, float]]:
    """`directions` offsets of `distance` [m], evenly spread around the circle (first along +x)."""
    angles = [2 * math.pi * k / directions for k in range(directions)]
    return [(round(distance * math.cos(a), 6), round(distance * math.sin(a), 6)) for a in angles]


def offset_set(distances: Sequence[float], directions: int) -> list[tuple[float, tuple[float, float], int]]:
    """(distance, (dx, dy), direction index) for every distance; 0 gives the single unperturbed case."""
    out = []
    for d in distances:
        if d == 0:
            out.append((0.0, (0.0, 0.0), 0))
        else:
            for k, (dx, dy) in enumerate(planar_offsets(d, directions)):
                out.append((clean(d), (clean(dx), clean(dy)), k))
    return out


def sample_grasps(entries: Sequence[Any], n: int | None, seed: int, hand: str) -> list[tuple[Any, int]]:
    """`n` (entry, repetition) pairs from one hand's grasps: seeded permutations, cycled if n > len."""
    pool = sorted(entries, key=lambda e: (e.id, e.plan_sha256))
    if not pool:
        return []
    n = len(pool) if n is None else n
    rng = random.Random(f"coorgrasp-bench-grasps:{seed}:{hand}")
    picked: list[tuple[Any, int]] = []
    rep = 0
    while len(picked) < n:
        order = pool[:]
        rng.shuffle(order)
        picked.extend((e, rep) for e in order[: n - len(picked)])
        rep += 1
    return picked


@dataclass
class GraspsConfig:
    """A `bench grasps` study: what to run (planned here) and how (`tools.study.grasps.run_grasps`)."""

    hands: tuple[str, ...] = ("leap",)
    methods: tuple[str, ...] = METHOD_ORDER
    n: int | None = None
    offsets: tuple[float, ...] = (0.0, 0.02)
    directions: int = 8
    noise: tuple[float, ...] = (0.0,)
    seed: int = 0
    workers: int = 2
    ray: str | None = None
    out: Path = Path("runs/bench-grasps")
    dataset: Path | None = None
    tactile: str = "tac3d"
    keep_logs: bool = False
    object_mass: float | None = None  # slip scenarios for every episode (see `EpisodeSpec`)
    object_friction: float | None = None
    pull: str | None = None
    hand_gains: str = "reference"  # the floating hands' finger actuators (`--hand-gains`): the paper's set-up
    slip_control: bool = True  # `--no-slip-control`: the CoorGrasp family lifts with the hand frozen, as the paper
    directions_per_grasp: int | None = None  # run this many of the `directions`, drawn per grasp and method


@dataclass
class Plan:
    """The episodes of a configuration, and what was left out."""

    episodes: list[EpisodeSpec]
    hands: list[str]
    warnings: list[str] = field(default_factory=list)
    grasps_per_hand: dict[str, int] = field(default_factory=dict)


def drawn_directions(cfg: GraspsConfig, grasp: str, rep: int, distance: float, method: str) -> frozenset[int]:
    """The `cfg.directions_per_grasp` direction indices (of `cfg.directions`) one grasp, repetition, offset
    distance and method runs: a seeded draw, so a resumed or repeated study runs the same episodes."""
    rng = random.Random(f"coorgrasp-bench-directions:{cfg.seed}:{grasp}:{rep}:{clean(distance)}:{method}")
    k = min(cfg.directions_per_grasp or cfg.directions, cfg.directions)
    return frozenset(rng.sample(range(cfg.directions), k))


def _simulated_hands() -> tuple[str, ...]:
    from robot_description.models import HANDS

    return tuple(HANDS)


def known_hands() -> tuple[str, ...]:
    """The paper's hands and every simulated one (`--hands` accepts these)."""
    return tuple(dict.fromkeys((*PAPER_HANDS, *_simulated_hands())))


def plan_episodes(cfg: GraspsConfig) -> Plan:
    """Expand a configuration into episodes; hands without a model or plans are skipped with a warning."""
    from tools.study.dataset import DatasetError, builtin_grasps, dataset_hand_gains, load_dataset

    try:
        entries = load_dataset(cfg.dataset) if cfg.dataset is not None else builtin_grasps()
    except DatasetError as exc:
        raise BenchError(str(exc)) from exc
    source = f"dataset {cfg.dataset}" if cfg.dataset is not None else "the built-in plans"
    simulated = _simulated_hands()
    warnings, hands, episodes, per_hand = [], [], [], {}
    offsets = offset_set(cfg.offsets, cfg.directions)
    scenario = {"object_mass": cfg.object_mass, "object_friction": cfg.object_friction, "pull": cfg.pull}
    if cfg.dataset is not None and (verified := dataset_hand_gains(cfg.dataset)) != cfg.hand_gains:
        warnings.append(
            f"dataset {cfg.dataset} was verified with --hand-gains {verified}; its floating-base plans now run "
            f"with --hand-gains {cfg.hand_gains} (results are not comparable with that dataset's verification)"
        )
    for hand in cfg.hands:
        mine = [e for e in entries if e.hand == hand]
        if hand not in simulated:
            warnings.append(f"hand {hand!r} has no simulation model yet (robot_description.models.HANDS); skipped")
            continue
        if not mine:
            warnings.append(f"hand {hand!r}: no plans in {source}; skipped")
            continue
        hands.append(hand)
        grasps = sample_grasps(mine, cfg.n, cfg.seed, hand)
        per_hand[hand] = len(grasps)
        for entry, rep in grasps:
            seed = cfg.seed + rep
            for noise in cfg.noise:
                for distance, offset, direction in offsets:
                    if noise > 0.0 and distance > 0.0 and any(d == 0.0 for d, _, _ in offsets):
                        continue  # Table IV's protocol: sensing noise on the unperturbed placement
                    for method in cfg.methods:
                        if noise > 0.0 and method != NOISE_METHOD and NOISE_METHOD in cfg.methods:
                            continue  # … and for CoorGrasp only
                        if distance > 0.0 and cfg.directions_per_grasp is not None:
                            drawn = drawn_directions(cfg, entry.id, rep, distance, method)
                            if direction not in drawn:
                                continue  # `--directions-per-grasp`: only the drawn directions
                        spec = make_spec(
                            entry, method, offset, noise, seed, cfg.tactile, distance, direction, **scenario,
                            hand_gains=cfg.hand_gains, slip_control=cfg.slip_control,
                        )  # fmt: skip
                        episodes.append(spec)
    if not hands:
        raise BenchError("no hand left to run: " + "; ".join(warnings))
    unique = list({e.id: e for e in episodes}.values())  # the same plan listed twice runs once
    return Plan(unique, hands, warnings, per_hand)
