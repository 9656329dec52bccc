"""The synthetic Tac3D: force conservation, patch growth, gel model, noise spec and fault knobs."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backends.tac3d_model import DelayLine, PadLoad, Tac3DModel, Tac3DModelConfig


def _model(**kwargs) -> Tac3DModel:
    seed = kwargs.pop("seed", 0)
    return Tac3DModel(Tac3DModelConfig(sn="T1", **kwargs), seed=seed)


def test_total_force_and_moment_are_conserved() -> None:
    model = _model()
    loads = [PadLoad([0.003, -0.002, 0.0], [0.4, -0.3, -4.0]), PadLoad([-0.006, 0.005, 0.0], [0.0, 0.1, -1.5])]
    frame = model.synthesize(0.0, loads)
    applied = loads[0].force_on_pad + loads[1].force_on_pad
    np.testing.assert_allclose(frame.forces.sum(axis=0), applied, atol=1e-12)
    np.testing.assert_allclose(frame.resultant_force, applied, atol=1e-12)
    np.testing.assert_allclose(frame.resultant_moment, np.cross(frame.positions, frame.forces).sum(axis=0))
    # a patch hanging over the edge still puts the whole load on the pad
    edge = model.synthesize(0.1, [([0.0099, 0.0, 0.0], [0.0, 0.0, -6.0])])
    np.testing.assert_allclose(edge.resultant_force, [0.0, 0.0, -6.0], atol=1e-12)
    # a load far outside the pad is not sensed
    off = model.synthesize(0.2, [([0.05, 0.0, 0.0], [0.0, 0.0, -1.0])])
    assert not off.forces.any() and model.unseen_loads == 1


def test_weights_follow_the_hertz_profile_and_centre() -> None:
    model = _model()
    centre = np.array([0.0023, -0.0041, 0.0])
    w = model.marker_weights(centre, 3.0)
    assert w.sum() == pytest.approx(1.0) and (w >= 0).all()
    np.testing.assert_allclose(w @ model.config.geometry.rest_positions[:, :2], centre[:2], atol=2e-5)
    a = model.patch_radius(3.0)
    d = np.linalg.norm(model.config.geometry.rest_positions[:, :2] - centre[:2], axis=1)
    assert (w[d >= a] == 0).all() and (w[d < a - 1e-9] > 0).all()


def test_patch_grows_with_force_like_cube_root() -> None:
    model = _model()
    radii = [model.patch_radius(f) for f in (0.5, 4.0, 32.0)]
    assert radii[0] < radii[1] < radii[2]
    assert radii[1] / radii[0] == pytest.approx(2.0, rel=1e-9)  # 8× the load, 2× the radius
    assert model.patch_radius(1.0) == pytest.approx(2.7e-3, rel=0.05)
    assert model.patch_radius(0.0) == model.config.min_patch_radius
    counts = []
    for i, f in enumerate((0.2, 1.0, 5.0, 20.0)):
        frame = model.synthesize(float(i), [([0.0, 0.0, 0.0], [0.0, 0.0, -f])])
        counts.append(int(np.count_nonzero(frame.forces[:, 2] < 0)))
    print("markers loaded for 0.2, 1, 5, 20 N:", counts)
    assert counts == sorted(counts) and counts[-1] > 3 * counts[0]


def test_gel_displacements_normals_and_positions() -> None:
    model = _model()
    cfg = model.config
    assert cfg.normal_stiffness == pytest.approx(1.5e8) and cfg.shear_stiffness == pytest.approx(5e7)
    frame = model.synthesize(0.0, [([0.0005, 0.0005, 0.0], [0.5, 0.0, -3.0])])
    area = cfg.geometry.cell_area
    np.testing.assert_allclose(frame.displacements[:, 2], frame.forces[:, 2] / (area * cfg.normal_stiffness))
    np.testing.assert_allclose(frame.displacements[:, 0], frame.forces[:, 0] / (area * cfg.shear_stiffness))
    np.testing.assert_allclose(frame.positions, cfg.geometry.rest_positions + frame.displacements)
    assert frame.displacements[:, 2].min() < -1e-4  # pressed in by a tenth of a millimetre or more
    np.testing.assert_allclose(np.linalg.norm(frame.normals, axis=1), 1.0)
    unloaded = model.synthesize(1.0, [])
    np.testing.assert_allclose(unloaded.normals, cfg.geometry.rest_normals)


@pytest.mark.parametrize("spread", ["patch", "independent"])
def test_resultant_noise_matches_table_iv(spread: str) -> None:
    scale, force = 0.2, np.array([1.0, -0.5, -5.0])
    model = _model(noise_scale=scale, noise_spread=spread, seed=7)
    load = [([0.001, 0.0, 0.0], force)]
    resultants = np.array([model.synthesize(k * 0.01, load).resultant_force for k in range(1500)])
    std = resultants.std(axis=0)
    expected = scale * np.linalg.norm(force)
    print(f"{spread}: resultant noise std per axis {std.round(3)} N, spec {expected:.3f} N")
    np.testing.assert_allclose(resultants.mean(axis=0), force, atol=4 * expected / np.sqrt(1500))
    np.testing.assert_allclose(std, expected, rtol=0.08)


def test_patch_noise_keeps_the_pressure_shape() -> None:
    model = _model(noise_scale=0.2, seed=3)
    frame = model.synthesize(0.0, [([0.002, 0.001, 0.0], [0.0, 0.0, -4.0])])
    w = model.marker_weights([0.002, 0.001, 0.0], 4.0)
    ratio = frame.forces[w > 0, 2] / w[w > 0]
    np.testing.assert_allclose(ratio, ratio[0])  # one draw scaled by the weights


def test_deterministic_from_seed() -> None:
    a = _model(noise_scale=0.2, noise_spread="independent", force_bias_std=0.01, seed=11)
    b = _model(noise_scale=0.2, noise_spread="independent", force_bias_std=0.01, seed=11)
    load = [([0.0, 0.0, 0.0], [0.0, 0.0, -2.0])]
    for k in range(3):
        np.testing.assert_array_equal(a.synthesize(k, load).forces, b.synthesize(k, load).forces)
    c = _model(noise_scale=0.2, seed=12)
    assert not np.array_equal(c.synthesize(0, load).forces, a.synthesize(3, load).forces)


def test_stuck_markers_freeze() -> None:
    stuck = {0, 210, 399}
    model = _model(stuck_markers=frozenset(stuck))
    first = model.synthesize(0.0, [])
    later = model.synthesize(0.1, [([0.0, 0.0005, 0.0], [0.0, 0.0, -20.0])])
    idx = sorted(stuck)
    np.testing.assert_array_equal(later.forces[idx], first.forces[idx])
    np.testing.assert_array_equal(later.positions[idx], first.positions[idx])
    np.testing.assert_array_equal(later.forces[idx], 0.0)
    assert later.forces[189, 2] < 0  # a neighbour of the stuck marker 210 does feel the load
    np.testing.assert_allclose(later.resultant_force, later.forces.sum(axis=0))


def test_frame_rate_drops_and_latency() -> None:
    model = _model(frame_rate=30.0)
    times = np.arange(0.0, 1.0 + 1e-9, 0.002)
    frames = [f for t in times for f in model.poll(t, [([0.0, 0.0, 0.0], [0.0, 0.0, -1.0])])]
    assert len(frames) == 31 and [f.index for f in frames] == list(range(31))
    np.testing.assert_allclose(np.diff([f.timestamp for f in frames]), 1 / 30, atol=2e-3)

    lossy = _model(drop_probability=0.3, seed=5)
    got = [f for t in np.arange(0.0, 20.0, 0.01) for f in lossy.poll(t)]
    fraction = lossy.dropped / (lossy.dropped + len(got))
    assert fraction == pytest.approx(0.3, abs=0.04)
    assert len({f.index for f in got}) == len(got) and max(f.index for f in got) >= len(got)  # gaps in index

    late = _model(latency=0.1)
    released = []
    for t in np.arange(0.0, 0.5, 0.005):
        for frame in late.poll(t):
            released.append((t, frame.timestamp))
    assert released[0][0] == pytest.approx(0.1, abs=0.006)
    assert all(t - stamp >= 0.1 - 1e-9 and t - stamp < 0.1 + 0.006 for t, stamp in released)


def test_poll_caps_catch_up_after_a_time_jump() -> None:
    model = _model(max_catch_up=5)
    assert len(model.poll(0.0)) == 1
    assert len(model.poll(100.0)) == 5 and model.skipped > 0


def test_delay_line_orders_items() -> None:
    line: DelayLine[str] = DelayLine(0.05)
    line.push(0.0, "a")
    line.push(0.01, "b")
    assert line.pop(0.04) == [] and line.pop(0.05) == ["a"] and len(line) == 1 and line.pop(1.0) == ["b"]
    with pytest.raises(ValueError):
        DelayLine(-1.0)


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        Tac3DModelConfig(drop_probability=1.0)
    with pytest.raises(ValueError):
        Tac3DModelConfig(noise_spread="gaussian")
    with pytest.raises(ValueError):
        Tac3DModelConfig(stuck_markers=frozenset({400}))


def test_an_untouched_pad_repeats_its_frame_until_the_bias_is_reset() -> None:
    model = _model(force_bias_std=0.01, seed=5)
    first, second = model.synthesize(0.0), model.synthesize(0.1)
    assert (second.index, second.timestamp) == (first.index + 1, 0.1)
    np.testing.assert_array_equal(first.forces, second.forces)
    assert np.abs(first.forces).max() > 0  # the drawn bias
    pressed = model.synthesize(0.2, [PadLoad([0.0, 0.0, 0.0], [0.0, 0.0, -1.0])])
    assert pressed.forces[:, 2].sum() == pytest.approx(-1.0 + first.forces[:, 2].sum())
    model.reset_bias()  # zeroing: the next untouched frame carries no bias
    assert not model.synthesize(0.3).forces.any()
    noisy = _model(marker_noise_std=1e-3, seed=5)  # random every frame: never repeated
    assert not np.array_equal(noisy.synthesize(0.0).forces, noisy.synthesize(0.1).forces)


@pytest.mark.parametrize(
    ("x", "y", "load"), [(0.0090, -0.00946, 0.055), (0.00924, -0.00950, 0.013), (0.00947, 0.00008, 0.032)]
)
def test_a_light_load_at_the_pad_edge_has_finite_weights(x: float, y: float, load: float) -> None:
    # the centroid tilt can zero every pressed marker there; the weights then stay the untilted profile
    w = Tac3DModel().marker_weights([x, y, 0.0], load)
    assert np.all(np.isfinite(w)) and w.sum() == pytest.approx(1.0)
