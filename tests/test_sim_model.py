"""The bicopter's nonlinear model: parameters, hover equilibrium, forces and moments, integration, ground."""

from __future__ import annotations

import math
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sim_vehicle import model as model_module
from sim_vehicle.model import (DEFAULT_CONFIG_PATH, STATE_NAMES, BicopterModel, BicopterParams, load_sim_config,
                               state_derivative)

CONFIG = load_sim_config()
PARAMS = CONFIG.params
KDRAG = 0.5 * PARAMS.air_density_kgpm3 * PARAMS.ref_area_m2 * PARAMS.drag_coefficient / PARAMS.mass_kg


def airborne(z: float = -20.0, **fields: float) -> np.ndarray:
    s = np.zeros(12)
    s[2] = z
    for name, value in fields.items():
        s[STATE_NAMES.index(name)] = value
    return s


# ---- parameters ---------------------------------------------------------------------------------
def test_config_holds_table_1_and_the_authors_inertia() -> None:
    p = PARAMS
    assert (p.mass_kg, p.gravity_mps2, p.air_density_kgpm3, p.ref_area_m2, p.drag_coefficient) == \
        (0.296, 9.81, 1.2682, 0.25, 0.32)
    assert (p.thrust_factor, p.drag_factor, p.arm_length_m, p.rotor_height_m) == (2.98e-6, 1.14e-7, 0.225, 0.0225)
    assert p.inertia_kgm2 == ((0.0049, 0.0, -0.003675), (0.0, 0.0049, 0.0), (-0.003675, 0.0, 0.0088))
    assert p.tilt_max_rad == pytest.approx(math.radians(30.0))
    assert p.motor_time_constant_s == 0.0 and p.servo_time_constant_s == 0.0
    assert (CONFIG.home_lat_deg, CONFIG.home_lon_deg, CONFIG.home_alt_amsl_m) == (47.397742, 8.545594, 488.0)
    assert CONFIG.telemetry_rates_hz["ATTITUDE"] == 50.0 and CONFIG.telemetry_rates_hz["LOCAL_POSITION_NED"] == 50.0


def test_hover_numbers() -> None:
    assert PARAMS.u_hover == pytest.approx(974_416.0, abs=1.0)
    assert PARAMS.hover_rotor_speed_rad_s * 60.0 / (2.0 * math.pi) == pytest.approx(6665.0, abs=1.0)
    assert PARAMS.u_z_max / PARAMS.u_hover == pytest.approx(2.5, rel=1e-3)     # thrust / weight
    assert PARAMS.hover_thrust_norm == pytest.approx(0.4, rel=1e-3)


def _write_config(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())
    edit(data)
    path = tmp_path / "bicopter.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_product_of_inertia_is_settable(tmp_path: Path) -> None:
    path = _write_config(tmp_path, lambda d: d["vehicle"]["inertia_kgm2"].update(ixz=0.0))
    assert load_sim_config(path).params.inertia_kgm2 == ((0.0049, 0, 0), (0, 0.0049, 0), (0, 0, 0.0088))


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["vehicle"].update(wingspan_m=1.0), "unknown keys"),
    (lambda d: d["vehicle"].pop("mass_kg"), "missing keys"),
    (lambda d: d["vehicle"].update(mass_kg=-1.0), "mass_kg"),
    (lambda d: d["vehicle"]["inertia_kgm2"].update(ixz=-0.01), "positive definite"),
    (lambda d: d["home"].update(alt_m=1.0), "unknown keys"),
])
def test_bad_config_is_rejected_with_the_key(tmp_path: Path, edit, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_sim_config(_write_config(tmp_path, edit))


def test_replace_changes_and_validates() -> None:
    light = PARAMS.replace(mass_kg=0.8 * PARAMS.mass_kg)
    assert light.u_hover == pytest.approx(0.8 * PARAMS.u_hover)
    assert light.omega_max_rad_s == PARAMS.omega_max_rad_s
    with pytest.raises(ValueError, match="omega_min_rad_s"):
        PARAMS.replace(omega_min_rad_s=2000.0)
    assert isinstance(light, BicopterParams)


# ---- dynamics -----------------------------------------------------------------------------------
def test_hover_is_an_exact_equilibrium() -> None:
    xdot = state_derivative(PARAMS, airborne(-12.0, x=5.0, y=4.0, psi=0.7), np.array([PARAMS.u_hover, 0, 0, 0]))
    assert np.max(np.abs(xdot)) < 1e-12
    model = BicopterModel(PARAMS, airborne(-12.0))
    for _ in range(2000):
        model.step(np.array([PARAMS.u_hover, 0.0, 0.0, 0.0]))
    assert model.time_s == pytest.approx(2.0)
    np.testing.assert_allclose(model.state, airborne(-12.0), atol=1e-12)
    np.testing.assert_allclose(model.rotor_speeds_rad_s * 60 / (2 * math.pi), [6665.4, 6665.4], atol=0.1)
    np.testing.assert_array_equal(model.tilts_rad, [0.0, 0.0])
    assert model.thrust_force_n == pytest.approx(PARAMS.mass_kg * PARAMS.gravity_mps2, rel=1e-12)
    np.testing.assert_allclose(model.accel_ned, 0.0, atol=1e-9)
    assert not model.on_ground


def test_forces_and_moments_have_the_fixed_geometry() -> None:
    """Rotor 1 left (y = -a), rotors above the CoM (z = -h): signs and sizes of eqs. 4, 6, 7."""
    p = PARAMS.replace(inertia_kgm2=((0.0049, 0, 0), (0, 0.0049, 0), (0, 0, 0.0088)))
    s = airborne()
    b, a, h, d, m = p.thrust_factor, p.arm_length_m, p.rotor_height_m, p.drag_factor, p.mass_kg
    du = 1e4
    roll = state_derivative(p, s, [p.u_hover, du, 0, 0])   # more thrust on the left rotor: roll right
    assert roll[9] == pytest.approx(a * b * du / 0.0049) and roll[9] > 0
    assert roll[11] == pytest.approx(d * du / 0.0088)      # rotor drag torque, eq. 6
    pitch = state_derivative(p, s, [p.u_hover, 0, du, 0])  # both rotors tilted forward: nose down
    assert pitch[10] == pytest.approx(-b * h * du / 0.0049) and pitch[10] < 0
    assert pitch[3] == pytest.approx(b * du / m)            # and a forward force
    yaw = state_derivative(p, s, [p.u_hover, 0, 0, du])     # left forward, right back: yaw right
    assert yaw[11] == pytest.approx(a * b * du / 0.0088) and yaw[11] > 0
    assert yaw[9] == pytest.approx(-d * du / 0.0049)


def test_tilted_thrust_accelerates_in_ned() -> None:
    # Nose down 0.1 rad at hover thrust accelerates north; rolled right accelerates east; at yaw 90 deg
    # the nose-down acceleration points east.
    g = PARAMS.gravity_mps2
    u = [PARAMS.u_hover, 0, 0, 0]
    down = state_derivative(PARAMS, airborne(theta=-0.1), u)
    assert down[3] == pytest.approx(g * math.sin(0.1)) and down[5] == pytest.approx(g * (1 - math.cos(0.1)))
    right = state_derivative(PARAMS, airborne(phi=0.1), u)
    assert right[4] == pytest.approx(g * math.sin(0.1))
    east = state_derivative(PARAMS, airborne(theta=-0.1, psi=math.pi / 2), u)
    assert east[4] == pytest.approx(g * math.sin(0.1)) and abs(east[3]) < 1e-12


def test_drag_is_quadratic_relative_to_the_air() -> None:
    u = [PARAMS.u_hover, 0, 0, 0]
    moving = state_derivative(PARAMS, airborne(vx=3.0, vy=-4.0), u)
    np.testing.assert_allclose(moving[3:6], [-KDRAG * 5 * 3, KDRAG * 5 * 4, 0.0], atol=1e-12)
    updraft = state_derivative(PARAMS, airborne(), u, wind_ned=np.array([0.0, 0.0, -2.0]))
    assert updraft[5] == pytest.approx(-KDRAG * 4.0)                   # pushed up
    riding = state_derivative(PARAMS, airborne(vx=5.0), u, wind_ned=np.array([5.0, 0.0, 0.0]))
    assert abs(riding[3]) < 1e-12                                       # moving with the air: no drag


def test_free_fall_reaches_the_drag_terminal_velocity() -> None:
    model = BicopterModel(PARAMS, airborne(-1000.0))
    for _ in range(15000):
        model.step_floats(0.0, 0.0, 0.0, 0.0)
    assert model.state[5] == pytest.approx(math.sqrt(PARAMS.gravity_mps2 / KDRAG), rel=1e-4)   # ~7.57 m/s


def test_torque_free_rotation_conserves_momentum_and_energy() -> None:
    """Euler's equations with the full tensor (Ixz != 0): |I w| (body) and w.Iw/2 are invariants."""
    inertia = np.array(PARAMS.inertia_kgm2)
    params = PARAMS.replace(thrust_factor=1e-30, drag_factor=0.0)   # no rotor moments
    w0 = np.array([2.0, -1.0, 3.0])
    model = BicopterModel(params, airborne(-1e6, p=w0[0], q=w0[1], r=w0[2]))
    for _ in range(1000):
        model.step_floats(0.0, 0.0, 0.0, 0.0)
    w = model.state[9:12]
    assert not np.allclose(w, w0, atol=1e-2)                          # the rates do change...
    assert np.linalg.norm(inertia @ w) == pytest.approx(np.linalg.norm(inertia @ w0), rel=1e-9)
    assert w @ inertia @ w == pytest.approx(w0 @ inertia @ w0, rel=1e-9)


def test_euler_kinematics_eq_9() -> None:
    xdot = state_derivative(PARAMS, airborne(phi=0.3, theta=0.2, p=0.1, q=0.2, r=0.3), [PARAMS.u_hover, 0, 0, 0])
    phi, th, p, q, r = 0.3, 0.2, 0.1, 0.2, 0.3
    expected = [p + math.sin(phi) * math.tan(th) * q + math.cos(phi) * math.tan(th) * r,
                math.cos(phi) * q - math.sin(phi) * r,
                (math.sin(phi) * q + math.cos(phi) * r) / math.cos(th)]
    np.testing.assert_allclose(xdot[6:9], expected, rtol=1e-12)


def test_rk4_matches_a_known_solution() -> None:
    # Diagonal inertia, no drag: a constant yaw rate gives psi = r t; constant u_z gives z = z0 + a t^2 / 2.
    params = PARAMS.replace(drag_coefficient=0.0, inertia_kgm2=((0.0049, 0, 0), (0, 0.0049, 0), (0, 0, 0.0088)))
    model = BicopterModel(params, airborne(-10.0, r=0.5))
    for _ in range(1000):
        model.step_floats(1.5 * params.u_hover, 0.0, 0.0, 0.0)
    assert model.state[2] == pytest.approx(-10.0 + 0.5 * params.gravity_mps2 * (1 - 1.5), rel=1e-12)
    assert model.state[8] == pytest.approx(0.5, rel=1e-12)


def test_float_hot_path_matches_rk4_on_the_reference_derivative() -> None:
    rng = np.random.default_rng(7)
    for _ in range(10):
        state = airborne(-30.0) + rng.normal(size=12) * [1, 1, 1, 2, 2, 2, 0.3, 0.3, 1, 1, 1, 1]
        u = np.array([PARAMS.u_hover, 0, 0, 0]) + rng.normal(size=4) * [1e5, 5e4, 5e4, 5e4]
        wind = rng.normal(size=3)
        dt = 0.001
        k1 = state_derivative(PARAMS, state, u, wind)
        k2 = state_derivative(PARAMS, state + dt / 2 * k1, u, wind)
        k3 = state_derivative(PARAMS, state + dt / 2 * k2, u, wind)
        k4 = state_derivative(PARAMS, state + dt * k3, u, wind)
        model = BicopterModel(PARAMS, state)
        model.step(u, dt, wind)
        np.testing.assert_allclose(model.applied_u_virtual, u, rtol=1e-12)        # unsaturated
        np.testing.assert_allclose(model.state, state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-12, atol=1e-12)


def test_saturation_reaches_the_rotors() -> None:
    model = BicopterModel(PARAMS, airborne())
    model.step(np.array([10 * PARAMS.u_hover, 0.0, 10 * PARAMS.u_hover, 0.0]))
    np.testing.assert_allclose(model.rotor_speeds_rad_s, PARAMS.omega_max_rad_s)
    np.testing.assert_allclose(model.tilts_rad, PARAMS.tilt_max_rad)
    assert model.applied_u_virtual[0] == pytest.approx(PARAMS.u_z_max * math.cos(PARAMS.tilt_max_rad))


def test_motor_and_servo_lag_are_first_order() -> None:
    params = PARAMS.replace(motor_time_constant_s=0.05, servo_time_constant_s=0.02)
    model = BicopterModel(params, airborne())
    w_hover = params.hover_rotor_speed_rad_s
    for _ in range(2000):
        model.step_floats(params.u_hover, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(model.rotor_speeds_rad_s, w_hover, rtol=1e-9)  # settled from omega_min
    u_theta = params.u_hover * math.tan(0.2)
    for _ in range(20):                                                        # one servo time constant
        model.step_floats(params.u_z_max, 0.0, u_theta, 0.0)
    w_target = math.sqrt(params.u_z_max / 2)
    assert model.tilts_rad[0] == pytest.approx((1 - math.exp(-1)) * math.atan(u_theta / params.u_z_max), rel=1e-6)
    for _ in range(30):                                                        # 50 ms total: one motor constant
        model.step_floats(params.u_z_max, 0.0, 0.0, 0.0)
    expected = w_target - (w_target - w_hover) * math.exp(-1)
    assert model.rotor_speeds_rad_s[0] == pytest.approx(expected, rel=1e-3)


def test_non_finite_input_is_refused() -> None:
    model = BicopterModel(PARAMS, airborne())
    with pytest.raises(ValueError):
        model.step(np.array([math.nan, 0, 0, 0]))
    with pytest.raises(ValueError):
        model.step(np.array([PARAMS.u_hover, 0, 0, 0]), wind_ned=np.array([0, math.inf, 0]))
    np.testing.assert_array_equal(model.state, airborne())


def test_state_is_a_read_only_copy_and_assignable() -> None:
    model = BicopterModel(PARAMS)
    with pytest.raises(ValueError):
        model.state[2] = -5.0
    model.state = airborne(-5.0)
    assert model.state[2] == -5.0 and not model.on_ground
    assert model.state_tuple == tuple(airborne(-5.0))


# ---- ground contact ------------------------------------------------------------------------------
def test_resting_on_the_ground_with_zero_or_low_thrust_stays_put() -> None:
    model = BicopterModel(PARAMS)
    assert model.on_ground
    for u_z in (0.0, 0.99 * PARAMS.u_hover):
        for _ in range(1000):
            model.step_floats(u_z, 1e5, 1e5, 1e5)
            assert model.state[2] == 0.0
        np.testing.assert_array_equal(model.state, np.zeros(12))
        assert model.on_ground


def test_full_thrust_lifts_off() -> None:
    model = BicopterModel(PARAMS)
    for _ in range(500):
        model.step_floats(PARAMS.u_z_max, 0.0, 0.0, 0.0)
    assert not model.on_ground
    # Vertical climb against quadratic drag from rest: height = ln(cosh(sqrt(A k) t)) / k, A = 1.5 g net.
    a_net = (PARAMS.u_z_max / PARAMS.u_hover - 1.0) * PARAMS.gravity_mps2
    assert -model.state[2] == pytest.approx(math.log(math.cosh(math.sqrt(a_net * KDRAG) * 0.5)) / KDRAG, rel=1e-6)


def test_drop_lands_without_bounce_or_tipping() -> None:
    model = BicopterModel(PARAMS, airborne(-2.0, phi=0.1, theta=-0.05, vx=1.0))
    landed_at = None
    for i in range(3000):
        model.step_floats(0.5 * PARAMS.u_hover, 0.0, 0.0, 0.0)
        assert model.state[2] <= 0.0
        if model.on_ground and landed_at is None:
            landed_at = i
            s = model.state
            np.testing.assert_array_equal(s[2:8], 0.0)
            np.testing.assert_array_equal(s[9:12], 0.0)
    assert landed_at is not None
    assert model.on_ground and model.state[2] == 0.0
    np.testing.assert_array_equal(model.accel_ned, 0.0)


# ---- the hot path --------------------------------------------------------------------------------
def test_the_float_hot_path_steps_like_the_array_step() -> None:
    """5000 steps of 1 ms through `step_floats` end where `step` ends. The speed (steps per second, x real
    time) is a benchmark figure: altguard-bench-sim reports it."""
    fast, ref = BicopterModel(PARAMS, airborne(-50.0)), BicopterModel(PARAMS, airborne(-50.0))
    u = (PARAMS.u_hover * 1.01, 100.0, 200.0, 300.0)
    for _ in range(5000):
        fast.step_floats(*u)
        ref.step(np.array(u))
    np.testing.assert_allclose(fast.state, ref.state, rtol=1e-9, atol=1e-9)
    assert np.all(np.isfinite(fast.state)) and fast.state[2] < -50.0     # climbed on 1 % above hover


# ---- the compiled step ---------------------------------------------------------------------------
compiled_only = pytest.mark.skipif(model_module._Stepper is None, reason="the compiled step is not built")


def _fly_both(params: BicopterParams, steps: int, seed: int) -> tuple[int, int]:
    """Step a compiled and a Python model with the same random inputs, winds and step lengths (lifting off,
    flying, landing); assert equal bits after every step. Returns (ground contacts, steps flown airborne)."""
    rng = random.Random(seed)
    fast, ref = BicopterModel(params, compiled=True), BicopterModel(params, compiled=False)
    assert fast.compiled and not ref.compiled
    contacts = airborne_steps = 0
    for i in range(steps):
        if i % 2500 == 0:
            u = (rng.uniform(-0.2, 2.2) * params.u_hover, rng.gauss(0, 3000), rng.gauss(0, 3000), rng.gauss(0, 3000))
            wind = (rng.gauss(0, 3), rng.gauss(0, 3), rng.gauss(0, 1))
            fast.wind_ned = ref.wind_ned = (rng.gauss(0, 1), 0.0, rng.gauss(0, 0.5))
        args = (u[0] + rng.gauss(0, 20), *u[1:], 0.001 if i % 7 else 0.0025, *wind)
        was = fast.on_ground
        fast.step_floats(*args)
        ref.step_floats(*args)
        assert fast.state_tuple == ref.state_tuple, f"step {i}"
        assert (fast.on_ground, fast.time_s, fast.applied_u_virtual.tolist(), fast.accel_ned.tolist(),
                fast.rotor_speeds_rad_s.tolist(), fast.tilts_rad.tolist()) == \
            (ref.on_ground, ref.time_s, ref.applied_u_virtual.tolist(), ref.accel_ned.tolist(),
             ref.rotor_speeds_rad_s.tolist(), ref.tilts_rad.tolist()), f"step {i}"
        contacts += fast.on_ground and not was
        airborne_steps += not fast.on_ground
    return contacts, airborne_steps


@compiled_only
@pytest.mark.parametrize("lags", [(0.0, 0.0), (0.03, 0.02)], ids=["no lag", "motor and servo lag"])
def test_the_compiled_step_gives_the_python_steps_bits(lags: tuple[float, float]) -> None:
    """The compiled step (sim_vehicle/_cstep.c) is the Python step (the reference) to the bit: 60000 random
    steps through lift-offs, flight, saturation, wind and touchdowns."""
    params = PARAMS.replace(motor_time_constant_s=lags[0], servo_time_constant_s=lags[1])
    contacts, airborne_steps = _fly_both(params, 60000, seed=7)
    assert contacts >= 2 and airborne_steps >= 10000


@compiled_only
def test_the_compiled_step_refuses_what_the_python_step_refuses() -> None:
    for compiled in (True, False):
        model = BicopterModel(PARAMS, airborne(), compiled=compiled)
        with pytest.raises(ValueError, match="finite"):
            model.step_floats(math.nan, 0.0, 0.0, 0.0)
        with pytest.raises(ValueError, match="finite"):
            model.step_floats(PARAMS.u_hover, 0.0, 0.0, 0.0, 0.001, 0.0, math.inf, 0.0)
        with pytest.raises(ValueError, match="dt"):
            model.step_floats(PARAMS.u_hover, 0.0, 0.0, 0.0, 0.0)
        assert model.time_s == 0.0 and model.state_tuple == tuple(airborne())


def test_which_step_runs_is_visible() -> None:
    assert model_module.STEP_IMPL in ("compiled", "python")
    assert BicopterModel(PARAMS).compiled == (model_module.STEP_IMPL == "compiled")
    assert not BicopterModel(PARAMS, compiled=False).compiled
    if model_module._Stepper is None:
        with pytest.raises(ValueError, match="not built"):
            BicopterModel(PARAMS, compiled=True)


@pytest.mark.io
def test_the_environment_forces_the_python_step() -> None:
    env = {**os.environ, "ALTGUARD_SIM_STEP": "python"}
    out = subprocess.run([sys.executable, "-c", "from sim_vehicle import model; "
                          "print(model.STEP_IMPL, model.BicopterModel(model.load_sim_config().params).compiled)"],
                         capture_output=True, text=True, env=env, timeout=60, check=True).stdout.split()
    assert out == ["python", "False"]
