"""Slip detection, the grip governor and the outcome estimator on synthetic contact sequences."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from coorgrasp_rt.coorgrasp import MpcConfig
from coorgrasp_rt.kinematics import RobotKinematics
from coorgrasp_rt.outcome import GRAVITY, SLIPPED_MM, OutcomeEstimator
from coorgrasp_rt.slip import (
    GripGovernor,
    NoiseFloor,
    SlipConfig,
    SlipDetector,
    SlipSignal,
    net_force,
    xc330_torque_limit,
)
from coorgrasp_rt.types import ArmState, ContactState, HandState, Observation, Phase

# Two opposed fingertips, rows [n; d; e]: normals ±x into the object, d = +z (up) at both.
LEFT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
RIGHT = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
FRAMES = np.array([LEFT, RIGHT])


def grip(normal: float, load: float) -> np.ndarray:
    """Forces [f_n, f_d, f_e] of the two contacts squeezing with `normal` each and carrying `load` up."""
    return np.array([[normal, load / 2, 0.0], [normal, load / 2, 0.0]])


def test_net_force_is_the_carried_load() -> None:
    assert net_force(FRAMES, grip(4.0, 3.0)) == pytest.approx([0.0, 0.0, 3.0])
    assert net_force(np.zeros((0, 3, 3)), np.zeros((0, 3))) == pytest.approx(np.zeros(3))


def test_xc330_torque_at_the_leap_current_limit() -> None:
    assert xc330_torque_limit(350) == pytest.approx(0.93 / 1.80 * 0.35)  # ≈ 0.18 N·m
    assert xc330_torque_limit(1750) == pytest.approx(0.904, abs=1e-3)


def test_ratio_and_demand_follow_the_load() -> None:
    cfg = SlipConfig(mu=0.3, margin=0.8, lead_s=0.1, rate_window=0.1)
    detector = SlipDetector(cfg, period=0.1)
    steady = detector.update(0.0, ("l", "r"), FRAMES, grip(4.0, 1.0))
    assert steady.ratio == pytest.approx(1.0 / 8.0)
    assert steady.demand == pytest.approx(1.0 / (0.8 * 0.3))
    assert not steady.incipient
    # the load rises 1 N per period: predicted one lead (0.1 s) ahead, L⁺ = 2 + 10 · 0.1 = 3 N
    rising = detector.update(0.1, ("l", "r"), FRAMES, grip(4.0, 2.0))
    assert rising.load_rate == pytest.approx(10.0)
    assert rising.predicted_ratio == pytest.approx(3.0 / 8.0)
    assert rising.demand == pytest.approx(3.0 / 0.24)
    assert rising.incipient


def test_incipient_threshold_is_kappa_mu() -> None:
    cfg = SlipConfig(mu=0.3, margin=0.8)
    below = SlipDetector(cfg, 0.1).update(0.0, ("l", "r"), FRAMES, grip(5.0, 0.23 * 10))
    above = SlipDetector(cfg, 0.1).update(0.0, ("l", "r"), FRAMES, grip(5.0, 0.25 * 10))
    assert not below.incipient and above.incipient


def test_a_carrying_contact_lost_is_slip_and_lowers_mu() -> None:
    cfg = SlipConfig(mu=0.3, margin=0.8)
    detector = SlipDetector(cfg, 0.1)
    detector.update(0.0, ("l", "r"), FRAMES, grip(5.0, 1.6))  # ρ = 0.16, carried
    signal = detector.update(0.1, ("l",), FRAMES[:1], np.array([[5.0, 0.8, 0.0]]))
    assert signal.slipping is not None and "r" in signal.slipping
    assert detector.mu == pytest.approx(0.16)  # the grasp let go at ρ = 0.16: the demand becomes Σ f_n / κ
    # never below μ̂ / 2, however low the ratio was
    low = SlipDetector(cfg, 0.1)
    low.update(0.0, ("l", "r"), FRAMES, grip(5.0, 0.5))
    low.update(0.1, ("l",), FRAMES[:1], np.array([[5.0, 0.25, 0.0]]))
    assert low.mu == pytest.approx(0.15)


def test_a_load_that_falls_while_lifting_is_slip() -> None:
    detector = SlipDetector(SlipConfig(mu=0.3, margin=0.8), 0.1)
    for k, load in enumerate((1.0, 2.0, 2.0, 1.4)):  # the hand slides up: the load falls 30 % below its peak
        signal = detector.update(0.1 * k, ("l", "r"), FRAMES, grip(5.0, load), lifting=True)
    assert signal.slipping is not None and "load fell" in signal.slipping
    assert detector.mu == pytest.approx(0.2)  # ρ at the peak load
    # the same fall in the hold (arm at rest) is a load change, not slip
    still = SlipDetector(SlipConfig(mu=0.3, margin=0.8), 0.1)
    for k, load in enumerate((1.0, 2.0, 2.0, 1.4)):
        quiet = still.update(0.1 * k, ("l", "r"), FRAMES, grip(5.0, load), lifting=False)
    assert quiet.slipping is None and still.mu == pytest.approx(0.3)


def test_noise_floor_measures_white_noise_and_not_smooth_signals() -> None:
    rng = np.random.default_rng(3)
    floor = NoiseFloor(window=10.0, period=0.01)
    for k in range(1000):  # a ramp on one axis, constants on the others, white noise σ = 0.4 on all
        sigma = floor.update(np.array([0.02 * k, 5.0, 1.0]) + rng.normal(0.0, 0.4, 3))
    assert sigma == pytest.approx(0.4, rel=0.1)
    smooth = NoiseFloor(window=1.0, period=0.01)
    for k in range(100):  # a lift's load coming on: a ramp and a slow swing, no noise
        sigma = smooth.update(np.array([0.02 * k, 2.0 * np.sin(0.05 * k), 0.0]))
    assert sigma < 1e-3
    stepped = NoiseFloor(window=1.0, period=0.01)
    for k in range(100):  # one step (a slip) in an otherwise quiet signal does not read as noise
        sigma = stepped.update(np.array([0.0 if k < 50 else 3.0]))
    assert sigma == 0.0
    assert NoiseFloor(1.0, 0.1).update(1.0) == 0.0  # too few samples yet


def test_the_noise_floors_median_is_numpys_to_the_last_bit() -> None:
    """The floors' sort-based median returns np.median's float (odd and even counts, ties, NaN)."""
    from coorgrasp_rt.slip import _median

    rng = np.random.default_rng(11)
    for trial in range(2000):
        values = np.abs(rng.normal(size=(int(rng.integers(1, 40)), int(rng.integers(1, 4))))) * 10 ** rng.uniform(-3, 3)
        if trial % 5 == 0:
            values = np.round(values, 1)  # ties
        assert _median(values) == np.median(values)
    assert np.isnan(_median(np.array([[1.0, np.nan], [2.0, 3.0]])))


def noisy_lift(cfg: SlipConfig, seed: int, load: float, normal: float, sigma: float, steps: int = 100):
    """A detector primed for 2 s, then `steps` lift steps at 10 Hz on readings with white noise σ per axis."""
    rng = np.random.default_rng(seed)
    detector = SlipDetector(cfg, period=0.1)
    for _ in range(20):
        detector.prime(("l", "r"), FRAMES, grip(normal, load) + rng.normal(0.0, sigma, (2, 3)))
    readings = [grip(normal, load) + rng.normal(0.0, sigma, (2, 3)) for _ in range(steps)]
    return [detector.update(0.1 * k, ("l", "r"), FRAMES, f, lifting=True) for k, f in enumerate(readings)]


def test_sensing_noise_alone_is_not_slip() -> None:
    # Table IV's noise at 0.2 on two 5 N contacts (σ 1 N per axis) carrying 1 N: ρ = 0.1, far inside κ μ̂ = 0.24
    calm = noisy_lift(SlipConfig(), seed=1, load=1.0, normal=5.0, sigma=1.0)
    assert not any(s.incipient or s.slipping for s in calm)
    assert max(s.demand for s in calm) < 10.0  # never asks for more than the grip it has
    assert np.median([s.noise for s in calm]) == pytest.approx(np.sqrt(2.0), rel=0.25)  # two contacts' noise
    # the same readings taken as exact look like slip again and again
    exact = noisy_lift(SlipConfig(noise_sigmas=0.0), seed=1, load=1.0, normal=5.0, sigma=1.0)
    assert sum(s.incipient or s.slipping is not None for s in exact) > 10


def test_a_load_beyond_the_cone_is_still_seen_through_noise() -> None:
    # 5 N on 10 N of grip (ρ = 0.5, twice κ μ̂ = 0.24) under σ 0.2 N per axis: incipient at every step
    loaded = noisy_lift(SlipConfig(), seed=2, load=5.0, normal=5.0, sigma=0.2, steps=20)
    assert all(s.incipient for s in loaded)
    assert min(s.demand for s in loaded) > 10.0  # and always asks for more grip than the 10 N it has


def test_a_contact_flickering_in_noise_is_not_slip() -> None:
    rng = np.random.default_rng(4)
    detector = SlipDetector(SlipConfig(mu=0.3, margin=0.8), 0.1)
    weak = np.array([[5.0, 0.8, 0.0], [0.4, 0.0, 0.0]])  # the right contact barely touches
    sigma = 0.5 * np.linalg.norm(weak, axis=1, keepdims=True) * np.ones((2, 3))  # Table IV's noise at 0.5
    for _ in range(20):
        detector.prime(("l", "r"), FRAMES, weak + rng.normal(0.0, sigma))
    detector.update(0.0, ("l", "r"), FRAMES, weak)
    gone = detector.update(0.1, ("l",), FRAMES[:1], weak[:1])
    assert gone.slipping is None and detector.mu == pytest.approx(0.3)


def _signal(time: float, demand: float, normal_sum: float = 8.0) -> SlipSignal:
    return SlipSignal(time, 2, normal_sum, 1.0, 0.0, 0.1, 0.1, demand, 0.3, demand > normal_sum)


def test_governor_rises_at_its_rate_up_to_f_max() -> None:
    cfg = SlipConfig(max_force=12.0, rise_rate=20.0, fall_rate=4.0, steady_s=0.3)
    governor = GripGovernor(cfg, base_force=8.0, period=0.1)
    assert not governor.engaged
    forces = [governor.update(_signal(0.1 * k, demand=30.0)) for k in range(1, 5)]
    assert forces == pytest.approx([10.0, 12.0, 12.0, 12.0])  # 2 N per 0.1 s, capped at F_max
    assert governor.engaged and governor.first_increase == pytest.approx(0.1)


def test_governor_keeps_the_joint_torques_in_bounds() -> None:
    cfg = SlipConfig(max_force=30.0, rise_rate=1000.0, joint_torque_limit=0.5)
    governor = GripGovernor(cfg, base_force=8.0, period=0.1)
    # the most loaded joint carries 0.4 N·m at Σ f_n = 8 N: torque scales with force, so F ≤ 8 · 0.5 / 0.4
    assert governor.update(_signal(0.1, demand=30.0), max_joint_torque=0.4) == pytest.approx(10.0)


def test_governor_obeys_a_torque_bound_that_falls_below_the_grip_at_once() -> None:
    """The load moving onto a joint lowers the bound under F_des: the grip comes down to it that step, not
    after the calm wait (the motor would saturate meanwhile), and rises again once the bound does."""
    cfg = SlipConfig(max_force=30.0, rise_rate=1000.0, fall_rate=4.0, steady_s=0.3, joint_torque_limit=0.5)
    governor = GripGovernor(cfg, base_force=8.0, period=0.1)
    assert governor.update(_signal(0.1, demand=30.0), max_joint_torque=0.25) == pytest.approx(16.0)
    # Σ f_n = 10 N loads a joint with 0.4 N·m: the bound is 10 · 0.5 / 0.4 = 12.5 N
    assert governor.update(_signal(0.2, demand=30.0, normal_sum=10.0), max_joint_torque=0.4) == pytest.approx(12.5)
    assert governor.update(_signal(0.3, demand=30.0), max_joint_torque=0.25) == pytest.approx(16.0)
    # never below the lift's grip, whatever the bound
    assert governor.update(_signal(0.4, demand=30.0), max_joint_torque=1.0) == pytest.approx(8.0)


def test_governor_comes_down_only_once_steady_and_never_below_the_base() -> None:
    cfg = SlipConfig(max_force=20.0, rise_rate=100.0, fall_rate=4.0, steady_s=0.3)
    governor = GripGovernor(cfg, base_force=8.0, period=0.1)
    governor.update(_signal(0.0, demand=12.0))
    assert governor.f_des == pytest.approx(12.0)
    calm = [governor.update(_signal(0.1 * k, demand=5.0)) for k in range(1, 8)]
    # calm since 0.1 s: held until 0.4 s, then down at 0.4 N per step, floored at the base 8 N
    assert calm[:3] == pytest.approx([12.0, 12.0, 12.0])
    assert calm[3:] == pytest.approx([11.6, 11.2, 10.8, 10.4])
    for k in range(8, 40):
        governor.update(_signal(0.1 * k, demand=5.0))
    assert governor.f_des == pytest.approx(8.0) and not governor.engaged


def test_mpc_config_slip_fields_are_validated() -> None:
    assert MpcConfig().slip_control is True
    assert MpcConfig(final_force=8.0).slip_config().max_force == pytest.approx(20.0)
    for bad in ({"slip_control": "no"}, {"slip_max_force": -1.0}, {"slip_margin": 1.5}, {"joint_torque_limit": 0.0}):
        with pytest.raises(ValueError):
            MpcConfig(**bad)


# -- the outcome estimator on a toy robot: a palm on a vertical slide, two fingertips on it ------------------
TOY = """
<mujoco>
  <worldbody>
    <body name="palm">
      <joint name="lift" type="slide" axis="0 0 1"/>
      <geom type="box" size="0.02 0.02 0.01"/>
      <body name="left" pos="-0.03 0 -0.05">
        <joint name="l" type="slide" axis="1 0 0"/>
        <geom type="box" size="0.005 0.01 0.01"/>
      </body>
      <body name="right" pos="0.03 0 -0.05">
        <joint name="r" type="slide" axis="-1 0 0"/>
        <geom type="box" size="0.005 0.01 0.01"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
DT = 0.01
FALL_MU = 0.4  # the friction the synthetic falls slide at


@pytest.fixture()
def estimator() -> OutcomeEstimator:
    kinematics = RobotKinematics(mujoco.MjModel.from_xml_string(TOY), ("lift", "l", "r"), "palm")
    return OutcomeEstimator(kinematics, np.array([1, 2]), DT, sensing_lag_s=0.0)


def feed(
    est: OutcomeEstimator,
    t: float,
    phase: Phase,
    z: float,
    load: float,
    normal: float = 4.0,
    noise=None,
    lateral: float = 0.0,
) -> None:
    """One step: the palm at height z, fingers pressed 0.01 rad into the object, contacts carrying `load` up
    and `lateral` along +y (`noise`: a generator and σ [N] of white noise on each force axis)."""
    positions = ([-0.025, 0.0, z - 0.05], [0.025, 0.0, z - 0.05])
    forces = grip(normal, load) + np.array([[0.0, 0.0, -lateral / 2], [0.0, 0.0, lateral / 2]])  # e = ∓y
    if noise is not None:
        forces = forces + noise[0].normal(0.0, noise[1], forces.shape)
    links = ("left", "right") if normal > 0 else ()
    contacts = tuple(ContactState(t, k, positions[i], FRAMES[i], forces[i]) for i, k in enumerate(links))
    hand = HandState(t, ("l", "r"), [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    arm = ArmState(t, ("lift",), [z], [0.0], [0.0])
    est.update(phase, Observation(t, arm, hand, contacts), np.array([z, 0.01, 0.01]))


def lift_and_hold(
    est: OutcomeEstimator,
    weight: float,
    slide_mm: float = 0.0,
    fall: tuple = (),
    noise: float = 0.0,
    grip_follows: bool = True,
    lateral: float = 0.0,
) -> None:
    """Load builds with the palm at rest (stick), or with it rising `slide_mm` first (fingers sliding along
    the resting object); then a 5 cm lift and a 0.5 s hold, with (start, steps, share) bursts of lighter load:
    the grip loosening until the contacts slide at μ = 0.4 (`grip_follows`: Σ f_n = share·W / μ; it held the
    weight at ρ = 1/8), or, with the grip unchanged, something else bearing part of the weight (they stick);
    `lateral` [N]: a sideways load on the hand during the bursts."""
    t, z = 0.0, 0.0
    rng = (np.random.default_rng(5), noise) if noise else None
    for k in range(10):  # sliding: the palm rises, the load stays at half the weight
        z = slide_mm * 1e-3 * k / 9
        feed(est, t, Phase.LIFT, z, 0.5 * weight if slide_mm else 0.0, noise=rng)
        t += DT
    for k in range(10):  # the load builds to the weight with the palm at rest
        feed(est, t, Phase.LIFT, z, weight * (k + 1) / 10, noise=rng)
        t += DT
    for _ in range(50):  # lifted and carried
        z += 0.001
        feed(est, t, Phase.LIFT, z, weight, noise=rng)
        t += DT
    bursts = {start + i: share for start, steps, share in fall for i in range(steps)}
    for k in range(50):
        share = bursts.get(k, 1.0)
        burst = k in bursts
        normal = share * weight / (2 * FALL_MU) if burst and grip_follows else 4.0
        feed(est, t, Phase.HOLD, z, weight * share, normal=normal, noise=rng, lateral=lateral if burst else 0.0)
        t += DT


def test_a_clean_lift_is_held(estimator: OutcomeEstimator) -> None:
    lift_and_hold(estimator, weight=1.0)
    outcome = estimator.outcome()
    assert outcome is not None and outcome.outcome == "held"
    assert outcome.slip_mm == pytest.approx(0.0, abs=1e-6)


def test_fingers_rising_before_lift_off_slid(estimator: OutcomeEstimator) -> None:
    lift_and_hold(estimator, weight=1.0, slide_mm=6.0)
    outcome = estimator.outcome()
    assert outcome is not None and outcome.outcome == "slipped"
    assert outcome.evidence["slip_lift_mm"] == pytest.approx(6.0, abs=0.05)


def test_a_hold_below_the_weight_lets_the_object_fall(estimator: OutcomeEstimator) -> None:
    # 10 steps (0.1 s) at half the weight: from rest, a = g/2, so ½ a t² ≈ 24.5 mm (discrete sum below)
    lift_and_hold(estimator, weight=1.0, fall=((20, 10, 0.5),))
    outcome = estimator.outcome()
    expected = sum(0.5 * GRAVITY * DT * (i + 1) * DT for i in range(10)) * 1e3
    assert outcome is not None and outcome.outcome == "slipped" and outcome.slip_mm > SLIPPED_MM
    assert outcome.evidence["slip_fall_mm"] == pytest.approx(expected, rel=1e-6)
    # within the ±15 % deadband the hand counts as holding the weight
    quiet = OutcomeEstimator(estimator.kinematics, np.array([1, 2]), DT, sensing_lag_s=0.0)
    lift_and_hold(quiet, weight=1.0, fall=((20, 10, 0.9),))
    assert quiet.outcome().evidence["slip_fall_mm"] == 0.0


def test_a_lighter_load_on_a_steady_grip_is_not_a_fall(estimator: OutcomeEstimator) -> None:
    # an upward tug: the load halves, then reverses (the hand holds the object down), Σ f_n unchanged — the
    # contacts stick, so the object moves with the hand (an object falling drags them at their friction limit)
    lift_and_hold(estimator, weight=1.0, fall=((10, 10, 0.5), (20, 10, -2.0)), grip_follows=False)
    outcome = estimator.outcome()
    assert outcome is not None and outcome.outcome == "held"
    assert outcome.evidence["slip_fall_mm"] == 0.0


def test_a_sideways_pull_on_a_steady_grip_is_not_a_fall(estimator: OutcomeEstimator) -> None:
    # 0.9 N sideways with the vertical load at 60 %: ‖L‖ = 1.08 N stays above ρ_ref Σ f_n = 1 N (the contacts
    # may be sliding), but the load change is mostly sideways: something pulls the object, gravity alone does not
    lift_and_hold(estimator, weight=1.0, fall=((20, 10, 0.6),), grip_follows=False, lateral=0.9)
    outcome = estimator.outcome()
    assert outcome is not None and outcome.outcome == "held"
    assert outcome.evidence["slip_fall_mm"] == 0.0


def test_a_noisy_hold_of_the_weight_is_not_a_fall(estimator: OutcomeEstimator) -> None:
    # σ 0.25 N per axis and contact (the net load's σ ≈ 0.35 N of a 1 N weight, beyond the ±15 % deadband)
    lift_and_hold(estimator, weight=1.0, noise=0.25)
    outcome = estimator.outcome()
    assert outcome is not None and outcome.outcome == "held"
    assert outcome.evidence["slip_fall_mm"] == 0.0
    # a fall is still seen through noise that leaves its 0.5 N load clear of 3 σ (σ 0.05 N per axis)
    falling = OutcomeEstimator(estimator.kinematics, np.array([1, 2]), DT, sensing_lag_s=0.0)
    lift_and_hold(falling, weight=1.0, fall=((20, 10, 0.5),), noise=0.05)
    assert falling.outcome().outcome == "slipped" and falling.outcome().evidence["slip_fall_mm"] > SLIPPED_MM


def test_contacts_gone_at_the_end_is_a_drop(estimator: OutcomeEstimator) -> None:
    lift_and_hold(estimator, weight=1.0)
    feed(estimator, 2.0, Phase.DONE, 0.05, 0.0, normal=0.0)
    outcome = estimator.outcome()
    assert outcome is not None and outcome.outcome == "dropped"


def test_a_run_that_lifts_nothing_is_held_while_the_grip_holds() -> None:
    """A commanded lift under 1 cm leaves the object on the table, which carries it: not a drop while the
    fingers still press (as the ground truth scores it); the same steps with a real lift are a drop."""
    kinematics = RobotKinematics(mujoco.MjModel.from_xml_string(TOY), ("lift", "l", "r"), "palm")
    verdicts = {}
    for height in (0.0, 0.05):
        est = OutcomeEstimator(kinematics, np.array([1, 2]), DT, sensing_lag_s=0.0, lift_height=height)
        for k in range(30):
            feed(est, k * DT, Phase.LIFT if k < 20 else Phase.HOLD, 0.0, 0.0)  # the table carries the load
        verdicts[height] = est.outcome()
    assert verdicts[0.0].outcome == "held" and "no lift" in verdicts[0.0].reason
    assert verdicts[0.05].outcome == "dropped"
    gone = OutcomeEstimator(kinematics, np.array([1, 2]), DT, sensing_lag_s=0.0, lift_height=0.0)
    for k in range(30):
        feed(gone, k * DT, Phase.LIFT, 0.0, 0.0, normal=4.0 if k < 20 else 0.0)
    assert gone.outcome().outcome == "dropped"  # the grip let go: a drop, lift or not


def test_nothing_before_the_lift(estimator: OutcomeEstimator) -> None:
    assert estimator.outcome() is None


def test_robot_config_switches_slip_control_and_bounds_it_by_the_motors() -> None:
    from tools.apps.config import ConfigError, parse_config
    from tools.apps.deploy import leap_torque_limit

    assert parse_config({"controller": {"slip_control": False}}).controller.slip_control is False
    with pytest.raises(ConfigError, match="slip_control"):
        parse_config({"controller": {"slip_control": "no"}})
    # the LEAP's default Goal Current (350 mA) caps each XC330 at ≈ 0.18 N·m
    assert leap_torque_limit(parse_config({})) == pytest.approx(0.181, abs=1e-3)
