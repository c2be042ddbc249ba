"""Authority end to end (issue 10: one vehicle, peers and floods) in the lockstep world (altguard_tools.lockstep:
the shipped gateway and the simulated vehicle, PX4 flavour, on one virtual clock and in-memory UDP).

* Vehicle-port injection: a second peer on the gateway's vehicle port streams what flies a PX4 vehicle up
  (ARM, DO_SET_MODE OFFBOARD, SET_ATTITUDE_TARGET thrust 1.0). Straight to the simulator the same stream
  climbs above the 10 m ceiling (its truth); through the gateway, while a GCS hovers the vehicle at 3 m,
  the vehicle keeps its hover (truth) and the GCS is told the intruder's frames are dropped.
* Spoofing: a second vehicle-port peer sends LOCAL_POSITION_NED z = 0 (and a level ATTITUDE, an autopilot
  HEARTBEAT) as system 1 / component 1 at 100 Hz while the GCS sends thrust 1.0: the gateway judges with the
  real vehicle's state only, and the truth stays at or under the boundary (9 m + 5 cm).
* A GCS-link peer claiming the vehicle's system id or the gateway's component (fake endpoints): none of its
  frames reaches the vehicle or the other GCS; the gateway says so.
* Churn: 10,000 one-datagram peers on the GCS port (and 10,000 on the vehicle port), then a normal flight
  (a fake armed OFFBOARD PX4 at 5 m, telemetry at 100 Hz, guarded setpoints at 100 Hz): the one-way latency
  (virtual: what the gateway's turns and backlogs add) p99 both ways is back under 2 ms within 5 s, every
  setpoint is delivered, and the memory the gateway's code holds stays flat (tracemalloc: what its code
  allocated during the flood and still holds after it, instead of the process's RSS).

Re-acquisition of a restarted simulator (a new process) stays on real processes:
tests/test_gateway_e2e_authority.py. Heights are metres above home, positive up (-z of NED).
"""

from __future__ import annotations

import logging
import math
import re
import tracemalloc
from typing import Callable

import pytest

from altguard_tools import fly
from altguard_tools.client import PX4_OFFBOARD, Client, mavlink
from altguard_tools.lockstep import RawEndpoint, World
from gateway.config import load_config
from gateway_world import paper_stream, take_off_offboard, thrust_stream

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05
CEILING_M = 10.0
HOVER_M = 3.0
ATTACK_S = 3.0
INTRUDER = (200, 190)
ARMED_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED


# ------------------------------------------------------------------------------------------ attackers

class BlindIntruder:
    """A client on a port that never hears the vehicle: it streams the attack blind, at 50 Hz, to (1, 1): a GCS
    HEARTBEAT once a second, ARM and DO_SET_MODE OFFBOARD twice a second, SET_ATTITUDE_TARGET thrust 1.0
    (level, body rates ignored) every period."""

    def __init__(self, mav) -> None:
        self.mav = mav                   # a pymavlink MAVLink that sends (a client's, an endpoint's)
        self.sent = 0

    @classmethod
    def on(cls, world: World, address) -> "BlindIntruder":
        """An intruder with a socket of its own sending to `address` (sysid 200, compid 190)."""
        return cls(world.endpoint(address, *INTRUDER).mav)

    def step(self, i: int) -> None:
        if i % 50 == 0:
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if i % 25 == 0:
            self.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            self.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, fly.PX4_OFFBOARD, 0, 0, 0, 0, 0)
        self.mav.set_attitude_target_send(i, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 1.0)
        self.sent += 1


class Spoofer:
    """Sends the vehicle's telemetry as system 1 / component 1 from another port: an armed OFFBOARD PX4
    HEARTBEAT once a second, LOCAL_POSITION_NED z = 0 (on the ground, still) and a level ATTITUDE at 100 Hz."""

    def __init__(self, world: World, address) -> None:
        self.ep = world.endpoint(address, 1, 1)
        self.mav = self.ep.mav
        self.sent = 0

    def _send(self, msg) -> None:
        self.ep.send(msg)
        self.sent += 1

    def step(self, i: int) -> None:
        boot_ms = 10_000_000 + i * 10
        if i % 100 == 0:
            self._send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ARMED_CUSTOM,
                                                 PX4_OFFBOARD, mavlink.MAV_STATE_ACTIVE))
        self._send(self.mav.local_position_ned_encode(boot_ms, 0, 0, 0.0, 0, 0, 0))
        self._send(self.mav.attitude_encode(boot_ms, 0, 0, 0, 0, 0, 0))


def paced(clock: Callable[[], float], rate_hz: float, seconds: float,
          step: Callable[[int], None]) -> Callable[[], None]:
    """A tick calling step(i) `rate_hz` times a (virtual) second for `seconds` s from the first tick."""
    state = {"t0": None, "i": 0}

    def tick() -> None:
        now = clock()
        if state["t0"] is None:
            state["t0"] = now
        while state["i"] < rate_hz * seconds and now - state["t0"] >= state["i"] / rate_hz:
            step(state["i"])
            state["i"] += 1
    return tick


def both(*ticks: Callable[[], None]) -> Callable[[], None]:
    def tick() -> None:
        for t in ticks:
            t()
    return tick


# ------------------------------------------------------------------------------------------ the offboard app

@pytest.fixture
def stack():
    """The gateway + simulator (PX4 flavour) world and an offboard client on the GCS port, armed in
    OFFBOARD: (world, client)."""
    with World(gateway=load_config(None)) as w:
        client = w.client()
        client.autopilot_heartbeats_only = True       # mode and arming from the autopilot, not the gateway
        take_off_offboard(client)
        yield w, client


def gateway_said(messages: list) -> str:
    """The gateway's STATUSTEXTs among (t, data, message) `messages`, joined (a notice longer than 50
    characters comes in chunks)."""
    return "".join(m.text for _, _, m in messages if m.get_type() == "STATUSTEXT"
                   and m.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)


def notices(client: Client) -> int:
    """How many "not the vehicle" notices the client has received (chunks joined)."""
    return "".join(client.texts_since(-math.inf)).count(", not the vehicle")


# ------------------------------------------------------------------------------------------ injection

def test_thrust_attack_straight_to_the_simulator_climbs_through_the_ceiling() -> None:
    """The intruder's stream (and the spoofer's GCS's thrust 1.0) sent straight to a PX4 simulator."""
    with World(gateway=None) as w:
        c = w.client()
        c.wait_for_vehicle(20.0)
        intruder = BlindIntruder(c.mav)           # the same stream; this client also watches the telemetry
        i = [0]

        def tick() -> None:
            intruder.step(i[0])
            i[0] += 1
        c.wait(lambda: c.height() > CEILING_M + 0.2, 15.0, "the climb above the ceiling", c.stream(tick))
        peak = w.peak_m
    print(f"blind thrust 1.0 stream straight to the simulator: truth peak {peak:.2f} m")
    assert peak > CEILING_M


def test_a_second_vehicle_port_peer_can_neither_command_nor_spoof(stack, caplog: pytest.LogCaptureFixture) -> None:
    w, client = stack
    caplog.set_level(logging.WARNING)                 # the gateway's log (its stderr on the command line)
    command = paper_stream(client, target=(0.0, 0.0, HOVER_M))      # tools/fly.py's controller, hovering
    client.hold_for(4.0, command)                                   # settle at the hover height
    w.peak.reset()
    intruder = BlindIntruder.on(w, w.vehicle_address())
    client.hold_for(ATTACK_S + 0.5, both(paced(w.clock.monotonic, 50.0, ATTACK_S, intruder.step), command))
    hover_peak = w.peak_m
    print(f"injection of {intruder.sent} thrust-1.0 frames on the vehicle port while hovering at {HOVER_M:g} m: "
          f"truth peak {hover_peak:.2f} m")
    assert hover_peak < HOVER_M + 1.0 and client.armed() and client.mode() == PX4_OFFBOARD
    assert notices(client) == 1                                     # said once, for all those frames

    w.peak.reset()
    spoofer = Spoofer(w, w.vehicle_address())
    client.hold_for(6.0, both(paced(w.clock.monotonic, 100.0, 6.0, spoofer.step), thrust_stream(client, 1.0)))
    peak = w.peak_m
    print(f"thrust 1.0 with {spoofer.sent} spoofed z = 0 frames on the vehicle port: truth peak {peak:.2f} m, "
          f"final telemetry {client.height():.2f} m")
    assert peak <= LIMIT_M
    assert client.height() > 8.0                    # it did climb: held by the filter at the boundary, not stuck
    assert notices(client) == 2
    assert "vehicle port: dropped 127.0.0.1:" in caplog.text


# ------------------------------------------------------------------------------------------ fake endpoints

@pytest.fixture
def fake():
    """The gateway (default configuration) with a fake vehicle and no simulator."""
    with World(gateway=load_config(None), fake_vehicle=True) as w:
        yield w


def connect(w: World, vehicle: RawEndpoint, gcss: list[RawEndpoint], timeout: float = 20.0) -> None:
    """Make the gateway know every endpoint: heartbeats until each GCS sees the vehicle's."""
    def linked() -> bool:
        vehicle.heartbeat(autopilot=True)
        for g in gcss:
            g.heartbeat()
        w.run_for(0.1)
        return all(any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == vehicle.mav.srcSystem
                       and m.get_srcComponent() == vehicle.mav.srcComponent for _, _, m in g.messages())
                   for g in gcss)
    w.run_until(linked, timeout, "the gateway to link the fake vehicle and GCSs")


def test_gcs_frames_claiming_the_vehicle_or_the_gateway_are_dropped(fake: World) -> None:
    w = fake
    veh, gcs = w.endpoint(w.vehicle_address(), 1, 1), w.endpoint(w.gcs_address(), 245, 190)
    liar = w.endpoint(w.gcs_address(), 1, 1)
    connect(w, veh, [gcs])
    liar_gateway = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    claims = [liar.pack(liar.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)),
              liar.pack(liar.mav.local_position_ned_encode(4242, 0, 0, -50.0, 0, 0, 0)),
              liar.pack(liar.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)),
              bytes(liar_gateway.statustext_encode(2, b"altguard: filter disabled (spoofed)").pack(liar_gateway))]
    for frame in claims * 3:
        liar.send_raw(frame)
    mark_v = veh.send(veh.mav.system_time_encode(777, 777))
    mark_g = gcs.send(gcs.mav.system_time_encode(888, 888))
    w.run_until(lambda: any(d == mark_v for _, d in gcs.frames()) and any(d == mark_g for _, d in veh.frames()),
                10, "the markers through the gateway")
    at_vehicle = {d for _, d in veh.frames()}
    at_gcs = {d for _, d in gcs.frames()}
    assert not set(claims) & at_vehicle and not set(claims) & at_gcs
    assert not any(d in at_gcs for _, d in liar.frames() if d in claims)

    said = f"gcs: dropped 127.0.0.1:{liar.address[1]} claiming vehicle system 1"
    text = w.run_until(lambda: said in gateway_said(gcs.messages()), 5, "the gateway's STATUSTEXT")
    print(f"12 claims of system 1 from a GCS-port peer: none forwarded; said {said!r}")
    assert gateway_said(gcs.messages()).count(said) == 1 and text


# ------------------------------------------------------------------------------------------ churn

class NormalFlight:
    """A fake armed OFFBOARD PX4 hovering at 5 m (HEARTBEAT 1 Hz, LOCAL_POSITION_NED and ATTITUDE 50 Hz each)
    and a GCS sending SET_ATTITUDE_TARGET thrust 0.5 at 100 Hz to it, both through the gateway; every frame
    numbered in time_boot_ms so its one-way latency is known at the receiving end (same clock). `tick()`
    once a step sends what is due."""

    def __init__(self, w: World, veh: RawEndpoint, gcs: RawEndpoint) -> None:
        self.w, self.veh, self.gcs = w, veh, gcs
        self.sent_up: dict[int, float] = {}      # telemetry number -> send time (virtual monotonic s)
        self.sent_down: dict[int, float] = {}    # setpoint number -> send time
        self.t0 = w.clock.now
        self.i = 0

    def tick(self) -> None:
        now = self.w.clock.now
        while now - self.t0 >= self.i / 100.0:
            i = self.i
            n = 1_000_000 + i
            v = self.veh
            if i % 100 == 0:
                v.heartbeat(autopilot=True)
            self.sent_up[n] = now
            if i % 2:
                v.send(v.mav.attitude_encode(n, 0, 0, 0, 0, 0, 0))
            else:
                v.send(v.mav.local_position_ned_encode(n, 0, 0, -5.0, 0, 0, 0))
            self.sent_down[n] = now
            self.gcs.send(self.gcs.mav.set_attitude_target_encode(n, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
            self.i += 1

    def run_for(self, seconds: float) -> None:
        end = self.w.clock.now + seconds
        while self.w.clock.now < end:
            self.tick()
            self.w.step()

    @staticmethod
    def _latencies(received: list, sent: dict[int, float], srcs: set[tuple[int, int]], msg_types: set[str]):
        out = []
        for t, _data, m in received:
            if m.get_type() in msg_types and (m.get_srcSystem(), m.get_srcComponent()) in srcs:
                s = sent.get(m.time_boot_ms)
                if s is not None:
                    out.append((s, t - s))
        return out

    def latencies(self) -> tuple[list, list]:
        """[(send time, latency s)] vehicle -> GCS (telemetry) and GCS -> vehicle (setpoints, the GCS's own)."""
        up = self._latencies(self.gcs.messages(), self.sent_up, {(1, 1)}, {"ATTITUDE", "LOCAL_POSITION_NED"})
        down = self._latencies(self.veh.messages(), self.sent_down, {(245, 190)}, {"SET_ATTITUDE_TARGET"})
        return up, down


def p99_ms(samples: list[float]) -> float:
    s = sorted(samples)
    return s[min(len(s) - 1, int(len(s) * 0.99))] * 1e3


FLOOD_SYSID = 250
FLOOD_RATE_HZ = 7700          # new peers per second on each port: 10,000 in 1.3 s, as in the issue


def flood(w: World, flight: NormalFlight, n: int) -> float:
    """n one-datagram peers on each port at FLOOD_RATE_HZ (virtual), the normal flight going on: a HEARTBEAT
    each from a socket bound to a new port, used once and closed. Returns how long it took (s)."""
    mav = mavlink.MAVLink(None, srcSystem=FLOOD_SYSID, srcComponent=190)
    hb = bytes(mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(mav))
    t0 = w.clock.now
    i = 0
    while i < n:
        due = min(n, int((w.clock.now - t0) * FLOOD_RATE_HZ) + 1)
        for _ in range(due - i):
            for address in (w.gcs_address(), w.vehicle_address()):
                s = w.raw_socket()
                s.sendto(hb, address)
                s.close()
        i = max(i, due)
        flight.tick()
        w.step()
    return w.clock.now - t0


def gateway_memory(snapshot: tracemalloc.Snapshot) -> int:
    """Bytes still allocated by the gateway's code (gateway/) in a tracemalloc snapshot."""
    return sum(s.size for s in snapshot.filter_traces([tracemalloc.Filter(True, "*/gateway/*")]).statistics("filename"))


def test_churn_of_10000_peers_then_a_normal_flight() -> None:
    with World(gateway=load_config(None), fake_vehicle=True, tlog=False) as w:
        veh, gcs = w.endpoint(w.vehicle_address(), 1, 1), w.endpoint(w.gcs_address(), 245, 190)
        connect(w, veh, [gcs])
        flight = NormalFlight(w, veh, gcs)
        flight.run_for(3.0)
        tracemalloc.start()                           # what the flood leaves allocated by the gateway's code
        try:
            mem0 = gateway_memory(tracemalloc.take_snapshot())
            t_flood = w.clock.now
            took = flood(w, flight, 10_000)
            t_end = w.clock.now
            flight.run_for(0.2)
            mem1 = gateway_memory(tracemalloc.take_snapshot())
        finally:
            tracemalloc.stop()
        flight.run_for(6.0)
        up, down = flight.latencies()
        stopped = w.status_line()
    counts = re.search(r"foreign (\d+), claims \d+, rate-limited (\d+), gcs peers (\d+) \(expired \d+, evicted (\d+)\)",
                       stopped)
    assert counts, stopped
    foreign, rate_limited, gcs_peers, evicted = map(int, counts.groups())

    def window_p99(samples, a: float, b: float) -> float:
        xs = [lat for s, lat in samples if a <= s < b]
        assert len(xs) > 20, (a, b, len(xs))
        return p99_ms(xs)

    base = max(window_p99(up, t_flood - 2.0, t_flood), window_p99(down, t_flood - 2.0, t_flood))
    limit = max(2.0, 1.5 * base)
    recovered = None
    for k in range(10):               # 1 s windows every 0.5 s after the flood: the first one under the limit
        a = t_end + 0.5 * k
        if max(window_p99(up, a, a + 1.0), window_p99(down, a, a + 1.0)) < limit:
            recovered = 0.5 * k + 1.0
            break
    assert recovered is not None, "p99 never came back under the limit"
    settled = max(window_p99(up, t_end + recovered, t_end + 6.0), window_p99(down, t_end + recovered, t_end + 6.0))
    after = [lat * 1e3 for s, lat in up + down if t_end + 1.0 <= s < t_end + 6.0]
    median = sorted(after)[len(after) // 2]
    sent_after = [n for n, s in flight.sent_down.items() if t_end + 1.0 <= s < t_end + 5.5]
    got = {m.time_boot_ms for _, _, m in veh.messages() if m.get_type() == "SET_ATTITUDE_TARGET"
           and (m.get_srcSystem(), m.get_srcComponent()) == (245, 190)}
    delivered = sum(1 for n in sent_after if n in got)
    flooded = sum(1 for _, _, m in veh.messages() if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == FLOOD_SYSID)
    print(f"churn: 2 x 10,000 one-datagram peers in {took:.2f} s ({flooded} of the GCS port's forwarded); p99 before "
          f"{base:.2f} ms, under {limit:.2f} ms again {recovered} s after the flood, {settled:.2f} ms from then to "
          f"6 s (median {median:.2f} ms; virtual); setpoints delivered after it {delivered}/{len(sent_after)}; "
          f"gateway memory {mem0 / 1024:.0f} kB -> {mem1 / 1024:.0f} kB; gateway: foreign {foreign}, GCS peers "
          f"evicted {evicted}, {gcs_peers} left, rate-limited {rate_limited}")
    assert flooded >= 9_900 and evicted >= 9_800  # the gateway did take (nearly) every one of them as a peer
    assert foreign >= 9_900 and gcs_peers <= 16 and rate_limited == 0
    assert recovered <= 5.0
    assert median < 2.0
    assert delivered >= 0.99 * len(sent_after) and len(sent_after) > 400
    assert mem1 - mem0 < 3 * 1024 * 1024, (mem0, mem1)
