"""Allocation of the bicopter (eqs. 12-15 forward, 27-30 inverse with the misprint fixed), with saturation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_vehicle.allocation import forward, inverse
from sim_vehicle.model import load_sim_config

PARAMS = load_sim_config().params
W_MAX = PARAMS.omega_max_rad_s
TILT_MAX = PARAMS.tilt_max_rad


def test_forward_matches_eqs_12_to_15() -> None:
    omega = np.array([600.0, 700.0])
    tilt = np.array([0.1, -0.2])
    w1, w2 = omega ** 2
    expected = [w1 * math.cos(0.1) + w2 * math.cos(-0.2), w1 * math.cos(0.1) - w2 * math.cos(-0.2),
                w1 * math.sin(0.1) + w2 * math.sin(-0.2), w1 * math.sin(0.1) - w2 * math.sin(-0.2)]
    np.testing.assert_allclose(forward(omega, tilt), expected, rtol=1e-14)


def test_hover_inverse_is_6665_rpm_untilted() -> None:
    # The paper's literal eq. 29 (divide by b cos delta) would give millions of RPM here.
    omega, tilt = inverse(np.array([PARAMS.u_hover, 0.0, 0.0, 0.0]), PARAMS)
    rpm = omega * 60.0 / (2.0 * math.pi)
    np.testing.assert_allclose(rpm, [6665.4, 6665.4], atol=0.1)
    np.testing.assert_array_equal(tilt, [0.0, 0.0])


feasible_speed = st.floats(min_value=PARAMS.omega_min_rad_s + 1.0, max_value=W_MAX)
feasible_tilt = st.floats(min_value=-TILT_MAX * 0.999, max_value=TILT_MAX * 0.999)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(feasible_speed, feasible_speed, feasible_tilt, feasible_tilt)
def test_round_trip_rotors_to_virtual_and_back(o1: float, o2: float, t1: float, t2: float) -> None:
    u = forward(np.array([o1, o2]), np.array([t1, t2]))
    omega, tilt = inverse(u, PARAMS)
    np.testing.assert_allclose(omega, [o1, o2], rtol=1e-9)
    np.testing.assert_allclose(tilt, [t1, t2], atol=1e-9)
    np.testing.assert_allclose(forward(omega, tilt), u, rtol=1e-9, atol=1e-6)


def test_thrust_above_limit_saturates_rotor_speed_at_omega_max() -> None:
    omega, tilt = inverse(np.array([3.0 * PARAMS.u_z_max, 0.0, 0.0, 0.0]), PARAMS)
    np.testing.assert_allclose(omega, [W_MAX, W_MAX])
    np.testing.assert_array_equal(tilt, [0.0, 0.0])


def test_tilt_saturates_and_keeps_the_vertical_thrust() -> None:
    u_z = PARAMS.u_hover
    omega, tilt = inverse(np.array([u_z, 0.0, 5.0 * u_z, 0.0]), PARAMS)  # asks for ~79 deg of tilt
    np.testing.assert_allclose(tilt, [TILT_MAX, TILT_MAX])
    u = forward(omega, tilt)
    assert u[0] == pytest.approx(u_z, rel=1e-12)                      # altitude channel kept
    assert u[2] == pytest.approx(u_z * math.tan(TILT_MAX), rel=1e-12)  # horizontal part limited
    omega, tilt = inverse(np.array([u_z, 0.0, -5.0 * u_z, 0.0]), PARAMS)
    np.testing.assert_allclose(tilt, [-TILT_MAX, -TILT_MAX])


def test_rotor_asked_for_negative_thrust_idles_untilted() -> None:
    omega, tilt = inverse(np.array([PARAMS.u_hover, 1.2 * PARAMS.u_hover, 1e5, 0.0]), PARAMS)
    assert omega[1] == PARAMS.omega_min_rad_s and tilt[1] == 0.0      # rotor 2: (u_z - u_phi) / 2 < 0
    assert tilt[0] == pytest.approx(math.atan(0.5e5 / (1.1 * PARAMS.u_hover)))
    assert omega[0] == pytest.approx(math.sqrt(1.1 * PARAMS.u_hover / math.cos(tilt[0])))
    omega, tilt = inverse(np.zeros(4), PARAMS)
    np.testing.assert_array_equal(omega, [PARAMS.omega_min_rad_s] * 2)
    np.testing.assert_array_equal(tilt, [0.0, 0.0])


def test_minimum_rotor_speed_is_enforced() -> None:
    params = PARAMS.replace(omega_min_rad_s=150.0)
    omega, _ = inverse(np.array([1000.0, 0.0, 0.0, 0.0]), params)
    np.testing.assert_allclose(omega, [150.0, 150.0])


@settings(max_examples=200, deadline=None)
@given(st.floats(-5e6, 5e6), st.floats(-5e6, 5e6), st.floats(-5e6, 5e6), st.floats(-5e6, 5e6))
def test_any_input_gives_rotors_within_limits(u_z: float, u_phi: float, u_theta: float, u_psi: float) -> None:
    omega, tilt = inverse(np.array([u_z, u_phi, u_theta, u_psi]), PARAMS)
    assert np.all(omega >= PARAMS.omega_min_rad_s) and np.all(omega <= W_MAX * (1 + 1e-12))
    assert np.all(np.abs(tilt) <= TILT_MAX)
