"""Signing on the real router with real loopback sockets: the GCS gate as the link's admission (unsigned and
replayed frames dropped before any hook, signed ones forwarded byte for byte with `authenticated` true in
the guard), and the gateway's own frames to a GCS link signed with its key."""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gateway.guards import policy
from gateway.mavlink import frames as F
from gateway.mavlink import signing as S
from gateway.mavlink.links import Link, open_link
from gateway.mavlink.router import Router
from tests.support import wait_until

KEY = bytes(range(3, 35))


class Client:
    def __init__(self, link: Link) -> None:
        self.addr = ("127.0.0.1", link.local_address[1])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def send(self, *frames: bytes) -> None:
        for f in frames:
            self.sock.sendto(f, self.addr)

    def recv_until(self, marker: bytes, timeout: float = 5.0) -> list[bytes]:
        """Datagrams received before `marker` (which is consumed)."""
        deadline = time.monotonic() + timeout
        got: list[bytes] = []
        while True:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                raise AssertionError(f"no {marker!r}; got {got!r}") from None
            if data == marker:
                return got
            got.append(data)


def signed_mav(sysid: int, link_id: int = 4) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    mav.signing.secret_key, mav.signing.link_id, mav.signing.sign_outgoing = KEY, link_id, True
    mav.signing.timestamp = S.TimestampClock().next()
    return mav


@pytest.fixture
def stack(tmp_path: Path):
    key_file = tmp_path / "k"
    key_file.write_bytes(KEY)
    vehicle_link, gcs_link = open_link("udpin:127.0.0.1:0", "vehicle"), open_link("udpin:127.0.0.1:0", "gcs")
    router = Router(vehicle_link, [gcs_link])
    seen: list[tuple[bytes, bool]] = []

    def guard(link, header, frame):
        seen.append((frame, S.authenticated(link, frame)))
        return frame

    router.add_guard(mavlink.MAVLINK_MSG_ID_COMMAND_LONG, guard)
    settings = S.SigningSettings.from_dict({"gcs": "required", "keys": {"gcs": str(key_file)}})
    signing = S.setup(settings, router, policy.message_ids(policy.Policy.PASS))
    thread = threading.Thread(target=router.run, daemon=True)
    thread.start()
    v, g = Client(vehicle_link), Client(gcs_link)
    plain = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v.send(plain.heartbeat_encode(2, 12, 0, 0, 4).pack(plain))
    wait_until(lambda: vehicle_link.peers, 5, what="the vehicle peer")
    try:
        yield router, signing, v, g, seen
    finally:
        router.stop()
        thread.join(5)
        for c in (v, g):
            c.sock.close()
        vehicle_link.close()
        gcs_link.close()
        router.close()


@pytest.mark.io
def test_gate_drops_before_any_hook_and_forwards_signed_frames_unchanged(stack) -> None:
    router, signing, v, g, seen = stack
    mav = signed_mav(245)
    cmd = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    marker = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    g.send(cmd, marker)
    assert v.recv_until(marker) == [cmd]              # the client's signature kept
    assert seen == [(cmd, True)]
    plain = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    unsigned = plain.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(plain)
    marker2 = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    g.send(unsigned, cmd, marker, marker2)            # unsigned, a replay, a replayed heartbeat
    assert v.recv_until(marker2) == []
    assert seen == [(cmd, True)]                      # dropped before the guard saw them
    gate = signing.gates[0]
    assert gate.dropped == {"unsigned": 1, "replay": 2}


@pytest.mark.io
def test_own_frames_to_a_gcs_link_are_signed_with_its_key(stack) -> None:
    router, _signing, v, g, _seen = stack
    mav = signed_mav(245)
    hello = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    g.send(hello)                                     # the GCS becomes the link's peer
    v.recv_until(hello)
    own = F.build_frame(mavlink.MAVLINK_MSG_ID_STATUSTEXT, bytes([4]) + b"altguard: hi".ljust(50, b"\0")
                        + bytes(3), 1, 191, 0)
    router.call_soon(lambda: router.send_to_gcs(own))
    g.sock.settimeout(5)
    out = g.sock.recv(65536)
    assert out != own and S.Verifier(KEY).verify(out) is S.Result.OK and out[-13] == S.GATEWAY_LINK_ID
    dec = mavlink.MAVLink(None)
    dec.signing.secret_key = KEY
    assert dec.decode(bytearray(out)).text == "altguard: hi"
