"""The C kernels against their numpy twins, and the DAQP backend on either (coorgrasp_rt/kernels.py)."""

from __future__ import annotations

import numpy as np
import pytest
from test_mpc import approach_inputs, grasp_inputs

from coorgrasp_rt import kernels
from coorgrasp_rt.contact import contact_frame
from coorgrasp_rt.mpc import DaqpSolver, build_approach_qp, build_grasp_qp, replace_inputs

c_kernels = kernels._c
needs_c = pytest.mark.skipif(c_kernels is None, reason="the C kernels are not built here (numpy twins only)")


def _contacts(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    positions = rng.uniform(-0.05, 0.05, (m, 3))
    frames = np.array([contact_frame(rng.normal(size=3)) for _ in range(m)]).reshape(m, 3, 3)
    return positions, frames


def test_numpy_twin_grasp_matrix_is_eq_1() -> None:
    """Column 3i+k is frame row k of contact i over p̃_i × that row (p̃ about the centroid, in cm)."""
    positions, frames = _contacts(np.random.default_rng(0), 3)
    G, H = np.empty((6, 9)), np.empty((9, 9))
    kernels.grasp_matrix_numpy(positions, frames, G, H)
    arms_cm = (positions - positions.mean(axis=0)) * 100.0
    for i in range(3):
        for k in range(3):
            np.testing.assert_allclose(G[:3, 3 * i + k], frames[i, k])
            np.testing.assert_allclose(G[3:, 3 * i + k], np.cross(arms_cm[i], frames[i, k]))
    np.testing.assert_allclose(H, 2.0 * G.T @ G)


@needs_c
@pytest.mark.parametrize("m", [0, 1, 2, 5, 8])
def test_grasp_matrix_and_wrench_match_the_numpy_twins(m: int) -> None:
    rng = np.random.default_rng(m)
    positions, frames = _contacts(rng, m)
    G_c, H_c = np.full((6, 3 * m), np.nan), np.full((3 * m, 3 * m), np.nan)
    G_n, H_n = np.zeros((6, 3 * m)), np.zeros((3 * m, 3 * m))
    c_kernels.grasp_matrix(positions, frames, G_c, H_c)
    kernels.grasp_matrix_numpy(positions, frames, G_n, H_n)
    np.testing.assert_allclose(G_c, G_n, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(H_c, H_n, rtol=1e-12, atol=1e-12)
    for forces in (rng.normal(size=3 * m), np.zeros(3 * m)):  # zeros: both parts report 0, never NaN
        out_c, out_n = np.full(6, np.nan), np.full(6, np.nan)
        norm_c, objective_c = c_kernels.wrench(G_c, forces, out_c)
        norm_n, objective_n = kernels.wrench_numpy(G_n, forces, out_n)
        np.testing.assert_allclose(out_c, out_n, rtol=1e-12, atol=1e-15)
        assert norm_c == pytest.approx(norm_n, rel=1e-12, abs=1e-15)
        assert objective_c == pytest.approx(objective_n, rel=1e-12, abs=1e-15)


def _condense_both(qp, pinned_at: float | None = None):  # type: ignore[no-untyped-def]
    n = qp.layout.n_joints
    box = qp.block("joint_box").rows
    free_mask = qp.l[box] < qp.u[box]
    free, fixed = np.flatnonzero(free_mask), np.flatnonzero(~free_mask)
    rows = qp.A_dense.shape[0] - box.stop
    results = []
    for fn in (c_kernels.condense, kernels.condense_numpy):
        out = (np.full((free.size, free.size), np.nan), np.full(free.size, np.nan), np.full((rows, free.size), np.nan))
        bounds = (np.full(free.size + rows, np.nan), np.full(free.size + rows, np.nan))
        signature = fn(qp.P_dense, qp.q, qp.A_dense, qp.l, qp.u, n, free, fixed, *out, *bounds)
        results.append((signature, *out, *bounds))
    return results, free, fixed


@needs_c
@pytest.mark.parametrize("phase", ["approach", "grasp-soft", "grasp-hard"])
def test_condense_and_expand_match_the_numpy_twins(phase: str) -> None:
    rng = np.random.default_rng(21)
    if phase == "approach":
        qp = build_approach_qp(approach_inputs(rng, 3))
    else:
        inputs = grasp_inputs(rng, 4, facets=16)
        qp = build_grasp_qp(replace_inputs(inputs, force_sum_weight=None) if phase == "grasp-hard" else inputs)
    if phase == "grasp-soft":  # a pinned increment away from zero, so f0 = f_t − B_X u_X is exercised
        box = qp.block("joint_box").rows
        qp.l[box.start + 2] = qp.u[box.start + 2] = 0.004
    (c_out, n_out), free, fixed = _condense_both(qp)
    assert c_out[0] == n_out[0]  # the same equality rows
    for a, b in zip(c_out[1:], n_out[1:], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-9)
    assert (c_out[0] != kernels._FNV_OFFSET) == (phase == "grasp-hard")  # only Σ f_n = F_des is an equality
    n = qp.layout.n_joints
    x_free = rng.uniform(-0.05, 0.05, free.size)  # some outside the box: both clip
    x_c, x_n = np.full(qp.layout.size, np.nan), np.full(qp.layout.size, np.nan)
    obj_c = c_kernels.expand(x_free, free, fixed, qp.A_dense, qp.l, qp.u, qp.P_dense, qp.q, qp.constant, n, x_c)
    obj_n = kernels.expand_numpy(x_free, free, fixed, qp.A_dense, qp.l, qp.u, qp.P_dense, qp.q, qp.constant, n, x_n)
    np.testing.assert_allclose(x_c, x_n, rtol=1e-12, atol=1e-12)
    assert obj_c == pytest.approx(obj_n, rel=1e-12) and obj_c == pytest.approx(qp.objective(x_c), rel=1e-12)
    dyn, box = qp.block("dynamics").rows, qp.block("joint_box").rows
    np.testing.assert_allclose(qp.A_dense[dyn] @ x_c, qp.l[dyn], atol=1e-12)  # f = f_t + K_s J u exactly
    assert np.all(qp.l[box] <= x_c[:n]) and np.all(x_c[:n] <= qp.u[box])  # u inside its box
    x_free[0] = np.nan
    assert np.isnan(c_kernels.expand(x_free, free, fixed, qp.A_dense, qp.l, qp.u, qp.P_dense, qp.q, 0.0, n, x_c))


@needs_c
def test_kernels_reject_bad_buffers_instead_of_reading_past_them() -> None:
    positions, frames = _contacts(np.random.default_rng(3), 2)
    with pytest.raises(ValueError, match="G"):
        c_kernels.grasp_matrix(positions, frames, np.empty((6, 5)))
    with pytest.raises(ValueError, match="float64"):
        c_kernels.grasp_matrix(positions.astype(np.float32), frames, np.empty((6, 6)))
    with pytest.raises(ValueError, match="contiguous"):
        c_kernels.grasp_matrix(positions, frames, np.empty((6, 12))[:, ::2])
    with pytest.raises(ValueError, match="frames"):
        c_kernels.grasp_matrix(positions, frames[:1], np.empty((6, 6)))
    qp = build_approach_qp(approach_inputs(np.random.default_rng(4), 2))
    n = qp.layout.n_joints
    free, fixed = np.arange(n), np.zeros(0, dtype=np.int64)
    rows = qp.A_dense.shape[0] - 3 * 2 - n
    good = (np.empty((n, n)), np.empty(n), np.empty((rows, n)), np.empty(n + rows), np.empty(n + rows))
    c_kernels.condense(qp.P_dense, qp.q, qp.A_dense, qp.l, qp.u, n, free, fixed, *good)
    with pytest.raises(ValueError, match="out of range"):
        c_kernels.condense(qp.P_dense, qp.q, qp.A_dense, qp.l, qp.u, n, free + 1, fixed, *good)
    with pytest.raises(ValueError, match="Ac"):
        c_kernels.condense(qp.P_dense, qp.q, qp.A_dense, qp.l, qp.u, n, free, fixed, *good[:2], np.empty(3), *good[3:])
    with pytest.raises(ValueError, match="int64"):
        c_kernels.condense(qp.P_dense, qp.q, qp.A_dense, qp.l, qp.u, n, free.astype(np.int32), fixed, *good)


@needs_c
def test_daqp_backend_gives_the_same_steps_on_the_numpy_twins(monkeypatch: pytest.MonkeyPatch) -> None:
    """A sequence of warm-started grasp and approach solves, once on the C kernels, once on numpy."""
    rng = np.random.default_rng(30)
    qps = [build_grasp_qp(grasp_inputs(rng, 3, facets=32)) for _ in range(4)]
    qps += [build_approach_qp(approach_inputs(rng, 2)) for _ in range(3)]
    with_c = [DaqpSolver().solve(qp) for qp in qps]
    for name in ("grasp_matrix", "wrench", "condense", "expand"):
        monkeypatch.setattr(kernels, name, getattr(kernels, f"{name}_numpy"))
    with_numpy = [DaqpSolver().solve(qp) for qp in qps]
    for a, b in zip(with_c, with_numpy, strict=True):
        np.testing.assert_allclose(a.x, b.x, atol=1e-8)
        assert a.objective == pytest.approx(b.objective, rel=1e-8, abs=1e-10)
