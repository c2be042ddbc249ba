"""gateway.vehicle.hover: the online hover-thrust estimate on synthetic telemetry and on the simulated bicopter
(mass mismatch, tilt), its acceptance rules and bounds, and the choice of source with its notices."""

from __future__ import annotations

import math
import random

import pytest

from gateway.safety.barriers import GRAVITY_MPS2
from gateway.vehicle.hover import (CONSERVATIVE_HOVER_THRUST, EstimatorSettings, HoverEstimator, HoverThrust)
from sim_vehicle.lqr import AttitudeController
from sim_vehicle.model import BicopterModel, load_sim_config

G = GRAVITY_MPS2


def synthetic(est: HoverEstimator | HoverThrust, t_hover: float, seconds: float, rate_hz: float = 50.0,
              noise: float = 0.0, tilt: float = 0.0, seed: int = 1) -> list:
    """Exact vertical dynamics z'' = g - g T cos(tilt)/T_hover under a gentle sinusoidal thrust, sampled at
    `rate_hz` with velocity noise (m/s, 1 sigma). Returns whatever the estimator returned per sample."""
    rng = random.Random(seed)
    vz, out, dt = 0.0, [], 1.0 / rate_hz
    for i in range(int(seconds * rate_hz)):
        t = i * dt
        thrust = t_hover / math.cos(tilt) * (1.0 + 0.05 * math.sin(0.7 * t))
        feed = est.on_sample if isinstance(est, HoverThrust) else est.observe
        out.append(feed(t, vz + rng.gauss(0.0, noise), tilt, 0.0, thrust, True))
        vz += (G - G * thrust * math.cos(tilt) / t_hover) * dt
    return out


def test_estimate_converges_on_exact_dynamics_with_tilt_and_noise() -> None:
    est = HoverEstimator()
    synthetic(est, 0.47, 30.0, noise=0.02, tilt=0.3)
    assert est.converged and est.estimate == pytest.approx(0.47, rel=0.01)


@pytest.mark.parametrize("case", ["no_command", "on_ground", "too_fast", "too_tilted", "thrust_nan"])
def test_samples_outside_the_model_never_make_an_estimate(case: str) -> None:
    est = HoverEstimator()
    for i in range(200):
        t = i * 0.02
        vz, tilt, thrust, airborne = 0.0, 0.0, 0.4, True
        if case == "no_command":
            thrust = None
        elif case == "on_ground":
            airborne = False
        elif case == "too_fast":
            vz = 1.5
        elif case == "too_tilted":
            tilt = 0.7
        elif case == "thrust_nan":
            thrust = math.nan
        assert est.observe(t, vz, tilt, 0.0, thrust, airborne) is None
    assert est.estimate is None and est.windows == 0


def test_accelerating_windows_are_rejected() -> None:
    est = HoverEstimator()
    for i in range(51):                           # 1.8 m/s^2 down for 1 s, staying below the speed limit
        t = i * 0.02
        assert est.observe(t, -0.9 + 1.8 * t, 0.0, 0.0, 0.3, True) is None
    assert est.estimate is None and est.rejected == 1


def test_estimate_is_bounded_around_the_vehicle_parameter() -> None:
    est = HoverEstimator()
    est.set_reference(0.2)                        # the parameter says 0.2, the flight says 0.47
    synthetic(est, 0.47, 20.0)
    assert est.estimate == pytest.approx(0.3)     # 1.5 x the parameter
    est.set_reference(None)
    assert est.bounds == (0.05, 0.95)


def test_sources_in_order_and_their_notices() -> None:
    hover = HoverThrust("auto", HoverEstimator(EstimatorSettings(min_windows=3)))
    assert (hover.value, hover.source) == (CONSERVATIVE_HOVER_THRUST, "default")
    assert hover.start_notice() == [f"hover thrust unknown: {CONSERVATIVE_HOVER_THRUST:g} until read"]
    assert hover.on_param("OTHER", 0.5) == []
    assert hover.on_param("MPC_THR_HOVER", 0.4) == ["hover thrust 0.400 from MPC_THR_HOVER"]
    assert (hover.value, hover.source) == (0.4, "MPC_THR_HOVER") and hover.start_notice() == []
    assert hover.on_param("MPC_THR_HOVER", 0.4) == []            # repeated: nothing to say
    notices = [n for ns in synthetic(hover, 0.44, 10.0) for n in ns]
    assert hover.source == "estimate" and hover.value == pytest.approx(0.44, rel=0.01)
    assert notices and notices[0].startswith("hover est 0.4") and "in use (param 0.400)" in notices[0]
    assert all(len(n) <= 40 for n in notices)
    assert len(notices) <= 3                                      # only when it moved by > 5 %


def test_configured_value_wins_and_a_disagreeing_parameter_is_reported() -> None:
    hover = HoverThrust(0.4)
    assert hover.on_param("MPC_THR_HOVER", 0.41) == []            # within 5 %
    assert hover.on_param("MPC_THR_HOVER", 0.5) == ["config hover 0.40 vs MPC_THR_HOVER 0.50"]
    notices = [n for ns in synthetic(hover, 0.5, 10.0) for n in ns]
    assert hover.value == 0.4 and hover.source == "config"
    assert notices and "config 0.400 in use" in notices[0]
    assert hover.reconfigure("auto") == ["hover thrust 0.500 (estimate)"]
    assert hover.value == pytest.approx(0.5, rel=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("mass_factor, motor_lag_s", [(0.8, 0.0), (1.2, 0.0), (1.2, 0.05)])
def test_estimate_on_the_simulated_bicopter_with_a_mass_mismatch(mass_factor: float, motor_lag_s: float) -> None:
    """The bicopter (RK4, drag, tilting rotors, optional motor lag) flown by a controller that believes
    hover is 0.4 while the true mass is off by 20 %: climb to 3 m, then fly side to side (roll +-0.2 rad).
    Telemetry at 50 Hz."""
    base = load_sim_config().params
    params = base.replace(mass_kg=base.mass_kg * mass_factor, motor_time_constant_s=motor_lag_s)
    truth = params.hover_thrust_norm
    model = BicopterModel(params)
    attitude = AttitudeController(params)
    est = HoverEstimator()
    thrust, roll_ref, assumed = 0.0, 0.0, base.hover_thrust_norm
    for step in range(14_000):                                  # 14 s at 1 ms
        s = model.state_tuple
        if step % 20 == 0:                                      # 50 Hz: telemetry in, command out
            t = step * 1e-3
            z, vz, roll, pitch = s[2], s[5], s[6], s[7]
            if step:
                est.observe(t, vz, roll, pitch, thrust, -z > 0.5)
            roll_ref = 0.2 * math.sin(1.5 * t) if t > 6.0 else 0.0
            tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
            thrust = min(max(assumed * (1.0 + (1.0 * (z + 3.0) + 1.8 * vz) / G) / tilt, 0.0), 1.0)
        model.step_floats(*attitude.control_floats(s, roll_ref, 0.0, 0.0, thrust))
    print(f"mass x{mass_factor}, motor lag {motor_lag_s} s: true hover {truth:.4f}, estimate {est.estimate:.4f} after {est.windows} windows"
          f" ({est.rejected} rejected), error {100 * (est.estimate - truth) / truth:+.2f} %")
    assert est.converged and est.estimate == pytest.approx(truth, rel=0.02)
