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

from kneepin.exceptions import UnknownName

EPS_ABS = 1e-9
MAX_ITER = 10_000
DUALITY_GAP_TOL = 1e-10  # objectives are scaled to order one
BOUND_TOL = 1e-7  # a variable this close to a bound is taken as on it by the polish
CUBIC_HESSIAN_FLOOR = 1e-6
SQP_MAX_STEPS = 60
SQP_STEP_TOL = 1e-11
DUAL_SIMPLEX_PIVOTS = 8  # repairs tried on the previous sample's basis before ProxSuite
KKT_TOL = 1e-9  # stationarity and multiplier signs, relative to the largest gradient
MULTIPLIER_TOL = 1e-8  # a ProxSuite bound multiplier beyond this marks its bound active
OBJECTIVE_TOL = 1e-7  # relative objective increase that rejects a polish (a wrong active
# set costs far more: 1-60 % was seen; ProxSuite's own answer is good to ~1e-8)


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
    row_scale: np.ndarray | None = None  # equilibrium rows were divided by it (N m per unit)


@dataclass(frozen=True)
class SolverOutput:
    """x, status ("solved", "max_iter", "primal_infeasible", ...), ProxSuite iterations (0:
    solved exactly on the previous sample's active set), whether polished, bound multipliers."""

    x: np.ndarray
    status: str
    iterations: int
    polished: bool
    z: np.ndarray | None = None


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
            raise UnknownName("warm start", warm_start, list(self._GUESS))
        self.eps_abs = eps_abs
        self.warm_start = warm_start
        self._qps: dict[tuple[int, int], list] = {}
        # last active set (at lower, at upper bound) and solution, per problem shape
        self._active: dict[tuple[int, int, bool], tuple[np.ndarray, ...]] = {}

    def _qp(self, n: int, n_eq: int):
        key = (n, n_eq)
        if key not in self._qps:
            qp = proxsuite.proxqp.dense.QP(n, n_eq, 0, True)
            qp.settings.eps_abs = self.eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = MAX_ITER
            qp.settings.verbose = False
            # without it ProxSuite may stop on primal/dual residuals with an LP's duality
            # gap still open (a wrong vertex, 0.2 % above the optimum, was seen)
            qp.settings.check_duality_gap = True
            qp.settings.eps_duality_gap_abs = DUALITY_GAP_TOL
            qp.settings.eps_duality_gap_rel = 0.0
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
        return SolverOutput(qp.results.x.copy(), status, int(qp.results.info.iter), False,
                            qp.results.z.copy())

    def solve(self, p: QPData) -> SolverOutput:
        """Solve the problem, exactly when it can.

        First the previous sample's active set (same problem shape) is tried: the bounds it
        had are fixed, the rest solved exactly, and the answer kept only if it satisfies the
        KKT conditions (along a trial this succeeds on most samples). Otherwise ProxSuite
        (LP/QP) or the sequential QP (cubic), then the polish.
        """
        key = (len(p.c), p.A.shape[0], p.cubic is not None)
        previous = self._active.get(key)
        if previous is not None:
            found = active_set_solve(p, *previous)
            if found is not None:
                self._active[key] = found
                return SolverOutput(found[2], "solved", 0, True)
        out = self.solve_qp(p) if p.cubic is None else self._solve_cubic(p)
        if out.status == "solved" and p.cubic is None:
            x = polish(p, out.x, out.z)
            out = SolverOutput(x if x is not None else out.x, "solved", out.iterations,
                               x is not None, out.z)
        if p.cubic is None and not np.any(p.H) and not (out.status == "solved" and out.polished):
            out = highs_fallback(p, out)  # a degenerate LP ProxSuite could not finish
        if out.status == "solved" and out.polished:
            self._active[key] = (out.x <= p.lb, out.x >= p.ub, out.x)
        return out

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
            polished = polish(p, x, step.z)  # Newton on the active set: done if optimal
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


def polish(p: QPData, x: np.ndarray, z: np.ndarray | None = None) -> np.ndarray | None:
    """Refine x on its active set so that A x = b holds to round-off (None if it cannot).

    A variable is on a bound if it lies within BOUND_TOL (then 1e-10, then 0) of it, or (first
    tries) if the bound multiplier z says so (z < 0: lower, z > 0: upper); the others are
    solved for (KKT Newton for a QP or the cubic, minimum-norm correction for an LP); for
    an LP, a last try frees a basis: the columns of smallest |z| that span A's rows. A
    variable that the solve pushes past a bound is fixed on it and the solve repeated. A
    result is kept if its residual is round-off and it does not raise the objective (else the
    active set was wrong).
    """
    # a degenerate vertex may need a variable within BOUND_TOL of its bound: tighter tries
    candidates = [(x <= p.lb + tol, x >= p.ub - tol) for tol in (BOUND_TOL, 1e-10, 0.0)]
    at_lb, at_ub = candidates[0]
    if z is not None and len(z) == len(x):
        nearer_lb = x - p.lb <= p.ub - x
        by_z = ((z < -MULTIPLIER_TOL) & nearer_lb, (z > MULTIPLIER_TOL) & ~nearer_lb)
        # the multipliers alone name the basis of a degenerate vertex (basic variables may
        # sit on a bound); with the distances they catch what the multipliers miss
        candidates[:0] = [(at_lb | by_z[0], at_ub | by_z[1]), by_z]
    if z is not None and len(z) == len(x) and not (p.cubic is not None or np.any(p.H)):
        candidates.append(_basis(p, x, z))
    strict = 1e-12 * max(1.0, np.max(np.abs(p.b)))
    reference = objective(p, np.clip(x, p.lb, p.ub))  # x is within EPS_ABS of the box
    limit = reference + OBJECTIVE_TOL * max(1.0, abs(reference))
    for lower, upper in candidates:
        y = _fixed_set_solve(p, x, lower.copy(), upper.copy())
        if y is not None and np.max(np.abs(p.A @ y - p.b)) <= strict \
                and objective(p, y) <= limit:
            return y
    return None


def _basis(p: QPData, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of a degenerate LP vertex: free the columns of smallest |z| (the basic ones have
    zero reduced cost) until they span A's rows; the rest go to their nearer bound."""
    free = np.zeros(len(x), bool)
    rank = 0
    for i in np.argsort(np.abs(z), kind="stable"):
        trial = free.copy()
        trial[i] = True
        if np.linalg.matrix_rank(p.A[:, trial]) > rank:
            free, rank = trial, rank + 1
            if rank == p.A.shape[0]:
                break
    nearer_lb = x - p.lb <= p.ub - x
    return ~free & nearer_lb, ~free & ~nearer_lb


def active_set_solve(p: QPData, at_lb: np.ndarray, at_ub: np.ndarray,
                     start: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """The exact optimum on a given active set (Newton from ``start``), or None if it is not
    optimal there. Returns (at lower bound, at upper bound, x): the active set to reuse next
    (an LP's may have moved by dual-simplex pivots) and the solution."""
    free = ~(at_lb | at_ub)
    if p.cubic is None and free.sum() == p.A.shape[0] and not np.any(p.H):
        return _lp_vertex(p, at_lb, at_ub, free)
    y = _fixed_set_solve(p, start, at_lb.copy(), at_ub.copy(), grow=False)
    if y is None or np.max(np.abs(p.A @ y - p.b)) > 1e-12 * max(1.0, np.max(np.abs(p.b))):
        return None
    return (at_lb, at_ub, y) if kkt_violation(p, y) < KKT_TOL else None


def _lp_vertex(p: QPData, at_lb: np.ndarray, at_ub: np.ndarray,
               free: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """An LP's optimal vertex from a square basis (the previous sample's): x_B from the
    equations, reduced costs z = c + A'y with z_B = 0. A basis whose x_B left the box but whose
    reduced costs keep the bounds' signs is repaired by a few bounded dual-simplex pivots (the
    load changed, the costs did not much). None if that does not end optimal."""
    at_ub = at_ub & ~free
    basic = list(np.flatnonzero(free))
    tol = KKT_TOL * max(np.max(np.abs(p.c)), 1e-12)
    for _ in range(DUAL_SIMPLEX_PIVOTS + 1):
        nonbasic = np.ones(len(p.c), bool)
        nonbasic[basic] = False
        x = np.where(at_ub, p.ub, p.lb)
        basis = p.A[:, basic]
        try:
            x[basic] = np.linalg.solve(basis, p.b - p.A[:, nonbasic] @ x[nonbasic])
            y = np.linalg.solve(basis.T, -p.c[basic])
        except np.linalg.LinAlgError:
            return None
        z = p.c + p.A.T @ y
        lower, upper = nonbasic & ~at_ub, nonbasic & at_ub
        if np.any(z[lower] < -tol) or np.any(z[upper] > tol):
            return None  # not dual feasible: leave it to ProxSuite
        below = x[basic] < p.lb[basic] - 1e-12
        above = x[basic] > p.ub[basic] + 1e-12
        if not (below.any() or above.any()):
            return nonbasic & ~at_ub, nonbasic & at_ub, np.clip(x, p.lb, p.ub)
        # leaving: the most violated basic variable; entering: the bounded ratio test
        violation = np.where(below, p.lb[basic] - x[basic], np.where(above,
                             x[basic] - p.ub[basic], 0.0))
        r = int(np.argmax(violation))
        alpha = np.linalg.solve(basis, p.A)[r]  # row r of the tableau B^-1 A
        increase = bool(below[r])  # x_r must increase to reach its lower bound
        sign = -1.0 if increase else 1.0
        eligible = nonbasic & (((sign * alpha > 1e-12) & lower) | ((sign * alpha < -1e-12)
                                                                  & upper))
        if not eligible.any():
            return None  # the load cannot be held: primal infeasible
        ratios = np.where(eligible, np.abs(z) / np.maximum(np.abs(alpha), 1e-300), np.inf)
        entering = int(np.argmin(ratios))
        leaving = basic[r]
        at_ub = at_ub.copy()
        at_ub[leaving] = not increase
        at_ub[entering] = False
        basic[r] = entering
    return None


def _fixed_set_solve(p: QPData, x: np.ndarray, at_lb: np.ndarray, at_ub: np.ndarray,
                     grow: bool = True) -> np.ndarray | None:
    """Fix the flagged bounds, solve for the rest; with grow, fix any variable pushed past a
    bound and solve again. None if the result leaves the box."""
    quadratic = p.cubic is not None or bool(np.any(p.H))
    for _ in range(len(x) if grow else 1):
        free = ~(at_lb | at_ub)
        y = np.where(at_lb, p.lb, np.where(at_ub, p.ub, x))
        with np.errstate(over="ignore", invalid="ignore"):
            y = _solve_free(p, y, free, quadratic)
        if not np.all(np.isfinite(y)):
            return None
        below, above = y < p.lb - 1e-12, y > p.ub + 1e-12
        if not (below.any() or above.any()):
            return np.clip(y, p.lb, p.ub)
        at_lb |= below
        at_ub |= above
    return None


def _solve_free(p: QPData, y: np.ndarray, free: np.ndarray, quadratic: bool) -> np.ndarray:
    """Solve A x = b for the free variables: minimum-norm correction (LP) or the
    equality-constrained Newton step (one for a QP, iterated for the cubic). The Hessians here
    are diagonal, so each step is a Schur-complement solve of the size of A's rows."""
    y = y.copy()
    A_free = p.A[:, free]
    if np.count_nonzero(p.H - np.diag(np.diag(p.H))):
        raise ValueError("the polish handles diagonal Hessians only")
    if not quadratic:
        y[free] += np.linalg.lstsq(A_free, p.b - p.A @ y, rcond=None)[0]
        return y
    h_diag = np.diag(p.H)[free]
    for _ in range(1 if p.cubic is None else 30):
        if np.max(np.abs(y[free]), initial=0.0) > 1e6:  # diverging: not this active set
            y[free] = np.nan
            break
        grad = p.c[free] + h_diag * y[free]
        hess = h_diag.copy()
        if p.cubic is not None:
            hess += 6.0 * p.cubic[free] * y[free]
            grad += 3.0 * p.cubic[free] * y[free] ** 2
        hess = np.maximum(hess, max(CUBIC_HESSIAN_FLOOR, 1e-6 * np.max(hess, initial=0.0)))
        # min 1/2 d'D d + g'd  s.t.  A_F d = r:  d = D^-1 (A_F' lam - g)
        r = p.b - p.A @ y
        scaled = A_free / hess
        schur, rhs = scaled @ A_free.T, r + scaled @ grad
        try:
            lam = np.linalg.solve(schur, rhs)
        except np.linalg.LinAlgError:  # fewer free variables than equations
            lam = np.linalg.lstsq(schur, rhs, rcond=None)[0]
        step = (A_free.T @ lam - grad) / hess
        y[free] += step
        if not np.all(np.isfinite(y)):
            break
        if np.max(np.abs(step), initial=0.0) < 1e-14 * max(1.0, np.max(np.abs(y))):
            break
    return y


def kkt_violation(p: QPData, x: np.ndarray) -> float:
    """Largest violation of the KKT conditions at x (relative to the largest gradient entry).

    Multipliers y of A x = b make the reduced gradient z = grad + A'y zero on the free
    variables, >= 0 at a lower bound and <= 0 at an upper bound. Least squares on the free
    variables gives them when they are unique; when fewer variables are free than there are
    equations they are not, and a small LP looks for signs-respecting ones.
    """
    grad = p.c + p.H @ x
    if p.cubic is not None:
        grad = grad + 3.0 * p.cubic * x**2
    at_lb = x <= p.lb + BOUND_TOL
    at_ub = (x >= p.ub - BOUND_TOL) & ~at_lb
    free = ~(at_lb | at_ub)
    scale = max(np.max(np.abs(grad)), 1e-12)
    primal = np.max(np.abs(p.A @ x - p.b)) / max(1.0, np.max(np.abs(p.b)))  # rows ~ 1

    def violation(y: np.ndarray) -> float:
        z = grad + p.A.T @ y
        return float(max(np.max(np.abs(z[free]), initial=0.0),
                         np.max(-z[at_lb], initial=0.0), np.max(z[at_ub], initial=0.0)))

    rows = p.A[:, free].T if free.any() else p.A.T
    y = np.linalg.lstsq(rows, -(grad[free] if free.any() else grad), rcond=None)[0]
    best = violation(y) / scale
    if best > KKT_TOL and free.sum() < p.A.shape[0]:
        best = min(best, _kkt_lp(p, grad, free, at_lb, at_ub) / scale)
    return float(max(best, primal))


def _kkt_lp(p: QPData, grad: np.ndarray, free, at_lb, at_ub) -> float:
    """min t over multipliers y: |z_free| <= t, z_lb >= -t, z_ub <= t (z = grad + A'y)."""
    from scipy.optimize import linprog

    m = p.A.shape[0]
    At = p.A.T
    blocks, rhs = [], []
    for mask, signs in ((free, (1, -1)), (at_lb, (-1,)), (at_ub, (1,))):
        for sign in signs:
            if mask.any():  # sign * z_i <= t
                blocks.append(np.hstack([sign * At[mask], -np.ones((mask.sum(), 1))]))
                rhs.append(-sign * grad[mask])
    res = linprog(np.r_[np.zeros(m), 1.0], A_ub=np.vstack(blocks), b_ub=np.concatenate(rhs),
                  bounds=[(None, None)] * m + [(0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else float("inf")


def highs_fallback(p: QPData, failed: SolverOutput) -> SolverOutput:
    """Solve an LP with HiGHS (scipy) when ProxSuite did not reach a polished vertex, then
    polish that vertex. Keeps ProxSuite's status if HiGHS finds no solution either."""
    from scipy.optimize import linprog

    res = linprog(p.c, A_eq=p.A, b_eq=p.b, bounds=np.column_stack([p.lb, p.ub]),
                  method="highs", options={"primal_feasibility_tolerance": 1e-10,
                                           "dual_feasibility_tolerance": 1e-10})
    if res.status != 0:
        status = "primal_infeasible" if res.status == 2 else failed.status
        return SolverOutput(failed.x, status, failed.iterations, False, failed.z)
    z = -(res.lower.marginals + res.upper.marginals)  # ProxSuite's sign: < 0 at a lower bound
    x = polish(p, res.x, z)
    return SolverOutput(x if x is not None else np.clip(res.x, p.lb, p.ub), "solved",
                        failed.iterations, x is not None, z)
