"""ProxSuite back end: solves a built allocation problem to full accuracy.

Problem form, in the normalized variables x (muscles, then any extra variables)::

    min  1/2 x'Hx + c'x + sum_i cubic_i x_i^3      s.t.  A x = b,  lb <= x <= ub

* LP and QP: one ProxSuite dense solve (box constraints native), then a **polish** on the
  active set that ProxSuite identified: the bounds it reached are fixed and the equations are
  solved exactly for the free variables (a KKT solve for a QP, the minimum-norm correction
  for an LP, which keeps the LP objective because at an optimum the free variables' costs
  lie in the row space of their equality columns). The equilibrium residual then drops from
  ProxSuite's tolerance to round-off.
* cubic (J3): sequential QP. Each step solves, with ProxSuite, the QP of the cubic's second
  order model (Hessian 6 cubic_i x_i, floored at a small positive value so that the QP stays
  strictly convex where x_i = 0), then a backtracking line search on the true objective.
  Feasible iterates; the fixed point satisfies the cubic problem's KKT conditions. A Newton
  polish on the final active set finishes it.

ProxSuite's default eps_abs (1e-3) is far too loose here: :data:`EPS_ABS` is used.
Warm starts: one ProxSuite object per problem size is kept and updated sample after sample
with ``COLD_START_WITH_PREVIOUS_RESULT`` (previous primal-dual point, fresh proximal
parameters), which keeps every sample's iteration count low (see scripts/bench_allocation.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite

EPS_ABS = 1e-9
MAX_ITER = 10_000
BOUND_TOL = 1e-7  # a variable this close to a bound is taken as on it by the polish
CUBIC_HESSIAN_FLOOR = 1e-6
SQP_MAX_STEPS = 60
SQP_STEP_TOL = 1e-11
KKT_TOL = 1e-9  # stationarity and multiplier signs, relative to the largest gradient


@dataclass(frozen=True)
class QPData:
    """A problem in solver form (see the module docstring); cubic may be None."""

    H: np.ndarray
    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    cubic: np.ndarray | None = None


@dataclass(frozen=True)
class SolverOutput:
    x: np.ndarray
    status: str  # "solved", "max_iter", "primal_infeasible", "dual_infeasible", "not_run"
    iterations: int
    polished: bool


_STATUS = {
    proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED: "solved",
    proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: "max_iter",
    proxsuite.proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: "primal_infeasible",
    proxsuite.proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: "dual_infeasible",
}


class ProxSuiteSolver:
    """Keeps one ProxSuite dense QP per problem shape, warm-started from the last solve.

    Args:
        eps_abs: ProxSuite's absolute tolerance.
        warm_start: "cold_previous" (COLD_START_WITH_PREVIOUS_RESULT), "warm_previous"
            (WARM_START_WITH_PREVIOUS_RESULT) or "none" (fresh start every sample).
    """

    _GUESS = {
        "cold_previous": proxsuite.proxqp.InitialGuess.COLD_START_WITH_PREVIOUS_RESULT,
        "warm_previous": proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT,
        "none": proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS,
    }

    def __init__(self, eps_abs: float = EPS_ABS, warm_start: str = "cold_previous") -> None:
        if warm_start not in self._GUESS:
            raise ValueError(f"warm_start must be one of {', '.join(self._GUESS)}")
        self.eps_abs = eps_abs
        self.warm_start = warm_start
        self._qps: dict[tuple[int, int], list] = {}

    def _qp(self, n: int, n_eq: int):
        key = (n, n_eq)
        if key not in self._qps:
            qp = proxsuite.proxqp.dense.QP(n, n_eq, 0, True)
            qp.settings.eps_abs = self.eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = MAX_ITER
            qp.settings.verbose = False
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            self._qps[key] = [qp, False]
        return self._qps[key]

    def solve_qp(self, p: QPData, H: np.ndarray | None = None,
                 c: np.ndarray | None = None) -> SolverOutput:
        """One ProxSuite solve of the LP/QP part (H, c may override the problem's)."""
        H = p.H if H is None else H
        c = p.c if c is None else c
        entry = self._qp(len(c), p.A.shape[0])
        qp, initialized = entry
        if initialized and self.warm_start != "none":
            qp.settings.initial_guess = self._GUESS[self.warm_start]
            qp.update(H, c, p.A, p.b, None, None, None, p.lb, p.ub)
        else:
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.init(H, c, p.A, p.b, None, None, None, p.lb, p.ub)
            entry[1] = True
        qp.solve()
        status = _STATUS.get(qp.results.info.status, str(qp.results.info.status))
        return SolverOutput(qp.results.x.copy(), status, int(qp.results.info.iter), False)

    def solve(self, p: QPData) -> SolverOutput:
        """Solve the problem; LP/QP directly, cubic by sequential QP; then polish."""
        if p.cubic is None:
            out = self.solve_qp(p)
            if out.status != "solved":
                return out
            x = polish(p, out.x)
            return SolverOutput(x if x is not None else out.x, "solved", out.iterations,
                                x is not None)
        return self._solve_cubic(p)

    def _solve_cubic(self, p: QPData) -> SolverOutput:
        w = p.cubic
        first = self.solve_qp(p)  # the linear part alone gives a feasible start
        if first.status != "solved":
            return first
        x = np.clip(first.x, p.lb, p.ub)
        iterations = first.iterations
        for _ in range(SQP_MAX_STEPS):
            grad = p.c + p.H @ x + 3.0 * w * x**2
            hess = p.H + np.diag(np.maximum(6.0 * w * x, CUBIC_HESSIAN_FLOOR))
            step = self.solve_qp(p, H=hess, c=grad - hess @ x)
            iterations += step.iterations
            if step.status != "solved":
                return SolverOutput(x, step.status, iterations, False)
            d = np.clip(step.x, p.lb, p.ub) - x
            t, f0, slope = 1.0, objective(p, x), grad @ d
            while objective(p, x + t * d) > f0 + 1e-4 * t * slope and t > 1e-8:
                t *= 0.5
            x = x + t * d
            polished = polish(p, x)  # Newton on the active set: done if it is optimal
            if polished is not None and kkt_violation(p, polished) < KKT_TOL:
                return SolverOutput(polished, "solved", iterations, True)
            if np.max(np.abs(t * d)) < SQP_STEP_TOL:
                break
        ok = kkt_violation(p, x) < KKT_TOL
        return SolverOutput(x, "solved" if ok else "max_iter", iterations, False)


def objective(p: QPData, x: np.ndarray) -> float:
    """Value of the (normalized) objective at x."""
    value = 0.5 * x @ p.H @ x + p.c @ x
    if p.cubic is not None:
        value += p.cubic @ x**3
    return float(value)


def polish(p: QPData, x: np.ndarray) -> np.ndarray | None:
    """Refine x on its active set so that A x = b holds to round-off (None if it cannot).

    Variables within BOUND_TOL of a bound are fixed there; the others are solved for (KKT
    Newton for a QP or the cubic, minimum-norm correction for an LP). A variable that the
    solve pushes past a bound is fixed on it and the solve repeated.
    """
    at_lb = x <= p.lb + BOUND_TOL
    at_ub = x >= p.ub - BOUND_TOL
    quadratic = p.cubic is not None or bool(np.any(p.H))
    for _ in range(len(x)):
        free = ~(at_lb | at_ub)
        y = np.where(at_lb, p.lb, np.where(at_ub, p.ub, x))
        y = _solve_free(p, y, free, quadratic)
        below, above = y < p.lb - 1e-12, y > p.ub + 1e-12
        if not (below.any() or above.any()):
            break
        at_lb |= below
        at_ub |= above
    else:
        return None
    if np.max(np.abs(p.A @ y - p.b)) > max(np.max(np.abs(p.A @ x - p.b)), 1e-12):
        return None
    return np.clip(y, p.lb, p.ub)


def _solve_free(p: QPData, y: np.ndarray, free: np.ndarray, quadratic: bool) -> np.ndarray:
    y = y.copy()
    A_free = p.A[:, free]
    if not quadratic:
        y[free] += np.linalg.lstsq(A_free, p.b - p.A @ y, rcond=None)[0]
        return y
    m, k = A_free.shape[0], int(free.sum())
    for _ in range(8):  # Newton on the equality-constrained free subproblem
        hess = p.H[np.ix_(free, free)].copy()
        grad = p.c[free] + p.H[free] @ y
        if p.cubic is not None:
            hess += np.diag(6.0 * p.cubic[free] * y[free])
            grad += 3.0 * p.cubic[free] * y[free] ** 2
        kkt = np.block([[hess, A_free.T], [A_free, np.zeros((m, m))]])
        rhs = np.concatenate([-grad, p.b - p.A @ y])
        step = np.linalg.lstsq(kkt, rhs, rcond=None)[0][:k]
        y[free] += step
        if np.max(np.abs(step), initial=0.0) < 1e-15:
            break
    return y


def kkt_violation(p: QPData, x: np.ndarray) -> float:
    """Largest violation of the KKT conditions at x (relative to the largest gradient entry).

    Multipliers of A x = b by least squares on the free variables; bound multipliers are the
    rest of the gradient, which must be >= 0 at a lower bound and <= 0 at an upper bound.
    """
    grad = p.c + p.H @ x
    if p.cubic is not None:
        grad = grad + 3.0 * p.cubic * x**2
    at_lb = x <= p.lb + BOUND_TOL
    at_ub = x >= p.ub - BOUND_TOL
    free = ~(at_lb | at_ub)
    y = np.linalg.lstsq(p.A[:, free].T, -grad[free], rcond=None)[0] if free.any() \
        else np.linalg.lstsq(p.A.T, -grad, rcond=None)[0]
    z = grad + p.A.T @ y
    violation = np.concatenate([np.abs(z[free]), np.maximum(-z[at_lb], 0.0),
                                np.maximum(z[at_ub], 0.0), [np.max(np.abs(p.A @ x - p.b))]])
    return float(violation.max() / max(np.max(np.abs(grad)), 1e-12))
