"""PARAM_VALUE / PARAM_SET values on the wire: float32 rounding, the shortest decimal of a float32, and what
a PARAM_SET of an integer MAV_PARAM_TYPE means (a C cast, ArduPilot style, or the integer's bytes in the
float's place, PX4 style); a param_id's text. Used by the gateway's PARAM server (gateway.params) and by the
reader of the vehicle's parameters."""

from __future__ import annotations

import math
import struct

from gateway.mavlink import messages

MAV_PARAM_TYPE_UINT8 = messages.dialect.MAV_PARAM_TYPE_UINT8
MAV_PARAM_TYPE_INT8 = messages.dialect.MAV_PARAM_TYPE_INT8
MAV_PARAM_TYPE_UINT16 = messages.dialect.MAV_PARAM_TYPE_UINT16
MAV_PARAM_TYPE_INT16 = messages.dialect.MAV_PARAM_TYPE_INT16
MAV_PARAM_TYPE_UINT32 = messages.dialect.MAV_PARAM_TYPE_UINT32
MAV_PARAM_TYPE_INT32 = messages.dialect.MAV_PARAM_TYPE_INT32
MAV_PARAM_TYPE_REAL32 = messages.MAV_PARAM_TYPE_REAL32

_F32 = struct.Struct("<f")
#: MAV_PARAM_TYPE -> how its integer sits in the float's four bytes (little endian, PX4's bytewise encoding)
_BYTEWISE = {MAV_PARAM_TYPE_UINT8: "<B3x", MAV_PARAM_TYPE_INT8: "<b3x", MAV_PARAM_TYPE_UINT16: "<H2x",
             MAV_PARAM_TYPE_INT16: "<h2x", MAV_PARAM_TYPE_UINT32: "<I", MAV_PARAM_TYPE_INT32: "<i"}


def float32(value: float) -> float:
    """`value` rounded to float32 (what a PARAM_VALUE carries); +-inf beyond the float32 range."""
    try:
        return float(_F32.unpack(_F32.pack(value))[0])
    except OverflowError:
        return math.copysign(math.inf, value)


def decimal_short(value: float) -> float:
    """The shortest decimal (6 to 9 significant digits) with the same float32 as `value`: 0.4 for the
    float32 0.4000000059604645, so a value set from a GCS is stored as the number the user typed."""
    f = float32(value)
    if not math.isfinite(f):
        return f
    packed = _F32.pack(f)
    for digits in range(6, 10):
        candidate = float(f"{f:.{digits}g}")
        if _F32.pack(candidate) == packed:
            return candidate
    return f


def decode_set_value(value: float, param_type: int) -> float:
    """The number a PARAM_SET means: REAL32 as is; an integer type as a C cast if the float is integral
    (ArduPilot style), else bytewise (PX4 style: the integer's bytes in the float's place)."""
    if param_type == MAV_PARAM_TYPE_REAL32 or (math.isfinite(value) and value == int(value)):
        return value
    raw = _F32.pack(value)
    fmt = _BYTEWISE.get(param_type)
    if fmt is None:
        return value
    return float(struct.unpack(fmt, raw)[0])


def param_id(raw: bytes) -> str:
    """The text of a param_id field (char[16], NUL-padded when shorter)."""
    return raw.split(b"\0", 1)[0].decode("ascii", "replace")
