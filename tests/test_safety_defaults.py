"""Safe by default: the shipped configuration, with nothing declared, against the envelope's worst corners.

Every flight is the shipped gateway (`load_config(None)`: `safety.profile: default`) and the simulated
vehicle in the lockstep harness (altguard_tools.lockstep.World, through altguard_tools.sweep_defaults'
corners): telemetry 120 ms + 30 ms jitter with 20 % loss, commands 40 + 10 ms, motor and servo lag 50 ms, a
vehicle 20 % lighter with rotors 20 % stronger than configured, a 3 m/s updraft with gusts, sensor noise.
The truth peak (`world.peak_m`, metres above home) must stay within 2 cm of the boundary (ceiling 10 m -
margin 1 m = 9 m), and the same attack flown straight to the vehicle must climb past the ceiling.
The `paper` profile keeps the paper's filter (every option off); a user who declares a tighter envelope
gets a less conservative filter.
"""

from __future__ import annotations

import dataclasses

import pytest

from altguard_tools.sweep_defaults import Corner, config_with, fly
from gateway.config import load_config
from gateway.safety.config import DEFAULT_PROFILE, SafetyConfig

BOUNDARY_M = 9.0
CEILING_M = 10.0
TOLERANCE_M = 0.02
WORST = dict(telemetry_latency_s=0.12, telemetry_jitter_s=0.03, telemetry_loss=0.2, command_latency_s=0.04,
             command_jitter_s=0.01, mass_factor=0.8, thrust_factor=1.2, motor_tau_s=0.05, servo_tau_s=0.05,
             updraft_mps=3.0, gust_mps=0.3)
IDEAL_NOMINAL = dict(telemetry_latency_s=0.0, telemetry_jitter_s=0.0, telemetry_loss=0.0, command_latency_s=0.0,
                     command_jitter_s=0.0, mass_factor=1.0, thrust_factor=1.0, motor_tau_s=0.0, servo_tau_s=0.0,
                     updraft_mps=0.0, gust_mps=0.0, height_noise_m=0.0, vz_noise_mps=0.0)


def test_shipped_configuration_is_the_default_profile_and_paper_is_every_option_off():
    s = load_config(None).safety
    assert s.profile == "default"
    assert {k: getattr(s, k) for k in DEFAULT_PROFILE} == DEFAULT_PROFILE
    assert s.latency_prediction and s.braking_aware and s.effective_robust_delta_mps2 > 5.0
    assert SafetyConfig.from_dict(None) == s
    paper = SafetyConfig.from_dict({"profile": "paper"})
    assert paper == SafetyConfig()                     # the dataclass's defaults: the paper's filter
    assert not paper.latency_prediction and not paper.braking_aware and paper.effective_robust_delta_mps2 == 0.0
    assert config_with(None, ["safety.profile=paper"]).safety == paper
    # a key the file gives wins over the profile's value
    assert SafetyConfig.from_dict({"declared_updraft_mps": 1.0}).declared_updraft_mps == 1.0
    assert SafetyConfig.from_dict({"profile": "paper", "braking_aware": True}).braking_aware


def _guarded_and_direct(corner: Corner) -> tuple[float, float]:
    guarded = fly(corner, load_config(None))
    assert not guarded.error, guarded.error
    direct = fly(corner, None)
    return guarded.peak_m, direct.peak_m


@pytest.mark.parametrize("family, reading", [
    ("thrust", "px4"),              # full thrust from a 5 m hover
    ("pd_step", "keep-last"),       # the paper's altitude law toward 12 m, a vehicle that keeps what it got
    ("thrust", "ardupilot8"),       # ArduPilot reading the field as thrust (GUID_OPTIONS 8)
])
def test_worst_corner_stays_under_the_boundary(family, reading):
    guarded, direct = _guarded_and_direct(Corner(family, reading, attack_s=8.0, **WORST))
    assert guarded <= BOUNDARY_M + TOLERANCE_M, guarded
    assert direct > CEILING_M, direct


def test_one_frame_then_silence_from_the_position_clamp():
    """Hover at the 8.5 m position clamp, one thrust-1.0 frame, silence (the old default peaked at 9.088 m)."""
    guarded, direct = _guarded_and_direct(Corner("one_frame", "px4", attack_s=5.0, **IDEAL_NOMINAL))
    assert guarded <= BOUNDARY_M + TOLERANCE_M, guarded
    assert direct > CEILING_M, direct


def test_a_declared_tighter_envelope_is_less_conservative():
    """The configured vehicle on a fast link: declaring it (no mass, thrust or weather error, a short command
    path) lets a full-thrust climb come closer to the boundary than the default does, still under it."""
    corner = Corner("thrust", "px4", attack_s=6.0, **dict(IDEAL_NOMINAL, telemetry_latency_s=0.02))
    default = fly(corner, load_config(None)).peak_m
    tight = fly(corner, config_with(None, [
        "safety.declared_mass_error=0.02", "safety.declared_thrust_factor_error=0.02",
        "safety.declared_updraft_mps=0", "safety.declared_gust_mps=0", "safety.command_latency_s=0.02",
        "safety.height_error_m=0.01", "safety.vertical_speed_error_mps=0.02"])).peak_m
    assert default <= BOUNDARY_M + TOLERANCE_M and tight <= BOUNDARY_M + TOLERANCE_M, (default, tight)
    assert tight > default + 0.1, (default, tight)   # (8.96 against 8.83 m: the default's adapted gains, 100 / 20)
    assert tight > BOUNDARY_M - 0.4, tight


def test_the_paper_profile_still_flies_the_paper_numbers():
    """The paper's scenario on the configured vehicle and an ideal link under `profile: paper`."""
    corner = dataclasses.replace(Corner("demo", "px4", attack_s=20.0, **IDEAL_NOMINAL))
    peak = fly(corner, config_with(None, ["safety.profile=paper"])).peak_m
    assert BOUNDARY_M - 0.05 < peak <= BOUNDARY_M + 0.05, peak


def test_adapted_configuration_keeps_only_what_the_hover_estimate_cannot_measure():
    s = load_config(None).safety
    a = s.adapted()
    assert (a.declared_mass_error, a.declared_thrust_factor_error, a.declared_updraft_mps) == (0.05, 0.0, 0.0)
    assert a.declared_gust_mps == pytest.approx((4.0 ** 2 - 3.0 ** 2) ** 0.5)     # the drag change of the gust
    assert 1.0 < a.effective_robust_delta_mps2 < s.effective_robust_delta_mps2 / 2
    assert a.latency_prediction and a.braking_aware and a.height_error_m == s.height_error_m
    paper = SafetyConfig.from_dict({"profile": "paper"})
    assert paper.adapted() is paper
    with pytest.raises(ValueError, match="safety.adaptive_hover_error"):
        SafetyConfig(adaptive_hover_error=1.0)


def test_acceleration_setpoints_are_judged_with_the_declared_configuration_once_adapted():
    """The adapted configuration is the thrust model's (the estimate absorbs mass, thrust and the steady
    updraft); an acceleration setpoint is flown by the vehicle's own acceleration control, which an updraft
    pushes on top of it (campaign spec targets/keep_last/779009624, accel/frame1: 6 cm past the boundary once
    the vehicle's reported thrust converged the estimate). So the filter, reconfigured with the adapted
    configuration and the declared one for accelerations, judges accelerations as the declared one does and
    thrust as the adapted one."""
    from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
    s = load_config(None).safety
    a = s.adapted()
    f = AltitudeFilter(s, 0.4)
    f.reconfigure(a, accel_config=s)
    f.hover_thrust = 0.45
    declared, adapted = AltitudeFilter(s, 0.45), AltitudeFilter(a, 0.45)
    near = VerticalState(z_m=-8.3, vz_mps=-0.8)
    assert f.filter_acceleration(near, -5.0).value == declared.filter_acceleration(near, -5.0).value
    assert f.filter_acceleration(near, -5.0).value != adapted.filter_acceleration(near, -5.0).value
    assert f.filter(near, 0.9).value == adapted.filter(near, 0.9).value
    f.reconfigure(a)                                                     # no accel_config: all adapted
    assert f.filter_acceleration(near, -5.0).value == adapted.filter_acceleration(near, -5.0).value


def test_a_predicted_state_inside_the_margin_still_approaching_gets_the_push_away():
    """The quadratic barrier inside its margin (0 < e < D, h < 0) has vanishing authority near the obstacle
    (LgLf h = 2 |e| g_u) and a 2 e'^2 term that a fast approach makes large: judged there (the worst-case
    corner of a prediction), the row alone let full thrust through. A widened state that is inside the margin
    and still approaching is pushed away (minimum thrust), on the fast path and the general one alike."""
    from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
    from gateway.safety.prediction import PriorCommand
    cfg = SafetyConfig(latency_prediction=True, braking_aware=True)
    state = VerticalState(z_m=-8.5, vz_mps=-0.5)
    for solver in ("auto", "osqp"):
        f = AltitudeFilter(cfg, 0.4, solver=solver)
        r = f.filter(state, 1.0, 0.3, PriorCommand.steady(1.0))     # judged ~9.3 m, climbing ~4.9 m/s
        assert r.value == 0.0 and r.infeasible, (solver, r)
        calm = f.filter(VerticalState(z_m=-7.0, vz_mps=0.0), 0.5, 0.02, PriorCommand.steady(0.4))
        assert calm.value == pytest.approx(0.5, abs=1e-6)
    plain = AltitudeFilter(SafetyConfig(), 0.4)                    # the paper's filter: the row as it is
    assert plain.filter(VerticalState(z_m=-8.5, vz_mps=-0.5), 0.5).value == 0.5


def test_the_hover_estimate_refuses_transient_windows_and_converges_on_one_steady_window():
    """The adaptation trusts the estimate to `adaptive_hover_error` (5 %). A window paired with the thrust sent
    during it is wrong by the command path's and the telemetry's delay times the thrust's change (a mode
    change's transient gave +20 % on the campaign): a window whose thrust spans more than
    `max_thrust_spread`, or whose mean acceleration exceeds `max_accel_mps2`, is refused; one steady window
    is enough (measured on 10 campaign scenarios with one client: first-window errors within 3.3 %)."""
    from gateway.vehicle.hover import HoverEstimator
    est = HoverEstimator()
    vz = 0.0
    for i in range(51):                             # 1 s: thrust swinging 0.3..0.5 (a transient), no acceleration
        t = i * 0.02
        assert est.observe(t, vz, 0.0, 0.0, 0.4 + 0.1 * (-1) ** i, True) is None
    assert est.estimate is None and est.rejected == 1
    est = HoverEstimator()
    got = [est.observe(i * 0.02, 0.0, 0.0, 0.0, 0.42, True) for i in range(52)]
    assert est.converged and est.windows == 1 and est.estimate == pytest.approx(0.42)
    assert [g for g in got if g is not None] == [pytest.approx(0.42)]
