"""The `command` guard: COMMAND_LONG (76) / COMMAND_INT (75), normalised into one `Command` and judged once.

Payloads (MAVLink wire order):

    COMMAND_LONG: param1..7 float @0..24 | command u16 @28 | target_system @30 | target_component @31 | confirmation @32
    COMMAND_INT:  param1..4 float @0..12 | x, y i32 @16, @20 | z float @24 | command u16 @28 | target_system @30 |
                  target_component @31 | frame @32 | current @33 | autocontinue @34

The runner (`gateway.guards.runner`) decodes every command once (`decode_command`) and looks its MAV_CMD up
in the policy table (`gateway.guards.policy.COMMANDS`): `pass` goes on, `deny` (and `deny_armed` while armed)
is answered COMMAND_ACK DENIED with the table's reason (`deny_command`); a `guard` row goes to the guard that
declares the command (`Guard.commands`: this one, `mode`, `intervals`), which receives the normalised
`Command`. Judged here (`CommandGuard.commands`):

* MAV_CMD_NAV_TAKEOFF (22) and NAV_VTOL_TAKEOFF (84), altitude in param7 (COMMAND_INT: z). NaN means the
  vehicle's own takeoff height parameter (PX4 MIS_TAKEOFF_ALT, m; ArduPilot PILOT_TKOFF_ALT, cm), read by
  the vehicle model (`gateway.vehicle.model`). If that height is outside the band, `clamp` writes the
  clamped height into param7 explicitly.
* Every other navigation command with an altitude in param7 / z (`ALTITUDE_ROWS`: NAV_WAYPOINT,
  NAV_LOITER_*, NAV_SPLINE_WAYPOINT, NAV_CONTINUE_AND_CHANGE_ALT, DO_ORBIT, DO_REPOSITION): NaN keeps the
  current altitude and passes.
* MAV_CMD_DO_CHANGE_ALTITUDE (186), param1 with its frame in param2 (NaN: passes).
* MAV_CMD_COMPONENT_ARM_DISARM (400): arming and disarming pass; forced arming (param2 21196) is refused,
  since it skips the pre-arm checks; forced disarming passes (it is the emergency motor stop, and only
  lets the vehicle fall).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from gateway.guards.base import Guard, Inbound, Reply, Verdict
from gateway.guards.context import GuardContext
from gateway.guards.events import GuardEvent
from gateway.guards.readings import (AMSL_FRAMES, FRAME_GLOBAL_RELATIVE_ALT, FRAME_LOCAL_NED, RELATIVE_FRAMES,
                                     TERRAIN_FRAMES, Reading, allowed_interval, clamp, height_band, home_amsl,
                                     position_band)
from gateway.mavlink import messages
from gateway.vehicle.state import VehicleState

CMD = messages.COMMAND_NUMBERS
FORCE_MAGIC = 21196          # MAV_CMD_COMPONENT_ARM_DISARM param2 that overrides the autopilot's checks


@dataclass(frozen=True, slots=True)
class AltitudeRow:
    """How one command carries its altitude. param: the param that holds it (7: COMMAND_INT's z);
    reading: how the vehicle reads it ("takeoff", "position": param7 / z by the frame, see `_alt_readings`;
    "change_altitude": param1 in the frame of param2); nan: what NaN means ("default": the vehicle's
    takeoff height parameter, "keep": the current altitude, passes; "deny": cannot be judged)."""

    param: int
    reading: str
    nan: str


#: The altitude-carrying commands this guard judges, by MAV_CMD name (see the module docstring).
ALTITUDE_ROWS: dict[str, AltitudeRow] = {
    "NAV_TAKEOFF": AltitudeRow(7, "takeoff", "default"),
    "NAV_VTOL_TAKEOFF": AltitudeRow(7, "takeoff", "default"),
    **{name: AltitudeRow(7, "position", "keep") for name in (
        "NAV_WAYPOINT", "NAV_LOITER_UNLIM", "NAV_LOITER_TURNS", "NAV_LOITER_TIME", "NAV_LOITER_TO_ALT",
        "NAV_SPLINE_WAYPOINT", "NAV_CONTINUE_AND_CHANGE_ALT", "DO_ORBIT", "DO_REPOSITION")},
    "DO_CHANGE_ALTITUDE": AltitudeRow(1, "change_altitude", "keep"),
    "GUIDED_CHANGE_ALTITUDE": AltitudeRow(7, "position", "deny"),   # ArduPilot 43001: z by frame, param3 a rate
}
_ROWS_BY_NUMBER = {CMD[name]: row for name, row in ALTITUDE_ROWS.items()}
TAKEOFF_COMMANDS = frozenset(CMD[n] for n, row in ALTITUDE_ROWS.items() if row.reading == "takeoff")
ARM_DISARM = CMD["COMPONENT_ARM_DISARM"]

_COMMAND_NAMES = {number: name for name, number in CMD.items()}
_ACK = messages.layout(messages.COMMAND_ACK)
_LONG = messages.layout(messages.COMMAND_LONG)
_INT = messages.layout(messages.COMMAND_INT)


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded COMMAND_LONG or COMMAND_INT; `payload` zero-extended. For COMMAND_INT, `params` holds
    param1..4, x, y (as the int32 they are) and z; `frame` is None for COMMAND_LONG. requester: the
    (sysid, compid) that sent it."""

    msgid: int
    payload: bytes
    params: tuple[float, float, float, float, float, float, float]
    command: int
    target_system: int
    target_component: int
    frame: int | None
    requester: tuple[int, int] = (0, 0)

    @property
    def name(self) -> str:
        return _COMMAND_NAMES.get(self.command, f"CMD {self.command}") + (" (INT)" if self.frame is not None else "")

    @property
    def short(self) -> str:
        """For STATUSTEXTs: the command's name, lower case, without its NAV_/DO_ prefix."""
        name = _COMMAND_NAMES.get(self.command, f"cmd {self.command}")
        return name.split("_", 1)[1].lower() if name.startswith(("NAV_", "DO_")) else name.lower()


def decode_command(msgid: int, payload: bytes, requester: tuple[int, int] = (0, 0)) -> Command:
    """Decode a COMMAND_LONG or COMMAND_INT payload (MAVLink 2 zero truncation allowed)."""
    if msgid == messages.COMMAND_INT:
        full = payload.ljust(_INT.size, b"\0")
        m = messages.unpack(msgid, full)
        params = (m["param1"], m["param2"], m["param3"], m["param4"], float(m["x"]), float(m["y"]), m["z"])
        return Command(msgid, full, params, m["command"], m["target_system"], m["target_component"], m["frame"],
                       requester)
    full = payload.ljust(_LONG.size, b"\0")
    m = messages.unpack(msgid, full)
    params = tuple(m[f"param{k}"] for k in range(1, 8))
    return Command(msgid, full, params, m["command"], m["target_system"], m["target_component"], None,  # type: ignore[arg-type]
                   requester)


def _outside(height: float, lo: float, hi: float) -> str:
    """'12.0 m > 8.5 m' or '0.2 m < 1.0 m' (heights above home)."""
    return f"{height:.1f} m > {hi:.1f} m" if height > hi else f"{height:.1f} m < {lo:.1f} m"


def deny_command(cmd: Command, now: float, field: str, value: float, reason: str, state: VehicleState) -> Verdict:
    """Refuse `cmd`: COMMAND_ACK DENIED to the requesting client, in the name of the command's target (the
    vehicle's autopilot when the command names no component)."""
    payload = _ACK.pack(cmd.command, messages.MAV_RESULT_DENIED, 0, 0, *cmd.requester)
    sysid = cmd.target_system or state.sysid or 1
    compid = cmd.target_component or state.compid or 1
    event = GuardEvent(now, cmd.name, field, "deny", value, math.nan, reason, f"{cmd.short} denied: {reason}")
    return Verdict.deny(reason, event, reply=Reply(messages.COMMAND_ACK, payload, sysid, compid))


class CommandGuard(Guard):
    """The `command` guard (see the module docstring); `ctx.settings.commands`: "clamp" | "deny"."""

    name = "command"
    commands = (*ALTITUDE_ROWS, "COMPONENT_ARM_DISARM")
    vehicle_params = ("MIS_TAKEOFF_ALT", "PILOT_TKOFF_ALT")

    def __init__(self, ctx: GuardContext) -> None:
        self.ctx = ctx
        self.filter = ctx.filter
        self.state = ctx.state
        self.model = ctx.model

    def mode(self) -> str:
        return self.ctx.settings.commands

    def judge_command(self, cmd: Command, frame: Inbound) -> Verdict:
        return self._judge(cmd, frame.now)

    # ------------------------------------------------------------------ judging

    def _judge(self, cmd: Command, now: float) -> Verdict:
        c = cmd.command
        p = cmd.params
        if c == ARM_DISARM:
            if p[0] == 1.0 and p[1] == FORCE_MAGIC:
                return self.deny(cmd, now, "param2", p[1], "forced arming skips the pre-arm checks")
            return Verdict.pass_()
        row = _ROWS_BY_NUMBER.get(c)
        if row is None:
            return self.deny(cmd, now, "command", math.nan, "no altitude judge for this command")
        value = p[row.param - 1]
        field = "z" if row.param == 7 and cmd.frame is not None else f"param{row.param}"
        readings = (self._change_altitude_readings(cmd) if row.reading == "change_altitude"
                    else self._alt_readings(cmd, row.reading))
        if math.isnan(value):
            if row.nan == "keep":
                return Verdict.pass_()                # NaN: keep the current altitude
            if row.nan == "default":
                return self._judge_default_takeoff(cmd, now, readings, field)
            return self.deny(cmd, now, field, value, f"{field} not finite")
        if not math.isfinite(value):
            return self.deny(cmd, now, field, value, f"{field} not finite")
        if isinstance(readings, str):
            return self.deny(cmd, now, field, value, readings)
        interval = allowed_interval(readings, *position_band(self.filter.config))
        if interval is None:
            return self.deny(cmd, now, field, value, "frame readings disagree")
        if interval[0] <= value <= interval[1]:
            return Verdict.pass_(GuardEvent(now, cmd.name, field, "pass", value, value))
        height = -(readings[0].offset + readings[0].gain * value)
        if self.mode() != "clamp":
            return self.deny(cmd, now, field, value, _outside(height, *height_band(self.filter.config)))
        sent = clamp(value, interval)
        sent_height = -(readings[0].offset + readings[0].gain * sent)
        event = GuardEvent(now, cmd.name, field, "clamp", value, sent, "ceiling" if sent_height < height else "floor",
                           f"{cmd.short} {height:.1f} -> {sent_height:.1f} m")
        return Verdict.rewrite(messages.put_field(cmd.msgid, cmd.payload, field, sent), event)

    def _judge_default_takeoff(self, cmd: Command, now: float, readings: list[Reading] | str,
                               field: str) -> Verdict:
        """A takeoff with NaN altitude: the vehicle climbs to its takeoff height parameter."""
        height = self.model.takeoff_height_m()
        if height is None:
            return self.deny(cmd, now, field, math.nan, "takeoff height unknown")
        lo, hi = height_band(self.filter.config)
        if lo <= height <= hi:
            return Verdict.pass_(GuardEvent(now, cmd.name, field, "pass", math.nan, math.nan,
                                            f"takeoff height {height:.1f} m"))
        if self.mode() != "clamp":
            return self.deny(cmd, now, field, math.nan, "height param " + _outside(height, lo, hi))
        if isinstance(readings, str):
            return self.deny(cmd, now, field, math.nan, readings)
        target = min(max(height, lo), hi)
        interval = allowed_interval(readings, *position_band(self.filter.config))
        if interval is None:
            return self.deny(cmd, now, field, math.nan, "frame readings disagree")
        sent = clamp(readings[0].value_for(-target), interval)
        event = GuardEvent(now, cmd.name, field, "clamp", math.nan, sent, "takeoff height parameter",
                           f"{cmd.short} {height:.1f} -> {target:.1f} m")
        return Verdict.rewrite(messages.put_field(cmd.msgid, cmd.payload, field, sent), event)

    def _alt_readings(self, cmd: Command, kind: str) -> list[Reading] | str:
        """How the vehicle reads param7 (as NED z relative to home): COMMAND_INT by its frame; COMMAND_LONG
        as AMSL (PX4), as the height above home (ArduPilot takeoff), as either (ArduPilot, other)."""
        if cmd.frame is not None:
            return self._frame_reading(cmd.frame)
        amsl = self._amsl_reading()
        if self.state.heartbeat is None:
            return "vehicle autopilot unknown"
        if not self.model.is_ardupilot:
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
        if isinstance(readings, str) or self.model.is_ardupilot or frame in AMSL_FRAMES:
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

    def deny(self, cmd: Command, now: float, field: str, value: float, reason: str) -> Verdict:
        return deny_command(cmd, now, field, value, reason, self.state)
