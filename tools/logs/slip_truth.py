"""The simulator's ground truth of a run's slip and outcome, to score what the controller told from touch.

Slip is the object sliding over the fingertips that held it: every `/sim/grip` record holds, per pad
link, the object's tangential velocity relative to the link at their contact points, in the link's frame
(`sliding_velocity`; zero where they do not touch; a fingertip rolling on the object moves both points alike
and counts nothing), and its fastest speed (`sliding`). From the lift's start on,

    slip(t) = median over the pad links touching the object at the lift's start of ‖∫ v_slide,link dt‖

the net displacement of the object over each pad (the median ignores one finger sliding over an object the
others hold). Integrating the speed instead gives the path the contacts slid (`path_mm`, reported beside it):
a contact that trembles back and forth in MuJoCo's soft constraints adds up there without the object moving
in the hand (docs/results.md, "The ground truth counts the net slide"). Logs without velocities (older
ones) fall back to the path. `slip_mm` is slip's value at the end of the run, `onset_s` the first time it
reaches `ONSET_MM`. The outcome: `dropped`
when the object does not hang in the hand at the end (risen less than half the lift height, or no
hand contact), else `slipped` when slip_mm ≥ `SLIPPED_MM`, else `held`. These thresholds are the
controller's own (`coorgrasp_rt.outcome`), so both sides name the same thing.

Of a drop, `carry` says whether any grip the controller allows could have prevented it: the least grip that
carries the weight (and a pull) at the simulated friction with the contacts the hand had (`min_grip`, an LP),
and, where the controller bounds its joints' torque (the LEAP's motors), whether any allocation of contact
forces within F_max carries it with every hand joint within that torque (`least_torque`, an LP on the contact
Jacobians at the logged joints). Beyond both is `SlipTruth.beyond_bound`: no controller within those limits
could have held it, however it shared the forces out.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from coorgrasp_rt.mpc.balance import cone_generators
from coorgrasp_rt.outcome import GRAVITY, SLIPPED_MM
from coorgrasp_rt.types import FloatArray

ONSET_MM = 1.0
"""Slip [mm] that counts as its onset. MuJoCo's soft contacts creep while the load comes on: a heavy object
that is held in the end may pass it (1.2–1.6 mm in `bench slip`), which then counts as an onset too."""
CARRY_FACETS = 32
"""Facets of the circumscribed cone in `min_grip` for the truth's carry test: its least grip is at most 0.5 %
below the true cone's, so a load it finds beyond the bound is beyond it for the true cone too."""


@dataclass(frozen=True)
class SlipTruth:
    """Ground truth of one run: outcome, the net slide at its end [mm], onset time [s] (loop time base, None: none),
    and the controller's answer to it: its first grip-force increase from one period before the onset on
    (`response_s`) and that delay in control periods (`latency_periods`, 0 when it came first)."""

    outcome: str | None  # None: the run never lifted
    slip_mm: float | None
    onset_s: float | None
    response_s: float | None = None
    latency_periods: float | None = None
    at_limit: bool = False  # no answer because the grip already was at its bound (F_max or the torque limit)
    required_grip_n: float | None = None  # of a drop: the least Σ f_n that carries the load at the true μ (`carry`)
    grip_bound_n: float | None = None  # of a drop: the controller's grip bound then (None: no slip control)
    required_torque_nm: float | None = None  # of a drop: the least max |τ_j| that carries it within F_max
    torque_limit_nm: float | None = None  # of a drop: the controller's joint torque bound τ_max (None: none)
    path_mm: float | None = None  # the path the contacts slid (median over the pads of ∫ speed): ≥ slip_mm

    @property
    def beyond_bound(self) -> bool:
        """No allocation within the controller's limits could have carried the load with the contacts it had:
        with a joint torque bound, none within F_max and τ_max (the torque LP); without one, none within its
        grip bound."""
        if self.required_torque_nm is not None and self.torque_limit_nm is not None:
            return self.required_torque_nm > self.torque_limit_nm
        return (
            self.required_grip_n is not None
            and self.grip_bound_n is not None
            and self.required_grip_n > self.grip_bound_n
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome,
            "slip_mm": self.slip_mm,
            "path_mm": self.path_mm,
            "onset_s": self.onset_s,
            "response_s": self.response_s,
            "latency_periods": self.latency_periods,
            "at_limit": self.at_limit,
            "required_grip_n": _finite_or_none(self.required_grip_n),
            "carriable": None if self.required_grip_n is None else math.isfinite(self.required_grip_n),
            "grip_bound_n": self.grip_bound_n,
            "required_torque_nm": _finite_or_none(self.required_torque_nm),
            "torque_limit_nm": self.torque_limit_nm,
            "beyond_bound": self.beyond_bound,
        }


def _finite_or_none(value: float | None) -> float | None:
    """JSON has no infinity: a load no grip carries (`carriable` false) is written as null."""
    return value if value is not None and math.isfinite(value) else None


def response(topics: dict[str, list[Any]], truth: SlipTruth, period: float) -> SlipTruth:
    """`truth` with the slip controller's first F_des increase after the onset (from `/controller/step`).

    An increase counts from one period before the onset on (the controller may see the load coming before
    the object moves); the latency is max(0, response − onset) in periods. A grip already at its bound at
    the onset (F_des ≥ 99 % of the limit) cannot answer: `at_limit`, whatever the bound allows later (a
    torque bound rises as the forces shift). None without onset or answer.
    """
    if truth.onset_s is None:
        return truth
    steps = topics.get("/controller/step", [])
    if not steps:
        return truth
    t0 = steps[0].time
    previous = None
    at_onset_seen = False
    for record in steps:
        slip = record.message.get("slip")
        if not slip:
            continue
        f_des = float(slip["f_des"])
        t = record.time - t0
        if previous is not None and f_des > previous + 1e-6 and t >= truth.onset_s - period - 1e-9:
            latency = max(0.0, t - truth.onset_s) / period
            return dataclasses.replace(truth, response_s=t, latency_periods=round(latency, 3))
        if not at_onset_seen and t >= truth.onset_s - 1e-9:
            at_onset_seen = True
            if f_des >= 0.99 * float(slip.get("limit", math.inf)):
                return dataclasses.replace(truth, at_limit=True)
        previous = f_des
    return truth


def min_grip(frames: Any, load: Any, mu: float, facets: int = CARRY_FACETS) -> float:
    """The least Σ f_n [N] of contact forces inside friction cones μ (frames m × 3 × 3, rows [n; d; e], world)
    whose net force on the object is `load` [N, world]; inf when none exists (the contacts face away from it),
    NaN when the solver fails otherwise.

    Each force is a non-negative combination of the K edges of its circumscribed K-gon cone (μ / cos(π/K)), so
    the value is a lower bound on the true cone's: min 1ᵀλ s.t. Σ λ_ik R_iᵀ v_k = load, λ ≥ 0, an LP of mK
    variables and three equalities (HiGHS through scipy: scoring runs it at most twice a drop, never in the loop).
    """
    frames = np.asarray(frames, dtype=float).reshape(-1, 3, 3)
    w = np.asarray(load, dtype=float)
    if len(frames) == 0:
        return 0.0 if not np.any(w) else math.inf
    _, net = _cone_columns(frames, mu, facets)
    return _lp_min(np.ones(net.shape[1]), A_eq=net, b_eq=w)


def _cone_columns(frames: FloatArray, mu: float, facets: int) -> tuple[FloatArray, FloatArray]:
    """The circumscribed cones' edges as LP columns (one weight λ_ik ≥ 0 per contact i and edge k, contact-
    major): each contact's force in its frame (3m × mK) and the net force on the object in the world (3 × mK)."""
    m = len(frames)
    edges = cone_generators(mu / math.cos(math.pi / facets), facets)  # the K-gon whose sides touch the μ circle
    forces = np.kron(np.eye(m), edges)  # block diagonal: contact i's weights make its own force
    net = np.einsum("mji,jk->imk", frames, edges).reshape(3, m * facets)
    return forces, net


def least_torque(
    frames: Any, hand_jacobian: Any, load: Any, mu: float, max_force: float, facets: int = CARRY_FACETS
) -> float:
    """The least max_j |τ_j| [N·m] of contact forces inside friction cones μ (circumscribed K-gons, as in
    `min_grip`) with Σ f_n ≤ `max_force` whose net force on the object is `load`; τ = Jᵀ f over the hand joints
    (`hand_jacobian`, 3m × n_hand, each contact's rows in its frame [n; d; e]). inf when no such forces exist,
    NaN when the solver fails otherwise.
    A lower bound on the true cones' (and the moment balance is left out): a value beyond τ_max is beyond it."""
    frames = np.asarray(frames, dtype=float).reshape(-1, 3, 3)
    J = np.asarray(hand_jacobian, dtype=float).reshape(3 * len(frames), -1)
    w = np.asarray(load, dtype=float)
    if len(frames) == 0:
        return 0.0 if not np.any(w) else math.inf
    forces, net = _cone_columns(frames, mu, facets)
    torque = J.T @ forces  # n_hand × mK
    ones = np.ones((J.shape[1], 1))
    # variables [λ (mK), t]: min t s.t. −t ≤ τ_j ≤ t, Σ f_n ≤ F_max, net force = load, λ ≥ 0
    A_ub = np.vstack([np.hstack([torque, -ones]), np.hstack([-torque, -ones]), np.append(forces[0::3].sum(0), 0.0)])
    b_ub = np.concatenate([np.zeros(2 * J.shape[1]), [max_force]])
    cost = np.zeros(net.shape[1] + 1)
    cost[-1] = 1.0
    return _lp_min(cost, A_ub=A_ub, b_ub=b_ub, A_eq=np.hstack([net, np.zeros((3, 1))]), b_eq=w)


LP_INFEASIBLE = 2
"""`scipy.optimize.linprog`'s status for a problem with no feasible point."""


def _lp_min(cost: Any, **constraints: Any) -> float:
    """min costᵀx over x ≥ 0 with HiGHS (dual simplex; its interior point where that ends in neither an optimum
    nor proof of infeasibility, as on the simulator's degenerate contact sets): the optimum, inf when the LP is
    infeasible (nothing carries the load), NaN when it still failed (unknown, never read as "beyond")."""
    from scipy.optimize import linprog  # ~0.5 s at first import: only scoring needs it

    result = linprog(cost, bounds=(0, None), method="highs-ds", **constraints)
    if result.status not in (0, LP_INFEASIBLE):
        result = linprog(cost, bounds=(0, None), method="highs-ipm", **constraints)
    if result.status == 0:
        return float(result.fun)
    return math.inf if result.status == LP_INFEASIBLE else math.nan


@dataclass(frozen=True)
class Carry:
    """What carrying a drop's load needed at one moment, beside the controller's bounds then (see `carry`)."""

    required_grip_n: float
    grip_bound_n: float | None
    required_torque_nm: float | None = None
    torque_limit_nm: float | None = None

    @property
    def tightness(self) -> float:
        """Need over bound: the torque's where the controller bounds it, else the grip's (the need alone: none)."""
        if self.required_torque_nm is not None and self.torque_limit_nm:
            return self.required_torque_nm / self.torque_limit_nm
        return self.required_grip_n / self.grip_bound_n if self.grip_bound_n else self.required_grip_n


def carry(topics: dict[str, list[Any]], lift_time: float) -> Carry | None:
    """What carrying the object's weight at the true friction needed with the contacts it had when the lift
    started, and its weight and a pull's force with those it had when the pull came on: the least grip
    (`min_grip`), and where the controller bounds its joints' torque (`torque_limit` in its slip steps), the
    least max joint torque within F_max (`least_torque`, Jacobians at the logged joints); beside them the
    controller's bounds then (its slip steps' `limit` and `torque_limit`; None without slip control). Of the
    moments, the one nearest its bound (or beyond it) is reported; None when nothing can be said."""
    config = topics["/run/config"][0].message if topics.get("/run/config") else {}
    scene = topics["/sim/scene"][0].message if topics.get("/sim/scene") else {}  # `sim serve`'s, over the wire
    obj = config.get("object") or scene.get("object") or {}
    if "mass" not in obj or "friction" not in obj:
        return None
    weight = np.array([0.0, 0.0, float(obj["mass"]) * GRAVITY])
    steps = topics.get("/controller/step", [])
    contacts = topics.get("/sim/contacts", [])
    t0 = steps[0].time if steps else 0.0
    moments = [(lift_time, weight)]
    pull = config.get("pull")
    if pull:  # in process: scheduled from the loop's start
        moments.append((t0 + float(pull["start_s"]), weight - np.asarray(pull["force_n"], dtype=float)))
    for applied in topics.get("/sim/pull", []):  # over the wire: when `sim serve` applied it
        moments.append((applied.time, weight - np.asarray(applied.message["force_n"], dtype=float)))
    slip_steps = [r for r in steps if r.message.get("slip")]
    mu = float(obj["friction"])
    bounded = any(r.message["slip"].get("torque_limit") is not None for r in slip_steps)
    kinematics = _hand_kinematics(config) if bounded else None  # the torque test's model, where it is needed
    checks: list[Carry] = []
    for time, load in moments:
        record = _last_before(contacts, time)
        touching = record.message["contacts"] if record is not None and record.time <= time + 1e-9 else []
        if not touching:  # nothing held it then (dropped before the pull): the other moment decides
            continue
        frames = [c["frame"] for c in touching]
        step = _last_before(slip_steps, time)
        slip = step.message["slip"] if step is not None and step.time <= time + 1e-9 else {}
        required = min_grip(frames, load, mu)
        if math.isnan(required):  # the LP failed: this moment tells nothing
            continue
        check = Carry(required, float(slip["limit"]) if slip else None)
        if slip.get("torque_limit") is not None and slip.get("max_force") is not None:
            jacobian = _hand_jacobian(kinematics, topics, time, touching)
            if jacobian is not None:
                needed = least_torque(frames, jacobian, load, mu, float(slip["max_force"]))
                if not math.isnan(needed):  # an LP that failed tells nothing: the grip test stands
                    check = dataclasses.replace(
                        check, required_torque_nm=needed, torque_limit_nm=float(slip["torque_limit"])
                    )
        checks.append(check)
    return max(checks, key=lambda check: check.tightness) if checks else None


def _hand_kinematics(config: dict[str, Any]) -> Any:
    """(RobotKinematics, hand joint mask) of the run's robot from `/run/config` (hand, joint names); None when
    the log does not name them or the model cannot be loaded (no Menagerie)."""
    names = config.get("joint_names")
    hand = config.get("hand")
    if not names or not hand:
        return None
    from coorgrasp_rt.kinematics import RobotKinematics  # mujoco: only a drop's scoring needs the model
    from robot_description.errors import ModelLoadError
    from robot_description.models import ARM_JOINTS, HANDS, hand_prefix, robot_model

    try:
        arm = "ur5e" if tuple(names[: len(ARM_JOINTS)]) == ARM_JOINTS else "floating"
        model = robot_model(hand, arm)
        kinematics = RobotKinematics(model, list(names), hand_prefix(hand) + HANDS[hand].palm_body)
    except (ModelLoadError, KeyError, ValueError):  # no model for this log: scored without the torque test
        return None
    return kinematics, np.array([name.startswith(hand_prefix(hand)) for name in names])


def _hand_jacobian(kinematics: Any, topics: dict[str, list[Any]], time: float, touching: list[dict]) -> Any:
    """The contacts' Jacobians (3m × n_hand, contact frames) at the joints logged last before `time`."""
    if kinematics is None:
        return None
    model, hand_mask = kinematics
    position: dict[str, float] = {}
    for topic in ("/arm/state", "/hand/state"):
        state = _last_before(topics.get(topic, []), time)
        if state is not None:
            position.update(zip(state.message["names"], state.message["position"], strict=True))
    if not all(name in position for name in model.joint_names):
        return None
    model.set_configuration(np.array([position[name] for name in model.joint_names]))
    links = [c["link"] for c in touching]
    J = model.contact_jacobians(links, [c["position"] for c in touching], [c["frame"] for c in touching])
    return J[:, hand_mask]


def slip_truth(topics: dict[str, list[Any]], pad_links: tuple[str, ...] | None = None) -> SlipTruth:
    """Ground truth from a run's channels (`/controller/step`, `/sim/grip`, `/sim/contacts`, `/sim/object`,
    `/run/config`, over the wire `/sim/scene` and `/sim/pull`); times are reported from the first control step,
    like the phase times."""
    steps = topics.get("/controller/step", [])
    grip = topics.get("/sim/grip", [])
    lift = next((r.time for r in steps if r.message["phase"] == "lift"), None)
    if not steps or not grip or lift is None:
        return SlipTruth(None, None, None)
    t0 = steps[0].time
    contacts = topics.get("/sim/contacts", [])
    at_lift = _last_before(contacts, lift)
    links = pad_links or tuple(grip[0].message["sliding"])
    touching = sorted({c["link"] for c in at_lift.message["contacts"]} & set(links)) if at_lift else []
    if not touching:
        return SlipTruth("dropped", None, None)
    reference = _last_before(grip, lift)
    assert reference is not None
    records = [r for r in grip if r.time >= reference.time]
    times = np.array([r.time for r in records])
    steps = np.diff(times, prepend=times[0])
    speeds = np.array([[r.message["sliding"].get(k, 0.0) for k in touching] for r in records])
    paths = np.median(_integral(speeds, steps), axis=1) * 1e3
    slips = paths
    if all("sliding_velocity" in r.message for r in records):
        zero = [0.0, 0.0, 0.0]
        velocities = np.array([[r.message["sliding_velocity"].get(k, zero) for k in touching] for r in records])
        slips = np.median(np.linalg.norm(_integral(velocities, steps), axis=2), axis=1) * 1e3
    onset = next((float(t) for t, s in zip(times, slips, strict=True) if s >= ONSET_MM), None)
    outcome = _outcome(topics, float(slips[-1]))
    needs = carry(topics, lift) if outcome == "dropped" else None  # what a drop needs explained
    return SlipTruth(
        outcome=outcome,
        slip_mm=float(slips[-1]),
        path_mm=float(paths[-1]),
        onset_s=None if onset is None else onset - t0,
        required_grip_n=None if needs is None else needs.required_grip_n,
        grip_bound_n=None if needs is None else needs.grip_bound_n,
        required_torque_nm=None if needs is None else needs.required_torque_nm,
        torque_limit_nm=None if needs is None else needs.torque_limit_nm,
    )


def _integral(samples: FloatArray, steps: FloatArray) -> FloatArray:
    """Running trapezoidal integral over the first axis of `samples` (time × ...), `steps` the times between them."""
    previous = np.concatenate([samples[:1], samples[:-1]])
    shape = (-1,) + (1,) * (samples.ndim - 1)
    return np.cumsum(0.5 * (samples + previous) * steps.reshape(shape), axis=0)


def _last_before(records: list[Any], time: float) -> Any:
    before = [r for r in records if r.time <= time + 1e-9]
    return before[-1] if before else (records[0] if records else None)


def _outcome(topics: dict[str, list[Any]], slip_mm: float) -> str:
    objects = topics.get("/sim/object", [])
    config = topics["/run/config"][0].message if topics.get("/run/config") else {}
    lift_height = float(config.get("lift_height_m", 0.1))
    rise = objects[-1].message["position"][2] - objects[0].message["position"][2] if objects else 0.0
    final_contacts = topics.get("/sim/contacts", [])
    touching = bool(final_contacts and final_contacts[-1].message["contacts"])
    if (lift_height >= 0.01 and rise < 0.5 * lift_height) or not touching:
        return "dropped"
    return "slipped" if slip_mm >= SLIPPED_MM else "held"
