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
from array import array
from dataclasses import dataclass
from typing import Iterable

from gateway.safety.config import SafetyConfig
from gateway.mavlink import messages
from gateway.vehicle.state import VehicleState

# MAV_FRAME
FRAME_GLOBAL = messages.dialect.MAV_FRAME_GLOBAL
FRAME_LOCAL_NED = messages.dialect.MAV_FRAME_LOCAL_NED
FRAME_GLOBAL_RELATIVE_ALT = messages.dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT
FRAME_GLOBAL_INT = messages.dialect.MAV_FRAME_GLOBAL_INT
FRAME_GLOBAL_RELATIVE_ALT_INT = messages.dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
FRAME_LOCAL_OFFSET_NED = messages.dialect.MAV_FRAME_LOCAL_OFFSET_NED
FRAME_BODY_NED = messages.dialect.MAV_FRAME_BODY_NED
FRAME_BODY_OFFSET_NED = messages.dialect.MAV_FRAME_BODY_OFFSET_NED
FRAME_GLOBAL_TERRAIN_ALT = messages.dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT
FRAME_GLOBAL_TERRAIN_ALT_INT = messages.dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
AMSL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
TERRAIN_FRAMES = frozenset({FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT})

_FLOAT = messages.type_struct("float")          # a MAVLink float field, written in place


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
    by position_margin (ceiling side always; floor side when a floor is configured, else +inf)."""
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
    return state.heartbeat is not None and state.heartbeat.autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA


def is_px4(state: VehicleState) -> bool:
    return state.heartbeat is not None and state.heartbeat.autopilot == messages.MAV_AUTOPILOT_PX4


#: the pilot's stick modes, where the sticks (a GCS's through the manual guard, or a radio's) have the vertical
#: channel: PX4 main modes (custom_mode >> 16 & 0xFF) MANUAL, ALTCTL, POSCTL, ACRO, STABILIZED, RATTITUDE;
#: ArduCopter STABILIZE, ACRO, ALT_HOLD, SPORT, POSHOLD
PX4_STICK_MODES = frozenset({1, 2, 3, 5, 7, 8})
ARDUPILOT_STICK_MODES = frozenset({0, 1, 2, 13, 16})


def flies_autonomously(state: VehicleState) -> bool:
    """The vehicle's last HEARTBEAT names a PX4 or ArduPilot mode that is not a stick mode: its own control
    (hold, AUTO, GUIDED, OFFBOARD) flies it, not a pilot's throttle. False without a heartbeat or for another
    autopilot (not known)."""
    hb = state.heartbeat
    if hb is None:
        return False
    if hb.autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return hb.custom_mode not in ARDUPILOT_STICK_MODES
    if hb.autopilot == messages.MAV_AUTOPILOT_PX4:
        return ((hb.custom_mode >> 16) & 0xFF) not in PX4_STICK_MODES
    return False


def put_float(payload: bytes, offset: int, value: float) -> bytes:
    """`payload` with the float at `offset` replaced."""
    buf = bytearray(payload)
    _FLOAT.pack_into(buf, offset, value)
    return bytes(buf)


def float32(value: float) -> float:
    """`value` as the float32 a payload carries."""
    return array("f", [value])[0]
