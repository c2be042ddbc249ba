"""ArduPilot's climb-rate reading of SET_ATTITUDE_TARGET.thrust, and its filtering by a first-order barrier.

ArduPilot Copter in GUIDED (and GUIDED_NOGPS) reads `thrust` as a climb-rate demand unless GUID_OPTIONS
bit 3 ("SetAttitudeTarget interprets thrust as thrust") is set (ArduCopter GCS_MAVLink_Copter,
handle_message_set_attitude_target): thrust is constrained to 0..1; exactly 0.5 holds altitude; above,
`(T - 0.5) * 2 * WPNAV_SPEED_UP` climbs; below, `(0.5 - T) * 2 * WPNAV_SPEED_DN` descends. ArduPilot's
defaults are 250 and 150 cm/s (the parameters are in cm/s; here m/s, positive up).

Filtering (`ClimbRateMap.limit`): the demanded climb rate becomes an NED vertical velocity (vz = -climb),
`AltitudeFilter.limit_vertical_velocity` limits it toward each boundary (first-order barrier gamma d and
braking speed), and the result is turned back into the thrust field. An unchanged demand keeps the exact
original value. Assuming a climb speed *higher* than the vehicle's makes the re-encoded demand smaller
than intended (safe side), so the map is updated from the vehicle's WPNAV_SPEED_UP/DN when they are read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.safety.altitude_filter import AltitudeFilter, VerticalState

#: Vehicle parameters (cm/s) behind the map, ArduPilot names.
SPEED_UP_PARAM = "WPNAV_SPEED_UP"
SPEED_DN_PARAM = "WPNAV_SPEED_DN"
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
    """Thrust field <-> climb rate: up_mps at thrust 1, down_mps (> 0) of descent at thrust 0."""

    up_mps: float = 2.5
    down_mps: float = 1.5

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

    def limit(self, altitude_filter: AltitudeFilter, state: VerticalState, thrust: float) -> ClimbLimit:
        """Limit the demand `thrust` with the first-order barrier at `state` (see the module docstring).
        ValueError on non-finite input (from the filter)."""
        climb = self.climb_rate(thrust)
        vz = altitude_filter.limit_vertical_velocity(state, -climb)
        limited = -vz
        distance = state.z_m - altitude_filter.config.z_boundary_ned
        if limited == climb:
            return ClimbLimit(thrust, thrust, climb, climb, distance, False, False)
        value = self.thrust(limited)
        infeasible = not -self.down_mps <= limited <= self.up_mps
        active = not math.isclose(value, thrust, rel_tol=0.0, abs_tol=1e-9)
        return ClimbLimit(thrust, value if active else thrust, climb, limited, distance, active, infeasible)

    def with_param(self, name: str, value_cms: float) -> "ClimbRateMap":
        """A copy updated from a vehicle parameter (WPNAV_SPEED_UP / WPNAV_SPEED_DN in cm/s); other names,
        and values that are not a positive finite speed, leave it unchanged."""
        if not math.isfinite(value_cms) or value_cms <= 0.0:
            return self
        if name == SPEED_UP_PARAM:
            return ClimbRateMap(value_cms / 100.0, self.down_mps)
        if name == SPEED_DN_PARAM:
            return ClimbRateMap(self.up_mps, value_cms / 100.0)
        return self
