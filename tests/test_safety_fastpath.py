"""The fused ceiling path of `AltitudeFilter.filter` against the general path (barrier, row and QP objects).

`_filter_ceiling` repeats, on plain floats, what `_filter_general` computes through `barriers`, `hocbf`
and `qp` when the ceiling is the only row and the closed form solves it. These tests hold the two to
each other (1e-12; in practice bit for bit) on seeded random states for every option combination,
including the states where the row loses its meaning: at and beyond the obstacle, no authority
(roll or pitch at 90 deg), inverted attitude. Any change to one path that is not made to the other fails
here.
"""

from __future__ import annotations

import itertools
import math
import random

import pytest

from gateway.safety.altitude_filter import AltitudeFilter, FilterResult, VerticalState
from gateway.safety.config import SafetyConfig

TOL = 1e-12
_FLOATS = ("value", "nominal", "h_ceiling", "slack")
_EXACT = ("active", "infeasible", "h_floor", "solver")

_OPTIONS = list(itertools.product(
    ("quadratic", "linear"),
    (False, True),  # braking-aware
    (0.0, 0.7),  # robust margin delta
    (None, 2.0),  # floor (the fused path runs when it does not count: landing or on the ground)
    ((0.0, 1.0), (0.05, 0.95)),  # thrust limits
    ("auto", "closed_form"),
))


def _filter(barrier, braking, delta, floor, limits, solver, alpha=30.0, beta=11.0):
    config = SafetyConfig(barrier=barrier, braking_aware=braking, brake_accel_mps2=4.0, robust_delta_mps2=delta,
                          floor_height_m=floor, thrust_min=limits[0], thrust_max=limits[1], alpha=alpha, beta=beta)
    return AltitudeFilter(config, 0.4, solver=solver)


def _random_state(rng: random.Random, floor: float | None) -> tuple[VerticalState, float, float]:
    """(state, nominal, hover): heights across the ceiling (10 m, boundary 9 m), special values often."""
    height = rng.choice([rng.uniform(-2.0, 14.0), rng.uniform(8.5, 10.5), 10.0, 9.0, 9.0 + 1e-12, 10.0 - 1e-12])
    vz = rng.choice([rng.uniform(-12.0, 12.0), rng.uniform(-1.0, 1.0), 0.0])
    angle = lambda: rng.choice([rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi),  # noqa: E731
                                math.pi / 2, -math.pi / 2, math.pi, 0.0])
    extra = rng.choice([0.0, rng.uniform(-3.0, 3.0)])
    airborne, landing = (True, False) if floor is None else rng.choice([(True, True), (False, False), (False, True)])
    nominal = rng.choice([rng.uniform(-0.5, 1.5), rng.uniform(0.0, 1.0), 0.0, 1.0, 0.05, 0.95])
    hover = rng.choice([0.4, rng.uniform(0.2, 1.0)])
    return VerticalState(-height, vz, angle(), angle(), airborne, landing, extra), nominal, hover


def _assert_same(fast: FilterResult, general: FilterResult) -> None:
    assert type(fast) is FilterResult and type(general) is FilterResult
    for name in _FLOATS:
        a, b = getattr(fast, name), getattr(general, name)
        assert math.isclose(a, b, rel_tol=TOL, abs_tol=TOL), (name, a, b)
    for name in _EXACT:
        assert getattr(fast, name) == getattr(general, name), name
    assert fast.solve_time_s > 0.0 and general.solve_time_s > 0.0


@pytest.mark.parametrize("options", _OPTIONS, ids=lambda o: "-".join(map(str, o)))
def test_fused_ceiling_path_matches_the_general_path(options):
    f = _filter(*options)
    rng = random.Random(repr(options))  # str seeds are deterministic (not hash-randomised)
    for _ in range(1000):
        state, nominal, hover = _random_state(rng, options[3])
        f.hover_thrust = hover
        fast = f._filter_ceiling(state, nominal)
        _assert_same(fast, f._filter_general(state, nominal))
        _assert_same(f.filter(state, nominal), fast)


@pytest.mark.parametrize("barrier", ["quadratic", "linear"])
@pytest.mark.parametrize("braking", [False, True])
def test_fused_path_matches_with_other_gains(barrier, braking):
    rng = random.Random(7)
    for alpha, beta in [(4.0, 5.0), (1.0, 2.0), (100.0, 25.0)]:
        f = _filter(barrier, braking, 0.3, None, (0.0, 1.0), "auto", alpha=alpha, beta=beta)
        for _ in range(500):
            state, nominal, hover = _random_state(rng, None)
            f.hover_thrust = hover
            _assert_same(f._filter_ceiling(state, nominal), f._filter_general(state, nominal))


def test_filter_takes_the_fused_path_only_where_it_applies(monkeypatch):
    calls = []
    original = AltitudeFilter._decide
    monkeypatch.setattr(AltitudeFilter, "_decide", lambda self, *args: calls.append(1) or original(self, *args))
    up = VerticalState(-8.5, -1.0)
    for solver in ("auto", "closed_form"):
        AltitudeFilter(SafetyConfig(), 0.4, solver=solver).filter(up, 0.9)
        floor = AltitudeFilter(SafetyConfig(floor_height_m=2.0), 0.4, solver=solver)
        floor.filter(VerticalState(-8.5, -1.0, landing=True), 0.9)
        floor.filter(VerticalState(-8.5, -1.0, airborne=False), 0.9)
    assert calls == []
    AltitudeFilter(SafetyConfig(), 0.4, solver="osqp").filter(up, 0.9)  # forced OSQP
    AltitudeFilter(SafetyConfig(floor_height_m=2.0), 0.4, solver="closed_form").filter(up, 0.9)  # two rows
    AltitudeFilter(SafetyConfig(), 0.4).filter_acceleration_python(up, -3.0)  # acceleration input (Python)
    assert len(calls) == 3


@pytest.mark.parametrize("field", ["z_m", "vz_mps", "roll_rad", "pitch_rad", "accel_extra_mps2", "nominal"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_fused_path_raises_like_the_general_path_on_non_finite_input(field, bad):
    f = AltitudeFilter(SafetyConfig(), 0.4)
    values = {"z_m": -5.0, "vz_mps": 0.0, "nominal": 0.5, field: bad}
    nominal = values.pop("nominal")
    state = VerticalState(**values)
    messages = []
    for call in (f.filter, f._filter_ceiling, f._filter_general):
        with pytest.raises(ValueError, match=field) as info:
            call(state, nominal)
        messages.append(str(info.value))
    assert len(set(messages)) == 1


@pytest.mark.parametrize("barrier", ["quadratic", "linear"])
@pytest.mark.parametrize("state", [VerticalState(-1e200, 1e200), VerticalState(-1e300, 1e300),
                                   VerticalState(-1e308, -1e308), VerticalState(-1e160, 0.0)])
def test_fused_path_raises_like_the_general_path_on_huge_input(barrier, state):
    f = AltitudeFilter(SafetyConfig(barrier=barrier), 0.4)
    outcomes = []
    for call in (f._filter_ceiling, f._filter_general):
        try:
            outcomes.append(call(state, 0.5)._replace(solve_time_s=0.0))
        except ValueError as exc:
            outcomes.append(str(exc))
    assert outcomes[0] == outcomes[1]
