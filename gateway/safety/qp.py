"""The safety QP (paper eq. 26, sign-corrected) in one input u: exact closed form and OSQP.

    u* = argmin (u - u_nom)^2 + w s + s^2    s.t.   u - s <= upper,   u + s >= lower,
                                                    u_min <= u <= u_max,   s >= 0

Each HOCBF row `a u <= b` is an upper bound b/a on u when a > 0 (a ceiling, upright) and a lower bound
when a < 0 (a floor, upright); in one variable all upper bounds combine into their minimum and all lower
bounds into their maximum, so two barrier rows carry any number of barriers. The limits are hard. The
slack s (units of u) on the barrier rows is penalised exactly (w > 2 (u_max - u_min) exceeds any
multiplier of the projection), so s = 0 whenever the barriers and limits can all hold, and otherwise
u* is the least-violating input (minimum max-violation), flagged `infeasible`. The s^2 term only makes
the cost strictly convex; it moves no solution.

Because the cost is a projection, clipping u_nom to the limits first changes nothing, and the solution
in closed form is: project onto [max(lower, u_min), min(upper, u_max)] when that interval is not empty;
else the limit nearest the barrier interval; else (the barriers conflict) the midpoint of the two
barrier bounds, clipped to the limits. With only a ceiling this is the paper's `min(u_nom, b / a)`.

numpy, scipy and osqp (the `osqp` extra) are imported when an `OsqpBoundsQP` is first set up, not with
this module: the default ceiling-only path never needs them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    import numpy as np
    import scipy.sparse as sp

OSQP_INFTY = 1e30
OSQP_EPS = 1e-9  # eps_abs = eps_rel; gives ~3e-9 agreement with the closed form in u
OSQP_RHO = 0.35
OSQP_FAST_MAX_ITER = 500  # converged solves take 50-250 iterations
OSQP_MAX_ITER = 4000
SLACK_TOLERANCE = 1e-7  # per unit of (u_max - u_min): a violation above this flags infeasibility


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

    OSQP works on the input normalised to the limits, t = (u - u_min) / (u_max - u_min) in [0, 1], so
    thrust and acceleration problems are equally conditioned. The constraint matrix never changes (the
    direction of each HOCBF row is carried by which bound it feeds), so OSQP's KKT factorisation is
    computed once at setup. Settings: polishing off (OSQP 1.1.3 prints from C on every polished solve),
    verbose off, a fixed rho tuned for this problem (adaptive rho made warm starts slower), eps 1e-9.

    A fixed rho stalls, rarely (about 1 solve in 10^4 on random states), when a barrier bound sits
    within ~1e-5 of a limit: ADMM then crawls until max_iter. Such a solve is repeated by a second
    instance with adaptive rho (slower on average); if that fails too, `ok` is False and the filter
    answers with the closed form. Both stall together only with a bound within ~1e-4 of a limit (random
    draws with the upper bound that close above the lower limit: about 3 % of them).

    OSQP is set up by `prepare()`, or by the first `solve()`: constructing one costs nothing and imports
    nothing (`limits` work without OSQP installed).
    """

    def __init__(self, u_min: float, u_max: float, eps: float = OSQP_EPS) -> None:
        self.set_limits(u_min, u_max)
        self._eps = eps
        self._fast: _Osqp | None = None
        self._robust: _Osqp | None = None

    def prepare(self) -> None:
        """Import numpy/scipy/osqp and set up both OSQP instances (once). ImportError names the extra."""
        if self._fast is not None:
            return
        try:
            import numpy as np
            import osqp  # noqa: F401  (used by _Osqp)
            import scipy.sparse as sp
        except ImportError as e:
            raise ImportError(f"the OSQP solver needs osqp, scipy and numpy (pip install 'altguard[osqp]'): "
                              f"{e}") from None
        eps = self._eps
        self._q = np.array([0.0, 4.0])  # slack weight 4 > 2 (the largest multiplier, in units of t)
        self._l = np.array([-OSQP_INFTY, -OSQP_INFTY, 0.0, 0.0])
        self._u = np.array([OSQP_INFTY, OSQP_INFTY, 1.0, OSQP_INFTY])
        p = sp.csc_matrix(np.array([[2.0, 0.0], [0.0, 2.0]]))
        a = sp.csc_matrix(np.array([[1.0, -1.0],    # t - s <= upper
                                    [1.0, 1.0],     # t + s >= lower
                                    [1.0, 0.0],     # 0 <= t <= 1 (the limits)
                                    [0.0, 1.0]]))   # s >= 0
        common = dict(verbose=False, polishing=False, warm_starting=True, eps_abs=eps, eps_rel=eps,
                      check_termination=10, rho=OSQP_RHO)
        self._fast = _Osqp(p, self._q, a, self._l, self._u, adaptive_rho=False, max_iter=OSQP_FAST_MAX_ITER,
                           **common)
        self._robust = _Osqp(p, self._q, a, self._l, self._u, adaptive_rho=True, adaptive_rho_interval=25,
                             max_iter=OSQP_MAX_ITER, **common)

    @property
    def limits(self) -> tuple[float, float]:
        """(u_min, u_max)."""
        return self._u_min, self._u_max

    def set_limits(self, u_min: float, u_max: float) -> None:
        """New hard limits on u (no new setup: they only rescale the normalised problem)."""
        if not (math.isfinite(u_min) and math.isfinite(u_max) and u_min <= u_max):
            raise ValueError(f"need finite u_min <= u_max, got {u_min}, {u_max}")
        self._u_min = u_min
        self._u_max = u_max
        self._scale = max(u_max - u_min, 1e-12)

    def solve(self, nominal: float, lower: float, upper: float) -> QpSolution:
        """Solve with barrier bounds `lower` (may be -inf) and `upper` (may be +inf) around `nominal`.

        Accuracy is relative to the size of the problem: keep finite bounds within a few times the
        limits' span (the filter clips them; farther out they change nothing in the answer)."""
        if math.isnan(nominal) or math.isnan(lower) or math.isnan(upper):
            raise ValueError(f"NaN in QP data: nominal={nominal}, lower={lower}, upper={upper}")
        if self._fast is None:
            self.prepare()
        u_min, scale = self._u_min, self._scale
        t_nom = (nominal - u_min) / scale
        self._q[0] = -2.0 * (0.0 if t_nom < 0.0 else (1.0 if t_nom > 1.0 else t_nom))
        self._u[0] = min(max((upper - u_min) / scale, -OSQP_INFTY), OSQP_INFTY)  # l <= u on every row
        self._l[1] = min(max((lower - u_min) / scale, -OSQP_INFTY), OSQP_INFTY)
        t, ok = self._fast.solve(self._q, self._l, self._u)   # type: ignore[union-attr]
        if not ok:
            t, ok = self._robust.solve(self._q, self._l, self._u)   # type: ignore[union-attr]
        value = min(max(u_min + scale * t, u_min), self._u_max)
        ok = ok and math.isfinite(value)
        slack = max(value - upper, lower - value, 0.0)
        return QpSolution(value, slack, slack > SLACK_TOLERANCE * scale, ok)


class _Osqp:
    """One OSQP instance of the problem; `solve` updates q, l, u in place and returns (t, solved).

    The per-step update and solve go to the extension object behind `osqp.OSQP` when it has one: the
    Python wrapper's `update()` / `solve()` spend ~35 us per call on bookkeeping (derivative cache,
    result namespace) around ~6 us of solver work. The public methods are used otherwise.
    """

    def __init__(self, p: sp.csc_matrix, q: np.ndarray, a: sp.csc_matrix, l: np.ndarray, u: np.ndarray,
                 **settings: object) -> None:
        import osqp          # imported by OsqpBoundsQP.prepare

        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self._solver = osqp.OSQP()
        self._solver.setup(p, q, a, l, u, **settings)
        ext = getattr(self._solver, "_solver", None)
        self._ext = ext if hasattr(ext, "update_data_vec") and hasattr(ext, "solve") else None

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> tuple[float, bool]:
        if self._ext is not None:
            ok = self._ext.update_data_vec(q=q, l=l, u=u) == 0
            self._ext.solve()
            return float(self._ext.solution.x[0]), ok and self._ext.info.status_val == self._solved
        self._solver.update(q=q, l=l, u=u)
        result = self._solver.solve(raise_error=False)
        return float(result.x[0]), result.info.status_val == self._solved

