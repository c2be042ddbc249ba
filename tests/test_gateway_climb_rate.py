"""gateway.vehicle.climb_rate and the guard under `thrust_semantics: climb_rate` (ArduPilot GUIDED without
GUID_OPTIONS bit 3): ArduPilot's thrust <-> climb-rate map, the first-order barrier on the climb rate,
the 0.5 (hold) fallback, and the map following the vehicle's WPNAV_SPEED_UP/DN."""

from __future__ import annotations

import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

from gateway.safety.speed_limit import speed_limit  # noqa: E402
from gateway.vehicle.climb_rate import ClimbRateMap  # noqa: E402
from gateway.guards.attitude import ThrustGuard, decode_attitude_target  # noqa: E402
from gateway.safety.altitude_filter import AltitudeFilter, VerticalState  # noqa: E402
from gateway.safety.config import SafetyConfig  # noqa: E402
from test_gateway_guard import fresh_state, sat_payload  # noqa: E402
from gateway_guards_support import thrust_guard  # noqa: E402

CFG = SafetyConfig()                  # ceiling 10 m, margin 1 m: boundary at 9 m; gamma 1/s, brake 5 m/s^2
FILTER = AltitudeFilter(CFG, 0.4)
MAP = ClimbRateMap()                  # ArduPilot defaults: 2.5 m/s up, 1.5 m/s down, 1 m/s^2


@pytest.mark.parametrize("thrust, climb", [(0.5, 0.0), (1.0, 2.5), (0.75, 1.25), (0.0, -1.5), (0.25, -0.75),
                                           (1.7, 2.5), (-0.3, -1.5)])
def test_ardupilot_map_thrust_to_climb_rate(thrust: float, climb: float) -> None:
    assert MAP.climb_rate(thrust) == pytest.approx(climb)


@pytest.mark.parametrize("climb", [-1.5, -0.4, 0.0, 0.3, 2.5])
def test_map_round_trips(climb: float) -> None:
    assert MAP.climb_rate(MAP.thrust(climb)) == pytest.approx(climb)
    assert MAP.thrust(10.0) == 1.0 and MAP.thrust(-10.0) == 0.0


def test_far_below_the_boundary_the_demand_is_untouched() -> None:
    c = MAP.limit(FILTER, VerticalState(z_m=-2.0, vz_mps=0.0), 0.9)
    assert (c.value, c.active, c.infeasible) == (0.9, False, False)
    assert c.distance_m == pytest.approx(7.0)


def test_speed_limit_law_is_gamma_d_near_the_boundary_and_sqrt_2ad_far() -> None:
    assert speed_limit(0.0, 1.0, 1.0) == 0.0
    assert speed_limit(0.01, 1.0, 1.0) == pytest.approx(0.01, rel=0.01)             # gamma d
    assert speed_limit(500.0, 1.0, 1.0) == pytest.approx(math.sqrt(1000.0), rel=0.04)   # sqrt(2 a d)
    assert speed_limit(-0.3, 1.0, 1.0) == -speed_limit(0.3, 1.0, 1.0)


def test_near_the_boundary_the_climb_rate_is_limited() -> None:
    c = MAP.limit(FILTER, VerticalState(z_m=-8.5, vz_mps=-1.0), 1.0)        # 0.5 m below, full climb
    assert c.active and c.climb_limited_mps == pytest.approx(math.sqrt(2.0) - 1.0)   # a = 1, gamma = 1
    assert c.value == pytest.approx(0.5 + c.climb_limited_mps / (2 * 2.5))
    assert MAP.limit(FILTER, VerticalState(z_m=-8.5, vz_mps=0.0), 0.3).active is False   # descending: fine


def test_above_the_boundary_the_vehicle_is_sent_down() -> None:
    c = MAP.limit(FILTER, VerticalState(z_m=-9.4, vz_mps=0.0), 0.5)        # 0.4 m above the boundary, holding
    assert c.active and c.climb_limited_mps == pytest.approx(-speed_limit(0.4, 1.0, 1.0)) and c.value < 0.5
    far = MAP.limit(FILTER, VerticalState(z_m=-14.0, vz_mps=0.0), 0.5)     # 5 m above: faster than full descent
    assert far.value == 0.0 and far.infeasible


@pytest.mark.parametrize("accel", [0.5, 1.0, 2.5])
def test_a_vehicle_with_limited_vertical_acceleration_stops_at_the_boundary(accel: float) -> None:
    """Full climb demand at 20 Hz into a vehicle whose climb rate follows the demand at most `accel` m/s^2
    (ArduPilot's WPNAV_ACCEL_Z shaping): it never passes the boundary (9 m) and ends close to it."""
    m = ClimbRateMap(accel_mps2=accel)
    z, climb, peak = 0.0, 0.0, 0.0
    for _ in range(2000):                                                    # 100 s at 20 Hz, 1 ms steps
        demand = m.climb_rate(m.limit(FILTER, VerticalState(z_m=z, vz_mps=-climb), 1.0).value)
        for _ in range(50):
            climb += max(-accel * 1e-3, min(accel * 1e-3, demand - climb))
            z -= climb * 1e-3
            peak = max(peak, -z)
    assert peak <= 9.0 + 0.01 and -z > 8.95


def test_map_follows_the_vehicle_parameters_in_cm_per_s() -> None:
    m = MAP.with_param("WPNAV_SPEED_UP", 500.0).with_param("WPNAV_SPEED_DN", 100.0).with_param("WPNAV_ACCEL_Z", 250)
    assert (m.up_mps, m.down_mps, m.accel_mps2) == (5.0, 1.0, 2.5)
    assert m.with_param("WPNAV_SPEED_UP", 0.0) == m and m.with_param("OTHER", 3.0) == m
    assert m.with_param("WPNAV_SPEED_DN", math.nan) == m


def climb_guard(z: float, vz: float = 0.0) -> ThrustGuard:
    return thrust_guard(fresh_state(z, vz), AltitudeFilter(CFG, 0.4), 0.4, semantics="climb_rate")


def test_guard_rewrites_the_climb_rate_demand_in_place() -> None:
    guard = climb_guard(-8.5, -1.0)
    payload, d = guard.decide(decode_attitude_target(sat_payload(1.0)), 0.01)
    assert payload is not None and d is not None
    expected = 0.5 + speed_limit(0.5, 1.0, 1.0) / (2 * 2.5)
    assert decode_attitude_target(payload).thrust == pytest.approx(expected, abs=1e-6)
    assert d.active and not d.fallback and d.reason == "ceiling" and d.h == pytest.approx(0.5)
    payload, d = climb_guard(-2.0).decide(decode_attitude_target(sat_payload(0.8)), 0.01)
    assert payload is None and d is not None and not d.active


def test_fallbacks_hold_altitude_instead_of_hover_thrust() -> None:
    guard = climb_guard(-5.0)
    assert guard.neutral == 0.5
    payload, d = guard.decide(decode_attitude_target(sat_payload(math.nan)), 0.01)     # invalid command
    assert d is not None and d.fallback and decode_attitude_target(payload).thrust == pytest.approx(0.5)
    payload, d = guard.decide(decode_attitude_target(sat_payload(0.9)), 1.0)           # state stale
    assert d is not None and d.fallback and decode_attitude_target(payload).thrust == pytest.approx(0.5)
    payload, d = guard.decide(decode_attitude_target(sat_payload(0.3)), 1.0)           # descending: kept
    assert d is not None and payload is None
