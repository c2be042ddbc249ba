"""AltitudeFilter: API behaviour, guards, setpoint limits, and property tests on the vertical model.

The property tests fly the filter's own vertical model, z'' = g (1 - T / T_hover) + w (upright), with
the thrust held over each 2 ms step (exact integration of the constant acceleration), the filter run
at every step.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from gateway.safety import barriers
from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.barriers import CEILING, FLOOR, GRAVITY_MPS2
from gateway.safety.config import SafetyConfig
from gateway.safety.hocbf import braking_speed_limit, hocbf_row
from gateway.safety.qp import SLACK_TOLERANCE

G = GRAVITY_MPS2
DT = 0.002
H_TOL = 1e-6  # the discrete-time (2 ms hold) violation allowed in h


# ----------------------------------------------------------------------------------------------------
# unit behaviour
# ----------------------------------------------------------------------------------------------------
def test_far_below_the_ceiling_the_command_passes_untouched():
    f = AltitudeFilter(SafetyConfig(), 0.4)
    r = f.filter(VerticalState(0.0, 0.0), 0.9)
    assert (r.value, r.nominal, r.active, r.infeasible, r.slack) == (0.9, 0.9, False, False, 0.0)
    assert r.h_ceiling == pytest.approx(99.0) and r.h_floor is None and r.solver == "closed_form"
    assert r.solve_time_s > 0


def test_near_the_boundary_a_climb_is_limited_to_the_barrier_thrust():
    f = AltitudeFilter(SafetyConfig(), 0.4)
    state = VerticalState(-8.5, -1.0)
    r = f.filter(state, 0.9)
    model = barriers.thrust_model(0.0, 0.0, 0.4)
    row = hocbf_row(barriers.evaluate("quadratic", CEILING, -10.0, 1.0, -8.5, -1.0, model), f._gains)
    assert r.active and not r.infeasible
    assert r.value == pytest.approx(row.b / row.a)  # min(T_nom, b / a)
    assert f.filter(state, 0.1).value == 0.1  # a descent is never touched


def test_nominal_outside_the_limits_is_clipped():
    f = AltitudeFilter(SafetyConfig(thrust_min=0.1, thrust_max=0.8), 0.4)
    assert f.filter(VerticalState(0.0, 0.0), 1.5).value == 0.8
    assert f.filter(VerticalState(0.0, 0.0), -1.0).value == 0.1


@pytest.mark.parametrize("barrier", ["quadratic", "linear"])
@pytest.mark.parametrize("height", [9.5, 10.0, 11.0, 25.0])
def test_at_or_beyond_the_boundary_the_answer_is_minimum_thrust_and_flagged(barrier, height):
    f = AltitudeFilter(SafetyConfig(barrier=barrier, thrust_min=0.05), 0.4)
    r = f.filter(VerticalState(-height, -0.5), 0.9)
    assert r.value == 0.05 and r.infeasible and r.active
    assert r.h_ceiling < 0 and math.isfinite(r.slack)


@pytest.mark.parametrize("roll", [math.pi / 2, -math.pi / 2, math.pi, 2.5, -3.0])
@pytest.mark.parametrize("height", [5.0, 8.9, 9.0, 12.0])
def test_sideways_or_inverted_attitude_gives_a_defined_answer(roll, height):
    """a = -LgLf h vanishes or changes sign: the answer stays finite, within limits, and is flagged
    whenever the condition cannot be met."""
    f = AltitudeFilter(SafetyConfig(floor_height_m=2.0), 0.4)
    for nominal in (0.0, 0.4, 1.0):
        for vz in (-3.0, 0.0, 3.0):
            r = f.filter(VerticalState(-height, vz, roll, 0.0), nominal)
            assert math.isfinite(r.value) and 0.0 <= r.value <= 1.0
            assert math.isfinite(r.h_ceiling) and math.isfinite(r.slack)
            if r.slack > 1e-7:
                assert r.infeasible


def test_inverted_vehicle_row_becomes_a_lower_bound():
    """Upside down, thrust pushes down: the ceiling row bounds thrust from below (exact model)."""
    f = AltitudeFilter(SafetyConfig(), 0.4)
    r = f.filter(VerticalState(-8.9, -3.0, math.pi, 0.0), 0.0)
    assert r.value > 0.0 and r.active


@pytest.mark.parametrize("field", ["z_m", "vz_mps", "roll_rad", "pitch_rad", "accel_extra_mps2"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_state_raises_value_error(field, bad):
    f = AltitudeFilter(SafetyConfig(floor_height_m=2.0), 0.4)
    kwargs = {"z_m": -5.0, "vz_mps": 0.0, field: bad}
    state = VerticalState(**kwargs)
    with pytest.raises(ValueError, match=field):
        f.filter(state, 0.5)
    with pytest.raises(ValueError, match=field):
        f.filter_acceleration(state, 0.0)
    with pytest.raises(ValueError, match=field):
        f.limit_vertical_velocity(state, 0.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_nominal_raises_value_error(bad):
    f = AltitudeFilter(SafetyConfig(), 0.4)
    for call in (f.filter, f.filter_acceleration, f.limit_vertical_velocity):
        with pytest.raises(ValueError, match="nominal"):
            call(VerticalState(-5.0, 0.0), bad)


def test_huge_finite_state_raises_instead_of_returning_nan():
    f = AltitudeFilter(SafetyConfig(), 0.4)
    with pytest.raises(ValueError):
        f.filter(VerticalState(-1e200, 1e200), 0.5)


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, math.nan, "0.4", True])
def test_hover_thrust_is_validated(bad):
    with pytest.raises(ValueError):
        AltitudeFilter(SafetyConfig(), bad)
    f = AltitudeFilter(SafetyConfig(), 0.4)
    with pytest.raises(ValueError):
        f.hover_thrust = bad
    assert f.hover_thrust == 0.4


def test_hover_thrust_scales_the_thrust_model():
    f = AltitudeFilter(SafetyConfig(), 0.4)
    low = f.filter(VerticalState(-8.5, -1.0), 0.9).value
    f.hover_thrust = 0.6
    assert f.filter(VerticalState(-8.5, -1.0), 0.9).value == pytest.approx(low * 1.5)


def test_floor_counts_only_airborne_and_not_landing():
    f = AltitudeFilter(SafetyConfig(floor_height_m=2.0, floor_margin_m=0.5), 0.4)
    falling = VerticalState(-3.0, 3.0)
    r = f.filter(falling, 0.0)
    assert r.value > 0.4 and r.h_floor == pytest.approx(1.0 - 0.25) and r.solver == "osqp"
    for state in (VerticalState(-3.0, 3.0, landing=True), VerticalState(-3.0, 3.0, airborne=False)):
        r = f.filter(state, 0.0)
        assert r.value == 0.0 and r.h_floor is None and r.solver == "closed_form"


def test_acceleration_input_variant():
    f = AltitudeFilter(SafetyConfig(), 0.4)
    # far below: a climb at 3 m/s^2 passes
    r = f.filter_acceleration(VerticalState(0.0, 0.0), -3.0)
    assert r.value == -3.0 and not r.active
    # close, climbing: the upward acceleration is cut (maybe to a downward one)
    r = f.filter_acceleration(VerticalState(-8.8, -1.0), -3.0)
    model = barriers.acceleration_model()
    row = hocbf_row(barriers.evaluate("quadratic", CEILING, -10.0, 1.0, -8.8, -1.0, model), f._gains)
    assert r.active and r.value == pytest.approx(row.b / row.a) and r.value > -3.0
    # limits: a level vehicle at T = 1 reaches g (1 - 1 / 0.4) = -14.7 m/s^2, at T = 0 free fall (+g)
    assert f.filter_acceleration(VerticalState(0.0, 0.0), -30.0).value == pytest.approx(G * (1 - 1 / 0.4))
    assert f.filter_acceleration(VerticalState(0.0, 0.0), 30.0).value == pytest.approx(G)


def test_thrust_and_acceleration_filters_agree_through_the_model():
    """With g_u = 1 the acceleration filter is the thrust filter seen through z'' = g (1 - T/T_hover)."""
    f = AltitudeFilter(SafetyConfig(), 0.5)
    for z, vz, t_nom in [(-8.0, -2.0, 0.9), (-8.9, -0.5, 0.7), (-6.0, -4.0, 1.0), (-8.99, 0.0, 0.6)]:
        thrust = f.filter(VerticalState(z, vz), t_nom).value
        accel = f.filter_acceleration(VerticalState(z, vz), G * (1 - t_nom / 0.5)).value
        assert accel == pytest.approx(G * (1 - thrust / 0.5), abs=1e-9)


def test_vertical_velocity_limit():
    c = SafetyConfig(velocity_gamma=1.0, brake_accel_mps2=5.0, floor_height_m=2.0, floor_margin_m=0.5)
    f = AltitudeFilter(c, 0.4)
    # 4 m below the 9 m boundary: gamma d = 4 < sqrt(2 * 5 * 4) = 6.3
    assert f.limit_vertical_velocity(VerticalState(-5.0, 0.0), -10.0) == pytest.approx(-4.0)
    # 0.1 m below: gamma d = 0.1
    assert f.limit_vertical_velocity(VerticalState(-8.9, 0.0), -10.0) == pytest.approx(-0.1)
    # a slow climb and any descent toward a distant floor pass
    assert f.limit_vertical_velocity(VerticalState(-5.0, 0.0), -1.0) == -1.0
    # the floor boundary is at 2.5 m: 2.5 m above it, descent limited to min(2.5, sqrt(25))
    assert f.limit_vertical_velocity(VerticalState(-5.0, 0.0), 10.0) == pytest.approx(2.5)
    # beyond the ceiling boundary by 0.5 m: must descend at gamma * 0.5
    assert f.limit_vertical_velocity(VerticalState(-9.5, 0.0), -2.0) == pytest.approx(0.5)
    # landing: the floor does not count
    assert f.limit_vertical_velocity(VerticalState(-5.0, 0.0, landing=True), 10.0) == 10.0
    far = AltitudeFilter(SafetyConfig(ceiling_height_m=100.0, velocity_gamma=2.0), 0.4)
    # 80 m below: braking speed sqrt(2 * 5 * 80) = 28.3 < gamma d = 160
    assert far.limit_vertical_velocity(VerticalState(-19.0, 0.0), -50.0) == pytest.approx(-math.sqrt(800.0))


def test_reconfigure():
    f = AltitudeFilter(SafetyConfig(), 0.4)
    f.reconfigure(SafetyConfig(ceiling_height_m=20.0))
    assert f.config.ceiling_height_m == 20.0
    assert not f.filter(VerticalState(-8.5, -1.0), 0.9).active
    with pytest.raises(ValueError):
        AltitudeFilter(SafetyConfig(), 0.4, solver="simplex")


# ----------------------------------------------------------------------------------------------------
# property tests on the vertical model
# ----------------------------------------------------------------------------------------------------
def _rows_hold(f: AltitudeFilter, state: VerticalState, thrust: float) -> bool:
    """The HOCBF rows of every active barrier hold at `thrust` (what "not flagged" promises): within the
    solver's tolerance, which is in units of thrust (`qp.SLACK_TOLERANCE` per unit of the thrust range), so
    a row a T <= b may be exceeded by |a| times it (a steep row, |a| ~ 300, turns the OSQP path's ~4e-10 of
    thrust into ~1e-7 of b)."""
    c = f.config
    model = barriers.thrust_model(0.0, 0.0, f.hover_thrust)
    rows = [barriers.evaluate(c.barrier, CEILING, c.z_ceiling_ned, c.margin_m, state.z_m, state.vz_mps, model)]
    if c.floor_height_m is not None:
        rows.append(barriers.evaluate(c.barrier, FLOOR, c.z_floor_ned, c.floor_margin_m, state.z_m,
                                      state.vz_mps, model))
    tolerance = SLACK_TOLERANCE * (c.thrust_max - c.thrust_min)
    return all(row.a * thrust <= row.b + abs(row.a) * tolerance + 1e-12 * max(1.0, abs(row.b))
               for row in (hocbf_row(t, f._gains) for t in rows))


def _fly(f, z, vz, commands, disturbance=0.0, check_rows=True):
    """Fly `commands` [(thrust, seconds), ...]; returns (min h ceiling, min h floor, infeasible steps)."""
    h_min, hf_min, infeasible = math.inf, math.inf, 0
    hover = f.hover_thrust
    for thrust_nom, seconds in commands:
        for _ in range(max(1, int(seconds / DT))):
            state = VerticalState(z, vz)
            r = f.filter(state, thrust_nom)
            h_min = min(h_min, r.h_ceiling)
            if r.h_floor is not None:
                hf_min = min(hf_min, r.h_floor)
            if r.infeasible:
                infeasible += 1
            elif check_rows:
                assert _rows_hold(f, state, r.value), "an unflagged step violates its HOCBF row"
            accel = G * (1.0 - r.value / hover) + disturbance
            z += vz * DT + 0.5 * accel * DT * DT
            vz += accel * DT
    return h_min, hf_min, infeasible


_commands = st.lists(st.tuples(st.one_of(st.just(1.0), st.just(0.0), st.floats(0.0, 1.0)),
                               st.floats(0.05, 1.0)), min_size=1, max_size=5)


@st.composite
def _gains(draw):
    p1 = draw(st.floats(0.5, 8.0))
    p2 = draw(st.floats(p1, 12.0))
    beta = p1 + p2
    return min(p1 * p2, beta * beta / 4.0), beta  # alpha, beta: beta^2 >= 4 alpha, also when rounded


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gains=_gains(), form=st.sampled_from(["quadratic", "linear"]), with_floor=st.booleans(),
       hover=st.floats(0.3, 0.6), t_min=st.floats(0.0, 0.2), t_max=st.floats(0.8, 1.0),
       brake_fraction=st.floats(0.2, 0.9), where=st.floats(0.0, 1.0), speed=st.floats(0.0, 1.0),
       commands=_commands)
def test_braking_aware_filter_keeps_the_band_and_stays_feasible(gains, form, with_floor, hover, t_min, t_max,
                                                                brake_fraction, where, speed, commands):
    """From any state of the safe set {h >= 0, psi1 >= 0} of every barrier, with a_brake below what the
    thrust limits can brake, adversarial thrust never leaves the set and no step is infeasible."""
    alpha, beta = gains
    decel_up = G * (1.0 - t_min / hover)  # braking a climb: the most downward acceleration
    decel_down = G * (t_max / hover - 1.0)  # braking a descent
    a_brake = brake_fraction * (min(decel_up, decel_down) if with_floor else decel_up)
    c = SafetyConfig(barrier=form, alpha=alpha, beta=beta, thrust_min=t_min, thrust_max=t_max,
                     braking_aware=True, brake_accel_mps2=a_brake,
                     floor_height_m=2.0 if with_floor else None, floor_margin_m=0.5)
    f = AltitudeFilter(c, hover)
    p1 = c.hocbf_roots[0]
    k = p1 * p1 / (2.0 * a_brake)
    top, bottom = -c.z_boundary_ned, (2.5 if with_floor else -20.0)  # heights of the band's edges
    height = bottom + where * (top - bottom)
    climb_max = braking_speed_limit(top - height, p1, k)[0]  # psi1 >= 0 of the ceiling
    sink_max = braking_speed_limit(height - bottom, p1, k)[0] if with_floor else 15.0
    vz = -climb_max + speed * (climb_max + sink_max)
    h_min, hf_min, infeasible = _fly(f, -height, vz, commands)
    assert infeasible == 0
    assert h_min >= -H_TOL
    if with_floor:
        assert hf_min >= -H_TOL


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gains=_gains(), form=st.sampled_from(["quadratic", "linear"]), with_floor=st.booleans(),
       hover=st.floats(0.3, 0.9), t_max=st.floats(0.8, 1.0), where=st.floats(0.0, 1.0),
       vz=st.floats(-3.0, 3.0), commands=_commands)
def test_paper_hocbf_is_safe_unless_flagged(gains, form, with_floor, hover, t_max, where, vz, commands):
    """The paper's HOCBF under thrust limits: every step not flagged infeasible satisfies its rows
    (checked in `_fly`), and a flight with no flagged step stays in the safe set."""
    alpha, beta = gains
    c = SafetyConfig(barrier=form, alpha=alpha, beta=beta, thrust_max=t_max,
                     floor_height_m=2.0 if with_floor else None, floor_margin_m=0.5)
    f = AltitudeFilter(c, hover)
    bottom = 2.5 if with_floor else 0.0
    height = bottom + where * (9.0 - bottom)
    p1 = c.hocbf_roots[0]
    assume(vz >= -p1 * (9.0 - height))  # psi1 >= 0 for the ceiling (linear form; looser for quadratic)
    if with_floor:
        assume(vz <= p1 * (height - bottom))
    h_min, hf_min, infeasible = _fly(f, -height, vz, commands)
    event("flagged" if infeasible else "never flagged")
    if infeasible == 0:
        assert h_min >= -H_TOL
        if with_floor:
            assert hf_min >= -H_TOL


def test_paper_hocbf_from_rest_with_a_moderate_climb_is_never_infeasible():
    """The property above is not vacuous: the paper's quadratic barrier, climbing from the ground at
    0.5 g, holds the 9 m boundary with no flagged step (so it is safe by the guarantee)."""
    f = AltitudeFilter(SafetyConfig(), 0.4)
    h_min, _, infeasible = _fly(f, 0.0, 0.0, [(0.6, 8.0)])
    assert infeasible == 0 and 0.0 <= h_min < 1e-3


def test_full_thrust_under_limits_is_flagged_without_braking_and_feasible_with_it():
    """Full thrust from the ground climbs too fast for the paper's HOCBF under T <= 1: it flags the
    steps where it cannot brake enough (and overshoots); the braking-aware barrier starts braking in
    time and never needs more than a_brake."""
    paper = AltitudeFilter(SafetyConfig(), 0.4)
    h_min, _, infeasible = _fly(paper, 0.0, 0.0, [(1.0, 6.0)])
    assert infeasible > 0 and h_min < 0
    braking = AltitudeFilter(SafetyConfig(braking_aware=True, brake_accel_mps2=5.0), 0.4)
    h_min, _, infeasible = _fly(braking, 0.0, 0.0, [(1.0, 6.0)])
    assert infeasible == 0 and h_min >= -H_TOL


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(form=st.sampled_from(["quadratic", "linear"]), delta=st.floats(0.2, 3.0), share=st.floats(0.0, 1.0),
       where=st.floats(0.0, 1.0), commands=_commands)
def test_robust_margin_covers_an_unmodelled_upward_acceleration(form, delta, share, where, commands):
    """A constant unmodelled upward acceleration up to delta: with robust_delta = delta (braking-aware,
    a_brake + delta within the braking capability) the vehicle stays in the safe set, never flagged."""
    hover = 0.4
    c = SafetyConfig(barrier=form, braking_aware=True, brake_accel_mps2=0.8 * G - delta,
                     robust_delta_mps2=delta)
    f = AltitudeFilter(c, hover)
    p1 = c.hocbf_roots[0]
    height = where * 8.0
    vz = -0.5 * braking_speed_limit(9.0 - height, p1, p1 * p1 / (2 * c.brake_accel_mps2))[0]
    h_min, _, infeasible = _fly(f, -height, vz, commands, disturbance=-share * delta, check_rows=False)
    assert infeasible == 0 and h_min >= -H_TOL


def _hold_12m(f, disturbance, seconds=20.0):
    """A PD climb to 12 m (above the 9 m boundary), as the paper's LQR does, under a disturbance."""
    z = vz = 0.0
    h_min = math.inf
    hover = f.hover_thrust
    for _ in range(int(seconds / DT)):
        nominal = hover * (1.0 + (1.0 * (z + 12.0) + 1.41 * vz) / G)
        r = f.filter(VerticalState(z, vz), nominal)
        h_min = min(h_min, r.h_ceiling)
        accel = G * (1.0 - r.value / hover) + disturbance
        z += vz * DT + 0.5 * accel * DT * DT
        vz += accel * DT
    return h_min, -z


def test_robust_margin_sized_to_the_disturbance_keeps_min_h_non_negative():
    """The paper's filter under a 2 m/s^2 unmodelled upward acceleration (e.g. an updraft): without
    the margin it settles above the 9 m boundary; with delta = 2 it never crosses it."""
    plain = AltitudeFilter(SafetyConfig(), 0.4)
    h_min, final = _hold_12m(plain, -2.0)
    assert h_min < 0 and final > 9.0
    robust = AltitudeFilter(SafetyConfig(robust_delta_mps2=2.0), 0.4)
    h_min, final = _hold_12m(robust, -2.0)
    assert h_min >= 0.0 and final < 9.0


def test_a_steep_row_is_judged_in_units_of_thrust() -> None:
    """Found by the property test above (a loaded run of the suite): from 2.5 m, full thrust on a vehicle that
    hovers at 0.3125 with alpha 52.25, beta 15.75 and the floor on, the OSQP path limits the thrust to
    within 4e-10 of the ceiling row's bound, where that row's slope is ~288: held within the solver's
    tolerance in thrust, and never flagged."""
    c = SafetyConfig(barrier="quadratic", alpha=52.25, beta=15.75, thrust_max=1.0, floor_height_m=2.0,
                     floor_margin_m=0.5)
    f = AltitudeFilter(c, 0.3125)
    z, vz = -2.5, 0.0
    for _ in range(265):                                   # the flight up to the step, as `_fly` flies it
        r = f.filter(VerticalState(z, vz), 1.0)
        accel = G * (1.0 - r.value / f.hover_thrust)
        z, vz = z + vz * DT + 0.5 * accel * DT * DT, vz + accel * DT
    state = VerticalState(z, vz)
    r = f.filter(state, 1.0)
    assert state.vz_mps == pytest.approx(-8.9768, abs=1e-4) and r.solver == "osqp"
    assert not r.infeasible and r.value < 0.0020 and _rows_hold(f, state, r.value)
