"""QP/LP solving for the controllers. This package is the only place that imports osqp."""

from dwqc_cli.solver.qp import DEFAULT_SETTINGS, Pattern, QPProblem, QPSolution, solve_lp

__all__ = ["DEFAULT_SETTINGS", "Pattern", "QPProblem", "QPSolution", "solve_lp"]
