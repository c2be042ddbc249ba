"""gateway.mavlink.links: URL parsing, each link kind on loopback / a pty, errors, counters, peers."""

from __future__ import annotations

import dataclasses
import os
import select
import socket
import termios
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gateway.mavlink.frames import FrameHeader
from gateway.mavlink.links import SYSTEM, LinkError, LinkSpec, open_link, parse_url
from tests.support import wait_until


def hb(sysid: int = 1, compid: int = 1, seq: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav)


def collect(link, n: int, timeout: float = 5.0) -> list[tuple[FrameHeader, bytes]]:
    """Read from `link` (ticking it) until `n` frames have arrived."""
    got: list[tuple[FrameHeader, bytes]] = []

    def more() -> bool:
        link.tick(time.monotonic())
        select.select([link.fileno()], [], [], 0.02)
        got.extend(link.read())
        return len(got) >= n

    wait_until(more, timeout, interval=0, what=f"{n} frames on {link.name}")
    return got


def udp_sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5)
    return s


# ------------------------------------------------------------------------------------------- URLs
@pytest.mark.parametrize("url, spec", [
    ("udpin:0.0.0.0:14550", LinkSpec("udpin", "udpin:0.0.0.0:14550", "0.0.0.0", 14550)),
    ("udp:127.0.0.1:14551", LinkSpec("udpin", "udp:127.0.0.1:14551", "127.0.0.1", 14551)),
    ("udpout:127.0.0.1:14540", LinkSpec("udpout", "udpout:127.0.0.1:14540", "127.0.0.1", 14540)),
    ("udpout://localhost:9", LinkSpec("udpout", "udpout://localhost:9", "localhost", 9)),
    ("tcp:127.0.0.1:5760", LinkSpec("tcp", "tcp:127.0.0.1:5760", "127.0.0.1", 5760)),
    ("tcpin:0.0.0.0:5760", LinkSpec("tcpin", "tcpin:0.0.0.0:5760", "0.0.0.0", 5760)),
    ("/dev/ttyUSB0,921600", LinkSpec("serial", "/dev/ttyUSB0,921600", device="/dev/ttyUSB0", baud=921600)),
    ("/dev/ttyACM0", LinkSpec("serial", "/dev/ttyACM0", device="/dev/ttyACM0", baud=57600)),
])
def test_parse_url_forms(url: str, spec: LinkSpec) -> None:
    assert parse_url(url) == spec


@pytest.mark.parametrize("url, reason", [
    ("", "expected udpin:HOST:PORT"),
    ("localhost:14550", "expected udpin:HOST:PORT"),
    ("udpin:14550", "expected udpin:HOST:PORT"),
    ("udpin:host:port", "expected udpin:HOST:PORT"),
    ("udpout:127.0.0.1:70000", "out of range"),
    ("tcp:127.0.0.1:0", "out of range"),
    ("serial:/dev/ttyUSB0", "expected udpin:HOST:PORT"),
    ("/dev/ttyUSB0,fast", "is not a number"),
    ("/dev/ttyUSB0,12345", "unsupported baud rate"),
])
def test_parse_url_errors_are_one_clear_line(url: str, reason: str) -> None:
    with pytest.raises(LinkError) as e:
        parse_url(url)
    assert reason in str(e.value) and "\n" not in str(e.value)


def test_open_errors() -> None:
    with pytest.raises(LinkError, match="cannot resolve host"):
        open_link("udpout:no-such-host.invalid:14550")
    with pytest.raises(LinkError, match="cannot open serial device"):
        open_link("/dev/null")                     # not a tty


@pytest.mark.io
def test_port_in_use() -> None:
    a = open_link("udpin:127.0.0.1:0")
    try:
        port = a.local_address[1]
        with pytest.raises(LinkError, match=f"udpin:127.0.0.1:{port}: cannot listen: Address already in use"):
            open_link(f"udpin:127.0.0.1:{port}")
    finally:
        a.close()
    t = open_link("tcpin:127.0.0.1:0")
    try:
        port = t.local_address[1]
        with pytest.raises(LinkError, match="cannot listen: Address already in use"):
            open_link(f"tcpin:127.0.0.1:{port}")
    finally:
        t.close()


# -------------------------------------------------------------------------------------------- UDP
@pytest.mark.io
def test_udpin_remembers_every_peer_and_their_sysids() -> None:
    link = open_link("udpin:127.0.0.1:0", "gcs")
    a, b = udp_sock(), udp_sock()
    try:
        assert link.multi_peer
        link.send(hb())                             # no peer yet
        assert link.counters.dropped == 1
        a.sendto(hb(255, 190), link.local_address)
        b.sendto(hb(254, 1) + hb(254, 2), link.local_address)
        got = collect(link, 3)
        assert sorted(h.sysid for h, _ in got) == [254, 254, 255]
        assert {p.address for p in link.peers} == {a.getsockname(), b.getsockname()}
        assert link.sysids == {254, 255}
        assert {frozenset(p.sysids) for p in link.peers} == {frozenset({255}), frozenset({254})}
        link.send(hb(1, 1, 7))
        assert a.recvfrom(1000)[0] == hb(1, 1, 7) and b.recvfrom(1000)[0] == hb(1, 1, 7)
        c = link.counters
        assert (c.frames_in, c.frames_out, c.bytes_in, c.bytes_out) == (3, 2, 63, 42)
        assert c.as_dict()["frames_in"] == 3 and c["frames_out"] == 2
    finally:
        link.close()
        a.close()
        b.close()


@pytest.mark.io
@pytest.mark.parametrize("stamped", [True, False])
def test_udp_arrival_time_is_when_the_datagram_arrived_not_when_it_was_read(stamped: bool) -> None:
    """With kernel timestamps a datagram that waited in the socket's backlog is known for as old as it is;
    without them, the read time is taken once, before the backlog is processed."""
    link = open_link("udpin:127.0.0.1:0", "vehicle")
    s = udp_sock()
    try:
        if stamped:
            assert link.stamp_arrivals()
        sent_t = time.monotonic()
        s.sendto(hb(), link.local_address)                  # loopback: in the socket when sendto returns
        s.sendto(hb(seq=1), link.local_address)
        sent_by = time.monotonic()
        wait_until(lambda: time.monotonic() - sent_by > 0.3, 5, what="the datagrams to wait in the backlog")
        read_t = time.monotonic()
        select.select([link.fileno()], [], [], 5)
        arrivals = [link.arrival_t for _peer, _raws in link.read_raw()]
        assert len(arrivals) == 2
        if stamped:
            assert all(sent_t - 0.005 <= t <= sent_by + 0.005 for t in arrivals), (sent_t, sent_by, arrivals)
        else:
            assert all(t >= read_t for t in arrivals)
    finally:
        link.close()
        s.close()


@pytest.mark.io
@pytest.mark.parametrize("step_s", [-5.0, 5.0])
def test_udp_arrival_time_survives_a_wall_clock_step(step_s: float) -> None:
    """Kernel receive times are wall-clock times: when the wall clock was stepped after the link took its
    offset (NTP at boot, a restored VM), the offset is taken again and the arrival stays when it was."""
    shift = [-step_s]                                     # the link's wall clock before the step
    platform = dataclasses.replace(SYSTEM, wall=lambda: time.time() + shift[0])
    link = open_link("udpin:127.0.0.1:0", "vehicle", platform)
    s = udp_sock()
    try:
        assert link.stamp_arrivals()
        shift[0] = 0.0                                    # the step
        sent_t = time.monotonic()
        s.sendto(hb(), link.local_address)
        s.sendto(hb(seq=1), link.local_address)
        sent_by = time.monotonic()
        wait_until(lambda: time.monotonic() - sent_by > 0.2, 5, what="the datagrams to wait in the backlog")
        select.select([link.fileno()], [], [], 5)
        arrivals = [link.arrival_t for _peer, _raws in link.read_raw()]
        assert len(arrivals) == 2
        assert all(sent_t - 0.005 <= t <= sent_by + 0.005 for t in arrivals), (sent_t, sent_by, arrivals)
        assert link.counters.clock_steps == 1 and link.counters.unstamped == 0
    finally:
        link.close()
        s.close()


def test_a_kernel_that_stamps_at_read_time_is_not_trusted() -> None:
    """Where the probe finds datagrams stamped when read (timestamps not on yet, or never), the link says so
    and ages from the read time, with the socket option off again."""
    from gateway.mavlink.links import kernel_time
    link = open_link("udpin:127.0.0.1:0", "vehicle", dataclasses.replace(SYSTEM, stamps_arrivals=lambda: False))
    try:
        assert not link.stamp_arrivals()
        assert link.sock.getsockopt(socket.SOL_SOCKET, kernel_time.SO_TIMESTAMPNS) == 0
    finally:
        link.close()


@pytest.mark.io
def test_a_datagram_that_arrives_while_a_read_goes_on_is_no_clock_step() -> None:
    """The read is a generator (the router forwards each datagram before the next): one that arrives
    meanwhile counts from the read's start, and is not taken for a wall-clock step."""
    link = open_link("udpin:127.0.0.1:0", "vehicle")
    s = udp_sock()
    try:
        assert link.stamp_arrivals()
        s.sendto(hb(), link.local_address)
        select.select([link.fileno()], [], [], 5)
        before_read = time.monotonic()
        reads = link.read_raw()
        next(reads)
        wait_until(lambda: time.monotonic() - before_read > 0.02, 5, what="the router busy with the first one")
        sent_t = time.monotonic()
        s.sendto(hb(seq=1), link.local_address)          # loopback: in the socket when sendto returns
        next(reads)
        assert before_read <= link.arrival_t <= sent_t - 0.015     # from the read's start, not its own arrival
        assert link.counters.clock_steps == 0
    finally:
        link.close()
        s.close()


@pytest.mark.io
def test_udpin_garbage_counted_and_not_a_peer() -> None:
    link = open_link("udpin:127.0.0.1:0")
    s = udp_sock()
    try:
        s.sendto(b"hello", link.local_address)
        s.sendto(hb()[:-3], link.local_address)
        s.sendto(b"\x01" + hb(), link.local_address)
        got = collect(link, 1)
        assert len(got) == 1
        wait_until(lambda: (link.read(), link.counters.malformed == 3)[1], 2, what="malformed count")
        assert len(link.peers) == 1                # the garbage-only datagrams did not add a peer
        assert link.counters.bytes_in == 5 + 18 + 22
    finally:
        link.close()
        s.close()


@pytest.mark.io
def test_udpout_sends_to_its_address_and_reads_replies() -> None:
    remote = udp_sock()
    link = open_link(f"udpout:127.0.0.1:{remote.getsockname()[1]}", "vehicle")
    try:
        assert not link.multi_peer and len(link.peers) == 1
        link.send(hb(255, 190))
        data, addr = remote.recvfrom(1000)
        assert data == hb(255, 190)
        remote.sendto(hb(1, 1), addr)
        ((h, f),) = collect(link, 1)
        assert f == hb(1, 1) and link.sysids == {1} and link.peers[0].sysids == {1}
    finally:
        link.close()
        remote.close()


def test_udp_socket_buffers_are_large() -> None:
    link = open_link("udpin:127.0.0.1:0")
    try:
        rcv = link.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert rcv >= 200_000                       # asked for 4 MiB; the kernel may cap it
    finally:
        link.close()


# -------------------------------------------------------------------------------------------- TCP
@pytest.mark.io
def test_tcpin_accepts_several_clients_and_drops_closed_ones() -> None:
    link = open_link("tcpin:127.0.0.1:0", "gcs")
    a = socket.create_connection(link.local_address, timeout=5)
    b = socket.create_connection(link.local_address, timeout=5)
    try:
        frame = hb(255, 190)
        a.sendall(frame[:5])
        b.sendall(hb(254, 1))
        got = collect(link, 1)
        a.sendall(frame[5:])                          # split across segments
        got += collect(link, 1)
        assert sorted(f for _h, f in got) == sorted([frame, hb(254, 1)])
        assert link.sysids == {254, 255} and len(link.peers) == 2
        link.send(hb(1, 1))
        assert a.recv(100) == hb(1, 1) and b.recv(100) == hb(1, 1)
        a.close()
        wait_until(lambda: (link.read(), len(link.peers) == 1)[1], 5, what="closed client removed")
        link.send(hb(1, 1, 2))
        assert b.recv(100) == hb(1, 1, 2)
    finally:
        link.close()
        a.close()
        b.close()


@pytest.mark.io
def test_tcp_client_reconnects_when_the_server_goes_away() -> None:
    # the server's port is taken (bound to port 0) before the link connects, but nobody listens on it yet:
    # a connection to a bound socket that does not listen is refused, as to no socket at all
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    port = server.getsockname()[1]
    link = open_link(f"tcp:127.0.0.1:{port}", "vehicle")   # nobody listens yet: not an error
    try:
        link.send(hb())
        assert link.counters.dropped == 1 and not link.connected
        server.listen()
        server.settimeout(10)

        def accept_one() -> socket.socket:
            deadline = time.monotonic() + 10
            server.setblocking(False)
            while time.monotonic() < deadline:
                link.tick(time.monotonic())
                link.read()
                try:
                    conn, _ = server.accept()
                    conn.settimeout(5)
                    return conn
                except BlockingIOError:
                    time.sleep(0.01)
            raise AssertionError("no connection from the tcp link")

        c1 = accept_one()
        wait_until(lambda: (link.read(), link.connected)[1], 5, what="connected")
        c1.sendall(hb(1, 1))
        assert collect(link, 1)[0][1] == hb(1, 1)
        link.send(hb(255, 190))
        assert c1.recv(100) == hb(255, 190)
        c1.close()
        wait_until(lambda: (link.read(), not link.connected)[1], 5, what="disconnect noticed")
        c2 = accept_one()
        wait_until(lambda: (link.read(), link.connected)[1], 5, what="reconnected")
        link.send(hb(255, 190, 1))
        assert c2.recv(100) == hb(255, 190, 1)
        c2.close()
    finally:
        server.close()
        link.close()


# ------------------------------------------------------------------------------------------ serial
def test_serial_over_a_pty() -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    link = open_link(f"{path},115200", "radio")
    try:
        attrs = termios.tcgetattr(link._conns[next(iter(link._conns))].fd)
        assert attrs[4] == termios.B115200 and attrs[5] == termios.B115200
        assert not attrs[3] & (termios.ICANON | termios.ECHO)      # raw mode
        frame = hb(1, 1)
        os.write(master, b"\x00garbage" + frame[:4])
        os.write(master, frame[4:] + hb(1, 1, 1))
        got = collect(link, 2)
        assert [f for _h, f in got] == [frame, hb(1, 1, 1)]
        assert link.counters.malformed == 1 and link.sysids == {1}
        link.send(hb(255, 190))
        os.set_blocking(master, False)
        out = wait_until(lambda: _read_some(master), 5, what="bytes on the pty master")
        assert out == hb(255, 190)
        os.close(slave)
        os.close(master)                            # the device goes away: the link notices, retries
        wait_until(lambda: (link.read(), not link.peers)[1], 5, what="hangup noticed")
        link.tick(time.monotonic() + 10)            # reopening a vanished device is not an error
        link.send(hb())
        assert link.counters.dropped == 1
    finally:
        link.close()


def _read_some(fd: int) -> bytes:
    try:
        return os.read(fd, 1000)
    except BlockingIOError:
        return b""


@pytest.mark.io
def test_a_link_asked_for_port_0_names_the_port_it_was_bound_to() -> None:
    link = open_link("udpin:127.0.0.1:0")
    try:
        port = link.local_address[1]
        assert port != 0 and link.bound_url == f"udpin:127.0.0.1:{port}"
        # a link given its port names that port: a udpout link to the one above (a udpin link given a fixed
        # port would need a port known to be free, which only binding port 0 guarantees)
        fixed = open_link(f"udpout:127.0.0.1:{port}")
        try:
            assert fixed.bound_url == fixed.spec.url == f"udpout:127.0.0.1:{port}"
        finally:
            fixed.close()
    finally:
        link.close()
