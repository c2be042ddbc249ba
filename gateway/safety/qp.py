"""The safety QP (paper eq. 26, sign-corrected) in one input u: exact closed form and OSQP.

    u* = argmin (u - u_nom)^2 + w s + s^2    s.t.   u - s <= upper,   u + s >= lower,
                                                    u_min <= u <= u_max,   s >= 0

Each HOCBF row `a u <= b` is an upper bound b/a on u when a > 0 (a ceiling, upright) and a lower bound
when a < 0 (a floor, upright); in one variable all upper bounds combine into their minimum and all lower
bounds into their maximum, so two barrier rows carry any number of barriers. The limits are hard. The
slack s (units of u) on the barrier rows is penalised exactly (w > 2 (u_max - u_min) exceeds any
multiplier of the projection), so s = 0 whenever the barriers and limits can all hold, and otherwise
u* is the least-violating input (minimum max-violation), flagged `infeasible`.

Because the cost is a projection, clipping u_nom to the limits first changes nothing, and the solution
in closed form is: project onto [max(lower, u_min), min(upper, u_max)] when that interval is not empty;
else the limit nearest the barrier interval; else (the barriers conflict) the midpoint of the two
barrier bounds, clipped to the limits. With only a ceiling this is the paper's `min(u_nom, b / a)`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

OSQP_INFTY = 1e30
OSQP_EPS = 1e-9  # eps_abs = eps_rel; gives ~3e-9 agreement with the closed form in u
SLACK_TOLERANCE = 1e-7  # per unit of (u_max - u_min): an OSQP slack above this flags infeasibility


class QpSolution(NamedTuple):
    """u (the safe input), slack (max violation of the barrier bounds, units of u), infeasible,
    and `ok` (False only when OSQP did not report "solved")."""

    value: float
    slack: float
    infeasible: bool
    ok: bool = True


def solve_closed_form(nominal: float, lower: float, upper: float, u_min: float, u_max: float) -> QpSolution:
    """Exact solution of the QP above (lower may be -inf, upper +inf; u_min <= u_max)."""
    u_nom = u_min if nominal < u_min else (u_max if nominal > u_max else nominal)
    if lower <= upper:
        lo = lower if lower > u_min else u_min
        hi = upper if upper < u_max else u_max
        if lo <= hi:
            return QpSolution(lo if u_nom < lo else (hi if u_nom > hi else u_nom), 0.0, False)
        if upper < u_min:
            return QpSolution(u_min, u_min - upper, True)
        return QpSolution(u_max, lower - u_max, True)
    value = min(max(0.5 * (lower + upper), u_min), u_max)
    return QpSolution(value, max(value - upper, lower - value), True)


class OsqpBoundsQP:
    """The QP above in OSQP: set up once; each solve updates q, l, u in place and warm-starts.

    The constraint matrix never changes (the direction of each HOCBF row is carried by which bound it
    feeds), so OSQP's KKT factorisation is computed once at setup. Settings: polishing off (OSQP 1.1.3
    prints from C on every polished solve), verbose off, fixed rho (adaptive rho changes made the warm
    start useless on this tiny problem), eps 1e-9.

    The per-step update and solve go to the extension object behind `osqp.OSQP` when it has one: the
    Python wrapper's `update()` / `solve()` spend ~35 us per call on bookkeeping (derivative cache,
    result namespace) around ~6 us of solver work. The public methods are used otherwise.
    """

    def __init__(self, u_min: float, u_max: float, eps: float = OSQP_EPS) -> None:
        self._q = np.array([0.0, 1.0])
        self._l = np.array([-OSQP_INFTY, -OSQP_INFTY, 0.0, 0.0])
        self._u = np.array([OSQP_INFTY, OSQP_INFTY, 0.0, OSQP_INFTY])
        self.set_limits(u_min, u_max)
        p = sp.csc_matrix(np.array([[2.0, 0.0], [0.0, 2.0]]))
        a = sp.csc_matrix(np.array([[1.0, -1.0],    # u - s <= upper
                                    [1.0, 1.0],     # u + s >= lower
                                    [1.0, 0.0],     # u_min <= u <= u_max
                                    [0.0, 1.0]]))   # s >= 0
        self._solver = osqp.OSQP()
        self._solver.setup(p, self._q, a, self._l, self._u, verbose=False, polishing=False,
                           warm_starting=True, eps_abs=eps, eps_rel=eps, rho=0.35, adaptive_rho=False,
                           check_termination=10, max_iter=4000)
        self._ext = getattr(self._solver, "_solver", None)
        if self._ext is not None and not (hasattr(self._ext, "update_data_vec") and hasattr(self._ext, "solve")):
            self._ext = None

    @property
    def limits(self) -> tuple[float, float]:
        """(u_min, u_max)."""
        return self._u_min, self._u_max

    def set_limits(self, u_min: float, u_max: float) -> None:
        """New hard limits on u (taken into OSQP at the next solve; no new setup)."""
        if not (math.isfinite(u_min) and math.isfinite(u_max) and u_min <= u_max):
            raise ValueError(f"need finite u_min <= u_max, got {u_min}, {u_max}")
        self._u_min = u_min
        self._u_max = u_max
        self._q[1] = 4.0 * max(u_max - u_min, 1e-3)
        self._l[2] = u_min
        self._u[2] = u_max

    def solve(self, nominal: float, lower: float, upper: float) -> QpSolution:
        """Solve with barrier bounds `lower`, `upper` (+-inf allowed) around `nominal`."""
        u_nom = min(max(nominal, self._u_min), self._u_max)
        self._q[0] = -2.0 * u_nom
        self._u[0] = min(upper, OSQP_INFTY)
        self._l[1] = max(lower, -OSQP_INFTY)
        if self._ext is not None:
            self._ext.update_data_vec(q=self._q, l=self._l, u=self._u)
            self._ext.solve()
            x = self._ext.solution.x
            ok = self._ext.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        else:
            self._solver.update(q=self._q, l=self._l, u=self._u)
            result = self._solver.solve(raise_error=False)
            x = result.x
            ok = result.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        value = min(max(float(x[0]), self._u_min), self._u_max)
        ok = ok and math.isfinite(value)
        slack = max(value - upper, lower - value, 0.0)
        infeasible = slack > SLACK_TOLERANCE * max(self._u_max - self._u_min, 1.0)
        return QpSolution(value, slack, infeasible, ok)
