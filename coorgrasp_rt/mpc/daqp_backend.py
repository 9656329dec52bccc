"""DAQP backend of the MPC: a dense dual active-set solver, warm-started from the previous active set.

What: `DaqpSolver.solve(qp)` hands the QP to DAQP (`pip install daqp`, C, dual active-set) as dense
matrices: rows of A with one unit entry become DAQP's cheap simple bounds, rows with l = u become
equality constraints, and when the QP's sparsity pattern is the one solved last the previous active
set is the starting point (`dual_start`), so a step that changes little takes a handful of
iterations. The returned increments are clipped into their box and the forces re-derived from the
dynamics rows, as for the OSQP backend. Unsolved problems raise `SolverFailure`.

Why: the MPC's QPs are small (≤ 22 increments, ≤ 8 contacts, a few hundred rows) and badly
conditioned (K_s J ≈ 2000 N/rad against joint weights ≈ 1). ADMM (OSQP) needs thousands of
iterations on the worst grasp steps; an active-set method factorises the active constraints exactly,
so its cost depends on how many constraints change, not on the conditioning. tools/bench_mpc.py
measures both side by side. The grasp Hessian is singular on the forces (‖G f‖² has rank ≤ 6);
DAQP's automatic proximal regularisation (`eps_prox < 0`) handles that.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import daqp
import numpy as np
from numpy.typing import NDArray

from coorgrasp_rt.mpc.qp import QP, QPSolution, SolverFailure

FloatArray = NDArray[np.float64]

SENSE_INEQUALITY = 0
SENSE_ACTIVE = 1
SENSE_EQUALITY = 5  # active + immutable
EXIT_OPTIMAL = 1
EXIT_SOFT_OPTIMAL = 2
EXIT_TEXT = {
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "overdetermined initial active set",
    -7: "time limit",
}
DEFAULT_SETTINGS: dict[str, Any] = {
    "primal_tol": 1e-7,
    "iter_limit": 2000,
    # the grasp Hessian is only semidefinite (forces enter through ‖G f‖² of rank ≤ 6): negative
    # selects DAQP's automatic proximal regularisation, which keeps the solution exact
    "eps_prox": -1e-6,
}


@dataclass(frozen=True)
class _Layout:
    """How one sparsity pattern maps to DAQP's input, computed once per pattern.

    DAQP takes bounds as [simple bounds on x_0..x_{n-1}; bounds of the general rows]: `ext_rows`
    picks, for each of those, the QP row it comes from (index m = "no bound", padded with ±inf) and
    `ext_scale` the factor 1/a of a simple-bound row a·x_j. `general` lists the rows of A kept as rows.
    """

    ext_rows: NDArray[np.int64]
    ext_scale: FloatArray
    general: NDArray[np.int64]
    box_vars: NDArray[np.int64]  # variables with a simple bound
    dynamics: slice | NDArray[np.int64] | None  # positions among the general rows of f − K_s J u = f_t


def _analyse(qp: QP) -> _Layout:
    A = qp.A.tocsc()  # the structural pattern (zeros included), so every QP of the pattern maps alike
    n_rows, n_vars = A.shape
    data_col = np.repeat(np.arange(n_vars), np.diff(A.indptr))
    data_row = A.indices.astype(np.int64)
    counts = np.bincount(data_row, minlength=n_rows)
    bound_row = np.full(n_vars, n_rows, dtype=np.int64)  # n_rows: the ±inf pad
    bound_scale = np.ones(n_vars)
    is_bound = np.zeros(n_rows, dtype=bool)
    for k in np.flatnonzero(counts[data_row] == 1):
        row, col, value = int(data_row[k]), int(data_col[k]), float(A.data[k])
        if bound_row[col] == n_rows and value > 0.0:
            bound_row[col] = row
            bound_scale[col] = 1.0 / value
            is_bound[row] = True
    general = np.flatnonzero(~is_bound)
    position = np.full(n_rows, -1, dtype=np.int64)
    position[general] = np.arange(general.size)
    dynamics = None
    if qp.has_block("dynamics"):
        dyn = np.arange(n_rows)[qp.block("dynamics").rows]
        if np.all(position[dyn] >= 0):
            dynamics = position[dyn]
            if dynamics.size and np.array_equal(dynamics, np.arange(dynamics[0], dynamics[0] + dynamics.size)):
                dynamics = slice(int(dynamics[0]), int(dynamics[0]) + dynamics.size)  # a view, not a copy
    return _Layout(
        ext_rows=np.concatenate([bound_row, general]),
        ext_scale=np.concatenate([bound_scale, np.ones(general.size)]),
        general=general,
        box_vars=np.flatnonzero(bound_row < n_rows),
        dynamics=dynamics,
    )


class DaqpSolver:
    """A DAQP solver for one phase's QPs (make one per phase), warm-started while the pattern repeats.

    settings: DAQP settings overriding `DEFAULT_SETTINGS` (e.g. `iter_limit`, or `time_limit` in s: DAQP
    checks it every few dozen iterations and then stops with exit flag −7, raised as SolverFailure
    "time limit", so the controller holds its command instead of overrunning the period).
    """

    def __init__(self, **settings: Any) -> None:
        self.settings = {**DEFAULT_SETTINGS, **settings}
        self._layouts: dict[tuple[object, ...], _Layout] = {}
        self._pattern: tuple[object, ...] | None = None
        self._active: NDArray[np.bool_] | None = None
        self.setups = 0

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from an empty active set)."""
        self._pattern = None
        self._active = None

    def _layout(self, qp: QP) -> tuple[tuple[object, ...] | None, _Layout]:
        key = (*qp.pattern, qp.A_dense.shape) if qp.pattern else None
        layout = self._layouts.get(key) if key is not None else None
        if layout is None:
            layout = _analyse(qp)
            if key is not None:
                if len(self._layouts) > 64:
                    self._layouts.clear()
                self._layouts[key] = layout
        return key, layout

    def solve(self, qp: QP) -> QPSolution:
        """Solve `qp`; raise SolverFailure unless DAQP reports it optimal."""
        start = time.perf_counter()
        key, layout = self._layout(qp)
        H = qp.P_dense
        n_vars = H.shape[0]
        A_general = qp.A_dense[layout.general]
        rows = layout.ext_rows
        lower = np.append(qp.l, -np.inf)[rows]
        upper = np.append(qp.u, np.inf)[rows]
        lower *= layout.ext_scale
        upper *= layout.ext_scale
        equality = upper <= lower
        sense = equality.astype(np.int32)
        sense *= SENSE_EQUALITY
        warm = key is not None and key == self._pattern and self._active is not None
        if warm:
            sense[self._active & ~equality] = SENSE_ACTIVE
        else:
            self.setups += 1
        f = np.asarray(qp.q, dtype=np.float64)
        try:
            x, _fval, exitflag, info = daqp.solve(H, f, A_general, upper, lower, sense, **self.settings)
            if warm and int(exitflag) not in (EXIT_OPTIMAL, EXIT_SOFT_OPTIMAL):
                # the previous active set may not suit this QP (e.g. overdetermined): start cold
                sense[sense == SENSE_ACTIVE] = SENSE_INEQUALITY
                x, _fval, exitflag, info = daqp.solve(H, f, A_general, upper, lower, sense, **self.settings)
                warm = False
        except (ValueError, TypeError) as exc:
            self.reset()
            raise SolverFailure(qp.kind, "setup error", None, str(exc)) from exc
        exitflag = int(exitflag)
        x = np.array(x, dtype=np.float64)
        if exitflag not in (EXIT_OPTIMAL, EXIT_SOFT_OPTIMAL) or not math.isfinite(float(x.sum())):  # NaN/inf anywhere
            self.reset()
            raise SolverFailure(qp.kind, EXIT_TEXT.get(exitflag, f"exit flag {exitflag}"), exitflag)
        self._active = np.asarray(info["lam"]) != 0.0
        self._pattern = key
        # clip into the simple bounds (DAQP meets them to its tolerance) and make the forces the
        # dynamics rows' prediction for the clipped increments (f = f_t + K_s J u exactly)
        box = layout.box_vars
        x[box] = np.minimum(np.maximum(x[box], lower[box]), upper[box])
        if layout.dynamics is not None:
            lay = qp.layout
            dyn = layout.dynamics
            bounds = lower[n_vars:]
            x[lay.forces] = bounds[dyn] - A_general[dyn, lay.increments] @ x[lay.increments]
        objective = float(0.5 * x @ (H @ x) + f @ x + qp.constant)
        return QPSolution(
            x=x,
            increments=x[qp.layout.increments].copy(),
            forces=x[qp.layout.forces].copy(),
            objective=objective,
            status="solved" if exitflag == EXIT_OPTIMAL else "solved (soft constraints relaxed)",
            iterations=int(info["iterations"]),
            solve_time=time.perf_counter() - start,
            setup=not warm,
        )
