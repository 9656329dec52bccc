"""Contact frames, grasp matrix, normalized wrench and the motion-contact model K_s (Eq. 1, 2, 7, 8)."""

from __future__ import annotations

import numpy as np
import pytest

from coorgrasp_rt.contact import (
    contact_frame,
    grasp_matrix_ncm,
    motion_contact_stiffness,
    normalized_wrench,
    normalized_wrench_norm,
    pending_contact_force,
    predict_force_change,
)


def test_contact_frame_is_right_handed_orthonormal_and_deterministic() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        normal = rng.normal(size=3)
        frame = contact_frame(normal)
        np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(frame) == pytest.approx(1.0)
        np.testing.assert_allclose(frame[0], normal / np.linalg.norm(normal))
        np.testing.assert_array_equal(frame, contact_frame(normal))
    with pytest.raises(ValueError):
        contact_frame([0.0, 0.0, 0.0])


def test_contact_frame_tangent_is_the_least_aligned_world_axis_first_of_ties() -> None:
    """d starts from the world axis least aligned with n; of equally aligned axes, the first (x, then y)."""
    cases = [
        ([0, 0, 1], [1, 0, 0]),
        ([1, 0, 0], [0, 1, 0]),
        ([0, -2, 0], [1, 0, 0]),
        ([1, 1, 0], [0, 0, 1]),
        ([1, 1, 1], [1, 0, 0]),
        ([0.1, -3, 0.1], [1, 0, 0]),
        ([3, 0.2, -0.1], [0, 0, 1]),
    ]
    for normal, axis in cases:
        n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
        expected = np.asarray(axis, dtype=float) - n * (n @ axis)
        np.testing.assert_allclose(contact_frame(normal)[1], expected / np.linalg.norm(expected), atol=1e-15)


def test_grasp_matrix_moments_are_in_newton_centimetres() -> None:
    positions = np.array([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]])
    frames = np.stack([contact_frame([0, 1, 0]), contact_frame([0, 1, 0])])
    G = grasp_matrix_ncm(positions, frames)
    f = np.array([1.0, 0, 0, 0, 0, 0])  # 1 N along +y at x = +2 cm from the centroid
    wrench = G @ f
    np.testing.assert_allclose(wrench[:3], [0, 1, 0])
    np.testing.assert_allclose(wrench[3:], [0, 0, 2.0])  # 2 cm × 1 N = 2 N·cm about +z
    assert grasp_matrix_ncm(np.zeros((0, 3)), np.zeros((0, 3, 3))).shape == (6, 0)


def test_grasp_matrix_matches_the_definition_on_random_contacts() -> None:
    rng = np.random.default_rng(1)
    positions = rng.normal(scale=0.05, size=(4, 3))
    frames = np.stack([contact_frame(rng.normal(size=3)) for _ in range(4)])
    forces = rng.normal(size=12)
    centroid = positions.mean(axis=0)
    force_world = [frames[i].T @ forces[3 * i : 3 * i + 3] for i in range(4)]
    total_force = np.sum(force_world, axis=0)
    total_moment = sum(np.cross((positions[i] - centroid) * 100.0, force_world[i]) for i in range(4))
    np.testing.assert_allclose(grasp_matrix_ncm(positions, frames) @ forces, np.r_[total_force, total_moment])


def test_normalized_wrench_antipodal_single_and_zero() -> None:
    positions = np.array([[0.03, 0.0, 0.0], [-0.03, 0.0, 0.0]])
    frames = np.stack([contact_frame([-1, 0, 0]), contact_frame([1, 0, 0])])
    assert normalized_wrench_norm(positions, frames, [2.0, 0, 0, 2.0, 0, 0]) == pytest.approx(0.0, abs=1e-12)
    assert normalized_wrench_norm(positions[:1], frames[:1], [2.0, 0.1, 0]) == pytest.approx(1.0)
    zero = normalized_wrench(grasp_matrix_ncm(positions, frames), np.zeros(6))
    assert np.all(np.isfinite(zero)) and np.all(zero == 0.0)
    # unbalanced pair pushing the same way: force part has norm 1
    same = np.stack([contact_frame([-1, 0, 0])] * 2)
    assert normalized_wrench_norm(positions, same, [1.0, 0, 0, 1.0, 0, 0]) == pytest.approx(1.0)


def test_motion_contact_stiffness_matches_the_formula_and_its_limit() -> None:
    rng = np.random.default_rng(2)
    J = rng.normal(scale=0.05, size=(6, 8))
    kp = rng.uniform(1.0, 5.0, 8)
    for ko in (1e2, 1e4):
        K_s = motion_contact_stiffness(J, J, kp, ko)
        Ko = ko * np.eye(6)
        expected = np.linalg.inv(np.eye(6) + Ko @ J @ np.diag(1 / kp) @ J.T) @ Ko
        np.testing.assert_allclose(K_s, expected, rtol=1e-9)
    # K_o → ∞: K_s → (J K_p⁻¹ Jᵀ)⁻¹ (J has full row rank here)
    K_inf = np.linalg.inv(J @ np.diag(1 / kp) @ J.T)
    np.testing.assert_allclose(motion_contact_stiffness(J, J, kp, 1e12), K_inf, rtol=1e-4)
    dq = rng.normal(size=8)
    np.testing.assert_allclose(predict_force_change(K_s, J, dq), K_s @ J @ dq)
    assert motion_contact_stiffness(np.zeros((0, 8)), np.zeros((0, 8)), kp).shape == (0, 0)


def test_motion_contact_stiffness_against_quasi_static_equilibrium_on_leap_index_finger() -> None:
    """K_s J(q_d) Δq_d vs finite differences of the quasi-static contact model on the LEAP hand.

    Why not a MuJoCo soft-contact scene: MuJoCo's contact force depends on solref/solimp, impedance and
    time stepping, so its effective K_o is neither 1e5 nor constant and the comparison would need ~30 %
    tolerances. Instead the test solves the model the paper assumes exactly — the fingertip point p(q)
    (MuJoCo forward kinematics of the LEAP index finger) is pulled to a fixed undeformed point p_o
    by f = K_o (p(q) − p_o), and the joints balance it, J(q)ᵀ f = K_p (q_d − q) — for q at q_d ± h,
    and compares the central difference of f with Eq. 8. The residual is the dJ/dq·f term Eq. 5
    neglects (a few % at 1 N), so the tolerance is 5 % of the column norm.
    """
    import mujoco_menagerie

    from coorgrasp_rt.kinematics import RobotKinematics

    model = mujoco_menagerie.get("leap_hand").spec("right_hand").compile()
    joints = ("if_mcp", "if_rot", "if_pip", "if_dip")
    kin = RobotKinematics(model, joints, "palm")
    kp = np.full(4, 3.0)
    ko = 1e4
    local_point = np.array([0.0, -0.03, 0.012])
    q_nominal = np.array([0.6, 0.1, 0.5, 0.4])

    def point(q: np.ndarray) -> np.ndarray:
        kin.set_configuration(q)
        pos, rot = kin.body_pose("if_ds")
        return pos + rot @ local_point

    def jac(q: np.ndarray) -> np.ndarray:
        return kin.point_jacobian("if_ds", point(q))

    # the undeformed surface point: the fingertip at q_nominal pressed 1e-4 m into the object
    kin.set_configuration(q_nominal)
    normal = jac(q_nominal) @ np.array([1.0, 0, 1.0, 1.0])
    normal /= np.linalg.norm(normal)
    p_o = point(q_nominal) - 3e-3 * normal  # about 1 N along the closing motion (finger ≈ 300 N/m)
    frame = contact_frame(normal)

    def equilibrium(q_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = q_d.copy()
        for _ in range(60):
            J = jac(q)
            f_world = ko * (point(q) - p_o)
            residual = kp * (q_d - q) - J.T @ f_world
            step = np.linalg.solve(np.diag(kp) + ko * J.T @ J, residual)
            q += step
            if np.linalg.norm(step) < 1e-14:
                break
        return q, frame @ (ko * (point(q) - p_o))

    q_d = q_nominal.copy()
    q_eq, f0 = equilibrium(q_d)
    assert 0.2 < f0[0] < 5.0
    J_d = frame @ jac(q_d)
    J_q = frame @ jac(q_eq)
    predicted = motion_contact_stiffness(J_d, J_q, kp, ko) @ J_d
    h = 1e-5
    for j in range(4):
        dq = np.zeros(4)
        dq[j] = h
        numeric = (equilibrium(q_d + dq)[1] - equilibrium(q_d - dq)[1]) / (2 * h)
        np.testing.assert_allclose(predicted[:, j], numeric, atol=0.05 * np.linalg.norm(numeric) + 1e-6)


def test_pending_force_is_zero_at_equilibrium_and_the_model_step_when_lagging() -> None:
    rng = np.random.default_rng(3)
    n, m = 5, 2
    J = rng.normal(scale=0.05, size=(3 * m, n))
    kp = rng.uniform(1.0, 4.0, n)
    K_s = motion_contact_stiffness(J, J, kp, 1e4)
    f = rng.uniform(0.1, 1.0, 3 * m)
    q_d = rng.normal(size=n)
    q_eq = q_d - (J.T @ f) / kp  # quasi-static equilibrium of Eq. 5
    np.testing.assert_allclose(pending_contact_force(K_s, J, J, kp, f, q_d, q_eq), 0.0, atol=1e-12)
    lag = rng.normal(scale=0.01, size=n)
    np.testing.assert_allclose(pending_contact_force(K_s, J, J, kp, f, q_d, q_eq - lag), K_s @ J @ lag, atol=1e-12)
    only = np.arange(n) < 2  # joints outside the mask never count
    expected = K_s @ J @ np.where(only, lag, 0.0)
    np.testing.assert_allclose(pending_contact_force(K_s, J, J, kp, f, q_d, q_eq - lag, only), expected, atol=1e-12)
