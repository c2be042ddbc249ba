"""Message ids, MAV_CMD numbers, enum values and payload layouts, read once from the pymavlink dialect.

The dialect is `pymavlink.dialects.v20.ardupilotmega` (common + ardupilotmega), the one the framing layer
(`gateway.mavlink.frames`) checks CRCs against. Every module of the gateway takes its message ids and
MAVLink enum values from here, so a number is written once. Payload layouts are the dialect's own
`struct` layouts (MAVLink wire order: fields sorted by size, extensions last), so a field's offset is
derived, never typed by hand.

Payloads handed to `unpack` are zero-extended to the dialect's full length first (MAVLink 2 senders
truncate trailing zero bytes); bytes beyond it (extensions newer than the dialect) are kept by
`gateway.mavlink.frames.full_payload` and ignored here.
"""

from __future__ import annotations

import os
import struct
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as dialect  # noqa: E402  (after MAVLINK20)

MSG_IDS: dict[str, int] = {cls.msgname: msgid for msgid, cls in dialect.mavlink_map.items()}
"""Message name (as in the XML, e.g. "SET_ATTITUDE_TARGET") -> id, for every message of the dialect."""

COMMAND_NUMBERS: dict[str, int] = {entry.name[len("MAV_CMD_"):]: number
                                   for number, entry in dialect.enums["MAV_CMD"].items()
                                   if not entry.name.endswith("_ENUM_END")}
"""MAV_CMD name without the prefix (e.g. "NAV_TAKEOFF") -> number, for every command of the dialect."""

# Message ids the gateway decodes, observes or answers.
HEARTBEAT = MSG_IDS["HEARTBEAT"]
SET_MODE = MSG_IDS["SET_MODE"]
PARAM_REQUEST_READ = MSG_IDS["PARAM_REQUEST_READ"]
PARAM_REQUEST_LIST = MSG_IDS["PARAM_REQUEST_LIST"]
PARAM_VALUE = MSG_IDS["PARAM_VALUE"]
PARAM_SET = MSG_IDS["PARAM_SET"]
ATTITUDE = MSG_IDS["ATTITUDE"]
ATTITUDE_QUATERNION = MSG_IDS["ATTITUDE_QUATERNION"]
LOCAL_POSITION_NED = MSG_IDS["LOCAL_POSITION_NED"]
GLOBAL_POSITION_INT = MSG_IDS["GLOBAL_POSITION_INT"]
MISSION_ITEM = MSG_IDS["MISSION_ITEM"]
MISSION_SET_CURRENT = MSG_IDS["MISSION_SET_CURRENT"]
MISSION_COUNT = MSG_IDS["MISSION_COUNT"]
MISSION_CLEAR_ALL = MSG_IDS["MISSION_CLEAR_ALL"]
MISSION_ACK = MSG_IDS["MISSION_ACK"]
MISSION_ITEM_INT = MSG_IDS["MISSION_ITEM_INT"]
MISSION_WRITE_PARTIAL_LIST = MSG_IDS["MISSION_WRITE_PARTIAL_LIST"]
REQUEST_DATA_STREAM = MSG_IDS["REQUEST_DATA_STREAM"]
MANUAL_CONTROL = MSG_IDS["MANUAL_CONTROL"]
RC_CHANNELS_OVERRIDE = MSG_IDS["RC_CHANNELS_OVERRIDE"]
COMMAND_INT = MSG_IDS["COMMAND_INT"]
COMMAND_LONG = MSG_IDS["COMMAND_LONG"]
COMMAND_ACK = MSG_IDS["COMMAND_ACK"]
SET_ATTITUDE_TARGET = MSG_IDS["SET_ATTITUDE_TARGET"]
SET_POSITION_TARGET_LOCAL_NED = MSG_IDS["SET_POSITION_TARGET_LOCAL_NED"]
SET_POSITION_TARGET_GLOBAL_INT = MSG_IDS["SET_POSITION_TARGET_GLOBAL_INT"]
FILE_TRANSFER_PROTOCOL = MSG_IDS["FILE_TRANSFER_PROTOCOL"]
TIMESYNC = MSG_IDS["TIMESYNC"]
HOME_POSITION = MSG_IDS["HOME_POSITION"]
EXTENDED_SYS_STATE = MSG_IDS["EXTENDED_SYS_STATE"]
STATUSTEXT = MSG_IDS["STATUSTEXT"]
PARAM_EXT_SET = MSG_IDS["PARAM_EXT_SET"]

# MAV_RESULT
MAV_RESULT_ACCEPTED = dialect.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED = dialect.MAV_RESULT_DENIED
MAV_RESULT_IN_PROGRESS = dialect.MAV_RESULT_IN_PROGRESS
MAV_RESULT_UNSUPPORTED = dialect.MAV_RESULT_UNSUPPORTED
# MAV_MISSION_RESULT
MAV_MISSION_UNSUPPORTED_FRAME = dialect.MAV_MISSION_UNSUPPORTED_FRAME
MAV_MISSION_INVALID_PARAM7 = dialect.MAV_MISSION_INVALID_PARAM7
MAV_MISSION_DENIED = dialect.MAV_MISSION_DENIED
# MAV_AUTOPILOT
MAV_AUTOPILOT_ARDUPILOTMEGA = dialect.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_PX4 = dialect.MAV_AUTOPILOT_PX4
MAV_AUTOPILOT_INVALID = dialect.MAV_AUTOPILOT_INVALID
# MAV_TYPE, MAV_STATE, MAV_MODE_FLAG, MAV_LANDED_STATE
MAV_TYPE_ONBOARD_CONTROLLER = dialect.MAV_TYPE_ONBOARD_CONTROLLER
MAV_STATE_ACTIVE = dialect.MAV_STATE_ACTIVE
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_SAFETY_ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED
MAV_LANDED_STATE_ON_GROUND = dialect.MAV_LANDED_STATE_ON_GROUND
MAV_LANDED_STATE_LANDING = dialect.MAV_LANDED_STATE_LANDING
# MAV_PARAM_TYPE
MAV_PARAM_TYPE_REAL32 = dialect.MAV_PARAM_TYPE_REAL32
# MAV_SEVERITY
SEVERITY_CRITICAL = dialect.MAV_SEVERITY_CRITICAL
SEVERITY_WARNING = dialect.MAV_SEVERITY_WARNING
SEVERITY_NOTICE = dialect.MAV_SEVERITY_NOTICE
SEVERITY_INFO = dialect.MAV_SEVERITY_INFO
# MAV_COMPONENT
MAV_COMP_ID_ONBOARD_COMPUTER = dialect.MAV_COMP_ID_ONBOARD_COMPUTER


def layout(msgid: int) -> struct.Struct:
    """The dialect's payload layout of `msgid` (every field, extensions included), MAVLink wire order."""
    return dialect.mavlink_map[msgid].unpacker


def field_names(msgid: int) -> tuple[str, ...]:
    """Field names of `msgid` in wire order (array fields once: their values are consecutive in `unpack`)."""
    return tuple(dialect.mavlink_map[msgid].ordered_fieldnames)


def field_offset(msgid: int, name: str) -> int:
    """Byte offset of field `name` in the payload of `msgid` (wire order)."""
    cls = dialect.mavlink_map[msgid]
    offset = 0
    for fname, ftype, length in zip(cls.ordered_fieldnames, _wire_types(cls), _ordered_lengths(cls)):
        if fname == name:
            return offset
        offset += struct.calcsize("<" + ftype) * max(length, 1)
    raise KeyError(f"{cls.msgname} has no field {name}")


def unpack(msgid: int, payload: bytes) -> dict[str, Any]:
    """Field name -> value for a zero-extended payload of `msgid` (arrays as tuples, char[] as bytes)."""
    cls = dialect.mavlink_map[msgid]
    values = cls.unpacker.unpack_from(payload.ljust(cls.unpacker.size, b"\0"))
    out: dict[str, Any] = {}
    i = 0
    for fname, length, ftype in zip(cls.ordered_fieldnames, _ordered_lengths(cls), _wire_types(cls)):
        if length and ftype != "s":
            out[fname] = tuple(values[i:i + length])
            i += length
        else:
            out[fname] = values[i]
            i += 1
    return out


def pack(msgid: int, fields: dict[str, Any]) -> bytes:
    """The payload of `msgid` with `fields` by name (arrays as sequences, padded with zeros; char[] as
    bytes); fields not given are zero. The inverse of `unpack`, full length (not truncated)."""
    cls = dialect.mavlink_map[msgid]
    unknown = set(fields) - set(cls.ordered_fieldnames)
    if unknown:
        raise KeyError(f"{cls.msgname} has no field {sorted(unknown)[0]}")
    values: list[Any] = []
    for fname, length, ftype in zip(cls.ordered_fieldnames, _ordered_lengths(cls), _wire_types(cls)):
        value = fields.get(fname, b"" if ftype == "s" else 0)
        if length and ftype != "s":
            items = list(value) if value else []
            values.extend(items + [0] * (length - len(items)))
        else:
            values.append(value)
    return cls.unpacker.pack(*values)


def _ordered_lengths(cls: type) -> list[int]:
    return list(cls.array_lengths)        # pymavlink keeps these in wire order (fieldtypes in XML order)


_TYPE_CODES = {"float": "f", "double": "d", "char": "s", "int8_t": "b", "uint8_t": "B", "uint8_t_mavlink_version": "B",
               "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q"}


def _wire_types(cls: type) -> list[str]:
    order = {name: k for k, name in enumerate(cls.fieldnames)}
    return [_TYPE_CODES[cls.fieldtypes[order[name]]] for name in cls.ordered_fieldnames]


def field_format(msgid: int, name: str) -> str:
    """The `struct` format of field `name` of `msgid` (little-endian, arrays as their element count), e.g.
    "<f" for a float, "<4f" for float[4], "<16s" for char[16]."""
    cls = dialect.mavlink_map[msgid]
    for fname, ftype, length in zip(cls.ordered_fieldnames, _wire_types(cls), _ordered_lengths(cls)):
        if fname == name:
            return f"<{length}{ftype}" if length else "<" + ftype
    raise KeyError(f"{cls.msgname} has no field {name}")


def put_field(msgid: int, payload: bytes, name: str, value: Any) -> bytes:
    """`payload` (zero-extended) of `msgid` with field `name` replaced by `value` (a sequence for arrays);
    every other byte kept."""
    buf = bytearray(payload)
    fmt = field_format(msgid, name)
    values = tuple(value) if isinstance(value, (tuple, list)) else (value,)
    struct.pack_into(fmt, buf, field_offset(msgid, name), *values)
    return bytes(buf)


def reader(msgid: int, *names: str) -> "Reader":
    """A fast decoder of the fields `names` of `msgid` (an array field as a tuple), by the dialect's layout:
    `reader(LOCAL_POSITION_NED, "z", "vz")(payload) -> (z, vz)`. The payload must be zero-extended."""
    return Reader(msgid, names)


class Reader:
    """See `reader`."""

    def __init__(self, msgid: int, names: tuple[str, ...]) -> None:
        cls = dialect.mavlink_map[msgid]
        self._struct = cls.unpacker
        spans: dict[str, tuple[int, int]] = {}
        i = 0
        for fname, length, ftype in zip(cls.ordered_fieldnames, _ordered_lengths(cls), _wire_types(cls)):
            n = length if length and ftype != "s" else 1
            spans[fname] = (i, n if length and ftype != "s" else 0)
            i += n
        unknown = [n for n in names if n not in spans]
        if unknown:
            raise KeyError(f"{cls.msgname} has no field {unknown[0]}")
        self._spans = tuple(spans[n] for n in names)

    def __call__(self, payload: bytes) -> tuple[Any, ...]:
        values = self._struct.unpack_from(payload)
        return tuple(values[i] if n == 0 else tuple(values[i:i + n]) for i, n in self._spans)


def field_struct(msgid: int, name: str) -> struct.Struct:
    """The `struct` of field `name` of `msgid` alone (see `field_format`), to read or write it in place at
    `field_offset(msgid, name)`."""
    return struct.Struct(field_format(msgid, name))


def type_struct(mavlink_type: str, count: int = 1) -> struct.Struct:
    """The little-endian `struct` of `count` values of a MAVLink wire type ("float", "uint16_t", ...), for
    extension fields newer than the dialect (e.g. SET_ATTITUDE_TARGET.thrust_body, float[3])."""
    return struct.Struct(f"<{count}{_TYPE_CODES[mavlink_type]}")
