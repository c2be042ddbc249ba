"""The `vehicle_param` guard: PARAM_SET (23) and PARAM_EXT_SET (323) toward the vehicle.

A parameter can move the vehicle vertically without any setpoint: a takeoff or RTL height, or a change
of how the vehicle reads a setpoint (GUID_OPTIONS turns SET_ATTITUDE_TARGET.thrust from a climb rate into
thrust) or how long it keeps executing the last one (COM_OF_LOSS_T, GUID_TIMEOUT), or the numbers the
gateway's own model rests on (hover thrust, climb rates, the height estimate's sources). Parameters of the
vehicle the gateway does not know are none of its business and pass.

* `HEIGHT_PARAMS` (metres above home after scaling): a REAL32 value inside the band (the safe band shrunk
  by position_margin) passes; outside it is clamped into the band (`commands: clamp`) or refused
  (`commands: deny`); a non-REAL32 or non-finite value is refused. `ZERO_MEANS_CURRENT` names the ones for
  which 0 means "the current height" (ArduPilot RTL_ALT, RTL_ALT_FINAL 0 = land): 0 passes.
* `LOCKED_PARAMS` (glob patterns): refused whatever the value: they change what a command means to the
  vehicle, how long it holds one, or what the gateway's model assumes.

The guard also declares the parameters that bound the vertical acceleration of the vehicle's own control
(`OWN_ACCEL_PARAMS`), read at connect like the hover thrust; `own_accel_up_mps2` is the bound the flight
guard and the latched-setpoint prior assume: the larger of `flight_guard_accel_mps2` and the vehicle's.
PX4 (FlightTaskAuto::_updateTrajConstraints) plans its AUTO climbs, hold and takeoff at up to
MPC_ACC_UP_MAX (default 4 m/s^2; near the ground in a takeoff at most MPC_TKO_SPEED / MPC_TKO_RAMP_T);
ArduCopter (AC_PosControl::set_max_speed_accel_z) its AUTO/GUIDED/BRAKE/RTL moves at WPNAV_ACCEL_Z
(default 100 cm/s^2); PILOT_ACCEL_Z (250 cm/s^2) shapes only the pilot's stick climb rate in LOITER, which
the manual guard judges (without sticks LOITER holds its height: nothing planned up). Both add the
velocity loop's correction on top (PositionControl, `_pid_vel_z`), bounded by thrust only, and PX4's OFFBOARD
velocity/position setpoints are not shaped at all: the parameters bound what the vehicle plans, which is
what a vehicle that follows its plan does; `flight_guard_accel_mps2` stays the floor for the rest.

A refused set is not forwarded: the PARAM protocol has no refusal, so the gateway asks the vehicle for the
parameter (PARAM_REQUEST_READ, the `replacement`) and the client sees the unchanged value come back, plus
a STATUSTEXT saying why. PARAM_EXT_SET of a known name is refused the same way (its value is a string the
vehicle parses by type). The gateway's model of the vehicle changes only when the vehicle's PARAM_VALUE
says so (`gateway.vehicle.model`, updated by `gateway.observer`), never from the set itself.
"""

from __future__ import annotations

import fnmatch
import math
from gateway.guards.base import Guard, Inbound, Verdict
from gateway.guards.context import GuardContext
from gateway.guards.events import GuardEvent
from gateway.guards.readings import height_band, put_float
from gateway.mavlink import messages
from gateway.safety.config import SafetyConfig
from gateway.vehicle.model import VehicleModel
from gateway.vehicle.profile import HEIGHT_PARAMS

ZERO_MEANS_CURRENT = frozenset({"RTL_ALT", "RTL_ALT_FINAL"})
LOCKED_PARAMS: dict[str, str] = {
    "GUID_OPTIONS": "changes how thrust setpoints are read",
    "GUID_TIMEOUT": "how long GUIDED holds the last setpoint",
    "COM_OF_LOSS_T": "how long OFFBOARD holds the last setpoint",
    "COM_OBL_*ACT": "what OFFBOARD loss does",
    "COM_RC_LOSS_T": "how long the last stick input is held",
    "NAV_RCL_ACT": "what RC loss does",
    "RC_OVERRIDE_TIME": "how long an RC override is held",
    "RC_MAP_THROTTLE": "which channel is throttle",
    "RCMAP_THROTTLE": "which channel is throttle",
    "MPC_THR_HOVER": "the hover thrust the filter assumes",
    "MOT_THST_HOVER": "the hover thrust the filter assumes",
    "MPC_THR_CURVE": "how stick throttle maps to thrust",
    "MPC_THR_MAX": "thrust limit the filter assumes",
    "MPC_MANTHR_MIN": "how stick throttle maps to thrust",
    "MOT_THST_EXPO": "how thrust maps to motor output",
    "WPNAV_SPEED_UP": "the climb rate the gateway assumes",
    "WPNAV_SPEED_DN": "the descent rate the gateway assumes",
    "WPNAV_ACCEL_Z": "the vertical acceleration assumed",
    "PILOT_SPEED_UP": "the stick climb rate assumed",
    "PILOT_SPEED_DN": "the stick descent rate assumed",
    "PILOT_ACCEL_Z": "the stick vertical acceleration assumed",
    "MPC_ACC_UP_MAX": "the vertical acceleration assumed",
    "MPC_Z_VEL_MAX_UP": "the stick climb rate assumed",
    "MPC_Z_VEL_MAX_DN": "the stick descent rate assumed",
    "MPC_Z_V_AUTO_UP": "the auto climb rate assumed",
    "MPC_TKO_SPEED": "the takeoff climb rate assumed",
    "MPC_HOLD_DZ": "the stick deadzone assumed",
    "THR_DZ": "the stick deadzone assumed",
    "EKF2_HGT_*": "the height estimate's source",
    "EKF2_BARO_*": "the height estimate's source",
    "EKF2_GPS_CTRL": "the height estimate's source",
    "EKF2_EV_CTRL": "the height estimate's source",
    "EK3_SRC*": "the height estimate's source",
    "EK2_ALT_SOURCE": "the height estimate's source",
    "RTL_CLIMB_MIN": "extra RTL climb",
}


#: the vehicle parameters bounding its own control's planned upward acceleration: name -> m/s^2 per unit
OWN_ACCEL_PARAMS: dict[str, float] = {"MPC_ACC_UP_MAX": 1.0, "WPNAV_ACCEL_Z": 0.01}


def own_accel_up_mps2(config: SafetyConfig, model: VehicleModel) -> float:
    """The upward acceleration the vehicle's own control may give (m/s^2): the larger of the configured
    `flight_guard_accel_mps2` and the vehicle's parameter (module docstring) once read: PX4 MPC_ACC_UP_MAX,
    ArduPilot WPNAV_ACCEL_Z, the same in every mode the flight guard watches. A non-finite or non-positive
    value is ignored."""
    if model.is_px4:
        name = "MPC_ACC_UP_MAX"
    elif model.is_ardupilot:
        name = "WPNAV_ACCEL_Z"
    else:
        return config.flight_guard_accel_mps2
    value = model.values.get(name)
    if value is None or not (math.isfinite(value) and value > 0.0):
        return config.flight_guard_accel_mps2
    return max(config.flight_guard_accel_mps2, value * OWN_ACCEL_PARAMS[name])


def locked_reason(name: str) -> str:
    """Why `name` may not be set through the gateway ('' if it may)."""
    for pattern, why in LOCKED_PARAMS.items():
        if fnmatch.fnmatchcase(name, pattern):
            return why
    return ""


def _param_name(raw: bytes) -> str:
    return raw.split(b"\x00", 1)[0].decode("ascii", "replace")


class VehicleParamGuard(Guard):
    """The `vehicle_param` guard. `ctx.settings.commands`: "clamp" | "deny"."""

    name = "vehicle_param"
    msgids = (messages.PARAM_SET, messages.PARAM_EXT_SET)
    vehicle_params = tuple(OWN_ACCEL_PARAMS)

    def __init__(self, ctx: GuardContext) -> None:
        self.ctx = ctx
        self.filter = ctx.filter
        self.state = ctx.state

    def judge(self, frame: Inbound) -> Verdict:
        m = messages.unpack(frame.msgid, frame.payload)
        name = _param_name(m["param_id"])
        if m["target_component"] == messages.MAV_COMP_ID_ONBOARD_COMPUTER:
            return Verdict.pass_()                       # the gateway's own parameters: gateway.params
        why = locked_reason(name)
        scale = HEIGHT_PARAMS.get(name)
        if not why and scale is None:
            return Verdict.pass_()
        source = f"{'PARAM_EXT_SET' if frame.msgid == messages.PARAM_EXT_SET else 'PARAM_SET'} {name}"
        if frame.msgid == messages.PARAM_EXT_SET:
            return self._refuse(frame, m, name, source, math.nan, why or "height parameter, use PARAM_SET")
        value = m["param_value"]
        if why:
            return self._refuse(frame, m, name, source, value, why)
        assert scale is not None
        height = value * scale
        lo, hi = height_band(self.filter.config)
        if m["param_type"] != messages.MAV_PARAM_TYPE_REAL32 or not math.isfinite(height):
            return self._refuse(frame, m, name, source, value, "not a finite REAL32")
        if lo <= height <= hi or (value == 0.0 and name in ZERO_MEANS_CURRENT):
            return Verdict.pass_(GuardEvent(frame.now, source, "value", "pass", value, value))
        if self.ctx.settings.commands != "clamp":
            return self._refuse(frame, m, name, source, value,
                                f"{height:.1f} m > {hi:.1f} m" if height > hi else f"{height:.1f} m < {lo:.1f} m")
        sent = min(max(height, lo), hi) / scale
        event = GuardEvent(frame.now, source, "value", "clamp", value, sent, "ceiling" if height > hi else "floor",
                           f"{name} {value:g} -> {sent:g}")
        return Verdict.rewrite(put_float(frame.payload, 0, sent), event)

    def _refuse(self, frame: Inbound, m: dict, name: str, source: str, value: float, reason: str) -> Verdict:
        """Not forwarded; the vehicle is asked for the parameter, so the client sees its unchanged value."""
        tsys = m["target_system"] or self.state.sysid or 1
        tcomp = m["target_component"] or self.state.compid or 1
        request = messages.layout(messages.PARAM_REQUEST_READ).pack(-1, tsys, tcomp, name.encode("ascii"))
        event = GuardEvent(frame.now, source, "value", "deny", value, math.nan, reason, f"{name} refused: {reason}")
        return Verdict.replace_with(messages.PARAM_REQUEST_READ, request, reason, event)
