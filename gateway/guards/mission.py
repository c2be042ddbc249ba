"""The `mission` guard: mission items on their way to the vehicle, MISSION_ITEM_INT (73) and MISSION_ITEM (39).

Payload of both (MAVLink wire order; x, y are int32 degE7 in MISSION_ITEM_INT, floats in MISSION_ITEM):

    param1..4 float @0..12 | x @16 | y @20 | z float @24 | seq u16 @28 | command u16 @30 | target_system @32 |
    target_component @33 | frame @34 | current @35 | autocontinue @36 | mission_type @37 (extension)

Every item whose command flies to an altitude (waypoints, loiters, takeoff, continue-and-change-altitude,
spline waypoints, VTOL takeoff, rally points: `POSITION_COMMANDS`) has its altitude `z` judged by frame:
0/5 AMSL (home AMSL from HOME_POSITION, else GLOBAL_POSITION_INT), 3/6 relative to home, 1 local NED (z
down from the local origin), terrain frames 10/11 refused (the gateway knows no terrain), others refused
as unsupported. It must lie in the safe band shrunk by position_margin (`guard_common.position_band`);
landing items (`LAND_COMMANDS`) are only held under the ceiling, never lifted to a floor. Items are judged
whether or not an upload is in progress (ArduPilot also takes a single MISSION_ITEM with current = 2 as a
guided go-to).

`mission: clamp` moves z into the band in place (other bytes kept) and forwards the item. `mission: reject`
(and, in both modes, an item that cannot be judged) refuses the upload: the item is not forwarded, the
uploading GCS gets MISSION_ACK (MAV_MISSION_INVALID_PARAM7 for an altitude out of the band,
MAV_MISSION_UNSUPPORTED_FRAME for a frame, MAV_MISSION_DENIED when it cannot be judged), addressed to it
and sent in the name of the vehicle component the upload was for, and further items of that upload are
dropped (the ack repeated) until the GCS starts a new one (MISSION_COUNT). The vehicle never receives the
offending item, so its upload times out and it keeps the mission it had (PX4 and ArduPilot switch to a
new mission only once the upload completes). Every decision is a STATUSTEXT (rate-limited) and a counted,
logged `GuardEvent`.
"""

from __future__ import annotations

import math
from typing import Callable

from gateway.guards.base import Inbound, Reply, Verdict
from gateway.guards.events import GuardEvent
from gateway.guards.readings import (AMSL_FRAMES, FRAME_LOCAL_NED, RELATIVE_FRAMES, TERRAIN_FRAMES, Reading,
                                     allowed_interval, clamp, home_amsl, position_band, put_float)
from gateway.mavlink import messages
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.state import VehicleState

CMD = messages.COMMAND_NUMBERS
#: Items that fly to the altitude in z.
POSITION_COMMANDS = frozenset(CMD[n] for n in (
    "NAV_WAYPOINT", "NAV_LOITER_UNLIM", "NAV_LOITER_TURNS", "NAV_LOITER_TIME", "NAV_TAKEOFF",
    "NAV_CONTINUE_AND_CHANGE_ALT", "NAV_LOITER_TO_ALT", "NAV_SPLINE_WAYPOINT", "NAV_VTOL_TAKEOFF",
    "NAV_RALLY_POINT"))
#: Landing items: held under the ceiling, never lifted to a floor; NaN z (land where you are) passes.
LAND_COMMANDS = frozenset(CMD[n] for n in ("NAV_LAND", "NAV_LAND_LOCAL", "NAV_VTOL_LAND"))
Z_OFFSET = messages.field_offset(messages.MISSION_ITEM_INT, "z")
assert Z_OFFSET == messages.field_offset(messages.MISSION_ITEM, "z")
_ACK = messages.layout(messages.MISSION_ACK)

UploadKey = tuple[int, int, int]          # uploading GCS sysid, compid, mission_type


class MissionGuard:
    """The `mission` guard. mode(): "clamp" | "reject" (config `mission`)."""

    name = "mission"
    msgids = (messages.MISSION_COUNT, messages.MISSION_ITEM, messages.MISSION_ITEM_INT)
    holds_setpoints = False

    def __init__(self, altitude_filter: AltitudeFilter, state: VehicleState, mode: Callable[[], str]) -> None:
        self.filter = altitude_filter
        self.state = state
        self.mode = mode
        self.refused: dict[UploadKey, int] = {}    # refused uploads -> the MISSION_ACK type they got

    def judge(self, frame: Inbound) -> Verdict:
        m = messages.unpack(frame.msgid, frame.payload)
        key = (frame.header.sysid, frame.header.compid, m.get("mission_type", 0))
        if frame.msgid == messages.MISSION_COUNT:         # a new upload: forget an earlier refusal
            self.refused.pop(key, None)
            return Verdict.pass_()
        return self._judge_item(frame, m, key)

    def _judge_item(self, frame: Inbound, m: dict, key: UploadKey) -> Verdict:
        now, z, seq, command = frame.now, m["z"], m["seq"], m["command"]
        tsys, tcomp = m["target_system"], m["target_component"]
        source = f"{'MISSION_ITEM_INT' if frame.msgid == messages.MISSION_ITEM_INT else 'MISSION_ITEM'} {seq}"
        if key in self.refused:
            return Verdict.deny("upload refused", GuardEvent(now, source, "z", "drop", z, math.nan, "upload refused"),
                                reply=self._ack(key, tsys, tcomp, self.refused[key]))
        landing = command in LAND_COMMANDS
        if not landing and command not in POSITION_COMMANDS:
            return Verdict.pass_()
        readings = self._readings(m["frame"])
        if isinstance(readings, tuple):
            ack_type, reason = readings
            return self._refuse(key, tsys, tcomp, ack_type, source, z, reason, now)
        if not math.isfinite(z):
            if landing and math.isnan(z):
                return Verdict.pass_()
            return self._refuse(key, tsys, tcomp, messages.MAV_MISSION_INVALID_PARAM7, source, z, "z not finite", now)
        lo, hi = position_band(self.filter.config)
        interval = allowed_interval(readings, lo, math.inf if landing else hi)
        if interval is None:                        # a single reading: only with an empty band
            return self._refuse(key, tsys, tcomp, messages.MAV_MISSION_DENIED, source, z, "empty band", now)
        if interval[0] <= z <= interval[1]:
            return Verdict.pass_(GuardEvent(now, source, "z", "pass", z, z))
        r = readings[0]
        height = -(r.offset + r.gain * z)
        if self.mode() != "clamp":
            return self._refuse(key, tsys, tcomp, messages.MAV_MISSION_INVALID_PARAM7, source, z,
                                f"item {seq} at {height:.1f} m", now)
        sent = clamp(z, interval)
        sent_height = -(r.offset + r.gain * sent)
        return Verdict.rewrite(put_float(frame.payload, Z_OFFSET, sent),
                               GuardEvent(now, source, "z", "clamp", z, sent, "ceiling" if sent_height < height
                                          else "floor", f"mission item {seq}: {height:.1f} -> {sent_height:.1f} m"))

    def _readings(self, frame_id: int) -> list[Reading] | tuple[int, str]:
        """How the vehicle reads z (as NED z relative to home), or (MISSION_ACK type, reason) to refuse."""
        if frame_id in AMSL_FRAMES:
            home = home_amsl(self.state)
            return (messages.MAV_MISSION_DENIED, "home altitude unknown") if home is None else [Reading(home, -1.0)]
        if frame_id in RELATIVE_FRAMES:
            return [Reading(0.0, -1.0)]
        if frame_id == FRAME_LOCAL_NED:
            return [Reading(-(self.state.home_z or 0.0), 1.0)]
        if frame_id in TERRAIN_FRAMES:
            return messages.MAV_MISSION_UNSUPPORTED_FRAME, "terrain frame, terrain unknown"
        return messages.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {frame_id} unsupported"

    def _refuse(self, key: UploadKey, tsys: int, tcomp: int, ack_type: int, source: str, z: float,
                reason: str, now: float) -> Verdict:
        """Refuse the upload: this item and the rest of the upload are answered with MISSION_ACK `ack_type`."""
        self.refused[key] = ack_type
        return Verdict.deny(reason, GuardEvent(now, source, "z", "deny", z, math.nan, reason,
                                               f"mission refused: {reason}"),
                            reply=self._ack(key, tsys, tcomp, ack_type))

    def _ack(self, key: UploadKey, tsys: int, tcomp: int, ack_type: int) -> Reply:
        """MISSION_ACK to the uploading GCS, in the name of the vehicle component the upload was for."""
        gcs_sys, gcs_comp, mission_type = key
        payload = _ACK.pack(gcs_sys, gcs_comp, ack_type, mission_type)
        return Reply(messages.MISSION_ACK, payload, tsys or self.state.sysid or 1, tcomp or self.state.compid or 1)
