"""The `manual` guard: the throttle axis of MANUAL_CONTROL (69) and RC_CHANNELS_OVERRIDE (70).

A stick frame is judged by what the vehicle makes of its throttle, which depends on the autopilot and on
the mode of the vehicle's last HEARTBEAT (PX4 `custom_mode = main << 16 | sub << 24`; ArduCopter's
custom_mode is its mode number):

==========================================  ==============  ================================================
autopilot, mode                             throttle is     judged
==========================================  ==============  ================================================
PX4 MANUAL (1), STABILIZED (7)              thrust          stick -> thrust by PX4's throttle curve, HOCBF
                                                            (`AltitudeFilter.filter`), thrust -> stick
PX4 ACRO (5)                                thrust          as STABILIZED, with thrust = n (mc_rate_control
                                                            reads (throttle + 1) / 2, no curve)
PX4 ALTCTL (2), POSCTL (3, every sub mode)  climb rate      first-order barrier (`ClimbRateMap.limit`) with
                                                            MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN
PX4 AUTO (4), OFFBOARD (6)                  climb rate      as ALTCTL: moving the sticks switches the vehicle
                                                            to POSCTL (COM_RC_OVERRIDE), where they are one
ArduCopter STABILIZE (0), ACRO (1)          thrust          stick -> throttle by get_pilot_desired_throttle
                                                            (mid stick = MOT_THST_HOVER, ACRO_THR_MID in ACRO
                                                            when set), HOCBF; STABILIZE judged level (angle
                                                            boost), ACRO with its tilt (no angle boost)
ArduCopter ALT_HOLD (2), LOITER (5),        climb rate      first-order barrier with PILOT_SPEED_UP /
CIRCLE (7), SPORT (13), POSHOLD (16)                        PILOT_SPEED_DN (0: PILOT_SPEED_UP)
ArduCopter AUTO (3), GUIDED (4), RTL (6),   not read        pass: the mode's vertical controller does not read
LAND (9), BRAKE (17), GUIDED_NOGPS (20),                    the pilot throttle (land_run_vertical_control,
SMART_RTL (21), AUTO_RTL (27)                               the GUIDED/AUTO position controller)
any other mode or autopilot, or no custom   unknown         deny while armed (fail closed)
mode flag, while armed
disarmed (HEARTBEAT base_mode)              -               pass: the frame cannot lift the vehicle
==========================================  ==============  ================================================

Stick units. The throttle is handled as a normalised stick n, 0 (down) .. 0.5 (centre) .. 1 (full):
* MANUAL_CONTROL.z: PX4 reads 0..1000 as throttle -1..1 (mavlink_receiver handle_message_manual_control),
  ArduCopter as control_in 0..1000 (handle_manual_control_axes: a z below 0 drops the whole frame, z =
  INT16_MAX releases the override); so n = z / 1000. Values outside 0..1000 (INT16_MAX on PX4, which
  would read as full throttle) are out of range.
* RC_CHANNELS_OVERRIDE: the throttle is channel RC_MAP_THROTTLE (PX4) / RCMAP_THROTTLE (ArduPilot), 1..18,
  read over its calibrated range RC<n>_MIN..RC<n>_MAX (clipped, as both autopilots do), so
  n = (pwm - min) / (max - min). ArduPilot ignores UINT16_MAX (and 0 on channels 9..18) and releases the
  channel on 0 (channels 1..8) / UINT16_MAX - 1 (9..18): the frame leaves the vehicle's latched throttle,
  which the guard judged when it arrived (or the radio's), so it passes. PX4 has no per-channel release: it
  publishes an ignored channel (UINT16_MAX, or 0) as 0, below RC_MIN, i.e. throttle fully down, which
  cannot climb: it passes. Other values outside 800..2200 us are out of range.
* Where the vehicle reads a climb rate, the linear map n -> (2n - 1) * speed is an upper bound of what it
  flies (PX4's deadzone and expo, ArduPilot's THR_DZ deadband only shrink it), so a stick limited on it
  climbs no faster than the barrier allows.
* Where it reads thrust: PX4 throttle_curve in MANUAL/STABILIZED (mc_att_control; MPC_THR_CURVE 0: stick
  -1, 0, 1 -> MPC_MANTHR_MIN, hover, MPC_THR_MAX piecewise linear; 1: linear MPC_MANTHR_MIN..MPC_THR_MAX),
  n itself in ACRO; ArduCopter throttle_in = n, then the expo that puts the hover throttle at mid stick.
  The curve's centre is the vehicle's (`ManualGuard._curve_hover`: its MPC_THR_HOVER / MOT_THST_HOVER, or
  the larger of that and the gateway's estimate where the vehicle may centre on its own learnt value); the
  thrust is judged against the filter's hover thrust (the online estimate once converged, which the
  vehicle's reported thrust teaches in the stick modes too: gateway.observer), the one the HOCBF models.

The limited value is written back into the same field (REWRITE, every other byte kept), rounded toward
the safe side (down when the ceiling lowered it, up when the floor raised it). Axes other than the throttle
and RC channels other than the throttle channel pass untouched. The vehicle parameters come from the
vehicle model; until read, the autopilot's defaults (`PX4_DEFAULTS`, `ARDUPILOT_DEFAULTS`) are used.

While armed, a frame is denied (dropped, counted, STATUSTEXT) when it cannot be judged: unknown autopilot or
mode, stale or non-finite state, a throttle value out of range, or a mapping that cannot be established
(the throttle channel unassigned, or remapped to a channel whose range the gateway does not read, or
curve parameters that make it non-monotonic).

Limitations (the gateway does not own this vertical channel yet):
* Both autopilots latch the last stick value until their stick-loss timeout (PX4 COM_RC_LOSS_T, ArduPilot
  RC_OVERRIDE_TIME). A value is judged when it arrives; the guard does not hold and re-judge it (the
  held-setpoint service re-sends as the gateway's own component, which ArduPilot refuses for sticks: it
  takes them only from SYSID_MYGCS). A client that stops streaming leaves the vehicle on the last
  judged value until that timeout, which near the boundary may carry it past the barrier's limit.
* A throttle judged as "not read" (ArduPilot GUIDED, AUTO, ...) stays latched when the vehicle later
  switches to a mode that reads it, until the next frame arrives and is judged.
* The linear climb-rate bound ignores the stick deadband, so in climb-rate modes the vehicle settles
  short of the boundary, where the limited demand falls inside the deadband (simulator, defaults: PX4
  ALTCTL 8.5 m, ArduCopter ALT_HOLD 8.4 m under a 9 m boundary).
* A throttle remapped to a channel other than 3 is denied (only RC3_MIN/RC3_MAX are read); RC<n>_TRIM
  is taken as mid range for PX4.
* With `latency_prediction` a thrust-mode stick is judged at the client's stick rate (the vehicle holds it
  until the next one; nothing re-judges it in between). The hover thrust it is judged against is learnt
  from the thrust the vehicle reports (ATTITUDE_TARGET); a vehicle that reports none (or PX4 in ACRO, whose
  attitude setpoint is not refreshed) teaches nothing from sticks, and a vehicle lighter than configured
  is then held well below the boundary (12 s of full stick in PX4 STABILIZED: 6.17 m under a 9 m
  boundary). ArduCopter's learnt MOT_THST_HOVER is read at connect only; the curve takes the larger of it
  and the estimate, which can hold a vehicle heavier than its parameter lower than needed.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from functools import partial
from typing import Callable

from gateway.guards.base import Guard, Inbound, Verdict
from gateway.guards.context import GuardContext
from gateway.guards.events import GuardEvent
from gateway.guards.prediction import AgeUnknown, LatencyPrediction
from gateway.mavlink import messages
from gateway.safety.altitude_filter import VerticalState
from gateway.vehicle.climb_rate import ClimbRateMap
from gateway.vehicle.hover import HOVER_PARAM_ARDUPILOT, HOVER_PARAM_PX4

THRUST = "thrust"
CLIMB_RATE = "climb_rate"
NOT_READ = "not read"

#: PX4 main mode -> how it reads the throttle stick (see the module docstring).
PX4_READING: dict[int, str] = {1: THRUST, 7: THRUST, 5: THRUST, 2: CLIMB_RATE, 3: CLIMB_RATE,
                               4: CLIMB_RATE, 6: CLIMB_RATE}
#: ArduCopter mode number -> how it reads the throttle stick.
ARDUPILOT_READING: dict[int, str] = {0: THRUST, 1: THRUST, 2: CLIMB_RATE, 5: CLIMB_RATE, 7: CLIMB_RATE,
                                     13: CLIMB_RATE, 16: CLIMB_RATE, 3: NOT_READ, 4: NOT_READ, 6: NOT_READ,
                                     9: NOT_READ, 17: NOT_READ, 20: NOT_READ, 21: NOT_READ, 27: NOT_READ}
ARDUPILOT_ACRO = 1
PX4_ACRO = 5

#: The autopilots' defaults of the parameters the guard reads (PX4 1.14, ArduCopter 4.5), used until read.
PX4_DEFAULTS: dict[str, float] = {"MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5, "MPC_THR_CURVE": 0.0,
                                  "MPC_MANTHR_MIN": 0.08, "MPC_THR_MAX": 1.0, "RC_MAP_THROTTLE": 3.0,
                                  "RC3_MIN": 1000.0, "RC3_MAX": 2000.0, "MPC_HOLD_DZ": 0.1,
                                  "MPC_Z_MAN_EXPO": 0.6}
ARDUPILOT_DEFAULTS: dict[str, float] = {"PILOT_SPEED_UP": 250.0, "PILOT_SPEED_DN": 0.0, "ACRO_THR_MID": 0.0,
                                        "RCMAP_THROTTLE": 3.0, "RC3_MIN": 1100.0, "RC3_MAX": 1900.0,
                                        "THR_DZ": 100.0}

Z_MAX = 1000                      # MANUAL_CONTROL.z at full throttle
INT16_MAX = 0x7FFF                # MANUAL_CONTROL: axis invalid (ArduPilot: release the override)
UINT16_MAX = 0xFFFF               # RC_CHANNELS_OVERRIDE: ignore this channel
PWM_MIN_US, PWM_MAX_US = 800, 2200   # the RC pulse range a throttle value must lie in
ARDUPILOT_EXPO_MIN, ARDUPILOT_EXPO_MAX = -0.5, 1.0
_BISECT_STEPS = 40
AP_MID_STICK = 0.5                # ArduCopter's throttle mid stick (control_in 500), normalised
AP_DZ_MAX = 400.0                 # ArduCopter constrains THR_DZ to 0..400 (control_in)
#: The stick climb's acceleration the latency-aware prediction assumes (m/s^2): PX4 MPC_ACC_UP_MAX's and
#: ArduCopter PILOT_ACCEL_Z's defaults (4 m/s^2, 250 cm/s^2); not read from the vehicle (see `_climb_map_ahead`).
PX4_STICK_ACCEL_MPS2 = 4.0
ARDUPILOT_STICK_ACCEL_MPS2 = 2.5
RELEASED = "released"             # `ManualGuard.latched`: the vehicle's throttle comes from where the gateway cannot see

_Z_OFFSET = messages.field_offset(messages.MANUAL_CONTROL, "z")
_INT16 = messages.field_struct(messages.MANUAL_CONTROL, "z")                    # int16
_UINT16 = messages.field_struct(messages.RC_CHANNELS_OVERRIDE, "chan1_raw")     # uint16, every channel


@dataclass(frozen=True, slots=True)
class Throttle:
    """The throttle field of one frame. source: for the event log ("MANUAL_CONTROL z", "RC_OVERRIDE ch3");
    raw: the field's value; offset, fmt: where and how it is stored in the payload; harmless: the value
    cannot raise the vehicle's throttle (ArduPilot release/ignore: the latched value stays; PX4 0 or
    UINT16_MAX: published as 0, throttle fully down); lo, hi: the field values of n = 0 and n = 1 (z
    0..1000, or the channel's calibrated PWM range)."""

    source: str
    field: str
    raw: int
    offset: int
    fmt: struct.Struct
    harmless: bool
    lo: float
    hi: float

    def in_range(self) -> bool:
        if self.fmt is _INT16:
            return 0 <= self.raw <= Z_MAX
        return PWM_MIN_US <= self.raw <= PWM_MAX_US

    @property
    def stick(self) -> float:
        """Normalised stick n, 0..1, clipped to the calibrated range as the autopilots do."""
        return min(max((self.raw - self.lo) / (self.hi - self.lo), 0.0), 1.0)

    def encode(self, n: float, nominal: float) -> int:
        """The field value for stick `n`, rounded toward the safe side of the change from `nominal`."""
        x = self.lo + n * (self.hi - self.lo)
        return int(math.floor(x + 1e-9) if n < nominal else math.ceil(x - 1e-9))

    def written(self, payload: bytes, value: int) -> bytes:
        buf = bytearray(payload)
        self.fmt.pack_into(buf, self.offset, value)
        return bytes(buf)


# --------------------------------------------------------------------------------- the autopilots' maps

def px4_thrust(n: float, hover: float, low: float, high: float, curve: int) -> float:
    """PX4 throttle_curve: normalised stick n (0..1) -> collective thrust 0..1."""
    s = 2.0 * n - 1.0
    if curve == 1:
        return low + n * (high - low)
    return low + (s + 1.0) * (hover - low) if s <= 0.0 else hover + s * (high - hover)


def px4_stick(thrust: float, hover: float, low: float, high: float, curve: int) -> float:
    """The inverse of `px4_thrust` (clipped to 0..1)."""
    if curve == 1:
        n = (thrust - low) / (high - low)
    elif thrust <= hover:
        n = (thrust - low) / (hover - low) / 2.0
    else:
        n = 0.5 + (thrust - hover) / (high - hover) / 2.0
    return min(max(n, 0.0), 1.0)


def ardupilot_thrust(n: float, mid: float) -> float:
    """Mode::get_pilot_desired_throttle: normalised stick n (throttle_in, 0..1) -> throttle 0..1 with the
    expo that puts `mid` (MOT_THST_HOVER, or ACRO_THR_MID) at mid stick."""
    expo = min(max(-(mid - 0.5) / 0.375, ARDUPILOT_EXPO_MIN), ARDUPILOT_EXPO_MAX)
    return n * (1.0 - expo) + expo * n ** 3


def ardupilot_stick(thrust: float, mid: float) -> float:
    """The inverse of `ardupilot_thrust` (monotonic on 0..1 for every expo it allows): the largest n whose
    throttle does not exceed `thrust`, found by bisection."""
    lo, hi = 0.0, 1.0
    if ardupilot_thrust(hi, mid) <= thrust:
        return hi
    for _ in range(_BISECT_STEPS):
        m = 0.5 * (lo + hi)
        lo, hi = (m, hi) if ardupilot_thrust(m, mid) <= thrust else (lo, m)
    return lo


def px4_climb_rate(n: float, up: float, down: float, deadzone: float, expo: float) -> float:
    """FlightTaskManualAltitude::_scaleSticks: normalised stick n (0..1) -> climb rate (m/s, up): the
    throttle -1..1, math::expo_deadzone(MPC_Z_MAN_EXPO, MPC_HOLD_DZ), times MPC_Z_VEL_MAX_UP / _DN."""
    s = min(max(2.0 * n - 1.0, -1.0), 1.0)
    if abs(s) <= deadzone:
        return 0.0
    x = (s - math.copysign(deadzone, s)) / (1.0 - deadzone)
    x = (1.0 - expo) * x + expo * x * x * x
    return x * (up if x > 0.0 else down)


def px4_climb_stick(rate: float, up: float, down: float, deadzone: float, expo: float) -> float:
    """The inverse of `px4_climb_rate` for a non-zero `rate` (clipped to the stick's range): the stick
    (0..1) whose climb rate is `rate`, through the deadzone and the expo (found by bisection: the expo is
    monotonic on -1..1 for every MPC_Z_MAN_EXPO in 0..1)."""
    y = min(max(rate / (up if rate > 0.0 else down), -1.0), 1.0)
    lo, hi = -1.0, 1.0
    for _ in range(_BISECT_STEPS):
        m = 0.5 * (lo + hi)
        lo, hi = (m, hi) if (1.0 - expo) * m + expo * m * m * m < y else (lo, m)
    x = 0.5 * (lo + hi)
    s = x * (1.0 - deadzone) + math.copysign(deadzone, x)
    return min(max(0.5 * (s + 1.0), 0.0), 1.0)


def ardupilot_climb_stick(rate: float, up: float, down: float, deadzone: float) -> float:
    """The inverse of Mode::get_pilot_desired_climb_rate for a non-zero `rate` (m/s, up): the stick (0..1,
    control_in / 1000) whose climb rate is `rate`, past the THR_DZ deadband (`deadzone`, normalised) around
    mid stick; clipped to the stick's range."""
    if rate > 0.0:
        top = AP_MID_STICK + deadzone
        n = top + rate / up * (1.0 - top)
    else:
        bottom = AP_MID_STICK - deadzone
        n = bottom + rate / down * bottom
    return min(max(n, 0.0), 1.0)


@dataclass(frozen=True, slots=True)
class StickMap:
    """How one vehicle in one mode reads the normalised throttle stick: `thrust(n)` and its inverse
    `stick(thrust)` in a thrust mode (judged level when `level`: an angle boost keeps the vertical part at
    the thrust), or `climb` in a climb-rate mode, with `climb_stick(rate)` the stick whose climb rate,
    through the vehicle's deadband and expo, is `rate` (the recovery beyond a boundary)."""

    reading: str
    thrust: Callable[[float], float] = lambda n: n
    stick: Callable[[float], float] = lambda t: t
    climb: ClimbRateMap | None = None
    level: bool = False
    climb_stick: Callable[[float], float] | None = None


class ManualGuard(Guard):
    """The `manual` guard (see the module docstring): the altitude filter (its hover thrust and
    configuration), the vehicle's state and its parameters (`ctx.model`).

    With `latency_prediction` (gateway.guards.prediction, shared with the attitude guard) a stick is judged
    against where the vehicle can be when it acts: the thrust path hands the filter the telemetry's age and
    the sticks in flight (`prediction`'s window, in thrust units: every stick forwarded in a mode that reads
    it as thrust; forgotten in any other mode, where the vehicle flies its own vertical controller), the
    climb-rate path judges the highest state the vehicle can reach over the horizon
    (`LatencyPrediction.climb_rate_judged`).

    The window's seed, before the first stick of a thrust mode: `latched`, the stick the vehicle latched
    last. Both autopilots fly the last stick they received in whatever mode they are switched to (PX4's
    manual_control_setpoint, ArduPilot's RC override, until their stick-loss timeout), so a vehicle switched
    into STABILIZED / ACRO (ArduCopter STABILIZE / ACRO) executes the thrust the new mode makes of that stick
    until the next stick acts: the seed is `thrust(latched)` under the new mode's map. The gateway knows
    that stick when it forwarded it, in any mode (a climb-rate mode's centre stick while the vehicle held its
    altitude, for example). Where it cannot know, it seeds nothing and the filter assumes any thrust within
    the limits may be acting (`PriorCommand.unknown`, the conservative case): no stick forwarded since start
    or since the vehicle was disarmed (a vehicle that flies a thrust mode before its first stick through the
    gateway flies on a radio the gateway does not see: both autopilots refuse STABILIZE/STABILIZED without
    stick input), and after an ArduPilot override release (the radio's throttle takes over). A radio that
    flies the vehicle beside the gateway's sticks (PX4 COM_RC_IN_MODE) bypasses the gateway altogether.
    """

    name = "manual"
    msgids = (messages.MANUAL_CONTROL, messages.RC_CHANNELS_OVERRIDE)
    vehicle_params = ("MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_THR_CURVE", "MPC_MANTHR_MIN", "MPC_THR_MAX",
                      "RC_MAP_THROTTLE", "RC3_MIN", "RC3_MAX", "PILOT_SPEED_UP", "PILOT_SPEED_DN", "ACRO_THR_MID",
                      "RCMAP_THROTTLE", "MPC_HOLD_DZ", "MPC_Z_MAN_EXPO", "THR_DZ", HOVER_PARAM_PX4,
                      HOVER_PARAM_ARDUPILOT)

    def __init__(self, ctx: GuardContext) -> None:
        self.filter = ctx.filter
        self.state = ctx.state
        self.model = ctx.model
        self.prediction = LatencyPrediction(ctx)
        self.latched: float | str | None = None     # the stick (0..1) last forwarded while armed, RELEASED, or None

    # ------------------------------------------------------------------ judging

    def judge(self, frame: Inbound) -> Verdict:
        hb = self.state.heartbeat
        if hb is not None and not hb.armed:
            self.latched = None                      # nothing flown: no seed after arming (module docstring)
            self.prediction.clear()
            return Verdict.pass_()
        label = "MANUAL_CONTROL" if frame.msgid == messages.MANUAL_CONTROL else "RC_OVERRIDE"
        if hb is None:
            return self._deny(frame, label, "throttle", math.nan, "no vehicle")
        ardupilot = hb.autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA
        if not ardupilot and hb.autopilot != messages.MAV_AUTOPILOT_PX4:
            return self._deny(frame, label, "throttle", math.nan, f"autopilot {hb.autopilot} unknown")
        reading = self._reading(hb.autopilot, hb.base_mode, hb.custom_mode)
        if reading is None:
            return self._deny(frame, label, "throttle", math.nan, f"mode {hb.custom_mode} unknown")
        throttle = self._throttle(frame, ardupilot)
        if reading == NOT_READ:
            self._passed_unread(frame.now, throttle, ardupilot)
            return Verdict.pass_()
        if isinstance(throttle, str):
            return self._deny(frame, label, "throttle", math.nan, throttle)
        if throttle.harmless:                    # ArduPilot: released to the radio; PX4: throttle down
            stick_map = self._stick_map(reading, ardupilot, hb.custom_mode)
            self._flown(frame.now, None if isinstance(stick_map, str) else stick_map, RELEASED if ardupilot else 0.0)
            return Verdict.pass_()
        if not throttle.in_range():
            return self._deny(frame, throttle.source, throttle.field, float(throttle.raw),
                              f"throttle {throttle.raw} out of range")
        stick_map = self._stick_map(reading, ardupilot, hb.custom_mode)
        if isinstance(stick_map, str):
            return self._deny(frame, throttle.source, throttle.field, float(throttle.raw), stick_map)
        vs = self.state.vertical_state(frame.now)
        if vs is None:
            return self._deny(frame, throttle.source, throttle.field, float(throttle.raw),
                              self.state.stale_reason(frame.now) or "stale state")
        nominal = throttle.stick
        try:
            limited, active, infeasible = self._limit(stick_map, vs, nominal, frame.now)
        except ValueError as e:                  # non-finite state, or the telemetry's age unknown
            reason = str(e) if isinstance(e, AgeUnknown) else "state not finite"
            return self._deny(frame, throttle.source, throttle.field, float(throttle.raw), reason)
        if not active:
            self._flown(frame.now, stick_map, nominal)
            return Verdict.pass_()
        value = throttle.encode(limited, nominal)
        if value == throttle.raw:
            self._flown(frame.now, stick_map, nominal)
            return Verdict.pass_()
        self._flown(frame.now, stick_map, replace(throttle, raw=value).stick)
        reason = "infeasible" if infeasible else ("ceiling" if limited < nominal else "floor")
        event = GuardEvent(frame.now, throttle.source, throttle.field, "limit", float(throttle.raw),
                           float(value), f"{stick_map.reading} {reason}",
                           f"{throttle.source} throttle limited {throttle.raw}->{value} ({reason})",
                           frame.reemitted)
        return Verdict.rewrite(throttle.written(frame.payload, value), event)

    def _flown(self, now: float, m: StickMap | None, stick: float | str) -> None:
        """The stick `stick` (0..1, or RELEASED) forwarded at `now`: latched, and remembered in the
        prediction's window as thrust while the mode reads it as thrust (`m`); the window is forgotten in
        any other mode and on a release (module docstring, class docstring)."""
        self.latched = stick
        if m is None or m.reading != THRUST or isinstance(stick, str):
            self.prediction.clear()
        else:
            self.prediction.record(now, m.thrust(stick), True)

    def _passed_unread(self, now: float, throttle: Throttle | str, ardupilot: bool) -> None:
        """A stick passed in a mode that does not read the throttle: the vehicle latches it all the same. A
        stick the gateway cannot read (out of range, or not decodable: `throttle` is the reason) leaves what
        the vehicle latched unknown, so nothing is seeded from it."""
        if isinstance(throttle, str) or not (throttle.harmless or throttle.in_range()):
            self.latched = None
            self.prediction.clear()
        elif throttle.harmless:
            self._flown(now, None, RELEASED if ardupilot else 0.0)
        else:
            self._flown(now, None, throttle.stick)                     # latched, not flown in this mode

    def _seed(self, m: StickMap, now: float) -> None:
        """Before the first stick of a thrust mode: the thrust the vehicle flies on its latched stick, when
        the gateway knows it (the class docstring)."""
        if self.prediction.empty and isinstance(self.latched, float):
            self.prediction.seed(now, m.thrust(self.latched))

    def _deny(self, frame: Inbound, source: str, field: str, nominal: float, reason: str) -> Verdict:
        return Verdict.deny(reason, GuardEvent(frame.now, source, field, "drop", nominal, math.nan, reason,
                                               f"{source.split(' ')[0]} dropped: {reason}", frame.reemitted))

    @staticmethod
    def _reading(autopilot: int, base_mode: int, custom_mode: int) -> str | None:
        """THRUST, CLIMB_RATE or NOT_READ for the vehicle's mode; None when the mode is not known."""
        if not base_mode & messages.dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        if autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return ARDUPILOT_READING.get(custom_mode)
        return PX4_READING.get((custom_mode >> 16) & 0xFF)

    def _param(self, name: str, ardupilot: bool) -> float:
        """The vehicle's value of `name`, or the autopilot's default while it is unknown or not finite."""
        value = self.model.values.get(name)
        if value is None or not math.isfinite(value):
            return (ARDUPILOT_DEFAULTS if ardupilot else PX4_DEFAULTS)[name]
        return value

    def _throttle(self, frame: Inbound, ardupilot: bool) -> Throttle | str:
        """The frame's throttle field, or why it cannot be located."""
        if frame.msgid == messages.MANUAL_CONTROL:
            z = _INT16.unpack_from(frame.payload, _Z_OFFSET)[0]
            harmless = ardupilot and (z < 0 or z == INT16_MAX)     # dropped whole / override released
            return Throttle("MANUAL_CONTROL z", "z", z, _Z_OFFSET, _INT16, harmless, 0.0, float(Z_MAX))
        channel = int(self._param("RCMAP_THROTTLE" if ardupilot else "RC_MAP_THROTTLE", ardupilot))
        if not 1 <= channel <= 18:
            return f"throttle channel {channel} unassigned"
        name = f"RC{channel}_MIN"
        if name not in (ARDUPILOT_DEFAULTS if ardupilot else PX4_DEFAULTS):
            return f"throttle channel {channel}: range not read"
        lo, hi = self._param(name, ardupilot), self._param(f"RC{channel}_MAX", ardupilot)
        if not lo < hi:
            return f"throttle channel {channel}: range {lo:g}..{hi:g}"
        field = f"chan{channel}_raw"
        offset = messages.field_offset(messages.RC_CHANNELS_OVERRIDE, field)
        pwm = _UINT16.unpack_from(frame.payload, offset)[0]
        if ardupilot:
            harmless = pwm == UINT16_MAX or (pwm == 0 if channel <= 8 else pwm == UINT16_MAX - 1)
        else:
            harmless = pwm in (0, UINT16_MAX)
        return Throttle(f"RC_OVERRIDE ch{channel}", field, pwm, offset, _UINT16, harmless, lo, hi)

    def _stick_map(self, reading: str, ardupilot: bool, custom_mode: int) -> StickMap | str:
        """How the vehicle reads the stick in this mode, or why that cannot be established."""
        if reading == CLIMB_RATE:
            if ardupilot:
                up = self._param("PILOT_SPEED_UP", ardupilot) / 100.0
                dn = self._param("PILOT_SPEED_DN", ardupilot) / 100.0 or up
                dz = min(max(self._param("THR_DZ", ardupilot), 0.0), AP_DZ_MAX) / 1000.0
                expo = 0.0
            else:
                up, dn = self._param("MPC_Z_VEL_MAX_UP", ardupilot), self._param("MPC_Z_VEL_MAX_DN", ardupilot)
                dz, expo = self._param("MPC_HOLD_DZ", ardupilot), self._param("MPC_Z_MAN_EXPO", ardupilot)
            if not (up > 0.0 and dn > 0.0):
                return f"stick climb rates {up:g}/{dn:g} m/s"
            if not (0.0 <= dz < (0.5 if ardupilot else 1.0) and 0.0 <= expo <= 1.0):
                return f"stick deadband {dz:g}, expo {expo:g}"
            inverse = (partial(ardupilot_climb_stick, up=up, down=dn, deadzone=dz) if ardupilot
                       else partial(px4_climb_stick, up=up, down=dn, deadzone=dz, expo=expo))
            return StickMap(CLIMB_RATE, climb=ClimbRateMap(up_mps=up, down_mps=dn), climb_stick=inverse)
        hover = self._curve_hover(ardupilot)
        if ardupilot:
            acro_mid = self._param("ACRO_THR_MID", ardupilot)
            mid = acro_mid if custom_mode == ARDUPILOT_ACRO and acro_mid > 0.0 else hover
            if not 0.0 < mid < 1.0:
                return f"mid-stick throttle {mid:g}"
            return StickMap(THRUST, lambda n: ardupilot_thrust(n, mid), lambda t: ardupilot_stick(t, mid),
                            level=custom_mode != ARDUPILOT_ACRO)
        if (custom_mode >> 16) & 0xFF == PX4_ACRO:
            return StickMap(THRUST)                           # thrust = n
        low, high = self._param("MPC_MANTHR_MIN", ardupilot), self._param("MPC_THR_MAX", ardupilot)
        curve = int(self._param("MPC_THR_CURVE", ardupilot))
        if not (0.0 <= low < high <= 1.0) or (curve != 1 and not low < hover < high):
            return f"throttle curve {low:g}/{hover:g}/{high:g}"
        return StickMap(THRUST, lambda n: px4_thrust(n, hover, low, high, curve),
                        lambda t: px4_stick(t, hover, low, high, curve))

    def _curve_hover(self, ardupilot: bool) -> float:
        """The hover thrust the vehicle's stick curve is centred on (module docstring, "Where it reads
        thrust"): PX4 MPC_THR_CURVE 2 centres on MPC_THR_HOVER; 0 on MPC_THR_HOVER before PX4 1.15 and on its
        hover thrust estimator's value after (StickToAttitudeSetpoint::throttleCurve), which the gateway's
        estimate stands for; ArduCopter on its MOT_THST_HOVER, which it learns in flight (MOT_HOVER_LEARN),
        as read at connect or as the gateway estimates it. Where two are possible, the larger: the curves
        give more thrust for a stick the higher their centre (PX4 piecewise linear; ArduCopter's expo falls
        as its mid rises), so the thrust judged is not below the one flown, and the stick written back not
        above the one the limit allows. Until the parameter is read, the filter's hover thrust alone."""
        estimated = self.filter.hover_thrust
        param = self.model.values.get(HOVER_PARAM_ARDUPILOT if ardupilot else HOVER_PARAM_PX4)
        if param is None or not (math.isfinite(param) and 0.0 < param < 1.0):
            return estimated
        if not ardupilot and int(self._param("MPC_THR_CURVE", ardupilot)) == 2:
            return param
        return max(param, estimated)

    def _climb_map_ahead(self, m: ClimbRateMap) -> ClimbRateMap:
        """The climb-rate map the latency-aware prediction carries a stick climb forward with: the vehicle's
        stick climb rates and its default stick acceleration limit (PX4_STICK_ACCEL_MPS2,
        ARDUPILOT_STICK_ACCEL_MPS2; a vehicle configured to accelerate harder is not covered)."""
        hb = self.state.heartbeat
        ardupilot = hb is not None and hb.autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA
        return replace(m, accel_mps2=ARDUPILOT_STICK_ACCEL_MPS2 if ardupilot else PX4_STICK_ACCEL_MPS2)

    def _limit(self, m: StickMap, vs: VerticalState, n: float, now: float) -> tuple[float, bool, bool]:
        """(limited stick, changed, infeasible) for stick `n` at `vs` at `now`, latency-aware with
        `latency_prediction` (the class docstring); ValueError on non-finite state, AgeUnknown while the
        telemetry's age is not known."""
        if m.climb is not None:
            climb = -vs.vz_mps                     # as reported: the vehicle's own tracking error below
            vs = self.prediction.climb_rate_judged(vs, now, self._climb_map_ahead(m.climb))
            lo, hi, _ = m.climb.climb_limits(self.filter, vs)
            # the allowed rate less what the vehicle climbs beyond it, or beyond a hold past the boundary
            # (its own tracking error: a hold that drifts up in an updraft its integrator has not learnt);
            # when that asks the vehicle to move back, the stick that flies it through the deadband and
            # expo (the linear map's stick would fall inside the deadband and only hold, and the vehicle
            # would go on drifting)
            down = hi - max(0.0, climb - max(hi, 0.0))
            up = lo + max(0.0, min(lo, 0.0) - climb)
            if m.climb_stick is not None and (down < 0.0 or up > 0.0):
                rate = down if down < 0.0 else up
                target = m.climb_stick(rate)
                if (n > target) if down < 0.0 else (n < target):
                    return target, True, not -m.climb.down_mps <= rate <= m.climb.up_mps
                return n, False, False
            c = m.climb.limit(self.filter, vs, n)
            return c.value, c.active, c.infeasible
        if m.level:
            vs = VerticalState(vs.z_m, vs.vz_mps, 0.0, 0.0, vs.airborne, vs.landing, vs.accel_extra_mps2)
        self._seed(m, now)
        result = self.filter.filter(vs, m.thrust(n), *self.prediction.horizon(now))
        if not result.active:
            return n, False, False
        return m.stick(result.value), True, result.infeasible
