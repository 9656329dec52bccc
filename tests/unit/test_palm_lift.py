"""The palm lift's height profile: the nominal constant speed, and the slow start slip control asks for."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from coorgrasp_rt.lift import PalmLift


def lift(height: float = 0.1, duration: float = 2.0) -> PalmLift:
    return PalmLift(kinematics=None, arm_index=np.arange(6), height=height, duration=duration)  # type: ignore[arg-type]


@pytest.mark.parametrize("elapsed", [-0.5, 0.0, 0.013, 0.7, 1.999, 2.0, 3.0])
def test_nominal_profile_is_height_times_progress_bit_for_bit(elapsed):
    nominal = lift()
    assert nominal.duration == 2.0
    assert nominal.rise(elapsed) == 0.1 * min(max(elapsed / 2.0, 0.0), 1.0)


def test_slow_start_then_nominal_speed():
    slow = lift()
    slow.slow_start(0.01, 0.01)
    assert slow.duration == pytest.approx(1.0 + 1.8)  # 1 cm in 1 s, then 9 cm at 5 cm/s
    assert slow.rise(0.5) == pytest.approx(0.005)
    assert slow.rise(1.0) == pytest.approx(0.01)
    assert slow.rise(1.2) == pytest.approx(0.01 + 0.2 * 0.05)
    assert slow.rise(2.8) == pytest.approx(0.1) and slow.rise(10.0) == pytest.approx(0.1)
    heights = [slow.rise(t) for t in np.linspace(-1, 4, 501)]
    assert all(b >= a - 1e-15 for a, b in itertools.pairwise(heights))  # never goes down


def test_slow_start_is_bounded_by_the_lift():
    short = lift(height=0.005)
    short.slow_start(0.01, 0.5)  # higher than the lift and faster than nominal: clipped to both
    assert short.slow_height == 0.005 and short.slow_speed == pytest.approx(0.005 / 2.0)
    assert short.duration == pytest.approx(2.0)
    with pytest.raises(ValueError):
        lift().slow_start(0.01, 0.0)
