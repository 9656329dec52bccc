"""The inspectable quadratic program every MPC builder returns, and its fixed sparsity patterns.

What: `QP` holds min ½xᵀPx + qᵀx + constant s.t. l ≤ Ax ≤ u in OSQP's form (P upper-triangular
CSC, A CSC) together with the variable layout x = [u (n joint increments); f (3m contact forces)],
a named description of every constraint block, the friction-cone data a reference solver needs to
swap the polyhedral cone for the true one, and a cold-start guess. `SolverFailure` is the typed error
every backend raises; `QPSolution` is what every backend returns.

Why a fixed pattern: a warm-started OSQP workspace can only take new *values* (`update(Px=, Ax=)`),
so for a given (phase, n, m, facets) the builders always emit the same structural nonzeros, including
entries that happen to be numerically zero. `assemble` does this by reading a dense matrix through a
cached index pattern.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

INF = np.inf


class SolverFailure(Exception):
    """A QP could not be solved (infeasible, iteration limit, numerical trouble).

    `status` is the backend's status text, `status_val` its code when it has one, `kind` the phase
    ("approach", "grasp", "balance"). A control loop should catch it and fall back to a safe command.
    """

    def __init__(self, kind: str, status: str, status_val: int | None = None, detail: str = "") -> None:
        message = f"{kind} QP not solved: {status}" + (f" ({detail})" if detail else "")
        super().__init__(message)
        self.kind = kind
        self.status = status
        self.status_val = status_val


@dataclass(frozen=True)
class VariableLayout:
    """x = [u (n_joints joint increments, rad); f (3·n_contacts forces [f_n, f_d, f_e] per contact, N)]."""

    n_joints: int
    n_contacts: int

    @property
    def increments(self) -> slice:
        return slice(0, self.n_joints)

    @property
    def forces(self) -> slice:
        return slice(self.n_joints, self.n_joints + 3 * self.n_contacts)

    @property
    def size(self) -> int:
        return self.n_joints + 3 * self.n_contacts

    def normal_index(self, contact: int) -> int:
        """Index in x of contact `contact`'s normal force f_n (then f_d, f_e follow)."""
        return self.n_joints + 3 * contact


@dataclass(frozen=True)
class ConstraintBlock:
    """Rows `rows` of A (and of l, u) and what they mean."""

    name: str
    rows: slice
    description: str


@dataclass(frozen=True)
class FrictionCone:
    """Friction cone data of a QP: coefficient μ̂, facet count of the polyhedral inner approximation."""

    mu: float
    facets: int
    block: str = "friction_cone"


@dataclass(frozen=True)
class QP:
    """min ½xᵀPx + qᵀx + constant  s.t.  l ≤ Ax ≤ u   (OSQP form; equality rows have l = u).

    The builders fill in dense matrices: `P_dense` (the full symmetric P) and `A_dense`; a dense solver
    (DAQP) reads those directly. `P` (upper triangle, CSC) and `A` (CSC) are assembled from them on first
    use, at the fixed structural pattern `P_pattern` / `A_pattern` when given (what OSQP's in-place
    updates need), otherwise at the nonzeros. Building them costs more than the rest of a build
    (scipy's sparse constructor), so a DAQP step never pays for it.
    `objective(x)` includes `constant`, so it equals the paper's cost (9)/(13)/(20) at x. `pattern`
    identifies the sparsity structure: two QPs with equal patterns differ only in values.
    """

    kind: str
    P_dense: FloatArray
    q: FloatArray
    A_dense: FloatArray
    l: FloatArray  # noqa: E741 (OSQP's name)
    u: FloatArray
    layout: VariableLayout
    blocks: tuple[ConstraintBlock, ...]
    constant: float
    initial_guess: FloatArray
    friction: FrictionCone | None = None
    pattern: tuple[object, ...] = field(default=())
    P_pattern: _Pattern | None = field(default=None, repr=False, compare=False)
    A_pattern: _Pattern | None = field(default=None, repr=False, compare=False)

    @cached_property
    def P(self) -> sp.csc_matrix:  # noqa: N802 (OSQP's name)
        """Upper triangle of P as CSC (OSQP's input), structural zeros of the pattern included."""
        if self.P_pattern is not None:
            return assemble(self.P_dense, self.P_pattern)
        return sp.csc_matrix(np.triu(self.P_dense))

    @cached_property
    def A(self) -> sp.csc_matrix:  # noqa: N802 (OSQP's name)
        """A as CSC, structural zeros of the pattern included."""
        if self.A_pattern is not None:
            return assemble(self.A_dense, self.A_pattern)
        return sp.csc_matrix(self.A_dense)

    def block(self, name: str) -> ConstraintBlock:
        for block in self.blocks:
            if block.name == name:
                return block
        raise KeyError(f"{self.kind} QP has no constraint block {name!r}")

    def has_block(self, name: str) -> bool:
        return any(block.name == name for block in self.blocks)

    def objective(self, x: FloatArray) -> float:
        """The cost at x: ½xᵀPx + qᵀx + constant, with P read as the symmetric matrix it stores."""
        x = np.asarray(x, dtype=np.float64)
        return float(0.5 * x @ (self.P_dense @ x) + self.q @ x + self.constant)

    def violation(self, x: FloatArray) -> float:
        """Largest violation of l ≤ Ax ≤ u at x (0 when feasible)."""
        Ax = self.A_dense @ np.asarray(x, dtype=np.float64)
        return float(max(0.0, np.max(self.l - Ax, initial=0.0), np.max(Ax - self.u, initial=0.0)))

    def describe(self) -> str:
        """Human-readable summary: sizes and every constraint block."""
        lines = [
            f"{self.kind} QP: {self.layout.size} variables (u: {self.layout.n_joints}, f: 3×{self.layout.n_contacts}),"
            f" {self.A.shape[0]} constraints, nnz(P)={self.P.nnz}, nnz(A)={self.A.nnz}"
        ]
        lines += [f"  rows {b.rows.start:>4}–{b.rows.stop - 1:<4} {b.name}: {b.description}" for b in self.blocks]
        return "\n".join(lines)


@dataclass(frozen=True)
class QPSolution:
    """A backend's answer: x, its parts, the true objective, status and timing (s, wall clock)."""

    x: FloatArray
    increments: FloatArray
    forces: FloatArray
    objective: float
    status: str
    iterations: int
    solve_time: float
    setup: bool = False


@dataclass(frozen=True)
class _Pattern:
    rows: IntArray
    cols: IntArray
    indptr: IntArray
    shape: tuple[int, int]


def _pattern_from_mask(mask: NDArray[np.bool_]) -> _Pattern:
    cols, rows = np.nonzero(mask.T)  # column-major order, rows ascending within a column
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=mask.shape[1]))]).astype(np.int64)
    return _Pattern(rows.astype(np.int64), cols.astype(np.int64), indptr, mask.shape)


_pattern_cache: dict[tuple[object, ...], _Pattern] = {}


def cached_pattern(key: tuple[object, ...], make_mask: Callable[[], NDArray[np.bool_]]) -> _Pattern:
    """The CSC index pattern of the boolean mask `make_mask()`, computed once per `key`."""
    pattern = _pattern_cache.get(key)
    if pattern is None:
        pattern = _pattern_from_mask(make_mask())
        _pattern_cache[key] = pattern
    return pattern


def assemble(dense: FloatArray, pattern: _Pattern) -> sp.csc_matrix:
    """CSC matrix holding `dense` at exactly the pattern's structural nonzeros (zeros included)."""
    data = dense[pattern.rows, pattern.cols]
    return sp.csc_matrix((data, pattern.rows.copy(), pattern.indptr.copy()), shape=pattern.shape)


@lru_cache(maxsize=64)
def facet_directions(facets: int) -> FloatArray:
    """(facets, 2) unit outward normals [cos θ_k, sin θ_k], θ_k = 2πk/facets, of the cone's facets."""
    theta = 2.0 * np.pi * np.arange(facets) / facets
    out = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    out.setflags(write=False)
    return out


def make_forces_consistent(qp: QP, x: np.ndarray) -> None:
    """Make f_{t+1} exactly f_t + K_s J u for the (clipped) increments, in place (QPs with dynamics rows).

    A solver meets the dynamics equality to its tolerance only; the forces returned are the model's
    prediction for the increments returned, which is what a controller should compare measurements to.
    """
    if not qp.has_block("dynamics"):
        return
    rows = qp.block("dynamics").rows
    layout = qp.layout
    x[layout.forces] = qp.l[rows] - qp.A_dense[rows, layout.increments] @ x[layout.increments]


def clip_to_boxes(qp: QP, x: np.ndarray) -> None:
    """Clip variables that have identity box rows (joint_box, force_box) into those bounds, in place."""
    layout = qp.layout
    if qp.has_block("joint_box"):
        rows = qp.block("joint_box").rows
        s = layout.increments
        x[s] = np.clip(x[s], qp.l[rows], qp.u[rows])
    if qp.has_block("force_box"):
        rows = qp.block("force_box").rows
        s = layout.forces
        x[s] = np.clip(x[s], qp.l[rows], qp.u[rows])
