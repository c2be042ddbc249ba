"""gateway.safety.disturbance: the bound on the vehicle's vertical acceleration observed from telemetry and the
thrust sent (units, signs, the envelope's soundness over the declared vehicles, the residual's drag term,
non-finite input), the window of samples, the command window's mean of the smallest acting command, and the
filter's judgement on an observation (both solvers, never more restrictive than the envelope)."""

from __future__ import annotations

import math
import random

import pytest

from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.barriers import GRAVITY_MPS2 as G
from gateway.safety.config import SafetyConfig
from gateway.safety.disturbance import (AccelerationWindow, ObservedAcceleration, gust_drag_change, observe_window,
                                        speed_drag_change)
from gateway.safety.prediction import CommandWindow, PriorCommand
from gateway.safety.robust_margin import DeclaredBounds, air_delta

BOUNDS = DeclaredBounds(mass_error=0.2, thrust_factor_error=0.2, updraft_mps=3.0, gust_mps=1.0,
                        drag_per_mass_per_m=0.1714)
HOVER = 0.4


def test_observation_units_and_signs() -> None:
    """A vehicle whose speed went from 0 to 0.5 m/s upward (NED -0.5) in 0.5 s accelerated 1 m/s^2 upward: the
    most upward acceleration the window allows is -1 less the speed error's 2 x 0.1 / 0.5 m/s^2, NED."""
    obs = observe_window(0.5, 0.0, -0.5, 0.4, 0.5, 0.5, HOVER, BOUNDS, 0.1)
    assert obs.accel_mps2 == pytest.approx(-1.0 - 0.4)
    assert obs.intercept_mps2 == pytest.approx(G - air_delta(BOUNDS))
    assert obs.slope_max == pytest.approx(1.5 * G / HOVER)        # (1 + 0.2) / (1 - 0.2) = 1.5 times the model's
    assert obs.climb_max_mps == pytest.approx(0.6) and obs.speed_max_mps == pytest.approx(0.6)
    assert obs.residual_mps2 == pytest.approx(gust_drag_change(BOUNDS))
    assert gust_drag_change(BOUNDS) == pytest.approx(0.1714 * (2 * 3.0 + 1.0) * 1.0 / 0.8)


@pytest.mark.parametrize("field", [0, 1, 2, 3, 4, 5, 6, 8])    # (7, the bounds, validate themselves)
def test_non_finite_input_raises(field: int) -> None:
    args: list = [0.5, 0.0, -0.5, 0.4, 0.5, 0.5, HOVER, BOUNDS, 0.1]
    args[field] = math.nan
    with pytest.raises(ValueError):
        observe_window(*args)
    obs = observe_window(0.5, 0.0, 0.0, 0.4, 0.1, 0.1, HOVER, BOUNDS, 0.1)
    with pytest.raises(ValueError):
        obs.models(math.inf)
    with pytest.raises(ValueError):
        obs.residual_for(math.nan, 0.1, 0.1, BOUNDS)
    with pytest.raises(ValueError):
        speed_drag_change(-1.0, BOUNDS)


def test_a_zero_or_negative_duration_raises() -> None:
    with pytest.raises(ValueError):
        observe_window(0.0, 0.0, 0.0, 0.4, 0.1, 0.1, HOVER, BOUNDS, 0.1)
    with pytest.raises(ValueError):
        observe_window(0.5, 0.0, 0.0, -0.1, 0.1, 0.1, HOVER, BOUNDS, 0.1)


def test_the_two_models_bound_every_declared_vehicle_from_above() -> None:
    """Every vehicle the declared bounds allow (thrust effectiveness 0.5..1.5 of the model, updraft 0..4 m/s)
    that accelerated as observed at the window's mean thrust accelerates, at any thrust, no more upward than
    the lower of the two models says (NED: true >= envelope)."""
    rng = random.Random(3)
    for _ in range(2000):
        kappa = rng.uniform(0.5, 1.5)
        wind = rng.uniform(0.0, 4.0)
        mass = rng.uniform(0.8, 1.2)
        air = 0.1714 * wind * wind / max(mass, 0.8)         # the push at rest, within air_delta
        y_mean = rng.uniform(0.2, 0.8)
        true = lambda y: G - air - kappa * G * y / HOVER   # noqa: E731 (NED, per vertical thrust)
        obs = observe_window(1.0, 0.0, true(y_mean), y_mean - rng.uniform(0.0, 0.1), 0.0, 0.0, HOVER, BOUNDS, 0.0)
        above, below = obs.models(1.0)
        for u in (0.0, 0.1, 0.3, 0.5, 0.7, 1.0):
            envelope = min(above.f + above.g_u * u, below.f + below.g_u * u)
            assert true(u) >= envelope - 1e-9


def test_residual_is_the_gust_when_climbing_faster_than_in_the_window_and_grows_when_slower() -> None:
    obs = observe_window(0.5, 0.0, 0.0, 0.4, 0.2, 0.2, HOVER, BOUNDS, 0.0)
    r0 = gust_drag_change(BOUNDS)
    assert obs.residual_for(-1.0, 0.1, 0.1, BOUNDS) == pytest.approx(r0)       # climbing at 1 m/s: less push
    slower = obs.residual_for(0.3, 0.1, 0.1, BOUNDS)                            # descending: more push
    assert slower > r0 and math.isfinite(slower)
    assert obs.residual_for(0.3, 0.1, 10.0, BOUNDS) == math.inf                 # no bound over a long horizon
    windy = DeclaredBounds(**{**BOUNDS.__dict__, "horizontal_speed_mps": 2.0})
    assert obs.residual_for(0.0, 0.1, 0.1, windy) == math.inf                   # not modelled: not used


def test_acceleration_window_span_speed_and_stale_samples() -> None:
    w = AccelerationWindow(span_s=0.6, min_span_s=0.4)
    for i in range(10):
        w.add(i * 0.02, -0.1, 0.99)
    assert w.window() is None                                  # 0.18 s: too short
    for i in range(10, 40):
        w.add(i * 0.02, -0.1, 0.99)
    first, last, vz0, vz1, climb, speed, tilt = w.window()
    assert last - first == pytest.approx(0.6, abs=0.021) and climb == pytest.approx(0.1) and tilt == 0.99
    w.add(last, 5.0, 1.0)                                       # the same stamp again: ignored
    assert w.window()[5] == pytest.approx(0.1)
    w.add(last + 0.02, -1.5, 1.0)                               # too fast: no window
    assert w.window() is None
    w.add(0.0, 0.0, 1.0)                                        # a new boot clock: afresh
    assert w.window() is None
    with pytest.raises(ValueError):
        w.add(1.0, math.nan, 1.0)


def test_command_window_mean_of_the_smallest_acting_command() -> None:
    cw = CommandWindow()
    assert cw.mean_low(0.0, 1.0, 0.1) is None                  # nothing sent
    cw.record(0.0, 0.4)
    cw.record(1.0, 0.6)
    cw.record(1.5, 0.2)
    # over [1.0, 2.0] with 0.1 s latency: 0.4 until 1.1, 0.6 until 1.5 (0.2 may act from 1.5), 0.2 after
    assert cw.mean_low(1.0, 2.0, 0.1) == pytest.approx(0.4 * 0.1 + 0.6 * 0.4 + 0.2 * 0.5)
    assert cw.mean_low(-0.05, 1.0, 0.1) is None                # the first command may not act yet
    assert cw.extremes(1.2, 2.0) == (0.2, 0.6)
    assert cw.extremes(-1.0, 2.0) is None
    with pytest.raises(ValueError):
        cw.mean_low(math.nan, 1.0, 0.1)


@pytest.mark.parametrize("height", [7.0, 8.0, 8.5, 8.8, 9.2])
def test_filter_on_an_observation_both_solvers_agree_and_never_restrict_more(height: float) -> None:
    config = SafetyConfig.from_dict({"observed_acceleration": True})
    state = VerticalState(-height, -0.2)
    prior = PriorCommand.steady(HOVER)
    obs = observe_window(0.6, 0.0, 0.0, HOVER, 0.1, 0.1, HOVER, config.declared_bounds, 0.1)
    closed = AltitudeFilter(config, HOVER, solver="closed_form")
    osqp = AltitudeFilter(config, HOVER, solver="osqp")
    a = closed.filter_observed(state, 1.0, obs, 0.02, prior)
    b = osqp.filter_observed(state, 1.0, obs, 0.02, prior)
    assert a.value == pytest.approx(b.value, abs=1e-6) and a.solver == "closed_form" and b.solver == "osqp"
    envelope = closed.filter(state, 1.0, 0.02, prior)
    chosen = closed.filter(state, 1.0, 0.02, prior, observed=obs)
    assert chosen.value == max(envelope.value, a.value)


def test_an_observed_nominal_vehicle_is_held_closer_to_the_boundary() -> None:
    """A vehicle seen hovering at the modelled hover thrust: the envelope (8.3 m/s^2 of unmodelled push) holds it
    at hover about a metre below the boundary (at rest, 20 ms old telemetry); on the observation, within half a
    metre of it."""
    config = SafetyConfig.from_dict({})
    f = AltitudeFilter(config, HOVER)
    obs = observe_window(0.6, 0.0, 0.0, HOVER, 0.1, 0.1, HOVER, config.declared_bounds, 0.1)
    prior = PriorCommand.steady(HOVER)

    def hold_height(judge) -> float:
        return max(h / 100 for h in range(700, 900) if judge(VerticalState(-h / 100, 0.0)).value >= HOVER)

    envelope = hold_height(lambda s: f.filter(s, 1.0, 0.02, prior))
    observed = hold_height(lambda s: f.filter_observed(s, 1.0, obs, 0.02, prior))
    print(f"held at hover: {envelope:.2f} m on the envelope, {observed:.2f} m on the observation")
    assert envelope < 8.2 and observed > 8.5


def test_paper_profile_never_observes() -> None:
    assert not SafetyConfig.from_dict({"profile": "paper"}).observed_acceleration
    assert not SafetyConfig().observed_acceleration


def test_observed_acceleration_is_a_named_tuple_of_floats() -> None:
    obs = ObservedAcceleration(0.4, -0.1, 6.0, 30.0, 1.5)
    assert obs.climb_max_mps == 0.0 and obs._replace(thrust_low=0.3).thrust_low == 0.3
