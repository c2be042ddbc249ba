"""Mission items on their way to the vehicle: MISSION_ITEM_INT (73) and the legacy MISSION_ITEM (39).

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
import struct
from typing import Callable

from gateway.mavlink import frames
from gateway.guards.readings import (AMSL_FRAMES, FRAME_LOCAL_NED, RELATIVE_FRAMES, TERRAIN_FRAMES, GuardEvent,
                                  GuardReporter, Reading, ReplyIdentity, allowed_interval, clamp, home_amsl,
                                  position_band, put_float, targets_vehicle)
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.state import VehicleState

MSG_MISSION_ITEM = 39
MSG_MISSION_COUNT = 44
MSG_MISSION_ACK = 47
MSG_MISSION_ITEM_INT = 73

MAV_MISSION_UNSUPPORTED_FRAME = 2
MAV_MISSION_INVALID_PARAM7 = 11
MAV_MISSION_DENIED = 14

#: MAV_CMDs whose z is an altitude the vehicle flies to.
POSITION_COMMANDS = frozenset({16, 17, 18, 19, 22, 24, 30, 31, 82, 84, 5100})
#: Landing items: z is held under the ceiling only.
LAND_COMMANDS = frozenset({21, 23, 85})
Z_OFFSET = 24

_ITEM = struct.Struct("<4f8xfHHBBBBBB")
_COUNT = struct.Struct("<HBBB")
_ACK = struct.Struct("<BBBB")

UploadKey = tuple[int, int, int]          # uploading GCS sysid, compid, mission_type


class MissionGuard:
    """Judges mission items addressed to the vehicle. mode(): "clamp" | "reject" (config `mission`);
    monitor_only(): report only; send_gcs(frame): to every GCS."""

    def __init__(self, altitude_filter: AltitudeFilter, state: VehicleState, reporter: GuardReporter,
                 mode: Callable[[], str], monitor_only: Callable[[], bool],
                 send_gcs: Callable[[bytes], None]) -> None:
        self.filter = altitude_filter
        self.state = state
        self.reporter = reporter
        self.mode = mode
        self.monitor_only = monitor_only
        self.send_gcs = send_gcs
        self.replies = ReplyIdentity()
        self.refused: dict[UploadKey, int] = {}    # refused uploads -> the MISSION_ACK type they got

    # ------------------------------------------------------------------ router hooks

    def guard_count(self, link: object, header: frames.FrameHeader, frame: bytes, now: float) -> bytes:
        """MISSION_COUNT from a GCS starts a new upload: forget an earlier refusal. Always forwarded."""
        _count, tsys, tcomp, mission_type = _COUNT.unpack_from(frames.full_payload(frame, header))
        if targets_vehicle(self.state, tsys, tcomp):
            self.refused.pop((header.sysid, header.compid, mission_type), None)
        return frame

    def guard_item(self, link: object, header: frames.FrameHeader, frame: bytes, now: float) -> bytes | None:
        """Judge one MISSION_ITEM(_INT); return the frame to forward (maybe rewritten) or None."""
        if not self.filter.config.enabled:
            return frame
        payload = frames.full_payload(frame, header)
        (_p1, _p2, _p3, _p4, z, seq, command, tsys, tcomp, frame_id, _current, _auto,
         mission_type) = _ITEM.unpack_from(payload)
        if not targets_vehicle(self.state, tsys, tcomp):
            return frame
        key = (header.sysid, header.compid, mission_type)
        source = f"{'MISSION_ITEM_INT' if header.msgid == MSG_MISSION_ITEM_INT else 'MISSION_ITEM'} {seq}"
        if key in self.refused:
            self.reporter.report(GuardEvent(now, source, "z", "drop", z, math.nan, "upload refused"))
            if self.monitor_only():
                return frame
            self._ack(key, tsys, tcomp, self.refused[key])
            return None
        landing = command in LAND_COMMANDS
        if not landing and command not in POSITION_COMMANDS:
            return frame
        readings = self._readings(frame_id)
        if isinstance(readings, tuple):
            ack_type, reason = readings
            return self._refuse(frame, key, tsys, tcomp, ack_type, source, z, reason, now)
        if not math.isfinite(z):
            if landing and math.isnan(z):
                return frame
            return self._refuse(frame, key, tsys, tcomp, MAV_MISSION_INVALID_PARAM7, source, z, "z not finite", now)
        lo, hi = position_band(self.filter.config)
        interval = allowed_interval(readings, lo, math.inf if landing else hi)
        if interval is None:                        # a single reading: only with an empty band
            return self._refuse(frame, key, tsys, tcomp, MAV_MISSION_DENIED, source, z, "empty band", now)
        if interval[0] <= z <= interval[1]:
            self.reporter.report(GuardEvent(now, source, "z", "pass", z, z))
            return frame
        r = readings[0]
        height = -(r.offset + r.gain * z)
        if self.mode() != "clamp":
            return self._refuse(frame, key, tsys, tcomp, MAV_MISSION_INVALID_PARAM7, source, z,
                                f"item {seq} at {height:.1f} m", now)
        sent = clamp(z, interval)
        sent_height = -(r.offset + r.gain * sent)
        self.reporter.report(GuardEvent(now, source, "z", "clamp", z, sent,
                                        "ceiling" if sent_height < height else "floor",
                                        f"mission item {seq}: {height:.1f} -> {sent_height:.1f} m"))
        if self.monitor_only():
            return frame
        return frames.repack(frame, header, put_float(payload, Z_OFFSET, sent))

    # ------------------------------------------------------------------ helpers

    def _readings(self, frame_id: int) -> list[Reading] | tuple[int, str]:
        """How the vehicle reads z (as NED z relative to home), or (MISSION_ACK type, reason) to refuse."""
        if frame_id in AMSL_FRAMES:
            home = home_amsl(self.state)
            return (MAV_MISSION_DENIED, "home altitude unknown") if home is None else [Reading(home, -1.0)]
        if frame_id in RELATIVE_FRAMES:
            return [Reading(0.0, -1.0)]
        if frame_id == FRAME_LOCAL_NED:
            return [Reading(-(self.state.home_z or 0.0), 1.0)]
        if frame_id in TERRAIN_FRAMES:
            return MAV_MISSION_UNSUPPORTED_FRAME, "terrain frame, terrain unknown"
        return MAV_MISSION_UNSUPPORTED_FRAME, f"frame {frame_id} unsupported"

    def _refuse(self, frame: bytes, key: UploadKey, tsys: int, tcomp: int, ack_type: int, source: str, z: float,
                reason: str, now: float) -> bytes | None:
        self.reporter.report(GuardEvent(now, source, "z", "deny", z, math.nan, reason, f"mission refused: {reason}"))
        if self.monitor_only():
            return frame
        self.refused[key] = ack_type
        self._ack(key, tsys, tcomp, ack_type)
        return None

    def _ack(self, key: UploadKey, tsys: int, tcomp: int, ack_type: int) -> None:
        """MISSION_ACK to the uploading GCS, in the name of the vehicle component the upload was for."""
        gcs_sys, gcs_comp, mission_type = key
        payload = _ACK.pack(gcs_sys, gcs_comp, ack_type, mission_type)
        self.send_gcs(self.replies.frame(MSG_MISSION_ACK, payload, tsys or self.state.sysid or 1,
                                         tcomp or self.state.compid or 1))
