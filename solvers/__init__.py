"""Numerical building blocks of softctl's controllers (``softctl.solvers``).

- :class:`OnlineLinearRegression`: online least squares ``y ~ W^T phi`` with a
  trust region on every step (the paper's eq. 2.11-2.12), by damped
  Gauss-Newton (Levenberg-Marquardt), recursive least squares with
  forgetting, or the normalised gradient.
- :class:`ParametricQP`: a QP written once from CasADi expressions, solved by
  OSQP (set up once, updated, warm-started), cvxpy or CasADi's qpsol.
- :class:`OCP`: optimal control over a horizon of any discrete CasADi step, by multiple
  shooting (:mod:`softctl.solvers.shooting`), solved by the real-time iteration, SQP or IPOPT.

Solvers know nothing of plants or tasks.
"""

from .ocp import OCP, OCP_SOLVERS, OCPSolution, OCPSolver
from .online_regression import UPDATE_RULES, OnlineLinearRegression
from .qp import QP_BACKENDS, ParametricQP, QPSolution

__all__ = ["OnlineLinearRegression", "UPDATE_RULES", "ParametricQP", "QPSolution", "QP_BACKENDS",
           "OCP", "OCPSolver", "OCPSolution", "OCP_SOLVERS"]
