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
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, Callable, NamedTuple

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as _ardupilotmega  # noqa: E402  (after MAVLINK20)

dialect: Any = _ardupilotmega
"""The dialect module (pymavlink's generated `ardupilotmega`, common included)."""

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

#: The telemetry a vehicle streams at a rate the gateway may ask for (MAV_CMD_SET_MESSAGE_INTERVAL): name -> id.
TELEMETRY_IDS: Mapping[str, int] = MappingProxyType({name: MSG_IDS[name] for name in (
    "HEARTBEAT", "SYS_STATUS", "GPS_RAW_INT", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "HOME_POSITION", "EXTENDED_SYS_STATE")})

#: HEARTBEAT types that are not vehicles: ground stations, companion computers and the peripherals that send
#: HEARTBEATs of their own (gimbal, ADS-B, camera, ...).
NON_VEHICLE_TYPES: frozenset[int] = frozenset(getattr(dialect, "MAV_TYPE_" + name) for name in (
    "GCS", "ONBOARD_CONTROLLER", "GIMBAL", "ADSB", "CAMERA", "CHARGING_STATION", "FLARM", "SERVO", "ODID",
    "BATTERY", "PARACHUTE", "LOG", "OSD", "IMU", "GPS", "WINCH"))


def is_vehicle_autopilot(mav_type: int, autopilot: int) -> bool:
    """A HEARTBEAT's MAV_TYPE and MAV_AUTOPILOT name a vehicle's autopilot (the autopilot is not
    MAV_AUTOPILOT_INVALID and the type is none of NON_VEHICLE_TYPES)."""
    return autopilot != MAV_AUTOPILOT_INVALID and mav_type not in NON_VEHICLE_TYPES


class WireField(NamedTuple):
    """One field of a message's payload, in MAVLink wire order."""

    name: str
    ctype: str        # the XML's type ("float", "uint8_t", "char", ...)
    code: str         # its struct code ("f", "B", "s", ...)
    length: int       # array length (0: a scalar)
    offset: int       # byte offset in the payload
    size: int         # bytes


def wire_fields(msgid: int) -> tuple[WireField, ...]:
    """The fields of `msgid`'s payload in wire order (fields sorted by size, extensions last)."""
    return _WIRE_FIELDS[msgid]


def layout(msgid: int) -> struct.Struct:
    """The dialect's payload layout of `msgid` (every field, extensions included), MAVLink wire order."""
    unpacker: struct.Struct = dialect.mavlink_map[msgid].unpacker
    return unpacker


def field_names(msgid: int) -> tuple[str, ...]:
    """Field names of `msgid` in wire order (array fields once: their values are consecutive in `unpack`)."""
    return tuple(f.name for f in _WIRE_FIELDS[msgid])


def _field(msgid: int, name: str) -> WireField:
    for f in _WIRE_FIELDS[msgid]:
        if f.name == name:
            return f
    raise KeyError(f"{dialect.mavlink_map[msgid].msgname} has no field {name}")


def field_offset(msgid: int, name: str) -> int:
    """Byte offset of field `name` in the payload of `msgid` (wire order)."""
    return _field(msgid, name).offset


def array_length(msgid: int, name: str) -> int:
    """The array length of field `name` of `msgid` (0: a scalar)."""
    return _field(msgid, name).length


def unpack(msgid: int, payload: bytes) -> dict[str, Any]:
    """Field name -> value for a zero-extended payload of `msgid` (arrays as tuples, char[] as bytes)."""
    unpacker = dialect.mavlink_map[msgid].unpacker
    values = unpacker.unpack_from(payload.ljust(unpacker.size, b"\0"))
    out: dict[str, Any] = {}
    i = 0
    for f in _WIRE_FIELDS[msgid]:
        if f.length and f.code != "s":
            out[f.name] = tuple(values[i:i + f.length])
            i += f.length
        else:
            out[f.name] = values[i]
            i += 1
    return out


def pack(msgid: int, fields: dict[str, Any]) -> bytes:
    """The payload of `msgid` with `fields` by name (arrays as sequences, padded with zeros; char[] as
    bytes); fields not given are zero. The inverse of `unpack`, full length (not truncated)."""
    wire = _WIRE_FIELDS[msgid]
    unknown = set(fields) - {f.name for f in wire}
    if unknown:
        raise KeyError(f"{dialect.mavlink_map[msgid].msgname} has no field {sorted(unknown)[0]}")
    values: list[Any] = []
    for f in wire:
        value = fields.get(f.name, b"" if f.code == "s" else 0)
        if f.length and f.code != "s":
            items = list(value) if value else []
            values.extend(items + [0] * (f.length - len(items)))
        else:
            values.append(value)
    return bytes(dialect.mavlink_map[msgid].unpacker.pack(*values))


_TYPE_CODES = {"float": "f", "double": "d", "char": "s", "int8_t": "b", "uint8_t": "B", "uint8_t_mavlink_version": "B",
               "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q"}


def _wire_fields_of(cls: Any) -> tuple[WireField, ...]:
    """pymavlink keeps `array_lengths` in wire order, `fieldtypes` in XML order."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    out = []
    offset = 0
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths):
        ctype = types[name]
        code = _TYPE_CODES[ctype]
        size = struct.calcsize("<" + code) * max(length, 1)
        out.append(WireField(name, ctype, code, length, offset, size))
        offset += size
    assert offset == cls.unpacker.size, cls.msgname
    return tuple(out)


_WIRE_FIELDS: dict[int, tuple[WireField, ...]] = {mid: _wire_fields_of(cls) for mid, cls in dialect.mavlink_map.items()}


def field_format(msgid: int, name: str) -> str:
    """The `struct` format of field `name` of `msgid` (little-endian, arrays as their element count), e.g.
    "<f" for a float, "<4f" for float[4], "<16s" for char[16]."""
    f = _field(msgid, name)
    return f"<{f.length}{f.code}" if f.length else "<" + f.code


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
        spans: dict[str, tuple[int, int]] = {}         # name -> (first value's index, array length or 0)
        i = 0
        for f in _WIRE_FIELDS[msgid]:
            n = f.length if f.length and f.code != "s" else 0
            spans[f.name] = (i, n)
            i += max(n, 1)
        unknown = [n for n in names if n not in spans]
        if unknown:
            raise KeyError(f"{cls.msgname} has no field {unknown[0]}")
        self._spans = tuple(spans[n] for n in names)
        # the picking written out once (no generator per call: a reader runs on every frame it decodes)
        picks = ", ".join(f"v[{i}]" if n == 0 else "(" + "".join(f"v[{k}], " for k in range(i, i + n)) + ")"
                          for i, n in self._spans)
        namespace = {"unpack_from": self._struct.unpack_from}
        exec(f"def read(payload):\n    v = unpack_from(payload)\n    return ({picks},)\n", namespace)   # noqa: S102
        self._read: Callable[[bytes], tuple[Any, ...]] = namespace["read"]

    def __call__(self, payload: bytes) -> tuple[Any, ...]:
        return self._read(payload)


def field_struct(msgid: int, name: str) -> struct.Struct:
    """The `struct` of field `name` of `msgid` alone (see `field_format`), to read or write it in place at
    `field_offset(msgid, name)`."""
    return struct.Struct(field_format(msgid, name))


def type_struct(mavlink_type: str, count: int = 1) -> struct.Struct:
    """The little-endian `struct` of `count` values of a MAVLink wire type ("float", "uint16_t", ...), for
    extension fields newer than the dialect (e.g. SET_ATTITUDE_TARGET.thrust_body, float[3])."""
    return struct.Struct(f"<{count}{_TYPE_CODES[mavlink_type]}")
