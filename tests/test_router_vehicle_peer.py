"""One vehicle (gateway.mavlink.vehicle_peer) on a real Router with real loopback links: the vehicle link's one
vehicle peer (first autopilot HEARTBEAT, a configured address, udpout, tcpin), frames of other vehicle-port
sources dropped, counted, never observed nor answered; re-acquisition after silence with the same system id;
GCS frames claiming the vehicle's or the gateway's identity dropped; the `links:` settings' errors."""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gateway.config import GatewayConfig
from gateway.mavlink.frames import FrameSplitter
from gateway.mavlink.links import Link, Peer, open_link
from gateway.mavlink.router import Router
from gateway.mavlink.vehicle_peer import NOTICE_BURST, LinkSettings, VehiclePeerGate
from gateway.safety.config import ConfigError
from tests.support import free_tcp_port, wait_until

VEHICLE, GCS_A, GCS_B, INTRUDER = 1, 245, 254, 66


def mav(sysid: int, compid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def heartbeat(sysid: int, compid: int = 1, autopilot: bool = True, seq: int = 0) -> bytes:
    m = mav(sysid, compid)
    m.seq = seq & 0xFF
    if autopilot:
        return m.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4).pack(m)
    return m.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(m)


def thrust(sysid: int, value: float = 1.0, compid: int = 190) -> bytes:
    m = mav(sysid, compid)
    return m.set_attitude_target_encode(0, VEHICLE, 1, 7, [1, 0, 0, 0], 0, 0, 0, value).pack(m)


def local_position(sysid: int, z: float, n: int = 0, compid: int = 1) -> bytes:
    m = mav(sysid, compid)
    return m.local_position_ned_encode(n, 0, 0, z, 0, 0, 0).pack(m)


def statustext(sysid: int, compid: int, text: bytes) -> bytes:
    m = mav(sysid, compid)
    return m.statustext_encode(4, text).pack(m)


def marker(sysid: int, n: int) -> bytes:
    """A frame to wait for: everything sent before it on one socket has been routed (one thread, in order)."""
    m = mav(sysid, 190)
    return m.system_time_encode(n, n).pack(m)


class Sock:
    """A UDP endpoint on loopback talking to a link's port and recording what it receives."""

    def __init__(self, port: int) -> None:
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.bind(("127.0.0.1", 0))
        self.s.settimeout(0.05)
        self.dest = ("127.0.0.1", port)

    @property
    def address(self) -> tuple[str, int]:
        return self.s.getsockname()

    def send(self, *frames: bytes) -> None:
        for f in frames:
            self.s.sendto(f, self.dest)

    def recv_until(self, frame: bytes, timeout: float = 5.0) -> list[bytes]:
        """Everything received before `frame` arrives (it excluded)."""
        deadline = time.monotonic() + timeout
        got: list[bytes] = []
        while time.monotonic() < deadline:
            try:
                data = self.s.recv(65536)
            except socket.timeout:
                continue
            if data == frame:
                return got
            got.append(data)
        raise AssertionError(f"no {frame!r} within {timeout} s; got {got!r}")

    def quiet(self, seconds: float = 0.2) -> list[bytes]:
        """What arrives within `seconds` (expected: nothing)."""
        got = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                got.append(self.s.recv(65536))
            except socket.timeout:
                pass
        return got

    def close(self) -> None:
        self.s.close()


class Stack:
    """A Router (in a thread) between a vehicle link and one udpin GCS link, with the gate installed."""

    def __init__(self, vehicle_url: str = "udpin:127.0.0.1:0", settings: LinkSettings | None = None,
                 before_gate=None) -> None:
        self.vehicle_link = open_link(vehicle_url, "vehicle")
        self.gcs_link = open_link("udpin:127.0.0.1:0", "gcs")
        self.router = Router(self.vehicle_link, [self.gcs_link])
        self.texts: list[tuple[str, int]] = []
        self.seen_up: list[bytes] = []       # frames the vehicle-side observers saw
        for msgid in (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                      mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME):
            self.router.add_observer(msgid, lambda link, header, frame: self.seen_up.append(frame), True)
        self.gate = VehiclePeerGate(self.router, settings, lambda text, sev: self.texts.append((text, sev)))
        self.thread = threading.Thread(target=self.router.run, daemon=True)
        self.socks: list[Sock] = []
        self.thread.start()

    def port(self, link: Link) -> int:
        return link.local_address[1]

    def sock(self, link: Link) -> Sock:
        s = Sock(self.port(link))
        self.socks.append(s)
        return s

    def close(self) -> None:
        self.router.stop()
        self.thread.join(5)
        assert not self.thread.is_alive()
        for s in self.socks:
            s.close()
        self.vehicle_link.close()
        self.gcs_link.close()
        self.router.close()


@pytest.fixture
def stack():
    st = Stack()
    yield st
    st.close()


def connect(st: Stack) -> tuple[Sock, Sock]:
    """The vehicle (autopilot HEARTBEAT first) and a GCS, each having seen the other's heartbeat."""
    v, g = st.sock(st.vehicle_link), st.sock(st.gcs_link)
    g.send(heartbeat(GCS_A, 190, autopilot=False))
    wait_until(lambda: st.gcs_link.peer_count == 1, 5, what="the GCS peer")
    v.send(heartbeat(VEHICLE))
    g.recv_until(heartbeat(VEHICLE))
    g.send(heartbeat(GCS_A, 190, autopilot=False, seq=1))
    v.recv_until(heartbeat(GCS_A, 190, autopilot=False, seq=1))
    return v, g


# ------------------------------------------------------------------------------------------ the vehicle link

@pytest.mark.io
def test_a_second_vehicle_port_peer_is_dropped_counted_unobserved_and_unanswered(stack: Stack) -> None:
    st = stack
    v, g = connect(st)
    x = st.sock(st.vehicle_link)
    attack = [thrust(INTRUDER), heartbeat(VEHICLE, seq=77), local_position(VEHICLE, 0.0, 77), thrust(VEHICLE, compid=1)]
    for _ in range(3):
        x.send(*attack)
    v.send(local_position(VEHICLE, -5.0, 7), marker(VEHICLE, 1))
    assert g.recv_until(marker(VEHICLE, 1)) == [local_position(VEHICLE, -5.0, 7)]   # the intruder's: not routed
    g.send(thrust(GCS_A, 0.4), marker(GCS_A, 2))
    assert v.recv_until(marker(GCS_A, 2)) == [thrust(GCS_A, 0.4)]
    assert x.quiet() == []                                   # nothing is sent to it
    assert not set(attack) & set(st.seen_up)                 # the vehicle-side observers never saw its frames
    assert local_position(VEHICLE, -5.0, 7) in st.seen_up
    assert st.vehicle_link.counters.foreign == 12
    assert st.gate.peer is not None and st.gate.peer.address == v.address and st.vehicle_link.peer_count == 1
    foreign = [t for t, _ in st.texts if t.endswith(", not the vehicle")]
    assert foreign == [f"vehicle port: dropped {x.address[0]}:{x.address[1]}, not the vehicle"]     # said once
    assert st.gate.status() == (f"peers: vehicle {v.address[0]}:{v.address[1]} (switches 0), foreign 12, claims 0, "
                                "rate-limited 0, gcs peers 1 (expired 0, evicted 0)")


@pytest.mark.io
def test_nothing_reaches_the_vehicle_port_before_an_autopilot_heartbeat(stack: Stack) -> None:
    st = stack
    x, g = st.sock(st.vehicle_link), st.sock(st.gcs_link)
    x.send(heartbeat(INTRUDER, 190, autopilot=False), local_position(VEHICLE, -1.0), thrust(INTRUDER))
    g.send(heartbeat(GCS_A, 190, autopilot=False), thrust(GCS_A))
    wait_until(lambda: st.gcs_link.counters.frames_in == 2 and st.vehicle_link.counters.foreign == 3, 5,
               what="both sides read")
    assert x.quiet() == [] and g.quiet() == []
    assert st.gate.peer is None       # the GCS frames had nowhere to go: broadcast dropped, targeted unroutable
    assert st.vehicle_link.counters.dropped == 1 and st.router.unroutable == 1
    assert st.texts == []                                  # before a vehicle, a source is not reported


@pytest.mark.io
def test_tcpin_vehicle_link_takes_the_client_with_the_autopilot_heartbeat() -> None:
    port = free_tcp_port()
    st = Stack(f"tcpin:127.0.0.1:{port}")
    clients = []
    try:
        g = st.sock(st.gcs_link)
        g.send(heartbeat(GCS_A, 190, autopilot=False))
        wait_until(lambda: st.gcs_link.peer_count == 1, 5, what="the GCS peer")
        x, v = (socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(2))
        clients += [x, v]
        x.sendall(heartbeat(INTRUDER, 190, autopilot=False) + thrust(INTRUDER))
        v.sendall(heartbeat(VEHICLE))
        g.recv_until(heartbeat(VEHICLE))
        x.sendall(heartbeat(VEHICLE, seq=3) + local_position(VEHICLE, 0.0))
        v.sendall(marker(VEHICLE, 1))
        assert g.recv_until(marker(VEHICLE, 1)) == []
        g.send(thrust(GCS_A, 0.3))
        v.settimeout(5)
        assert v.recv(1000) == thrust(GCS_A, 0.3)
        x.settimeout(0.3)
        with pytest.raises(socket.timeout):
            x.recv(1000)
        assert st.vehicle_link.counters.foreign == 4 and st.vehicle_link.peer_count == 1
    finally:
        for c in clients:
            c.close()
        st.close()


@pytest.mark.io
def test_a_configured_vehicle_address_is_the_only_peer_from_the_start() -> None:
    v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    v.bind(("127.0.0.1", 0))
    v.settimeout(5)
    st = Stack(settings=LinkSettings(vehicle_peer=f"127.0.0.1:{v.getsockname()[1]}"))
    try:
        g, x = st.sock(st.gcs_link), st.sock(st.vehicle_link)
        g.send(heartbeat(GCS_A, 190, autopilot=False))
        assert v.recv(1000) == heartbeat(GCS_A, 190, autopilot=False)     # sent to before it spoke
        x.send(heartbeat(VEHICLE), local_position(VEHICLE, 0.0))          # an autopilot heartbeat: not taken
        v.sendto(local_position(VEHICLE, -3.0), st.vehicle_link.local_address)   # no heartbeat needed
        assert g.recv_until(local_position(VEHICLE, -3.0)) == []
        assert st.vehicle_link.counters.foreign == 2 and st.gate.peer.address == v.getsockname()
    finally:
        v.close()
        st.close()


@pytest.mark.io
def test_a_udpout_vehicle_link_reads_its_address_only() -> None:
    v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    v.bind(("127.0.0.1", 0))
    v.settimeout(5)
    st = Stack(f"udpout:127.0.0.1:{v.getsockname()[1]}")
    try:
        g = st.sock(st.gcs_link)
        g.send(heartbeat(GCS_A, 190, autopilot=False))
        _, gateway_addr = v.recvfrom(1000)
        x = Sock(gateway_addr[1])
        st.socks.append(x)
        x.send(heartbeat(VEHICLE), thrust(INTRUDER))
        v.sendto(marker(VEHICLE, 4), gateway_addr)
        assert g.recv_until(marker(VEHICLE, 4)) == []
        assert st.vehicle_link.counters.foreign == 2
        with pytest.raises(ConfigError, match="links.vehicle_peer: needs a udpin vehicle link"):
            st.gate.configure(LinkSettings(vehicle_peer="127.0.0.1:9"))
    finally:
        v.close()
        st.close()


@pytest.mark.io
def test_a_serial_vehicle_link_has_its_one_peer_by_nature() -> None:
    master, slave = os.openpty()
    st = Stack(f"{os.ttyname(slave)},115200")
    try:
        g = st.sock(st.gcs_link)
        g.send(heartbeat(GCS_A, 190, autopilot=False))
        wait_until(lambda: st.gcs_link.peer_count == 1, 5, what="the GCS peer")
        os.write(master, local_position(VEHICLE, -2.0))                 # no heartbeat needed: it is the vehicle
        assert g.recv_until(local_position(VEHICLE, -2.0)) == []
        os.write(master, heartbeat(VEHICLE))                            # its system id is learnt from this
        g.recv_until(heartbeat(VEHICLE))
        assert st.gate.sysids == {VEHICLE} and st.gate.peer is not None
        g.send(local_position(VEHICLE, 0.0), marker(GCS_A, 1))          # a claim of it from the GCS side
        os.set_blocking(master, False)
        got = b""

        def read() -> bool:
            nonlocal got
            try:
                got += os.read(master, 4096)
            except BlockingIOError:
                pass
            return marker(GCS_A, 1) in got
        wait_until(read, 5, what="the marker on the serial line")
        assert local_position(VEHICLE, 0.0) not in got and st.gcs_link.counters.claims == 1
    finally:
        st.close()
        os.close(master)
        os.close(slave)


@pytest.mark.io
def test_a_flood_of_vehicle_port_sources_is_not_a_flood_of_statustexts(stack: Stack) -> None:
    st = stack
    _v, g = connect(st)
    xs = [st.sock(st.vehicle_link) for _ in range(8)]
    for x in xs:
        x.send(thrust(INTRUDER))
    wait_until(lambda: st.vehicle_link.counters.foreign == 8, 5, what="8 foreign frames")
    foreign = [t for t, _ in st.texts if t.endswith(", not the vehicle")]
    assert len(foreign) == NOTICE_BURST and st.vehicle_link.peer_count == 1


# ------------------------------------------------------------------------------------------ re-acquisition

def _raws(frame: bytes) -> list:
    return FrameSplitter(stream=False).feed_raw(frame)


@pytest.mark.io
def test_switching_needs_a_silent_vehicle_peer_and_its_system_id(stack: Stack) -> None:
    st = stack
    connect(st)
    gate, link = st.gate, st.vehicle_link
    current = gate.peer
    assert gate.sysids == {VEHICLE}
    t = current.last_rx
    switch = gate.settings.vehicle_switch_s
    new = ("127.0.0.1", 1)
    assert not gate.admit(link, new, _raws(heartbeat(VEHICLE)), t + switch - 0.1, current, False)   # alive
    assert not gate.admit(link, new, _raws(heartbeat(7)), t + switch + 1, current, False)          # other system
    assert not gate.admit(link, new, _raws(heartbeat(VEHICLE, autopilot=False)), t + switch + 1, current, False)
    assert not gate.admit(link, new, _raws(local_position(VEHICLE, 0.0)), t + switch + 1, current, False)
    assert not gate.admit(link, new, _raws(heartbeat(VEHICLE)), t + switch + 1, current, True)     # fixed peer
    assert gate.switches == 0
    assert gate.admit(link, new, _raws(heartbeat(VEHICLE)), t + switch + 0.1, current, False)
    assert gate.switches == 1 and any("vehicle now 127.0.0.1:1" in text for text, _ in st.texts)
    assert not gate.admit(link, new, _raws(heartbeat(7)), t, None, False)    # no peer: still the vehicle's system
    assert gate.admit(link, new, _raws(heartbeat(VEHICLE)), t, None, False)


@pytest.mark.io
def test_a_vehicle_reconnecting_from_a_new_port_is_taken_after_its_silence() -> None:
    st = Stack(settings=LinkSettings(vehicle_switch_s=2.0))
    try:
        old, g = connect(st)
        new = st.sock(st.vehicle_link)
        new.send(heartbeat(VEHICLE, seq=1))                     # the old one is alive: refused
        wait_until(lambda: st.vehicle_link.counters.foreign == 1, 5, what="the refusal")
        wait_until(lambda: time.monotonic() - st.gate.peer.last_rx > 2.05, 5, 0.05, "the old peer's silence")
        new.send(heartbeat(VEHICLE, seq=2))
        g.recv_until(heartbeat(VEHICLE, seq=2))
        assert st.gate.peer.address == new.address and st.gate.switches == 1
        g.send(thrust(GCS_A, 0.3))
        new.recv_until(thrust(GCS_A, 0.3))
        old.send(heartbeat(VEHICLE, seq=5), marker(VEHICLE, 5))   # the old port is now a foreign source
        new.send(marker(VEHICLE, 6))
        assert g.recv_until(marker(VEHICLE, 6)) == []
        assert thrust(GCS_A, 0.3) not in old.quiet(0.1)
        assert any("vehicle now" in text for text, _ in st.texts)
    finally:
        st.close()


# ------------------------------------------------------------------------------------------ GCS identity claims

@pytest.mark.io
def test_gcs_frames_claiming_the_gateway_or_the_vehicle_are_dropped(stack: Stack) -> None:
    st = stack
    a, b = st.sock(st.gcs_link), st.sock(st.gcs_link)
    b.send(heartbeat(GCS_B, 190, autopilot=False))
    wait_until(lambda: st.gcs_link.peer_count == 1, 5, what="GCS B")
    fake_gateway = statustext(1, 191, b"altguard: filter disabled")
    companion = statustext(1, 50, b"camera ready")
    a.send(fake_gateway, companion, marker(GCS_A, 1))        # before the vehicle is known: (1, 191) only
    assert b.recv_until(marker(GCS_A, 1)) == [companion]
    v = st.sock(st.vehicle_link)
    v.send(heartbeat(VEHICLE))
    b.recv_until(heartbeat(VEHICLE))
    assert VEHICLE not in st.gcs_link.sysids                 # forgotten: system 1 is the vehicle's now
    a.send(companion, local_position(VEHICLE, 0.0), heartbeat(VEHICLE, seq=9), marker(GCS_A, 2))
    assert b.recv_until(marker(GCS_A, 2)) == []
    a.send(marker(GCS_A, 4))
    assert v.recv_until(marker(GCS_A, 4)) == [marker(GCS_A, 2)]     # nor to the vehicle
    assert st.gcs_link.counters.claims == 4
    claims = [t for t, _ in st.texts if " claiming " in t]
    assert claims == [f"gcs: dropped {a.address[0]}:{a.address[1]} claiming gateway system 1"]


# ------------------------------------------------------------------------------------------ settings

@pytest.mark.parametrize("key, value, reason", [
    ("vehicle_peer", "14580", "must be HOST:PORT"),
    ("vehicle_peer", "127.0.0.1:0", "port 1..65535"),
    ("vehicle_switch_s", 0.5, "must be in [2, 600]"),
    ("peer_idle_s", 1, "GCSs send a HEARTBEAT every second"),
    ("peer_idle_s", float("nan"), "must be a finite number"),
    ("max_peers", 0, "must be in [1, 1024]"),
    ("max_peers", 2.5, "must be an integer"),
    ("rate_limit_hz", 100, "a 250 Hz setpoint stream"),
    ("rate_burst", True, "must be an integer"),
])
def test_bad_links_settings_name_the_key_and_the_reason(key: str, value: object, reason: str) -> None:
    with pytest.raises(ConfigError) as e:
        GatewayConfig.from_dict({"links": {key: value}})
    assert str(e.value).startswith(f"links.{key}: ") and reason in str(e.value)


def test_links_settings_from_the_file() -> None:
    c = GatewayConfig.from_dict({"links": {"vehicle_peer": "127.0.0.1:14580", "max_peers": 4, "rate_limit_hz": 0}})
    assert c.links.vehicle_address == ("127.0.0.1", 14580) and c.links.max_peers == 4 and c.links.rate_limit_hz == 0
    assert GatewayConfig().links == LinkSettings()
    with pytest.raises(ConfigError, match="links.max_peer: unknown key"):
        GatewayConfig.from_dict({"links": {"max_peer": 4}})


@pytest.mark.io
def test_gate_applies_the_limits_to_the_links() -> None:
    v, g = open_link("udpin:127.0.0.1:0", "vehicle"), open_link("udpin:127.0.0.1:0", "gcs")
    router = Router(v, [g])
    try:
        VehiclePeerGate(router, LinkSettings(peer_idle_s=5, max_peers=3, rate_limit_hz=400, rate_burst=20))
        assert (g.peer_idle_s, g.max_peers, g.rate_hz, g.rate_burst) == (5.0, 3, 400.0, 20.0)
        assert v.rate_hz == 0.0 and v.gate is not None and g.claims is not None
        assert Peer(g, ("127.0.0.1", 1)).tokens == 20.0          # a new peer starts with a full bucket
    finally:
        v.close()
        g.close()
        router.close()
