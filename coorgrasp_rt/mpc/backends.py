"""Choosing the MPC's QP backend by name: DAQP (default, dense active set) or OSQP (sparse ADMM).

Both take the same `QP` and return the same `QPSolution` or raise `SolverFailure`; see
`coorgrasp_rt.mpc.daqp_backend` for why DAQP is the control loop's default.
"""

from __future__ import annotations

from typing import Protocol

from coorgrasp_rt.mpc.daqp_backend import DaqpSolver
from coorgrasp_rt.mpc.osqp_backend import OsqpSolver
from coorgrasp_rt.mpc.problems import DEFAULT_FACETS, OSQP_DEFAULT_FACETS
from coorgrasp_rt.mpc.qp import QP, QPSolution

BACKENDS = ("daqp", "osqp")
DEFAULT_BACKEND = "daqp"


class QPSolver(Protocol):
    """What the controller needs of a backend."""

    def solve(self, qp: QP) -> QPSolution: ...

    def reset(self) -> None: ...


def make_solver(name: str, time_limit: float | None = None) -> QPSolver:
    """A fresh solver for one phase: `name` in BACKENDS; `time_limit` [s] bounds each solve."""
    if name == "daqp":
        return DaqpSolver(**({"time_limit": time_limit} if time_limit is not None else {}))
    if name == "osqp":
        return OsqpSolver(accept_inaccurate=True, **({"time_limit": time_limit} if time_limit is not None else {}))
    raise ValueError(f"unknown QP backend {name!r}; expected one of {', '.join(BACKENDS)}")


def default_facets(name: str) -> int:
    """The friction-cone facet count a backend is used with by default (see `DEFAULT_FACETS`)."""
    return OSQP_DEFAULT_FACETS if name == "osqp" else DEFAULT_FACETS
