"""robust_delta from declared physical bounds: the formula, that it covers the simulator's physics, config."""

from __future__ import annotations

import math

import pytest

from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.barriers import GRAVITY_MPS2 as G
from gateway.safety.config import ConfigError, SafetyConfig
from gateway.safety.robust_margin import (DeclaredBounds, air_delta, robust_delta, thrust_delta,
                                          thrust_effectiveness_ratio)
from sim_vehicle.model import load_sim_config, make_derivative, wrench_from_inputs

PARAMS = load_sim_config().params
K_DRAG = 0.5 * PARAMS.air_density_kgpm3 * PARAMS.ref_area_m2 * PARAMS.drag_coefficient / PARAMS.mass_kg


def test_zero_bounds_give_zero():
    assert robust_delta(DeclaredBounds()) == 0.0


def test_thrust_terms():
    assert thrust_effectiveness_ratio(0.2, 0.0) == pytest.approx(1.25)
    assert thrust_delta(DeclaredBounds(mass_error=0.2)) == pytest.approx(G * 0.25)  # reproduce_paper's case
    assert thrust_delta(DeclaredBounds(thrust_factor_error=0.2)) == pytest.approx(0.2 * G)
    assert thrust_delta(DeclaredBounds(mass_error=0.2, thrust_factor_error=0.2)) == pytest.approx(G * 0.5)


def test_air_term():
    b = DeclaredBounds(updraft_mps=2.0, gust_mps=1.0, horizontal_speed_mps=1.5, drag_per_mass_per_m=K_DRAG)
    assert air_delta(b) == pytest.approx(K_DRAG * 3.0 * math.sqrt(9.0 + 2.25))
    lighter = DeclaredBounds(mass_error=0.2, updraft_mps=2.0, gust_mps=1.0, horizontal_speed_mps=1.5,
                             drag_per_mass_per_m=K_DRAG)
    assert air_delta(lighter) == pytest.approx(air_delta(b) / 0.8)
    assert robust_delta(lighter) == pytest.approx(thrust_delta(lighter) + air_delta(lighter))


@pytest.mark.parametrize("mass_error, thrust_error, updraft, gust", [
    (0.2, 0.2, 3.0, 1.0), (0.1, 0.0, 0.0, 0.0), (0.0, 0.2, 1.5, 0.5), (0.0, 0.0, 3.0, 0.0),
])
def test_bound_covers_the_simulated_vehicle_near_hover(mass_error, thrust_error, updraft, gust):
    """The true vertical acceleration of the simulator's model with the mismatch, in any upward wind up to
    the bound, at the filter's hover command, moving up to 1.5 m/s sideways and climbing, level or tilted,
    exceeds the filter's model by at most robust_delta."""
    plant = PARAMS.replace(mass_kg=PARAMS.mass_kg * (1.0 - mass_error),
                           thrust_factor=PARAMS.thrust_factor * (1.0 + thrust_error))
    f = make_derivative(plant)
    bounds = DeclaredBounds(mass_error, thrust_error, updraft, gust, 1.5, K_DRAG)
    delta = robust_delta(bounds)
    worst = -math.inf
    for roll in (0.0, 0.2):
        cos_tilt = math.cos(roll)
        thrust = PARAMS.hover_thrust_norm / cos_tilt  # the hover command the filter's model holds with
        u_z = thrust * PARAMS.u_z_max
        fxm, fzm, mx, my, mz = wrench_from_inputs(plant, u_z, 0.0, 0.0, 0.0)
        model_accel = G - G * cos_tilt * thrust / PARAMS.hover_thrust_norm  # = 0, NED
        for w in (0.0, updraft, updraft + gust):
            for vx in (0.0, 1.0, 1.5):
                for climb in (0.0, 0.5, 2.0):
                    s = [0.0, 0.0, -9.0, vx, 0.0, -climb, roll, 0.0, 0.0, 0.0, 0.0, 0.0]
                    az = f(s, fxm, fzm, mx, my, mz, 0.0, 0.0, -w)[5]
                    worst = max(worst, model_accel - az)  # upward excess (NED: more negative is up)
    assert worst <= delta + 1e-9
    if mass_error or thrust_error:
        assert worst >= 0.8 * thrust_delta(bounds)  # and it is not loose by much


def test_validation():
    for kwargs in ({"mass_error": 1.0}, {"mass_error": -0.1}, {"gust_mps": math.nan}, {"updraft_mps": True},
                   {"drag_per_mass_per_m": "x"}):
        with pytest.raises(ValueError):
            DeclaredBounds(**kwargs)


def test_config_adds_declared_bounds_to_robust_delta():
    c = SafetyConfig(robust_delta_mps2=0.5, declared_mass_error=0.2, declared_updraft_mps=2.0,
                     declared_horizontal_speed_mps=1.5, declared_drag_per_mass_per_m=K_DRAG)
    assert c.declared_bounds == DeclaredBounds(0.2, 0.0, 2.0, 0.0, 1.5, K_DRAG)
    assert c.effective_robust_delta_mps2 == pytest.approx(0.5 + robust_delta(c.declared_bounds))
    assert SafetyConfig().effective_robust_delta_mps2 == 0.0
    with pytest.raises(ConfigError, match="safety.declared_mass_error"):
        SafetyConfig(declared_mass_error=1.0)
    with pytest.raises(ConfigError, match="safety.declared_gust_mps"):
        SafetyConfig(declared_gust_mps=-1.0)


def test_filter_uses_the_effective_delta():
    declared = SafetyConfig(declared_mass_error=0.2, declared_thrust_factor_error=0.1)
    explicit = SafetyConfig(robust_delta_mps2=declared.effective_robust_delta_mps2)
    a, b = AltitudeFilter(declared, 0.4), AltitudeFilter(explicit, 0.4)
    for z in (-8.9, -8.7, -8.5):
        vs = VerticalState(z, -1.0)
        assert a.filter(vs, 1.0).value == b.filter(vs, 1.0).value
        assert a.filter(vs, 1.0).value < AltitudeFilter(SafetyConfig(), 0.4).filter(vs, 1.0).value
