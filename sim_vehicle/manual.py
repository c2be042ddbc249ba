"""Pilot stick input (MANUAL_CONTROL, RC_CHANNELS_OVERRIDE) and how each autopilot reads its throttle axis.

Only the vertical axis is modelled: roll, pitch and yaw sticks are read as centred (level attitude, heading
held). The throttle is latched (`Sticks`): the last value received is flown until the autopilot's
RC-loss timeout, whose failsafe the flavour applies (`Autopilot._check_stick_loss`).

Units: the PX4 stick is PX4's normalised throttle -1..1 (manual_control_setpoint.throttle); the ArduPilot
stick is the throttle channel's control_in 0..1000. Climb rates are m/s, up positive; thrust is 0..1.

PX4 (1.14/1.15, src/modules/mavlink/mavlink_receiver.cpp):
* handle_message_manual_control: throttle = z / 1000 * 2 - 1, so z is 0..1000 for throttle
  (`px4_stick_from_manual_z`).
* handle_message_rc_channels_override: the whole frame is republished as RC input; a channel sent as
  UINT16_MAX (any channel) or 0 (channels 9-18) is published as 0. There is no per-channel "release".
  The throttle channel (RC_MAP_THROTTLE) is read over the calibrated range RC_MIN..RC_MAX = 1000..2000 us
  (`px4_stick_from_pwm`; 0 is below the range: stick fully down).
* Stabilized/Manual/Acro thrust (mc_att_control_main.cpp throttle_curve): with MPC_THR_CURVE 0 the stick
  -1, 0, 1 is interpolated to MPC_MANTHR_MIN (0 when landed), MPC_THR_HOVER, MPC_THR_MAX; with 1, linearly
  from MPC_MANTHR_MIN to MPC_THR_MAX (`px4_stabilized_thrust`).
* Altitude/Position climb rate (FlightTaskManualAltitude::_scaleSticks, Sticks::getPositionExpo):
  expo_deadzone(stick, MPC_Z_MAN_EXPO, MPC_HOLD_DZ) scaled by MPC_Z_VEL_MAX_UP up, MPC_Z_VEL_MAX_DN down
  (`px4_climb_rate`); centre stick holds altitude.

ArduCopter (4.5, libraries/GCS_MAVLink/GCS_Common.cpp, ArduCopter/GCS_MAVLink_Copter.cpp, mode.cpp):
* handle_manual_control: only from SYSID_MYGCS and only with target == this system id; Copter's
  handle_manual_control_axes drops a message with z < 0 and overrides the throttle channel with
  RC3_MIN + (RC3_MAX - RC3_MIN) * z / 1000 (z = INT16_MAX releases the override), so control_in = z.
* handle_rc_channels_override: only from SYSID_MYGCS; channels 1-8: UINT16_MAX ignored, 0 releases the
  override; channels 9-18: 0 and UINT16_MAX ignored, UINT16_MAX - 1 releases. The throttle channel is
  RCMAP_THROTTLE; control_in = (pwm - RC3_MIN) * 1000 / (RC3_MAX - RC3_MIN), 0..1000
  (`ardupilot_control_in_from_pwm`, RC3_MIN/MAX at their defaults 1100/1900).
* Overrides expire after RC_OVERRIDE_TIME s; then the vehicle has no valid RC input: radio failsafe.
* Mode::get_pilot_desired_throttle (STABILIZE): mid stick (500) is 0.5, then an expo that puts
  MOT_THST_HOVER at mid stick (`ardupilot_pilot_throttle`).
* Mode::get_pilot_desired_climb_rate (ALT_HOLD, LOITER): THR_DZ deadband around mid stick, PILOT_SPEED_UP
  above, PILOT_SPEED_DN (0: PILOT_SPEED_UP) below, both cm/s; 0 when no RC input was ever seen
  (`ardupilot_climb_rate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF
PX4_RC_MIN_US, PX4_RC_MAX_US = 1000.0, 2000.0     # RCx_MIN / RCx_MAX after calibration (the default range)
AP_RC_MIN_US, AP_RC_MAX_US = 1100.0, 1900.0       # ArduPilot RCn_MIN / RCn_MAX defaults
AP_MID_STICK = 500.0                              # ArduPilot throttle control_in at mid stick


@dataclass
class Sticks:
    """The latched pilot throttle: `throttle` (flavour units, see the module docstring) received at
    `time_s` from `source` ("manual_control" | "rc_override"); None before the first or after a release.
    `ever_seen` stays True once any stick input arrived (ArduPilot's has_ever_seen_rc_input)."""

    throttle: float | None = None
    time_s: float = -math.inf
    source: str = ""
    ever_seen: bool = False

    def set(self, throttle: float, time_s: float, source: str) -> None:
        self.throttle = throttle
        self.time_s = time_s
        self.source = source
        self.ever_seen = True

    def release(self) -> None:
        """Drop the latched stick (an override released, or the loss failsafe ran)."""
        self.throttle = None
        self.time_s = -math.inf

    def live(self, now_s: float, timeout_s: float) -> bool:
        """True if a stick is latched and younger than `timeout_s` (a negative timeout never expires)."""
        return self.throttle is not None and (timeout_s < 0 or now_s - self.time_s <= timeout_s)


# ------------------------------------------------------------------------------------------------- PX4

def px4_stick_from_manual_z(z: int) -> float:
    """MANUAL_CONTROL.z (0..1000 for throttle) as PX4's throttle stick, -1..1 (constrained)."""
    return max(-1.0, min(1.0, z / 1000.0 * 2.0 - 1.0))


def px4_stick_from_pwm(pwm_us: float) -> float:
    """An RC throttle channel (us) as PX4's throttle stick, -1..1, over RC_MIN..RC_MAX."""
    span = PX4_RC_MAX_US - PX4_RC_MIN_US
    return max(-1.0, min(1.0, (pwm_us - PX4_RC_MIN_US) / span * 2.0 - 1.0))


def px4_stabilized_thrust(stick: float, hover: float, thr_min: float, thr_max: float, curve: int,
                          landed: bool) -> float:
    """Collective thrust 0..1 for a throttle stick -1..1 (mc_att_control throttle_curve)."""
    low = 0.0 if landed else thr_min
    if curve == 1:
        return low + (stick + 1.0) / 2.0 * (thr_max - low)
    if stick <= 0.0:
        return low + (stick + 1.0) * (hover - low)
    return hover + stick * (thr_max - hover)


def px4_climb_rate(stick: float, speed_up: float, speed_down: float, deadzone: float, expo: float) -> float:
    """Climb rate (m/s, up) for a throttle stick -1..1: math::expo_deadzone, then MPC_Z_VEL_MAX_UP/DN."""
    v = max(-1.0, min(1.0, stick))
    if abs(v) <= deadzone:
        return 0.0
    v = (v - math.copysign(deadzone, v)) / (1.0 - deadzone)
    v = (1.0 - expo) * v + expo * v * v * v
    return v * (speed_up if v > 0 else speed_down)


# ------------------------------------------------------------------------------------------- ArduPilot

def ardupilot_control_in_from_pwm(pwm_us: float) -> float:
    """A throttle channel (us) as ArduPilot's control_in, 0..1000 over RC3_MIN..RC3_MAX."""
    return max(0.0, min(1000.0, (pwm_us - AP_RC_MIN_US) * 1000.0 / (AP_RC_MAX_US - AP_RC_MIN_US)))


def ardupilot_pilot_throttle(control_in: float, hover: float) -> float:
    """Mode::get_pilot_desired_throttle: control_in 0..1000 to throttle 0..1, hover thrust at mid stick."""
    c = max(0.0, min(1000.0, control_in))
    if c < AP_MID_STICK:
        throttle_in = c * 0.5 / AP_MID_STICK
    else:
        throttle_in = 0.5 + (c - AP_MID_STICK) * 0.5 / (1000.0 - AP_MID_STICK)
    expo = max(-0.5, min(1.0, -(hover - 0.5) / 0.375))
    return throttle_in * (1.0 - expo) + expo * throttle_in ** 3


def ardupilot_climb_rate(control_in: float, speed_up_cms: float, speed_down_cms: float,
                         deadzone: float) -> float:
    """Mode::get_pilot_desired_climb_rate (m/s, up): THR_DZ deadband around mid stick, PILOT_SPEED_UP above,
    PILOT_SPEED_DN (0: PILOT_SPEED_UP) below."""
    c = max(0.0, min(1000.0, control_in))
    dz = max(0.0, min(400.0, deadzone))
    top, bottom = AP_MID_STICK + dz, AP_MID_STICK - dz
    down = speed_down_cms if speed_down_cms > 0 else speed_up_cms
    if c < bottom:
        return down * (c - bottom) / bottom / 100.0
    if c > top:
        return speed_up_cms * (c - top) / (1000.0 - top) / 100.0
    return 0.0
