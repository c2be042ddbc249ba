"""The first-order barrier of a velocity demand whose acceleration is limited: the "square-root controller"
speed limit toward a boundary.

Metres and seconds; a distance `d` is measured from the boundary to the vehicle, positive on the safe side.
Pure computation: no I/O, no MAVLink.

A demand that is a velocity (ArduPilot's climb-rate reading of SET_ATTITUDE_TARGET.thrust, a stick in an
altitude-holding mode) calls for a first-order barrier, but the vehicle cannot change its speed faster than
`accel`: the limit gamma * d alone would ask for a deceleration of gamma * v, more than the vehicle gives at
speed, and it would overshoot. So at distance d >= 0 from the boundary the speed toward it is limited to

    v_max(d) = sqrt(2 a d + c^2) - c,    c = a / gamma

which is gamma * d near the boundary (dv/dd = gamma at d = 0), tends to sqrt(2 a d) far from it (the
braking distance at `a`), and needs a deceleration `a v / (v + c) < a` to follow: a vehicle whose speed
follows the limited demand within its acceleration limit stops at the boundary. Beyond the boundary
(d < 0) the vehicle must move back: the limit is -v_max(|d|).

Used by `gateway.vehicle.climb_rate.ClimbRateMap` (the climb-rate reading, also of the sticks: gateway.guards.manual).
"""

from __future__ import annotations

import math


def speed_limit(d: float, gamma: float, accel: float) -> float:
    """Largest speed (m/s) toward a boundary at distance `d` (m): sqrt(2 a d + c^2) - c, c = a / gamma
    (`gamma` 1/s > 0, `accel` m/s^2 > 0); for d < 0 the negative of the limit at |d|."""
    c = accel / gamma
    v = math.sqrt(2.0 * accel * abs(d) + c * c) - c
    return v if d >= 0.0 else -v
