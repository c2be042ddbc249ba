"""gateway.mavlink.frames: dialect table, CRC, header parse, splitting (datagram and stream), repack, signing."""

from __future__ import annotations

import os
import random
import re
import struct
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator import mavparse
from pymavlink.generator.mavcrc import x25crc

from gateway.mavlink import frames as F
from gateway.mavlink import signing

RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
          "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
          "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
MSG_CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)


def random_message(rng: random.Random, cls: type) -> mavlink.MAVLink_message:
    """A message of class `cls` with random field values (zeros are frequent, to exercise truncation)."""
    alen = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    args: list[object] = []
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = alen[fname]

        def one() -> object:
            if ftype in ("float", "double"):
                return rng.choice([0.0, rng.uniform(-1e3, 1e3)])
            lo, hi = RANGES[ftype]
            return rng.choice([0, rng.randint(lo, hi)])

        if ftype == "char":
            args.append(bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, n + 1))) if n else b"a")
        elif n:
            args.append([one() for _ in range(n)])
        else:
            args.append(one())
    return cls(*args)


def encoder(sysid: int = 1, compid: int = 1, key: bytes | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = 3
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1234567
    return mav


def decoder(key: bytes | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = False
    if key is not None:
        mav.signing.secret_key = key
    return mav


def heartbeat(seq: int = 0, sysid: int = 1) -> bytes:
    mav = encoder(sysid)
    mav.seq = seq
    return mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav)


def split(sp: F.FrameSplitter, data: bytes) -> list[tuple[F.FrameHeader, bytes]]:
    """feed_raw, with each frame's parsed header."""
    return [(F.parse_header(f), f) for f, *_ in sp.feed_raw(data)]


def attitude_target(thrust: float = 0.5, target: int = 1, mav: mavlink.MAVLink | None = None,
                    v1: bool = False) -> bytes:
    mav = mav or encoder(255, 190)
    return mav.set_attitude_target_encode(1000, target, 1, 7, [1, 0, 0, 0], 0.1, 0, 0, thrust).pack(
        mav, force_mavlink1=v1)


# ----------------------------------------------------------------------------------- dialect table
def _xml_messages() -> dict[int, object]:
    root = Path(mavlink.__file__).with_name("ardupilotmega.xml")
    todo, seen, out = [root], set(), {}
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        xml = mavparse.MAVXML(str(path), mavparse.PROTOCOL_2_0)
        out.update({m.id: m for m in xml.message})
        todo += [path.with_name(inc) for inc in re.findall(r"<include>(.*?)</include>", path.read_text())]
    return out


def test_table_matches_the_xml_definitions() -> None:
    xml = _xml_messages()
    assert set(xml) == set(F.MESSAGES)
    for mid, info in F.MESSAGES.items():
        m = xml[mid]
        assert (info.name, info.crc_extra) == (m.name, m.crc_extra)
        assert (info.min_len, info.max_len) == (m.wire_min_length, m.wire_length), m.name
        ts = m.target_system_ofs if "target_system" in m.fieldnames else -1
        tc = m.target_component_ofs if "target_component" in m.fieldnames else -1
        assert (info.target_system_ofs, info.target_component_ofs) == (ts, tc), m.name


@given(st.binary(max_size=300), st.integers(0, 255))
def test_crc_matches_pymavlink(data: bytes, extra: int) -> None:
    ref = x25crc(data)
    assert F.x25_crc(data) == ref.crc
    ref.accumulate(bytes([extra]))
    assert F.x25_crc(data, extra) == ref.crc


# ------------------------------------------------------------------------------------------ parsing
@pytest.mark.parametrize("v1", [False, True])
def test_every_dialect_message_parses_and_checks(v1: bool) -> None:
    rng = random.Random(7)
    mav = encoder(42, 17)
    classes = [c for c in MSG_CLASSES if not v1 or c.id < 256]
    encoded = [random_message(rng, c).pack(mav, force_mavlink1=v1) for c in classes]
    sp = F.FrameSplitter(stream=True)
    got = split(sp, b"".join(encoded))
    assert [f for _h, f in got] == encoded
    for (h, f), cls in zip(got, classes):
        assert (h.version, h.sysid, h.compid, h.msgid, h.signed) == (1 if v1 else 2, 42, 17, cls.id, False)
        assert h.frame_len == len(f) and F.check_crc(f, h) is True
    assert sp.malformed == 0 and sp.unknown_msgid == 0


def test_header_fields_v1_and_v2() -> None:
    mav = encoder(7, 9)
    mav.seq = 200
    f2 = mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav)
    mav.seq = 201
    f1 = mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav, force_mavlink1=True)
    h2, h1 = F.parse_header(f2), F.parse_header(f1)
    assert h2 == F.FrameHeader(2, 9, 0, 200, 7, 9, 0, False) and h2.header_len == 10
    assert h1 == F.FrameHeader(1, 9, 0, 201, 7, 9, 0, False) and h1.header_len == 6
    with pytest.raises(ValueError):
        F.parse_header(b"\x00\x01")


def test_signed_frames_parse_and_pass_unchanged() -> None:
    key = bytes(range(32))
    mav = encoder(1, 1, key=key)
    frames = [mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav), attitude_target(mav=mav)]
    sp = F.FrameSplitter(stream=False)
    for f in frames:
        ((h, out),) = split(sp, f)
        assert out == f and h.signed and h.incompat_flags == F.IFLAG_SIGNED
        assert h.frame_len == len(f) == 10 + h.payload_len + 2 + 13
    assert sp.malformed == 0


def test_bad_crc_is_dropped_counted_and_resynchronised() -> None:
    good = [heartbeat(i) for i in range(3)]
    bad = bytearray(attitude_target())
    bad[15] ^= 0x55
    sp = F.FrameSplitter(stream=False)
    got = sp.feed_raw(good[0] + bytes(bad) + good[1] + good[2])
    assert [f for f, *_ in got] == good
    assert sp.malformed == 1 and sp.bad_crc >= 1


def test_garbage_runs_counted_once_each() -> None:
    a, b, c = heartbeat(1), heartbeat(2), heartbeat(3)
    sp = F.FrameSplitter(stream=False)
    got = sp.feed_raw(b"junk!" + a + b"\x00\x01\x02" + b + c + b"tail")
    assert [f for f, *_ in got] == [a, b, c]
    assert sp.malformed == 3
    assert sp.garbage_bytes == 5 + 3 + 4


def test_false_start_in_garbage_does_not_swallow_next_frame() -> None:
    good = attitude_target()
    # 0xFD claiming a 200-byte payload of an unknown msgid, then 0xFE claiming a known one (bad CRC)
    garbage = b"\xfd\xc8\x00\x00\x05\x01\x01\xff\xff\xff" + b"\xfe\x20\x00\x01\x01\x00xyz"
    for stream in (False, True):
        sp = F.FrameSplitter(stream=stream)
        got = sp.feed_raw(heartbeat() + garbage + good)
        assert [f for f, *_ in got] == [heartbeat(), good], stream
        assert sp.malformed == 1


def test_truncated_datagram_frame_is_malformed() -> None:
    a, b = heartbeat(1), attitude_target()
    sp = F.FrameSplitter(stream=False)
    got = sp.feed_raw(a + b[:-5])
    assert [f for f, *_ in got] == [a]
    assert sp.malformed == 1 and sp.truncated >= 1
    # the next datagram starts clean
    assert [f for f, *_ in sp.feed_raw(b)] == [b]


def test_stream_keeps_partial_frames() -> None:
    a, b = heartbeat(1), attitude_target()
    sp = F.FrameSplitter(stream=True)
    assert sp.feed_raw(a + b[:7]) == [(a, 0, 1, F.MESSAGES[0])]
    assert [f for f, *_ in sp.feed_raw(b[7:20])] == []
    assert [f for f, *_ in sp.feed_raw(b[20:])] == [b]
    assert sp.malformed == 0


def test_unknown_msgid_forwarded_without_crc_check_and_counted() -> None:
    payload = b"\x01\x02\x03"
    unknown = bytes([0xFD, 3, 0, 0, 9, 1, 1, 0x39, 0x30, 0x00]) + payload + b"\xaa\xbb"   # msgid 12345
    assert 12345 not in F.MESSAGES
    sp = F.FrameSplitter(stream=False)
    got = split(sp, heartbeat() + unknown + heartbeat())
    assert [f for _h, f in got] == [heartbeat(), unknown, heartbeat()]
    assert got[1][0].msgid == 12345 and F.check_crc(unknown, got[1][0]) is None
    assert sp.unknown_msgid == 1 and sp.malformed == 0
    # followed by something that is not a start byte, it is not trusted
    sp2 = F.FrameSplitter(stream=False)
    assert [f for f, *_ in sp2.feed_raw(unknown + b"zz" + heartbeat())] == [heartbeat()]
    assert sp2.malformed == 1


def container(incompat: int, signed: bool = False) -> tuple[bytes, bytes]:
    """(a HEARTBEAT with incompat flags `incompat` and a valid CRC whose payload holds a whole valid
    SET_ATTITUDE_TARGET frame, that hidden frame)."""
    hidden = attitude_target(thrust=0.9)
    hb_payload = F.payload(heartbeat(), F.parse_header(heartbeat()))
    frame = F.build_frame(0, hb_payload + hidden + b"\x01", 1, 1, 0, incompat_flags=incompat)
    if signed:
        frame = signing.sign(frame, bytes(32), 0, 1)
    assert frame[2] == incompat | (F.IFLAG_SIGNED if signed else 0) and hidden in frame
    return frame, hidden


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("stream", [False, True])
def test_unknown_incompat_flag_drops_the_whole_frame(stream: bool, signed: bool) -> None:
    box, hidden = container(0x02, signed)
    assert len(box) == 10 + 9 + len(hidden) + 1 + 2 + (13 if signed else 0)
    a, b = heartbeat(1), attitude_target(thrust=0.3)
    sp = F.FrameSplitter(stream=stream)
    assert sp.feed_raw(box) == []
    assert [f for f, *_ in sp.feed_raw(a + box + b + box + box + a)] == [a, b, a]
    assert (sp.unknown_incompat, sp.malformed, sp.garbage_bytes) == (4, 3, 4 * len(box))
    assert (sp.bad_crc, sp.truncated, sp.unknown_msgid, sp.frames) == (0, 0, 0, 3)
    ref = mavlink.MAVLink(None)                   # pymavlink drops it whole too
    ref.robust_parsing = True
    assert [m.get_type() for m in ref.parse_buffer(box + b)] == ["BAD_DATA", "SET_ATTITUDE_TARGET"]


def test_unknown_incompat_frame_split_anywhere_in_a_stream_hides_nothing() -> None:
    box, _hidden = container(0x80)
    a = heartbeat(1)
    data = a + box + a
    for cut in range(len(data) + 1):
        for cut2 in (cut, min(cut + 7, len(data))):
            sp = F.FrameSplitter(stream=True)
            got = [f for piece in (data[:cut], data[cut:cut2], data[cut2:]) for f, *_ in sp.feed_raw(piece)]
            assert got == [a, a], (cut, cut2)
            assert (sp.unknown_incompat, sp.malformed) == (1, 1)


def test_unknown_incompat_frame_behind_a_false_start_in_a_stream() -> None:
    """An incomplete false start does not hold back a later unknown-incompat frame (it is a frame), and
    the frame hidden in that one's payload is not found either."""
    box, _hidden = container(0x02)
    a = heartbeat(1)
    sp = F.FrameSplitter(stream=True)
    got = [f for f, *_ in sp.feed_raw(a + b"\xfe\xff" + bytes(4) + box + a)]
    assert got == [a, a]
    assert sp.unknown_incompat == 1 and sp.malformed == 1 and sp.garbage_bytes == 6 + len(box)


def test_unknown_incompat_candidate_with_bad_crc_is_a_false_start() -> None:
    """A bad CRC means no frame, as for any candidate: resynchronised one byte after it, so a valid frame
    inside its span is found (a false start never swallows frames)."""
    box, hidden = container(0x02)
    bad = box[:-1] + bytes([box[-1] ^ 0xFF])
    a = heartbeat(1)
    for stream in (False, True):
        sp = F.FrameSplitter(stream=stream)
        assert [f for f, *_ in sp.feed_raw(a + bad + a)] == [a, hidden, a], stream
        assert (sp.unknown_incompat, sp.malformed) == (0, 2) and sp.bad_crc >= 1


_chunks = st.lists(st.integers(0, 4000), max_size=30)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), cuts=_chunks, garbage=st.booleans())
def test_stream_reassembly_at_any_split_points(seed: int, cuts: list[int], garbage: bool) -> None:
    rng = random.Random(seed)
    mav = encoder(3, 4, key=bytes(32) if rng.random() < 0.3 else None)
    frames = [random_message(rng, rng.choice(MSG_CLASSES)).pack(mav) for _ in range(rng.randrange(1, 25))]
    pieces = []
    for f in frames:
        if garbage and rng.random() < 0.3:
            pieces.append(bytes(rng.choice(b"abc\x00\x01") for _ in range(rng.randrange(1, 6))))
        pieces.append(f)
    data = b"".join(pieces)
    points = sorted({c % (len(data) + 1) for c in cuts})
    sp = F.FrameSplitter(stream=True)
    got = []
    last = 0
    for p in points + [len(data)]:
        got += [f for f, *_ in sp.feed_raw(data[last:p])]
        last = p
    assert got == frames
    assert sp.malformed == sum(1 for p in pieces if p not in frames)


# ------------------------------------------------------------------------------------- field access
def test_target_system_and_truncated_payloads() -> None:
    f = attitude_target(target=7)
    h = F.parse_header(f)
    assert F.target_system(h, f) == 7 and F.target_component(h, f) == 1
    assert F.target_system(F.parse_header(heartbeat()), heartbeat()) is None
    f1 = attitude_target(target=9, v1=True)
    assert F.target_system(F.parse_header(f1), f1) == 9
    # COMMAND_ACK: target_system is an extension at offset 8; zeros are truncated away in v2
    mav = encoder()
    ack0 = mav.command_ack_encode(400, 0, 0, 0, 0, 0).pack(mav)
    ack5 = mav.command_ack_encode(400, 0, 0, 0, 5, 0).pack(mav)
    h0, h5 = F.parse_header(ack0), F.parse_header(ack5)
    assert h0.payload_len < 9 and F.target_system(h0, ack0) == 0 and F.target_component(h0, ack0) == 0
    assert F.target_system(h5, ack5) == 5 and F.target_component(h5, ack5) == 0


def test_payload_and_full_payload() -> None:
    mav = encoder()
    ack = mav.command_ack_encode(400, 0, 0, 0, 0, 0).pack(mav)
    h = F.parse_header(ack)
    assert F.payload(ack, h) == ack[10:10 + h.payload_len]
    full = F.full_payload(ack, h)
    assert len(full) == 10 and full == struct.pack("<HBBiBB", 400, 0, 0, 0, 0, 0)


# ------------------------------------------------------------------------------------------- repack
def test_repack_round_trip_decoded_by_pymavlink() -> None:
    f = attitude_target(thrust=0.9)
    h = F.parse_header(f)
    p = bytearray(F.full_payload(f, h))
    struct.pack_into("<f", p, 32, 0.42)          # thrust: after time_boot_ms, q[4], 3 rates
    out = F.repack(f, h, bytes(p))
    msg = decoder().decode(bytearray(out))
    assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.thrust == pytest.approx(0.42)
    assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()) == (255, 190, h.seq)
    assert msg.target_system == 1 and msg.type_mask == 7 and list(msg.q) == [1, 0, 0, 0]


def test_repack_truncates_trailing_zeros_but_keeps_one_byte() -> None:
    f = attitude_target()
    h = F.parse_header(f)
    out = F.repack(f, h, bytes(F.MESSAGES[82].max_len))
    oh = F.parse_header(out)
    assert oh.payload_len == 1 and F.check_crc(out, oh)
    assert decoder().decode(bytearray(out)).thrust == 0.0
    p = bytearray(F.full_payload(f, h))
    p[-3:] = b"\0\0\0"                            # extensions/trailing bytes now zero
    out = F.repack(f, h, bytes(p))
    assert F.parse_header(out).payload_len == len(bytes(p).rstrip(b"\0"))


def test_repack_keeps_v1_as_v1() -> None:
    f = attitude_target(thrust=0.8, v1=True)
    h = F.parse_header(f)
    p = bytearray(F.full_payload(f, h))
    struct.pack_into("<f", p, 32, 0.3)
    out = F.repack(f, h, bytes(p) + b"\0" * 4)     # extra (extension) bytes cannot travel in v1
    assert out[0] == F.STX_V1 and len(out) == len(f)
    assert decoder().decode(bytearray(out)).thrust == pytest.approx(0.3)


def test_repack_of_signed_frame_drops_signature_without_key() -> None:
    key = bytes(range(32))
    f = attitude_target(mav=encoder(255, 190, key=key))
    h = F.parse_header(f)
    assert h.signed
    out = F.repack(f, h, F.full_payload(f, h))
    oh = F.parse_header(out)
    assert not oh.signed and oh.incompat_flags == 0 and len(out) == len(f) - 13
    assert decoder().decode(bytearray(out)).thrust == pytest.approx(0.5)


def test_build_frame_matches_pymavlink_byte_for_byte() -> None:
    rng = random.Random(3)
    mav = encoder(12, 34)
    for cls in rng.sample(MSG_CLASSES, 60):
        ref = random_message(rng, cls).pack(mav)
        h = F.parse_header(ref)
        built = F.build_frame(h.msgid, F.full_payload(ref, h), 12, 34, h.seq)
        assert built == ref, cls.msgname
    ref1 = heartbeat()
    h1 = F.parse_header(ref1)
    mav.seq = 5
    v1 = mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav, force_mavlink1=True)
    assert F.build_frame(0, F.payload(v1, F.parse_header(v1)), 12, 34, 5, version=1) == v1
    assert F.build_frame(0, F.full_payload(ref1, h1), 1, 1, 0) == ref1
