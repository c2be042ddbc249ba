"""gateway.mavlink.links peer bookkeeping on loopback: udpin peers expire after peer_idle_s, at most max_peers
(one-read peers replaced first, then the longest idle), per-peer token-bucket rate limits, a flood of
one-datagram peers leaves a bounded table, tcpin connections capped; every drop counted."""

from __future__ import annotations

import os
import select
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gateway.mavlink.links import DEFAULT_MAX_PEERS, DEFAULT_PEER_IDLE_S, Link, open_link
from tests.support import wait_until


def hb(sysid: int, seq: int = 0) -> bytes:
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    m.seq = seq & 0xFF
    return m.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(m)


def pump(link: Link, until, what: str, timeout: float = 5.0) -> list:
    """Read `link` (as the router does: every batch) until `until(frames)`; the frames read."""
    got: list = []

    def more():
        select.select([link.fileno()], [], [], 0.02)
        for _peer, raws in link.read_raw():
            got.extend(raws)
        return until(got)
    wait_until(more, timeout, interval=0, what=what)
    return got


def sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2)
    return s


@pytest.fixture
def link():
    lk = open_link("udpin:127.0.0.1:0", "gcs")
    yield lk
    lk.close()


def say(link: Link, s: socket.socket, frame: bytes) -> None:
    """Send one datagram and read it (its own read)."""
    n = link.counters.frames_in
    s.sendto(frame, link.local_address)
    pump(link, lambda _: link.counters.frames_in > n, "the datagram")


def test_defaults() -> None:
    assert (DEFAULT_PEER_IDLE_S, DEFAULT_MAX_PEERS) == (10.0, 16)
    lk = open_link("udpin:127.0.0.1:0")
    try:
        assert (lk.peer_idle_s, lk.max_peers, lk.rate_hz) == (10.0, 16, 0.0)
        for bad in ({"idle_s": 0}, {"max_peers": 0}, {"rate_hz": -1}, {"rate_hz": 100, "burst": 0}):
            with pytest.raises(ValueError):
                lk.set_peer_limits(**bad)
    finally:
        lk.close()


@pytest.mark.io
def test_idle_peers_expire_and_a_talking_one_stays(link: Link) -> None:
    a, b = sock(), sock()
    try:
        say(link, a, hb(250))
        say(link, b, hb(251))
        pa, pb = sorted(link.peers, key=lambda p: p.last_rx)
        link.tick(pb.last_rx + DEFAULT_PEER_IDLE_S - 0.01)        # A idle a little longer than B
        assert link.peer_count == 2
        say(link, b, hb(251, 1))                                 # B keeps talking (its heartbeat)
        link.tick(pb.last_rx + DEFAULT_PEER_IDLE_S)             # B idle exactly peer_idle_s, A longer
        assert [p.address for p in link.peers] == [b.getsockname()]
        assert link.sysids == {251} and link.counters.peers_expired == 1
        link.send(hb(1))
        assert b.recv(100) == hb(1)
        say(link, a, hb(250, 2))                                 # A comes back: a peer again
        assert link.peer_count == 2 and link.sysids == {250, 251}
    finally:
        a.close()
        b.close()


@pytest.mark.io
def test_a_full_link_replaces_one_read_peers_first_then_the_longest_idle(link: Link) -> None:
    link.set_peer_limits(max_peers=3)
    s = [sock() for _ in range(6)]
    try:
        for i in (0, 1):                                         # two settled peers: two reads each
            say(link, s[i], hb(200 + i))
            say(link, s[i], hb(200 + i, 1))
        for i in (2, 3, 4):                                      # one read each: they replace each other
            say(link, s[i], hb(200 + i))
        assert {p.address for p in link.peers} == {s[0].getsockname(), s[1].getsockname(), s[4].getsockname()}
        assert link.counters.peers_evicted == 2 and link.sysids == {200, 201, 204}
        say(link, s[4], hb(204, 1))                              # now all three settled: the longest idle goes
        say(link, s[5], hb(205))
        assert {p.address for p in link.peers} == {s[1].getsockname(), s[4].getsockname(), s[5].getsockname()}
        assert link.counters.peers_evicted == 3 and 200 not in link.sysids
    finally:
        for x in s:
            x.close()


@pytest.mark.io
def test_rate_limit_drops_beyond_the_burst_and_refills(link: Link) -> None:
    link.set_peer_limits(rate_hz=300, burst=10)
    a = sock()
    try:
        a.sendto(b"".join(hb(250, i) for i in range(12)), link.local_address)      # 12 frames > burst 10
        for i in range(20):
            a.sendto(hb(250, i), link.local_address)
        got = pump(link, lambda _: link.counters.frames_in >= 32, "32 frames")
        c = link.counters
        assert 10 <= len(got) <= 12 and c.rate_limited == 32 - len(got)
        assert 12 + 10 <= c.rate_limited                          # the 12-frame datagram went whole
        time.sleep(0.05)                                          # refills 300 /s
        for i in range(20):
            a.sendto(hb(250, i), link.local_address)
        more = pump(link, lambda _: link.counters.frames_in >= 52, "20 more")
        assert 10 <= len(more) <= 13
    finally:
        a.close()


@pytest.mark.io
def test_a_flood_of_one_datagram_peers_leaves_a_bounded_table(link: Link) -> None:
    a = sock()
    try:
        say(link, a, hb(245))
        say(link, a, hb(245, 1))
        n = 3000
        for i in range(n):                         # each from a new port (a socket bound, used once, closed)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(hb(1 + i % 200, i), link.local_address)
            if i % 200 == 199:
                pump(link, lambda _: link.counters.frames_in >= i + 3, "the flood so far")
        pump(link, lambda _: link.counters.frames_in >= n + 2, "the whole flood")
        assert link.peer_count == DEFAULT_MAX_PEERS and a.getsockname() in {p.address for p in link.peers}
        # one eviction per new address (a port the kernel hands out again while still a peer is no new one)
        assert 0.95 * n <= link.counters.peers_evicted <= n - (DEFAULT_MAX_PEERS - 1)
        # the link's system ids are its current peers' (none left by an evicted one); a port the kernel hands
        # out again while still a peer adds its new id to that peer, so there may be more ids than peers
        assert link.sysids == set().union(*(p.sysids for p in link.peers))
        link.tick(time.monotonic() + DEFAULT_PEER_IDLE_S + 1)    # and all of them go once idle
        assert link.peer_count == 0 and link.sysids == set()
    finally:
        a.close()


@pytest.mark.io
def test_tcpin_closes_the_longest_idle_connection_beyond_max_peers() -> None:
    lk = open_link("tcpin:127.0.0.1:0", "gcs")
    port = lk.local_address[1]
    lk.set_peer_limits(max_peers=2)
    clients = []
    try:
        for i in range(2):
            c = socket.create_connection(("127.0.0.1", port), timeout=5)
            clients.append(c)
            c.sendall(hb(240 + i))
            pump(lk, lambda _: lk.counters.frames_in >= i + 1, f"client {i}")
            c.sendall(hb(240 + i, 1))
            pump(lk, lambda _: lk.counters.frames_in >= 2 * (i + 1), f"client {i} again")
        clients.append(socket.create_connection(("127.0.0.1", port), timeout=5))
        pump(lk, lambda _: lk.counters.peers_evicted == 1, "the third connection")
        assert lk.peer_count == 2 and lk.sysids == {241}
        clients[0].settimeout(5)
        assert clients[0].recv(100) == b""                        # the first (longest idle) was closed
    finally:
        for c in clients:
            c.close()
        lk.close()
