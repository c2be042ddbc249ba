"""Mission items as the simulated autopilot flies them (PX4 AUTO.MISSION, ArduCopter AUTO).

`MissionItem` is one stored MISSION_ITEM_INT (MISSION_ITEM floats are converted to degE7 on upload by
`mavlink_io`); `resolve_step` turns it into a `MissionStep` in local NED (m, z down, relative to home)
that `Autopilot` flies with its height moves (`HeightMove`, so climbs run at realistic speed) and a
horizontal reference moving at cruise speed.

Commands (PX4 navigator mission_block.cpp / mission.cpp, ArduCopter mode_auto.cpp):
  NAV_WAYPOINT 16 and NAV_SPLINE_WAYPOINT 82 (flown as a waypoint): fly there, hold param1 s.
  NAV_LOITER_UNLIM 17: fly there, hold for ever (the mission stays on this item).
  NAV_LOITER_TURNS 18: fly there, hold for param1 turns of a circle of radius |param3| (at least 1 m)
    flown at the cruise speed (the circle itself is not flown).
  NAV_LOITER_TIME 19: fly there, hold param1 s.  NAV_LOITER_TO_ALT 31: fly there (its altitude), go on.
  NAV_TAKEOFF 22: climb straight up to the item's altitude.  NAV_LAND 21: fly to its position, land.
  DO_CHANGE_ALTITUDE 186: climb or descend to param1 here (frame: the item's if global, else param2).
  Other commands are passed over (reached at once).
Frames: 0 GLOBAL and 5 GLOBAL_INT altitude AMSL; 3 GLOBAL_RELATIVE_ALT and 6 its INT form relative to
home; 10/11 terrain frames relative to home too (the simulated ground is flat at home's altitude); 2
MISSION for DO_ items. Latitude and longitude both 0 mean "here" (ArduPilot's convention; PX4's
feasibility check would refuse such an item).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

CMD_NAV_WAYPOINT, CMD_NAV_LOITER_UNLIM = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM
CMD_NAV_LOITER_TURNS, CMD_NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_CMD_NAV_LOITER_TIME
CMD_NAV_LAND, CMD_NAV_TAKEOFF = mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_TAKEOFF
CMD_NAV_LOITER_TO_ALT, CMD_NAV_SPLINE_WAYPOINT = mavlink.MAV_CMD_NAV_LOITER_TO_ALT, mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT
CMD_DO_CHANGE_ALTITUDE = mavlink.MAV_CMD_DO_CHANGE_ALTITUDE
AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
GLOBAL_FRAMES = AMSL_FRAMES | RELATIVE_FRAMES
STEP_GOTO, STEP_TAKEOFF, STEP_LAND, STEP_SKIP = "goto", "takeoff", "land", "skip"


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item: x, y in degE7 for global frames, z in m (frame-dependent)."""

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float

    @classmethod
    def from_wire(cls, item: tuple) -> "MissionItem":
        """From the stored tuple (seq, frame, command, current, autocontinue, p1..p4, x, y, z, type)."""
        return cls(int(item[0]), int(item[1]), int(item[2]),
                   (float(item[5]), float(item[6]), float(item[7]), float(item[8])), int(item[9]), int(item[10]),
                   float(item[11]))


@dataclass(frozen=True)
class MissionStep:
    """What to fly for an item: `kind` (goto, takeoff, land, skip), the target in local NED (m) and how
    long to hold there once reached (s; inf: for ever)."""

    kind: str
    x: float
    y: float
    z: float
    hold_s: float = 0.0


def _height_z(frame: int, altitude_m: float, home_alt_amsl_m: float) -> float | None:
    """NED z of an altitude in `frame`, or None if the frame has no altitude the sim understands."""
    if not math.isfinite(altitude_m):
        return None
    if frame in AMSL_FRAMES:
        return home_alt_amsl_m - altitude_m
    if frame in RELATIVE_FRAMES:
        return -altitude_m
    return None


def resolve_step(item: MissionItem, home, here: tuple[float, float, float], cruise_mps: float) -> MissionStep:
    """The step flown for `item` (`home`: `autopilot.Home`; `here`: the vehicle's NED position, m)."""
    cmd = item.command
    if cmd == CMD_DO_CHANGE_ALTITUDE:
        frame = item.frame if item.frame in GLOBAL_FRAMES else int(item.params[1]) if math.isfinite(item.params[1]) else 3
        z = _height_z(frame, item.params[0], home.alt_amsl_m)
        return MissionStep(STEP_SKIP, *here) if z is None else MissionStep(STEP_GOTO, here[0], here[1], z)
    if cmd not in (CMD_NAV_WAYPOINT, CMD_NAV_SPLINE_WAYPOINT, CMD_NAV_LOITER_UNLIM, CMD_NAV_LOITER_TURNS,
                   CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_TO_ALT, CMD_NAV_TAKEOFF, CMD_NAV_LAND):
        return MissionStep(STEP_SKIP, *here)
    z = _height_z(item.frame, item.z, home.alt_amsl_m)
    if z is None:
        return MissionStep(STEP_SKIP, *here)
    if item.x == 0 and item.y == 0 or cmd == CMD_NAV_TAKEOFF:
        x, y = here[0], here[1]
    else:
        x, y = home.to_local_xy(item.x * 1e-7, item.y * 1e-7)
    p1 = item.params[0] if math.isfinite(item.params[0]) else 0.0
    if cmd == CMD_NAV_TAKEOFF:
        return MissionStep(STEP_TAKEOFF, x, y, z)
    if cmd == CMD_NAV_LAND:
        return MissionStep(STEP_LAND, x, y, here[2])
    if cmd == CMD_NAV_LOITER_UNLIM:
        hold = math.inf
    elif cmd == CMD_NAV_LOITER_TURNS:
        radius = max(abs(item.params[2]) if math.isfinite(item.params[2]) else 0.0, 1.0)
        hold = max(p1, 0.0) * 2.0 * math.pi * radius / max(cruise_mps, 0.1)
    elif cmd == CMD_NAV_LOITER_TO_ALT:
        hold = 0.0
    else:
        hold = max(p1, 0.0)
    return MissionStep(STEP_GOTO, x, y, z, hold)
