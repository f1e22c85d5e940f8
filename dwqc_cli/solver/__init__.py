"""QP/LP solving for the controllers and the planning layer. This package is the only place that
imports osqp or drives HiGHS directly."""

from dwqc_cli.solver.lp import LinearProgram, solve_lp
from dwqc_cli.solver.qp import DEFAULT_SETTINGS, Pattern, QPProblem, QPSolution

__all__ = ["DEFAULT_SETTINGS", "LinearProgram", "Pattern", "QPProblem", "QPSolution", "solve_lp"]
