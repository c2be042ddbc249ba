"""sim_vehicle.wire against pymavlink, over every message of the dialect with random field values (zeros
too: MAVLink 2 cuts trailing zeros): FramePacker gives pymavlink's bytes, FrameDecoder pymavlink's messages
(fields, header, buffers), and declines (None: pymavlink decides) whatever is not a valid unsigned MAVLink 2
frame of a known message."""

from __future__ import annotations

import random

import pytest

from sim_vehicle.wire import FrameDecoder, FramePacker, mavlink

INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}


def _value(rng: random.Random, kind: str, length: int) -> object:
    if kind == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, length + 1))) if length else b"x"
    def one() -> object:
        if rng.random() < 0.3:
            return 0 if kind in INT_RANGES else 0.0
        if kind in ("float", "double"):
            return rng.uniform(-1e4, 1e4)
        lo, hi = INT_RANGES[kind]
        return rng.randint(lo, hi)
    return [one() for _ in range(length)] if length else one()


def _messages(seed: int):
    """(message, its ids) for every message class of the dialect, 4 each (the last all zeros)."""
    rng = random.Random(seed)
    for cls in mavlink.mavlink_map.values():
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))      # wire order
        kinds = {n: (kind, lengths[n]) for n, kind in zip(cls.fieldnames, cls.fieldtypes)}   # declaration order
        for trial in range(4):
            args = [_value(rng, *kinds[name]) if trial else
                    _value(random.Random(0), kinds[name][0], kinds[name][1]) for name in cls.fieldnames]
            if trial == 3:                                   # all zeros: one payload byte is kept
                args = [b"" if kinds[n][0] == "char" else [0] * kinds[n][1] if kinds[n][1] else 0
                        for n in cls.fieldnames]
            yield cls(*args), (rng.randrange(256), rng.randrange(1, 256), rng.randrange(256))


def _same(a: object, b: object) -> bool:
    return (type(a) is type(b) and vars(a).keys() == vars(b).keys()
            and all((vars(v) == vars(vars(b)[k])) if k == "_header" else v == vars(b)[k] for k, v in vars(a).items()))


@pytest.mark.parametrize("seed", range(3))
def test_every_message_packs_to_pymavlinks_bytes(seed: int) -> None:
    packer = FramePacker()
    mav = mavlink.MAVLink(None)
    checked = 0
    for msg, (mav.seq, mav.srcSystem, mav.srcComponent) in _messages(seed):
        assert packer.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent) == msg.pack(mav), msg.get_type()
        checked += 1
    assert checked >= 4 * 200


@pytest.mark.parametrize("seed", range(3))
def test_every_message_packs_from_its_constructor_arguments_to_pymavlinks_bytes(seed: int) -> None:
    """FramePacker.pack_args (the simulator's streams: no message object) for every message without char
    fields, from the arguments the message was made with."""
    packer = FramePacker()
    mav = mavlink.MAVLink(None)
    checked = 0
    for msg, (mav.seq, mav.srcSystem, mav.srcComponent) in _messages(seed):
        cls = type(msg)
        if not packer.pack_args_supported(cls):
            continue
        args = tuple(getattr(msg, name) for name in cls.fieldnames)
        assert packer.pack_args(cls, args, mav.seq, mav.srcSystem, mav.srcComponent) == msg.pack(mav), \
            msg.get_type()
        checked += 1
    assert checked >= 4 * 150


@pytest.mark.parametrize("seed", range(3))
def test_every_message_decodes_to_pymavlinks_message(seed: int) -> None:
    decoder = FrameDecoder()
    mav = mavlink.MAVLink(None)
    ref = mavlink.MAVLink(None)
    frames = []
    for msg, (mav.seq, mav.srcSystem, mav.srcComponent) in _messages(seed):
        frame = msg.pack(mav)
        if len(frames) < 40:
            frames.append(frame)
        mine, theirs = decoder.decode(frame), ref.decode(bytearray(frame))
        assert _same(mine, theirs), msg.get_type()
        # a datagram of several frames, parsed as a pymavlink parser with nothing buffered parses it
    fast, slow = mavlink.MAVLink(None), mavlink.MAVLink(None)
    fast.robust_parsing = slow.robust_parsing = True
    data = b"".join(frames)
    mine, theirs = decoder.parse_datagram(fast, data), slow.parse_buffer(data)
    assert len(mine) == len(theirs) == len(frames) and all(_same(a, b) for a, b in zip(mine, theirs))
    assert (fast.total_bytes_received, fast.total_packets_received) == \
        (slow.total_bytes_received, slow.total_packets_received)


def test_what_is_not_a_valid_unsigned_v2_frame_is_left_to_pymavlink() -> None:
    decoder = FrameDecoder()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = mav.attitude_encode(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6).pack(mav)
    assert decoder.decode(frame) is not None
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 1])
    assert decoder.decode(bad_crc) is None and decoder.decode(frame[:-1]) is None
    assert decoder.decode(mav.attitude_encode(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6).pack(mav, force_mavlink1=True)) is None
    unknown = bytearray(frame)
    unknown[7:10] = bytes((0x37, 0x13, 0x01))                       # no such message id
    assert decoder.decode(bytes(unknown)) is None
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    assert decoder.decode(signer.attitude_encode(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6).pack(signer)) is None
    parser = mavlink.MAVLink(None)
    assert decoder.parse_datagram(parser, frame + bad_crc) is None       # one bad frame: pymavlink's turn
    assert decoder.parse_datagram(parser, frame + b"\x00") is None        # trailing garbage
    assert decoder.parse_datagram(parser, b"") is None
    parser.parse_buffer(frame[:5])                                        # a partial frame buffered
    assert decoder.parse_datagram(parser, frame) is None
    keyed = mavlink.MAVLink(None)
    keyed.signing.secret_key = bytes(32)
    assert decoder.parse_datagram(keyed, frame) is None


@pytest.mark.parametrize("seed", range(2))
def test_fields_are_the_unpacked_payload_of_what_decode_decodes(seed: int) -> None:
    """FrameDecoder.fields (the vehicle's setpoint path: no message object) gives, for every message, the
    payload's values as the message's unpacker gives them from the zero-extended payload, exactly where
    `decode` gives a message, and None where it declines."""
    decoder = FrameDecoder()
    mav = mavlink.MAVLink(None)
    for msg, (mav.seq, mav.srcSystem, mav.srcComponent) in _messages(seed):
        frame = bytes(msg.pack(mav))
        values = decoder.fields(frame)
        assert values is not None and decoder.decode(frame) is not None, msg.get_type()
        size = type(msg).unpacker.size
        assert values == type(msg).unpacker.unpack(frame[10:-2].ljust(size, b"\x00")[:size]), msg.get_type()
        bad = frame[:-1] + bytes([frame[-1] ^ 1])
        assert decoder.fields(bad) is None and decoder.decode(bad) is None
    assert decoder.fields(b"") is None and decoder.fields(b"\xfd" * 11) is None


def test_the_vehicles_setpoint_path_equals_the_message_path() -> None:
    """MavlinkVehicle.poll_input takes a SET_ATTITUDE_TARGET from its payload's values (`fields`): the same
    calls of the autopilot, the same counters as through the decoded message (`_frames` / `_dispatch`), for
    masks, truncated payloads, the thrust_body extension, other targets, bad CRCs and a raising handler."""
    import struct

    from sim_vehicle.loop import build_vehicle
    from sim_vehicle.mavlink_io import Machine, UdpEndpoint, parse_connect_url
    from sim_vehicle.model import load_sim_config

    class Sock:
        def __init__(self) -> None:
            self.inbox: list[bytes] = []

        def setsockopt(self, *a: object) -> None:
            pass

        def bind(self, a: object) -> None:
            pass

        def setblocking(self, f: bool) -> None:
            pass

        def recvfrom(self, n: int) -> tuple[bytes, tuple[str, int]]:
            if not self.inbox:
                raise BlockingIOError
            return self.inbox.pop(0), ("127.0.0.1", 14540)

        def sendto(self, data: bytes, addr: object) -> int:
            return len(data)

    def vehicle():
        sock = Sock()
        machine = Machine(socket=lambda *a: sock, monotonic=lambda: 0.0, wall=lambda: 0.0, cpu=lambda: 0.0)
        loop = build_vehicle(load_sim_config(None), UdpEndpoint(parse_connect_url("udpout:127.0.0.1:14540"),
                                                                machine))
        calls = []
        ap = loop.ap
        real = ap.set_attitude_target

        def record(*args):
            calls.append(args)
            if args[3] == 0.25:
                raise RuntimeError("a handler error")
            return real(*args)
        ap.set_attitude_target = record
        return loop.vehicle, sock, calls

    rng = random.Random(5)
    gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    data = []
    for _ in range(300):
        q = [rng.choice((1.0, 0.0, 0.5, float("nan"))) for _ in range(4)]
        msg = gcs.set_attitude_target_encode(0, rng.choice((0, 1, 2)), rng.choice((0, 1, 5)),
                                             rng.choice((0, 7, 32, 39, 64, 128, 0xFF)), q,
                                             rng.choice((0.0, 0.1)), 0.0, rng.choice((0.0, -0.2)),
                                             rng.choice((0.0, 0.25, 0.6, 1.0, 2.0)))
        frame = bytes(msg.pack(gcs))
        gcs.seq = (gcs.seq + 1) % 256
        if rng.random() < 0.3:                       # the thrust_body extension, re-framed with its CRC
            payload = frame[10:-2].ljust(39, b"\x00") + struct.pack("<3f", 0.0, 0.0, rng.choice((-0.7, -0.0)))
            payload = payload.rstrip(b"\x00") or b"\x00"
            body = bytes((len(payload),)) + frame[2:10] + payload
            crc = mavlink.x25crc(body)
            crc.accumulate(bytes((mavlink.MAVLink_set_attitude_target_message.crc_extra,)))
            frame = b"\xfd" + body + struct.pack("<H", crc.crc)
        if rng.random() < 0.05:
            frame = frame[:-1] + bytes([frame[-1] ^ 1])
        data.append(frame)
    fast, fast_sock, fast_calls = vehicle()
    slow, slow_sock, slow_calls = vehicle()
    slow._fast_handlers = {}                          # everything through the decoded message
    for frame in data:
        fast_sock.inbox.append(frame)
        slow_sock.inbox.append(frame)
        fast.poll_input()
        slow.poll_input()
    assert len(fast_calls) > 100 and repr(fast_calls) == repr(slow_calls)      # (repr: NaN equals NaN)
    assert vars(fast.counters) == vars(slow.counters)
    assert fast.counters.handler_errors > 0 and fast.counters.rx_bad_crc > 0
    assert (fast.ap.setpoints_accepted, fast.ap.setpoints_rejected) == (slow.ap.setpoints_accepted,
                                                                        slow.ap.setpoints_rejected)
