"""The QP: exact closed form against OSQP, on raw bounds and on 10,000 random filter states.

Hypothesis costs ~0.5 ms per example and ~0.1 ms per drawn value on this class of machine, so 10,000
examples of 8 values each would take 10+ s by themselves. The 10,000 states are therefore drawn as 200
examples of 50 states, each example one byte string decoded into states (hypothesis still explores and
shrinks the bytes: all-zero and all-ones bytes map to the range edges). A classic per-field test adds
hypothesis' own float heuristics on fewer examples.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.config import SafetyConfig
from gateway.safety.qp import OsqpBoundsQP, QpSolution, solve_closed_form

TOL = 1e-6

_RAW_QP = OsqpBoundsQP(0.1, 0.9)


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(nominal=st.floats(-1.0, 2.0), lower=st.one_of(st.floats(-1.0, 2.0), st.just(-math.inf)),
       upper=st.one_of(st.floats(-1.0, 2.0), st.just(math.inf)))
def test_osqp_matches_closed_form_on_raw_bounds(nominal, lower, upper):
    exact = solve_closed_form(nominal, lower, upper, 0.1, 0.9)
    got = _RAW_QP.solve(nominal, lower, upper)
    if not got.ok:      # OSQP may stall only with a bound at a limit; the filter then takes the closed form
        assert min(abs(b - limit) for b in (lower, upper) for limit in (0.1, 0.9)) < 1e-3, got
        return
    assert got.value == pytest.approx(exact.value, abs=TOL)
    assert got.slack == pytest.approx(exact.slack, abs=TOL)
    if abs(exact.slack) > TOL:
        assert got.infeasible and exact.infeasible


def test_closed_form_cases():
    inf = math.inf
    assert solve_closed_form(0.8, -inf, 0.5, 0.0, 1.0) == (0.5, 0.0, False, True)  # min(T_nom, b/a)
    assert solve_closed_form(0.3, -inf, 0.5, 0.0, 1.0).value == 0.3
    assert solve_closed_form(1.7, -inf, inf, 0.0, 1.0).value == 1.0  # limits
    assert solve_closed_form(0.8, -inf, -0.2, 0.0, 1.0) == (0.0, 0.2, True, True)  # cannot brake enough
    assert solve_closed_form(0.1, 1.3, inf, 0.0, 1.0) == pytest.approx((1.0, 0.3, True, True))
    conflict = solve_closed_form(0.5, 0.6, 0.2, 0.0, 1.0)  # barriers conflict: least max-violation
    assert conflict.value == pytest.approx(0.4) and conflict.slack == pytest.approx(0.2) and conflict.infeasible
    assert solve_closed_form(0.5, 0.2, 0.6, 0.0, 1.0) == (0.5, 0.0, False, True)


# Module-level filters (set up once) for several configurations, each with both solvers forced.
_BASE = SafetyConfig(floor_height_m=2.0, floor_margin_m=0.5, thrust_min=0.05, thrust_max=0.95)
_CONFIGS = [
    _BASE,
    _BASE.replace(barrier="linear"),
    _BASE.replace(braking_aware=True, brake_accel_mps2=4.0),
    _BASE.replace(barrier="linear", braking_aware=True, robust_delta_mps2=1.0, alpha=4.0, beta=5.0),
    SafetyConfig(robust_delta_mps2=0.5),  # ceiling only
]
_PAIRS = [(AltitudeFilter(c, 0.4, solver="closed_form"), AltitudeFilter(c, 0.4, solver="osqp"))
          for c in _CONFIGS]


def _check_pair(index, height, vz, roll, pitch, nominal, hover, accel):
    exact, numeric = _PAIRS[index]
    exact.hover_thrust = numeric.hover_thrust = hover
    state = VerticalState(-height, vz, roll, pitch)
    if accel:
        a = exact.filter_acceleration(state, nominal * 20.0 - 10.0)
        b = numeric.filter_acceleration(state, nominal * 20.0 - 10.0)
        tol = TOL * 20.0  # the same relative accuracy on the acceleration scale (m/s^2)
    else:
        a = exact.filter(state, nominal)
        b = numeric.filter(state, nominal)
        tol = TOL
    assert (a.solver, b.solver) == ("closed_form", "osqp")
    assert b.value == pytest.approx(a.value, abs=tol)
    assert b.slack == pytest.approx(a.slack, abs=tol)
    if a.infeasible != b.infeasible:
        assert a.slack < tol  # only at the edge of feasibility
    assert (a.h_ceiling, a.h_floor) == (b.h_ceiling, b.h_floor)


# (low, high) of each decoded field: config index, height (m), vz (m/s), roll, pitch (rad), nominal
# (thrust; acceleration = 20 nominal - 10 m/s^2), hover thrust, acceleration input (>= 0.5).
_FIELDS = np.array([(0.0, len(_PAIRS) - 1e-9), (-2.0, 14.0), (-12.0, 12.0), (-1.2, 1.2), (-1.2, 1.2),
                    (-0.5, 1.5), (0.2, 0.9), (0.0, 1.0)])
_BATCH = 50


def _decode(blob: bytes) -> np.ndarray:
    raw = np.frombuffer(blob, dtype="<u2").reshape(_BATCH, len(_FIELDS)) / 65535.0
    return _FIELDS[:, 0] + raw * (_FIELDS[:, 1] - _FIELDS[:, 0])


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(blob=st.binary(min_size=2 * _BATCH * len(_FIELDS), max_size=2 * _BATCH * len(_FIELDS)))
def test_closed_form_and_osqp_agree_on_10000_random_states(blob):
    for row in _decode(blob):
        _check_pair(int(row[0]), *map(float, row[1:7]), bool(row[7] >= 0.5))


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(index=st.integers(0, len(_PAIRS) - 1), height=st.floats(-2.0, 14.0), vz=st.floats(-12.0, 12.0),
       roll=st.floats(-1.2, 1.2), pitch=st.floats(-1.2, 1.2), nominal=st.floats(-0.5, 1.5),
       hover=st.floats(0.2, 0.9), accel=st.booleans())
def test_closed_form_and_osqp_agree_per_field(index, height, vz, roll, pitch, nominal, hover, accel):
    _check_pair(index, height, vz, roll, pitch, nominal, hover, accel)


def test_auto_uses_the_closed_form_unless_the_floor_is_active():
    auto = AltitudeFilter(_BASE, 0.4)
    assert auto.filter(VerticalState(-5.0, 0.0), 0.5).solver == "osqp"
    assert auto.filter(VerticalState(-5.0, 0.0, landing=True), 0.5).solver == "closed_form"
    assert auto.filter(VerticalState(-5.0, 0.0, airborne=False), 0.5).solver == "closed_form"
    assert AltitudeFilter(SafetyConfig(), 0.4).filter(VerticalState(-5.0, 0.0), 0.5).solver == "closed_form"


def test_a_stalled_osqp_solve_is_answered_by_the_closed_form(monkeypatch):
    exact, numeric = AltitudeFilter(_BASE, 0.4, solver="closed_form"), AltitudeFilter(_BASE, 0.4, solver="osqp")
    stalled = QpSolution(0.123, 0.0, False, False)
    monkeypatch.setattr(numeric._thrust_qp, "solve", lambda *_args: stalled)
    state = VerticalState(-8.9, -1.5)                  # near the ceiling, climbing: the bound is active
    got, want = numeric.filter(state, 0.9), exact.filter(state, 0.9)
    assert got.solver == "closed_form" and got.value == want.value and got.active
