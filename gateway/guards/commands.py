"""Altitude-bearing commands: COMMAND_LONG (76) / COMMAND_INT (75), and PARAM_SET (23) of the takeoff height.

Payloads (MAVLink wire order):

    COMMAND_LONG: param1..7 float @0..24 | command u16 @28 | target_system @30 | target_component @31 | confirmation @32
    COMMAND_INT:  param1..4 float @0..12 | x, y i32 @16, @20 | z float @24 | command u16 @28 | target_system @30 |
                  target_component @31 | frame @32 | current @33 | autocontinue @34
    PARAM_SET:    param_value float @0 | target_system @4 | target_component @5 | param_id char[16] @6 | param_type @22

Judged (only when addressed to the vehicle's autopilot or broadcast; everything else passes untouched):

* MAV_CMD_NAV_TAKEOFF (22), altitude in param7 (COMMAND_INT: z). NaN means the vehicle's own takeoff
  height parameter (PX4 MIS_TAKEOFF_ALT, m; ArduPilot PILOT_TKOFF_ALT, cm), which the gateway learns from
  the vehicle's PARAM_VALUE traffic and asks for (PARAM_REQUEST_READ) when the vehicle appears. If that
  height is outside the band, `clamp` writes the clamped height into param7 explicitly.
* MAV_CMD_DO_REPOSITION (192), param7 / z (NaN: keep the altitude, passes).
* MAV_CMD_DO_CHANGE_ALTITUDE (186), param1 with its frame in param2 (NaN: passes).
* MAV_CMD_DO_SET_MODE (176) to PX4 AUTO.TAKEOFF (main 4, sub 2): climbs to MIS_TAKEOFF_ALT, which a mode
  change cannot clamp: refused while that height is unknown or outside the band.
* MAV_CMD_NAV_LAND (21) and disarm (400 with param1 0) always pass.

Altitude frames (heights above home; the band is `guard_common.height_band`, the safe band shrunk by
position_margin): COMMAND_LONG param7 is AMSL for PX4 (and the simulator); ArduPilot reads NAV_TAKEOFF
param7 as the height above home, and DO_REPOSITION in a COMMAND_LONG is kept safe both as AMSL and as a
height. COMMAND_INT follows its frame: 0/5 AMSL, 3/6 relative to home; terrain frames 10/11 and others
are refused. DO_CHANGE_ALTITUDE follows param2 (0/5 AMSL, 1/3/6 height above home, as the simulator
does); PX4 reads param1 as AMSL whatever param2 says, so for PX4 the value is kept safe under that
reading too. AMSL needs home (HOME_POSITION, else GLOBAL_POSITION_INT).

`commands: clamp` moves the altitude into the band in place (the payload's other bytes kept); `commands:
deny` (and, in both modes, a command that cannot be judged: NaN/inf where a number is needed, home or
takeoff height unknown, an unsupported frame) is not forwarded: the client gets COMMAND_ACK
MAV_RESULT_DENIED, addressed to it (target_system/component = its sysid/compid) and sent in the name of
the component the command was for (clients such as MAVSDK accept an ack only from the command's target),
plus a STATUSTEXT from the gateway saying why.

PARAM_SET of a takeoff height to the vehicle: clamped like a takeoff altitude (`clamp`); under `deny` it is
not forwarded and the gateway asks the vehicle for the parameter, so the client sees the unchanged value
(the PARAM protocol has no refusal). Only REAL32 values are understood; others are refused.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from gateway.mavlink import frames
from gateway.guards.readings import (AMSL_FRAMES, FRAME_GLOBAL_RELATIVE_ALT, FRAME_LOCAL_NED, RELATIVE_FRAMES,
                                  TERRAIN_FRAMES, GuardEvent, GuardReporter, Reading, ReplyIdentity,
                                  allowed_interval, clamp, height_band, home_amsl, is_ardupilot, position_band,
                                  put_float, targets_vehicle)
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.state import VehicleState

MSG_PARAM_REQUEST_READ = 20
MSG_PARAM_VALUE = 22
MSG_PARAM_SET = 23
MSG_COMMAND_INT = 75
MSG_COMMAND_LONG = 76
MSG_COMMAND_ACK = 77

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_ALTITUDE = 186
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_RESULT_DENIED = 2
MAV_PARAM_TYPE_REAL32 = 9
PX4_MAIN_AUTO, PX4_SUB_TAKEOFF = 4, 2

COMMAND_NAMES = {MAV_CMD_NAV_TAKEOFF: "NAV_TAKEOFF", MAV_CMD_DO_REPOSITION: "DO_REPOSITION",
                 MAV_CMD_DO_CHANGE_ALTITUDE: "DO_CHANGE_ALTITUDE", MAV_CMD_DO_SET_MODE: "DO_SET_MODE"}
SHORT_NAMES = {MAV_CMD_NAV_TAKEOFF: "takeoff", MAV_CMD_DO_REPOSITION: "reposition",
               MAV_CMD_DO_CHANGE_ALTITUDE: "change alt", MAV_CMD_DO_SET_MODE: "mode"}
#: Takeoff height parameters and their unit in metres.
TAKEOFF_PARAMS = {"MIS_TAKEOFF_ALT": 1.0, "PILOT_TKOFF_ALT": 0.01}
PARAM_REQUEST_INTERVAL_S = 1.0
PARAM_REQUEST_ATTEMPTS = 5
ALT_OFFSET = 24              # COMMAND_LONG param7, COMMAND_INT z
PARAM1_OFFSET = 0

_LONG = struct.Struct("<7fHBBB")
_INT = struct.Struct("<4fiifHBBBBB")
_ACK = struct.Struct("<HBBiBB")
_PARAM_SET = struct.Struct("<fBB16sB")
_PARAM_VALUE = struct.Struct("<fHH16sB")
_PARAM_REQUEST_READ = struct.Struct("<hBB16s")


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded COMMAND_LONG or COMMAND_INT; `payload` zero-extended. For COMMAND_INT, `params` holds
    param1..4, x, y (as the int32 they are) and z; `frame` is None for COMMAND_LONG."""

    msgid: int
    payload: bytes
    params: tuple[float, float, float, float, float, float, float]
    command: int
    target_system: int
    target_component: int
    frame: int | None

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, f"CMD {self.command}") + (" (INT)" if self.frame is not None else "")

    @property
    def short(self) -> str:
        """For STATUSTEXTs (50 characters)."""
        return SHORT_NAMES.get(self.command, f"cmd {self.command}")


def decode_command(msgid: int, payload: bytes) -> Command:
    """Decode a COMMAND_LONG or COMMAND_INT payload as it arrived (MAVLink 2 zero truncation allowed)."""
    layout = _INT if msgid == MSG_COMMAND_INT else _LONG
    full = payload + bytes(layout.size - len(payload)) if len(payload) < layout.size else bytes(payload)
    if msgid == MSG_COMMAND_INT:
        p1, p2, p3, p4, x, y, z, command, tsys, tcomp, frame, _cur, _auto = _INT.unpack_from(full)
        return Command(msgid, full, (p1, p2, p3, p4, float(x), float(y), z), command, tsys, tcomp, frame)
    *params, command, tsys, tcomp, _conf = _LONG.unpack_from(full)
    return Command(msgid, full, tuple(params), command, tsys, tcomp, None)  # type: ignore[arg-type]


def _outside(height: float, lo: float, hi: float) -> str:
    """'12.0 m > 8.5 m' or '0.2 m < 1.0 m' (heights above home)."""
    return f"{height:.1f} m > {hi:.1f} m" if height > hi else f"{height:.1f} m < {lo:.1f} m"


def _param_name(raw: bytes) -> str:
    return raw.split(b"\x00", 1)[0].decode("ascii", "replace")


@dataclass(frozen=True, slots=True)
class _Verdict:
    action: str                 # "pass" | "clamp" | "deny"
    payload: bytes | None = None
    event: GuardEvent | None = None


class CommandGuard:
    """Judges COMMAND_LONG/COMMAND_INT and takeoff-height PARAM_SETs; learns the takeoff height.

    mode(): "clamp" | "deny" (config `commands`); monitor_only(): report only.
    send_gcs(frame): to every GCS; send_vehicle_own(msgid, payload): to the vehicle as the gateway's own
    component (parameter requests).
    """

    def __init__(self, altitude_filter: AltitudeFilter, state: VehicleState, reporter: GuardReporter,
                 mode: Callable[[], str], monitor_only: Callable[[], bool], send_gcs: Callable[[bytes], None],
                 send_vehicle_own: Callable[[int, bytes], None]) -> None:
        self.filter = altitude_filter
        self.state = state
        self.reporter = reporter
        self.mode = mode
        self.monitor_only = monitor_only
        self.send_gcs = send_gcs
        self.send_vehicle_own = send_vehicle_own
        self.replies = ReplyIdentity()
        self.takeoff_height_m: float | None = None     # the vehicle's takeoff height parameter, m above home
        self._appearance = -1
        self._requests = 0
        self._last_request_t = -math.inf

    # ------------------------------------------------------------------ router hooks

    def guard_command(self, link: object, header: frames.FrameHeader, frame: bytes, now: float) -> bytes | None:
        """Judge a COMMAND_LONG/COMMAND_INT from a GCS; return the frame to forward or None (denied)."""
        if not self.filter.config.enabled:
            return frame
        cmd = decode_command(header.msgid, frames.payload(frame, header))
        if not targets_vehicle(self.state, cmd.target_system, cmd.target_component):
            return frame
        verdict = self.judge(cmd, now)
        if verdict.event is not None:
            self.reporter.report(verdict.event)
        if self.monitor_only() or verdict.action == "pass":
            return frame
        if verdict.action == "clamp":
            return frames.repack(frame, header, verdict.payload or cmd.payload)
        self._deny_ack(cmd, header)
        return None

    def guard_param_set(self, link: object, header: frames.FrameHeader, frame: bytes, now: float) -> bytes | None:
        """Clamp (or refuse) a PARAM_SET of a takeoff height addressed to the vehicle."""
        if not self.filter.config.enabled:
            return frame
        payload = frames.full_payload(frame, header)
        value, tsys, tcomp, raw_id, ptype = _PARAM_SET.unpack_from(payload)
        name = _param_name(raw_id)
        scale = TAKEOFF_PARAMS.get(name)
        if scale is None or not targets_vehicle(self.state, tsys, tcomp):
            return frame
        source = f"PARAM_SET {name}"
        lo, hi = height_band(self.filter.config)
        height = value * scale
        if ptype != MAV_PARAM_TYPE_REAL32 or not math.isfinite(height):
            reason = "not a finite REAL32"
            event = GuardEvent(now, source, "value", "deny", value, math.nan, reason, f"{name} refused: {reason}")
        elif lo <= height <= hi:
            self.reporter.report(GuardEvent(now, source, "value", "pass", value, value))
            return frame
        elif self.mode() == "clamp":
            sent = min(max(height, lo), hi) / scale
            event = GuardEvent(now, source, "value", "clamp", value, sent, "ceiling" if height > hi else "floor",
                               f"{name} {value:g} -> {sent:g}")
            self.reporter.report(event)
            return frame if self.monitor_only() else frames.repack(frame, header, put_float(payload, 0, sent))
        else:
            reason = _outside(height, lo, hi)
            event = GuardEvent(now, source, "value", "deny", value, math.nan, reason, f"{name} {value:g} refused")
        self.reporter.report(event)
        if self.monitor_only():
            return frame
        self._request_param(name, tsys or self.state.sysid or 1, tcomp or self.state.compid or 1, now)
        return None

    def observe_param_value(self, link: object, header: frames.FrameHeader, frame: bytes) -> None:
        """Learn the takeoff height from the vehicle autopilot's PARAM_VALUE."""
        if (header.sysid, header.compid) != (self.state.sysid, self.state.compid):
            return
        value, _count, _index, raw_id, ptype = _PARAM_VALUE.unpack_from(frames.full_payload(frame, header))
        scale = TAKEOFF_PARAMS.get(_param_name(raw_id))
        if scale is not None and ptype == MAV_PARAM_TYPE_REAL32 and math.isfinite(value):
            self.takeoff_height_m = value * scale

    def tick(self, now: float) -> None:
        """Ask the vehicle for its takeoff height parameter until it is known (call about every 0.5 s)."""
        state = self.state
        if state.sysid is None or state.heartbeat is None:
            return
        if state.appearances != self._appearance:      # a new vehicle or a reboot: learn it again
            self._appearance = state.appearances
            self.takeoff_height_m = None
            self._requests = 0
        if (self.takeoff_height_m is not None or self._requests >= PARAM_REQUEST_ATTEMPTS
                or now - self._last_request_t < PARAM_REQUEST_INTERVAL_S):
            return
        self._requests += 1
        name = "PILOT_TKOFF_ALT" if is_ardupilot(state) else "MIS_TAKEOFF_ALT"
        self._request_param(name, state.sysid, state.compid or 1, now)

    # ------------------------------------------------------------------ judging

    def judge(self, cmd: Command, now: float) -> _Verdict:
        """Decide about one command (see the module docstring)."""
        c = cmd.command
        p = cmd.params
        if c == MAV_CMD_NAV_LAND or (c == MAV_CMD_COMPONENT_ARM_DISARM and p[0] == 0.0):
            return _Verdict("pass")
        if c == MAV_CMD_DO_SET_MODE:
            return self._judge_set_mode(cmd, now)
        if c == MAV_CMD_NAV_TAKEOFF:
            offset, value, readings = ALT_OFFSET, p[6], self._alt_readings(cmd, "takeoff")
        elif c == MAV_CMD_DO_REPOSITION:
            offset, value, readings = ALT_OFFSET, p[6], self._alt_readings(cmd, "reposition")
        elif c == MAV_CMD_DO_CHANGE_ALTITUDE:
            offset, value, readings = PARAM1_OFFSET, p[0], self._change_altitude_readings(cmd)
        else:
            return _Verdict("pass")
        field = "param1" if offset == PARAM1_OFFSET else ("z" if cmd.frame is not None else "param7")
        if math.isnan(value):
            if c != MAV_CMD_NAV_TAKEOFF:
                return _Verdict("pass")                # NaN: keep the current altitude
            return self._judge_default_takeoff(cmd, now, readings, field)
        if not math.isfinite(value):
            return self._deny(cmd, now, field, value, f"{field} not finite")
        if isinstance(readings, str):
            return self._deny(cmd, now, field, value, readings)
        interval = allowed_interval(readings, *position_band(self.filter.config))
        if interval is None:
            return self._deny(cmd, now, field, value, "frame readings disagree")
        if interval[0] <= value <= interval[1]:
            return _Verdict("pass", None, GuardEvent(now, cmd.name, field, "pass", value, value))
        height = -(readings[0].offset + readings[0].gain * value)
        if self.mode() != "clamp":
            return self._deny(cmd, now, field, value, _outside(height, *height_band(self.filter.config)))
        sent = clamp(value, interval)
        sent_height = -(readings[0].offset + readings[0].gain * sent)
        event = GuardEvent(now, cmd.name, field, "clamp", value, sent, "ceiling" if sent_height < height else "floor",
                           f"{cmd.short} {height:.1f} -> {sent_height:.1f} m")
        return _Verdict("clamp", put_float(cmd.payload, offset, sent), event)

    def _judge_default_takeoff(self, cmd: Command, now: float, readings: list[Reading] | str,
                               field: str) -> _Verdict:
        """NAV_TAKEOFF with NaN altitude: the vehicle climbs to its takeoff height parameter."""
        height = self.takeoff_height_m
        if height is None:
            self.tick(now)
            return self._deny(cmd, now, field, math.nan, "takeoff height unknown")
        lo, hi = height_band(self.filter.config)
        if lo <= height <= hi:
            return _Verdict("pass", None, GuardEvent(now, cmd.name, field, "pass", math.nan, math.nan,
                                                     f"takeoff height {height:.1f} m"))
        if self.mode() != "clamp":
            return self._deny(cmd, now, field, math.nan, "height param " + _outside(height, lo, hi))
        if isinstance(readings, str):
            return self._deny(cmd, now, field, math.nan, readings)
        target = min(max(height, lo), hi)
        interval = allowed_interval(readings, *position_band(self.filter.config))
        if interval is None:
            return self._deny(cmd, now, field, math.nan, "frame readings disagree")
        sent = clamp(readings[0].value_for(-target), interval)
        event = GuardEvent(now, cmd.name, field, "clamp", math.nan, sent, "takeoff height parameter",
                           f"{cmd.short} {height:.1f} -> {target:.1f} m")
        return _Verdict("clamp", put_float(cmd.payload, ALT_OFFSET, sent), event)

    def _judge_set_mode(self, cmd: Command, now: float) -> _Verdict:
        p = cmd.params
        if is_ardupilot(self.state) or not all(math.isfinite(v) for v in p[:3]):
            return _Verdict("pass")
        if not (int(p[0]) & 1 and int(p[1]) == PX4_MAIN_AUTO and int(p[2]) == PX4_SUB_TAKEOFF):
            return _Verdict("pass")
        height = self.takeoff_height_m
        lo, hi = height_band(self.filter.config)
        if height is None:
            self.tick(now)
            return self._deny(cmd, now, "mode", math.nan, "AUTO.TAKEOFF, height unknown")
        if not lo <= height <= hi:
            return self._deny(cmd, now, "mode", math.nan, f"AUTO.TAKEOFF {_outside(height, lo, hi)}")
        return _Verdict("pass", None, GuardEvent(now, cmd.name, "mode", "pass", math.nan, math.nan,
                                                 f"AUTO.TAKEOFF to {height:.1f} m"))

    def _alt_readings(self, cmd: Command, kind: str) -> list[Reading] | str:
        """How the vehicle reads NAV_TAKEOFF/DO_REPOSITION's altitude (as NED z relative to home)."""
        if cmd.frame is not None:
            return self._frame_reading(cmd.frame)
        amsl = self._amsl_reading()
        if self.state.heartbeat is None:
            return "vehicle autopilot unknown"
        if not is_ardupilot(self.state):
            return amsl
        if kind == "takeoff":
            return [Reading(0.0, -1.0)]
        return "home altitude unknown" if isinstance(amsl, str) else amsl + [Reading(0.0, -1.0)]

    def _change_altitude_readings(self, cmd: Command) -> list[Reading] | str:
        frame_value = cmd.params[1]
        if not math.isfinite(frame_value):
            return "param2 (frame) not finite"
        frame = int(frame_value)
        readings = self._frame_reading(FRAME_GLOBAL_RELATIVE_ALT if frame == FRAME_LOCAL_NED else frame)
        if isinstance(readings, str) or is_ardupilot(self.state) or frame in AMSL_FRAMES:
            return readings
        amsl = self._amsl_reading()
        return amsl if isinstance(amsl, str) else readings + amsl

    def _frame_reading(self, frame: int) -> list[Reading] | str:
        if frame in AMSL_FRAMES:
            return self._amsl_reading()
        if frame in RELATIVE_FRAMES:
            return [Reading(0.0, -1.0)]
        if frame in TERRAIN_FRAMES:
            return "terrain frame, terrain unknown"
        return f"frame {frame} unsupported"

    def _amsl_reading(self) -> list[Reading] | str:
        home = home_amsl(self.state)
        return "home altitude unknown" if home is None else [Reading(home, -1.0)]

    # ------------------------------------------------------------------ answers

    def _deny(self, cmd: Command, now: float, field: str, value: float, reason: str) -> _Verdict:
        return _Verdict("deny", None, GuardEvent(now, cmd.name, field, "deny", value, math.nan, reason,
                                                 f"{cmd.short} denied: {reason}"))

    def _deny_ack(self, cmd: Command, header: frames.FrameHeader) -> None:
        """COMMAND_ACK DENIED to the requesting client, in the name of the command's target."""
        payload = _ACK.pack(cmd.command, MAV_RESULT_DENIED, 0, 0, header.sysid, header.compid)
        sysid = cmd.target_system or self.state.sysid or 1
        compid = cmd.target_component or self.state.compid or 1
        self.send_gcs(self.replies.frame(MSG_COMMAND_ACK, payload, sysid, compid))

    def _request_param(self, name: str, sysid: int, compid: int, now: float) -> None:
        self._last_request_t = now
        self.send_vehicle_own(MSG_PARAM_REQUEST_READ, _PARAM_REQUEST_READ.pack(-1, sysid, compid, name.encode()))
