"""The simulator's MAVLink 2 signing (`sim-vehicle --signing-key`): it signs what it sends and refuses unsigned,
badly signed and replayed frames, RADIO_STATUS/RADIO excepted (ArduPilot's GCS_Signing.cpp)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.autopilot import Autopilot
from sim_vehicle.mavlink_io import (SIGNING_LINK_ID, MavlinkVehicle, UdpEndpoint, parse_connect_url,
                                    read_signing_key, signing_timestamp)
from sim_vehicle.model import load_sim_config

KEY = bytes(range(7, 39))


def client(key: bytes | None, link_id: int = 2) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_timestamp()
        mav.signing.sign_outgoing = True
    return mav


@pytest.fixture
def vehicle():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    endpoint = UdpEndpoint(parse_connect_url(f"udpout:127.0.0.1:{rx.getsockname()[1]}"))
    ap = Autopilot(load_sim_config(None), sysid=1, dt=0.001)
    v = MavlinkVehicle(ap, endpoint, 1, signing_key=KEY)
    yield v, rx
    endpoint.close()
    rx.close()


def names(v: MavlinkVehicle, *frames: bytes) -> list[str]:
    return [msg.get_type() for f in frames for msg, _ in v._frames(f)]


@pytest.mark.io
def test_vehicle_signs_every_frame_it_sends(vehicle) -> None:
    v, rx = vehicle
    v.service()                                  # every stream is due at t = 0
    dec = mavlink.MAVLink(None)
    dec.signing.secret_key = KEY
    got = []
    while len(got) < 5:
        data = rx.recv(65535)
        msg = dec.decode(bytearray(data))        # raises on a bad signature
        assert msg.get_signed() and data[-13] == SIGNING_LINK_ID
        got.append(int.from_bytes(data[-12:-6], "little"))
    assert got == sorted(got) and len(set(got)) == len(got)
    assert abs(got[0] - signing_timestamp()) < 5 * 100_000       # within 5 s of the wall clock
    wrong = mavlink.MAVLink(None)
    wrong.signing.secret_key = bytes(32)
    with pytest.raises(mavlink.MAVError):
        wrong.decode(bytearray(rx.recv(65535)))


@pytest.mark.io
def test_vehicle_refuses_unsigned_bad_and_replayed_frames(vehicle) -> None:
    v, _ = vehicle
    good = client(KEY)
    cmd = good.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(good)
    unsigned = client(None).command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(client(None))
    forged_mav = client(bytes(32))
    forged = forged_mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(forged_mav)
    plain = client(None)
    radio = plain.radio_status_encode(200, 190, 50, 40, 30, 0, 0).pack(plain)
    assert names(v, cmd, unsigned, forged, cmd, radio) == ["COMMAND_LONG", "RADIO_STATUS"]
    assert v.counters.rx_bad_signature == 3 and v.counters.rx_bad_crc == 0
    old = client(KEY, link_id=9)
    old.signing.timestamp = signing_timestamp() - 61 * 100_000        # a new stream more than a minute old
    assert names(v, old.heartbeat_encode(6, 8, 0, 0, 4).pack(old)) == []
    assert v.counters.rx_bad_signature == 4


@pytest.mark.io
def test_accepted_timestamps_advance_the_vehicles_own(vehicle) -> None:
    v, rx = vehicle
    ahead = client(KEY, link_id=3)
    ahead.signing.timestamp = signing_timestamp() + 3600 * 100_000   # an hour ahead
    hb = ahead.heartbeat_encode(6, 8, 0, 0, 4).pack(ahead)
    assert names(v, hb) == ["HEARTBEAT"]
    v.service()
    assert int.from_bytes(rx.recv(65535)[-12:-6], "little") >= int.from_bytes(hb[-12:-6], "little")


def test_signing_key_files(tmp_path: Path) -> None:
    raw, hexf, bad = tmp_path / "raw", tmp_path / "hex", tmp_path / "bad"
    raw.write_bytes(KEY)
    hexf.write_text(KEY.hex() + "\n")
    bad.write_text("not a key")
    assert read_signing_key(str(raw)) == KEY == read_signing_key(str(hexf))
    with pytest.raises(ValueError, match="expected 32 bytes or 64 hex digits"):
        read_signing_key(str(bad))


@pytest.mark.io
def test_without_a_key_nothing_is_refused_or_signed() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    endpoint = UdpEndpoint(parse_connect_url(f"udpout:127.0.0.1:{rx.getsockname()[1]}"))
    try:
        v = MavlinkVehicle(Autopilot(load_sim_config(None), sysid=1, dt=0.001), endpoint, 1)
        plain = client(None)
        signed = client(KEY)
        assert names(v, plain.heartbeat_encode(6, 8, 0, 0, 4).pack(plain),
                     signed.heartbeat_encode(6, 8, 0, 0, 4).pack(signed)) == ["HEARTBEAT", "HEARTBEAT"]
        v.service()
        assert not rx.recv(65535)[2] & 0x01
    finally:
        endpoint.close()
        rx.close()
