"""Hover linearisation and the two LQR loops (the paper's position LQR, the attitude LQR)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from sim_vehicle.lqr import PAPER_Q, PAPER_R, AttitudeController, PositionLQR, linearise, lqr_gain
from sim_vehicle.model import BicopterModel, load_sim_config, state_derivative

PARAMS = load_sim_config().params
A, B = linearise(PARAMS)
U_HOVER = np.array([PARAMS.u_hover, 0.0, 0.0, 0.0])
POSITION = PositionLQR(PARAMS)
ATTITUDE = AttitudeController(PARAMS)


def hovering(z: float = -20.0) -> np.ndarray:
    s = np.zeros(12)
    s[2] = z
    return s


# ---- linearisation ------------------------------------------------------------------------------
def test_linearisation_has_the_hover_structure() -> None:
    p = PARAMS
    g, bm = p.gravity_mps2, p.thrust_factor / p.mass_kg
    np.testing.assert_allclose(A[0:3, 3:6], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(A[6:9, 9:12], np.eye(3), atol=1e-9)
    assert A[3, 7] == pytest.approx(-g) and A[4, 6] == pytest.approx(g)    # tilt -> horizontal accel
    assert B[5, 0] == pytest.approx(-bm) and B[3, 2] == pytest.approx(bm)  # u_z up, u_theta forward
    moments = np.array([[p.arm_length_m * p.thrust_factor, 0.0, -p.drag_factor],
                        [0.0, -p.thrust_factor * p.rotor_height_m, 0.0],
                        [p.drag_factor, 0.0, p.arm_length_m * p.thrust_factor]])
    np.testing.assert_allclose(B[9:12, 1:4], np.linalg.inv(np.array(p.inertia_kgm2)) @ moments, rtol=1e-6)
    others = np.ones_like(A, dtype=bool)
    others[0:3, 3:6] = others[6:9, 9:12] = False
    others[3, 7] = others[4, 6] = False
    assert np.max(np.abs(A[others])) < 1e-6                                # drag and gyroscopic terms vanish


def test_linearisation_is_independent_of_the_perturbation_size() -> None:
    A2, B2 = linearise(PARAMS, eps=1e-4)
    # The drag -k |v| v has zero slope at v = 0 but its central difference is -k eps: allow 2 k eps.
    np.testing.assert_allclose(A2, A, atol=4e-5)
    np.testing.assert_allclose(B2, B, rtol=1e-6, atol=1e-12)


def test_linearisation_predicts_the_nonlinear_model_near_hover() -> None:
    """The residual f(x0 + dx, u0 + du) - (A dx + B du) is small and second order in the perturbation."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        dx = rng.normal(size=12) * 1e-2
        du = rng.normal(size=4) * np.array([1e4, 1e3, 1e3, 1e3])
        residuals = []
        for scale in (1.0, 0.1):
            nonlinear = state_derivative(PARAMS, scale * dx, U_HOVER + scale * du)
            linear = A @ (scale * dx) + B @ (scale * du)
            residuals.append(np.linalg.norm(nonlinear - linear))
            assert residuals[-1] <= 0.05 * np.linalg.norm(linear)
        assert residuals[1] < 0.02 * residuals[0]          # ~1/100: quadratic


# ---- LQR gains ----------------------------------------------------------------------------------
def test_lqr_gain_solves_the_riccati_equation() -> None:
    K = lqr_gain(A, B, PAPER_Q, PAPER_R)
    P = scipy.linalg.solve_continuous_are(A, B, PAPER_Q, PAPER_R)      # unscaled reference solution
    np.testing.assert_allclose(K, np.linalg.solve(PAPER_R, B.T @ P), rtol=1e-5, atol=1e-3)


def test_paper_altitude_gains() -> None:
    """AUTHORS_MODEL.md: u_z = u_hover + 1.0e5 (z - z_ref) + 1.41e5 vz, decoupled from the other states."""
    k_z = -POSITION.K[0, 2]
    k_vz = -POSITION.K[0, 5]
    print(f"altitude gains: u_z = u_hover + {k_z:.4g} (z - z_ref) + {k_vz:.4g} vz")
    assert k_z == pytest.approx(1.0e5, rel=1e-3)
    assert k_vz == pytest.approx(1.41e5, rel=5e-3)
    others = np.delete(POSITION.K[0], [2, 5])
    assert np.max(np.abs(others)) < 1e-3


@pytest.mark.parametrize("controller", [POSITION, ATTITUDE], ids=["position", "attitude"])
def test_closed_loop_is_stable(controller) -> None:
    eig = np.linalg.eigvals(controller.A - controller.B @ controller.K)
    assert np.all(eig.real < -1e-3)


# ---- position LQR in the nonlinear model ---------------------------------------------------------
def test_position_lqr_at_the_reference_outputs_hover() -> None:
    state = hovering(-7.0)
    state[0], state[1], state[8] = 2.0, -1.0, 0.4
    u = POSITION.control(state, (2.0, -1.0, -7.0), yaw_ref=0.4)
    np.testing.assert_allclose(u, U_HOVER, atol=1e-9)
    offset = POSITION.control(hovering(-6.0), (0.0, 0.0, -7.0))             # 1 m low
    assert offset[0] == pytest.approx(PARAMS.u_hover + 1.0e5, rel=1e-3)


def _fly(controller: PositionLQR, state: np.ndarray, seconds: float, ref, yaw_ref=0.0, vel=(0.0, 0.0, 0.0),
         moving: bool = False) -> list[tuple[float, ...]]:
    model = BicopterModel(PARAMS, state)
    trace = []
    for _ in range(int(round(seconds * 1000))):
        t = model.time_s
        pos = tuple(r + v * t for r, v in zip(ref, vel)) if moving else ref
        model.step_floats(*controller.control_floats(model.state_tuple, pos, yaw_ref, vel))
        trace.append(model.state_tuple)
    return trace


@pytest.mark.slow
def test_position_lqr_is_heading_invariant() -> None:
    """A step flown at yaw 90 deg is the yaw-0 step rotated by 90 deg (gains act in the heading frame)."""
    north = _fly(POSITION, hovering(-10.0), 8.0, (2.0, 1.0, -11.0))
    start = hovering(-10.0)
    start[8] = math.pi / 2
    east = _fly(POSITION, start, 8.0, (-1.0, 2.0, -11.0), yaw_ref=math.pi / 2)
    for a, b in zip(north[::500], east[::500]):
        np.testing.assert_allclose([b[1], -b[0], b[2]], a[0:3], atol=1e-6)
    assert abs(north[-1][0] - 2.0) < 0.2 and abs(north[-1][2] + 11.0) < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("vel", [(1.0, 0.0, 0.0), (0.0, 2.0, -0.5)])
def test_velocity_reference_is_tracked(vel) -> None:
    start = hovering(-10.0)
    start[3:6] = vel
    trace = _fly(POSITION, start, 15.0, (0.0, 0.0, -10.0), vel=vel, moving=True)
    end = np.array(trace[-1])
    target = np.array([0.0, 0.0, -10.0]) + 15.0 * np.array(vel)
    assert np.linalg.norm(end[0:3] - target) < 0.05
    np.testing.assert_allclose(end[3:6], vel, atol=0.01)


@pytest.mark.slow
def test_without_drag_feedforward_the_lqr_trails_a_moving_reference() -> None:
    plain = PositionLQR(PARAMS, drag_feedforward=False)
    start = hovering(-10.0)
    start[3] = 1.0
    end = _fly(plain, start, 15.0, (0.0, 0.0, -10.0), vel=(1.0, 0.0, 0.0), moving=True)[-1]
    assert end[0] - 15.0 < -1.0      # the paper's LQR tilts only against an error: ~1.7 m behind at 1 m/s


# ---- attitude controller ------------------------------------------------------------------------
@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
def test_attitude_step_settles_fast_in_the_nonlinear_model(axis: int) -> None:
    step = math.radians(10.0)
    ref = [0.0, 0.0, 0.0]
    ref[axis] = step
    model = BicopterModel(PARAMS, hovering())
    settled_at, peak = 0.0, 0.0
    for _ in range(1500):
        model.step_floats(*ATTITUDE.control_floats(model.state_tuple, *ref, PARAMS.hover_thrust_norm))
        angles = model.state_tuple[6:9]
        peak = max(peak, angles[axis])
        if max(abs(a - r) for a, r in zip(angles, ref)) > 0.02 * step:
            settled_at = model.time_s
    print(f"attitude 10 deg step, axis {axis}: settled (2 %) at {settled_at:.3f} s, peak {math.degrees(peak):.2f} deg")
    assert settled_at < 0.6
    assert peak < 1.1 * step


def test_attitude_thrust_maps_to_u_z_max() -> None:
    u = ATTITUDE.control(hovering(), 0.0, 0.0, 0.0, 0.25)
    assert u[0] == pytest.approx(0.25 * PARAMS.u_z_max)
    np.testing.assert_allclose(u[1:], 0.0, atol=1e-9)
    # Yaw 179 deg to -179 deg is 2 deg the short way (through 180), not 358 deg back.
    wrapped = ATTITUDE.control(np.r_[hovering()[:8], math.radians(179.0), 0, 0, 0], 0, 0, math.radians(-179.0), 0.4)
    short = ATTITUDE.control(hovering(), 0, 0, math.radians(2.0), 0.4)
    np.testing.assert_allclose(wrapped, short, rtol=1e-9)


@pytest.mark.parametrize("thrust, climbs", [(0.5, True), (0.3, False)])
def test_thrust_above_hover_climbs_below_descends(thrust: float, climbs: bool) -> None:
    model = BicopterModel(PARAMS, hovering(-10.0))
    for _ in range(1000):
        model.step_floats(*ATTITUDE.control_floats(model.state_tuple, 0.0, 0.0, 0.0, thrust))
    assert (model.state[2] < -10.5) if climbs else (model.state[2] > -9.5)


def test_the_unrolled_dot_products_equal_sum_of_products_bit_for_bit():
    """The controllers' unrolled dot products (`_dot6`, `_dot12`) give what `sum(map(mul, k, e))` gave
    on this interpreter, bit for bit, signed zeros included (the lockstep digests depend on every bit)."""
    import random
    from operator import mul

    from sim_vehicle.lqr import _dot6, _dot12
    rng = random.Random(21)
    pool = (0.0, -0.0, 1.0, -1.0, 1e-300, -1e300, 3.5)
    for n, dot in ((6, _dot6), (12, _dot12)):
        for _ in range(20000):
            k = tuple(rng.choice(pool) if rng.random() < 0.3 else rng.uniform(-50.0, 50.0) for _ in range(n))
            e = tuple(rng.choice(pool) if rng.random() < 0.3 else rng.gauss(0.0, 3.0) for _ in range(n))
            assert dot(k, e).hex() == sum(map(mul, k, e)).hex(), (k, e)


def test_the_attitude_controller_inlined_equals_its_dot_products_bit_for_bit():
    """AttitudeController.control_floats (its dot products inlined) equals the same law written with
    `_dot6`, which equals sum(map(mul)) (the test above), on random states and references."""
    import random

    from sim_vehicle.lqr import _dot6, _wrap_pi
    rng = random.Random(8)
    for _ in range(20000):
        s = tuple(rng.choice((0.0, -0.0)) if rng.random() < 0.1 else rng.gauss(0.0, 2.0) for _ in range(12))
        refs = [rng.choice((0.0, -0.0, rng.gauss(0.0, 1.0))) for _ in range(3)]
        thrust = rng.uniform(0.0, 1.0)
        e = (s[6] - refs[0], s[7] - refs[1], _wrap_pi(s[8] - refs[2]), s[9], s[10], s[11])
        want = (thrust * ATTITUDE.u_z_max, *(-_dot6(row, e) for row in ATTITUDE._rows))
        got = ATTITUDE.control_floats(s, *refs, thrust)
        assert [v.hex() for v in got] == [v.hex() for v in want]


def test_the_position_lqr_inlined_equals_its_dot_products_bit_for_bit():
    """PositionLQR.control_floats (its dot products and the yaw wrap inlined) equals the law written with
    `_dot12` and `_wrap_pi`, on random states and references, still and moving (the drag trim)."""
    import math
    import random

    from sim_vehicle.lqr import _dot12, _wrap_pi
    lqr = POSITION
    rng = random.Random(9)

    def reference(state, pos_ref, yaw_ref, vel_ref):
        x, y, z, vx, vy, vz, phi, th, psi, p, q, r = state
        rvx, rvy, rvz = vel_ref
        ex, ey, evx, evy = x - pos_ref[0], y - pos_ref[1], vx - rvx, vy - rvy
        c, s = math.cos(psi), math.sin(psi)
        u_trim, phi_trim, th_trim = lqr.u_hover, 0.0, 0.0
        if rvx != 0.0 or rvy != 0.0 or rvz != 0.0:
            u_trim, phi_trim, th_trim = lqr._trim(c * rvx + s * rvy, -s * rvx + c * rvy, rvz)
        e = (c * ex + s * ey, -s * ex + c * ey, z - pos_ref[2], c * evx + s * evy, -s * evx + c * evy, vz - rvz,
             phi - phi_trim, th - th_trim, _wrap_pi(psi - yaw_ref), p, q, r)
        k0, k1, k2, k3 = lqr._rows
        return (u_trim - _dot12(k0, e), -_dot12(k1, e), -_dot12(k2, e), -_dot12(k3, e))

    for _ in range(20000):
        s = tuple(rng.choice((0.0, -0.0)) if rng.random() < 0.1 else rng.gauss(0.0, 2.0) for _ in range(12))
        pos = [rng.choice((0.0, -0.0, rng.gauss(0.0, 3.0))) for _ in range(3)]
        vel = [0.0, 0.0, 0.0] if rng.random() < 0.5 else [rng.choice((0.0, rng.gauss(0.0, 1.0))) for _ in range(3)]
        yaw = rng.choice((0.0, -0.0, rng.gauss(0.0, 2.0)))
        got = lqr.control_floats(s, pos, yaw, vel)
        want = reference(s, pos, yaw, vel)
        assert [v.hex() for v in got] == [v.hex() for v in want]


def test_the_compiled_attitude_law_equals_the_python_one_bit_for_bit():
    """AttitudeController.compiled (sim_vehicle/_cstep.c) equals `python_floats`, the reference, bit for bit on
    random states and references, signed zeros, huge, infinite and NaN values included (the yaw wrap is
    Python's float modulo)."""
    import math
    import random

    import pytest

    from sim_vehicle.lqr import ATTITUDE_IMPL
    if ATTITUDE_IMPL != "compiled":
        pytest.skip("the compiled attitude law is not built (or ALTGUARD_SIM_STEP=python)")
    rng = random.Random(11)
    pool = (0.0, -0.0, 1e-300, -1e300, 1e300, math.pi, -math.pi, 2 * math.pi, math.inf, -math.inf, math.nan)

    def draw(scale: float) -> float:
        return rng.choice(pool) if rng.random() < 0.05 else rng.gauss(0.0, scale)

    for _ in range(30000):
        s = tuple(draw(rng.choice((0.5, 3.0, 50.0))) for _ in range(12))
        refs = [draw(rng.choice((0.5, 4.0))) for _ in range(3)]
        thrust = rng.choice((0.0, -0.0, 1.0, rng.uniform(0.0, 1.0), math.nan))
        got = ATTITUDE.compiled(s, *refs, thrust)
        want = ATTITUDE.python_floats(s, *refs, thrust)
        assert type(got) is tuple and [v.hex() for v in got] == [v.hex() for v in want], (s, refs, thrust)
    assert ATTITUDE.control_floats((0.0,) * 12, 0, 0, 0, 1) == ATTITUDE.python_floats((0.0,) * 12, 0, 0, 0, 1)


def test_the_compiled_position_law_equals_the_python_one_bit_for_bit():
    """PositionLQR.control_floats compiled (sim_vehicle/_cstep.c `position_u`) equals `python_floats`, the
    reference, bit for bit on random states and references (lists and tuples; moving references go the
    Python way for the drag trim, with and without it), special values included; an infinite yaw raises
    ValueError both ways, as math.cos does."""
    import math
    import random

    import pytest

    from sim_vehicle.lqr import ATTITUDE_IMPL
    if ATTITUDE_IMPL != "compiled":
        pytest.skip("the compiled control laws are not built (or ALTGUARD_SIM_STEP=python)")
    rng = random.Random(12)
    pool = (0.0, -0.0, 1e-300, -1e300, 1e300, math.pi, -math.pi, math.inf, -math.inf, math.nan)

    def draw(scale: float) -> float:
        return rng.choice(pool) if rng.random() < 0.04 else rng.gauss(0.0, scale)

    for lqr in (POSITION, PositionLQR(PARAMS, drag_feedforward=False)):
        for _ in range(15000):
            s = tuple(draw(rng.choice((0.5, 3.0, 50.0))) for _ in range(12))
            pos = [draw(5.0) for _ in range(3)]
            vel = [rng.choice((0.0, -0.0, draw(1.0))) for _ in range(3)]
            yaw = draw(2.0)
            if rng.random() < 0.5:
                pos, vel = tuple(pos), tuple(vel)
            try:
                want = lqr.python_floats(s, pos, yaw, vel)
            except ValueError:
                with pytest.raises(ValueError):
                    lqr.control_floats(s, pos, yaw, vel)
                continue
            got = lqr.control_floats(s, pos, yaw, vel)
            assert type(got) is tuple and [v.hex() for v in got] == [v.hex() for v in want], (s, pos, yaw, vel)
