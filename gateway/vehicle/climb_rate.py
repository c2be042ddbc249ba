"""ArduPilot's climb-rate reading of SET_ATTITUDE_TARGET.thrust, and its filtering by a first-order barrier.

ArduPilot Copter in GUIDED (and GUIDED_NOGPS) reads `thrust` as a climb-rate demand unless GUID_OPTIONS
bit 3 ("SetAttitudeTarget interprets thrust as thrust") is set (ArduCopter GCS_MAVLink_Copter,
handle_message_set_attitude_target): thrust is constrained to 0..1; exactly 0.5 holds altitude; above,
`(T - 0.5) * 2 * WPNAV_SPEED_UP` climbs; below, `(0.5 - T) * 2 * WPNAV_SPEED_DN` descends. The position
controller then follows the demanded rate with its vertical acceleration limited to WPNAV_ACCEL_Z.
ArduPilot's defaults: 250 cm/s, 150 cm/s, 100 cm/s^2 (the parameters are in cm; here m, positive up).

Filtering (`ClimbRateMap.limit`). A demand is a velocity, so the barrier is first order, but the vehicle
cannot change its climb rate faster than `accel_mps2` (= min(WPNAV_ACCEL_Z, safety.brake_accel_mps2)):
the limit gamma * d of `AltitudeFilter.limit_vertical_velocity` alone would ask for a deceleration of
gamma * v, more than the vehicle gives at speed, and it would overshoot. So at distance d >= 0 from a
boundary (ceiling - margin; floor + floor margin when the floor is active) the speed toward it is limited
to the "square-root controller" law `gateway.safety.speed_limit.speed_limit`, v_max(d) = sqrt(2 a d + c^2) - c
with c = a / gamma: a vehicle whose climb rate follows the limited demand within its acceleration limit
stops at the boundary. Beyond a boundary (d < 0) the vehicle is sent back at v_max(|d|). The limited rate is turned back into the thrust field; an unchanged demand keeps its exact
original value. Assuming a climb speed *higher* than the vehicle's would make the re-encoded demand
smaller than intended (safe side), but a wrong acceleration would not: the map is updated from the
vehicle's WPNAV_SPEED_UP/DN and WPNAV_ACCEL_Z once they are read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.speed_limit import speed_limit

#: Vehicle parameters behind the map, ArduPilot names (cm/s, cm/s, cm/s^2).
SPEED_UP_PARAM = "WPNAV_SPEED_UP"
SPEED_DN_PARAM = "WPNAV_SPEED_DN"
ACCEL_Z_PARAM = "WPNAV_ACCEL_Z"
VEHICLE_PARAMS = (SPEED_UP_PARAM, SPEED_DN_PARAM, ACCEL_Z_PARAM)
HOLD = 0.5                         # the thrust value that holds altitude


@dataclass(frozen=True)
class ClimbLimit:
    """One limited demand: thrust fields (0..1) and climb rates (m/s, positive up), the distance to the
    ceiling boundary (m, positive below it), whether the barrier changed the demand and whether the
    limited rate lies outside what the thrust field can express (then the nearest one is sent)."""

    nominal: float
    value: float
    climb_nominal_mps: float
    climb_limited_mps: float
    distance_m: float
    active: bool
    infeasible: bool


@dataclass(frozen=True)
class ClimbRateMap:
    """Thrust field <-> climb rate (up_mps at thrust 1, down_mps of descent at thrust 0) and the vehicle's
    vertical acceleration limit accel_mps2 (m/s^2)."""

    up_mps: float = 2.5
    down_mps: float = 1.5
    accel_mps2: float = 1.0

    def climb_rate(self, thrust: float) -> float:
        """Climb rate (m/s, up) that ArduPilot flies for `thrust` (constrained to 0..1 first)."""
        t = min(max(thrust, 0.0), 1.0)
        if t == HOLD:
            return 0.0
        return (t - HOLD) * 2.0 * (self.up_mps if t > HOLD else self.down_mps)

    def thrust(self, climb_mps: float) -> float:
        """The thrust field that demands `climb_mps` (m/s, up), clipped to 0..1."""
        if climb_mps == 0.0:
            return HOLD
        t = HOLD + climb_mps / (2.0 * (self.up_mps if climb_mps > 0 else self.down_mps))
        return min(max(t, 0.0), 1.0)

    def climb_limits(self, altitude_filter: AltitudeFilter, state: VerticalState) -> tuple[float, float, float]:
        """(lowest, highest) allowed climb rate (m/s, up) at `state`, and the distance to the ceiling
        boundary (m). ValueError on a non-finite state."""
        if not (math.isfinite(state.z_m) and math.isfinite(state.vz_mps)):
            raise ValueError(f"non-finite state z={state.z_m} vz={state.vz_mps}")
        c = altitude_filter.config
        a = min(self.accel_mps2, c.brake_accel_mps2)
        d_ceiling = state.z_m - c.z_boundary_ned
        hi = speed_limit(d_ceiling, c.velocity_gamma, a)
        lo = -math.inf
        floor = c.z_floor_boundary_ned
        if floor is not None and state.airborne and not state.landing:
            lo = -speed_limit(floor - state.z_m, c.velocity_gamma, a)
        if lo > hi:                      # outside the band on one side: recovering from the violated boundary wins
            lo, hi = (hi, hi) if d_ceiling < 0.0 else (lo, lo)
        return lo, hi, d_ceiling

    def limit(self, altitude_filter: AltitudeFilter, state: VerticalState, thrust: float) -> ClimbLimit:
        """Limit the demand `thrust` at `state` (see the module docstring). ValueError on non-finite input."""
        if not math.isfinite(thrust):
            raise ValueError(f"non-finite thrust {thrust}")
        climb = self.climb_rate(thrust)
        lo, hi, distance = self.climb_limits(altitude_filter, state)
        limited = min(max(climb, lo), hi)
        if limited == climb:
            return ClimbLimit(thrust, thrust, climb, climb, distance, False, False)
        value = self.thrust(limited)
        infeasible = not -self.down_mps <= limited <= self.up_mps
        active = not math.isclose(value, thrust, rel_tol=0.0, abs_tol=1e-9)
        return ClimbLimit(thrust, value if active else thrust, climb, limited, distance, active, infeasible)

    def with_param(self, name: str, value: float) -> "ClimbRateMap":
        """A copy updated from a vehicle parameter (WPNAV_SPEED_UP / WPNAV_SPEED_DN in cm/s, WPNAV_ACCEL_Z in
        cm/s^2); other names, and values that are not positive and finite, leave it unchanged."""
        if not math.isfinite(value) or value <= 0.0:
            return self
        field = {SPEED_UP_PARAM: "up_mps", SPEED_DN_PARAM: "down_mps", ACCEL_Z_PARAM: "accel_mps2"}.get(name)
        return self if field is None else replace(self, **{field: value / 100.0})
