"""What the position, command and mission guards share: altitude readings, the safe band, events.

Heights are metres above home (positive up); `z` is NED down relative to home (height = -z), as in
`gateway.safety`. A MAVLink altitude field means different things by frame (AMSL, relative to home,
local NED, offset from the vehicle) and, for some frames, by autopilot. The guards describe each way a
vehicle may read a field as a `Reading` (z relative to home = offset + gain * value) and keep the value
inside the band under every plausible reading at once (`allowed_interval`): when autopilots disagree on
a frame (MAV_FRAME_BODY_NED positions: absolute in the bundled simulator, an offset from the vehicle in
ArduPilot), the value sent is safe whichever reading the vehicle uses.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Iterable

from gateway.mavlink import frames
from gateway.safety.config import SafetyConfig
from gateway.vehicle.state import MAV_AUTOPILOT_ARDUPILOTMEGA, VehicleState

# MAV_FRAME
FRAME_GLOBAL = 0
FRAME_LOCAL_NED = 1
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9
FRAME_GLOBAL_TERRAIN_ALT = 10
FRAME_GLOBAL_TERRAIN_ALT_INT = 11
AMSL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
TERRAIN_FRAMES = frozenset({FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT})

_FLOAT = struct.Struct("<f")


@dataclass(frozen=True, slots=True)
class Reading:
    """One way a vehicle may read a field: NED z (or vz, az) relative to home = offset + gain * value."""

    offset: float
    gain: float

    def value_for(self, z: float) -> float:
        """The field value this reading maps to `z`."""
        return (z - self.offset) / self.gain


def allowed_interval(readings: Iterable[Reading], lo: float, hi: float) -> tuple[float, float] | None:
    """Field values for which every reading lands in [lo, hi] (NED; +-inf allowed); None when empty."""
    v_lo, v_hi = -math.inf, math.inf
    for r in readings:
        a, b = (lo - r.offset) / r.gain, (hi - r.offset) / r.gain
        if r.gain < 0:
            a, b = b, a
        v_lo, v_hi = max(v_lo, a), min(v_hi, b)
    return (v_lo, v_hi) if v_lo <= v_hi else None


def clamp(value: float, interval: tuple[float, float]) -> float:
    return min(max(value, interval[0]), interval[1])


def position_band(config: SafetyConfig) -> tuple[float, float]:
    """NED z band (relative to home) a position or altitude target is clamped into: the safe band shrunk
    by position_margin (ceiling side always; floor side when a floor is configured, else +inf). Same as
    `AltitudeFilter.clamp_position_z`."""
    lo = config.z_boundary_ned + config.position_margin_m
    floor = config.z_floor_boundary_ned
    return lo, (floor - config.position_margin_m if floor is not None else math.inf)


def height_band(config: SafetyConfig) -> tuple[float, float]:
    """The same band as heights above home (min, max), m; min is -inf without a floor."""
    lo, hi = position_band(config)
    return -hi, -lo


def home_amsl(state: VehicleState) -> float | None:
    """Home altitude AMSL (m): HOME_POSITION, else GLOBAL_POSITION_INT alt - relative_alt; None if unknown."""
    if state.home_amsl_m is not None:
        return state.home_amsl_m
    if state.amsl_m is not None and state.relative_alt_m is not None:
        return state.amsl_m - state.relative_alt_m
    return None


def is_ardupilot(state: VehicleState) -> bool:
    return state.heartbeat is not None and state.heartbeat.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA


def targets_vehicle(state: VehicleState, target_system: int, target_component: int | None = None) -> bool:
    """The message is addressed to the vehicle's autopilot (or broadcast). Before the vehicle is known,
    anything addressed to system 0/1 and component 0/1 is taken as addressed to it."""
    sysid = state.sysid if state.sysid is not None else 1
    compid = state.compid if state.compid is not None else 1
    if target_system not in (0, sysid):
        return False
    return target_component is None or target_component in (0, compid)


def put_float(payload: bytes, offset: int, value: float) -> bytes:
    """`payload` with the float at `offset` replaced."""
    buf = bytearray(payload)
    _FLOAT.pack_into(buf, offset, value)
    return bytes(buf)


class ReplyIdentity:
    """Frames sent in the name of another component (a COMMAND_ACK or MISSION_ACK answering for the vehicle
    the command was addressed to), with a sequence counter of their own. Clients match such replies by
    their source: MAVSDK accepts a COMMAND_ACK only from the component the command targeted."""

    def __init__(self) -> None:
        self._seq = 0

    def frame(self, msgid: int, payload: bytes, sysid: int, compid: int) -> bytes:
        f = frames.build_frame(msgid, payload, sysid, compid, self._seq)
        self._seq = (self._seq + 1) & 0xFF
        return f
