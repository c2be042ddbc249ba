"""PX4-like autopilot of the simulated bicopter: mode machine, setpoint handling, controller wiring.

No sockets and no MAVLink encoding here: `mavlink_io` decodes messages and calls the methods below; this
module decides what the vehicle does. Everything is in SI units and NED: positions in metres relative to
home (z down, so height = -z), velocities in m/s, accelerations in m/s^2, angles in radians, normalised
thrust 0..1 (as in SET_ATTITUDE_TARGET: u_z = T * u_z_max).

Time is the simulation clock (`model.time_s`), which the real-time loop keeps in step with the wall clock.

Modes (PX4 names and custom_mode numbers, `custom_mode = main << 16 | sub << 24`):
  MANUAL (1), STABILIZED (7), ACRO (5): the throttle stick is collective thrust, attitude level
  (`sim_vehicle.manual`); entering them needs live stick input (PX4's mode requirement).
  ALTCTL (2), POSCTL (3): the throttle stick is a climb rate, centre (or no stick ever) holds altitude;
  POSCTL also holds the horizontal position, ALTCTL levels. Stick input lost for COM_RC_LOSS_T in these
  modes runs NAV_RCL_ACT (1 Hold, 2 Return, 3 Land, anything else Land).
  OFFBOARD (6), AUTO (4) with sub 2 TAKEOFF, 3 LOITER (HOLD), 4 MISSION (`sim_vehicle.mission`), 5 RTL,
  6 LAND.

Controllers: the paper's full-state LQR (`PositionLQR`) for every position mode and for offboard
position/velocity setpoints (a velocity-only axis integrates its position reference, kept within
VELOCITY_REF_WINDOW_M of the vehicle; a vertical acceleration setpoint adds feed-forward on u_z); in
takeoff, reposition and change altitude the height reference follows a trapezoidal velocity profile
(`HeightMove`: accelerate, cruise, brake into the target) with velocity and acceleration feed-forward, so
the vehicle arrives without overshoot (horizontal targets are steps, as before); the
`AttitudeController` for offboard attitude + thrust, for body-rate setpoints (integrated into the attitude
reference) and for acceleration-only setpoints (turned into the thrust vector that gives them).

RTL (PX4 navigator rtl.cpp computeReturnAltitude, rtl_direct.cpp): climbs to the return height if below it
(RTL_RETURN_ALT above home, limited near home by the RTL_CONE_ANG cone inside RTL_MIN_DIST, 2x the distance
inside NAV_ACC_RAD, never a descent), flies home at MPC_XY_CRUISE, descends to RTL_DESCEND_ALT, lands.

Where it differs from PX4 (all visible only in flight behaviour, not in the protocol): HOLD returns to the
point where it was entered (PX4 brakes and holds where it stops); RTL_LAND_DELAY is not modelled (its
default 0: land at once); takeoff climbs at MPC_TKO_SPEED straight up from where it is (param5/6 lat/lon are ignored),
accelerating and braking at MOVE_ACCEL_Z_MPS2 (PX4: jerk-limited at MPC_ACC_UP_MAX);
yaw in SET_POSITION_TARGET_* is absolute in every frame; there is no preflight auto-disarm
(COM_DISARM_PRFLT), only the one after landing (COM_DISARM_LAND; at once in LAND/RTL).

External setpoints (PX4 v1.12+ `src/modules/mavlink/mavlink_receiver.cpp`, read, not copied; see also
`gateway.vehicle.vertical_channel`): SET_ATTITUDE_TARGET builds a fresh setpoint per frame
(`handle_message_set_attitude_target`): type_mask bit 32 takes the thrust from thrust_body[2] (checked
before bit 64), else the scalar thrust, else (thrust ignored) thrust 0; a frame with neither the attitude
nor the roll and pitch rates used is not taken (no setpoint, not a keep-alive). SET_POSITION_TARGET_*
(`handle_message_set_position_target_local_ned` / `_global_int`): NaN in every ignored field; an axis
with no position, velocity or acceleration makes the setpoint invalid and the position controller's
failsafe (`mc_pos_control` `failsafe`) flies zero velocity on every axis; a frame with no position,
velocity or acceleration at all (yaw only) publishes no `offboard_control_mode`, so it does not refresh
the COM_OF_LOSS_T timer. `setpoint_latch = "keep-last"` (`sim-vehicle --setpoint-latch keep-last`) is a
vehicle that differs: whatever a frame leaves unspecified keeps its last value (thrust ignored keeps the
thrust; a frame with no vertical part keeps the vertical setpoint, or the whole attitude setpoint), and
it never times out (no COM_OF_LOSS_T / GUID_TIMEOUT).

The ArduCopter flavour (`sim_vehicle.ardupilot.ArduPilotAutopilot`) subclasses `Autopilot`: it reports its
own modes (`mode_name`, `custom_mode`, `base_mode`, `system_status`), brings its parameter table
(`_make_params`; `ParamTable` is the generic part) and overrides the mode-machine hooks
(`_check_setpoint_timeout`, `_check_landed`, `_takeoff_speed_mps`, `_land_speed_mps`, `_rtl_speed_mps`).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cached_property
from enum import Enum
from . import manual
from .integrator import INTEGRALS
from .lqr import AttitudeController, PositionLQR
from .manual import Sticks
from .mission import (CMD_NAV_TAKEOFF, MissionItem, MissionStep, STEP_LAND, STEP_SKIP, STEP_TAKEOFF,
                      resolve_step)
from .model import BicopterModel, SimConfig

EARTH_RADIUS_M = 6_378_137.0
FORCE_ARM_MAGIC = 21196                # MAV_CMD_COMPONENT_ARM_DISARM param2 that overrides checks
STREAM_LIVE_S = 0.5                    # OFFBOARD entry needs a setpoint received within this window
LANDED_DWELL_S = 0.3                   # on the ground this long before the land detector says "landed"
VELOCITY_REF_WINDOW_M = 0.5            # velocity control: integrated reference stays this close to the vehicle

# AUTO height moves (takeoff, reposition, change altitude): the height reference follows a trapezoidal
# velocity profile (accelerate, cruise, brake into the target) with velocity and acceleration feed-forward.
MOVE_ACCEL_Z_MPS2 = 1.0                # vertical acceleration/braking (PX4 flavour; ArduPilot: WPNAV_ACCEL_Z)
MOVE_SPEED_UP_MPS = 3.0                # reposition/change altitude climb speed (PX4 MPC_Z_V_AUTO_UP)
MOVE_SPEED_DOWN_MPS = 1.5              # reposition/change altitude descent speed (PX4 MPC_Z_V_AUTO_DN)
MIN_TILT_COS = 0.5                     # climb-rate control: tilt compensation limited to 60 degrees
ALT_ACCEPT_M = 0.8                     # mission/RTL waypoint reached vertically within this (PX4 NAV_MC_ALT_RAD)

# Plausibility limits: setpoints outside are counted and ignored (never integrated).
MAX_POSITION_M = 10_000.0
MAX_SPEED_MPS = 50.0
MAX_ACCEL_MPS2 = 50.0
MAX_RATE_RAD_S = 20.0
QUAT_NORM_TOLERANCE = 0.1

# SET_POSITION_TARGET_* type_mask bits (POSITION_TARGET_TYPEMASK)
PT_X, PT_Y, PT_Z = 1, 2, 4
PT_VX, PT_VY, PT_VZ = 8, 16, 32
PT_AX, PT_AY, PT_AZ = 64, 128, 256
PT_FORCE, PT_YAW, PT_YAW_RATE = 512, 1024, 2048
# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK)
AT_ROLL_RATE, AT_PITCH_RATE, AT_YAW_RATE = 1, 2, 4
AT_RATES = AT_ROLL_RATE | AT_PITCH_RATE | AT_YAW_RATE
AT_THRUST_BODY, AT_THRUST, AT_ATTITUDE = 32, 64, 128
# MAV_FRAME
FRAME_GLOBAL, FRAME_LOCAL_NED, FRAME_GLOBAL_RELATIVE_ALT = 0, 1, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 5, 6
FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 7, 8, 9
# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
ZERO_U = (0.0, 0.0, 0.0, 0.0)
SETPOINT_LATCHES = ("autopilot", "keep-last")   # what the vehicle does with what a frame leaves unspecified


class Mode(Enum):
    """Flight modes, valued by their PX4 (main, sub) custom mode."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    ACRO = (5, 0)
    STABILIZED = (7, 0)
    MISSION = (4, 4)
    OFFBOARD = (6, 0)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    RTL = (4, 5)
    LAND = (4, 6)

    @property
    def custom_mode(self) -> int:
        """PX4 custom_mode as sent in HEARTBEAT: main << 16 | sub << 24."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "Mode | None":
        """The mode for a PX4 (main, sub) pair, or None if the simulator does not fly it."""
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        return None


STICK_THRUST_MODES = frozenset({Mode.MANUAL, Mode.STABILIZED, Mode.ACRO})   # throttle stick = thrust
STICK_CLIMB_MODES = frozenset({Mode.ALTCTL, Mode.POSCTL})                   # throttle stick = climb rate
STICK_MODES = STICK_THRUST_MODES | STICK_CLIMB_MODES
HOLDING_MODES = STICK_CLIMB_MODES | {Mode.HOLD}                             # hold when the sticks are centred


class SetpointRejected(ValueError):
    """A setpoint that is malformed, non-finite or out of range; it is counted and ignored."""


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a vehicle command: accepted, or refused with a human-readable reason. A refusal is
    answered MAV_RESULT_DENIED, or FAILED if `failed` (ArduPilot's answer to most refusals), or
    UNSUPPORTED if `unsupported`."""

    accepted: bool
    reason: str = ""
    failed: bool = False
    unsupported: bool = False


ACCEPTED = CommandResult(True)


def _denied(reason: str) -> CommandResult:
    return CommandResult(False, reason)


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw, rad) of a unit quaternion (w, x, y, z), body to NED."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles (rad), body to NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@dataclass(frozen=True)
class Home:
    """Home position: the local NED origin. Flat-earth conversion, good to centimetres over kilometres."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def to_global(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """Local NED (m) to (lat deg, lon deg, altitude AMSL m)."""
        lat = self.lat_deg + math.degrees(x / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(y / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_amsl_m - z

    def to_local_xy(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) in degrees to local north, east (m)."""
        x = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        y = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return x, y


# ----------------------------------------------------------------------------------------------- params

MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 2, 4, 6, 9


@dataclass
class Param:
    """One autopilot parameter. `is_int` params are integers; `param_type` is their MAV_PARAM_TYPE
    (0: INT32 if `is_int`, else REAL32)."""

    name: str
    value: float | int
    is_int: bool
    minimum: float
    maximum: float
    read_only: bool = False
    description: str = ""
    param_type: int = 0

    @property
    def mav_type(self) -> int:
        """MAV_PARAM_TYPE as sent in PARAM_VALUE."""
        if self.param_type:
            return self.param_type
        return MAV_PARAM_TYPE_INT32 if self.is_int else MAV_PARAM_TYPE_REAL32


class ParamTable:
    """Parameters in a fixed order (PARAM_VALUE param_index), with validation on set.

    The wire encoding of integer parameters in the 4-byte float field is the subclass's: `decode` and
    `wire_bytes`. Values outside [minimum, maximum], non-finite ones and read-only parameters are refused
    (the value is then unchanged).
    """

    def __init__(self, specs: list[Param]) -> None:
        self._params: dict[str, Param] = {p.name: p for p in specs}
        self._order: list[str] = [p.name for p in specs]

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        """Parameter names in index order."""
        return list(self._order)

    def index_of(self, name: str) -> int:
        """param_index of `name` (KeyError if unknown)."""
        return self._order.index(name)

    def by_index(self, index: int) -> Param:
        """The parameter at param_index `index` (IndexError if out of range)."""
        if not 0 <= index < len(self._order):
            raise IndexError(index)
        return self._params[self._order[index]]

    def get(self, name: str) -> Param | None:
        """The parameter called `name`, or None."""
        return self._params.get(name)

    def value(self, name: str) -> float:
        """Current value of a known parameter."""
        return self._params[name].value

    def decode(self, p: Param, raw: bytes) -> float | int:
        """The value meant by the 4 raw bytes of PARAM_SET.param_value for `p`."""
        raise NotImplementedError

    def wire_bytes(self, p: Param) -> bytes:
        """The 4 bytes of PARAM_VALUE.param_value for `p`."""
        raise NotImplementedError

    def set_from_wire(self, name: str, raw: bytes) -> tuple[Param | None, str]:
        """Set `name` from the 4 raw bytes of PARAM_SET.param_value.

        Returns (param, error); param is None if unknown; error is "" when the value was stored, else why
        it was not (the value is then unchanged).
        """
        p = self._params.get(name)
        if p is None:
            return None, f"unknown parameter {name}"
        return p, self._store(p, self.decode(p, raw))

    def set_value(self, name: str, value: float) -> tuple[Param | None, str]:
        """Set `name` to the number `value` (integers rounded to the nearest), validated as on the wire."""
        p = self._params.get(name)
        if p is None:
            return None, f"unknown parameter {name}"
        if p.is_int and math.isfinite(value):
            value = int(round(value))
        return p, self._store(p, value)

    def _store(self, p: Param, value: float | int) -> str:
        if not math.isfinite(value):
            return f"{p.name}: value not finite"
        if p.read_only:
            return f"{p.name} is read-only"
        if not p.minimum <= value <= p.maximum:
            return f"{p.name}: {value:g} outside [{p.minimum:g}, {p.maximum:g}]"
        p.value = value
        return ""


class ParamStore(ParamTable):
    """PX4's parameters (INT32 params encoded bytewise in the float field, as PX4 does).

    Parameters that change the simulator's behaviour: MIS_TAKEOFF_ALT, COM_OF_LOSS_T, COM_DISARM_LAND,
    MPC_TKO_SPEED, MPC_LAND_SPEED, MPC_XY_CRUISE; stick input: COM_RC_IN_MODE (0 RC override only, 1
    MANUAL_CONTROL only, 2/3 both, 4 none), RC_MAP_THROTTLE, COM_RC_LOSS_T, NAV_RCL_ACT, MPC_THR_CURVE,
    MPC_MANTHR_MIN, MPC_THR_MAX, MPC_Z_VEL_MAX_UP/DN, MPC_HOLD_DZ, MPC_Z_MAN_EXPO, MPC_ACC_UP_MAX,
    MPC_ACC_DOWN_MAX; RTL: RTL_RETURN_ALT, RTL_DESCEND_ALT, RTL_CONE_ANG, RTL_MIN_DIST, NAV_ACC_RAD (also the
    mission acceptance radius). Defaults are PX4 1.14's. MPC_THR_HOVER is read-only: it reports the model's true
    hover thrust (u_hover / u_z_max). MAV_SYS_ID takes effect at the next start (as in PX4: reboot).
    The remaining INT32 ones exist because ground stations read them; they describe the simulator.
    """

    def __init__(self, hover_thrust: float, sysid: int) -> None:
        super().__init__([
            Param("MPC_THR_HOVER", hover_thrust, False, 0.0, 1.0, True, "hover thrust, normalised"),
            Param("MIS_TAKEOFF_ALT", 2.5, False, 0.0, 1000.0, False, "takeoff height above home, m"),
            Param("COM_OF_LOSS_T", 0.5, False, 0.0, 60.0, False, "offboard setpoint loss timeout, s"),
            Param("COM_DISARM_LAND", 2.0, False, 0.0, 20.0, False, "auto-disarm delay after landing, s"),
            Param("MPC_TKO_SPEED", 1.5, False, 0.1, 5.0, False, "takeoff climb speed, m/s"),
            Param("MPC_LAND_SPEED", 0.7, False, 0.1, 5.0, False, "landing descent speed, m/s"),
            Param("MPC_XY_CRUISE", 5.0, False, 0.1, 20.0, False, "RTL horizontal speed, m/s"),
            Param("MAV_SYS_ID", sysid, True, 1, 250, False, "MAVLink system id (applies at restart)"),
            Param("MAV_COMP_ID", 1, True, 1, 1, True, "MAVLink component id of the autopilot"),
            Param("MAV_TYPE", 2, True, 2, 2, True, "MAV_TYPE_QUADROTOR, as announced"),
            Param("COM_RC_IN_MODE", 3, True, 0, 4, False, "stick input: 0 RC, 1 MAVLink, 2/3 both, 4 none"),
            Param("RC_MAP_THROTTLE", 3, True, 1, 18, False, "RC channel of the throttle stick"),
            Param("COM_RC_LOSS_T", 0.5, False, 0.0, 35.0, False, "stick input loss timeout, s"),
            Param("NAV_DLL_ACT", 0, True, 0, 6, False, "data link loss action (0: disabled)"),
            Param("NAV_RCL_ACT", 2, True, 0, 6, False, "stick loss action: 1 Hold, 2 Return, 3 Land"),
            Param("MPC_THR_CURVE", 0, True, 0, 1, False, "stabilized thrust curve: 0 hover at mid, 1 linear"),
            Param("MPC_MANTHR_MIN", 0.08, False, 0.0, 1.0, False, "minimum stabilized thrust, normalised"),
            Param("MPC_THR_MAX", 1.0, False, 0.0, 1.0, False, "maximum thrust, normalised"),
            Param("MPC_Z_VEL_MAX_UP", 3.0, False, 0.5, 8.0, False, "stick climb rate at full up, m/s"),
            Param("MPC_Z_VEL_MAX_DN", 1.5, False, 0.5, 4.0, False, "stick descent rate at full down, m/s"),
            Param("MPC_HOLD_DZ", 0.1, False, 0.0, 1.0, False, "throttle stick deadzone, normalised"),
            Param("MPC_Z_MAN_EXPO", 0.6, False, 0.0, 1.0, False, "throttle stick expo"),
            Param("MPC_ACC_UP_MAX", 4.0, False, 2.0, 15.0, False, "stick climb acceleration limit, m/s^2"),
            Param("MPC_ACC_DOWN_MAX", 3.0, False, 2.0, 15.0, False, "stick descent acceleration limit, m/s^2"),
            Param("RTL_RETURN_ALT", 60.0, False, 0.0, 1000.0, False, "RTL return height above home, m"),
            Param("RTL_DESCEND_ALT", 30.0, False, 0.0, 500.0, False, "RTL height before landing, m"),
            Param("RTL_CONE_ANG", 45, True, 0, 90, False, "RTL cone half angle, deg (0: no cone)"),
            Param("RTL_MIN_DIST", 10.0, False, 0.5, 100.0, False, "RTL: cone applies within this distance, m"),
            Param("NAV_ACC_RAD", 10.0, False, 0.05, 200.0, False, "waypoint acceptance radius, m"),
            Param("COM_OBL_RC_ACT", 5, True, 0, 7, True, "offboard loss action: 5 Hold (what the sim does)"),
        ])

    def decode(self, p: Param, raw: bytes) -> float | int:
        """INT32 bytewise (the integer's bytes in the float's place), REAL32 as the float."""
        return struct.unpack("<i", raw)[0] if p.is_int else struct.unpack("<f", raw)[0]

    def wire_bytes(self, p: Param) -> bytes:
        """The 4 bytes of PARAM_VALUE.param_value for `p` (INT32 bytewise)."""
        return struct.pack("<i", int(p.value)) if p.is_int else struct.pack("<f", float(p.value))


# -------------------------------------------------------------------------------------------- setpoints

@dataclass(frozen=True)
class AttitudeSetpoint:
    """Resolved offboard attitude setpoint: absolute references, rates to integrate, thrust 0..1."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_rad_s: tuple[float, float, float] | None   # body rates integrated into the references, if given
    thrust: float


@dataclass(frozen=True)
class TrajectorySetpoint:
    """Resolved offboard trajectory setpoint in local NED; NaN in an axis means "not controlled"."""

    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    accel_mps2: tuple[float, float, float]
    yaw_rad: float | None
    yaw_rate_rad_s: float | None

    @cached_property
    def controlled(self) -> tuple[tuple[bool, ...], tuple[bool, ...], tuple[float, ...]]:
        """Per axis: position set, velocity set; the acceleration with NaN as 0 (m/s^2). Worked out once."""
        return (tuple(not math.isnan(v) for v in self.position_m), tuple(not math.isnan(v) for v in self.velocity_mps),
                tuple(0.0 if math.isnan(a) else a for a in self.accel_mps2))


def _check(value: float, limit: float, what: str) -> float:
    if not math.isfinite(value):
        raise SetpointRejected(f"{what} not finite")
    if abs(value) > limit:
        raise SetpointRejected(f"{what} out of range ({value:g})")
    return float(value)


def _has_vertical(sp: TrajectorySetpoint) -> bool:
    """The setpoint says something about the vertical axis (z, vz or az)."""
    return not (math.isnan(sp.position_m[2]) and math.isnan(sp.velocity_mps[2]) and math.isnan(sp.accel_mps2[2]))


def _rot_yaw(yaw: float, v: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


class HeightMove:
    """A vertical move of the height reference from `start_z` to `target_z` (NED, m) that stops exactly at
    the target: a trapezoidal velocity profile, accelerating from rest at `accel_mps2` up to `speed_mps`
    and braking at `accel_mps2` on the braking curve v = sqrt(2 a d) (d: distance left).

    `advance(dt)` steps it; `z`, `vz` and `az` are the reference and its velocity and acceleration
    feed-forwards (NED, down positive).
    """

    def __init__(self, start_z: float, target_z: float, speed_mps: float, accel_mps2: float) -> None:
        self.start_z = start_z
        self.target_z = target_z
        self.length = abs(target_z - start_z)
        self.sign = 1.0 if target_z >= start_z else -1.0
        self.speed = speed_mps
        self.accel_limit = accel_mps2
        self.s = 0.0                  # distance travelled, m
        self.v = 0.0                  # speed, m/s
        self.a = 0.0                  # acceleration in the last step, m/s^2
        self.done = self.length == 0.0

    def advance(self, dt: float) -> bool:
        """One step of `dt` s; True once the reference has arrived (at rest at the target)."""
        if self.done:
            self.a = 0.0
            return True
        left = self.length - self.s
        v_goal = min(self.speed, math.sqrt(2.0 * self.accel_limit * left))
        step = self.accel_limit * dt
        v_new = self.v + max(-step, min(step, v_goal - self.v))
        if self.s + v_new * dt >= self.length or (v_new <= step and left <= step * dt):
            self.s, self.v, self.a, self.done = self.length, 0.0, 0.0, True     # arrived (v_new ~ 0 here)
            return True
        self.a = (v_new - self.v) / dt
        self.v = v_new
        self.s += v_new * dt
        return False

    @property
    def z(self) -> float:
        return self.target_z if self.done else self.start_z + self.sign * self.s

    @property
    def vz(self) -> float:
        return self.sign * self.v

    @property
    def az(self) -> float:
        return self.sign * self.a


# --------------------------------------------------------------------------------------------- autopilot

MAV_AUTOPILOT_PX4 = 12
# MAV_MODE_FLAG bits of HEARTBEAT.base_mode
MODE_FLAG_CUSTOM, MODE_FLAG_AUTO, MODE_FLAG_GUIDED, MODE_FLAG_STABILIZE = 1, 4, 8, 16
MODE_FLAG_MANUAL_INPUT, MODE_FLAG_ARMED = 64, 128
# MAV_STATE
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4


class Autopilot:
    """The simulated vehicle: model, controllers and PX4-like mode machine. Call `step()` every dt.

    Messages for the ground station (STATUSTEXT) are queued in `statustexts` as (severity, text);
    severity is MAV_SEVERITY (3 error, 4 warning, 6 info).

    Class attributes describe the protocol differences of a flavour (`sim_vehicle.ardupilot` is the other):
    `flavour` (its --autopilot name), `mav_autopilot` (HEARTBEAT.autopilot), `takeoff_param7_relative` (NAV_TAKEOFF param7 is a height above
    home instead of AMSL), `reposition_in_command_long` (DO_REPOSITION accepted in COMMAND_LONG, not only
    COMMAND_INT), `mission_item0_is_home` (mission item 0 is the home position, as ArduPilot stores it).
    """

    flavour = "px4"
    mav_autopilot = MAV_AUTOPILOT_PX4
    takeoff_param7_relative = False
    reposition_in_command_long = True
    mission_item0_is_home = False

    def __init__(self, config: SimConfig, sysid: int = 1, dt: float = 0.001) -> None:
        self.config = config
        self.params_model = config.params
        self.dt = dt
        self.model = BicopterModel(config.params)
        self.position_controller = PositionLQR(config.params)
        self.attitude_controller = AttitudeController(config.params)
        self.home = Home(config.home_lat_deg, config.home_lon_deg, config.home_alt_amsl_m)
        self.hover_thrust = config.params.u_hover / config.params.u_z_max
        self._m_over_b = config.params.mass_kg / config.params.thrust_factor
        self.params: ParamTable = self._make_params(self.hover_thrust, sysid)
        self.mode = Mode.HOLD
        self.armed = False
        self.statustexts: list[tuple[int, str]] = []
        self.setpoints_accepted = 0
        self.setpoints_rejected = 0
        self.last_reject_reason = ""
        self._airborne_since_arm = False
        self._ground_since: float | None = 0.0
        self._last_setpoint_time = -math.inf
        self.setpoint_latch = "autopilot"        # or "keep-last" (module docstring)
        self._attitude_sp: AttitudeSetpoint | None = None
        self._trajectory_sp: TrajectorySetpoint | None = None
        self._offboard_kind: str | None = None   # "attitude" | "trajectory": the last received kind
        self._pos_ref = [0.0, 0.0, 0.0]
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = 0.0
        self._acc_ref = [0.0, 0.0, 0.0]          # acceleration feed-forward of an AUTO move, NED m/s^2
        self._att_ref = [0.0, 0.0, 0.0]
        self._takeoff_target_z = 0.0
        self._move: HeightMove | None = None
        self.sticks = Sticks()
        self._vz_shaped = 0.0                    # climb-rate control: shaped NED vertical velocity, m/s
        self._climb_until = -math.inf            # climb-rate control ran up to this time (s)
        self._k_z = float(self.position_controller.K[0, 2])
        self._k_vz = float(self.position_controller.K[0, 5])
        p = config.params
        self._kdrag = 0.5 * p.air_density_kgpm3 * p.ref_area_m2 * p.drag_coefficient / p.mass_kg
        self.vertical_integral = INTEGRALS[self.flavour](p.u_z_max, self._m_over_b, p.gravity_mps2,
                                                         self.hover_thrust, self._kdrag,
                                                         -self._k_z / self._m_over_b, -self._k_vz / self._m_over_b)
        self._goto_xy: tuple[float, float] | None = None   # horizontal target the reference flies to
        self._goto_speed = 0.0
        self._rtl_phase = ""                     # climb, return, descend, loiter, land, hold
        self._rtl_loiter_until = 0.0
        self.mission_items: list[MissionItem] = []
        self.mission_current = 0
        self.mission_reached: list[int] = []     # seqs reached, for MISSION_ITEM_REACHED (taken by mavlink_io)
        self._mission_step: MissionStep | None = None
        self._mission_hold_until = math.inf
        self._mission_done = False

    def _make_params(self, hover_thrust: float, sysid: int) -> ParamTable:
        return ParamStore(hover_thrust, sysid)

    # ------------------------------------------------------------------ state views
    @property
    def mode_name(self) -> str:
        """Name of the mode the vehicle reports (truth log, status line)."""
        return self.mode.name

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the reported mode."""
        return self.mode.custom_mode

    @property
    def base_mode(self) -> int:
        """HEARTBEAT.base_mode (MAV_MODE_FLAG bits), as PX4 fills it."""
        base = MODE_FLAG_CUSTOM | MODE_FLAG_STABILIZE | MODE_FLAG_GUIDED
        if self.mode.value[0] in (4, 6):
            base |= MODE_FLAG_AUTO
        if self.mode in STICK_MODES:
            base |= MODE_FLAG_MANUAL_INPUT
        if self.armed:
            base |= MODE_FLAG_ARMED
        return base

    @property
    def system_status(self) -> int:
        """HEARTBEAT.system_status (MAV_STATE): ACTIVE when armed, else STANDBY."""
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def decode_custom_mode(self, custom_mode: int) -> tuple[int, int]:
        """SET_MODE.custom_mode as the (param2, param3) of MAV_CMD_DO_SET_MODE: PX4 (main, sub)."""
        return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF

    @property
    def time_s(self) -> float:
        """Simulation time, s."""
        return self.model.time_s

    @property
    def state(self) -> tuple[float, ...]:
        """Model state as 12 floats: x y z vx vy vz roll pitch yaw p q r (NED, SI)."""
        return self.model.state_tuple

    @property
    def height_m(self) -> float:
        """Height above home, m (positive up)."""
        return -self.model.state_tuple[2]

    @property
    def landed(self) -> bool:
        """Land detector: on the ground for at least LANDED_DWELL_S."""
        return self._ground_since is not None and self.time_s - self._ground_since >= LANDED_DWELL_S

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.model.on_ground:
            return LANDED_ON_GROUND
        if self.armed and self.mode is Mode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.armed and self.mode is Mode.LAND:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def offboard_stream_live(self) -> bool:
        """True if a valid offboard setpoint arrived within the last STREAM_LIVE_S."""
        return self.time_s - self._last_setpoint_time <= STREAM_LIVE_S

    def _say(self, severity: int, text: str) -> None:
        self.statustexts.append((severity, text))

    # ------------------------------------------------------------------ commands
    def arm(self, force: bool = False) -> CommandResult:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM param1 = 1). Refused unless landed, or with `force`."""
        if self.armed:
            return ACCEPTED
        if not force and not self.model.on_ground:
            return self._refuse("Arming denied: vehicle not landed")
        self.armed = True
        self._airborne_since_arm = not self.model.on_ground
        if self.mode in HOLDING_MODES or self.mode in STICK_MODES:
            self._enter_hold_reference()
        self._say(6, "Armed")
        return ACCEPTED

    def disarm(self, force: bool = False) -> CommandResult:
        """Disarm (param1 = 0). Refused in the air unless `force` (then the motors stop: it falls)."""
        if not self.armed:
            return ACCEPTED
        if not force and not self.model.on_ground:
            return self._refuse("Disarming denied: vehicle not landed")
        self._do_disarm("Disarmed")
        return ACCEPTED

    def set_mode(self, main: int, sub: int) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with a PX4 custom mode (param2 main, param3 sub)."""
        mode = Mode.from_px4(main, sub)
        if mode is None:
            return self._refuse(f"Mode change denied: mode {main}/{sub} not supported")
        if mode is self.mode:
            return ACCEPTED
        if mode is Mode.OFFBOARD:
            if not self.offboard_stream_live():
                return self._refuse("Offboard denied: no setpoint stream")
            self._enter_offboard()
            return ACCEPTED
        if mode is Mode.TAKEOFF:
            return self.takeoff(float("nan"))
        if mode is Mode.LAND:
            return self.land()
        if mode is Mode.RTL:
            return self.return_to_launch()
        if mode is Mode.MISSION:
            return self.start_mission()
        if mode in STICK_THRUST_MODES and not self.sticks.live(self.time_s, self._stick_timeout_s()):
            return self._refuse(f"Mode change to {mode.name} denied: no manual control input")
        self._switch(mode)
        self._enter_hold_reference()
        return ACCEPTED

    def takeoff(self, alt_amsl_m: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF: climb to `alt_amsl_m` (NaN: MIS_TAKEOFF_ALT above home), then HOLD."""
        if not self.armed:
            return self._refuse("Takeoff denied: disarmed")
        if math.isnan(alt_amsl_m):
            height = float(self.params.value("MIS_TAKEOFF_ALT"))
        elif not math.isfinite(alt_amsl_m):
            return self._refuse("Takeoff denied: altitude not finite")
        else:
            height = alt_amsl_m - self.home.alt_amsl_m
        if not 0.0 < height <= 1000.0:
            return self._refuse(f"Takeoff denied: height {height:.1f} m above home out of range")
        s = self.model.state_tuple
        self._pos_ref = [s[0], s[1], min(s[2], 0.0)]
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = s[8]
        self._takeoff_target_z = -height
        self._switch(Mode.TAKEOFF)
        if self._pos_ref[2] > -height:
            self._start_height_move(-height, self._takeoff_speed_mps())
        self._say(6, f"Takeoff to {height:.1f} m")
        return ACCEPTED

    def land(self) -> CommandResult:
        """MAV_CMD_NAV_LAND / AUTO.LAND: descend at MPC_LAND_SPEED here, disarm on touchdown."""
        self._enter_hold_reference()
        self._switch(Mode.LAND)
        return ACCEPTED

    def return_to_launch(self) -> CommandResult:
        """AUTO.RTL: climb to `_rtl_return_height_m` if below it, fly home (`_rtl_speed_mps`), descend to
        `_rtl_descend_height_m`, wait `_rtl_loiter_s`, then land (or hold, if `_rtl_lands` says not)."""
        if not self.armed:
            return self._refuse("RTL denied: disarmed")
        self._enter_hold_reference()
        self._switch(Mode.RTL)
        target = self._rtl_return_height_m()
        if target > self.height_m + 0.05:
            self._start_height_move(-target, self._climb_speed_mps())
        self._rtl_phase = "climb"
        self._say(6, f"Return: at {max(target, self.height_m):.1f} m")
        return ACCEPTED

    def _rtl_return_height_m(self) -> float:
        """PX4 RTL::computeReturnAltitude (home is the destination): RTL_RETURN_ALT; with RTL_CONE_ANG > 0,
        inside NAV_ACC_RAD 2x the distance, inside RTL_MIN_DIST the cone, else at least 2 x NAV_ACC_RAD
        (capped at RTL_RETURN_ALT); never below the current height."""
        s = self.model.state_tuple
        dist = math.hypot(s[0], s[1])
        ret = float(self.params.value("RTL_RETURN_ALT"))
        cone = float(self.params.value("RTL_CONE_ANG"))
        acc = float(self.params.value("NAV_ACC_RAD"))
        height = ret
        if cone > 0:
            if dist <= acc:
                height = 2.0 * dist
            else:
                if dist <= float(self.params.value("RTL_MIN_DIST")):
                    height = min(dist / math.tan(math.radians(min(89.0, max(1.0, cone)))), height)
                height = min(max(height, 2.0 * acc), ret)
        return max(height, self.height_m)

    def _rtl_descend_height_m(self) -> float:
        """PX4: RTL_DESCEND_ALT above home (no climb if lower)."""
        return min(float(self.params.value("RTL_DESCEND_ALT")), self.height_m)

    def _rtl_loiter_s(self) -> float:
        """Wait at home before the final phase (PX4: RTL_LAND_DELAY, not modelled: 0)."""
        return 0.0

    def _rtl_lands(self) -> bool:
        """True if RTL ends with a landing (PX4: always)."""
        return True

    def _climb_speed_mps(self) -> float:
        """AUTO climb speed (PX4 MPC_Z_V_AUTO_UP)."""
        return MOVE_SPEED_UP_MPS

    def _descent_speed_mps(self) -> float:
        """AUTO descent speed (PX4 MPC_Z_V_AUTO_DN)."""
        return MOVE_SPEED_DOWN_MPS

    def hold(self) -> CommandResult:
        """AUTO.LOITER at the current position (MAV_CMD_NAV_LOITER_UNLIM, DO_SET_MODE HOLD)."""
        self._switch(Mode.HOLD)
        self._enter_hold_reference()
        return ACCEPTED

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, yaw_rad: float,
                   flags: int = 0) -> CommandResult:
        """MAV_CMD_DO_REPOSITION: HOLD at a new point; NaN fields keep the current value. `flags`
        (param2, MAV_DO_REPOSITION_FLAGS) are not used by PX4."""
        if not self.armed or self.model.on_ground:
            return self._refuse("Reposition denied: not flying")
        target = self._reposition_target(lat_deg, lon_deg, alt_amsl_m, yaw_rad)
        if isinstance(target, CommandResult):
            return target
        self._switch(Mode.HOLD)
        self._pos_ref = target
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = self.model.state_tuple[8] if math.isnan(yaw_rad) else float(yaw_rad)
        self._start_height_move(target[2])
        return ACCEPTED

    def _reposition_target(self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
                           yaw_rad: float) -> list[float] | CommandResult:
        """A DO_REPOSITION's local NED target: NaN fields keep the current position, lat/lon and AMSL
        altitude are taken relative to home; a refusal for an infinite value or a target too far out."""
        if any(math.isinf(v) for v in (lat_deg, lon_deg, alt_amsl_m, yaw_rad)):
            return self._refuse("Reposition denied: value not finite")
        s = self.model.state_tuple
        target = [s[0], s[1], s[2]]
        if not (math.isnan(lat_deg) or math.isnan(lon_deg)):
            target[0], target[1] = self.home.to_local_xy(lat_deg, lon_deg)
        if not math.isnan(alt_amsl_m):
            target[2] = self.home.alt_amsl_m - alt_amsl_m
        if any(abs(v) > MAX_POSITION_M for v in target):
            return self._refuse("Reposition denied: target too far")
        return target

    def change_altitude(self, altitude_m: float, frame: int) -> CommandResult:
        """MAV_CMD_DO_CHANGE_ALTITUDE (frame 0/5 AMSL, 1/3/6 relative to home) while holding."""
        if self.mode not in (Mode.HOLD, Mode.POSCTL) or not self.armed or self.model.on_ground:
            return self._refuse("Change altitude denied: not holding in flight")
        if not math.isfinite(altitude_m):
            return self._refuse("Change altitude denied: value not finite")
        if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
            z = self.home.alt_amsl_m - altitude_m
        elif frame in (FRAME_LOCAL_NED, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            z = -altitude_m
        else:
            return self._refuse(f"Change altitude denied: frame {frame} not supported")
        if abs(z) > MAX_POSITION_M:
            return self._refuse("Change altitude denied: out of range")
        self._start_height_move(z)
        return ACCEPTED

    def guided_change_altitude(self, alt_amsl_m: float, rate_mps: float) -> CommandResult:
        """MAV_CMD_GUIDED_CHANGE_ALTITUDE (43001, ArduPilot's dialect): PX4 does not take it."""
        return CommandResult(False, "GUIDED_CHANGE_ALTITUDE not supported", unsupported=True)

    def _refuse(self, reason: str) -> CommandResult:
        self._say(4, reason)
        return _denied(reason)

    def _fail(self, reason: str) -> CommandResult:
        self._say(4, reason)
        return CommandResult(False, reason, failed=True)

    # ------------------------------------------------------------------ setpoints
    def set_attitude_target(self, type_mask: int, q: tuple[float, float, float, float],
                            body_rates: tuple[float, float, float], thrust: float,
                            thrust_body_z: float | None = None) -> AttitudeSetpoint:
        """SET_ATTITUDE_TARGET. `q` is (w, x, y, z); `thrust_body_z` (normalised, NED, up is negative) is
        used instead of `thrust` when type_mask bit 32 is set and the field was present.

        Raises SetpointRejected (counted) for NaN/inf or out-of-range values; never integrated then.
        """
        try:
            sp = self._resolve_attitude(type_mask, q, body_rates, thrust, thrust_body_z)
        except SetpointRejected as exc:
            self._reject(exc)
            raise
        self._attitude_sp = sp
        if not self._accept("attitude") and self.mode is Mode.OFFBOARD and sp.rates_rad_s is None:
            self._att_ref = [sp.roll_rad, sp.pitch_rad, sp.yaw_rad]
        return sp

    def _resolve_attitude(self, type_mask: int, q: tuple[float, float, float, float],
                          body_rates: tuple[float, float, float], thrust: float,
                          thrust_body_z: float | None) -> AttitudeSetpoint:
        why = self._attitude_not_taken(type_mask)
        if why:
            raise SetpointRejected(why)
        previous = self._attitude_sp
        keep_last = self.setpoint_latch == "keep-last"
        if type_mask & AT_THRUST_BODY and thrust_body_z is not None and not (keep_last and type_mask & AT_THRUST):
            thrust_value = -_check(thrust_body_z, 1.0, "thrust_body[2]")
        elif not type_mask & AT_THRUST:
            thrust_value = _check(thrust, 1.0, "thrust")
        elif keep_last:
            thrust_value = previous.thrust if previous else self.hover_thrust
        else:
            thrust_value = 0.0          # PX4 1.12+: a fresh setpoint, thrust_body left zero
        if not 0.0 <= thrust_value <= 1.0:
            raise SetpointRejected(f"thrust {thrust_value:g} outside 0..1")
        if type_mask & AT_ATTITUDE:
            s = self.model.state_tuple
            roll, pitch, yaw = ((previous.roll_rad, previous.pitch_rad, previous.yaw_rad) if previous
                                else (s[6], s[7], s[8]))
        else:
            w, x, y, z = (_check(c, 1.0 + QUAT_NORM_TOLERANCE, "quaternion") for c in q)
            norm = math.sqrt(w * w + x * x + y * y + z * z)
            if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
                raise SetpointRejected(f"quaternion norm {norm:.3f} is not 1")
            roll, pitch, yaw = euler_from_quaternion(w / norm, x / norm, y / norm, z / norm)
        rates: tuple[float, float, float] | None = None
        if type_mask & AT_ATTITUDE:
            bits = (AT_ROLL_RATE, AT_PITCH_RATE, AT_YAW_RATE)
            given = [0.0 if type_mask & b else _check(r, MAX_RATE_RAD_S, "body rate")
                     for b, r in zip(bits, body_rates)]
            if any(not type_mask & b for b in bits):
                rates = (given[0], given[1], given[2])
        return AttitudeSetpoint(roll, pitch, yaw, rates, thrust_value)

    def _attitude_not_taken(self, type_mask: int) -> str:
        """Why the flavour ignores a SET_ATTITUDE_TARGET with `type_mask` ('' if it takes it). PX4 publishes
        nothing without the attitude or the roll and pitch rates."""
        if (self.setpoint_latch != "keep-last" and type_mask & AT_ATTITUDE
                and type_mask & (AT_ROLL_RATE | AT_PITCH_RATE)):
            return "neither attitude nor body rates used"
        return ""

    def set_position_target_local(self, frame: int, type_mask: int, position: tuple[float, float, float],
                                  velocity: tuple[float, float, float], accel: tuple[float, float, float],
                                  yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        """SET_POSITION_TARGET_LOCAL_NED. Frames: 1 LOCAL_NED; 7 LOCAL_OFFSET_NED (position relative to
        the vehicle); 8 BODY_NED (position absolute, velocity/acceleration rotated by the heading);
        9 BODY_OFFSET_NED (position offset, velocity and acceleration rotated by the heading).
        Raises SetpointRejected (counted)."""
        try:
            sp = self._resolve_local(frame, type_mask, position, velocity, accel, yaw, yaw_rate)
        except SetpointRejected as exc:
            self._reject(exc)
            raise
        return self._take_trajectory(sp, type_mask)

    def set_position_target_global(self, frame: int, type_mask: int, lat_int: int, lon_int: int, alt_m: float,
                                   velocity: tuple[float, float, float], accel: tuple[float, float, float],
                                   yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        """SET_POSITION_TARGET_GLOBAL_INT. lat/lon in degE7; alt AMSL (frames 0, 5) or relative to home
        (3, 6); terrain frames are refused. Velocity and acceleration are NED. Raises SetpointRejected."""
        try:
            if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
                z = self.home.alt_amsl_m - alt_m
            elif frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
                z = -alt_m
            else:
                raise SetpointRejected(f"frame {frame} not supported for global setpoints")
            if abs(lat_int) > 90e7 or abs(lon_int) > 180e7:
                raise SetpointRejected("lat/lon out of range")
            x, y = self.home.to_local_xy(lat_int * 1e-7, lon_int * 1e-7)
            sp = self._resolve_local(FRAME_LOCAL_NED, type_mask, (x, y, z), velocity, accel, yaw, yaw_rate)
        except SetpointRejected as exc:
            self._reject(exc)
            raise
        return self._take_trajectory(sp, type_mask)

    def _take_trajectory(self, sp: TrajectorySetpoint, type_mask: int) -> TrajectorySetpoint:
        """Take a resolved trajectory setpoint: as the flavour completes it (`_complete_trajectory`), or,
        keep-last, with the vertical part it leaves unspecified kept (an attitude setpoint kept whole)."""
        if self.setpoint_latch == "keep-last" and not _has_vertical(sp):
            if self._offboard_kind == "attitude" and self._attitude_sp is not None:
                self._accept("attitude")
                return sp
            previous = self._trajectory_sp
            if previous is not None:
                sp = TrajectorySetpoint(
                    (sp.position_m[0], sp.position_m[1], previous.position_m[2]),
                    (sp.velocity_mps[0], sp.velocity_mps[1], previous.velocity_mps[2]),
                    (sp.accel_mps2[0], sp.accel_mps2[1], previous.accel_mps2[2]), sp.yaw_rad, sp.yaw_rate_rad_s)
            self._accept_trajectory(sp)
            return sp
        sp, keep_alive = self._complete_trajectory(sp, type_mask)
        self._accept_trajectory(sp, keep_alive)
        return sp

    def _complete_trajectory(self, sp: TrajectorySetpoint, type_mask: int) -> tuple[TrajectorySetpoint, bool]:
        """PX4: an axis with no position, velocity or acceleration makes the setpoint invalid, and the
        position controller's failsafe flies zero velocity on every axis (yaw kept); a frame with none of
        them at all is no keep-alive. Returns (the setpoint flown, whether it refreshes COM_OF_LOSS_T)."""
        axes = [not (math.isnan(sp.position_m[i]) and math.isnan(sp.velocity_mps[i])
                     and math.isnan(sp.accel_mps2[i])) for i in range(3)]
        if all(axes):
            return sp, True
        nan = float("nan")
        failsafe = TrajectorySetpoint((nan, nan, nan), (0.0, 0.0, 0.0), (nan, nan, nan), sp.yaw_rad, sp.yaw_rate_rad_s)
        return failsafe, any(axes)

    def _resolve_local(self, frame: int, type_mask: int, position: tuple[float, float, float],
                       velocity: tuple[float, float, float], accel: tuple[float, float, float],
                       yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        if frame not in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            raise SetpointRejected(f"frame {frame} not supported")
        if type_mask & PT_FORCE and (~type_mask & (PT_AX | PT_AY | PT_AZ)):
            raise SetpointRejected("force setpoints are not supported")
        nan = float("nan")
        pos = [nan if type_mask & b else _check(v, MAX_POSITION_M, "position")
               for b, v in zip((PT_X, PT_Y, PT_Z), position)]
        vel = [nan if type_mask & b else _check(v, MAX_SPEED_MPS, "velocity")
               for b, v in zip((PT_VX, PT_VY, PT_VZ), velocity)]
        acc = [nan if type_mask & b else _check(v, MAX_ACCEL_MPS2, "acceleration")
               for b, v in zip((PT_AX, PT_AY, PT_AZ), accel)]
        yaw_sp = None if type_mask & PT_YAW else _check(yaw, 4 * math.pi, "yaw")
        yaw_rate_sp = None if type_mask & PT_YAW_RATE else _check(yaw_rate, MAX_RATE_RAD_S, "yaw rate")
        if all(math.isnan(v) for v in pos + vel + acc) and yaw_sp is None and yaw_rate_sp is None:
            raise SetpointRejected("type_mask ignores every field")
        s = self.model.state_tuple
        heading = s[8]
        if frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            vel = list(_rot_yaw(heading, (vel[0], vel[1], vel[2])))
            acc = list(_rot_yaw(heading, (acc[0], acc[1], acc[2])))
        if frame == FRAME_BODY_OFFSET_NED:
            pos = list(_rot_yaw(heading, (pos[0], pos[1], pos[2])))
        if frame in (FRAME_LOCAL_OFFSET_NED, FRAME_BODY_OFFSET_NED):
            pos = [p + s[i] for i, p in enumerate(pos)]
        if any(abs(p) > MAX_POSITION_M for p in pos if not math.isnan(p)):
            raise SetpointRejected("position out of range")
        return TrajectorySetpoint((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]),
                                  (acc[0], acc[1], acc[2]), yaw_sp, yaw_rate_sp)

    def _accept_trajectory(self, sp: TrajectorySetpoint, keep_alive: bool = True) -> None:
        previous = self._trajectory_sp
        self._trajectory_sp = sp
        if not self._accept("trajectory", keep_alive) and self.mode is Mode.OFFBOARD:
            self._load_trajectory_reference(sp, previous)

    def _accept(self, kind: str, keep_alive: bool = True) -> bool:
        """Count a valid setpoint of `kind` (a keep-alive refreshes the loss timer); True if it switched an
        active OFFBOARD to that kind (the references were then reloaded from it)."""
        self.setpoints_accepted += 1
        if keep_alive:
            self._last_setpoint_time = self.time_s
        switched = kind != self._offboard_kind
        self._offboard_kind = kind
        if switched and self.mode is Mode.OFFBOARD:
            self._load_offboard_reference()
            return True
        return False

    def _reject(self, exc: SetpointRejected) -> None:
        self.setpoints_rejected += 1
        self.last_reject_reason = str(exc)

    # ------------------------------------------------------------------ mode machine
    def _switch(self, mode: Mode) -> None:
        self.mode = mode
        self._cancel_move()
        self._goto_xy = None
        if mode is not Mode.MISSION:
            self._mission_step = None

    def _enter_hold_reference(self) -> None:
        self._cancel_move()
        s = self.model.state_tuple
        self._pos_ref = [s[0], s[1], s[2]]
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = s[8]

    # ------------------------------------------------------------------ AUTO height moves
    def _move_accel_z_mps2(self) -> float:
        return MOVE_ACCEL_Z_MPS2

    def _start_height_move(self, target_z: float, speed_mps: float | None = None) -> None:
        """Fly the height reference from the vehicle's height to `target_z` (NED) along a trapezoidal
        velocity profile (`HeightMove`), with velocity and acceleration feed-forward. Default speed:
        MOVE_SPEED_UP_MPS climbing, MOVE_SPEED_DOWN_MPS descending."""
        start_z = min(self.model.state_tuple[2], 0.0)
        if speed_mps is None:
            speed_mps = MOVE_SPEED_UP_MPS if target_z < start_z else MOVE_SPEED_DOWN_MPS
        self._move = HeightMove(start_z, target_z, speed_mps, self._move_accel_z_mps2())
        self._pos_ref[2] = start_z
        self._vel_ref[2] = 0.0
        self._acc_ref = [0.0, 0.0, 0.0]

    def _advance_move(self) -> None:
        move = self._move
        if move is None:
            return
        done = move.advance(self.dt)
        self._pos_ref[2] = move.z
        self._vel_ref[2] = move.vz
        self._acc_ref[2] = move.az
        if done:
            self._move = None

    def _cancel_move(self) -> None:
        self._move = None
        self._acc_ref = [0.0, 0.0, 0.0]

    def _enter_offboard(self) -> None:
        self._switch(Mode.OFFBOARD)
        self._load_offboard_reference()

    def _load_offboard_reference(self) -> None:
        s = self.model.state_tuple
        if self._offboard_kind == "attitude" and self._attitude_sp is not None:
            sp = self._attitude_sp
            self._att_ref = ([s[6], s[7], s[8]] if sp.rates_rad_s is not None
                             else [sp.roll_rad, sp.pitch_rad, sp.yaw_rad])
        elif self._trajectory_sp is not None:
            self._pos_ref = [s[0], s[1], s[2]]
            self._yaw_ref = s[8]
            self._load_trajectory_reference(self._trajectory_sp, None)

    def _load_trajectory_reference(self, sp: TrajectorySetpoint, previous: TrajectorySetpoint | None) -> None:
        s = self.model.state_tuple
        for i in range(3):
            if not math.isnan(sp.position_m[i]):
                self._pos_ref[i] = sp.position_m[i]
            elif not math.isnan(sp.velocity_mps[i]):
                was_velocity = (previous is not None and math.isnan(previous.position_m[i])
                                and not math.isnan(previous.velocity_mps[i]))
                if not was_velocity:         # velocity control starts from where the vehicle is
                    self._pos_ref[i] = s[i]
        if sp.yaw_rad is not None:
            self._yaw_ref = sp.yaw_rad

    def _do_disarm(self, text: str) -> None:
        self._cancel_move()
        self.armed = False
        self._airborne_since_arm = False
        self._say(6, text)

    def _update_mode_machine(self) -> None:
        t = self.time_s
        on_ground = self.model.on_ground
        if on_ground:
            if self._ground_since is None:
                self._ground_since = t
        else:
            self._ground_since = None
            if self.armed:
                self._airborne_since_arm = True
        self._check_setpoint_timeout(t)
        self._check_stick_loss(t)
        if not self.armed:
            return
        if self._check_landed(t):
            return
        self._advance_move()
        self._advance_goto()
        if self.mode is Mode.TAKEOFF:
            self._advance_takeoff()
        elif self.mode is Mode.LAND:
            self._land_step()
        elif self.mode is Mode.RTL:
            self._advance_rtl()
        elif self.mode is Mode.MISSION:
            self._advance_mission()

    def _land_step(self) -> None:
        """Descend the reference at the landing speed (LAND, and the last phase of RTL and NAV_LAND)."""
        speed = self._land_speed_mps()
        self._pos_ref[2] = min(self._pos_ref[2] + speed * self.dt, 1.0)
        self._vel_ref = [0.0, 0.0, speed]

    @property
    def _landing(self) -> bool:
        """True in a mode phase that ends on the ground (disarm when landed)."""
        return (self.mode in (Mode.LAND, Mode.RTL)
                or (self.mode is Mode.MISSION and self._mission_step is not None
                    and self._mission_step.kind == STEP_LAND))

    def _check_setpoint_timeout(self, t: float) -> None:
        """PX4: offboard setpoints older than COM_OF_LOSS_T switch OFFBOARD to HOLD (never with keep-last)."""
        if self.setpoint_latch == "keep-last":
            return
        if self.mode is Mode.OFFBOARD and t - self._last_setpoint_time > float(self.params.value("COM_OF_LOSS_T")):
            self._say(4, "Offboard setpoints lost: switching to Hold")
            self._switch(Mode.HOLD)
            self._enter_hold_reference()

    def _check_landed(self, t: float) -> bool:
        """Armed: the land detector's consequences. True if nothing else may run this step (landed after
        a flight). PX4: disarm at once in LAND/RTL, else after COM_DISARM_LAND."""
        if not (self.landed and self._airborne_since_arm):
            return False
        if self._landing:
            self._do_disarm("Landed: disarmed")
            self._switch(Mode.HOLD)
            self._enter_hold_reference()
        elif t - self._ground_since >= LANDED_DWELL_S + float(self.params.value("COM_DISARM_LAND")):
            self._do_disarm("Landed: auto-disarmed")
        return True

    def _takeoff_speed_mps(self) -> float:
        return float(self.params.value("MPC_TKO_SPEED"))

    def _land_speed_mps(self) -> float:
        return float(self.params.value("MPC_LAND_SPEED"))

    def _rtl_speed_mps(self) -> float:
        return float(self.params.value("MPC_XY_CRUISE"))

    def _advance_takeoff(self) -> None:
        target = self._takeoff_target_z
        s = self.model.state_tuple
        if self._move is None and abs(s[2] - target) < 0.1 and abs(s[5]) < 0.3:
            self._pos_ref[2] = target
            self._vel_ref = [0.0, 0.0, 0.0]
            self._say(6, "Takeoff complete: holding")
            self._switch(self._hold_mode_after_takeoff())

    def _hold_mode_after_takeoff(self) -> Mode:
        return Mode.HOLD

    # ------------------------------------------------------------------ pilot sticks (sim_vehicle.manual)
    def manual_control(self, z: int) -> bool:
        """MANUAL_CONTROL (already addressed to us): latch its throttle axis `z`. False if not taken
        (COM_RC_IN_MODE 0 or 4: MAVLink manual control off)."""
        if int(self.params.value("COM_RC_IN_MODE")) not in (1, 2, 3):
            return False
        self.sticks.set(manual.px4_stick_from_manual_z(z), self.time_s, "manual_control")
        return True

    def rc_override(self, channels: list[int], sender_sysid: int) -> bool:
        """RC_CHANNELS_OVERRIDE (18 channels, us): PX4 takes the whole frame as RC input (COM_RC_IN_MODE
        0, 2, 3); the RC_MAP_THROTTLE channel is the throttle, an ignored value (UINT16_MAX, or 0 on
        channels 9-18) arrives as 0 us."""
        if int(self.params.value("COM_RC_IN_MODE")) not in (0, 2, 3):
            return False
        ch = int(self.params.value("RC_MAP_THROTTLE"))
        value = channels[ch - 1]
        if value == manual.UINT16_MAX or (ch > 8 and value == 0):
            value = 0
        self.sticks.set(manual.px4_stick_from_pwm(value), self.time_s, "rc_override")
        return True

    def _stick_timeout_s(self) -> float:
        return float(self.params.value("COM_RC_LOSS_T"))

    def _stick_thrust(self) -> float:
        """Collective thrust 0..1 of the latched stick in a thrust mode (PX4 throttle_curve)."""
        stick = self.sticks.throttle if self.sticks.throttle is not None else -1.0
        p = self.params
        return manual.px4_stabilized_thrust(stick, self.hover_thrust, float(p.value("MPC_MANTHR_MIN")),
                                            float(p.value("MPC_THR_MAX")), int(p.value("MPC_THR_CURVE")),
                                            self.landed)

    def _stick_climb_rate(self) -> tuple[float, float]:
        """(climb rate m/s up, acceleration limit m/s^2) of the latched stick in an altitude mode; no stick
        is a centred stick."""
        if self.sticks.throttle is None:
            return 0.0, float(self.params.value("MPC_ACC_DOWN_MAX"))
        p = self.params
        climb = manual.px4_climb_rate(self.sticks.throttle, float(p.value("MPC_Z_VEL_MAX_UP")),
                                      float(p.value("MPC_Z_VEL_MAX_DN")), float(p.value("MPC_HOLD_DZ")),
                                      float(p.value("MPC_Z_MAN_EXPO")))
        return climb, float(p.value("MPC_ACC_UP_MAX" if climb > 0 else "MPC_ACC_DOWN_MAX"))

    def _check_stick_loss(self, t: float) -> None:
        """A latched stick older than the loss timeout is dropped; in a stick mode that runs the RC-loss
        failsafe (PX4 NAV_RCL_ACT: 1 Hold, 2 Return, 3 Land, else Land)."""
        if self.sticks.throttle is None or self.sticks.live(t, self._stick_timeout_s()):
            return
        self.sticks.release()
        if self.mode in STICK_MODES and self.armed:
            self._say(4, "Manual control lost: failsafe")
            self._stick_loss_failsafe()

    def _stick_loss_failsafe(self) -> None:
        action = int(self.params.value("NAV_RCL_ACT"))
        if action == 1:
            self.hold()
        elif action == 2:
            self.return_to_launch()
        else:
            self.land()

    # ------------------------------------------------------------------ AUTO goto (RTL, missions)
    def _goto(self, x: float, y: float, z: float, speed_mps: float) -> None:
        """Fly the references to (x, y, z) NED: horizontally at `speed_mps`, vertically as a HeightMove."""
        self._goto_xy = (x, y)
        self._goto_speed = speed_mps
        if abs(z - self._pos_ref[2]) > 0.05 or self._move is not None:
            up = z < self.model.state_tuple[2]
            self._start_height_move(z, self._climb_speed_mps() if up else self._descent_speed_mps())

    def _advance_goto(self) -> None:
        if self._goto_xy is None:
            return
        dx, dy = self._goto_xy[0] - self._pos_ref[0], self._goto_xy[1] - self._pos_ref[1]
        dist = math.hypot(dx, dy)
        speed = self._goto_speed
        step = speed * self.dt
        if dist > step:
            ux, uy = dx / dist, dy / dist
            self._pos_ref[0] += ux * step
            self._pos_ref[1] += uy * step
            self._vel_ref[0], self._vel_ref[1] = ux * speed, uy * speed
        else:
            self._pos_ref[0], self._pos_ref[1] = self._goto_xy
            self._vel_ref[0] = self._vel_ref[1] = 0.0

    def _goto_arrived(self, radius_m: float) -> bool:
        """The references are at the goto target and the vehicle within `radius_m` of it horizontally
        and ALT_ACCEPT_M vertically."""
        if self._move is not None or self._goto_xy is None:
            return False
        if (self._pos_ref[0], self._pos_ref[1]) != self._goto_xy:
            return False
        s = self.model.state_tuple
        return (math.hypot(s[0] - self._goto_xy[0], s[1] - self._goto_xy[1]) <= radius_m
                and abs(s[2] - self._pos_ref[2]) <= ALT_ACCEPT_M)

    def _advance_rtl(self) -> None:
        phase = self._rtl_phase
        if phase == "climb" and self._move is None:
            self._rtl_phase = "return"
            self._goto(0.0, 0.0, self._pos_ref[2], self._rtl_speed_mps())
        elif phase == "return" and self._goto_arrived(0.3):
            self._rtl_phase = "descend"
            target = self._rtl_descend_height_m()
            if target < self.height_m - 0.05:
                self._start_height_move(-target, self._descent_speed_mps())
        elif phase == "descend" and self._move is None:
            self._rtl_phase = "loiter"
            self._rtl_loiter_until = self.time_s + self._rtl_loiter_s()
        elif phase == "loiter" and self.time_s >= self._rtl_loiter_until:
            self._rtl_phase = "land" if self._rtl_lands() else "hold"
        elif phase == "land":
            self._land_step()

    # ------------------------------------------------------------------ missions (sim_vehicle.mission)
    def set_mission(self, items: list[MissionItem]) -> None:
        """A new mission was uploaded: its first item becomes current (restarted if flying one)."""
        self.mission_items = items
        self.mission_current = self._first_mission_item()
        self._mission_done = False
        if self.mode is Mode.MISSION:
            self._begin_mission_item()

    def _first_mission_item(self) -> int:
        return 0

    def set_mission_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: fly `seq` next (at once in mission mode). False if out of range."""
        if not 0 <= seq < len(self.mission_items):
            return False
        self.mission_current = seq
        self._mission_done = False
        if self.mode is Mode.MISSION and self.armed:
            self._begin_mission_item()
        return True

    def start_mission(self, first: float = math.nan) -> CommandResult:
        """AUTO.MISSION (DO_SET_MODE, MAV_CMD_MISSION_START with param1 the first item if finite). From
        the ground (armed) PX4 takes off to MIS_TAKEOFF_ALT first unless the item is a NAV_TAKEOFF."""
        if not self.mission_items:
            return self._refuse("Mission denied: no mission uploaded")
        if not self.armed:
            return self._refuse("Mission denied: arm first (PX4 would wait armed in AUTO.MISSION)")
        if math.isfinite(first) and 0 <= int(first) < len(self.mission_items):
            self.mission_current = int(first)
        if self._mission_done:
            self.mission_current = self._first_mission_item()
            self._mission_done = False
        self._enter_hold_reference()
        self._switch(Mode.MISSION)
        if self.armed:
            self._begin_mission_item()
        return ACCEPTED

    def mission_start(self, first: float, last: float) -> CommandResult:
        """MAV_CMD_MISSION_START (param1 first item; param2 last, not used): PX4 commander switches to
        AUTO.MISSION (denied without a mission)."""
        return self.start_mission(first)

    def _mission_takeoff_height_m(self) -> float | None:
        """Height of the takeoff inserted before a mission started on the ground (PX4: MIS_TAKEOFF_ALT)."""
        return float(self.params.value("MIS_TAKEOFF_ALT"))

    def _mission_cruise_mps(self) -> float:
        return float(self.params.value("MPC_XY_CRUISE"))

    def _mission_radius_m(self) -> float:
        return float(self.params.value("NAV_ACC_RAD"))

    def _begin_mission_item(self) -> None:
        if self.mission_current >= len(self.mission_items):
            self._mission_step = None
            self._mission_done = True
            return
        item = self.mission_items[self.mission_current]
        s = self.model.state_tuple
        step = resolve_step(item, self.home, (s[0], s[1], s[2]), self._mission_cruise_mps())
        height = self._mission_takeoff_height_m()
        if self.model.on_ground and step.kind not in (STEP_TAKEOFF, STEP_SKIP) and height is not None:
            step = MissionStep(STEP_TAKEOFF, s[0], s[1], -height)
            self._say(6, f"Mission: takeoff to {height:.1f} m first")
        else:
            self._say(6, f"Mission: item {self.mission_current}")
        self._mission_step = step
        self._mission_hold_until = math.inf
        if step.kind != STEP_SKIP and step.kind != STEP_LAND:
            self._pos_ref[2] = min(self._pos_ref[2], 0.0)
            self._goto(step.x, step.y, min(step.z, 0.0), self._mission_cruise_mps())
            if step.kind == STEP_TAKEOFF and self._move is not None and step.z < self._move.start_z:
                self._start_height_move(step.z, self._takeoff_speed_mps())
        elif step.kind == STEP_LAND:
            self._goto(step.x, step.y, self._pos_ref[2], self._mission_cruise_mps())

    def _advance_mission(self) -> None:
        step = self._mission_step
        if step is None:
            if not self._mission_done and self.mission_items:
                self._begin_mission_item()
            return
        if step.kind == STEP_LAND:
            if self._goto_arrived(self._mission_radius_m()):
                self._land_step()
            return
        if self._mission_hold_until == math.inf:
            if step.kind == STEP_SKIP or self._goto_arrived(self._mission_radius_m()):
                inserted = step.kind == STEP_TAKEOFF and self.mission_items[self.mission_current].command != CMD_NAV_TAKEOFF
                if inserted:
                    self._begin_mission_item()
                    return
                self.mission_reached.append(self.mission_items[self.mission_current].seq)
                self._mission_hold_until = self.time_s + step.hold_s
            return
        if self.time_s >= self._mission_hold_until:
            self.mission_current += 1
            self._begin_mission_item()

    # ------------------------------------------------------------------ control
    def _control(self) -> tuple[float, float, float, float]:
        if not self.armed:
            return ZERO_U
        if self.mode is Mode.OFFBOARD:
            if self._offboard_kind == "attitude" and self._attitude_sp is not None:
                return self._attitude_control(self._attitude_sp)
            if self._trajectory_sp is not None:
                return self._trajectory_control(self._trajectory_sp)
        if self.mode in STICK_THRUST_MODES:
            return self._stick_thrust_control()
        if self.mode in STICK_CLIMB_MODES:
            return self._stick_climb_control()
        climbing = self._move is not None and self._move.sign < 0
        if self.model.on_ground and self.mode is not Mode.TAKEOFF and not climbing:
            return ZERO_U               # idle on the ground (spun up, no lift)
        return self._position_control(self._acc_ref[2])

    def _stick_thrust_control(self) -> tuple[float, float, float, float]:
        """Thrust modes: level attitude, heading held, the stick's collective thrust."""
        thrust = self._stick_thrust()
        if self.model.on_ground and thrust <= self.hover_thrust:
            return ZERO_U
        return self._level_thrust_control(thrust)

    def _level_thrust_control(self, thrust: float) -> tuple[float, float, float, float]:
        return self.attitude_controller.control_floats(self.model.state_tuple, 0.0, 0.0, self._yaw_ref, thrust)

    def _stick_climb_control(self) -> tuple[float, float, float, float]:
        """Altitude modes: the stick's climb rate; POSCTL (LOITER) holds the horizontal position, ALTCTL
        (ALT_HOLD) levels."""
        climb, accel = self._stick_climb_rate()
        s = self.model.state_tuple
        if self.model.on_ground and climb <= 0.0:
            self._climb_until = -math.inf
            self._pos_ref[2] = min(s[2], 0.0)
            return ZERO_U
        u_z = self._climb_u_z(climb, accel)
        if self.mode is Mode.POSCTL:
            _, u_phi, u_theta, u_psi = self.position_controller.control_floats(
                s, [self._pos_ref[0], self._pos_ref[1], s[2]], self._yaw_ref, [0.0, 0.0, s[5]])
        else:
            _, u_phi, u_theta, u_psi = self.attitude_controller.control_floats(s, 0.0, 0.0, self._yaw_ref, 0.0)
        return u_z, u_phi, u_theta, u_psi

    def _climb_u_z(self, climb_mps: float, accel_mps2: float) -> float:
        """u_z flying climb rate `climb_mps` (up); (re)starting from the vehicle's height and speed."""
        s = self.model.state_tuple
        if self.time_s - self._climb_until > 1.5 * self.dt:
            self._pos_ref[2] = s[2]
            self._vz_shaped = s[5]
        self._climb_until = self.time_s
        return self._climb_rate_u_z(-climb_mps, accel_mps2)

    def _climb_rate_u_z(self, vz_target: float, accel_mps2: float) -> float:
        """u_z (rad^2/s^2) flying NED vertical velocity `vz_target` (m/s): the reference velocity slews at
        `accel_mps2`, the reference height integrates it (kept within VELOCITY_REF_WINDOW_M of the
        vehicle), the paper's LQR vertical gains close the loop around drag and acceleration
        feed-forward, divided by the tilt cosine."""
        s = self.model.state_tuple
        dt = self.dt
        step = accel_mps2 * dt
        dv = max(-step, min(step, vz_target - self._vz_shaped))
        self._vz_shaped += dv
        vz_ref = self._vz_shaped
        lo, hi = s[2] - VELOCITY_REF_WINDOW_M, s[2] + VELOCITY_REF_WINDOW_M
        self._pos_ref[2] = min(hi, max(lo, self._pos_ref[2] + vz_ref * dt))
        accel_up = self.params_model.gravity_mps2 - self._kdrag * abs(vz_ref) * vz_ref - dv / dt
        u = (self._m_over_b * accel_up - self._k_z * (s[2] - self._pos_ref[2]) - self._k_vz * (s[5] - vz_ref))
        u /= max(math.cos(s[6]) * math.cos(s[7]), MIN_TILT_COS)
        return u + self.vertical_integral.correction(u, s, self._pos_ref[2], vz_ref, dt, self.model.on_ground)

    def _position_control(self, accel_down_ff: float) -> tuple[float, float, float, float]:
        """The paper's LQR toward the position/velocity references, plus a vertical acceleration
        feed-forward (m/s^2, NED down) on u_z."""
        u_z, u_phi, u_theta, u_psi = self.position_controller.control_floats(
            self.model.state_tuple, self._pos_ref, self._yaw_ref, self._vel_ref)
        if accel_down_ff:
            u_z -= self._m_over_b * accel_down_ff
        u_z += self.vertical_integral.correction(u_z, self.model.state_tuple, self._pos_ref[2], self._vel_ref[2],
                                                 self.dt, self.model.on_ground)
        return u_z, u_phi, u_theta, u_psi

    def _attitude_reference(self, sp: AttitudeSetpoint) -> list[float]:
        """The attitude reference (roll, pitch, yaw, rad), advanced by the setpoint's body rates if any."""
        ref = self._att_ref
        if sp.rates_rad_s is not None:
            for i in range(3):
                ref[i] += sp.rates_rad_s[i] * self.dt
        return ref

    def _attitude_control(self, sp: AttitudeSetpoint) -> tuple[float, float, float, float]:
        ref = self._attitude_reference(sp)
        return self.attitude_controller.control_floats(self.model.state_tuple, ref[0], ref[1], ref[2], sp.thrust)

    def _trajectory_control(self, sp: TrajectorySetpoint) -> tuple[float, float, float, float]:
        s = self.model.state_tuple
        pos_set, vel_set, acc = sp.controlled
        if sp.yaw_rate_rad_s is not None and sp.yaw_rad is None:
            self._yaw_ref = wrap_pi(self._yaw_ref + sp.yaw_rate_rad_s * self.dt)
        if not any(pos_set) and not any(vel_set):
            return self._acceleration_control(acc)
        for i in range(3):
            if vel_set[i]:
                self._vel_ref[i] = sp.velocity_mps[i]
                if not pos_set[i]:
                    lo, hi = s[i] - VELOCITY_REF_WINDOW_M, s[i] + VELOCITY_REF_WINDOW_M
                    self._pos_ref[i] = min(hi, max(lo, self._pos_ref[i] + sp.velocity_mps[i] * self.dt))
            else:
                self._vel_ref[i] = 0.0
        return self._position_control(acc[2])

    def _acceleration_control(self, accel_ned: tuple[float, ...]) -> tuple[float, float, float, float]:
        """Acceleration-only setpoint: the thrust vector that gives it, flown by the attitude controller."""
        p = self.params_model
        # Body z axis (down) must point along g e3 - a; expressed in the heading frame.
        tx, ty, tz = -accel_ned[0], -accel_ned[1], p.gravity_mps2 - accel_ned[2]
        c, si = math.cos(self._yaw_ref), math.sin(self._yaw_ref)
        tx, ty = c * tx + si * ty, -si * tx + c * ty
        tz = max(tz, 0.1)
        norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        roll = math.asin(max(-1.0, min(1.0, -ty / norm)))
        pitch = math.atan2(tx, tz)
        thrust = min(1.0, self._m_over_b * norm / p.u_z_max)
        return self.attitude_controller.control_floats(self.model.state_tuple, roll, pitch, self._yaw_ref, thrust)

    def step(self) -> None:
        """Advance the mode machine, the controllers and the model by one step of `dt` seconds."""
        self._update_mode_machine()
        integral = self.vertical_integral
        integral.active = False
        u = self._control()
        if not integral.active:
            integral.reset()               # flown without the vertical position/velocity control
        self.model.step_floats(u[0], u[1], u[2], u[3], self.dt)
