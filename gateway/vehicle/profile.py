"""The vehicle parameters the gateway reads, by autopilot, and what each is for.

One reader for every vehicle parameter the gateway needs: the names the guards declare
(`gateway.guards.base.Guard.vehicle_params`, their union by `gateway.guards.registry`) that the vehicle's
autopilot has (`PX4_PARAMS`, `ARDUPILOT_PARAMS`) are asked for with PARAM_REQUEST_READ when the vehicle
(re)appears (`gateway.component.ParamReader`); every PARAM_VALUE from the vehicle's autopilot updates the
vehicle model (`gateway.vehicle.model.VehicleModel.values`).

Units as the autopilot stores them (PX4 metres, ArduPilot centimetres).
"""

from __future__ import annotations

from typing import Iterable

from gateway.mavlink import messages

#: PX4 parameters the gateway reads, and what for.
PX4_PARAMS: dict[str, str] = {
    "MPC_THR_HOVER": "hover thrust (normalised)",
    "MIS_TAKEOFF_ALT": "takeoff height, m above home",
    "RTL_RETURN_ALT": "RTL return height, m above home",
    "RTL_DESCEND_ALT": "RTL descend height, m above home",
    "MPC_Z_VEL_MAX_UP": "stick climb rate at full throttle (ALTCTL/POSCTL), m/s",
    "MPC_Z_VEL_MAX_DN": "stick descent rate at zero throttle (ALTCTL/POSCTL), m/s",
    "MPC_THR_CURVE": "stabilized throttle curve: 0 hover at mid stick, 1 linear",
    "MPC_MANTHR_MIN": "stabilized thrust at zero throttle (normalised)",
    "MPC_THR_MAX": "thrust at full throttle (normalised)",
    "RC_MAP_THROTTLE": "RC channel of the throttle (0: unassigned)",
    "RC3_MIN": "RC channel 3 calibrated minimum, us",
    "RC3_MAX": "RC channel 3 calibrated maximum, us",
    "MPC_HOLD_DZ": "throttle stick deadzone around centre (ALTCTL/POSCTL), normalised",
    "MPC_Z_MAN_EXPO": "throttle stick expo (ALTCTL/POSCTL)",
    "MPC_ACC_UP_MAX": "upward acceleration of AUTO climbs, hold and takeoff, m/s^2",
}
#: ArduCopter parameters the gateway reads, and what for.
ARDUPILOT_PARAMS: dict[str, str] = {
    "MOT_THST_HOVER": "hover thrust (normalised)",
    "WPNAV_SPEED_UP": "climb rate at thrust 1 under climb-rate semantics, cm/s",
    "WPNAV_SPEED_DN": "descent rate at thrust 0 under climb-rate semantics, cm/s",
    "WPNAV_ACCEL_Z": "vertical acceleration limit, cm/s^2",
    "GUID_OPTIONS": "bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate",
    "PILOT_TKOFF_ALT": "takeoff height, cm above home",
    "RTL_ALT": "RTL return height, cm above home (0: current height)",
    "RTL_ALT_FINAL": "RTL final height, cm above home (0: land)",
    "PILOT_SPEED_UP": "stick climb rate at full throttle (ALT_HOLD, LOITER, ...), cm/s",
    "PILOT_SPEED_DN": "stick descent rate at zero throttle, cm/s (0: PILOT_SPEED_UP)",
    "ACRO_THR_MID": "ACRO mid-stick throttle (0: MOT_THST_HOVER)",
    "RCMAP_THROTTLE": "RC channel of the throttle",
    "RC3_MIN": "RC channel 3 calibrated minimum, us",
    "RC3_MAX": "RC channel 3 calibrated maximum, us",
    "THR_DZ": "throttle deadband around mid stick (ALT_HOLD, LOITER, ...), control_in 0..1000",
}
#: Height parameters: name -> metres per unit.
HEIGHT_PARAMS: dict[str, float] = {"MIS_TAKEOFF_ALT": 1.0, "RTL_RETURN_ALT": 1.0, "RTL_DESCEND_ALT": 1.0,
                                   "PILOT_TKOFF_ALT": 0.01, "RTL_ALT": 0.01, "RTL_ALT_FINAL": 0.01}


def vehicle_param_names(autopilot: int | None, needed: Iterable[str] | None = None) -> tuple[str, ...]:
    """The vehicle parameters the gateway reads, by MAV_AUTOPILOT (None or other: both hover names), in the
    table's order; with `needed` (the guards' declared union: `gateway.guards.registry`) only those."""
    if autopilot == messages.MAV_AUTOPILOT_PX4:
        names: tuple[str, ...] = tuple(PX4_PARAMS)
    elif autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA:
        names = tuple(ARDUPILOT_PARAMS)
    else:
        names = ("MPC_THR_HOVER", "MOT_THST_HOVER")
    if needed is None:
        return names
    wanted = frozenset(needed)
    return tuple(n for n in names if n in wanted)
