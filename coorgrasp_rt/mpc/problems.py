"""Builders of the one-step MPC problems of the paper (§IV-C) as inspectable QPs.

What: the inputs of the approaching MPC (Eq. 9–12), the grasping MPC (Eq. 13–18) and the
phase-transition balance problem (Eq. 20–21) as frozen dataclasses, and pure functions turning them
into a `QP` with decision variables x = [u (n joint increments, rad); f_{t+1} (3m forces, N)]. Also
the desired-force schedule F_des (Eq. 19), the approach force limit the reference implementation used,
and the per-joint weight vectors of the grasping phase.

Why separate from solving: a QP can be printed, checked in tests, dumped by the benchmark and fed to
any backend (OSQP in the loop, SLSQP with the true cone as reference).

Cost terms (weighted norms are squared, ‖r‖²_W = rᵀWr):
  approach: Σ w_g (q_d + u − q̄_{t+1})² + ‖e_p + J_p u‖²_{W_p} + Σ_i ‖J_i u‖²_{W_t} + Σ w_vel u² + w_acc ‖u − u_prev‖²
            where e_p = FKᵖ(q_d) − FKᵖ(q̄_{t+1}) and J_p the palm Jacobian at q_d (first-order model of
            FKᵖ(q_d + u) − FKᵖ(q̄_{t+1}); J_i the contact Jacobian in contact frame at q_d).
  grasp:    Σ w_g (q_d + u − q̄_{t+1})² + ‖G f‖² + Σ w_vel u² + w_acc ‖u − u_prev‖²
            (‖G f − G f_hold‖² during a slip-controlled lift and hold: the carried load is kept)
            + Σ_i (0.1 f_d² + 0.1 f_e²) + 0.01 ‖J_nᵀ f_n‖²   (the last two are the reference's small terms;
            J_n: normal rows of the contact Jacobian with arm columns dropped)
            + w_sum (Σ f_n − F_des)²   (soft Eq. 15, default; `GraspInputs.force_sum_weight`, None: hard).
  balance:  ‖G f‖²  (G with moments in N·cm, see `coorgrasp_rt.contact`).

Friction cone: the true cone ‖(f_d, f_e)‖ ≤ μ̂ f_n is replaced by the inscribed regular K-gon,
  cos θ_k f_d + sin θ_k f_e ≤ μ̂ cos(π/K) f_n,  θ_k = 2πk/K,  k = 0…K−1,
an INNER approximation: every feasible force lies in the true cone (vertices touch it). What it gives
up: in the directions midway between vertices the admissible tangential force is μ̂ cos(π/K) f_n, so at
most a fraction 1 − cos(π/K) of the cone's radius is lost (K = 8: 7.6 %, 16: 1.9 %, 32: 0.48 %,
64: 0.12 %). The objective loses more than the radius (the optimum usually presses the cone, and the
balance cost is small): see `DEFAULT_FACETS` for the measured gaps and why K = 96 is the default.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coorgrasp_rt.contact import grasp_matrix_ncm
from coorgrasp_rt.mpc.qp import (
    INF,
    QP,
    ConstraintBlock,
    FrictionCone,
    VariableLayout,
    cached_pattern,
    facet_directions,
)

FloatArray = NDArray[np.float64]

F_APPR = 0.2
"""Approach force threshold F_appr (N), Appendix I.B."""
MU_SIM = 0.3
"""Estimated friction coefficient μ̂ in simulation (0.7 on the real robot)."""
W_PALM = (0.0, 0.0, 100.0, 10.0, 10.0, 10.0)
"""W_p: palm [x, y, z, rx, ry, rz] error weights; horizontal position free (Appendix I.B)."""
W_TANGENTIAL_MOTION = (0.0, 1e3, 1e3)
"""W_t per contact [n, d, e]: penalises tangential contact motion only."""
W_TANGENTIAL_FORCE = (0.0, 0.1, 0.1)
"""Reference's small grasp-phase term on desired forces [f_n, f_d, f_e]."""
W_JOINT_LOAD = 0.01
W_VEL = 0.01
W_VEL_IN_CONTACT_FACTOR = 100.0
W_ACC = 0.001
F_NORMAL_MAX = 100.0
F_TANGENTIAL_MAX = 50.0
DEFAULT_FACETS = 96
"""Default facet count of the grasping MPC's polyhedral cone (0.05 % of the radius lost).

Trade-off measured by `coorgrasp bench mpc` (true-cone SLSQP optimum as reference, 22-joint arm–hand):
largest relative objective gap of the grasp QP 10–17 % at K = 16, ≈ 3 % at K = 32, ≈ 1 % at K = 64,
≈ 0.5 % at K = 96, ≈ 0.2 % at K = 128. The gap is relative to small (well balanced) costs. With the
DAQP backend a facet row costs little (the benchmark's 160 grasp QPs, solved side by side in one run:
median 0.25 ms at K = 24, 0.33 ms at K = 96), so 96 meets the 1 % goal with margin. ADMM pays for
every row: OSQP's default stays at `OSQP_DEFAULT_FACETS`."""
OSQP_DEFAULT_FACETS = 32
"""Facet count used with the OSQP backend: K = 64 roughly doubles OSQP's grasp solve against K = 32 and
hits its iteration limit more often, so OSQP keeps 32 (≈ 3 % objective gap)."""
FORCE_SUM_WEIGHT = 1e3
"""Default weight (N⁻²) of the soft force-sum term w (Σ f_n,t+1 − F_des)² of the grasping MPC.

The paper's Eq. 15 is a hard equality, which makes a step infeasible whenever the fingers cannot
reach F_des within one control period (joint step bounds, joints at their limits, contacts on links
the free joints barely move). With the soft term such a step gets as close as it can instead. When
the equality is reachable the soft optimum misses F_des by λ/(2w) (λ: the equality's multiplier, of
the order of the balance cost's slope, ≲ 1 N), i.e. well below a millinewton at w = 1e3.
`GraspInputs(force_sum_weight=None)` restores the hard equality."""


def _vector(value: ArrayLike, n: int, name: str) -> FloatArray:
    array = np.array(np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)), dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: non-finite entries")
    array.setflags(write=False)
    return array


def _matrix(value: ArrayLike, shape: tuple[int, int], name: str) -> FloatArray:
    array = np.array(value, dtype=np.float64).reshape(shape) if np.size(value) == shape[0] * shape[1] else None
    if array is None:
        raise ValueError(f"{name}: expected shape {shape}, got {np.shape(value)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: non-finite entries")
    array.setflags(write=False)
    return array


def _freeze_common(obj: object, n: int, m: int) -> None:
    for name in ("q_desired", "guide_next", "u_prev", "w_guide", "q_lower", "q_upper", "max_step", "w_vel"):
        value = getattr(obj, name)
        if name in ("q_lower", "q_upper"):
            array = np.array(np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)), dtype=np.float64)
            array.setflags(write=False)
        else:
            array = _vector(value, n, name)
        object.__setattr__(obj, name, array)
    object.__setattr__(obj, "forces", _vector(obj.forces, 3 * m, "forces"))  # type: ignore[attr-defined]
    object.__setattr__(
        obj,
        "contact_jacobian",
        _matrix(obj.contact_jacobian, (3 * m, n), "contact_jacobian"),  # type: ignore[attr-defined]
    )
    object.__setattr__(obj, "stiffness", _matrix(obj.stiffness, (3 * m, 3 * m), "stiffness"))  # type: ignore[attr-defined]
    if np.any(obj.max_step < 0):  # type: ignore[attr-defined]
        raise ValueError("max_step must be non-negative")
    if np.any(obj.q_lower > obj.q_upper):  # type: ignore[attr-defined]
        raise ValueError("q_lower must not exceed q_upper")


@dataclass(frozen=True, eq=False)
class ApproachInputs:
    """Inputs of the approaching-phase MPC (Eq. 9–12) at step t; n joints, m current contacts.

    q_desired: q_{d,t} (n, rad); guide_next: q̄_{t+1} (n); u_prev: previous increment (n); w_guide: W_g
    diagonal (n; 1.0 on finger joints, 0 on arm joints); palm_jacobian: (6 × n) [linear; angular] at
    q_d; palm_error: FKᵖ(q_d) − FKᵖ(q̄_{t+1}) as [Δp (m); rotation vector (rad)] (`kinematics.pose_error`);
    contact_jacobian: J(q_d) (3m × n, contact frames); stiffness: K_s (3m × 3m, N/m); forces: f_t (3m,
    [f_n, f_d, f_e] per contact, N); q_lower/q_upper: joint limits (n); max_step: per-step |u| bound
    max_vel·dt (n, rad); force_limit: bound on Σ f_n,t+1 (N) — F_appr, or `approach_force_limit(...)`.
    """

    q_desired: FloatArray
    guide_next: FloatArray
    u_prev: FloatArray
    w_guide: FloatArray
    palm_jacobian: FloatArray
    palm_error: FloatArray
    contact_jacobian: FloatArray
    stiffness: FloatArray
    forces: FloatArray
    q_lower: FloatArray
    q_upper: FloatArray
    max_step: FloatArray
    force_limit: float = F_APPR
    w_palm: tuple[float, ...] = W_PALM
    w_tangential_motion: tuple[float, ...] = W_TANGENTIAL_MOTION
    w_vel: FloatArray | float = W_VEL
    w_acc: float = W_ACC
    f_normal_max: float = F_NORMAL_MAX
    f_tangential_max: float = F_TANGENTIAL_MAX

    def __post_init__(self) -> None:
        n = int(np.size(self.q_desired))
        m = int(np.size(self.forces)) // 3
        _freeze_common(self, n, m)
        object.__setattr__(self, "palm_jacobian", _matrix(self.palm_jacobian, (6, n), "palm_jacobian"))
        object.__setattr__(self, "palm_error", _vector(self.palm_error, 6, "palm_error"))
        object.__setattr__(self, "w_palm", tuple(float(w) for w in _vector(self.w_palm, 6, "w_palm")))
        object.__setattr__(
            self, "w_tangential_motion", tuple(float(w) for w in _vector(self.w_tangential_motion, 3, "w_t"))
        )

    @property
    def n_joints(self) -> int:
        return int(self.q_desired.size)

    @property
    def n_contacts(self) -> int:
        return int(self.forces.size) // 3


@dataclass(frozen=True, eq=False)
class GraspInputs:
    """Inputs of the grasping-phase MPC (Eq. 13–18) at step t; n joints, m ≥ 1 contacts.

    As `ApproachInputs` for the shared fields, plus: contact_positions (m × 3, m, world) and
    contact_frames (m × 3 × 3, rows [n; d; e]) for G; desired_total_force F_des,t+1 (N, Eq. 15, see
    `desired_force`); arm_mask (n, True on arm joints: their increments are fixed to 0, Eq. 18, and
    their columns are dropped from the joint-load term); mu: μ̂; facets: polygon facet count.
    w_guide should be 0 for arm joints and joints of fingers already in contact, and w_vel ×100 on the
    latter (`grasp_joint_weights`). force_sum_weight: w of the soft force-sum term
    w (Σ f_n,t+1 − F_des)² (default `FORCE_SUM_WEIGHT`), or None for the paper's hard equality (Eq. 15),
    which makes steps that cannot reach F_des in one period infeasible (`SolverFailure`).
    """

    q_desired: FloatArray
    guide_next: FloatArray
    u_prev: FloatArray
    w_guide: FloatArray
    contact_positions: FloatArray
    contact_frames: FloatArray
    contact_jacobian: FloatArray
    stiffness: FloatArray
    forces: FloatArray
    desired_total_force: float
    q_lower: FloatArray
    q_upper: FloatArray
    max_step: FloatArray
    arm_mask: NDArray[np.bool_]
    mu: float = MU_SIM
    facets: int = DEFAULT_FACETS
    w_vel: FloatArray | float = W_VEL
    w_acc: float = W_ACC
    w_wrench: float = 1.0
    w_tangential_force: tuple[float, ...] = W_TANGENTIAL_FORCE
    w_joint_load: float = W_JOINT_LOAD
    f_normal_max: float = F_NORMAL_MAX
    f_tangential_max: float = F_TANGENTIAL_MAX
    force_sum_weight: float | None = FORCE_SUM_WEIGHT
    normal_force_targets: FloatArray | None = None
    normal_target_weight: float = FORCE_SUM_WEIGHT
    # Lift and hold (slip control): the wrench cost becomes ‖G f − G f_hold‖², so the allocation keeps the
    # net wrench these forces (3m, the measured ones) apply — the load the hand carries — and only the
    # internal forces change; None: balance to zero (Eq. 13).
    wrench_target_forces: FloatArray | None = None

    def __post_init__(self) -> None:
        n = int(np.size(self.q_desired))
        m = int(np.size(self.forces)) // 3
        if self.force_sum_weight is not None and not (
            math.isfinite(self.force_sum_weight) and self.force_sum_weight > 0
        ):
            raise ValueError(f"GraspInputs: force_sum_weight must be positive or None, got {self.force_sum_weight}")
        if m < 1:
            raise ValueError("GraspInputs: the grasping phase needs at least one contact")
        _freeze_common(self, n, m)
        positions = _matrix(self.contact_positions, (m, 3), "contact_positions")
        frames = np.array(self.contact_frames, dtype=np.float64).reshape(m, 3, 3)
        frames.setflags(write=False)
        object.__setattr__(self, "contact_positions", positions)
        object.__setattr__(self, "contact_frames", frames)
        arm = np.array(np.broadcast_to(np.asarray(self.arm_mask, dtype=bool), (n,)))
        arm.setflags(write=False)
        object.__setattr__(self, "arm_mask", arm)
        w_tangential = tuple(float(w) for w in _vector(self.w_tangential_force, 3, "w_tangential_force"))
        object.__setattr__(self, "w_tangential_force", w_tangential)
        if not (self.mu > 0 and math.isfinite(self.mu)):
            raise ValueError(f"GraspInputs: mu must be positive, got {self.mu}")
        if int(self.facets) < 3:
            raise ValueError(f"GraspInputs: facets must be at least 3, got {self.facets}")
        if not math.isfinite(self.desired_total_force):
            raise ValueError("GraspInputs: desired_total_force must be finite")

    @property
    def n_joints(self) -> int:
        return int(self.q_desired.size)

    @property
    def n_contacts(self) -> int:
        return int(self.forces.size) // 3


def replace_inputs(inputs: ApproachInputs | GraspInputs, **changes: object) -> ApproachInputs | GraspInputs:
    """A copy of `inputs` with some fields changed (validated again)."""
    values = {f.name: getattr(inputs, f.name) for f in fields(inputs)}
    values.update(changes)
    return type(inputs)(**values)


# -- small schedules and weights ------------------------------------------------------------------
def desired_force(current_normal_sum: float, previous_desired: float, final_force: float, step: float) -> float:
    """F_des,t+1 = min(max(Σ f_n,t, F_des,t), F_ub) + δF (Eq. 19); δF = F_ub / L_g in the paper.

    So the target never falls below what the hand already applies, grows by δF per step and tops out
    at F_ub + δF (the reference: "capped at final + 0.2 N").
    """
    return min(max(float(current_normal_sum), float(previous_desired)), float(final_force)) + float(step)


def approach_force_limit(current_normal_sum: float, f_appr: float = F_APPR, decrease_per_step: float = 0.5) -> float:
    """Bound on Σ f_n,t+1 in the approach (Eq. 11) as the reference used: max(F_appr, Σ f_n,t − step).

    With contacts already pressing harder than F_appr, the plain bound can be infeasible within one
    step's joint motion; this lets the force come down by `decrease_per_step` N per step instead. The
    reference implementation's step size is not documented; 0.5 N is this project's choice. Where even that
    is more than the joints can do in one step, the controller solves the step again with the bound at the
    present Σ f_n (`CoorGraspController._approach_increment`).
    """
    return max(float(f_appr), float(current_normal_sum) - float(decrease_per_step))


def grasp_joint_weights(
    arm_mask: ArrayLike,
    in_contact_mask: ArrayLike,
    w_guide: float = 1.0,
    w_vel: float = W_VEL,
    in_contact_factor: float = W_VEL_IN_CONTACT_FACTOR,
) -> tuple[FloatArray, FloatArray]:
    """(w_guide, w_vel) vectors of the grasping phase.

    arm_mask: True on arm joints; in_contact_mask: True on joints of fingers that have a contact (e.g.
    the union of `RobotKinematics.supporting_joints(link)` over contact links, hand joints only).
    w_guide is 0 on both; w_vel is multiplied by `in_contact_factor` on joints of fingers in contact.
    """
    arm = np.asarray(arm_mask, dtype=bool)
    contact = np.asarray(in_contact_mask, dtype=bool) & ~arm
    guide = np.where(arm | contact, 0.0, w_guide)
    vel = np.where(contact, w_vel * in_contact_factor, w_vel)
    return guide, vel


# -- shared pieces ----------------------------------------------------------------------------------
def _joint_box(
    q_d: FloatArray, lower: FloatArray, upper: FloatArray, step: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Bounds on u from |u| ≤ step and q_lb ≤ q_d + u ≤ q_ub (Eq. 12).

    Each side is clipped into [−step, step]; so when q_d is already outside its limits, the box still is
    non-empty and moves q_d back towards them at full speed instead of making the QP infeasible.
    """
    lo = np.clip(lower - q_d, -step, step)
    hi = np.clip(upper - q_d, -step, step)
    return lo, hi


def _force_box(
    m: int, fn_max: float, ft_max: float, measured: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Bounds 0 ≤ f_n ≤ fn_max, |f_d|, |f_e| ≤ ft_max, widened to contain `measured` (f_t) if given.

    f_{t+1} = f_t at u = 0, so widening by the measured force keeps u = 0 feasible when a sensor reports
    a force beyond the box (a negative f_n from noise, a spike): the step is then not infeasible, and
    the cost pulls the force back. Inside the box nothing changes.
    """
    lo = np.tile([0.0, -ft_max, -ft_max], m)
    hi = np.tile([fn_max, ft_max, ft_max], m)
    if measured is not None:
        lo = np.minimum(lo, measured)
        hi = np.maximum(hi, measured)
    return lo, hi


def _p_mask(n: int, m: int, dense_u: bool, dense_f: bool) -> NDArray[np.bool_]:
    size = n + 3 * m
    mask = np.zeros((size, size), dtype=bool)
    if dense_u:
        mask[:n, :n] = True
    else:
        mask[np.arange(n), np.arange(n)] = True
    if dense_f:
        mask[n:, n:] = True
    else:
        mask[np.arange(n, size), np.arange(n, size)] = True
    return np.triu(mask)


def _a_mask(n: int, m: int, with_dynamics: bool, with_joints: bool, facets: int) -> NDArray[np.bool_]:
    rows = _row_layout(n, m, with_dynamics, with_joints, facets)
    size = n + 3 * m
    mask = np.zeros((rows["total"].stop, size), dtype=bool)
    fn_cols = n + 3 * np.arange(m)
    if with_dynamics and m:
        mask[rows["dynamics"], :n] = True
        mask[rows["dynamics"].start + np.arange(3 * m), n + np.arange(3 * m)] = True
    if m:
        mask[rows["force_sum"].start, fn_cols] = True
        mask[rows["force_box"].start + np.arange(3 * m), n + np.arange(3 * m)] = True
    if with_joints:
        mask[rows["joint_box"].start + np.arange(n), np.arange(n)] = True
    if facets and m:
        start = rows["friction_cone"].start
        for i in range(m):
            block = slice(start + i * facets, start + (i + 1) * facets)
            mask[block, n + 3 * i : n + 3 * i + 3] = True
    return mask


def _row_layout(n: int, m: int, with_dynamics: bool, with_joints: bool, facets: int) -> dict[str, slice]:
    out: dict[str, slice] = {}
    cursor = 0

    def take(name: str, count: int) -> None:
        nonlocal cursor
        out[name] = slice(cursor, cursor + count)
        cursor += count

    # rows on u first (dynamics, joint box), then the rows on f alone, contiguous: the DAQP backend
    # condenses f = f_t + K_s J u out of the QP and maps that tail of A through K_s J in one product
    if with_dynamics:
        take("dynamics", 3 * m)
    if with_joints:
        take("joint_box", n)
    take("force_sum", 1 if m else 0)
    take("force_box", 3 * m)
    if facets:
        take("friction_cone", facets * m)
    out["total"] = slice(0, cursor)
    return out


def _friction_rows(A: FloatArray, rows: slice, n: int, m: int, mu: float, facets: int) -> None:
    directions = facet_directions(facets)
    inner_mu = mu * math.cos(math.pi / facets)
    r = rows.start + np.arange(m * facets)
    col = n + 3 * np.repeat(np.arange(m), facets)
    A[r, col] = -inner_mu
    A[r, col + 1] = np.tile(directions[:, 0], m)
    A[r, col + 2] = np.tile(directions[:, 1], m)


def friction_cone_matrix(m: int, mu: float, facets: int) -> FloatArray:
    """(m·K × 3m) facet rows of the inner K-gon cone on stacked forces [f_n, f_d, f_e]: rows · f ≤ 0."""
    A = np.zeros((m * facets, 3 * m))
    _friction_rows(A, slice(0, m * facets), 0, m, mu, facets)
    return A


def _friction_upper(forces: FloatArray, mu: float, facets: int) -> FloatArray:
    """Upper bounds of the facet rows: 0, or the measured force's own facet value where f_t is outside.

    The cone constrains f_{t+1}, which the optimiser chooses; but f_{t+1} = f_t at u = 0, so a measured
    force outside the polygon (slip, sensor noise, μ̂ above the true μ) could make the step infeasible
    when the free joints cannot move it back inside within one step. Bounding each violated facet by
    its current value instead (max(0, a_k·f_t)) keeps u = 0 feasible and forbids that facet to get any
    worse; facets f_t satisfies keep the paper's bound 0. Identical to Eq. 16 whenever f_t is inside.
    """
    directions = facet_directions(facets)
    f = forces.reshape(-1, 3)
    values = -mu * math.cos(math.pi / facets) * f[:, :1] + f[:, 1:2] * directions[:, 0] + f[:, 2:3] * directions[:, 1]
    return np.maximum(values, 0.0).reshape(-1)


def _tracking_cost(Q: FloatArray, b: FloatArray, inputs: ApproachInputs | GraspInputs) -> float:
    """Adds guide, velocity and acceleration terms on u; returns their constant part."""
    n = inputs.n_joints
    idx = np.arange(n)
    offset = inputs.q_desired - inputs.guide_next
    Q[idx, idx] += inputs.w_guide + inputs.w_vel + inputs.w_acc
    b[:n] += 2.0 * inputs.w_guide * offset - 2.0 * inputs.w_acc * inputs.u_prev
    return float(inputs.w_guide @ offset**2 + inputs.w_acc * inputs.u_prev @ inputs.u_prev)


def _dynamics_rows(
    A: FloatArray,
    lb: FloatArray,
    u: FloatArray,
    rows: slice,
    inputs: ApproachInputs | GraspInputs,
    fixed: NDArray[np.bool_] | None = None,
) -> None:
    """f_{t+1} − K_s J(q_d) u = f_t (Eq. 10 / 14).

    Columns of joints whose increment is fixed to 0 (`fixed`, the arm in the grasping phase) are
    stored as structural zeros: the product is the same, and the large arm entries (lever arms of
    decimetres times K_s) would otherwise wreck OSQP's conditioning.
    """
    n, m = inputs.n_joints, inputs.n_contacts
    J = inputs.contact_jacobian if fixed is None else inputs.contact_jacobian * ~fixed
    A[rows, :n] = -(inputs.stiffness @ J)
    A[rows.start + np.arange(3 * m), n + np.arange(3 * m)] = 1.0
    lb[rows] = inputs.forces
    u[rows] = inputs.forces


def _finish(
    kind: str,
    Q: FloatArray,
    b: FloatArray,
    constant: float,
    A: FloatArray,
    lb: FloatArray,
    u: FloatArray,
    key: tuple[object, ...],
    p_mask: Callable[[], NDArray[np.bool_]],
    a_mask: Callable[[], NDArray[np.bool_]],
    layout: VariableLayout,
    blocks: tuple[ConstraintBlock, ...],
    initial_guess: FloatArray,
    friction: FrictionCone | None,
) -> QP:
    p_pattern = cached_pattern(("P", *key), p_mask)
    a_pattern = cached_pattern(("A", *key), a_mask)
    return QP(
        kind=kind,
        P_dense=Q + Q.T,  # P = 2Q, exactly symmetric
        q=b,
        A_dense=A,
        P_pattern=p_pattern,
        A_pattern=a_pattern,
        l=lb,
        u=u,
        layout=layout,
        blocks=blocks,
        constant=constant,
        initial_guess=initial_guess,
        friction=friction,
        pattern=key,
    )


def _blocks(rows: dict[str, slice], descriptions: dict[str, str]) -> tuple[ConstraintBlock, ...]:
    return tuple(
        ConstraintBlock(name, rows[name], descriptions[name])
        for name in rows
        if name != "total" and rows[name].stop > rows[name].start
    )


def _initial_guess(lo: FloatArray, hi: FloatArray, forces: FloatArray) -> FloatArray:
    return np.concatenate([np.clip(0.0, lo, hi), forces])


# -- the three problems ---------------------------------------------------------------------------
def build_approach_qp(inputs: ApproachInputs) -> QP:
    """The approaching-phase MPC (Eq. 9–12) as a QP over x = [u; f_{t+1}].

    Constraint blocks: dynamics (Eq. 10, 3m rows), force_sum (Eq. 11: Σ f_n ≤ force_limit), joint_box
    (Eq. 12 with |u| ≤ max_step), force_box (0 ≤ f_n ≤ 100, |f_d|, |f_e| ≤ 50). No friction cone (the
    paper has none in this phase). m = 0 is allowed (then x = u).
    """
    n, m = inputs.n_joints, inputs.n_contacts
    size = n + 3 * m
    Q = np.zeros((size, size))
    b = np.zeros(size)
    constant = _tracking_cost(Q, b, inputs)
    # palm: ‖e_p + J_p u‖²_{W_p}
    Wp = np.asarray(inputs.w_palm)
    Jp = inputs.palm_jacobian
    Q[:n, :n] += (Jp.T * Wp) @ Jp
    b[:n] += 2.0 * Jp.T @ (Wp * inputs.palm_error)
    constant += float(inputs.palm_error @ (Wp * inputs.palm_error))
    # tangential contact motion: Σ_i ‖J_i u‖²_{W_t}
    if m:
        Wt = np.tile(np.asarray(inputs.w_tangential_motion), m)
        J = inputs.contact_jacobian
        Q[:n, :n] += (J.T * Wt) @ J

    rows = _row_layout(n, m, True, True, 0)
    A = np.zeros((rows["total"].stop, size))
    lb = np.full(rows["total"].stop, -INF)
    u = np.full(rows["total"].stop, INF)
    if m:
        _dynamics_rows(A, lb, u, rows["dynamics"], inputs)
        A[rows["force_sum"].start, n + 3 * np.arange(m)] = 1.0
        u[rows["force_sum"]] = inputs.force_limit
        A[rows["force_box"].start + np.arange(3 * m), n + np.arange(3 * m)] = 1.0
        lb[rows["force_box"]], u[rows["force_box"]] = _force_box(
            m, inputs.f_normal_max, inputs.f_tangential_max, inputs.forces
        )
    A[rows["joint_box"].start + np.arange(n), np.arange(n)] = 1.0
    lo, hi = _joint_box(inputs.q_desired, inputs.q_lower, inputs.q_upper, inputs.max_step)
    lb[rows["joint_box"]], u[rows["joint_box"]] = lo, hi

    key = ("approach", n, m)
    descriptions = {
        "dynamics": "f_{t+1} − K_s J(q_d) u = f_t  (Eq. 10, motion-contact model)",
        "force_sum": f"Σ f_n,t+1 ≤ {inputs.force_limit:.3g} N  (Eq. 11)",
        "joint_box": "max(−max_step, q_lb − q_d) ≤ u ≤ min(max_step, q_ub − q_d)  (Eq. 12, clipped)",
        "force_box": f"0 ≤ f_n ≤ {inputs.f_normal_max:g} N, |f_d|, |f_e| ≤ {inputs.f_tangential_max:g} N",
    }
    return _finish(
        "approach", Q, b, constant, A, lb, u, key,
        lambda: _p_mask(n, m, True, False),
        lambda: _a_mask(n, m, True, True, 0),
        VariableLayout(n, m), _blocks(rows, descriptions), _initial_guess(lo, hi, inputs.forces), None,
    )  # fmt: skip


def build_grasp_qp(inputs: GraspInputs) -> QP:
    """The grasping-phase MPC (Eq. 13–18) as a QP over x = [u; f_{t+1}].

    Constraint blocks: dynamics (Eq. 14), force_sum (Eq. 15: Σ f_n = F_des when
    `force_sum_weight` is None; by default an unbounded row, the soft term w (Σ f_n − F_des)² being in
    the cost), joint_box (Eq. 17, with l = u = 0 on arm joints: Eq. 18), force_box, friction_cone
    (Eq. 16, K facets per contact, inner polygon with μ̂ cos(π/K)). Force box and facet rows are widened
    just enough to contain the measured f_t (see `_force_box`, `_friction_upper`), so with the soft sum
    u = 0 is always feasible when q_d is within its limits: an ordinary step is never infeasible.
    """
    n, m, K = inputs.n_joints, inputs.n_contacts, int(inputs.facets)
    size = n + 3 * m
    Q = np.zeros((size, size))
    b = np.zeros(size)
    constant = _tracking_cost(Q, b, inputs)
    fs = slice(n, size)
    G = grasp_matrix_ncm(inputs.contact_positions, inputs.contact_frames)
    Q[fs, fs] += inputs.w_wrench * (G.T @ G)
    if inputs.wrench_target_forces is not None:
        held = np.asarray(inputs.wrench_target_forces, dtype=np.float64).reshape(-1)
        if held.shape != (3 * m,) or not np.all(np.isfinite(held)):
            raise ValueError(f"GraspInputs: wrench_target_forces must be {3 * m} finite values")
        w_hold = G @ held
        b[fs] -= 2.0 * inputs.w_wrench * (G.T @ w_hold)
        constant += inputs.w_wrench * float(w_hold @ w_hold)
    Q[n + np.arange(3 * m), n + np.arange(3 * m)] += np.tile(np.asarray(inputs.w_tangential_force), m)
    Jn = inputs.contact_jacobian[0::3] * ~inputs.arm_mask  # normal rows, hand columns only (m × n)
    fn = n + 3 * np.arange(m)
    Q[np.ix_(fn, fn)] += inputs.w_joint_load * (Jn @ Jn.T)
    if inputs.normal_force_targets is not None:
        # The "independent forces" ablation: each contact tracks its own desired normal force,
        # w Σ_i (f_n,i − f_d,i)², instead of (or besides) the wrench-balancing allocation.
        targets = np.asarray(inputs.normal_force_targets, dtype=np.float64).reshape(-1)
        if targets.shape != (m,) or not np.all(np.isfinite(targets)):
            raise ValueError(f"GraspInputs: normal_force_targets must be {m} finite values")
        w_target = float(inputs.normal_target_weight)
        Q[fn, fn] += w_target
        b[fn] -= 2.0 * w_target * targets
        constant += w_target * float(targets @ targets)
    soft = inputs.force_sum_weight is not None
    if soft:  # w (Σ f_n − F_des)², same sparsity (the f block is dense)
        w_sum, target = float(inputs.force_sum_weight), float(inputs.desired_total_force)
        Q[np.ix_(fn, fn)] += w_sum
        b[fn] -= 2.0 * w_sum * target
        constant += w_sum * target**2

    rows = _row_layout(n, m, True, True, K)
    A = np.zeros((rows["total"].stop, size))
    lb = np.full(rows["total"].stop, -INF)
    u = np.full(rows["total"].stop, INF)
    _dynamics_rows(A, lb, u, rows["dynamics"], inputs, inputs.arm_mask)
    A[rows["force_sum"].start, fn] = 1.0
    if not soft:  # hard Eq. 15; the soft variant keeps the row unbounded (same pattern, shown in describe())
        lb[rows["force_sum"]] = u[rows["force_sum"]] = inputs.desired_total_force
    A[rows["joint_box"].start + np.arange(n), np.arange(n)] = 1.0
    lo, hi = _joint_box(inputs.q_desired, inputs.q_lower, inputs.q_upper, inputs.max_step)
    lo = np.where(inputs.arm_mask, 0.0, lo)
    hi = np.where(inputs.arm_mask, 0.0, hi)
    lb[rows["joint_box"]], u[rows["joint_box"]] = lo, hi
    A[rows["force_box"].start + np.arange(3 * m), n + np.arange(3 * m)] = 1.0
    lb[rows["force_box"]], u[rows["force_box"]] = _force_box(
        m, inputs.f_normal_max, inputs.f_tangential_max, inputs.forces
    )
    _friction_rows(A, rows["friction_cone"], n, m, inputs.mu, K)
    u[rows["friction_cone"]] = _friction_upper(inputs.forces, inputs.mu, K)

    key = ("grasp", n, m, K)
    descriptions = {
        "dynamics": "f_{t+1} − K_s J(q_d) u = f_t  (Eq. 14, motion-contact model)",
        "force_sum": (
            f"Σ f_n,t+1 = F_des = {inputs.desired_total_force:.3g} N  (Eq. 15)"
            if not soft
            else f"Σ f_n,t+1 unbounded row; soft term {inputs.force_sum_weight:g}·(Σ f_n,t+1 − "
            f"{inputs.desired_total_force:.3g} N)² in the cost instead of Eq. 15"
        ),
        "joint_box": "max(−max_step, q_lb − q_d) ≤ u ≤ min(max_step, q_ub − q_d); arm rows u = 0  (Eq. 17, 18)",
        "force_box": f"0 ≤ f_n ≤ {inputs.f_normal_max:g} N, |f_d|, |f_e| ≤ {inputs.f_tangential_max:g} N"
        " (widened to contain f_t)",
        "friction_cone": f"cos θ_k f_d + sin θ_k f_e ≤ μ̂ cos(π/{K}) f_n, {K} facets per contact, μ̂ = {inputs.mu:g}"
        " (Eq. 16, inscribed polygon; a facet f_t violates is bounded by its value at f_t)",
    }
    return _finish(
        "grasp", Q, b, constant, A, lb, u, key,
        lambda: _p_mask(n, m, False, True),
        lambda: _a_mask(n, m, True, True, K),
        VariableLayout(n, m), _blocks(rows, descriptions), _initial_guess(lo, hi, inputs.forces),
        FrictionCone(inputs.mu, K),
    )  # fmt: skip


def build_balance_qp(
    contact_positions: ArrayLike, contact_frames: ArrayLike, mu: float = MU_SIM, facets: int = DEFAULT_FACETS
) -> QP:
    """The phase-transition problem (Eq. 20–21): min ‖G f‖² s.t. f_i in the cone, Σ f_n = 1; x = f.

    Constraint blocks: force_sum (Σ f_n = 1), force_box (0 ≤ f_n ≤ 1, |f_d|, |f_e| ≤ μ̂ — implied by the
    others, kept as bounds), friction_cone (inner polygon). Needs m ≥ 1 contacts.
    """
    positions = np.asarray(contact_positions, dtype=np.float64).reshape(-1, 3)
    frames = np.asarray(contact_frames, dtype=np.float64).reshape(-1, 3, 3)
    m, K = positions.shape[0], int(facets)
    if m < 1:
        raise ValueError("build_balance_qp: needs at least one contact")
    if K < 3 or not mu > 0:
        raise ValueError(f"build_balance_qp: need facets ≥ 3 and mu > 0, got {facets}, {mu}")
    size = 3 * m
    G = grasp_matrix_ncm(positions, frames)
    Q = G.T @ G
    b = np.zeros(size)
    rows = _row_layout(0, m, False, False, K)
    A = np.zeros((rows["total"].stop, size))
    lb = np.full(rows["total"].stop, -INF)
    u = np.full(rows["total"].stop, INF)
    A[rows["force_sum"].start, 3 * np.arange(m)] = 1.0
    lb[rows["force_sum"]] = u[rows["force_sum"]] = 1.0
    A[rows["force_box"].start + np.arange(size), np.arange(size)] = 1.0
    lb[rows["force_box"]], u[rows["force_box"]] = _force_box(m, 1.0, mu)
    _friction_rows(A, rows["friction_cone"], 0, m, mu, K)
    u[rows["friction_cone"]] = 0.0
    key = ("balance", 0, m, K)
    descriptions = {
        "force_sum": "Σ f_n = 1  (Eq. 21)",
        "force_box": f"0 ≤ f_n ≤ 1, |f_d|, |f_e| ≤ μ̂ = {mu:g}  (implied bounds)",
        "friction_cone": f"cos θ_k f_d + sin θ_k f_e ≤ μ̂ cos(π/{K}) f_n, {K} facets per contact (Eq. 21)",
    }
    guess = np.tile([1.0 / m, 0.0, 0.0], m)
    return _finish(
        "balance", Q, b, 0.0, A, lb, u, key,
        lambda: _p_mask(0, m, False, True),
        lambda: _a_mask(0, m, False, False, K),
        VariableLayout(0, m), _blocks(rows, descriptions), guess, FrictionCone(float(mu), K),
    )  # fmt: skip
