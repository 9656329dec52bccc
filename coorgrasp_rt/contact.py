"""Contact geometry and the motion-contact model of the paper (§III, §IV-B).

What: contact frames [n; d; e] from a normal, the grasp matrix G (Eq. 1), the normalized wrench
(Eq. 2), the motion-contact stiffness K_s (Eq. 7) and the force prediction Δf = K_s J(q_d) Δq_d (Eq. 8).

Why here: these are the pure maths both MPC phases and the phase-transition test are built from; they
take plain numpy arrays (no MuJoCo, no project types) so they are cheap to test against analytic cases.

Units: positions in m, forces in N. Following the paper, the moment rows of G are in **N·cm**: the
lever arm p̃ (metres) is multiplied by ``MOMENT_ARM_CM_PER_M`` = 100 before the cross product, so
torques and forces have comparable magnitudes in ‖G f‖². Every function that produces moments says
so in its name (``*_ncm``) or docstring.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coorgrasp_rt import kernels

FloatArray = NDArray[np.float64]

MOMENT_ARM_CM_PER_M = kernels.ARM_CM_PER_M  # 100.0
"""Scale from a lever arm in m to one in cm: with it the moment rows of G are in N·cm."""

OBJECT_STIFFNESS_SIM = 1e5
"""K_o = 1e5·I₃ N/m in simulation (paper, Appendix I.B)."""

OBJECT_STIFFNESS_REAL = 1e4
"""K_o = 1e4·I₃ N/m on the real robot (paper, Appendix I.B)."""

_EPS = 1e-12


def contact_frame(normal: ArrayLike) -> FloatArray:
    """Right-handed contact frame with rows [n; d; e] (world coordinates) for a contact normal.

    `normal` need not be unit length but must be non-zero. The tangent choice is deterministic: d is
    the world axis least aligned with n, made orthogonal to n, and e = n × d, so the same normal always
    gives the same frame (tangential forces stay comparable between control steps).
    """
    x, y, z = (float(v) for v in np.asarray(normal, dtype=np.float64).reshape(3))
    return np.array(contact_frame_rows(x, y, z))


def contact_frame_rows(x: float, y: float, z: float) -> tuple[tuple[float, float, float], ...]:
    """`contact_frame` of the normal (x, y, z) as three row tuples, in plain floats.

    Scalar arithmetic: this runs for every contact of every control step and simulator sample, where
    numpy's per-call overhead on 3-vectors costs more than the arithmetic (batching a handful of contacts
    in numpy does not pay either).
    """
    norm = math.sqrt(x * x + y * y + z * z)
    if not math.isfinite(norm) or norm < _EPS:
        raise ValueError(f"contact_frame: normal must be finite and non-zero, got {[x, y, z]}")
    x, y, z = x / norm, y / norm, z / norm
    ax, ay, az = abs(x), abs(y), abs(z)
    k = (0 if ax <= az else 2) if ax <= ay else (1 if ay <= az else 2)  # the world axis least aligned with n
    c = (x, y, z)[k]
    d = [-c * x, -c * y, -c * z]
    d[k] += 1.0
    dn = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
    dx, dy, dz = d[0] / dn, d[1] / dn, d[2] / dn
    return (x, y, z), (dx, dy, dz), (y * dz - z * dy, z * dx - x * dz, x * dy - y * dx)


def skew(v: ArrayLike) -> FloatArray:
    """The 3×3 matrix [v]× with [v]× a = v × a."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _as_contacts(positions: ArrayLike, frames: ArrayLike) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(frames, dtype=np.float64).reshape(-1, 3, 3)
    if p.shape[0] != r.shape[0]:
        raise ValueError(f"{p.shape[0]} contact positions but {r.shape[0]} contact frames")
    return p, r


def grasp_matrix_ncm(positions: ArrayLike, frames: ArrayLike) -> FloatArray:
    """Grasp matrix G (6 × 3m) of Eq. 1: rows [force (N); moment (N·cm)], columns per contact [n, d, e].

    positions: (m, 3) contact positions in m (world); frames: (m, 3, 3) contact frames, rows [n; d; e].
    The lever arm p̃ is taken relative to the centroid of the contact points and converted to cm, so
    G f is [total force in N; total moment about the centroid in N·cm]. m = 0 gives a 6 × 0 matrix.
    (The arithmetic is `kernels.grasp_matrix`: it runs every control step.)
    """
    p, r = _as_contacts(positions, frames)
    G = np.empty((6, 3 * p.shape[0]))
    kernels.grasp_matrix(np.ascontiguousarray(p), np.ascontiguousarray(r), G)
    return G


def normalized_wrench(G: ArrayLike, forces: ArrayLike) -> FloatArray:
    """Normalized wrench w̄ (Eq. 2) from a grasp matrix G (6 × 3m) and stacked contact forces (3m).

    Force part: G_F f / Σᵢ‖G_Fⁱ fⁱ‖; moment part: G_M f / Σᵢ‖G_Mⁱ fⁱ‖ (units cancel, so w̄ is
    dimensionless and ‖w̄‖ ∈ [0, √2]). Zero-force handling: a part whose denominator is zero (no
    contact exerts any force, or no moment, e.g. a single contact whose lever arm about the centroid
    is zero) is reported as 0 for that part, never NaN. Hence a single pushing contact gives
    ‖w̄‖ = 1 and all-zero forces give w̄ = 0 — callers deciding "balanced" must also require force.
    (The arithmetic is `kernels.wrench`.)
    """
    G = np.ascontiguousarray(G, dtype=np.float64)
    f = np.ascontiguousarray(forces, dtype=np.float64).reshape(-1)
    m = f.size // 3
    if G.shape != (6, 3 * m) or f.size != 3 * m:
        raise ValueError(f"normalized_wrench: G {G.shape} does not match {f.size} forces")
    out = np.zeros(6)
    kernels.wrench(G, f, out)
    return out


def normalized_wrench_norm(positions: ArrayLike, frames: ArrayLike, forces: ArrayLike) -> float:
    """‖w̄‖ (Eq. 2) of contact forces [f_n, f_d, f_e] (3m, N) at contacts given by positions/frames."""
    return float(np.linalg.norm(normalized_wrench(grasp_matrix_ncm(positions, frames), forces)))


def _block_object_stiffness(object_stiffness: ArrayLike, m: int) -> FloatArray:
    ko = np.asarray(object_stiffness, dtype=np.float64)
    if ko.ndim == 0:
        ko = float(ko) * np.eye(3)
    if ko.shape != (3, 3):
        raise ValueError(f"object stiffness must be a scalar or 3×3, got shape {ko.shape}")
    return np.kron(np.eye(m), ko)


def motion_contact_stiffness(
    jacobian_desired: ArrayLike,
    jacobian_actual: ArrayLike,
    joint_stiffness: ArrayLike,
    object_stiffness: ArrayLike = OBJECT_STIFFNESS_SIM,
) -> FloatArray:
    """K_s (3m × 3m, N/m) of Eq. 7: K_s = (I + K̄_o J(q_d) K_p⁻¹ J(q)ᵀ)⁻¹ K̄_o.

    jacobian_desired: J(q_d), jacobian_actual: J(q), both (3m × n) stacked contact Jacobians whose
    3 rows per contact are expressed in that contact's frame [n; d; e] (m/rad). joint_stiffness: the
    n diagonal entries of K_p (N·m/rad, the joint PD position gains). object_stiffness: K_o, a scalar
    (times I₃) or a 3×3 matrix in N/m, stacked block-diagonally into K̄_o. Computed with one linear
    solve (no explicit inverse). m = 0 gives a 0 × 0 matrix.
    """
    Jd = np.asarray(jacobian_desired, dtype=np.float64)
    Ja = np.asarray(jacobian_actual, dtype=np.float64)
    kp = np.asarray(joint_stiffness, dtype=np.float64).reshape(-1)
    if Jd.shape != Ja.shape or Jd.ndim != 2 or Jd.shape[0] % 3 or Jd.shape[1] != kp.size:
        raise ValueError(f"motion_contact_stiffness: J(q_d) {Jd.shape}, J(q) {Ja.shape}, K_p {kp.shape}")
    if np.any(kp <= 0.0):
        raise ValueError("motion_contact_stiffness: joint stiffness must be positive")
    rows = Jd.shape[0]
    Ko = _block_object_stiffness(object_stiffness, rows // 3)
    compliance = (Jd / kp) @ Ja.T  # J(q_d) K_p⁻¹ J(q)ᵀ, m/N
    lhs = np.eye(rows) + Ko @ compliance
    return np.linalg.solve(lhs, Ko)


def predict_force_change(stiffness: ArrayLike, jacobian_desired: ArrayLike, dq_desired: ArrayLike) -> FloatArray:
    """Δf = K_s J(q_d) Δq_d (Eq. 8): predicted change of stacked contact forces (3m, N, contact frames)."""
    return np.asarray(stiffness) @ (np.asarray(jacobian_desired) @ np.asarray(dq_desired, dtype=np.float64))


def pending_contact_force(
    stiffness: ArrayLike,
    jacobian_desired: ArrayLike,
    jacobian_actual: ArrayLike,
    joint_stiffness: ArrayLike,
    forces: ArrayLike,
    q_desired: ArrayLike,
    q_measured: ArrayLike,
    joints: ArrayLike | None = None,
) -> FloatArray:
    """Contact force (3m, N) still to come once the joints settle on q_d (quasi-static model, Eq. 5–8).

    At equilibrium q = q_d − K_p⁻¹ J(q)ᵀ f, so a joint that lags further still has the way
    Δq = (q_d − q) − K_p⁻¹ J(q)ᵀ f to go, which adds K_s J(q_d) Δq of force when it arrives (Eq. 8).
    `joints` (bool, n) restricts Δq to the joints the caller moves (the hand in the grasping phase).
    Zero when the measurement is already at equilibrium; large when a fast loop outruns the fingers.
    """
    K_s = np.asarray(stiffness, dtype=np.float64)
    Jd = np.asarray(jacobian_desired, dtype=np.float64)
    Ja = np.asarray(jacobian_actual, dtype=np.float64)
    kp = np.asarray(joint_stiffness, dtype=np.float64).reshape(-1)
    f = np.asarray(forces, dtype=np.float64).reshape(-1)
    settle = np.asarray(q_desired, dtype=np.float64) - np.asarray(q_measured, dtype=np.float64) - (Ja.T @ f) / kp
    if joints is not None:
        settle = np.where(np.asarray(joints, dtype=bool), settle, 0.0)
    return K_s @ (Jd @ settle)
