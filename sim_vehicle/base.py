"""Definitions every part of the simulated autopilot shares: limits and MAVLink bit values, the PX4
modes (`Mode`), the outcome of a command (`CommandResult`), angles, the home position, and `AutopilotCore`
(time, state views and the STATUSTEXT queue every component of `sim_vehicle.autopilot.Autopilot` reads).

Units: SI, NED (z down; height = -z), radians; normalised thrust 0..1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from .model import BicopterModel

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
PT_X = mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
PT_Y = mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
PT_Z = mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
PT_VX = mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
PT_VY = mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
PT_VZ = mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
PT_AX = mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
PT_AY = mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
PT_AZ = mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
PT_FORCE = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
PT_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
PT_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK)
AT_ROLL_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
AT_PITCH_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
AT_YAW_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
AT_RATES = AT_ROLL_RATE | AT_PITCH_RATE | AT_YAW_RATE
AT_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
AT_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
AT_THRUST_BODY = 32        # ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET: newer than pymavlink 2.4.50's dialect
# MAV_FRAME
FRAME_GLOBAL, FRAME_LOCAL_NED = mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_LOCAL_NED
FRAME_GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
FRAME_LOCAL_OFFSET_NED = mavlink.MAV_FRAME_LOCAL_OFFSET_NED
FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED
# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR = mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF, LANDED_LANDING = mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_LANDING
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


MAV_AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4
# MAV_MODE_FLAG bits of HEARTBEAT.base_mode
MODE_FLAG_CUSTOM, MODE_FLAG_AUTO = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavlink.MAV_MODE_FLAG_AUTO_ENABLED
MODE_FLAG_GUIDED, MODE_FLAG_STABILIZE = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED, mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
MODE_FLAG_MANUAL_INPUT, MODE_FLAG_ARMED = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, mavlink.MAV_MODE_FLAG_SAFETY_ARMED
# MAV_STATE
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = mavlink.MAV_STATE_STANDBY, mavlink.MAV_STATE_ACTIVE


class AutopilotCore:
    """What every component of the autopilot reads: the plant's model (`model`, read, not owned: the loop
    steps it), the step `dt`, the time and state views, and the STATUSTEXT queue (`statustexts`)."""

    model: BicopterModel
    dt: float
    statustexts: list[tuple[int, str]]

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

    def _say(self, severity: int, text: str) -> None:
        self.statustexts.append((severity, text))

    def _refuse(self, reason: str) -> CommandResult:
        self._say(4, reason)
        return _denied(reason)

    def _fail(self, reason: str) -> CommandResult:
        self._say(4, reason)
        return CommandResult(False, reason, failed=True)
