"""Payload fields of the dialect for the few frames the simulator reads or writes as bytes, derived from
pymavlink's own definitions (each message class's layout, `unpacker.format`, in MAVLink wire order), never
typed by hand. The simulator takes its payloads, message ids and enums from pymavlink's dialect, not from
the gateway's codec (`gateway.mavlink.messages`): the simulator stands in for the vehicle the gateway is
tested against, so it shares none of the gateway's code on the wire (a codec mistake in the gateway must
show as a disagreement with the vehicle, not be mirrored by it).

Fields newer than the dialect (pymavlink 2.4.50) are declared once here, after the dialect's fields, as the
MAVLink XML appends extensions: `THRUST_BODY` (SET_ATTITUDE_TARGET.thrust_body, float[3]).
"""

from __future__ import annotations

import re
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")


def field(msg_class: Any, name: str) -> tuple[int, struct.Struct]:
    """(byte offset, struct of the field) of field `name` in the payload of pymavlink message class
    `msg_class` (arrays whole: `q` is one '<4f')."""
    offset = 0
    tokens = _TOKEN.findall(msg_class.unpacker.format.lstrip("<"))
    for fname, (count, code) in zip(msg_class.ordered_fieldnames, tokens):
        s = struct.Struct("<" + count + code)
        if fname == name:
            return offset, s
        offset += s.size
    raise KeyError(f"{msg_class.msgname} has no field {name}")


def pack(msg_class: Any, **fields: Any) -> bytes:
    """The payload of `msg_class` with `fields` by name (every field given; arrays as sequences, char[] as
    bytes), in the dialect's wire order."""
    values: list[Any] = []
    tokens = _TOKEN.findall(msg_class.unpacker.format.lstrip("<"))
    for fname, (count, code) in zip(msg_class.ordered_fieldnames, tokens):
        if count and code != "s":
            values.extend(fields[fname])
        else:
            values.append(fields[fname])
    return msg_class.unpacker.pack(*values)


SET_ATTITUDE_TARGET = mavlink.MAVLink_set_attitude_target_message
THRUST_BODY_OFFSET = SET_ATTITUDE_TARGET.unpacker.size   # the extension follows the dialect's last field
THRUST_BODY = struct.Struct("<3f")                       # float[3]: x, y, z (normalised, NED)
