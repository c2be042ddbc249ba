"""MAVLink 1/2 framing: header-only parse, CRC-16/MCRF4XX with CRC_EXTRA, splitting, repacking, signing.

Nothing here builds pymavlink message objects at run time: the dialect
(`pymavlink.dialects.v20.ardupilotmega`, a superset of common) is read once at import into `MESSAGES`,
a table msgid -> `MsgInfo` (crc_extra, min/max payload length, offsets of target_system and
target_component). Frames travel as the `bytes` that arrived.

Wire layout (little endian):

* MAVLink 1: ``FE len seq sysid compid msgid payload[len] crc16``                      (6 + len + 2 bytes)
* MAVLink 2: ``FD len incompat compat seq sysid compid msgid[3] payload[len] crc16 [signature 13]``
  (10 + len + 2 [+ 13] bytes). incompat flag 0x01 = signed. Trailing zero bytes of a v2 payload are
  truncated by senders (never below 1 byte); a missing byte reads as 0. A frame with any other incompat
  flag cannot be understood and is dropped whole (MAVLink spec; pymavlink does the same).

The CRC covers everything after the start byte up to the payload end, then the message's CRC_EXTRA
byte. Frames whose msgid is not in the dialect cannot be CRC-checked: they are accepted (mavlink-router
does the same, they may be newer messages) but counted, and accepted only when they end where the data
ends or where another start byte follows (so a false start byte in garbage does not swallow good frames).
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from dataclasses import dataclass
from typing import Any, NamedTuple

from gateway.mavlink import messages

STX_V1 = 0xFE
STX_V2 = 0xFD
IFLAG_SIGNED = 0x01
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
SIGNATURE_LEN = 13
MAX_FRAME_LEN = HEADER_LEN_V2 + 255 + 2 + SIGNATURE_LEN   # 280 bytes

_START_V1 = b"\xfe"
_START_V2 = b"\xfd"


@dataclass(frozen=True, slots=True)
class FrameHeader:
    """The fields of a MAVLink frame header (no payload decode)."""

    version: int          # 1 or 2
    payload_len: int      # bytes on the wire (v2: after zero truncation)
    incompat_flags: int   # v2 only (0 for v1)
    seq: int
    sysid: int
    compid: int
    msgid: int
    signed: bool          # v2 incompat flag 0x01: a 13-byte signature follows the CRC

    @property
    def header_len(self) -> int:
        """Bytes before the payload: 6 (v1) or 10 (v2)."""
        return HEADER_LEN_V2 if self.version == 2 else HEADER_LEN_V1

    @property
    def frame_len(self) -> int:
        """Total frame length in bytes, signature included."""
        return self.header_len + self.payload_len + 2 + (SIGNATURE_LEN if self.signed else 0)


class MsgInfo(NamedTuple):
    """What the router needs to know about one message id of the dialect."""

    msgid: int
    name: str
    crc_extra: int
    min_len: int               # payload bytes without extension fields (the MAVLink 1 length)
    max_len: int               # payload bytes with every extension field
    target_system_ofs: int     # byte offset of target_system in the payload, -1 if none
    target_component_ofs: int  # byte offset of target_component in the payload, -1 if none
    crc_extra_rev: bytes       # crc_extra with its bits reversed, 1 byte (for the fast CRC, see x25_crc)


# ----------------------------------------------------------------------------------------------- CRC
# CRC-16/MCRF4XX (poly 0x1021 reflected, init 0xFFFF, no final xor) is the bit-reflection of the
# CRC-CCITT that binascii.crc_hqx computes in C: reflect every input byte, run crc_hqx, reflect the
# 16-bit result. bytes.translate does the byte reflection in C too, so a CRC costs two C calls.
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


def x25_crc(data: bytes | bytearray | memoryview, crc_extra: int | None = None) -> int:
    """CRC-16/MCRF4XX of `data`, then of the CRC_EXTRA byte if given (MAVLink's checksum)."""
    c = crc_hqx(bytes(data).translate(_REV8), 0xFFFF)
    if crc_extra is not None:
        c = crc_hqx(_REV8[crc_extra:crc_extra + 1], c)
    return _rev16(c)


# ------------------------------------------------------------------------------------ dialect table
def _mavgen_crc_extra(name: str, fields: list[tuple[str, str, int]]) -> int:
    """CRC_EXTRA as mavgen computes it: over the name and the base (non-extension) fields."""
    text = bytearray((name + " ").encode())
    for fname, ftype, alen in fields:
        text += (ftype + " ").encode() + (fname + " ").encode()
        if alen:
            text.append(alen)
    c = x25_crc(text)
    return (c & 0xFF) ^ (c >> 8)


def _msg_info(cls: Any) -> MsgInfo:
    """Build the MsgInfo of one pymavlink message class.

    pymavlink does not mark extension fields, so the number of extensions is recovered: extensions
    are the tail that both field orders share (the base fields are sorted by type size on the wire,
    the extensions are not), and the CRC_EXTRA is computed over the base fields only, so the smallest
    tail length whose CRC_EXTRA matches the class's is the right one.
    """
    wire = messages.wire_fields(cls.id)
    ordered = [f.name for f in wire]
    declared: list[str] = list(cls.fieldnames)
    by_name = {f.name: f for f in wire}
    max_len = sum(f.size for f in wire)
    n = len(ordered)
    n_ext = None
    for e in range(n + 1):
        if declared[n - e:] != ordered[n - e:]:
            continue
        base = ordered[:n - e]
        elem = [by_name[f].size // max(1, by_name[f].length) for f in base]
        if elem != sorted(elem, reverse=True):
            continue
        fields = [(f, by_name[f].ctype, by_name[f].length) for f in base]
        if _mavgen_crc_extra(cls.msgname, fields) == cls.crc_extra:
            n_ext = e
            break
    min_len = max_len if n_ext is None else sum(by_name[f].size for f in ordered[:n - n_ext])
    return MsgInfo(
        msgid=cls.id, name=cls.msgname, crc_extra=cls.crc_extra, min_len=min_len, max_len=max_len,
        target_system_ofs=by_name["target_system"].offset if "target_system" in by_name else -1,
        target_component_ofs=by_name["target_component"].offset if "target_component" in by_name else -1,
        crc_extra_rev=_REV8[cls.crc_extra:cls.crc_extra + 1],
    )


MESSAGES: dict[int, MsgInfo] = {mid: _msg_info(cls) for mid, cls in messages.dialect.mavlink_map.items()}
"""msgid -> MsgInfo for every message of the ardupilotmega dialect (common included)."""


# ------------------------------------------------------------------------------------ header access
def parse_header(frame: bytes | bytearray | memoryview) -> FrameHeader:
    """Header of a complete frame (as returned by FrameSplitter). Raises ValueError if not a frame."""
    if len(frame) < 1:
        raise ValueError("empty frame")
    stx = frame[0]
    if stx == STX_V2:
        if len(frame) < HEADER_LEN_V2:
            raise ValueError("truncated MAVLink 2 header")
        flags = frame[2]
        return FrameHeader(2, frame[1], flags, frame[4], frame[5], frame[6],
                           frame[7] | (frame[8] << 8) | (frame[9] << 16), bool(flags & IFLAG_SIGNED))
    if stx == STX_V1:
        if len(frame) < HEADER_LEN_V1:
            raise ValueError("truncated MAVLink 1 header")
        return FrameHeader(1, frame[1], 0, frame[2], frame[3], frame[4], frame[5], False)
    raise ValueError(f"not a MAVLink start byte: 0x{stx:02x}")


def payload(frame: bytes, header: FrameHeader) -> bytes:
    """The payload bytes as on the wire (v2 zero truncation not undone)."""
    hl = header.header_len
    return bytes(frame[hl:hl + header.payload_len])


def full_payload(frame: bytes, header: FrameHeader) -> bytes:
    """The payload zero-extended to the message's full length (extensions included).

    For an unknown msgid, or a payload longer than this dialect knows (a newer dialect's extensions),
    the payload is returned as it is.
    """
    p = payload(frame, header)
    info = MESSAGES.get(header.msgid)
    if info is not None and len(p) < info.max_len:
        p += bytes(info.max_len - len(p))
    return p


def frame_payload(frame: bytes) -> bytes:
    """`full_payload` of a complete frame without building its FrameHeader (v1 or v2)."""
    if frame[0] == STX_V2:
        start, msgid = HEADER_LEN_V2, frame[7] | (frame[8] << 8) | (frame[9] << 16)
    else:
        start, msgid = HEADER_LEN_V1, frame[5]
    p = frame[start:start + frame[1]]
    info = MESSAGES.get(msgid)
    if info is not None and len(p) < info.max_len:
        p += bytes(info.max_len - len(p))
    return p


def _payload_byte(frame: bytes, header: FrameHeader, ofs: int) -> int | None:
    if ofs < 0:
        return None
    if ofs >= header.payload_len:
        return 0       # truncated away by MAVLink 2 zero truncation
    return frame[header.header_len + ofs]


def target_system(header: FrameHeader, frame: bytes) -> int | None:
    """The target_system field of messages that have one (0 = broadcast), else None."""
    info = MESSAGES.get(header.msgid)
    return None if info is None else _payload_byte(frame, header, info.target_system_ofs)


def target_component(header: FrameHeader, frame: bytes) -> int | None:
    """The target_component field of messages that have one (0 = broadcast), else None."""
    info = MESSAGES.get(header.msgid)
    return None if info is None else _payload_byte(frame, header, info.target_component_ofs)


def check_crc(frame: bytes, header: FrameHeader) -> bool | None:
    """True/False for a known msgid, None when the msgid is unknown (the CRC cannot be checked)."""
    info = MESSAGES.get(header.msgid)
    if info is None:
        return None
    end = header.header_len + header.payload_len
    return x25_crc(frame[1:end], info.crc_extra) == (frame[end] | (frame[end + 1] << 8))


# -------------------------------------------------------------------------------------- frame building
def build_frame(msgid: int, payload: bytes, sysid: int, compid: int, seq: int, version: int = 2,
                *, incompat_flags: int = 0, compat_flags: int = 0) -> bytes:
    """Encode a frame of a dialect message from its payload bytes (in wire order), unsigned (the signed
    flag is cleared; `gateway.mavlink.signing.sign` signs a frame).

    v2: trailing zeros are truncated (never below 1 byte). v1: the payload is sent as given (msgid must be
    < 256). Raises KeyError for a msgid outside the dialect (no CRC_EXTRA).
    """
    info = MESSAGES[msgid]
    if version == 1:
        if msgid > 255:
            raise ValueError(f"msgid {msgid} cannot be sent as MAVLink 1")
        body = bytes((len(payload), seq & 0xFF, sysid, compid, msgid)) + payload
        crc = x25_crc(body, info.crc_extra)
        return b"\xfe" + body + struct.pack("<H", crc)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    flags = incompat_flags & ~IFLAG_SIGNED
    body = bytes((plen, flags, compat_flags, seq & 0xFF, sysid, compid,
                  msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)) + payload[:plen]
    return b"\xfd" + body + struct.pack("<H", x25_crc(body, info.crc_extra))


def repack(frame: bytes, header: FrameHeader, new_payload: bytes) -> bytes:
    """Re-encode `frame` with `new_payload`, keeping version, seq, ids and compat flags.

    The CRC is recomputed. MAVLink 2: trailing zeros are truncated again (never below 1 byte); the
    signature is dropped and the signed flag cleared (the runner signs anew for a signing vehicle:
    `gateway.mavlink.signing`). MAVLink 1 stays MAVLink 1 with the original
    payload length (extension bytes beyond it cannot travel in v1 and are cut; shorter payloads are
    zero-padded). Raises KeyError for a msgid outside the dialect.
    """
    if header.version == 1:
        p = bytes(new_payload[:header.payload_len]).ljust(header.payload_len, b"\0")
        return build_frame(header.msgid, p, header.sysid, header.compid, header.seq, version=1)
    return build_frame(header.msgid, bytes(new_payload), header.sysid, header.compid, header.seq, 2,
                       incompat_flags=header.incompat_flags, compat_flags=frame[3])


# --------------------------------------------------------------------------------------- splitting
RawFrame = tuple[bytes, int, int, "MsgInfo | None"]
"""(frame bytes, msgid, sysid, MsgInfo or None for an unknown msgid): the router's hot-path form."""


class FrameSplitter:
    """Cuts byte data into whole MAVLink frames, checking the CRC when the msgid is known.

    `stream=True` (TCP, serial): a frame may be split across feeds; the incomplete tail is kept.
    `stream=False` (UDP): every feed is one datagram; an incomplete frame at its end is malformed.

    Counters:
      malformed:      malformed stretches: each maximal run of bytes between accepted frames that is
                      not a frame (garbage, a bad-CRC frame, a truncated frame, any mix of them) counts
                      once. A false start byte is resynchronised one byte after it, so it never hides
                      a good frame behind it.
      bad_crc:        candidate frames of a known msgid whose CRC failed (false starts included)
      truncated:      datagrams ending in the middle of a candidate frame
      garbage_bytes:  bytes skipped
      unknown_msgid:  frames accepted without a CRC check (msgid not in the dialect)
      unknown_incompat: MAVLink 2 frames dropped whole for an incompat flag other than 0x01 (signed):
                      whole means header + payload + CRC (+ signature when 0x01 is set too), so no frame
                      hidden in their payload is extracted. A candidate is such a frame when it is
                      complete and its CRC is valid (unknown msgid: the unknown_msgid rule); otherwise
                      it is a false start (bad_crc / truncated, resynchronised one byte after). Stream
                      mode waits for the whole declared length before deciding. Their bytes count in
                      garbage_bytes and in malformed like any other stretch.
      frames:         frames accepted
    """

    __slots__ = ("stream", "malformed", "bad_crc", "truncated", "garbage_bytes", "unknown_msgid",
                 "unknown_incompat", "frames", "_pending", "_in_bad")

    def __init__(self, stream: bool = True) -> None:
        self.stream = stream
        self.malformed = 0
        self.bad_crc = 0
        self.truncated = 0
        self.garbage_bytes = 0
        self.unknown_msgid = 0
        self.unknown_incompat = 0
        self.frames = 0
        self._pending = b""
        self._in_bad = False

    def feed_raw(self, data: bytes | bytearray | memoryview) -> list[RawFrame]:
        """Whole frames found in `data` (plus what earlier feeds left, in stream mode), without building
        FrameHeader objects (see parse_header): [(frame, msgid, sysid, MsgInfo|None)]."""
        if self.stream:
            buf = self._pending + data if self._pending else bytes(data)
            self._pending = b""
        else:
            buf = data if type(data) is bytes else bytes(data)
            # fast path: the usual datagram, one unsigned MAVLink 2 frame of a known message
            n = len(buf)
            if n >= 12 and buf[0] == STX_V2 and buf[2] == 0 and buf[1] + 12 == n:
                msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
                info = MESSAGES.get(msgid)
                if info is not None:
                    t = buf.translate(_REV8)
                    if crc_hqx(info.crc_extra_rev, crc_hqx(t[1:n - 2], 0xFFFF)) == ((t[n - 2] << 8) | t[n - 1]):
                        self.frames += 1
                        return [(buf, msgid, buf[5], info)]
            self._in_bad = False
        out: list[RawFrame] = []
        n = len(buf)
        i = 0
        tbuf: bytes | None = None          # buf with every byte bit-reflected, for the CRC
        table = MESSAGES
        stream = self.stream
        while i < n:
            stx = buf[i]
            if stx == STX_V2:
                hl = HEADER_LEN_V2
            elif stx == STX_V1:
                hl = HEADER_LEN_V1
            else:
                j = self._next_start(buf, i + 1)
                self.garbage_bytes += j - i
                self._bad()
                i = j
                continue
            if n - i < hl:
                if stream:
                    break
                self.truncated += 1
                self._skip_one()
                i += 1
                continue
            plen = buf[i + 1]
            if hl == HEADER_LEN_V2:
                flags = buf[i + 2]
                unknown_flags = flags & ~IFLAG_SIGNED    # set: a frame to drop whole, once it is one
                flen = 12 + plen + (SIGNATURE_LEN if flags & IFLAG_SIGNED else 0)
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                sysid = buf[i + 5]
            else:
                unknown_flags = 0
                flen = 8 + plen
                msgid = buf[i + 5]
                sysid = buf[i + 3]
            end = i + flen
            if end > n:
                if stream and (unknown_flags or not self._later_frame(buf, i + 1)):
                    break
                if not stream:
                    self.truncated += 1
                self._skip_one()
                i += 1
                continue
            info = table.get(msgid)
            if info is not None:
                if tbuf is None:
                    tbuf = buf.translate(_REV8)
                c = crc_hqx(info.crc_extra_rev, crc_hqx(tbuf[i + 1:i + hl + plen], 0xFFFF))
                k = i + hl + plen
                if c != ((tbuf[k] << 8) | tbuf[k + 1]):
                    self.bad_crc += 1
                    self._skip_one()
                    i += 1
                    continue
            elif end < n and buf[end] != STX_V2 and buf[end] != STX_V1:
                self._skip_one()
                i += 1
                continue
            if unknown_flags:
                self._drop_unknown_incompat(flen)
                i = end
                continue
            if info is None:
                self.unknown_msgid += 1
            out.append((buf if flen == n else buf[i:end], msgid, sysid, info))
            self._in_bad = False
            i = end
        if i < n:
            self._pending = buf[i:]
        self.frames += len(out)
        return out

    def _bad(self) -> None:
        if not self._in_bad:
            self._in_bad = True
            self.malformed += 1

    def _skip_one(self) -> None:
        self.garbage_bytes += 1
        self._bad()

    def _drop_unknown_incompat(self, frame_len: int) -> None:
        self.unknown_incompat += 1
        self.garbage_bytes += frame_len
        self._bad()

    @staticmethod
    def _next_start(buf: bytes, start: int) -> int:
        a = buf.find(_START_V2, start)
        b = buf.find(_START_V1, start)
        if a < 0:
            return len(buf) if b < 0 else b
        return a if b < 0 or a < b else b

    @staticmethod
    def _later_frame(buf: bytes, start: int) -> bool:
        """True if a complete, CRC-valid frame of a known msgid starts at or after `start`.

        Used in stream mode when a candidate frame is still incomplete: if a valid frame lies inside
        its would-be span, the candidate was a false start and must not hold that frame back. A frame
        with an unknown incompat flag counts (it is a frame, which feed_raw then drops whole).
        """
        n = len(buf)
        i = FrameSplitter._next_start(buf, start)
        while i < n:
            hl = HEADER_LEN_V2 if buf[i] == STX_V2 else HEADER_LEN_V1
            if n - i >= hl:
                plen = buf[i + 1]
                if hl == HEADER_LEN_V2:
                    msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                    sig = SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0
                else:
                    msgid, sig = buf[i + 5], 0
                info = MESSAGES.get(msgid)
                k = i + hl + plen
                if info is not None and k + 2 + sig <= n:
                    if x25_crc(buf[i + 1:k], info.crc_extra) == (buf[k] | (buf[k + 1] << 8)):
                        return True
            i = FrameSplitter._next_start(buf, i + 1)
        return False
