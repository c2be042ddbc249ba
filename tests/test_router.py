"""gateway.mavlink.router in-process, with real sockets on free loopback ports: routing, hooks, timers, stop."""

from __future__ import annotations

import os
import select
import signal
import socket
import struct
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gateway.mavlink import frames as F
from gateway.mavlink.links import Link, open_link
from gateway.mavlink.router import Router
from tests.support import wait_until

VEHICLE, GCS_A, GCS_B = 1, 255, 254


def enc(sysid: int, compid: int = 1, key: bytes | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
    return mav


def hb(sysid: int, seq: int = 0) -> bytes:
    mav = enc(sysid)
    mav.seq = seq & 0xFF
    return mav.heartbeat_encode(6 if sysid > 200 else 2, 8 if sysid > 200 else 12, 0, 0, 4).pack(mav)


def system_time(sysid: int, n: int) -> bytes:
    mav = enc(sysid)
    mav.seq = n & 0xFF
    return mav.system_time_encode(n * 1000, n).pack(mav)


def command_long(src: int, target: int, n: int = 0) -> bytes:
    mav = enc(src, 190)
    return mav.command_long_encode(target, 1, 400, 0, 1, n, 0, 0, 0, 0, 0).pack(mav)


def command_ack(src: int, target: int) -> bytes:
    mav = enc(src)
    return mav.command_ack_encode(400, 0, 0, 0, target, 0).pack(mav)


class Client:
    """A UDP endpoint talking to one of the router's udpin links."""

    def __init__(self, link: Link) -> None:
        self.addr = ("127.0.0.1", link.local_address[1])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5)
        self.received: list[bytes] = []

    def send(self, *frames: bytes) -> None:
        for f in frames:
            self.sock.sendto(f, self.addr)

    def recv_until(self, frame: bytes, timeout: float = 5.0) -> list[bytes]:
        """Receive until `frame` arrives; return everything received before it (it excluded)."""
        deadline = time.monotonic() + timeout
        before: list[bytes] = []
        while True:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                raise AssertionError(f"timed out waiting for {frame!r}; got {before!r}") from None
            if data == frame:
                return before
            before.append(data)

    def close(self) -> None:
        self.sock.close()


class Harness:
    """A Router in a thread, a udpin vehicle link and udpin GCS links, each with registered clients."""

    def __init__(self, n_gcs: int = 2) -> None:
        self.vehicle_link = open_link("udpin:127.0.0.1:0", "vehicle")
        self.gcs_links = [open_link("udpin:127.0.0.1:0", f"gcs{i}") for i in range(n_gcs)]
        self.router = Router(self.vehicle_link, self.gcs_links)
        self.thread = threading.Thread(target=self.router.run, daemon=True)
        self.clients: list[Client] = []

    def start(self) -> "Harness":
        self.thread.start()
        return self

    def client(self, link: Link, sysid: int) -> Client:
        """A client on `link` that has announced itself with a heartbeat from `sysid`."""
        c = Client(link)
        self.clients.append(c)
        n = len(link.peers)
        c.send(hb(sysid))
        wait_until(lambda: len(link.peers) > n and sysid in link.sysids, 5, what=f"peer {sysid} on {link.name}")
        return c

    def close(self) -> None:
        self.router.stop()
        self.thread.join(5)
        assert not self.thread.is_alive()
        for c in self.clients:
            c.close()
        for link in [self.vehicle_link, *self.gcs_links]:
            link.close()
        self.router.close()


@pytest.fixture
def h():
    harness = Harness().start()
    yield harness
    harness.close()


def setup_three(h: Harness) -> tuple[Client, Client, Client]:
    v = h.client(h.vehicle_link, VEHICLE)
    a = h.client(h.gcs_links[0], GCS_A)
    b = h.client(h.gcs_links[1], GCS_B)
    # drain the announcement heartbeats that were forwarded
    v.recv_until(hb(GCS_B))
    a.recv_until(hb(GCS_B))
    return v, a, b


# -------------------------------------------------------------------------------------------- routing
@pytest.mark.io
def test_byte_identity_both_ways(h: Harness) -> None:
    v, a, b = setup_three(h)
    key = bytes(range(32))
    signed = enc(VEHICLE, key=key)
    up = [system_time(VEHICLE, i) for i in range(5)]
    up += [signed.heartbeat_encode(2, 12, 0, 0, 4).pack(signed)]                       # signed
    up += [enc(VEHICLE).heartbeat_encode(2, 12, 0, 0, 4).pack(enc(VEHICLE), force_mavlink1=True)]  # v1
    up += [bytes([0xFD, 2, 0, 0, 0, VEHICLE, 1, 0x39, 0x30, 0x00, 7, 7, 1, 2])]      # unknown msgid
    v.send(*up)
    marker = hb(VEHICLE, 99)
    v.send(marker)
    assert a.recv_until(marker) == up and b.recv_until(marker) == up
    down = [system_time(GCS_A, i) for i in range(5)] + [command_long(GCS_A, VEHICLE)]
    a.send(*down)
    a.send(hb(GCS_A, 7))
    assert v.recv_until(hb(GCS_A, 7)) == down
    assert b.recv_until(hb(GCS_A, 7)) == down[:-1]  # the other GCS too, except what targets the vehicle
    assert h.vehicle_link.counters.unknown_msgid == 1


@pytest.mark.io
def test_two_gcs_get_telemetry_and_see_each_other(h: Harness) -> None:
    v, a, b = setup_three(h)
    a.send(hb(GCS_A, 1))
    b.recv_until(hb(GCS_A, 1))
    b.send(hb(GCS_B, 1))
    assert hb(GCS_A, 1) not in a.recv_until(hb(GCS_B, 1))   # never echoed to the sender
    v.send(system_time(VEHICLE, 1))
    a.recv_until(system_time(VEHICLE, 1))
    b.recv_until(system_time(VEHICLE, 1))


@pytest.mark.io
def test_two_peers_on_one_udpin_link_see_each_other_not_themselves(h: Harness) -> None:
    v = h.client(h.vehicle_link, VEHICLE)
    a1 = h.client(h.gcs_links[0], GCS_A)
    a2 = h.client(h.gcs_links[0], GCS_B)
    a1.send(hb(GCS_A, 5))
    a2.recv_until(hb(GCS_A, 5))
    v.recv_until(hb(GCS_A, 5))
    a2.send(hb(GCS_B, 5))
    assert hb(GCS_A, 5) not in a1.recv_until(hb(GCS_B, 5))


@pytest.mark.io
def test_targeted_frames_go_only_where_the_target_was_seen(h: Harness) -> None:
    v, a, b = setup_three(h)
    # vehicle answers GCS A only
    v.send(command_ack(VEHICLE, GCS_A))
    v.send(hb(VEHICLE, 1))
    assert a.recv_until(hb(VEHICLE, 1)) == [command_ack(VEHICLE, GCS_A)]
    assert b.recv_until(hb(VEHICLE, 1)) == []
    # a command from A to the vehicle does not go to B
    a.send(command_long(GCS_A, VEHICLE))
    a.send(hb(GCS_A, 2))
    assert v.recv_until(hb(GCS_A, 2)) == [command_long(GCS_A, VEHICLE)]
    assert b.recv_until(hb(GCS_A, 2)) == []
    # A can target B (GCS to GCS), the vehicle does not get it
    a.send(command_long(GCS_A, GCS_B))
    a.send(hb(GCS_A, 3))
    assert b.recv_until(hb(GCS_A, 3)) == [command_long(GCS_A, GCS_B)]
    assert v.recv_until(hb(GCS_A, 3)) == []
    # broadcast (0) goes everywhere; a target seen nowhere goes nowhere and is counted
    a.send(command_long(GCS_A, 0), command_long(GCS_A, 77))
    a.send(hb(GCS_A, 4))
    assert v.recv_until(hb(GCS_A, 4)) == [command_long(GCS_A, 0)]
    assert b.recv_until(hb(GCS_A, 4)) == [command_long(GCS_A, 0)]
    assert h.router.unroutable == 1
    # truncated target (COMMAND_ACK with target 0 has its target bytes cut): broadcast
    v.send(command_ack(VEHICLE, 0))
    v.send(hb(VEHICLE, 5))
    assert a.recv_until(hb(VEHICLE, 5)) == [command_ack(VEHICLE, 0)]
    assert b.recv_until(hb(VEHICLE, 5)) == [command_ack(VEHICLE, 0)]


@pytest.mark.io
def test_malformed_frames_at_both_sides_are_counted_and_traffic_goes_on(h: Harness) -> None:
    v, a, b = setup_three(h)
    bad = bytearray(system_time(VEHICLE, 3))
    bad[12] ^= 0xFF
    v.send(b"noise", bytes(bad), system_time(VEHICLE, 1)[:-4], b"\x00" + system_time(VEHICLE, 2))
    v.send(hb(VEHICLE, 1))
    assert a.recv_until(hb(VEHICLE, 1)) == [system_time(VEHICLE, 2)]
    a.send(b"\xfd\xff\x00garbage", b"x" * 300, system_time(GCS_A, 9))
    v.recv_until(system_time(GCS_A, 9))
    wait_until(lambda: h.vehicle_link.counters.malformed == 4 and h.gcs_links[0].counters.malformed == 2, 5,
               what="malformed counters")


# ---------------------------------------------------------------------------------------------- hooks
@pytest.mark.io
def test_guard_exception_drops_the_frame_and_the_router_goes_on(h: Harness) -> None:
    calls = []

    def guard(link: Link, header: F.FrameHeader, frame: bytes) -> bytes | None:
        calls.append(header.msgid)
        if struct.unpack_from("<f", F.full_payload(frame, header), 4)[0] == 13.0:   # param2
            raise RuntimeError("cannot judge")
        return frame

    h.router.add_guard(76, guard)
    v, a, b = setup_three(h)
    boom = command_long(GCS_A, VEHICLE, 13)
    ok = command_long(GCS_A, VEHICLE, 1)
    a.send(boom, boom, boom, ok, hb(GCS_A, 1))
    assert v.recv_until(hb(GCS_A, 1)) == [ok]
    assert b.recv_until(hb(GCS_A, 1)) == []          # targeted at the vehicle: not to the other GCS
    assert h.router.guard_errors == 3 and h.router.guard_drops == 3 and calls == [76] * 4


@pytest.mark.io
def test_guard_returning_a_non_frame_is_a_guard_error(h: Harness) -> None:
    h.router.add_guard(76, lambda link, header, frame: b"not a frame")
    v, a, b = setup_three(h)
    a.send(command_long(GCS_A, VEHICLE), hb(GCS_A, 1))
    assert v.recv_until(hb(GCS_A, 1)) == []
    assert h.router.guard_errors == 1


@pytest.mark.io
def test_an_error_serving_one_link_does_not_stop_the_others() -> None:
    h = Harness(n_gcs=2)
    broken = h.gcs_links[1]

    def read_raw_then_fail():
        broken.sock.recv(65536)
        raise RuntimeError("bug")
        yield  # pragma: no cover

    broken.read_raw = read_raw_then_fail
    h.start()
    try:
        v = h.client(h.vehicle_link, VEHICLE)
        a = h.client(h.gcs_links[0], GCS_A)
        c = Client(broken)
        h.clients.append(c)
        c.send(hb(GCS_B))
        wait_until(lambda: h.router.link_errors >= 1, 5, what="link error counted")
        v.send(system_time(VEHICLE, 1))
        a.recv_until(system_time(VEHICLE, 1))
    finally:
        h.close()


@pytest.mark.io
def test_guard_rewrites_and_drops(h: Harness) -> None:
    seen_by_observer: list[bytes] = []

    def guard(link: Link, header: F.FrameHeader, frame: bytes) -> bytes | None:
        p = bytearray(F.full_payload(frame, header))
        if p[16] == 99:          # SET_ATTITUDE_TARGET body_roll_rate first byte used as a drop marker
            return None
        p[32:36] = bytes(4)      # thrust -> 0
        return F.repack(frame, header, bytes(p))

    h.router.add_observer(82, lambda link, hd, f: seen_by_observer.append(f), from_vehicle=False)
    h.router.add_guard(82, guard)
    v, a, b = setup_three(h)
    mav = enc(GCS_A, 190)
    original = mav.set_attitude_target_encode(0, 0, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9).pack(mav)
    hd = F.parse_header(original)
    expected = guard(h.gcs_links[0], hd, original)
    a.send(original, hb(GCS_A, 1))
    assert v.recv_until(hb(GCS_A, 1)) == [expected]
    assert b.recv_until(hb(GCS_A, 1)) == [expected]    # other GCSs see what the vehicle got
    assert mavlink.MAVLink(None).decode(bytearray(expected)).thrust == 0.0
    drop = bytearray(F.full_payload(original, hd))
    drop[16] = 99
    a.send(F.repack(original, hd, bytes(drop)), hb(GCS_A, 2))
    assert v.recv_until(hb(GCS_A, 2)) == []
    assert seen_by_observer[0] == original and len(seen_by_observer) == 2
    assert h.router.guard_drops == 1


@pytest.mark.io
def test_observers_both_directions_and_their_exceptions(h: Harness) -> None:
    up, down = [], []
    h.router.add_observer(2, lambda link, hd, f: up.append((link.name, hd.sysid, f)), from_vehicle=True)
    h.router.add_observer(2, lambda link, hd, f: 1 / 0, from_vehicle=True)
    h.router.add_observer(2, lambda link, hd, f: down.append((link.name, hd.sysid)), from_vehicle=False)
    v, a, b = setup_three(h)
    v.send(system_time(VEHICLE, 1))
    a.recv_until(system_time(VEHICLE, 1))            # forwarded despite the raising observer
    a.send(system_time(GCS_A, 2))
    v.recv_until(system_time(GCS_A, 2))
    assert up == [("vehicle", VEHICLE, system_time(VEHICLE, 1))] and down == [("gcs0", GCS_A)]
    assert h.router.observer_errors == 1


# ------------------------------------------------------------------------------ timers, sends, stop
@pytest.mark.io
def test_call_every_without_drift_and_own_sends() -> None:
    h = Harness(n_gcs=1)
    ticks: list[float] = []
    h.router.call_every(0.02, lambda: ticks.append(time.monotonic()))
    h.router.call_every(0.05, lambda: h.router.send_to_gcs(hb(VEHICLE, 42)))
    h.router.call_every(0.05, lambda: h.router.send_to_vehicle(hb(200, 43)))
    h.router.call_every(0.05, lambda: 1 / 0)
    h.start()
    try:
        v = h.client(h.vehicle_link, VEHICLE)
        g = h.client(h.gcs_links[0], GCS_A)
        g.recv_until(hb(VEHICLE, 42))
        v.recv_until(hb(200, 43))
        t0 = time.monotonic()
        n0 = len(ticks)
        wait_until(lambda: time.monotonic() - t0 > 1.0, 5)
        n = len(ticks) - n0
        assert 20 <= n <= 52                            # ~50 at 50 Hz; a loaded machine may skip some
        assert h.router.timer_errors >= 1
    finally:
        h.close()


def test_timer_deadlines_stay_on_their_grid() -> None:
    adv = Router._advance
    assert adv(1.0, 0.01, 1.0005) == pytest.approx(1.01)         # late by 0.5 ms: next one is not
    assert adv(1.0, 0.01, 1.0345) == pytest.approx(1.04)         # 3 periods missed: skipped, on grid
    due = 0.0
    for _ in range(1, 1001):                                     # always served 0.3 ms late: no drift
        due = adv(due, 0.01, due + 0.0003)
    assert due == pytest.approx(10.0)


@pytest.mark.io
def test_a_parked_timer_keeps_its_phase_and_runs_again_at_its_next_deadline() -> None:
    """As the lockstep harness turns (`turn`, at `next_due`): a parked timer's deadlines pass in the turns
    as a running timer's would, without its call; resumed in a turn at or after a deadline, it runs then."""
    v, g = open_link("udpin:127.0.0.1:0"), open_link("udpin:127.0.0.1:0")
    r = Router(v, [g])
    clock = [100.0]
    r._monotonic = lambda: clock[0]
    calls: list[float] = []
    t = r.call_every(0.01, lambda: calls.append(clock[0]), parked=True)
    try:
        assert r.next_due() == pytest.approx(100.01)        # the harness still turns at its deadlines
        for now in (100.0105, 100.0205, 100.0305):
            clock[0] = now
            r.turn([])
        assert calls == [] and t.due == pytest.approx(100.04)
        clock[0] = 100.0402
        r.call_soon(t.resume)                              # e.g. a guard that holds a setpoint, in this turn
        r.turn([])
        assert calls == [100.0402]                         # its deadline 100.04 came before this turn
        clock[0] = 100.045
        r.call_soon(t.park)
        r.turn([])
        clock[0] = 100.0551
        r.turn([])                                         # 100.05 passes, not called
        clock[0] = 100.059
        r.call_soon(t.resume)
        r.turn([])                                         # the next deadline, 100.06, is still to come
        assert calls == [100.0402] and t.due == pytest.approx(100.06)
    finally:
        r.close()
        v.close()
        g.close()


@pytest.mark.io
def test_the_link_ticks_share_the_phase_of_a_timer_of_their_period() -> None:
    """One wake-up for both: the links' 0.1 s housekeeping ticks in the phase of the gateway's 0.1 s timer."""
    from gateway.mavlink.router import TICK_PERIOD_S
    v, g = open_link("udpin:127.0.0.1:0"), open_link("udpin:127.0.0.1:0")
    r = Router(v, [g])
    clock = [100.0]
    r._monotonic = lambda: clock[0]
    ticks: list[float] = []
    v.tick = lambda now: ticks.append(now)               # type: ignore[method-assign]
    r.call_every(TICK_PERIOD_S, lambda: None)
    clock[0] = 100.037                                   # run() starts later than the gateway was built
    try:
        assert r.next_due() == pytest.approx(100.1)
        for now in (100.1, 100.2, 100.35):
            clock[0] = now
            r.turn([])
        assert ticks == [100.1, 100.2, 100.35] and r.next_due() == pytest.approx(100.4)
    finally:
        r.close()
        v.close()
        g.close()


@pytest.mark.io
@pytest.mark.parametrize("plane", ["python", "compiled"])
def test_a_parked_timer_does_not_wake_the_loop(plane: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from gateway.mavlink import dataplane
    if plane == "compiled" and dataplane.compiled_module() is None:
        pytest.skip("the compiled data plane is not built")
    monkeypatch.setenv(dataplane.ENV_VAR, plane)
    h = Harness(n_gcs=1)
    turns, fast, slow = [0], [], []
    turn = h.router._turn

    def counted(served: list) -> None:
        turns[0] += 1
        turn(served)
    h.router._turn = counted                               # type: ignore[method-assign]
    t = h.router.call_every(0.001, lambda: fast.append(time.monotonic()), parked=True)
    h.router.call_every(0.05, lambda: slow.append(turns[0]))
    h.start()
    try:
        wait_until(lambda: len(slow) >= 6, 10, what="six runs of the 50 ms timer")
        assert h.router.data_plane == plane
        assert fast == []
        assert slow[-1] - slow[0] < 60          # ~5 x (1 timer + 2 link ticks and waits of 0.1 s); 1 ms: ~250
        h.router.call_soon(t.resume)
        wait_until(lambda: len(fast) >= 20, 10, what="the resumed 1 ms timer")
        assert all(b > a for a, b in zip(fast, fast[1:]))
    finally:
        h.close()


@pytest.mark.io
def test_the_compiled_plane_calls_the_timers_within_its_run_with_what_it_served_counted(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The compiled plane's on_due: a timer due while the plane serves the vehicle's telemetry (a slot's) runs
    without the plane's run ending (one run for many timer calls), and sees every frame the plane served counted
    in the link (frames_in, peer.last_rx, arrival_t) as a turn after the run's end would; a stop from a timer
    ends the loop."""
    from gateway.mavlink import dataplane
    from gateway.mavlink.router import LatestFrame
    if dataplane.compiled_module() is None:
        pytest.skip("the compiled data plane is not built")
    monkeypatch.setenv(dataplane.ENV_VAR, "compiled")
    h = Harness(n_gcs=1)
    slot = LatestFrame()
    slot.sysid, slot.compid = VEHICLE, 1
    h.router.add_latest(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, slot)
    runs = [0]
    run = dataplane.CompiledPlane.run

    def counted(self: dataplane.CompiledPlane, timeout: float, on_due=None) -> list:
        runs[0] += 1
        return run(self, timeout, on_due)
    monkeypatch.setattr(dataplane.CompiledPlane, "run", counted)
    seen: list[tuple[int, int, float, float, float]] = []
    link = h.vehicle_link

    def tick() -> None:
        last_rx = link.peers[0].last_rx if link.peers else -1.0
        seen.append((slot.count, link.counters.frames_in, slot.t, link.arrival_t, last_rx))
    h.router.call_every(0.002, tick)
    h.start()
    try:
        v = h.client(link, VEHICLE)
        a = h.client(h.gcs_links[0], GCS_A)
        wait_until(lambda: len(seen) >= 5, 10, what="the timer")
        runs0, calls0 = runs[0], len(seen)
        for n in range(1, 201):
            v.send(system_time(VEHICLE, n))
            if n % 20 == 0:
                a.recv_until(system_time(VEHICLE, n))              # served (forwarded) by then
                wait_until(lambda: len(seen) > calls0 + n // 4, 10, what="timer calls among the telemetry")
        wait_until(lambda: seen[-1][0] == 200, 10, what="every frame in the slot, seen by the timer")
        assert h.router.data_plane == "compiled" and h.router.plane is not None and h.router.plane.served >= 200
        taken = [x for x in seen if x[0]]
        assert all(frames_in >= count for count, frames_in, *_ in taken)          # counted before the timer ran
        assert all(arrival >= t and last_rx >= t for _, _, t, arrival, last_rx in taken)
        assert len(seen) - calls0 > 4 * (runs[0] - runs0 + 1)              # the timers ran within the runs
        h.router.call_soon(lambda: h.router.call_every(0.002, h.router.stop))
        h.thread.join(5)
        assert not h.thread.is_alive()                                    # stopped from a timer in the run
    finally:
        h.close()


@pytest.mark.io
def test_stop_from_another_thread_event_and_call_soon() -> None:
    v = open_link("udpin:127.0.0.1:0")
    g = open_link("udpin:127.0.0.1:0")
    r = Router(v, [g])
    ev = threading.Event()
    t = threading.Thread(target=r.run, args=(ev,))
    t.start()
    ran = threading.Event()
    r.call_soon(ran.set)
    assert ran.wait(5)
    ev.set()
    t.join(5)
    assert not t.is_alive()
    t = threading.Thread(target=r.run)
    t.start()
    time.sleep(0.05)
    r.stop()
    t.join(5)
    assert not t.is_alive()
    r.close()
    v.close()
    g.close()


@pytest.mark.io
def test_stop_before_run_is_not_lost() -> None:
    v = open_link("udpin:127.0.0.1:0")
    g = open_link("udpin:127.0.0.1:0")
    r = Router(v, [g])
    r.stop()                                       # e.g. SIGINT between setup and run()
    t0 = time.monotonic()
    r.run()
    assert time.monotonic() - t0 < 1
    r.close()
    v.close()
    g.close()


@pytest.mark.io
def test_stop_from_a_signal_handler_in_the_main_thread() -> None:
    v = open_link("udpin:127.0.0.1:0")
    g = open_link("udpin:127.0.0.1:0")
    r = Router(v, [g])
    old = signal.signal(signal.SIGUSR1, lambda *_: r.stop())
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGUSR1))
    timer.start()
    t0 = time.monotonic()
    try:
        r.run()
    finally:
        signal.signal(signal.SIGUSR1, old)
        timer.cancel()
        r.close()
        v.close()
        g.close()
    assert time.monotonic() - t0 < 3


@pytest.mark.io
def test_tcp_gcs_and_serial_vehicle() -> None:
    master, slave = os.openpty()
    vehicle = open_link(os.ttyname(slave) + ",921600", "radio")
    gcs = open_link("tcpin:127.0.0.1:0", "tcp-gcs")
    r = Router(vehicle, [gcs])
    t = threading.Thread(target=r.run)
    t.start()
    c = socket.create_connection(gcs.local_address, timeout=5)
    try:
        wait_until(lambda: gcs.peers, 5, what="tcp client accepted")
        frames = [system_time(VEHICLE, i) for i in range(50)]
        os.write(master, b"".join(frames))
        data = b""
        while len(data) < sum(map(len, frames)):
            data += c.recv(65536)
        assert data == b"".join(frames)
        c.sendall(command_long(GCS_A, 0))
        os.set_blocking(master, False)
        got = wait_until(lambda: _read_some(master), 5, what="command on the serial side")
        assert got == command_long(GCS_A, 0)
    finally:
        r.stop()
        t.join(5)
        c.close()
        r.close()
        vehicle.close()
        gcs.close()
        os.close(master)
        os.close(slave)


def _read_some(fd: int) -> bytes:
    try:
        return os.read(fd, 1000)
    except BlockingIOError:
        return b""


@pytest.mark.io
def test_latest_frame_slot_keeps_the_last_frame_of_its_source_with_the_arrival_time() -> None:
    from gateway.mavlink.router import LatestFrame
    h = Harness(n_gcs=1)
    slot = LatestFrame()
    slot.sysid, slot.compid = VEHICLE, 1
    h.router.add_latest(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, slot)
    h.start()
    try:
        v = h.client(h.vehicle_link, VEHICLE)
        a = h.client(h.gcs_links[0], GCS_A)
        ours, other_component = system_time(VEHICLE, 1), enc(VEHICLE, 2).system_time_encode(0, 2).pack(enc(VEHICLE, 2))
        before = time.monotonic()
        v.send(ours, other_component)
        a.recv_until(other_component)                        # both forwarded as ever
        assert slot.frame == ours and before - 0.01 <= slot.t <= time.monotonic()
    finally:
        h.close()


@pytest.mark.io
def test_a_giant_datagram_on_a_gcs_link_does_not_hold_up_the_vehicle_link() -> None:
    """Fair reading: 1,000 guarded frames in one GCS datagram, then one vehicle frame: the vehicle frame is
    handled within the first few turns, not after the 1,000; every GCS frame is still judged and forwarded."""
    from gateway.mavlink.router import FRAMES_PER_TURN
    h = Harness(n_gcs=1)
    order: list[str] = []

    def judge(link: Link, header: F.FrameHeader, frame: bytes) -> bytes:
        order.append("gcs")
        return frame

    h.router.add_guard(mavlink.MAVLINK_MSG_ID_COMMAND_LONG, judge)
    h.router.add_observer(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, lambda *a: order.append("vehicle"), from_vehicle=True)
    h.start()
    try:
        v = h.client(h.vehicle_link, VEHICLE)
        g = h.client(h.gcs_links[0], GCS_A)
        giant = b"".join(command_long(GCS_A, VEHICLE, i % 200) for i in range(1000))
        h.router.call_soon(lambda: (g.sock.sendto(giant, g.addr), v.sock.sendto(system_time(VEHICLE, 1), v.addr),
                                    wait_until(lambda: select.select([h.vehicle_link.fileno()], [], [], 0)[0], 5)))
        wait_until(lambda: order.count("gcs") == 1000 and "vehicle" in order, 10, what="every frame handled")
        assert FRAMES_PER_TURN <= 64 and order.index("vehicle") <= FRAMES_PER_TURN     # 1,000 without fairness
        assert h.gcs_links[0].counters.full_turns == 1000 // FRAMES_PER_TURN          # counted: on the status line
        assert h.vehicle_link.counters.full_turns == 0
    finally:
        h.close()
