"""The `mission` guard: mission, fence and rally uploads on their way to the vehicle, and whether the mission
the vehicle holds is one the gateway judged.

Messages (the policy table's `mission` rows): MISSION_COUNT (44), MISSION_ITEM (39), MISSION_ITEM_INT (73),
MISSION_SET_CURRENT (41), MISSION_WRITE_PARTIAL_LIST (38), MISSION_CLEAR_ALL (45). Item payload (MISSION_ITEM
and MISSION_ITEM_INT; x, y are int32 degE7 in MISSION_ITEM_INT, floats in MISSION_ITEM):

    param1..4 float @0..12 | x @16 | y @20 | z float @24 | seq u16 @28 | command u16 @30 | target_system @32 |
    target_component @33 | frame @34 | current @35 | autocontinue @36 | mission_type @37 (extension)

**Items.** Every item is classified by its MAV_CMD and mission_type (`classify`); numbers come from
`gateway.mavlink.messages.COMMAND_NUMBERS`:

* `ALTITUDE_COMMANDS` (mission_type 0): z is the altitude flown to: waypoints, every loiter, takeoff,
  continue-and-change-altitude, loiter-to-altitude, spline waypoint, VTOL takeoff, DO_ORBIT and
  DO_REPOSITION (z), CONDITION_CHANGE_ALT (z, the altitude climbed to), NAV_PAYLOAD_PLACE (z, the
  altitude it flies to before descending). z is judged by the item's frame: 0/5 AMSL (home AMSL from
  HOME_POSITION, else GLOBAL_POSITION_INT), 3/6 relative to home, 1 local NED (z down from the local
  origin); terrain frames 10/11 are refused (the gateway knows no terrain), others refused as unsupported.
  It must lie in the safe band shrunk by position_margin (`readings.position_band`).
* `LAND_COMMANDS`: landing items are only held under the ceiling, never lifted to a floor; NaN z (land
  where you are) passes.
* DO_CHANGE_ALTITUDE (186): param1 is the altitude (a height, positive up), param2 its frame. The value is
  kept safe under every way a vehicle may read it at once (`readings.allowed_interval`): by param2 (0/5
  AMSL; 1/3/6 relative to home, as the command guard reads it), by the item's frame when that is a
  global frame (the bundled simulator prefers it), and, for PX4, as AMSL (PX4 reads the command's param1
  as AMSL whatever param2 says; neither PX4's nor ArduPilot's mission stores the item, ArduPilot
  AP_Mission has no case for it and refuses the upload, so this reading only has to be safe).
* Passed unjudged, mission_type 0: `FLOW_COMMANDS` (jumps, delays, distance conditions, the landing-start
  marker, speed changes: they only order or pace items that are judged themselves; a DO_JUMP repeats
  judged items), and every command the policy table classifies `pass` (cannot move the vehicle
  vertically: yaw, camera, gimbal, gripper, relay, ...).
* Fence items (mission_type 1): vertices and circles pass: they bound the horizontal area and carry no
  altitude the vehicle flies to (a fence's altitude limit is a vehicle parameter). The fence return point
  (NAV_FENCE_RETURN_POINT) is judged like a position: a breach flies to it.
* Rally points (mission_type 2, NAV_RALLY_POINT): z is the altitude RTL flies to, judged like a position.
* Everything else (another command in a fence or rally upload, NAV_RETURN_TO_LAUNCH and DO_SET_MODE
  items, whose height the mission guard does not know, actuator, home, guided and script items the policy
  denies, commands the dialect does not know): refused, with the reason. The guard fails closed.

Items are judged whether or not an upload is in progress (ArduPilot also takes a single MISSION_ITEM with
current = 2 as a guided go-to). `mission: clamp` moves the altitude into the band in place (other bytes
kept) and forwards the item. `mission: reject` (and, in both modes, an item that cannot be judged) refuses
the upload: the item is not forwarded, the uploading GCS gets MISSION_ACK (MAV_MISSION_INVALID_PARAM7 for
an altitude out of the band, MAV_MISSION_UNSUPPORTED_FRAME for a frame, MAV_MISSION_DENIED when it cannot
be judged), addressed to it and sent in the name of the vehicle component the upload was for, and further
items of that upload are dropped (the ack repeated) until the GCS starts a new one (MISSION_COUNT). The
vehicle never receives the offending item, so its upload times out and it keeps the mission it had (PX4
and ArduPilot switch to a new mission only once the upload completes). Every decision is a STATUSTEXT
(rate-limited) and a counted, logged `GuardEvent`.

**Judged mission.** Per mission_type the guard tracks whether the vehicle's current mission is one it
judged completely (`mission_judged`, read by the mode guard for AUTO / MISSION_START /
DO_SET_MISSION_CURRENT). It becomes judged when an upload (MISSION_COUNT n from a GCS, then items
0..n-1 each judged and forwarded as judged) is answered by the vehicle's MISSION_ACK MAV_MISSION_ACCEPTED
to that GCS (`observe_vehicle_ack`, fed by the app from the vehicle link), or when a MISSION_CLEAR_ALL is
accepted (an empty mission flies nowhere). It is not judged at start (the vehicle may have booted with a
mission the gateway never saw), from a MISSION_COUNT until its accepted ack, after a refused, incomplete
or failed upload (any other ack from the vehicle), after an accepted ack the gateway cannot match to a
complete upload it judged (e.g. uploaded while the filter was disabled), after a MISSION_WRITE_PARTIAL_LIST,
and after the vehicle reappears (`VehicleState.appearances` changes: a reboot may have loaded anything).
Items that were only reported (monitor-only: a clamp not applied) do not count as judged.

MISSION_WRITE_PARTIAL_LIST is refused (MISSION_ACK MAV_MISSION_DENIED): judging it would need the rest of
the vehicle's mission, PX4 does not implement it, and full uploads do the same job. MISSION_SET_CURRENT
(no ack exists for it) passes only while the mission is judged; otherwise it is dropped with a STATUSTEXT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gateway.guards import policy
from gateway.guards.base import Action, Guard, Inbound, Reply, Verdict
from gateway.guards.context import GuardContext
from gateway.guards.events import GuardEvent
from gateway.guards.readings import (AMSL_FRAMES, FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_LOCAL_NED,
                                     RELATIVE_FRAMES, TERRAIN_FRAMES, Reading, allowed_interval, clamp, home_amsl,
                                     is_ardupilot, position_band, put_float)
from gateway.mavlink import messages
from gateway.mavlink.frames import FrameHeader

CMD = messages.COMMAND_NUMBERS
MISSION, FENCE, RALLY = (messages.dialect.MAV_MISSION_TYPE_MISSION, messages.dialect.MAV_MISSION_TYPE_FENCE,
                         messages.dialect.MAV_MISSION_TYPE_RALLY)
MISSION_TYPES = (MISSION, FENCE, RALLY)
MISSION_TYPE_ALL = messages.dialect.MAV_MISSION_TYPE_ALL
MISSION_ACCEPTED = messages.dialect.MAV_MISSION_ACCEPTED

#: Mission items whose z is the altitude the vehicle flies to.
ALTITUDE_COMMANDS = frozenset(CMD[n] for n in (
    "NAV_WAYPOINT", "NAV_LOITER_UNLIM", "NAV_LOITER_TURNS", "NAV_LOITER_TIME", "NAV_TAKEOFF",
    "NAV_CONTINUE_AND_CHANGE_ALT", "NAV_LOITER_TO_ALT", "NAV_SPLINE_WAYPOINT", "NAV_VTOL_TAKEOFF", "DO_ORBIT",
    "DO_REPOSITION", "CONDITION_CHANGE_ALT", "NAV_PAYLOAD_PLACE"))
#: Landing items: held under the ceiling, never lifted to a floor; NaN z (land where you are) passes.
LAND_COMMANDS = frozenset(CMD[n] for n in ("NAV_LAND", "NAV_LAND_LOCAL", "NAV_VTOL_LAND"))
CHANGE_ALTITUDE = CMD["DO_CHANGE_ALTITUDE"]
#: Mission-flow items: they order or pace the judged items and carry no altitude.
FLOW_COMMANDS = frozenset(CMD[n] for n in (
    "DO_JUMP", "DO_JUMP_TAG", "JUMP_TAG", "CONDITION_DELAY", "CONDITION_DISTANCE", "NAV_DELAY", "DO_LAND_START",
    "DO_CHANGE_SPEED"))
#: Fence items that bound the area and carry no altitude the vehicle flies to.
FENCE_AREA_COMMANDS = frozenset(CMD[n] for n in (
    "NAV_FENCE_POLYGON_VERTEX_INCLUSION", "NAV_FENCE_POLYGON_VERTEX_EXCLUSION", "NAV_FENCE_CIRCLE_INCLUSION",
    "NAV_FENCE_CIRCLE_EXCLUSION"))
FENCE_RETURN = CMD["NAV_FENCE_RETURN_POINT"]
RALLY_POINT = CMD["NAV_RALLY_POINT"]

# How an item is judged (`classify`).
Z, LANDING_Z, PARAM1, PASS, REFUSE = "z", "landing z", "param1", "pass", "refuse"

Z_OFFSET = messages.field_offset(messages.MISSION_ITEM_INT, "z")
PARAM1_OFFSET = messages.field_offset(messages.MISSION_ITEM_INT, "param1")
assert Z_OFFSET == messages.field_offset(messages.MISSION_ITEM, "z")
assert PARAM1_OFFSET == messages.field_offset(messages.MISSION_ITEM, "param1")
_ACK = messages.layout(messages.MISSION_ACK)
_NAMES = {number: name for name, number in CMD.items()}

UploadKey = tuple[int, int, int]          # uploading GCS sysid, compid, mission_type


def classify(command: int, mission_type: int) -> tuple[str, str]:
    """How an item of `mission_type` with MAV_CMD `command` is judged: (Z | LANDING_Z | PARAM1 | PASS |
    REFUSE, why)."""
    name = _NAMES.get(command, f"command {command}")
    if mission_type == FENCE:
        if command in FENCE_AREA_COMMANDS:
            return PASS, "fence area item: no altitude flown to"
        return (Z, "") if command == FENCE_RETURN else (REFUSE, f"{name} in a fence upload")
    if mission_type == RALLY:
        return (Z, "") if command == RALLY_POINT else (REFUSE, f"{name} in a rally upload")
    if mission_type != MISSION:
        return REFUSE, f"mission type {mission_type} not judged"
    if command in ALTITUDE_COMMANDS:
        return Z, ""
    if command in LAND_COMMANDS:
        return LANDING_Z, ""
    if command == CHANGE_ALTITUDE:
        return PARAM1, ""
    if command in FLOW_COMMANDS:
        return PASS, "mission flow: no altitude"
    if command not in _NAMES:
        return REFUSE, f"unknown command {command}"
    rule = policy.command_rule(command)
    if rule.policy is policy.Policy.PASS:
        return PASS, rule.why
    return REFUSE, f"{name} item not judged"


@dataclass
class Upload:
    """One upload from a GCS: MISSION_COUNT `count`, the seqs forwarded as judged, done once accepted."""

    count: int
    judged: set[int] = field(default_factory=set)
    done: bool = False

    @property
    def complete(self) -> bool:
        return len(self.judged) == self.count


class MissionGuard(Guard):
    """The `mission` guard (see the module docstring). `ctx.settings.mission`: "clamp" | "reject";
    `ctx.settings.monitor_only`: decisions are only reported (a clamp is not applied, so the item is not
    judged)."""

    name = "mission"
    msgids = (messages.MISSION_COUNT, messages.MISSION_ITEM, messages.MISSION_ITEM_INT, messages.MISSION_SET_CURRENT,
              messages.MISSION_WRITE_PARTIAL_LIST, messages.MISSION_CLEAR_ALL)
    holds_setpoints = False

    def __init__(self, ctx: GuardContext) -> None:
        self.ctx = ctx
        self.filter = ctx.filter
        self.state = ctx.state
        self.refused: dict[UploadKey, int] = {}    # refused uploads -> the MISSION_ACK type they got
        self.uploads: dict[UploadKey, Upload] = {}
        self.judged: dict[int, bool] = {}          # mission_type -> the vehicle holds a mission judged here
        self.clearing: set[int] = set()            # mission types with a MISSION_CLEAR_ALL awaiting the ack
        self._appearances = ctx.state.appearances

    # ------------------------------------------------------------------ judged mission

    def mission_judged(self, mission_type: int = MISSION) -> bool:
        """The vehicle's current mission of `mission_type` is one the gateway judged completely."""
        self._sync()
        return self.judged.get(mission_type, False)

    def observe_vehicle_ack(self, header: FrameHeader, payload: bytes) -> None:
        """A MISSION_ACK from the vehicle link (zero-extended payload): an upload or clear ended."""
        if (header.sysid, header.compid) != (self.state.sysid, self.state.compid):
            return
        self._sync()
        m = messages.unpack(messages.MISSION_ACK, payload)
        mission_type = m["mission_type"]
        types = MISSION_TYPES if mission_type == MISSION_TYPE_ALL else (mission_type,)
        key = (m["target_system"], m["target_component"], mission_type)
        upload = self.uploads.get(key)
        if m["type"] != MISSION_ACCEPTED:
            self.uploads.pop(key, None)
            self._set(types, False)
        elif upload is not None and upload.complete:
            upload.done = True
            self._set(types, True)
        else:
            self._set(types, mission_type in self.clearing)
        self.clearing.difference_update(types + (mission_type,))

    def _set(self, types: tuple[int, ...], judged: bool) -> None:
        for t in types:
            self.judged[t] = judged

    def _sync(self) -> None:
        """The vehicle reappeared (reboot, new system): what it holds now is unknown."""
        if self.state.appearances != self._appearances:
            self._appearances = self.state.appearances
            self.judged.clear()
            self.uploads.clear()
            self.clearing.clear()

    # ------------------------------------------------------------------ judging

    def judge(self, frame: Inbound) -> Verdict:
        self._sync()
        m = messages.unpack(frame.msgid, frame.payload)
        mission_type = m.get("mission_type", MISSION)
        key = (frame.header.sysid, frame.header.compid, mission_type)
        types = MISSION_TYPES if mission_type == MISSION_TYPE_ALL else (mission_type,)
        if frame.msgid == messages.MISSION_COUNT:         # a new upload: forget an earlier refusal
            self.refused.pop(key, None)
            self.uploads[key] = Upload(m["count"])
            self._set(types, False)
            return Verdict.pass_()
        if frame.msgid == messages.MISSION_CLEAR_ALL:
            self._set(types, False)                        # judged (empty) once the vehicle accepts
            self.clearing.update(types + (mission_type,))
            return Verdict.pass_()
        if frame.msgid == messages.MISSION_SET_CURRENT:
            if self.mission_judged(MISSION):
                return Verdict.pass_()
            reason = "mission not judged"
            return Verdict.deny(reason, GuardEvent(frame.now, "MISSION_SET_CURRENT", "seq", "deny", float(m["seq"]),
                                                   math.nan, reason, f"MISSION_SET_CURRENT denied: {reason}"))
        if frame.msgid == messages.MISSION_WRITE_PARTIAL_LIST:
            self._set(types, False)
            return self._refuse(key, m["target_system"], m["target_component"], messages.MAV_MISSION_DENIED,
                                "MISSION_WRITE_PARTIAL_LIST", "items", math.nan, "partial write not judged",
                                frame.now)
        verdict = self._judge_item(frame, m, key)
        upload = self.uploads.get(key)
        if upload is not None and not upload.done and m["seq"] < upload.count and (
                verdict.action is Action.PASS or (verdict.action is Action.REWRITE and not self.ctx.settings.monitor_only)):
            upload.judged.add(m["seq"])
        return verdict

    def _judge_item(self, frame: Inbound, m: dict, key: UploadKey) -> Verdict:
        now, seq, command = frame.now, m["seq"], m["command"]
        tsys, tcomp = m["target_system"], m["target_component"]
        source = f"{'MISSION_ITEM_INT' if frame.msgid == messages.MISSION_ITEM_INT else 'MISSION_ITEM'} {seq}"
        if key in self.refused:
            return Verdict.deny("upload refused", GuardEvent(now, source, "z", "drop", m["z"], math.nan,
                                                             "upload refused"),
                                reply=self._ack(key, tsys, tcomp, self.refused[key]))
        kind, why = classify(command, key[2])
        if kind == PASS:
            return Verdict.pass_()
        if kind == REFUSE:
            return self._refuse(key, tsys, tcomp, messages.MAV_MISSION_DENIED, source, "command", float(command),
                                why, now)
        landing = kind == LANDING_Z
        if kind == PARAM1:
            fname, offset, value, readings = "param1", PARAM1_OFFSET, m["param1"], self._change_altitude_readings(m)
        else:
            fname, offset, value, readings = "z", Z_OFFSET, m["z"], self._readings(m["frame"])
        if isinstance(readings, tuple):
            ack_type, reason = readings
            return self._refuse(key, tsys, tcomp, ack_type, source, fname, value, reason, now)
        if not math.isfinite(value):
            if landing and math.isnan(value):
                return Verdict.pass_()
            return self._refuse(key, tsys, tcomp, messages.MAV_MISSION_INVALID_PARAM7, source, fname, value,
                                f"{fname} not finite", now)
        lo, hi = position_band(self.filter.config)
        interval = allowed_interval(readings, lo, math.inf if landing else hi)
        if interval is None:                        # the readings leave no value in the band
            return self._refuse(key, tsys, tcomp, messages.MAV_MISSION_DENIED, source, fname, value, "empty band", now)
        if interval[0] <= value <= interval[1]:
            return Verdict.pass_(GuardEvent(now, source, fname, "pass", value, value))
        r = readings[0]
        height = -(r.offset + r.gain * value)
        if self.ctx.settings.mission != "clamp":
            return self._refuse(key, tsys, tcomp, messages.MAV_MISSION_INVALID_PARAM7, source, fname, value,
                                f"item {seq} at {height:.1f} m", now)
        sent = clamp(value, interval)
        sent_height = -(r.offset + r.gain * sent)
        return Verdict.rewrite(put_float(frame.payload, offset, sent),
                               GuardEvent(now, source, fname, "clamp", value, sent, "ceiling" if sent_height < height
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

    def _change_altitude_readings(self, m: dict) -> list[Reading] | tuple[int, str]:
        """DO_CHANGE_ALTITUDE's param1 (a height, up) as the vehicle may read it: by param2, by the item's
        frame if global, and as AMSL unless the vehicle is ArduPilot (see the module docstring)."""
        if not math.isfinite(m["param2"]):
            return messages.MAV_MISSION_DENIED, "param2 (frame) not finite"
        frame_ids = {int(m["param2"])}
        if m["frame"] in AMSL_FRAMES | RELATIVE_FRAMES | TERRAIN_FRAMES:
            frame_ids.add(m["frame"])
        if not is_ardupilot(self.state):
            frame_ids.add(FRAME_GLOBAL)
        readings: list[Reading] = []
        for f in sorted(frame_ids):
            r = self._readings(FRAME_GLOBAL_RELATIVE_ALT if f == FRAME_LOCAL_NED else f)
            if isinstance(r, tuple):
                return r
            readings += r
        return readings

    # ------------------------------------------------------------------ answers

    def _refuse(self, key: UploadKey, tsys: int, tcomp: int, ack_type: int, source: str, fname: str, value: float,
                reason: str, now: float) -> Verdict:
        """Refuse the upload: this item and the rest of the upload are answered with MISSION_ACK `ack_type`."""
        self.refused[key] = ack_type
        return Verdict.deny(reason, GuardEvent(now, source, fname, "deny", value, math.nan, reason,
                                               f"mission refused: {reason}"),
                            reply=self._ack(key, tsys, tcomp, ack_type))

    def _ack(self, key: UploadKey, tsys: int, tcomp: int, ack_type: int) -> Reply:
        """MISSION_ACK to the uploading GCS, in the name of the vehicle component the upload was for."""
        gcs_sys, gcs_comp, mission_type = key
        payload = _ACK.pack(gcs_sys, gcs_comp, ack_type, mission_type)
        return Reply(messages.MISSION_ACK, payload, tsys or self.state.sysid or 1, tcomp or self.state.compid or 1)
