"""Barriers, Lie derivatives and HOCBF rows: signs, derivatives against finite differences, the erratum."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.safety import barriers
from gateway.safety.barriers import CEILING, FLOOR, GRAVITY_MPS2
from gateway.safety.hocbf import HocbfGains, braking_speed_limit, hocbf_row
from gateway.safety.qp import solve_closed_form

G = GRAVITY_MPS2
PAPER = HocbfGains.from_alpha_beta(30.0, 11.0)


def _h_along(form, side, z_obs, margin, z, vz, accel, t):
    """h at time t along the exact constant-acceleration trajectory."""
    zt = z + vz * t + 0.5 * accel * t * t
    vt = vz + accel * t
    model = barriers.VerticalModel(0.0, 0.0)
    return barriers.evaluate(form, side, z_obs, margin, zt, vt, model).h


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(form=st.sampled_from(["quadratic", "linear"]), side=st.sampled_from([CEILING, FLOOR]),
       distance=st.floats(0.05, 30.0), vz=st.floats(-8.0, 8.0), roll=st.floats(-0.6, 0.6),
       pitch=st.floats(-0.6, 0.6), hover=st.floats(0.2, 0.8), thrust=st.floats(0.0, 1.0),
       extra=st.floats(-2.0, 2.0))
def test_lie_derivatives_match_finite_differences(form, side, distance, vz, roll, pitch, hover, thrust, extra):
    z_obs = -10.0
    z = z_obs + side * distance  # on the safe side of the obstacle
    model = barriers.thrust_model(roll, pitch, hover, extra)
    accel = model.f + model.g_u * thrust
    terms = barriers.evaluate(form, side, z_obs, 1.0, z, vz, model)
    dt = 1e-4
    hp = _h_along(form, side, z_obs, 1.0, z, vz, accel, dt)
    hm = _h_along(form, side, z_obs, 1.0, z, vz, accel, -dt)
    h0 = terms.h
    assert (hp - hm) / (2 * dt) == pytest.approx(terms.lf_h, rel=1e-5, abs=1e-6)
    assert (hp - 2 * h0 + hm) / dt**2 == pytest.approx(terms.lf2_h + terms.lglf_h * thrust, rel=1e-4, abs=1e-2)


def test_quadratic_is_the_papers_form_below_the_ceiling_and_negative_beyond():
    model = barriers.thrust_model(0.0, 0.0, 0.4)
    for z in (0.0, -5.0, -9.0, -9.5):
        t = barriers.evaluate("quadratic", CEILING, -10.0, 1.0, z, 0.0, model)
        assert t.h == pytest.approx((z + 10.0) ** 2 - 1.0)
    assert barriers.evaluate("quadratic", CEILING, -10.0, 1.0, -9.0, 0.0, model).h == 0.0
    # the paper's (z - z_min)^2 - D^2 is positive again 2 m above the ceiling; ours is not
    above = barriers.evaluate("quadratic", CEILING, -10.0, 1.0, -12.0, 0.0, model)
    assert above.h == pytest.approx(-5.0) and above.distance == -2.0


@pytest.mark.parametrize("form", ["quadratic", "linear"])
def test_signs_ceiling_upper_bound_floor_lower_bound(form):
    """Upright: more thrust moves toward the ceiling (a > 0, an upper bound on T) and away from the
    floor (a < 0, a lower bound)."""
    model = barriers.thrust_model(0.1, -0.1, 0.4)
    ceiling = barriers.evaluate(form, CEILING, -10.0, 1.0, -5.0, 0.0, model)
    floor = barriers.evaluate(form, FLOOR, -2.0, 0.5, -5.0, 0.0, model)
    assert ceiling.h > 0 and floor.h > 0
    assert hocbf_row(ceiling, PAPER).a > 0 and ceiling.away_gain < 0
    assert hocbf_row(floor, PAPER).a < 0 and floor.away_gain > 0
    # moving up (vz < 0) approaches the ceiling: h decreasing; and recedes from the floor
    up = barriers.evaluate(form, CEILING, -10.0, 1.0, -5.0, -1.0, model)
    up_floor = barriers.evaluate(form, FLOOR, -2.0, 0.5, -5.0, -1.0, model)
    assert up.lf_h < 0 < up_floor.lf_h
    # floor: h >= 0 exactly down to height floor + margin
    assert barriers.evaluate(form, FLOOR, -2.0, 0.5, -2.5, 0.0, model).h == pytest.approx(0.0, abs=1e-12)
    assert barriers.evaluate(form, FLOOR, -2.0, 0.5, -2.4, 0.0, model).h < 0


def test_row_is_the_sign_corrected_eq_26():
    model = barriers.thrust_model(0.0, 0.0, 0.4)
    t = barriers.evaluate("quadratic", CEILING, -10.0, 1.0, -6.0, -2.0, model)
    row = hocbf_row(t, PAPER)
    assert row.a == pytest.approx(-t.lglf_h)
    assert row.b == pytest.approx(t.lf2_h + 11.0 * t.lf_h + 30.0 * t.h)
    # the robust margin tightens b by 2 |z - z_min| delta (quadratic) and delta (linear)
    robust = HocbfGains.from_alpha_beta(30.0, 11.0, robust_delta_mps2=1.5)
    assert hocbf_row(t, robust).b == pytest.approx(row.b - 2 * 4.0 * 1.5)
    lin = barriers.evaluate("linear", CEILING, -10.0, 1.0, -6.0, -2.0, model)
    assert hocbf_row(lin, robust).b == pytest.approx(hocbf_row(lin, PAPER).b - 1.5)


def test_gains_from_alpha_beta_and_rejection():
    assert (PAPER.p1, PAPER.p2) == pytest.approx((5.0, 6.0))
    with pytest.raises(ValueError):
        HocbfGains.from_alpha_beta(30.0, 10.0)


def _paper_literal_thrust(state_z, state_vz, nominal, hover):
    """The QP exactly as printed: a u <= b with a = LgLf h, b = -Lf^2 h - beta Lf h - alpha h."""
    model = barriers.thrust_model(0.0, 0.0, hover)
    t = barriers.evaluate("quadratic", CEILING, -10.0, 1.0, state_z, state_vz, model)
    a = t.lglf_h
    b = -t.lf2_h - 11.0 * t.lf_h - 30.0 * t.h
    lower, upper = (b / a, math.inf) if a < 0 else (-math.inf, b / a)
    return solve_closed_form(nominal, lower, upper, 0.0, 1.0).value, b / a


def _corrected_thrust(state_z, state_vz, nominal, hover):
    model = barriers.thrust_model(0.0, 0.0, hover)
    row = hocbf_row(barriers.evaluate("quadratic", CEILING, -10.0, 1.0, state_z, state_vz, model), PAPER)
    return solve_closed_form(nominal, -math.inf, row.b / row.a, 0.0, 1.0).value


def _fly(thrust_law, hover=0.4, seconds=6.0, dt=1e-3):
    z = vz = 0.0
    peak = 0.0
    for _ in range(int(seconds / dt)):
        thrust = thrust_law(z, vz, hover, hover)  # the nominal only asks to hover
        accel = G - G * thrust / hover
        z += vz * dt + 0.5 * accel * dt * dt
        vz += accel * dt
        peak = max(peak, -z)
    return peak


def test_the_papers_literal_inequality_flies_through_the_ceiling():
    """Erratum 1: the printed direction demands ~16x hover thrust at t = 0 (so full thrust), even
    when the nominal only asks to hover, and the vehicle climbs through the 10 m ceiling."""
    _, demand = _paper_literal_thrust(0.0, 0.0, 0.4, 0.4)
    assert demand / 0.4 == pytest.approx(16.14, abs=0.01)
    assert _fly(lambda z, vz, n, h: _paper_literal_thrust(z, vz, n, h)[0]) > 10.0
    assert _fly(_corrected_thrust) < 9.0 + 1e-9


def test_braking_speed_limit_shape():
    p1, ab = 5.0, 4.0
    k = p1 * p1 / (2 * ab)
    small, slope0 = braking_speed_limit(1e-6, p1, k)
    assert small == pytest.approx(p1 * 1e-6, rel=1e-5) and slope0 == pytest.approx(p1, rel=1e-5)
    big, _ = braking_speed_limit(1e4, p1, k)
    assert big == pytest.approx(math.sqrt(2 * ab * 1e4), rel=1e-3)
    assert braking_speed_limit(-2.0, p1, k)[0] == -braking_speed_limit(2.0, p1, k)[0]
    for i in range(1, 2000):
        x = i * 0.01
        speed, slope = braking_speed_limit(x, p1, k)
        assert slope > 0
        # on psi1 = 0 the deceleration needed is A(x) A'(x) < a_brake, everywhere
        assert speed * slope < ab
        assert speed * speed < 2 * ab * x
        # A' is the derivative of A
        assert (braking_speed_limit(x + 1e-6, p1, k)[0] - braking_speed_limit(x - 1e-6, p1, k)[0]) / 2e-6 \
            == pytest.approx(slope, rel=1e-6)
