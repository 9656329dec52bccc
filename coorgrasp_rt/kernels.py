"""The per-step MPC arithmetic: the C kernels of `_kernels.c` when built, their numpy twins otherwise.

What: `grasp_matrix`, `wrench`, `condense` and `expand` (see `_kernels.c` for what each computes). They
write into arrays the caller owns (float64, C-contiguous; index arrays int64), so a control step
allocates almost nothing.

Why two implementations: the C module is built at install time when a compiler is there
(`setup.py`, optional); without one, or with COORGRASP_NO_KERNELS=1 in the environment, the numpy
twins below run instead. They are the readable statement of the same formulas, and the tests hold the
two equal on random inputs. `BACKEND` says which is in use.
"""

from __future__ import annotations

import math
import os
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.int64]

ARM_CM_PER_M = 100.0
"""Lever arms in cm (moments in N·cm), as contact.MOMENT_ARM_CM_PER_M; _kernels.c has the same constant."""


def _load() -> ModuleType | None:
    if os.environ.get("COORGRASP_NO_KERNELS", "") not in ("", "0"):
        return None
    try:
        from coorgrasp_rt import _kernels  # type: ignore[attr-defined]
    except ImportError:
        return None
    return _kernels


def grasp_matrix_numpy(positions: FloatArray, frames: FloatArray, G: FloatArray, H: FloatArray | None = None) -> None:
    """G (6 × 3m) of Eq. 1 into `G` (moments in N·cm about the centroid); 2GᵀG into `H` if given."""
    p = positions.reshape(-1, 3)
    m = p.shape[0]
    if m == 0:
        return
    arms = np.repeat((p - p.sum(axis=0) / m) * ARM_CM_PER_M, 3, axis=0).T  # (3, 3m)
    rows = frames.reshape(3 * m, 3).T  # column 3i + k: frame row k of contact i
    G[:3] = rows
    G[3] = arms[1] * rows[2] - arms[2] * rows[1]
    G[4] = arms[2] * rows[0] - arms[0] * rows[2]
    G[5] = arms[0] * rows[1] - arms[1] * rows[0]
    if H is not None:
        np.matmul(G.T, G, out=H)
        H *= 2.0


def wrench_numpy(G: FloatArray, forces: FloatArray, out: FloatArray) -> tuple[float, float]:
    """w̄ of Eq. 2 into `out` (6); returns (‖w̄‖, ‖G f‖²). A part with a zero denominator is 0."""
    m = forces.size // 3
    per_contact = (G * forces).reshape(6, m, 3).sum(axis=2)  # (6, m)
    totals = per_contact.sum(axis=1)
    denominators = np.sqrt((per_contact**2).reshape(2, 3, m).sum(axis=1)).sum(axis=1)
    for part in (0, 1):
        rows = slice(3 * part, 3 * part + 3)
        out[rows] = totals[rows] / denominators[part] if denominators[part] > 1e-12 else 0.0
    return math.sqrt(float(out @ out)), float(totals @ totals)


_FNV_OFFSET, _FNV_PRIME, _MASK = 1469598103934665603, 1099511628211, (1 << 64) - 1


def condense_numpy(
    P: FloatArray,
    q: FloatArray,
    A: FloatArray,
    l: FloatArray,  # noqa: E741 (OSQP's name)
    u: FloatArray,
    n: int,
    free: IndexArray,
    fixed: IndexArray,
    H: FloatArray,
    g: FloatArray,
    Ac: FloatArray,
    upper: FloatArray,
    lower: FloatArray,
) -> int:
    """The QP over [u; f] (rows: dynamics f + B u = f_t, joint box, rows on f alone) over u_free alone.

    With f0 = f_t − B_X u_X (u_X: the pinned increments at their bounds) and f = f0 − B_F u_F:
    H = P_uu,FF + B_Fᵀ P_ff B_F, g = q_F − B_Fᵀ (P_ff f0 + q_f); the rows l_r ≤ A_f f ≤ u_r become
    A_f f0 − u_r ≤ (A_f B_F) u_F ≤ A_f f0 − l_r after the joint box of u_F. Returns a signature of the
    rows with upper ≤ lower (equalities), so a warm start can tell when they changed.
    """
    dyn = P.shape[0] - n
    first = dyn + n
    B = A[:dyn, :n]
    f0 = l[:dyn] - B[:, fixed] @ l[dyn + fixed]
    BF = B[:, free]
    P_ff = P[n:, n:]
    H[:] = P[np.ix_(free, free)] + BF.T @ (P_ff @ BF)
    g[:] = q[free] - BF.T @ (P_ff @ f0 + q[n:])
    A_f = A[first:, n:]
    Ac[:] = A_f @ BF
    at_f0 = A_f @ f0
    nf = free.size
    upper[:nf], lower[:nf] = u[dyn + free], l[dyn + free]
    upper[nf:], lower[nf:] = at_f0 - l[first:], at_f0 - u[first:]
    signature = _FNV_OFFSET
    for k in np.flatnonzero(upper <= lower):
        signature = ((signature ^ (int(k) + 1)) * _FNV_PRIME) & _MASK
    return signature


def expand_numpy(
    x_free: FloatArray,
    free: IndexArray,
    fixed: IndexArray,
    A: FloatArray,
    l: FloatArray,  # noqa: E741
    u: FloatArray,
    P: FloatArray,
    q: FloatArray,
    constant: float,
    n: int,
    x: FloatArray,
) -> float:
    """x = [u; f] into `x`: u_F clipped into its box, pinned u at their bound, f = f_t − B u; returns the
    cost ½xᵀPx + qᵀx + constant (NaN if x_free is not finite)."""
    dyn = q.size - n
    x[fixed] = l[dyn + fixed]
    x[free] = np.minimum(np.maximum(x_free, l[dyn + free]), u[dyn + free])
    x[n:] = l[:dyn] - A[:dyn, :n] @ x[:n]
    if not math.isfinite(float(x_free.sum())):
        return math.nan
    return float(0.5 * x @ (P @ x) + q @ x + constant)


_c = _load()
BACKEND = "c" if _c is not None else "numpy"
"""Which implementation runs: "c" (the compiled `_kernels`) or "numpy" (the twins above)."""

if _c is not None:
    grasp_matrix = _c.grasp_matrix
    wrench = _c.wrench
    condense = _c.condense
    expand = _c.expand
else:
    grasp_matrix = grasp_matrix_numpy
    wrench = wrench_numpy
    condense = condense_numpy
    expand = expand_numpy
