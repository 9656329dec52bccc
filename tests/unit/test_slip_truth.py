"""The simulator-side scoring of slip control: the least grip that carries a load, and the latency's rules."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from tools.logs.slip_truth import SlipTruth, carry, least_torque, min_grip, response, slip_truth

# rows [n; d; e]: normals ±x into the object, d = +z (up) at both
LEFT = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
RIGHT = [[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]


def tilted(angle: float, side: float) -> list[list[float]]:
    """A contact whose normal points into the object and `angle` rad downward (fingertip above a sphere's equator)."""
    n = np.array([side * math.cos(angle), 0.0, -math.sin(angle)])
    d = np.array([side * math.sin(angle), 0.0, math.cos(angle)])
    return [n.tolist(), d.tolist(), np.cross(n, d).tolist()]


def test_two_opposed_pads_need_the_load_over_mu() -> None:
    # each pad carries L/2 up in its cone: f_n ≥ L / (2 μ) each, L / μ in all, whatever the facet count
    for facets in (8, 16, 32):
        assert min_grip([LEFT, RIGHT], [0.0, 0.0, 3.0], 0.4, facets) == pytest.approx(3.0 / 0.4, rel=1e-6)


def test_a_normal_that_bears_the_load_needs_no_friction() -> None:
    under = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # a palm under the object, pushing up
    assert min_grip([under], [0.0, 0.0, 2.0], 0.3) == pytest.approx(2.0, rel=1e-6)


def test_contacts_that_face_away_from_the_load_cannot_carry_it() -> None:
    assert min_grip([LEFT], [-1.0, 0.0, 0.0], 0.5) == math.inf  # one pad pushing +x cannot pull the object to −x
    assert min_grip([LEFT, RIGHT], [0.0, 0.0, 0.0], 0.5) == pytest.approx(0.0, abs=1e-9)
    assert min_grip(np.zeros((0, 3, 3)), [0.0, 0.0, 1.0], 0.5) == math.inf


def test_pads_leaning_over_the_load_need_more_than_the_plain_cone() -> None:
    # normals tilted down by α: each pad's force in the x–z plane, f = f_n n + f_t d with |f_t| ≤ μ f_n. The
    # horizontal parts cancel by symmetry; the vertical part of each is f_t cos α − f_n sin α, at most
    # f_n (μ cos α − sin α): L = 2 f_n (μ cos α − sin α), so Σ f_n = L / (μ cos α − sin α)
    mu, alpha, load = 0.5, math.radians(10.0), 2.0
    expected = load / (mu * math.cos(alpha) - math.sin(alpha))
    got = min_grip([tilted(alpha, 1.0), tilted(alpha, -1.0)], [0.0, 0.0, load], mu, facets=64)
    assert got == pytest.approx(expected, rel=2e-3)  # the circumscribed 64-gon: at most 0.12 % below
    assert got <= expected * (1 + 1e-9)
    # tilted beyond the cone's half-angle (tan α > μ) nothing carries it
    steep = math.atan(mu) + 0.05
    assert min_grip([tilted(steep, 1.0), tilted(steep, -1.0)], [0.0, 0.0, load], mu) == math.inf


def record(time: float, message: dict) -> SimpleNamespace:
    return SimpleNamespace(time=time, message=message)


def steps(f_des: list[float], limit: list[float], period: float = 0.1) -> dict[str, list]:
    return {
        "/controller/step": [
            record(i * period, {"phase": "lift", "slip": {"f_des": f, "limit": b}})
            for i, (f, b) in enumerate(zip(f_des, limit, strict=True))
        ]
    }


def test_latency_counts_from_one_period_before_the_onset() -> None:
    truth = SlipTruth("held", 2.0, onset_s=0.3)
    answered = response(steps([8, 8, 8, 8, 8, 9, 9], [20] * 7), truth, 0.1)
    assert answered.latency_periods == pytest.approx(2.0) and not answered.at_limit
    early = response(steps([8, 8, 9, 9, 9], [20] * 5), truth, 0.1)  # rose at 0.2 s: one period before
    assert early.latency_periods == pytest.approx(0.0)
    unanswered = response(steps([8] * 6, [20] * 6), truth, 0.1)
    assert unanswered.latency_periods is None and not unanswered.at_limit


def test_a_grip_at_its_bound_at_the_onset_cannot_answer_even_if_the_bound_rises_later() -> None:
    truth = SlipTruth("held", 2.0, onset_s=0.3)
    capped = response(steps([8, 20, 20, 20, 20, 21], [20, 20, 20, 20, 20, 22]), truth, 0.1)
    assert capped.at_limit and capped.latency_periods is None


def contacts_message(frames: list) -> dict:
    return {"contacts": [{"link": f"pad{i}", "frame": f, "force": [1.0, 0.0, 0.0]} for i, f in enumerate(frames)]}


def test_carry_compares_the_least_grip_at_the_true_friction_with_the_bound() -> None:
    config = {"object": {"mass": 0.4, "friction": 0.4}, "pull": {"force_n": [0.0, 0.0, -2.0], "start_s": 0.5}}
    topics = {
        "/run/config": [record(0.0, config)],
        "/sim/contacts": [record(0.0, contacts_message([LEFT, RIGHT]))],
        "/controller/step": [record(t, {"phase": "lift", "slip": {"f_des": 9.0, "limit": 18.0}}) for t in (0.1, 0.6)],
    }
    needs = carry(topics, lift_time=0.1)
    required, bound = needs.required_grip_n, needs.grip_bound_n
    assert needs.required_torque_nm is None  # no torque bound logged: the grip bound decides
    # the pull's moment is the tighter: (0.4 · 9.81 + 2) N / 0.4 = 14.81 N of grip, against the bound of 18 N
    assert required == pytest.approx((0.4 * 9.81 + 2.0) / 0.4, rel=1e-6) and bound == pytest.approx(18.0)
    assert not SlipTruth("held", 0.0, None, required_grip_n=required, grip_bound_n=bound).beyond_bound
    assert SlipTruth("dropped", 9.0, None, required_grip_n=19.0, grip_bound_n=18.0).beyond_bound
    frozen = {**topics, "/controller/step": [record(0.1, {"phase": "lift"})]}  # no slip control: no bound
    assert carry(frozen, lift_time=0.1).grip_bound_n is None


def two_pad_jacobian(normal_lever: float, shear_lever: float) -> np.ndarray:
    """τ = Jᵀ f for LEFT and RIGHT: joints 0, 1 take each pad's f_n × `normal_lever`, 2, 3 its f_d × `shear_lever`."""
    J = np.zeros((6, 4))
    J[0, 0] = J[3, 1] = normal_lever
    J[1, 2] = J[4, 3] = shear_lever
    return J


@pytest.mark.parametrize(("normal_lever", "shear_lever"), [(0.05, 0.01), (0.05, 0.2)])
def test_least_torque_of_two_opposed_pads(normal_lever: float, shear_lever: float) -> None:
    """Carrying W = 4 N up between two pads at μ 0.5: each pad needs f_d = W/2 and f_n ≥ W/(2μ), so the least
    max torque is max(a W/(2μ), b W/2) (the circumscribed cone is at most 0.5 % wider)."""
    J, load = two_pad_jacobian(normal_lever, shear_lever), [0.0, 0.0, 4.0]
    expected = max(normal_lever * 4.0 / (2 * 0.5), shear_lever * 4.0 / 2)
    least = least_torque([LEFT, RIGHT], J, load, 0.5, max_force=100.0)
    assert least == pytest.approx(expected, rel=0.006) and least <= expected + 1e-9
    # F_max below the least grip (W/μ = 8 N, 0.5 % less for the circumscribed cone): nothing carries it
    assert least_torque([LEFT, RIGHT], J, load, 0.5, max_force=7.5) == math.inf
    assert least_torque([LEFT, RIGHT], J, [0.0, 0.0, 0.0], 0.5, max_force=100.0) == pytest.approx(0.0, abs=1e-9)


def test_an_lp_that_fails_is_unknown_not_beyond(monkeypatch) -> None:
    """Infeasible (HiGHS status 2) is inf: nothing carries the load; any other failure, after the interior
    point's try as well, is NaN, which `carry` never reads as beyond the bound."""
    import scipy.optimize

    tried = []

    def failing(cost, bounds, method, **_):
        tried.append(method)
        return SimpleNamespace(status=4, fun=None)  # numerical difficulties

    monkeypatch.setattr(scipy.optimize, "linprog", failing)
    assert math.isnan(min_grip([LEFT, RIGHT], [0.0, 0.0, 4.0], 0.5))
    assert tried == ["highs-ds", "highs-ipm"]
    monkeypatch.setattr(scipy.optimize, "linprog", lambda *a, **k: SimpleNamespace(status=2, fun=None))
    assert min_grip([LEFT, RIGHT], [0.0, 0.0, 4.0], 0.5) == math.inf


def test_a_drop_beyond_the_motors_torque_is_beyond_the_bound() -> None:
    """With a torque bound, the torque LP decides, whatever the grip bound says."""
    within_grip = SlipTruth("dropped", 9.0, None, 15.0, 18.0, required_torque_nm=0.95, torque_limit_nm=0.90)
    assert within_grip.beyond_bound
    beyond_grip = SlipTruth("dropped", 9.0, None, 19.0, 18.0, required_torque_nm=0.85, torque_limit_nm=0.90)
    assert not beyond_grip.beyond_bound  # the controller's own allocation was the limit, not the motors
    out = SlipTruth("dropped", 9.0, None, 15.0, 18.0, required_torque_nm=math.inf, torque_limit_nm=0.9).to_json()
    assert out["required_torque_nm"] is None and out["beyond_bound"] is True


def test_a_drop_no_grip_carries_is_written_as_strict_json() -> None:
    """min_grip is inf for contacts facing away from the load; JSON has no infinity (the study's records are
    written with allow_nan=False), so it goes out as null with `carriable` false."""
    never = SlipTruth("dropped", 30.0, 1.0, required_grip_n=math.inf, grip_bound_n=18.0)
    out = never.to_json()
    assert json.loads(json.dumps(out, allow_nan=False)) == out
    assert out["required_grip_n"] is None and out["carriable"] is False and out["beyond_bound"] is True
    frozen = SlipTruth("dropped", 30.0, 1.0, required_grip_n=math.inf).to_json()  # no slip control: no bound
    assert frozen["carriable"] is False and frozen["beyond_bound"] is False
    scored = SlipTruth("dropped", 30.0, 1.0, required_grip_n=12.5, grip_bound_n=18.0).to_json()
    assert scored["required_grip_n"] == 12.5 and scored["carriable"] is True and scored["beyond_bound"] is False
    assert SlipTruth("held", 1.0, None).to_json()["carriable"] is None  # not a drop: not scored


def test_carry_over_the_wire_reads_the_scene_and_the_pull_as_sim_serve_logged_them() -> None:
    """`dryrun --wire`: the deploy's config has no object; `sim serve` logs `/sim/scene` and each `/sim/pull`."""
    slip_steps = [record(t, {"phase": "lift", "slip": {"f_des": 9.0, "limit": 18.0}}) for t in (10.1, 10.6)]
    topics = {
        "/run/config": [record(10.0, {"method": "coorgrasp"})],
        "/sim/scene": [record(9.0, {"object": {"kind": "box", "mass": 0.4, "friction": 0.4}})],
        "/sim/pull": [record(10.5, {"force_n": [0.0, 0.0, -2.0], "duration_s": 0.5})],
        "/sim/contacts": [record(10.0, contacts_message([LEFT, RIGHT]))],
        "/controller/step": slip_steps,
    }
    needs = carry(topics, lift_time=10.1)
    required, bound = needs.required_grip_n, needs.grip_bound_n
    assert required == pytest.approx((0.4 * 9.81 + 2.0) / 0.4, rel=1e-6) and bound == pytest.approx(18.0)
    gone = {**topics, "/sim/contacts": [*topics["/sim/contacts"], record(10.4, {"contacts": []})]}
    # dropped before the tug: only the lift's moment is scored, with the weight alone
    assert carry(gone, lift_time=10.1).required_grip_n == pytest.approx(0.4 * 9.81 / 0.4, rel=1e-6)


def grip_log(velocities: list[list[float]], with_vectors: bool = True, period: float = 0.005) -> dict[str, list]:
    """A lifted object over two pads: the pad "a" with the given velocities [m/s] (pad frame), "b" the same."""
    grip = []
    for i, v in enumerate(velocities):
        message: dict = {"sliding": {"a": float(np.linalg.norm(v)), "b": float(np.linalg.norm(v))}}
        if with_vectors:
            message["sliding_velocity"] = {"a": v, "b": v}
        grip.append(record(i * period, message))
    touching = {"contacts": [{"link": "a"}, {"link": "b"}]}
    return {
        "/controller/step": [record(0.0, {"phase": "lift"})],
        "/sim/grip": grip,
        "/sim/contacts": [record(0.0, touching), record(len(velocities) * period, touching)],
        "/sim/object": [record(0.0, {"position": [0, 0, 0]}), record(1.0, {"position": [0, 0, 0.1]})],
        "/run/config": [record(0.0, {"lift_height_m": 0.1})],
    }


def test_slip_is_the_net_slide_over_the_pads_not_the_path_a_trembling_contact_runs() -> None:
    # 1 s at ±20 mm/s along the pad, flipping every sample: 20 mm of path, the object where it was
    tremble = [[0.02 * (-1) ** i, 0.0, 0.0] for i in range(201)]
    truth = slip_truth(grip_log(tremble))
    assert truth.path_mm == pytest.approx(20.0, rel=0.02)
    assert truth.slip_mm == pytest.approx(0.0, abs=0.1)
    assert truth.outcome == "held" and truth.onset_s is None
    # a steady slide of 10 mm/s for 1 s: path and slide agree, and the onset is where it passed 1 mm
    steady = slip_truth(grip_log([[0.0, 0.006, 0.008]] * 201))
    assert steady.slip_mm == pytest.approx(10.0, rel=1e-6) and steady.path_mm == pytest.approx(10.0, rel=1e-6)
    assert steady.outcome == "slipped" and steady.onset_s == pytest.approx(0.1, abs=0.006)
    # logs without velocities are scored by the path, as they were
    old = slip_truth(grip_log(tremble, with_vectors=False))
    assert old.slip_mm == pytest.approx(20.0, rel=0.02) and old.outcome == "slipped"
