"""One-step model-predictive grasping control (paper §IV-C): problem builders and QP backends.

Build and solve are separate: `build_approach_qp(ApproachInputs)`, `build_grasp_qp(GraspInputs)` and
`build_balance_qp(positions, frames)` return an inspectable `QP`; `DaqpSolver().solve(qp)` (control
loop default: dense active set, warm-started), `OsqpSolver().solve(qp)` (sparse ADMM, warm-started,
values updated in place) — both on the polyhedral cone, picked by name with `make_solver` — or
`SlsqpReference().solve(qp)` (true cone, for tests and benchmarks) return a `QPSolution` or raise
`SolverFailure`. `balance_test` wraps the phase-transition
criterion, `desired_force` is the F_des schedule of Eq. 19.
"""

from coorgrasp_rt.mpc.backends import BACKENDS, DEFAULT_BACKEND, QPSolver, default_facets, make_solver
from coorgrasp_rt.mpc.balance import (
    BALANCE_FACETS,
    BALANCE_THRESHOLD,
    BalanceResult,
    BalanceSolver,
    balance_test,
    nnls_balance_forces,
)
from coorgrasp_rt.mpc.daqp_backend import DaqpSolver
from coorgrasp_rt.mpc.osqp_backend import OsqpSolver
from coorgrasp_rt.mpc.problems import (
    DEFAULT_FACETS,
    F_APPR,
    FORCE_SUM_WEIGHT,
    MU_SIM,
    OSQP_DEFAULT_FACETS,
    ApproachInputs,
    GraspInputs,
    approach_force_limit,
    build_approach_qp,
    build_balance_qp,
    build_grasp_qp,
    desired_force,
    grasp_joint_weights,
    replace_inputs,
)
from coorgrasp_rt.mpc.qp import QP, ConstraintBlock, FrictionCone, QPSolution, SolverFailure, VariableLayout
from coorgrasp_rt.mpc.slsqp_reference import SlsqpReference, true_cone_violation

__all__ = [
    "BACKENDS",
    "BALANCE_FACETS",
    "BALANCE_THRESHOLD",
    "DEFAULT_BACKEND",
    "DEFAULT_FACETS",
    "FORCE_SUM_WEIGHT",
    "F_APPR",
    "MU_SIM",
    "OSQP_DEFAULT_FACETS",
    "QP",
    "ApproachInputs",
    "BalanceResult",
    "BalanceSolver",
    "ConstraintBlock",
    "DaqpSolver",
    "FrictionCone",
    "GraspInputs",
    "OsqpSolver",
    "QPSolution",
    "QPSolver",
    "SlsqpReference",
    "SolverFailure",
    "VariableLayout",
    "approach_force_limit",
    "balance_test",
    "build_approach_qp",
    "build_balance_qp",
    "build_grasp_qp",
    "default_facets",
    "desired_force",
    "grasp_joint_weights",
    "make_solver",
    "nnls_balance_forces",
    "replace_inputs",
    "true_cone_violation",
]
