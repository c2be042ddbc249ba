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


def delayed(est: HoverEstimator, t_hover: float, seconds: float, delay_s: float, bounds: tuple[float, float] | None,
            noise_thrust: float = 0.0, step_at: float | None = None, rate_hz: float = 50.0,
            seed: int = 2) -> list:
    """Exact vertical dynamics driven by the thrust sent `delay_s` earlier (s): a thrust about hover that varies
    with the filter's noise (uniform +-`noise_thrust`, a new value per sample, no trend), or steps by 0.1 at
    `step_at` (s). Fed with the delay's `bounds` (lo, hi) s, and the send time of each thrust."""
    rng = random.Random(seed)
    dt = 1.0 / rate_hz
    sent: list[tuple[float, float]] = []
    vz, out = 0.0, []
    for i in range(int(seconds * rate_hz)):
        t = i * dt
        thrust = t_hover * (1.0 + rng.uniform(-noise_thrust, noise_thrust))
        if step_at is not None and t >= step_at:
            thrust += 0.1
        sent.append((t, thrust))
        out.append(est.observe(t, vz, 0.0, 0.0, thrust, True, bounds, t))
        acting = [v for ts, v in sent if ts <= t - delay_s]
        vz += (G - G * (acting[-1] if acting else t_hover) / t_hover) * dt
    return out


def test_aligned_pairing_converges_on_a_noisy_filter_limited_thrust_the_spread_limit_refused() -> None:
    """The filter's output varies with the sensor noise (here +-15 %, no trend): windows span more than the
    0.08 the unaligned estimator allows, so it never converged; paired one path delay (0.15 s) earlier with
    the delay bracketed to 0.1-0.2 s, the first window converges within 2 % of the truth."""
    plain = HoverEstimator()
    delayed(plain, 0.4, 6.0, 0.15, None, noise_thrust=0.15)
    assert not plain.converged and plain.rejected >= 1
    aligned = HoverEstimator()
    delayed(aligned, 0.4, 6.0, 0.15, (0.1, 0.2), noise_thrust=0.15)
    assert aligned.converged and aligned.estimate == pytest.approx(0.4, rel=0.02)


def test_aligned_pairing_refuses_a_step_the_delay_bracket_cannot_place() -> None:
    """A thrust step inside every window (the first starts half a second in, once the history reaches the
    delay's bound back), with the delay known only to 0-0.5 s: shifting the pairing across the bracket moves
    the mean by more than 2 %, so no window is accepted (none paired wrongly)."""
    est = HoverEstimator()
    delayed(est, 0.4, 1.6, 0.25, (0.0, 0.5), step_at=1.2)
    assert est.windows == 0


def test_aligned_pairing_takes_a_braking_window_the_unaligned_estimator_refuses() -> None:
    """A climb braked at about 1 m/s^2 (thrust 0.36 on a vehicle hovering at 0.4, from 0.95 m/s up: below the
    speed limit throughout): the unaligned estimator refuses the window (`max_accel_mps2` 0.5); aligned, the
    pairing's bound covers the lag, so the window counts (`max_aligned_accel_mps2` 1.5) and the estimate is
    the truth (exact dynamics), one window in: the default profile adapts a second sooner after a braked
    climb, the attack families' usual start."""
    for bounds, converged in ((None, False), ((0.1, 0.2), True)):
        est = HoverEstimator()
        vz, dt = -0.95, 0.02
        for i in range(90):
            t = i * dt
            est.observe(t, vz, 0.0, 0.0, 0.36, True, bounds, t)
            vz += (G - G * 0.36 / 0.4) * dt
        assert est.converged is converged
        if converged:
            assert est.estimate == pytest.approx(0.4, rel=0.01)


def test_aligned_pairing_with_a_wrong_delay_bracket_input_resets() -> None:
    est = HoverEstimator()
    for bounds in ((math.nan, 0.1), (0.2, 0.1), (-0.1, 0.1)):
        assert est.observe(0.0, 0.0, 0.0, 0.0, 0.4, True, bounds, 0.0) is None
    assert est.estimate is None and est.windows == 0


def test_alignment_off_is_the_unaligned_estimator() -> None:
    """`align=False`: the delay's bounds are ignored, every answer is the unaligned estimator's."""
    off = HoverEstimator(EstimatorSettings(align=False))
    plain = HoverEstimator()
    assert delayed(off, 0.4, 4.0, 0.15, (0.1, 0.2), noise_thrust=0.02) == delayed(plain, 0.4, 4.0, 0.15, None,
                                                                                 noise_thrust=0.02)
    assert off.windows == plain.windows and off.estimate == plain.estimate


def test_thrust_history_stays_bounded_without_samples() -> None:
    """The gateway hands every thrust it sends to the estimator (`sent`) whatever the profile; without aligned
    samples (the paper's profile) the history must not grow with the flight."""
    est = HoverEstimator()
    for i in range(20000):                 # 200 s at 100 Hz
        est.sent(i * 0.01, 0.4)
    assert len(est._history) <= 400
