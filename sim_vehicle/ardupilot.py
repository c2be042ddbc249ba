"""ArduCopter flavour of the simulated autopilot (`sim-vehicle --autopilot ardupilot`).

Same model and controllers as the PX4 flavour (`sim_vehicle.autopilot`), behind ArduCopter's protocol
and mode semantics as a GCS or companion computer sees them (ArduCopter 4.5: GCS_MAVLink_Copter.cpp,
mode_guided.cpp, AP_ExternalControl_Copter.cpp, Parameters.cpp, AC_WPNav/AC_PosControl):

* HEARTBEAT: MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the mode number (`CopterMode`), base_mode
  STABILIZE | MANUAL_INPUT | CUSTOM_MODE, GUIDED_ENABLED in the navigation modes, SAFETY_ARMED;
  system_status STANDBY while landed (also armed on the ground), else ACTIVE. Boots in STABILIZE.
* Modes flown: GUIDED 4, LOITER 5 and ALT_HOLD 2 (hold position: there is no stick input), BRAKE 17 (stop
  at BRAKE_DECEL_MPS2, hold there), LAND 9 (descend, disarm on touchdown, stay in LAND), RTL 6 (climb to
  the return height of RTL_ALT and the cone, `_rtl_return_height_m`, home, then land and disarm),
  STABILIZE 0 (on the ground only: in flight it would need throttle from RC). Others are refused.
  Entering a hold mode in flight holds the stopping point. Arming: GUIDED, LOITER, ALT_HOLD ("Mode not
  armable" elsewhere). Refusals are answered MAV_RESULT_FAILED, as ArduPilot does. Auto-disarm after
  DISARM_DELAY s landed while armed (also before a takeoff).
* MAV_CMD_NAV_TAKEOFF (GUIDED, LOITER, ALT_HOLD; armed and landed): param7 = height above home, m
  (NaN refused); climbs at WPNAV_SPEED_UP (accelerating and braking into the target at WPNAV_ACCEL_Z),
  then holds in the same mode. MAV_CMD_DO_REPOSITION: COMMAND_INT
  only, in GUIDED (or with param2 bit 0, MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, which switches to GUIDED
  first): a GUIDED position target. MAV_CMD_DO_CHANGE_ALTITUDE: unsupported (Copter does not take it).
  NAV_LOITER_UNLIM switches to LOITER. MAV_CMD_GUIDED_CHANGE_ALTITUDE (43001, COMMAND_INT only; COMMAND_LONG:
  UNSUPPORTED): in GUIDED (else FAILED), z the altitude in the command's frame (0/5 AMSL, 3/6 above home;
  other frames, terrain included, and z of -1 or 0 DENIED), param3 the climb or descent rate (0: the
  fastest allowed; capped at WPNAV_SPEED_UP / WPNAV_SPEED_DN): the vehicle flies there and holds it.
  This is ArduPlane's handler (GCS_MAVLink_Plane.cpp `handle_command_int_guided_slew_commands`) on the
  copter: ArduCopter itself (master of December 2026) has no case for 43001 and answers UNSUPPORTED, but a
  companion computer may send it to either, so the simulator flies it for the gateway's guard to be shown
  against a vehicle that obeys it.
* Setpoints are used in GUIDED only (else ignored, counted). SET_POSITION_TARGET_LOCAL_NED frames 1, 7,
  8, 9: in BODY_NED (8) and BODY_OFFSET_NED (9) the position is an offset from the vehicle rotated by its
  heading, and a yaw is relative to the heading; LOCAL_OFFSET_NED (7) is an unrotated offset. GUIDED
  holds the last position target forever; a velocity or acceleration target older than GUID_TIMEOUT
  becomes zero velocity (the vehicle stops). Position targets are not flown from the ground (take off
  first). As `handle_message_set_position_target_local_ned` reads the type_mask, a group (position,
  velocity, acceleration) with ANY bit set is ignored whole; a frame with no usable group (yaw only, x/y
  acceleration only, vz only...) stops the vehicle at its stopping point (`mode_guided.init(true)`).
* SET_ATTITUDE_TARGET (a frame with the thrust ignored, or only some body rates ignored, is dropped and
  does not refresh GUID_TIMEOUT; thrust_body is not read): without GUID_OPTIONS bit 3
  the thrust field is a climb-rate demand: constrained to 0..1, exactly 0.5 holds altitude, above climbs
  at (T - 0.5) * 2 * WPNAV_SPEED_UP, below descends at (0.5 - T) * 2 * WPNAV_SPEED_DN; the vertical
  velocity reference follows the demand at most WPNAV_ACCEL_Z (AC_PosControl's shaping, jerk not
  limited), the position reference integrates it, and the paper's LQR vertical gains fly it with
  drag and tilt compensation. With GUID_OPTIONS bit 3 (8) the field is normalised thrust (constrained to
  -1..1, negative flown as 0), with ArduPilot's angle boost (divided by the tilt cosine, faded out past
  84 degrees). A positive demand from the ground takes off; attitude targets older than GUID_TIMEOUT
  become level attitude at zero climb rate (also after thrust targets: the vehicle then holds altitude).
* Parameters (`ArduPilotParams`): typed like ArduPilot's AP_Param (INT8/INT16/INT32/REAL32), every value
  sent as its C cast to float, PARAM_SET values rounded as AP_Param::set_float does (+-0.01, then
  truncated and constrained to the type). Unlike ArduPilot, values outside the documented range are
  refused (with a STATUSTEXT and the old value echoed) and MOT_THST_HOVER is read-only (the model's true
  hover thrust, u_hover / u_z_max).

* `setpoint_latch = "keep-last"`: thrust-ignored frames keep the last thrust or climb-rate demand, frames
  with no vertical part keep the vertical setpoint, and GUID_TIMEOUT never fires (a vehicle that differs).

Units as in `sim_vehicle.autopilot` (SI, NED); ArduPilot parameters keep their own units (cm, cm/s).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot import Autopilot
from .base import (
    ACCEPTED, AT_RATES, AT_THRUST, AT_THRUST_BODY, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED, LANDED_DWELL_S,
    MAX_POSITION_M, MAV_STATE_ACTIVE, MAV_STATE_STANDBY, MODE_FLAG_ARMED, MODE_FLAG_CUSTOM, MODE_FLAG_GUIDED,
    MODE_FLAG_MANUAL_INPUT, MODE_FLAG_STABILIZE, PT_AX, PT_AY, PT_AZ, PT_VX, PT_VY, PT_VZ, PT_X, PT_Y, PT_Z, ZERO_U,
    CommandResult, Mode, SetpointRejected, wrap_pi,
)
from .params import (MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, Param,
                     ParamTable)
from .plant import Plant
from .setpoints import AttitudeSetpoint, TrajectorySetpoint
from . import manual
from .mission import CMD_NAV_TAKEOFF
from .model import SimConfig

MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3     # "SetAttitudeTarget interprets Thrust As Thrust"
REPOSITION_FLAG_CHANGE_MODE = mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
BRAKE_DECEL_MPS2 = 7.5                     # BRAKE mode's deceleration (BRAKE_MODE_DECEL_RATE 750 cm/s/s)
STOP_DECEL_MPS2 = 2.5                      # other hold modes' stopping point (LOIT_BRK_ACCEL 250 cm/s/s)
RTL_ALT_MIN_CM = 200                       # mode_rtl.cpp RTL_ALT_MIN
RTL_ABS_MIN_CLIMB_CM = 250                 # mode_rtl.cpp RTL_ABS_MIN_CLIMB
RTL_MIN_CONE_SLOPE = 0.5                   # mode_rtl.cpp RTL_MIN_CONE_SLOPE


class CopterMode(IntEnum):
    """ArduCopter flight modes (HEARTBEAT.custom_mode numbers, ArduCopter/mode.h; the dialect's COPTER_MODE)."""

    STABILIZE = mavlink.COPTER_MODE_STABILIZE
    ACRO = mavlink.COPTER_MODE_ACRO
    ALT_HOLD = mavlink.COPTER_MODE_ALT_HOLD
    AUTO = mavlink.COPTER_MODE_AUTO
    GUIDED = mavlink.COPTER_MODE_GUIDED
    LOITER = mavlink.COPTER_MODE_LOITER
    RTL = mavlink.COPTER_MODE_RTL
    CIRCLE = mavlink.COPTER_MODE_CIRCLE
    LAND = mavlink.COPTER_MODE_LAND
    DRIFT = mavlink.COPTER_MODE_DRIFT
    SPORT = mavlink.COPTER_MODE_SPORT
    FLIP = mavlink.COPTER_MODE_FLIP
    AUTOTUNE = mavlink.COPTER_MODE_AUTOTUNE
    POSHOLD = mavlink.COPTER_MODE_POSHOLD
    BRAKE = mavlink.COPTER_MODE_BRAKE
    THROW = mavlink.COPTER_MODE_THROW
    AVOID_ADSB = mavlink.COPTER_MODE_AVOID_ADSB
    GUIDED_NOGPS = mavlink.COPTER_MODE_GUIDED_NOGPS
    SMART_RTL = mavlink.COPTER_MODE_SMART_RTL


# the modes the per-step code compares with, as module globals: `Mode.X` goes through the enum
# metaclass's attribute lookup (~0.2 us each, on every physics step)
_HOLD = Mode.HOLD
_OFFBOARD = Mode.OFFBOARD
_TAKEOFF = Mode.TAKEOFF

HOLD_MODES = frozenset({CopterMode.GUIDED, CopterMode.LOITER, CopterMode.ALT_HOLD, CopterMode.BRAKE})
FLOWN_MODES = HOLD_MODES | {CopterMode.STABILIZE, CopterMode.LAND, CopterMode.RTL, CopterMode.AUTO}
ARMABLE_MODES = frozenset({CopterMode.GUIDED, CopterMode.LOITER, CopterMode.ALT_HOLD})   # (ArduCopter: also STABILIZE)
TAKEOFF_MODES = frozenset({CopterMode.GUIDED, CopterMode.LOITER, CopterMode.ALT_HOLD})
STICK_FLIGHT = {CopterMode.STABILIZE: Mode.STABILIZED, CopterMode.ALT_HOLD: Mode.ALTCTL,
                CopterMode.LOITER: Mode.POSCTL}     # the internal stick mode each is flown with
GUIDED_FLAG_MODES = frozenset({CopterMode.AUTO, CopterMode.RTL, CopterMode.LOITER, CopterMode.AVOID_ADSB,
                               CopterMode.GUIDED, CopterMode.CIRCLE, CopterMode.POSHOLD, CopterMode.BRAKE,
                               CopterMode.SMART_RTL})

_INT_RANGES = {MAV_PARAM_TYPE_INT8: (-128, 127), MAV_PARAM_TYPE_INT16: (-32768, 32767),
               MAV_PARAM_TYPE_INT32: (-2**31, 2**31 - 1)}


def _p(name: str, value: float, ptype: int, lo: float, hi: float, description: str,
       read_only: bool = False) -> Param:
    return Param(name, value, ptype != MAV_PARAM_TYPE_REAL32, lo, hi, read_only, description, ptype)


class ArduPilotParams(ParamTable):
    """ArduCopter's parameters the simulator uses or GCSs read, in ArduPilot's units and types.

    Used by the simulator: WPNAV_SPEED_UP/DN (climb-rate thrust scale, takeoff and landing speeds),
    WPNAV_ACCEL_Z, WPNAV_SPEED / RTL_SPEED (RTL), LAND_SPEED, LAND_SPEED_HIGH, LAND_ALT_LOW, GUID_OPTIONS
    (bit 3), GUID_TIMEOUT, DISARM_DELAY. PILOT_TKOFF_ALT (cm, ArduCopter's unit in every version) and
    PILOT_SPEED_UP/DN only matter for throttle-stick takeoffs and pilot climb rates; there is no RC here.
    SYSID_THISMAV applies at restart. WPNAV_SPEED defaults to 500 cm/s (ArduCopter: 1000), which the
    bicopter's drag still allows.
    """

    def __init__(self, hover_thrust: float, sysid: int) -> None:
        i8, i16, i32, f = MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
        super().__init__([
            _p("SYSID_THISMAV", sysid, i16, 1, 255, "MAVLink system id (applies at restart)"),
            _p("FRAME_CLASS", 1, i8, 1, 1, "1: Quad, as announced", read_only=True),
            _p("MOT_THST_HOVER", hover_thrust, f, 0.125, 0.6875, "hover thrust, normalised (true value)",
               read_only=True),
            _p("PILOT_TKOFF_ALT", 0.0, f, 0.0, 1000.0, "throttle-stick takeoff height, cm (no RC: unused)"),
            _p("PILOT_SPEED_UP", 250, i16, 50, 500, "pilot max climb rate, cm/s (no RC: unused)"),
            _p("PILOT_SPEED_DN", 0, i16, 0, 500, "pilot max descent rate, cm/s, 0: PILOT_SPEED_UP (unused)"),
            _p("WPNAV_SPEED", 500.0, f, 20.0, 2000.0, "horizontal navigation speed, cm/s"),
            _p("WPNAV_SPEED_UP", 250.0, f, 10.0, 1000.0, "climb speed, cm/s (guided climb rate at thrust 1)"),
            _p("WPNAV_SPEED_DN", 150.0, f, 10.0, 500.0, "descent speed, cm/s (guided rate at thrust 0)"),
            _p("WPNAV_ACCEL_Z", 100.0, f, 50.0, 500.0, "vertical acceleration limit, cm/s/s"),
            _p("GUID_OPTIONS", 0, i32, 0, 2**31 - 1, "guided options bitmask (bit 3: thrust as thrust)"),
            _p("GUID_TIMEOUT", 3.0, f, 0.1, 5.0, "guided velocity/attitude target timeout, s"),
            _p("LAND_SPEED", 50, i16, 30, 200, "final landing descent speed, cm/s"),
            _p("LAND_SPEED_HIGH", 0, i16, 0, 500, "landing speed above LAND_ALT_LOW, cm/s, 0: WPNAV_SPEED_DN"),
            _p("LAND_ALT_LOW", 1000, i16, 100, 10000, "height where landing slows to LAND_SPEED, cm"),
            _p("RTL_SPEED", 0, i16, 0, 2000, "RTL horizontal speed, cm/s, 0: WPNAV_SPEED"),
            _p("DISARM_DELAY", 10, i8, 0, 127, "auto-disarm delay when landed, s, 0: never"),
            _p("SYSID_MYGCS", 255, i16, 1, 255, "the GCS whose RC override / MANUAL_CONTROL is taken"),
            _p("RCMAP_THROTTLE", 3, i8, 1, 16, "RC channel of the throttle stick"),
            _p("RC_OVERRIDE_TIME", 3.0, f, -1.0, 120.0, "RC override timeout, s (-1: never)"),
            _p("FS_THR_ENABLE", 1, i8, 0, 7, "radio failsafe: 0 off, 1 RTL, 3 land, ... (see docstring)"),
            _p("THR_DZ", 100, i16, 0, 300, "throttle deadband around mid stick (control_in)"),
            _p("PILOT_ACCEL_Z", 250, i16, 50, 500, "pilot vertical acceleration, cm/s/s"),
            _p("RTL_ALT", 1500, i32, 200, 300000, "RTL return height above home, cm"),
            _p("RTL_CLIMB_MIN", 0, i16, 0, 3000, "RTL minimum climb, cm"),
            _p("RTL_CONE_SLOPE", 3.0, f, 0.0, 10.0, "RTL cone slope (below 0.5: no cone)"),
            _p("RTL_ALT_FINAL", 0, i16, 0, 1000, "RTL final height, cm, 0: land"),
            _p("RTL_LOIT_TIME", 5000, i32, 0, 60000, "RTL loiter at home before the final phase, ms"),
            _p("WPNAV_RADIUS", 200.0, f, 5.0, 1000.0, "waypoint radius, cm"),
        ])

    def decode(self, p: Param, raw: bytes) -> float | int:
        """AP_Param::set_float: the float, for integer types nudged by +-0.01, truncated and constrained."""
        value = struct.unpack("<f", raw)[0]
        if not p.is_int or not math.isfinite(value):
            return value
        lo, hi = _INT_RANGES[p.mav_type]
        nudged = value + (0.01 if value >= 0 else -0.01)
        return int(max(lo, min(hi, nudged)))

    def wire_bytes(self, p: Param) -> bytes:
        """The value as a C cast to float (ArduPilot's PARAM_VALUE for every type)."""
        return struct.pack("<f", float(p.value))


@dataclass(frozen=True)
class GuidedAttitude(AttitudeSetpoint):
    """An attitude target whose thrust field is a climb-rate demand: `climb_rate_mps` up (m/s)."""

    climb_rate_mps: float = 0.0


class ArduPilotAutopilot(Autopilot):
    """The simulated vehicle as ArduCopter (see the module docstring).

    `copter_mode` is the reported mode; `mode` keeps the PX4 flavour's internal behaviour it is flown
    with (GUIDED: HOLD, TAKEOFF or OFFBOARD with the last target; LOITER/ALT_HOLD/BRAKE/STABILIZE: HOLD).
    """

    flavour = "ardupilot"
    mav_autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    takeoff_param7_relative = True
    reposition_in_command_long = False
    mission_item0_is_home = True

    def __init__(self, config: SimConfig, sysid: int = 1, dt: float = 0.001, plant: Plant | None = None) -> None:
        super().__init__(config, sysid, dt, plant)
        self.copter_mode = CopterMode.STABILIZE
        self._armed_at = 0.0
        self._guided_timed_out = False

    def _make_params(self, hover_thrust: float, sysid: int) -> ParamTable:
        return ArduPilotParams(hover_thrust, sysid)

    def _cm(self, name: str) -> float:
        """A parameter in cm (or cm/s, cm/s/s) as metres."""
        return float(self.params.value(name)) / 100.0

    # ------------------------------------------------------------------ reported mode
    @property
    def mode_name(self) -> str:
        return self.copter_mode.name

    @property
    def custom_mode(self) -> int:
        return int(self.copter_mode)

    @property
    def base_mode(self) -> int:
        """ArduCopter's HEARTBEAT.base_mode (GCS_MAVLINK_Copter::base_mode)."""
        base = MODE_FLAG_STABILIZE | MODE_FLAG_MANUAL_INPUT | MODE_FLAG_CUSTOM
        if self.copter_mode in GUIDED_FLAG_MODES:
            base |= MODE_FLAG_GUIDED
        if self.armed:
            base |= MODE_FLAG_ARMED
        return base

    @property
    def system_status(self) -> int:
        """STANDBY while landed (land_complete), else ACTIVE."""
        return MAV_STATE_STANDBY if self.landed or (self.model.on_ground and not self.armed) else MAV_STATE_ACTIVE

    def decode_custom_mode(self, custom_mode: int) -> tuple[int, int]:
        return custom_mode, 0

    @property
    def use_thrust(self) -> bool:
        """GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not a climb rate."""
        return bool(int(self.params.value("GUID_OPTIONS")) & GUID_OPTIONS_THRUST_AS_THRUST)

    # ------------------------------------------------------------------ commands
    def set_mode(self, main: int, sub: int = 0) -> CommandResult:
        """MAV_CMD_DO_SET_MODE / SET_MODE with custom mode `main` (the ArduCopter mode number)."""
        try:
            mode = CopterMode(main)
        except ValueError:
            return self._fail(f"Mode change failed: unknown mode {main}")
        if mode is self.copter_mode:
            return ACCEPTED
        if mode not in FLOWN_MODES:
            return self._fail(f"Mode change to {mode.name} failed: not simulated")
        if (mode is CopterMode.STABILIZE and self.armed and not self.landed
                and not self.sticks.live(self.time_s, self._stick_timeout_s())):
            return self._fail("Mode change to STABILIZE failed: no RC throttle input")
        if mode is CopterMode.RTL:
            return self.return_to_launch()
        if mode is CopterMode.LAND:
            return self.land()
        if mode is CopterMode.AUTO:
            return self.start_mission()
        self._enter(mode)
        return ACCEPTED

    def _enter(self, mode: CopterMode) -> None:
        """Switch the reported mode; hold modes hold the stopping point."""
        self.copter_mode = mode
        self._attitude_sp = None
        self._trajectory_sp = None
        self._offboard_kind = None
        self._guided_timed_out = False
        if mode in HOLD_MODES or mode is CopterMode.STABILIZE:
            self._switch(STICK_FLIGHT.get(mode, Mode.HOLD))
            self._enter_stop_reference(BRAKE_DECEL_MPS2 if mode is CopterMode.BRAKE else STOP_DECEL_MPS2)

    def _enter_stop_reference(self, decel_mps2: float) -> None:
        """Hold the point where braking at `decel_mps2` stops the vehicle (NED, each axis)."""
        self._enter_hold_reference()
        s = self.model.state_tuple
        for i in range(3):
            v = s[3 + i]
            self._pos_ref[i] = s[i] + v * abs(v) / (2.0 * decel_mps2)
        if self.model.on_ground:
            self._pos_ref[2] = min(self._pos_ref[2], 0.0)

    def arm(self, force: bool = False) -> CommandResult:
        """Arm (force: param2 21196 skips the checks). Only in GUIDED, LOITER, ALT_HOLD."""
        if self.armed:
            return ACCEPTED
        if not force and self.copter_mode not in ARMABLE_MODES:
            return self._fail("Arm: Mode not armable")
        result = super().arm(force)
        if not result.accepted:
            return CommandResult(False, result.reason, failed=True)
        self._armed_at = self.time_s
        return result

    def disarm(self, force: bool = False) -> CommandResult:
        result = super().disarm(force)
        return result if result.accepted else CommandResult(False, result.reason, failed=True)

    def takeoff(self, alt_amsl_m: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF to `alt_amsl_m` (param7 above home + home AMSL; NaN refused), staying in the
        current mode (GUIDED, LOITER, ALT_HOLD), which holds the height reached."""
        if not self.armed:
            return self._fail("Takeoff failed: disarmed")
        if self.copter_mode not in TAKEOFF_MODES:
            return self._fail(f"Takeoff failed: not in {self.copter_mode.name}")
        if not self.model.on_ground:
            return self._fail("Takeoff failed: already flying")
        if not math.isfinite(alt_amsl_m):
            return self._fail("Takeoff failed: altitude not given")
        if alt_amsl_m - self.home.alt_amsl_m <= self.height_m:
            return self._fail("Takeoff failed: cannot take off downwards")
        self._attitude_sp = None
        self._trajectory_sp = None
        self._offboard_kind = None
        result = super().takeoff(alt_amsl_m)
        return result if result.accepted else CommandResult(False, result.reason, failed=True)

    def land(self) -> CommandResult:
        """LAND mode: descend here (LAND_SPEED_HIGH or WPNAV_SPEED_DN above LAND_ALT_LOW, then LAND_SPEED),
        disarm on touchdown."""
        self._enter(CopterMode.LAND)
        return super().land()

    def return_to_launch(self) -> CommandResult:
        """RTL (mode_rtl.cpp): climb to `_rtl_return_height_m` (WPNAV_SPEED_UP), home (RTL_SPEED, 0:
        WPNAV_SPEED), loiter RTL_LOIT_TIME, then land and disarm, or with RTL_ALT_FINAL > 0 descend to it
        and hold (ArduCopter loiters before that descent; here the descent comes first)."""
        if not self.armed:
            return self._fail("Mode change to RTL failed: disarmed")
        self._enter(CopterMode.RTL)
        return super().return_to_launch()

    def _rtl_return_height_m(self) -> float:
        """ModeRTL::compute_return_target with home as target: max(RTL_ALT, RTL_ALT_MIN, current +
        RTL_CLIMB_MIN); with RTL_CONE_SLOPE >= 0.5 limited to max(distance x slope, current +
        RTL_ABS_MIN_CLIMB); never below the current height."""
        s = self.model.state_tuple
        curr = self.height_m * 100.0
        target = max(curr + max(0.0, float(self.params.value("RTL_CLIMB_MIN"))),
                     float(self.params.value("RTL_ALT")), RTL_ALT_MIN_CM)
        slope = float(self.params.value("RTL_CONE_SLOPE"))
        if slope >= RTL_MIN_CONE_SLOPE:
            dist_cm = math.hypot(s[0], s[1]) * 100.0
            target = max(curr, min(target, max(dist_cm * slope, curr + RTL_ABS_MIN_CLIMB_CM)))
        return max(target, curr) / 100.0

    def _rtl_descend_height_m(self) -> float:
        final = self._cm("RTL_ALT_FINAL")
        return min(final, self.height_m) if final > 0 else self.height_m

    def _rtl_loiter_s(self) -> float:
        return float(self.params.value("RTL_LOIT_TIME")) / 1000.0

    def _rtl_lands(self) -> bool:
        return self._cm("RTL_ALT_FINAL") <= 0

    def _climb_speed_mps(self) -> float:
        return self._cm("WPNAV_SPEED_UP")

    def _descent_speed_mps(self) -> float:
        return self._cm("WPNAV_SPEED_DN")

    def _hold_mode_after_takeoff(self) -> Mode:
        return STICK_FLIGHT.get(self.copter_mode, Mode.HOLD)

    # ------------------------------------------------------------------ AUTO (sim_vehicle.mission)
    def _first_mission_item(self) -> int:
        """Item 0 is home: the mission starts at 1."""
        return 1 if len(self.mission_items) > 1 else len(self.mission_items)

    def start_mission(self, first: float = math.nan) -> CommandResult:
        """AUTO (ModeAuto::init): needs mission items after home; armed on the ground the current item
        must be a NAV_TAKEOFF ("Missing Takeoff Cmd")."""
        if len(self.mission_items) <= 1:
            return self._fail("Mode change to AUTO failed: no mission")
        current = int(first) if math.isfinite(first) and 1 <= int(first) < len(self.mission_items) \
            else self.mission_current
        if (self.armed and self.model.on_ground
                and self.mission_items[min(current, len(self.mission_items) - 1)].command != CMD_NAV_TAKEOFF):
            return self._fail("Auto: Missing Takeoff Cmd")
        self._enter(CopterMode.AUTO)
        result = super().start_mission(first)
        return result if result.accepted else CommandResult(False, result.reason, failed=True)

    def mission_start(self, first: float, last: float) -> CommandResult:
        """MAV_CMD_MISSION_START (GCS_MAVLINK_Copter): only armed; switches to AUTO and starts."""
        if not self.armed:
            return self._fail("Mission start failed: disarmed")
        return self.start_mission(first)

    def _mission_takeoff_height_m(self) -> float | None:
        return None                     # ArduCopter does not insert a takeoff (start_mission refuses)

    def _mission_cruise_mps(self) -> float:
        return self._cm("WPNAV_SPEED")

    def _mission_radius_m(self) -> float:
        return self._cm("WPNAV_RADIUS")

    # ------------------------------------------------------------------ pilot sticks (sim_vehicle.manual)
    def manual_control(self, z: int, sender_sysid: int = 255) -> bool:
        """MANUAL_CONTROL (target == this system, from SYSID_MYGCS): z 0..1000 overrides the throttle
        channel (control_in = z); z < 0 drops the message, INT16_MAX releases the override."""
        if sender_sysid != int(self.params.value("SYSID_MYGCS")) or z < 0:
            return False
        if z == manual.INT16_MAX:
            self.sticks.release()
        else:
            self.sticks.set(float(min(z, 1000)), self.time_s, "manual_control")
        return True

    def rc_override(self, channels: list[int], sender_sysid: int) -> bool:
        """RC_CHANNELS_OVERRIDE from SYSID_MYGCS: the RCMAP_THROTTLE channel, ignored (UINT16_MAX; 0 on
        9-18), released (0 on 1-8, UINT16_MAX - 1 on 9-18) or set (us, read over RC3_MIN..RC3_MAX)."""
        if sender_sysid != int(self.params.value("SYSID_MYGCS")):
            return False
        ch = int(self.params.value("RCMAP_THROTTLE"))
        value = channels[ch - 1]
        if value == manual.UINT16_MAX or (ch > 8 and value == 0):
            return True
        if (ch <= 8 and value == 0) or (ch > 8 and value == manual.UINT16_MAX - 1):
            self.sticks.release()
            return True
        self.sticks.set(manual.ardupilot_control_in_from_pwm(value), self.time_s, "rc_override")
        return True

    def _stick_timeout_s(self) -> float:
        return float(self.params.value("RC_OVERRIDE_TIME"))

    def _stick_thrust(self) -> float:
        """STABILIZE: get_pilot_desired_throttle; no RC input is throttle 0."""
        if self.sticks.throttle is None:
            return 0.0
        return manual.ardupilot_pilot_throttle(self.sticks.throttle, self.hover_thrust)

    def _level_thrust_control(self, thrust: float) -> tuple[float, float, float, float]:
        u_z, u_phi, u_theta, u_psi = super()._level_thrust_control(thrust)
        s = self.model.state_tuple
        return u_z * _angle_boost(math.cos(s[6]) * math.cos(s[7])), u_phi, u_theta, u_psi

    def _stick_climb_rate(self) -> tuple[float, float]:
        """ALT_HOLD/LOITER: get_pilot_desired_climb_rate (0 without RC input), shaped at PILOT_ACCEL_Z."""
        accel = self._cm("PILOT_ACCEL_Z")
        if self.sticks.throttle is None:
            return 0.0, accel
        p = self.params
        return manual.ardupilot_climb_rate(self.sticks.throttle, float(p.value("PILOT_SPEED_UP")),
                                           float(p.value("PILOT_SPEED_DN")), float(p.value("THR_DZ"))), accel

    def _check_stick_loss(self, t: float) -> None:
        """Overrides older than RC_OVERRIDE_TIME expire; with no RC receiver that is the radio failsafe
        (FS_THR_ENABLE 0: none, the throttle is then 0; 3, 5, 7: LAND; else RTL) in the stick modes;
        landed it disarms."""
        if self.sticks.throttle is None or self.sticks.live(t, self._stick_timeout_s()):
            return
        self.sticks.release()
        if self.copter_mode not in STICK_FLIGHT or not self.armed:
            return
        action = int(self.params.value("FS_THR_ENABLE"))
        if action == 0:
            return
        self._say(2, "Radio Failsafe")
        if self.landed:
            self._do_disarm("Radio failsafe: disarmed")
        elif action in (3, 5, 7):
            self.land()
        else:
            self.return_to_launch()

    def hold(self) -> CommandResult:
        """MAV_CMD_NAV_LOITER_UNLIM: LOITER."""
        return self.set_mode(CopterMode.LOITER)

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, yaw_rad: float,
                   flags: int = 0) -> CommandResult:
        """MAV_CMD_DO_REPOSITION (COMMAND_INT): a GUIDED position target; outside GUIDED only with the
        change-mode flag (then GUIDED is entered). NaN fields keep the current value."""
        if self.copter_mode is not CopterMode.GUIDED and not flags & REPOSITION_FLAG_CHANGE_MODE:
            return self._refuse("Reposition denied: not in GUIDED")
        if not self.armed or self.model.on_ground:
            return self._fail("Reposition failed: not flying")
        target = self._reposition_target(lat_deg, lon_deg, alt_amsl_m, yaw_rad)
        if isinstance(target, CommandResult):
            return target
        if self.copter_mode is not CopterMode.GUIDED:
            self._enter(CopterMode.GUIDED)
        nan = float("nan")
        yaw = None if math.isnan(yaw_rad) else float(yaw_rad)
        self._trajectory_sp = TrajectorySetpoint((target[0], target[1], target[2]), (nan, nan, nan),
                                                 (nan, nan, nan), yaw, None)
        self._offboard_kind = "trajectory"
        self._guided_timed_out = False
        self._enter_offboard()
        return ACCEPTED

    def change_altitude(self, altitude_m: float, frame: int) -> CommandResult:
        """MAV_CMD_DO_CHANGE_ALTITUDE: ArduCopter does not take it as a command."""
        return CommandResult(False, "DO_CHANGE_ALTITUDE not supported", unsupported=True)

    def guided_change_altitude(self, alt_amsl_m: float, rate_mps: float) -> CommandResult:
        """MAV_CMD_GUIDED_CHANGE_ALTITUDE (COMMAND_INT; `mavlink_io` checks z and the frame and gives the
        altitude AMSL): in GUIDED only (else FAILED), a GUIDED height target over the point held, flown at
        |param3| m/s (0: as fast as allowed), capped at WPNAV_SPEED_UP / WPNAV_SPEED_DN, accelerating and
        braking at WPNAV_ACCEL_Z (a `HeightMove`), then held. (ArduPlane's handler, ArduPlane/
        GCS_MAVLink_Plane.cpp `handle_command_int_guided_slew_commands`; module docstring.)"""
        if self.copter_mode is not CopterMode.GUIDED:
            return self._fail("Change altitude failed: not in GUIDED")
        if not math.isfinite(alt_amsl_m) or not math.isfinite(rate_mps):
            return self._refuse("Change altitude denied: value not finite")
        if not self.armed or self.model.on_ground:
            return self._fail("Change altitude failed: not flying")
        z = self.home.alt_amsl_m - alt_amsl_m
        if abs(z) > MAX_POSITION_M:
            return self._refuse("Change altitude denied: out of range")
        up = z < self.model.state_tuple[2]
        limit = self._cm("WPNAV_SPEED_UP" if up else "WPNAV_SPEED_DN")
        speed = min(abs(rate_mps), limit) if rate_mps != 0.0 else limit
        self._attitude_sp = None
        self._trajectory_sp = None
        self._offboard_kind = None
        self._guided_timed_out = False
        self._switch(Mode.HOLD)
        self._enter_hold_reference()
        self._start_height_move(z, speed)
        return ACCEPTED

    # ------------------------------------------------------------------ setpoints
    def _require_guided(self) -> None:
        if self.copter_mode is not CopterMode.GUIDED:
            exc = SetpointRejected(f"not in GUIDED ({self.copter_mode.name})")
            self._reject(exc)
            raise exc

    def set_attitude_target(self, type_mask: int, q: tuple[float, float, float, float],
                            body_rates: tuple[float, float, float], thrust: float,
                            thrust_body_z: float | None = None) -> AttitudeSetpoint:
        """SET_ATTITUDE_TARGET in GUIDED: thrust read as a climb rate, or as thrust with GUID_OPTIONS bit 3
        (see the module docstring). Raises SetpointRejected (counted)."""
        self._require_guided()
        return super().set_attitude_target(type_mask, q, body_rates, thrust, None)

    def _attitude_not_taken(self, type_mask: int) -> str:
        """ArduCopter `handle_message_set_attitude_target` drops (`break`) a frame with the thrust ignored
        or with only some body rates ignored: the last target runs on, its GUID_TIMEOUT not refreshed."""
        if self.setpoint_latch == "keep-last":
            return ""
        if type_mask & AT_THRUST:
            return "thrust ignored (ArduCopter needs it)"
        if 0 < type_mask & AT_RATES < AT_RATES:
            return "some body rates ignored"
        return ""

    def _resolve_attitude(self, type_mask: int, q: tuple[float, float, float, float],
                          body_rates: tuple[float, float, float], thrust: float,
                          thrust_body_z: float | None) -> AttitudeSetpoint:
        self._reject_not_taken(type_mask)
        previous = self._attitude_sp
        if type_mask & AT_THRUST:                      # keep-last: the last thrust or climb-rate demand kept
            sp = super()._resolve_attitude(type_mask & ~AT_THRUST_BODY, q, body_rates, 0.0, None)
            if isinstance(previous, GuidedAttitude):
                return GuidedAttitude(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.rates_rad_s, previous.thrust,
                                      previous.climb_rate_mps)
            if previous is None and not self.use_thrust:
                return GuidedAttitude(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.rates_rad_s, 0.5, 0.0)
            return sp
        if not math.isfinite(thrust):
            raise SetpointRejected("thrust not finite")
        mask = type_mask & ~AT_THRUST_BODY
        if self.use_thrust:
            return super()._resolve_attitude(mask, q, body_rates, max(0.0, min(1.0, thrust)), None)
        demand = max(0.0, min(1.0, thrust))
        sp = super()._resolve_attitude(mask, q, body_rates, demand, None)
        return GuidedAttitude(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.rates_rad_s, sp.thrust,
                              self.climb_rate(demand))

    def climb_rate(self, thrust: float) -> float:
        """The climb rate (m/s, up) ArduCopter flies for a thrust field of 0..1 under climb-rate semantics."""
        if thrust == 0.5:
            return 0.0
        if thrust > 0.5:
            return (thrust - 0.5) * 2.0 * self._cm("WPNAV_SPEED_UP")
        return -(0.5 - thrust) * 2.0 * self._cm("WPNAV_SPEED_DN")

    def set_position_target_local(self, frame: int, type_mask: int, position: tuple[float, float, float],
                                  velocity: tuple[float, float, float], accel: tuple[float, float, float],
                                  yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        """SET_POSITION_TARGET_LOCAL_NED in GUIDED, ArduCopter frame semantics (module docstring)."""
        self._require_guided()
        return super().set_position_target_local(frame, type_mask, position, velocity, accel, yaw, yaw_rate)

    def set_position_target_global(self, frame: int, type_mask: int, lat_int: int, lon_int: int, alt_m: float,
                                   velocity: tuple[float, float, float], accel: tuple[float, float, float],
                                   yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        """SET_POSITION_TARGET_GLOBAL_INT in GUIDED."""
        self._require_guided()
        return super().set_position_target_global(frame, type_mask, lat_int, lon_int, alt_m, velocity, accel,
                                                  yaw, yaw_rate)

    def _resolve_local(self, frame: int, type_mask: int, position: tuple[float, float, float],
                       velocity: tuple[float, float, float], accel: tuple[float, float, float],
                       yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        body = frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
        sp = super()._resolve_local(FRAME_BODY_OFFSET_NED if frame == FRAME_BODY_NED else frame, type_mask,
                                    position, velocity, accel, yaw, yaw_rate)
        if body and sp.yaw_rad is not None:
            sp = replace(sp, yaw_rad=wrap_pi(sp.yaw_rad + self.model.state_tuple[8]))
        return sp

    def _complete_trajectory(self, sp: TrajectorySetpoint, type_mask: int) -> tuple[TrajectorySetpoint, bool]:
        """ArduCopter `handle_message_set_position_target_*`: a group (position, velocity, acceleration) is
        ignored if ANY of its bits is set; position and/or velocity, else acceleration targets are flown;
        nothing usable: `mode_guided.init(true)`, stop at the stopping point (a position target there)."""
        nan = float("nan")
        groups = []
        for bits, values in ((PT_X | PT_Y | PT_Z, sp.position_m), (PT_VX | PT_VY | PT_VZ, sp.velocity_mps),
                             (PT_AX | PT_AY | PT_AZ, sp.accel_mps2)):
            groups.append((nan, nan, nan) if type_mask & bits else values)
        pos, vel, acc = groups
        if math.isnan(pos[0]) and math.isnan(vel[0]) and math.isnan(acc[0]):
            s = self.model.state_tuple
            stop = tuple(s[i] + s[3 + i] * abs(s[3 + i]) / (2.0 * STOP_DECEL_MPS2) for i in range(3))
            pos = (stop[0], stop[1], min(stop[2], 0.0) if self.model.on_ground else stop[2])
        return TrajectorySetpoint(pos, vel, acc, sp.yaw_rad, sp.yaw_rate_rad_s), True

    def _accept(self, kind: str, keep_alive: bool = True) -> bool:
        switched = super()._accept(kind, keep_alive)
        self._guided_timed_out = False
        if self.copter_mode is CopterMode.GUIDED and self.mode is not Mode.OFFBOARD:
            self._offboard_kind = kind
            self._enter_offboard()
            return True
        return switched

    # ------------------------------------------------------------------ mode machine
    def _check_setpoint_timeout(self, t: float) -> None:
        """GUID_TIMEOUT: an attitude target becomes level at zero climb rate; a velocity/acceleration
        target becomes zero velocity (position targets are held for ever)."""
        if self.mode is not _OFFBOARD or self._guided_timed_out or self.setpoint_latch == "keep-last":
            return
        if t - self._last_setpoint_time <= float(self.params.value("GUID_TIMEOUT")):
            return
        self._guided_timed_out = True
        if self._offboard_kind == "attitude" and self._attitude_sp is not None:
            yaw = self._att_ref[2]
            self._attitude_sp = GuidedAttitude(0.0, 0.0, yaw, None, 0.5, 0.0)
            self._att_ref = [0.0, 0.0, yaw]
        elif self._offboard_kind == "trajectory" and self._trajectory_sp is not None:
            sp = self._trajectory_sp
            nan = float("nan")
            vel = [nan if math.isnan(sp.velocity_mps[i]) and math.isnan(sp.accel_mps2[i]) else 0.0
                   for i in range(3)]
            self._trajectory_sp = TrajectorySetpoint(sp.position_m, (vel[0], vel[1], vel[2]), (nan, nan, nan),
                                                     sp.yaw_rad, None)

    def _check_landed(self, t: float) -> bool:
        """LAND/RTL disarm once landed (the mode stays); otherwise landed for DISARM_DELAY s disarms."""
        if not self.landed:
            return False
        if self._landing:
            self._do_disarm("Landed: disarmed")
            self._switch(_HOLD)
            self._enter_hold_reference()
            return True
        if self.mode is _TAKEOFF:
            return False
        delay = float(self.params.value("DISARM_DELAY"))
        if delay > 0 and t - max(self._ground_since, self._armed_at) >= LANDED_DWELL_S + delay:
            self._do_disarm("Auto disarmed: landed")
            return True
        return False

    def _takeoff_speed_mps(self) -> float:
        return self._cm("WPNAV_SPEED_UP")

    def _move_accel_z_mps2(self) -> float:
        return self._cm("WPNAV_ACCEL_Z")

    def _land_speed_mps(self) -> float:
        if self.height_m > self._cm("LAND_ALT_LOW"):
            high = self._cm("LAND_SPEED_HIGH")
            return high if high > 0 else self._cm("WPNAV_SPEED_DN")
        return self._cm("LAND_SPEED")

    def _rtl_speed_mps(self) -> float:
        speed = self._cm("RTL_SPEED")
        return speed if speed > 0 else self._cm("WPNAV_SPEED")

    # ------------------------------------------------------------------ control
    def _control(self) -> tuple[float, float, float, float]:
        if (self.armed and self.mode is _OFFBOARD and self._offboard_kind == "trajectory"
                and self.landed):
            return ZERO_U               # GUIDED position/velocity targets do not take off
        return super()._control()

    def _attitude_control(self, sp: AttitudeSetpoint) -> tuple[float, float, float, float]:
        ref = self._attitude_reference(sp)
        s = self.model.state_tuple
        if not isinstance(sp, GuidedAttitude):
            u_z, u_phi, u_theta, u_psi = self.attitude_controller.control_floats(s, ref[0], ref[1], ref[2],
                                                                                 sp.thrust)
            return u_z * _angle_boost(math.cos(s[6]) * math.cos(s[7])), u_phi, u_theta, u_psi
        climb = sp.climb_rate_mps
        if self.model.on_ground and climb <= 0.0:
            self._climb_until = -math.inf
            return ZERO_U
        _, u_phi, u_theta, u_psi = self.attitude_controller.control_floats(s, ref[0], ref[1], ref[2], 0.0)
        return self._climb_u_z(climb, self._cm("WPNAV_ACCEL_Z")), u_phi, u_theta, u_psi


def _angle_boost(cos_tilt: float) -> float:
    """ArduPilot's throttle angle boost (AC_AttitudeControl_Multi::get_throttle_boosted): 1 / cos(tilt),
    cos limited to 0.1, faded to 0 as cos(tilt) goes below 0.1."""
    inverted = max(0.0, min(1.0, 10.0 * cos_tilt))
    return inverted / max(0.1, min(1.0, cos_tilt))
