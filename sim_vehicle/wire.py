"""MAVLink 2 frames packed and unpacked as pymavlink does it, without its per-byte parser and per-frame
objects: the simulator's hot path (sim_vehicle.mavlink_io) and the clients' (altguard_tools.client).

`FramePacker.pack(msg, seq, sysid, compid)` gives `msg.pack(mav)`'s bytes for an unsigned MAVLink 2 frame.
`FrameDecoder.decode(frame)` gives what `MAVLink.decode(bytearray(frame))` gives for an unsigned, valid
MAVLink 2 frame of a known message (the same class, fields, header, `_msgbuf`, `_payload`, `_crc`), and None
for anything else (MAVLink 1, signed, bad CRC, unknown id, short): the caller then asks pymavlink, so
errors, counters and signing stay pymavlink's. `FrameDecoder.parse_datagram(parser, data)` is
`parser.parse_buffer(data)` for a parser with nothing buffered and no signing, for a datagram of such
frames, else None. tests/test_sim_wire.py compares them with pymavlink over every message of the dialect.

The CRC (CRC-16/MCRF4XX) is binascii.crc_hqx (CRC-CCITT, in C) on the bit-reflected bytes, reflected back.
"""

from __future__ import annotations

import operator
import os
import re
import struct
from binascii import crc_hqx
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_ZERO = b"\x00"
_CRC = struct.Struct("<H")
_STX_V2 = 0xFD


_FORMAT_ITEM = re.compile(r"(\d*)([a-zA-Z?])")


def _compiled_arrange(fmt: str, slots: list[tuple[int, int]]) -> Callable[[tuple], list] | None:
    """The array branch of `FrameDecoder._spec`'s `arrange` written out for one message (no loop, no type
    tests per frame): which unpacked items are bytes is known from the struct format `fmt` ("50s": one
    bytes item; "4f": four numbers). None when the format is not understood (the loop is used)."""
    if fmt[:1] in "<>!=@":
        fmt = fmt[1:]
    is_bytes: list[bool] = []
    pos = 0
    for m in _FORMAT_ITEM.finditer(fmt):
        if m.start() != pos:
            return None
        pos = m.end()
        count = int(m.group(1) or 1)
        is_bytes.extend([True] if m.group(2) == "s" else [m.group(2) == "c"] * count)
    if pos != len(fmt):
        return None
    parts = []
    for tip, length in slots:
        if tip >= len(is_bytes) or tip + length > len(is_bytes):
            return None
        if is_bytes[tip]:
            parts.append(f"t[{tip}].rstrip(_ZERO)")
        elif length == 1:
            parts.append(f"t[{tip}]")
        else:
            parts.append("[" + ", ".join(f"t[{k}]" for k in range(tip, tip + length)) + "]")
    return eval("lambda t: [" + ", ".join(parts) + "]", {"_ZERO": _ZERO})   # noqa: S307 (our own text)


def _maker(cls: type) -> Callable[..., Any] | None:
    """A function making the message `cls(*args)` that `FrameDecoder._decode` then fills in (header,
    payload, buffer, CRC, unsigned), without pymavlink's constructors: the object's attribute dictionary
    written at once, in the constructor's order. Only for a class whose constructor is seen to do exactly
    that (no char fields; checked here on a made message); None: the constructor is used."""
    if "char" in cls.fieldtypes:
        return None
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    names = tuple(cls.fieldnames)
    try:
        sample = cls(*[[0] * lengths[n] if lengths[n] else 0 for n in names])
    except Exception:
        return None
    keys = list(vars(sample))
    head = ["_header", "_payload", "_msgbuf", "_crc", "_fieldnames", "_type", "_signed", "_link_id",
            "_instances", "_instance_field", "_instance_offset"]
    if keys != head + list(names):
        return None
    fixed = {"_fieldnames": sample._fieldnames, "_type": sample._type, "_link_id": sample._link_id,
             "_instances": sample._instances, "_instance_field": sample._instance_field,
             "_instance_offset": sample._instance_offset}
    if any(getattr(sample, k) is not v for k, v in fixed.items()) or not all(
            isinstance(v, (str, int, list)) or v is None for v in fixed.values()):
        return None
    new = object.__new__
    fieldnames, type_, link_id, instances, instance_field, instance_offset = fixed.values()
    fields = ", ".join(f"{n!r}: a[{k}]" for k, n in enumerate(names))
    namespace = {"new": new, "cls": cls, "fieldnames": fieldnames, "type_": type_, "link_id": link_id,
                 "instances": instances, "instance_field": instance_field, "instance_offset": instance_offset}
    exec("def make(header, payload, msgbuf, crc, a):\n"          # noqa: S102 (our own text)
         "    msg = new(cls)\n"
         "    msg.__dict__ = {'_header': header, '_payload': payload, '_msgbuf': msgbuf, '_crc': crc,\n"
         "                    '_fieldnames': fieldnames, '_type': type_, '_signed': False, '_link_id': link_id,\n"
         "                    '_instances': instances, '_instance_field': instance_field,\n"
         f"                    '_instance_offset': instance_offset, {fields}}}\n"
         "    return msg\n", namespace)
    return namespace["make"]


_PACK_SPECS: dict[type, tuple[Callable[[Any], tuple], Any, bytes, bytes]] = {}
_PACK_ARG_SPECS: dict[type, tuple[Callable[[tuple], tuple], Any, bytes, bytes]] = {}
_DECODE_SPECS: dict[int, tuple | None] = {}


class FramePacker:
    """MAVLink 2 frames, unsigned, packed as pymavlink's `msg.pack(mav)` packs them: the message class's
    struct, its fields in wire order, trailing zeros cut (one byte kept), the CRC with the class's CRC_EXTRA."""

    def __init__(self) -> None:
        # one table per process, shared by every packer: a spec is a function of the class alone (a world
        # per scenario would otherwise make them all again)
        self._specs = _PACK_SPECS
        self._arg_specs = _PACK_ARG_SPECS

    def pack(self, msg: Any, seq: int, sysid: int, compid: int) -> bytes:
        cls = msg.__class__
        spec = self._specs.get(cls)
        if spec is None:
            spec = self._specs[cls] = self._spec(cls)
        values, unpacker, msgid, extra = spec
        payload = unpacker.pack(*values(msg)).rstrip(_ZERO) or _ZERO
        body = bytes((len(payload), 0, 0, seq, sysid, compid)) + msgid + payload
        crc = crc_hqx(extra, crc_hqx(body.translate(_REV8), 0xFFFF))
        return b"\xfd" + body + _CRC.pack((_REV8[crc & 0xFF] << 8) | _REV8[crc >> 8])

    def pack_args(self, cls: type, args: tuple, seq: int, sysid: int, compid: int) -> bytes:
        """`pack(cls(*args), ...)` without making the message: `args` are the class's constructor arguments
        (numeric fields only, arrays as sequences; `pack_args_supported(cls)`)."""
        spec = self._arg_specs.get(cls)
        if spec is None:
            spec = self._arg_specs[cls] = self._arg_spec(cls)
        values, unpacker, msgid, extra = spec
        payload = unpacker.pack(*values(args)).rstrip(_ZERO) or _ZERO
        body = bytes((len(payload), 0, 0, seq, sysid, compid)) + msgid + payload
        crc = crc_hqx(extra, crc_hqx(body.translate(_REV8), 0xFFFF))
        return b"\xfd" + body + _CRC.pack((_REV8[crc & 0xFF] << 8) | _REV8[crc >> 8])

    @staticmethod
    def pack_args_supported(cls: type) -> bool:
        """Whether `pack_args` takes `cls`: no char fields (pymavlink keeps those as `_NAME_raw`)."""
        return "char" not in cls.fieldtypes

    @staticmethod
    def _arg_spec(cls: type) -> tuple[Callable[[tuple], tuple], Any, bytes, bytes]:
        # the constructor's arguments are in declaration order (`fieldnames`), the wire in `ordered_fieldnames`
        assert FramePacker.pack_args_supported(cls), f"{cls.__name__}: char fields"
        index = {n: k for k, n in enumerate(cls.fieldnames)}
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        parts = []
        for n in cls.ordered_fieldnames:
            k = index[n]
            parts.append(f"*a[{k}]" if lengths[n] else f"a[{k}]")
        values = eval("lambda a: (" + ", ".join(parts) + ",)")       # noqa: S307 (our own text)
        msgid = cls.id
        return (values, cls.unpacker, bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)),
                _REV8[cls.crc_extra:cls.crc_extra + 1])

    @staticmethod
    def _spec(cls: type) -> tuple[Callable[[Any], tuple], Any, bytes, bytes]:
        # numeric arrays go flat into the struct; a char field is one bytes value ("50s"), which pymavlink
        # keeps as `_NAME_raw` (NAME is its text)
        kinds = dict(zip(cls.fieldnames, cls.fieldtypes))       # fieldtypes: declaration order
        arrays = [n for n, length in zip(cls.ordered_fieldnames, cls.array_lengths)
                  if length and kinds[n] != "char"]
        names = [f"_{n}_raw" if kinds[n] == "char" else n for n in cls.ordered_fieldnames]
        get = operator.attrgetter(*names)
        if arrays:
            def values(msg: Any) -> tuple:
                out: list = []
                for name in names:
                    v = getattr(msg, name)
                    if name in arrays:
                        out.extend(v)
                    else:
                        out.append(v)
                return tuple(out)
        elif len(names) == 1:
            def values(msg: Any) -> tuple:
                return (get(msg),)
        else:
            values = get
        msgid = cls.id
        return (values, cls.unpacker, bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)),
                _REV8[cls.crc_extra:cls.crc_extra + 1])


class FrameDecoder:
    """Unsigned MAVLink 2 frames of known messages decoded as pymavlink decodes them (module docstring)."""

    def __init__(self) -> None:
        self._specs = _DECODE_SPECS          # shared by every decoder (a function of the message id alone)

    def decode(self, frame: bytes | bytearray) -> Any:
        """The message of one whole frame, or None (ask pymavlink)."""
        n = len(frame)
        if n < 12 or frame[0] != _STX_V2 or frame[2] or frame[1] + 12 != n:
            return None
        return self._decode(frame, 0, n)

    def parse_datagram(self, parser: Any, data: bytes | bytearray) -> list[Any] | None:
        """`parser.parse_buffer(data)` (its byte counters kept) when `parser` holds no partial frame and no
        signing key and `data` is whole valid unsigned MAVLink 2 frames of known messages; else None."""
        if parser.buf_index != len(parser.buf) or parser.signing.secret_key is not None:
            return None
        out = []
        i, n = 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != _STX_V2 or data[i + 2]:
                return None
            end = i + 12 + data[i + 1]
            if end > n:
                return None
            msg = self._decode(data, i, end)
            if msg is None:
                return None
            out.append(msg)
            i = end
        if not out:
            return None
        parser.total_bytes_received += n
        parser.total_packets_received += len(out)
        return out

    def fields(self, frame: bytes) -> tuple | None:
        """The payload's values of one whole unsigned MAVLink 2 frame of a known message whose CRC checks, as
        its unpacker gives them (wire order, arrays flat; the payload zero-extended or cut to the dialect's
        length as `decode` does), without the message object; None otherwise (ask `decode`)."""
        n = len(frame)
        if n < 12 or frame[0] != _STX_V2 or frame[2] or frame[1] + 12 != n:
            return None
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        spec = self._specs.get(msgid, False)
        if spec is False:
            spec = self._specs[msgid] = self._spec(msgid)
        if spec is None:
            return None
        unpacker, size, extra = spec[1], spec[2], spec[3]
        crc = frame[n - 2] | (frame[n - 1] << 8)
        c = crc_hqx(extra, crc_hqx(frame[1:n - 2].translate(_REV8), 0xFFFF))
        if crc != (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]:
            return None
        mlen = n - 12
        payload = frame[10:n - 2]
        if mlen < size:
            payload += bytes(size - mlen)
        elif mlen > size:
            payload = payload[:size]
        try:
            return unpacker.unpack(payload)
        except Exception:
            return None

    def _decode(self, buf: bytes | bytearray, i: int, end: int) -> Any:
        msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
        spec = self._specs.get(msgid, False)
        if spec is False:
            spec = self._specs[msgid] = self._spec(msgid)
        if spec is None:
            return None
        cls, unpacker, size, extra, arrange, make = spec
        crc = buf[end - 2] | (buf[end - 1] << 8)
        c = crc_hqx(extra, crc_hqx(bytes(buf[i + 1:end - 2]).translate(_REV8), 0xFFFF))
        if crc != (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]:
            return None
        mlen = end - i - 12
        payload = bytes(buf[i + 10:end - 2])
        if mlen < size:
            payload += bytes(size - mlen)
        elif mlen > size:
            payload = payload[:size]
        msgbuf = bytearray(buf[i:end])
        header = mavlink.MAVLink_header(msgid, 0, buf[i + 3], mlen, buf[i + 4], buf[i + 5], buf[i + 6])
        try:
            args = arrange(unpacker.unpack(payload))
            if make is not None:
                return make(header, msgbuf[6:-2], msgbuf, crc, args)
            msg = cls(*args)
        except Exception:
            return None
        msg._signed = False
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6:-2]
        msg._crc = crc
        msg._header = header
        return msg

    @staticmethod
    def _spec(msgid: int) -> tuple | None:
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            return None
        order_map, len_map = list(cls.orders), list(cls.lengths)
        # the constructor's arguments are in declaration order; char fields (bytes) lose trailing NULs
        chars = [k for k, kind in enumerate(cls.fieldtypes) if kind == "char"]
        if sum(len_map) == len(len_map):                 # no arrays: fields by `orders`
            pick = operator.itemgetter(*order_map) if len(order_map) > 1 else None

            def arrange(t: tuple) -> Any:
                out = pick(t) if pick is not None else (t[order_map[0]],)
                if chars:
                    out = list(out)
                    for k in chars:
                        out[k] = out[k].rstrip(_ZERO)
                return out
        else:                                           # arrays: (offset, length) per field
            slots = [(sum(len_map[:o]), len_map[o]) for o in order_map]
            arrange = _compiled_arrange(cls.unpacker.format, slots)
        if arrange is None:

            def arrange(t: tuple) -> Any:
                out: list = []
                for tip, length in slots:
                    v = t[tip]
                    if length == 1 or isinstance(v, bytes):
                        out.append(v.rstrip(_ZERO) if isinstance(v, bytes) else v)
                    else:
                        out.append(list(t[tip:tip + length]))
                return out
        return (cls, cls.unpacker, cls.unpacker.size, _REV8[cls.crc_extra:cls.crc_extra + 1], arrange,
                _maker(cls))
