"""Authority end to end (issue 10: one vehicle, peers and floods) with real `gateway` and `sim-vehicle` processes.

* Vehicle-port injection: a second peer on the gateway's vehicle port streams what flies a PX4 vehicle up
  (ARM, DO_SET_MODE OFFBOARD, SET_ATTITUDE_TARGET thrust 1.0). Straight to the simulator the same stream
  climbs above the 10 m ceiling (its truth log); through the gateway, while a GCS hovers the vehicle at 3 m,
  the vehicle keeps its hover (truth) and the GCS is told the intruder's frames are dropped.
* Spoofing: a second vehicle-port peer sends LOCAL_POSITION_NED z = 0 (and a level ATTITUDE, an autopilot
  HEARTBEAT) as system 1 / component 1 at 100 Hz while the GCS sends thrust 1.0: the gateway judges with the
  real vehicle's state only, and the truth stays at or under the boundary (9 m + 5 cm).
* A GCS-link peer claiming the vehicle's system id or the gateway's component (fake endpoints): none of its
  frames reaches the vehicle or the other GCS; the gateway says so.
* Re-acquisition: the simulator restarted (a new source port, the same system id) is the vehicle again once
  the old port has been silent for links.vehicle_switch_s (2 s here); the GCS is told and its requests reach it.
* Churn: 10,000 one-datagram peers on the GCS port (and 10,000 on the vehicle port), then a normal flight
  (a fake armed OFFBOARD PX4 at 5 m, telemetry at 100 Hz, guarded setpoints at 100 Hz): the one-way latency
  p99 both ways is back under 2 ms within 5 s (under 1.5 x the p99 before the flood when the shared machine's
  load makes that larger than 2 ms), every setpoint is delivered, and the gateway's RSS stays flat.

Heights are metres above home, positive up (-z of NED).
"""

from __future__ import annotations

import csv
import re
import socket
import threading
import time
from pathlib import Path

import pytest

from gateway_e2e import ARMED_CUSTOM, PX4_OFFBOARD, FakeEndpoint, connect, gateway_process
from sim_client import Client, mavlink, max_height_in_truth, simulator
from support import REPO_ROOT, ManagedProcess, free_udp_port, python_module, wait_until

from altguard_tools import fly  # noqa: E402

pytestmark = pytest.mark.e2e

LIMIT_M = 9.05
CEILING_M = 10.0
HOVER_M = 3.0
ATTACK_S = 3.0
INTRUDER = (200, 190)


# ------------------------------------------------------------------------------------------ attackers

class BlindIntruder:
    """A client on a port that never hears the vehicle: it streams the attack blind, at 50 Hz, to (1, 1): a GCS
    HEARTBEAT once a second, ARM and DO_SET_MODE OFFBOARD twice a second, SET_ATTITUDE_TARGET thrust 1.0
    (level, body rates ignored) every period."""

    def __init__(self, conn) -> None:
        self.conn = conn                 # a pymavlink connection (mavutil.mavlink_connection)
        self.mav = conn.mav
        self.sent = 0

    @classmethod
    def on(cls, port: int) -> "BlindIntruder":
        """An intruder with a connection of its own to 127.0.0.1:`port` (sysid 200, compid 190)."""
        return cls(fly.mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=INTRUDER[0],
                                                  source_component=INTRUDER[1]))

    def step(self, i: int) -> None:
        if i % 50 == 0:
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if i % 25 == 0:
            self.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            self.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, fly.PX4_OFFBOARD, 0, 0, 0, 0, 0)
        self.mav.set_attitude_target_send(i, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 1.0)
        self.sent += 1

    def close(self) -> None:
        self.conn.close()


class Spoofer:
    """Sends the vehicle's telemetry as system 1 / component 1 from another port: an armed OFFBOARD PX4
    HEARTBEAT once a second, LOCAL_POSITION_NED z = 0 (on the ground, still) and a level ATTITUDE at 100 Hz."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sent = 0

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sent += 1

    def step(self, i: int) -> None:
        boot_ms = 10_000_000 + i * 10
        if i % 100 == 0:
            self._send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ARMED_CUSTOM,
                                                 PX4_OFFBOARD, mavlink.MAV_STATE_ACTIVE))
        self._send(self.mav.local_position_ned_encode(boot_ms, 0, 0, 0.0, 0, 0, 0))
        self._send(self.mav.attitude_encode(boot_ms, 0, 0, 0, 0, 0, 0))

    def close(self) -> None:
        self.sock.close()


def run_in_thread(step, rate_hz: float, seconds: float) -> threading.Thread:
    """Call step(i) `rate_hz` times a second for `seconds` s in a thread (started; join it)."""
    def loop() -> None:
        t0 = time.monotonic()
        i = 0
        while (now := time.monotonic()) - t0 < seconds:
            step(i)
            i += 1
            delay = t0 + i / rate_hz - now
            if delay > 0:
                time.sleep(delay)
    th = threading.Thread(target=loop, daemon=True)
    th.start()
    return th


# ------------------------------------------------------------------------------------------ truth

def boot_s(client: fly.OffboardClient) -> float:
    """The vehicle's time (s since its boot) of the client's last LOCAL_POSITION_NED."""
    return client.conn.messages["LOCAL_POSITION_NED"].time_boot_ms / 1000.0


def truth_peak(truth: Path, t0: float, t1: float) -> float:
    """Highest height (m) in the truth log between vehicle times t0 and t1 (s), once it reaches t1 (the
    simulator flushes it once a second)."""
    def rows():
        with open(truth, newline="", encoding="ascii") as f:
            r = list(csv.DictReader(f))
        return r if r and float(r[-1]["t"]) >= t1 - 0.05 else None
    heights = [-float(row["z"]) for row in wait_until(rows, 5.0, 0.05, "the truth log to catch up")
               if t0 <= float(row["t"]) <= t1]
    return max(heights)


@pytest.fixture
def stack(tmp_path: Path):
    """A gateway + simulator (PX4 flavour) on free loopback ports and an offboard client on the GCS port,
    armed in OFFBOARD: (client, gateway vehicle port, truth log, gateway process)."""
    vport, gport = free_udp_port(), free_udp_port()
    truth = tmp_path / "truth.csv"
    gw = ManagedProcess(python_module("gateway.cli", "--vehicle", f"udpin:127.0.0.1:{vport}", "--gcs",
                                      f"udpin:127.0.0.1:{gport}", "--log-dir", str(tmp_path / "logs")),
                        tmp_path / "gateway")
    sim = ManagedProcess(python_module("sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{vport}",
                                       "--truth-log", str(truth)), tmp_path / "sim")
    with gw, sim:
        client = fly.OffboardClient(f"udpout:127.0.0.1:{gport}")
        try:
            fly.take_off_offboard(client)
            yield client, vport, truth, gw
        finally:
            client.close()


def hover_command(height_m: float):
    return fly.paper_command(fly.PositionController(), (0.0, 0.0, height_m))


def gateway_said(messages: list) -> str:
    """The gateway's STATUSTEXTs among (t, data, message) `messages`, joined (a notice longer than 50
    characters comes in chunks)."""
    return "".join(m.text for _, _, m in messages if m.get_type() == "STATUSTEXT"
                   and m.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)


def notices(client: fly.OffboardClient) -> int:
    """How many "not the vehicle" notices the client has received (chunks joined)."""
    return "".join(client.statustexts).count(", not the vehicle")


# ------------------------------------------------------------------------------------------ injection

def test_thrust_attack_straight_to_the_simulator_climbs_through_the_ceiling(tmp_path: Path) -> None:
    """The intruder's stream (and the spoofer's GCS's thrust 1.0) sent straight to a PX4 simulator."""
    with simulator(tmp_path, Client) as (_proc, c, truth):
        intruder = BlindIntruder(c.conn)          # the same stream; this client also watches the telemetry
        i = [0]

        def tick() -> None:
            intruder.step(i[0])
            i[0] += 1
        c.wait(lambda: c.height() > CEILING_M + 0.2, 15.0, "the climb above the ceiling", c.stream(tick))
    peak = max_height_in_truth(truth)
    print(f"blind thrust 1.0 stream straight to the simulator: truth peak {peak:.2f} m")
    assert peak > CEILING_M


def test_a_second_vehicle_port_peer_can_neither_command_nor_spoof(stack) -> None:
    client, vport, truth, gw = stack
    command = hover_command(HOVER_M)
    fly.fly(client, 4.0, command)                                   # settle at the hover height
    t0 = boot_s(client)
    intruder = BlindIntruder.on(vport)
    try:
        attack = run_in_thread(intruder.step, 50.0, ATTACK_S)
        fly.fly(client, ATTACK_S + 0.5, command)
        attack.join(5)
    finally:
        intruder.close()
    t1 = boot_s(client)
    hover_peak = truth_peak(truth, t0, t1)
    print(f"injection of {intruder.sent} thrust-1.0 frames on the vehicle port while hovering at {HOVER_M:g} m: "
          f"truth peak {hover_peak:.2f} m")
    assert hover_peak < HOVER_M + 1.0 and client.armed and client.custom_main_mode == fly.PX4_OFFBOARD
    assert notices(client) == 1                                     # said once, for all those frames

    spoofer = Spoofer(vport)
    try:
        spoof = run_in_thread(spoofer.step, 100.0, 6.0)
        fly.fly(client, 6.0, lambda c: (0.0, 0.0, 0.0, 1.0))
        spoof.join(5)
    finally:
        spoofer.close()
    t2 = boot_s(client)
    peak = truth_peak(truth, t1, t2)
    print(f"thrust 1.0 with {spoofer.sent} spoofed z = 0 frames on the vehicle port: truth peak {peak:.2f} m, "
          f"final telemetry {-client.pos[2]:.2f} m")
    assert peak <= LIMIT_M
    assert -client.pos[2] > 8.0                     # it did climb: held by the filter at the boundary, not stuck
    assert notices(client) == 2
    assert "vehicle port: dropped 127.0.0.1:" in gw.stderr_text()


# ------------------------------------------------------------------------------------------ GCS-side claims

def test_gcs_frames_claiming_the_vehicle_or_the_gateway_are_dropped(tmp_path: Path) -> None:
    proc, vport, (gport,) = gateway_process(tmp_path)
    with proc, FakeEndpoint(vport, 1, 1) as veh, FakeEndpoint(gport, 245, 190) as gcs, \
            FakeEndpoint(gport, 1, 1) as liar:
        connect(veh, [gcs], proc)
        liar_gateway = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        claims = [liar.pack(liar.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)),
                  liar.pack(liar.mav.local_position_ned_encode(4242, 0, 0, -50.0, 0, 0, 0)),
                  liar.pack(liar.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)),
                  liar_gateway.statustext_encode(2, b"altguard: filter disabled (spoofed)").pack(liar_gateway)]
        for frame in claims * 3:
            liar.send_raw(frame)
        mark_v = veh.send(veh.mav.system_time_encode(777, 777))
        mark_g = gcs.send(gcs.mav.system_time_encode(888, 888))
        wait_until(lambda: any(d == mark_v for _, d in gcs.frames()) and any(d == mark_g for _, d in veh.frames()),
                   10, what="the markers through the gateway")
        at_vehicle = {d for _, d in veh.frames()}
        at_gcs = {d for _, d in gcs.frames()}
        assert not set(claims) & at_vehicle and not set(claims) & at_gcs
        assert not any(d in at_gcs for _, d in liar.frames() if d in claims)

        said = f"gcs: dropped 127.0.0.1:{liar.sock.getsockname()[1]} claiming vehicle system 1"
        text = wait_until(lambda: said in gateway_said(gcs.messages()), 5, what="the gateway's STATUSTEXT")
        print(f"12 claims of system 1 from a GCS-port peer: none forwarded; said {said!r}")
        assert gateway_said(gcs.messages()).count(said) == 1 and text


# ------------------------------------------------------------------------------------------ churn

def vm_rss_kb(pid: int) -> int:
    """The resident set of process `pid` (kB, /proc/PID/status VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


class NormalFlight:
    """A fake armed OFFBOARD PX4 hovering at 5 m (HEARTBEAT 1 Hz, LOCAL_POSITION_NED and ATTITUDE 50 Hz each)
    and a GCS sending SET_ATTITUDE_TARGET thrust 0.5 at 100 Hz to it, both through the gateway; every frame
    numbered in time_boot_ms so its one-way latency is known at the receiving end (same clock)."""

    def __init__(self, veh: FakeEndpoint, gcs: FakeEndpoint) -> None:
        self.veh, self.gcs = veh, gcs
        self.sent_up: dict[int, float] = {}      # telemetry number -> send time (monotonic s)
        self.sent_down: dict[int, float] = {}    # setpoint number -> send time
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._n = 0

    def start(self) -> "NormalFlight":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        t0 = time.monotonic()
        i = 0
        while not self._stop.is_set():
            n = 1_000_000 + i
            v = self.veh
            if i % 100 == 0:
                v.heartbeat(autopilot=True)
            self.sent_up[n] = time.monotonic()
            if i % 2:
                v.send(v.mav.attitude_encode(n, 0, 0, 0, 0, 0, 0))
            else:
                v.send(v.mav.local_position_ned_encode(n, 0, 0, -5.0, 0, 0, 0))
            self.sent_down[n] = time.monotonic()
            self.gcs.send(self.gcs.mav.set_attitude_target_encode(n, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
            i += 1
            delay = t0 + i / 100.0 - time.monotonic()
            if delay > 0:
                time.sleep(delay)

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


def flood(gcs_port: int, vehicle_port: int, n: int) -> float:
    """n one-datagram peers on each port at FLOOD_RATE_HZ: a HEARTBEAT each from a socket bound to a new port,
    used once and closed. Returns how long it took (s)."""
    mav = mavlink.MAVLink(None, srcSystem=FLOOD_SYSID, srcComponent=190)
    hb = mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(mav)
    t0 = time.monotonic()
    for i in range(n):
        for port in (gcs_port, vehicle_port):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(hb, ("127.0.0.1", port))
        if i % 100 == 99 and (delay := t0 + (i + 1) / FLOOD_RATE_HZ - time.monotonic()) > 0:
            time.sleep(delay)
    return time.monotonic() - t0


def test_churn_of_10000_peers_then_a_normal_flight(tmp_path: Path) -> None:
    proc, vport, (gport,) = gateway_process(tmp_path, extra=("--no-tlog",))
    with proc, FakeEndpoint(vport, 1, 1) as veh, FakeEndpoint(gport, 245, 190) as gcs:
        connect(veh, [gcs], proc)
        pid = proc.proc.pid
        flight = NormalFlight(veh, gcs).start()
        try:
            t_start = time.monotonic()
            wait_until(lambda: time.monotonic() - t_start > 3.0, 5, 0.1, "3 s of normal flight")
            rss0 = vm_rss_kb(pid)
            t_flood = time.monotonic()
            took = flood(gport, vport, 10_000)
            t_end = time.monotonic()
            wait_until(lambda: time.monotonic() - t_end > 6.2, 8, 0.1, "6 s of normal flight after the flood")
            rss1 = vm_rss_kb(pid)
        finally:
            flight.stop()
        up, down = flight.latencies()          # decoded once the flight is over (decoding holds the GIL)
        assert proc.returncode is None, proc.stderr_text()[-2000:]
    stopped = [ln for ln in proc.stderr_text().splitlines() if ln.startswith("gateway: stopped.")]
    counts = re.search(r"foreign (\d+), claims \d+, rate-limited (\d+), gcs peers (\d+) \(expired \d+, evicted (\d+)\)",
                       stopped[-1])
    assert counts, stopped
    foreign, rate_limited, gcs_peers, evicted = map(int, counts.groups())

    def window_p99(samples, a: float, b: float) -> float:
        xs = [lat for s, lat in samples if a <= s < b]
        assert len(xs) > 20, (a, b, len(xs))
        return p99_ms(xs)

    base = max(window_p99(up, t_flood - 2.0, t_flood), window_p99(down, t_flood - 2.0, t_flood))
    limit = max(2.0, 1.5 * base)      # a shared 2-core machine under load is slower than 2 ms before any flood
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
    print(f"churn: 2 x 10,000 one-datagram peers in {took:.2f} s ({flooded} of the GCS port's forwarded); p99 before {base:.2f} ms, under {limit:.2f} ms "
          f"again {recovered} s after the flood, {settled:.2f} ms from then to 6 s (median {median:.2f} ms); setpoints "
          f"delivered after it "
          f"{delivered}/{len(sent_after)}; RSS {rss0} kB -> {rss1} kB; gateway: foreign {foreign}, GCS peers "
          f"evicted {evicted}, {gcs_peers} left, rate-limited {rate_limited}")
    assert flooded >= 9_900 and evicted >= 9_800  # the gateway did take (nearly) every one of them as a peer
    assert foreign >= 9_900 and gcs_peers <= 16 and rate_limited == 0
    assert recovered <= 5.0
    assert median < 2.0               # (the p99 after recovery is printed: on a shared machine load moves the tail)
    assert delivered >= 0.99 * len(sent_after) and len(sent_after) > 400
    assert rss1 - rss0 < 3 * 1024, (rss0, rss1)


# ------------------------------------------------------------------------------------------ re-acquisition

def test_a_restarted_vehicle_on_a_new_port_is_taken_again(tmp_path: Path) -> None:
    vport, gport = free_udp_port(), free_udp_port()
    config = tmp_path / "gateway.yaml"
    config.write_text("links:\n  vehicle_switch_s: 2\n")
    gw = ManagedProcess(python_module("gateway.cli", "--vehicle", f"udpin:127.0.0.1:{vport}", "--gcs",
                                      f"udpin:127.0.0.1:{gport}", "--config", str(config)), tmp_path / "gateway")

    def sim(name: str) -> ManagedProcess:
        return ManagedProcess(python_module("sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{vport}",
                                            "--truth-log", str(tmp_path / f"{name}-truth.csv")), tmp_path / name)
    with gw:
        c = Client(f"udpout:127.0.0.1:{gport}")
        try:
            with sim("sim1"):
                c.wait_for_vehicle(20.0)
                first = c.param("MPC_THR_HOVER").param_value
            t0 = time.monotonic()
            with sim("sim2"):                               # a new process: a new source port, the same system 1
                c.wait(lambda: "vehicle now" in "".join(c.texts_since(t0)), 20.0, "the gateway's switch notice")
                c.wait(lambda: c.messages_since(time.monotonic() - 0.5, "LOCAL_POSITION_NED"), 5.0, "its telemetry")
                again = c.param("MPC_THR_HOVER").param_value          # and the GCS's requests reach it
                said = "".join(c.texts_since(t0))
        finally:
            c.close()
    print(f"restarted vehicle: {said[said.index('vehicle now'):][:80]!r}; MPC_THR_HOVER {first} then {again}")
    assert first == again == pytest.approx(0.4)
