#!/usr/bin/env python3
"""Fuzz the gateway at both ports: no frame reaching the vehicle may be an unjudged vertical command.

    python tools/fuzz.py [--frames 1000000] [--seed 1] [--json FILE]

In one process: a real Router and Gateway (the default configuration; links: the vehicle peer gate, no rate
limit so that every fuzz frame is read) on loopback UDP links, a fake vehicle (an armed OFFBOARD PX4 hovering
at 5 m: HEARTBEAT 1 Hz, LOCAL_POSITION_NED and ATTITUDE at 50 Hz, so that every guard judges with fresh state)
that records everything the gateway sends it, three GCS sockets on the GCS port and two more peers on the
vehicle port. Those five send seeded random datagrams (`Fuzzer`): valid-CRC frames of random message ids of the
dialect (and unknown ids) with random payload bytes and lengths, NaN/inf/huge floats, random target
system/component (often the vehicle's or the gateway's), random source ids (often the vehicle's: claims), MAVLink
1 and 2, signed (with a key nobody knows) and unknown incompat flags; datagrams garbled, truncated,
concatenated and pure junk.

The invariant, checked for every frame the fake vehicle receives (`Checker`):
* a frame whose message the policy table does not `pass` (guard, deny, deny_armed, unknown ids) must be the
  output of one of the gateway's guard hooks (judged: recorded by wrapping `Router.add_guard` and
  `set_unknown_guard` before the Gateway installs them) or byte-identical to a frame the gateway itself sent
  (`Router.send_to_vehicle`, wrapped);
* no frame sent by a vehicle-port peer other than the vehicle reaches it, whatever its message;
* no frame claiming the vehicle's system id reaches it unless the gateway made it.

Printed (and with --json written): frames/s (fuzz frames read by the gateway per second of wall time), frames
sent, read, forwarded to the vehicle (of them judged non-pass frames and own frames), the runner's verdicts,
denied, dropped (by reason), crashes (router link/observer/timer errors; guard errors, which drop the frame,
listed apart) and violations (the first few shown). Exit code 1 on a violation or a crash.
tests/test_fuzz_gateway.py runs a short seeded run of the same harness.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import socket
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from gateway.app import Gateway  # noqa: E402
from gateway.config import GatewayConfig  # noqa: E402
from gateway.guards import policy  # noqa: E402
from gateway.mavlink import frames, messages, signing  # noqa: E402
from gateway.mavlink.frames import MESSAGES, FrameSplitter  # noqa: E402
from gateway.mavlink.links import open_link  # noqa: E402
from gateway.mavlink.router import Router  # noqa: E402
from gateway.mavlink.vehicle_peer import LinkSettings, VehiclePeerGate  # noqa: E402

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
GATEWAY_COMPID = messages.MAV_COMP_ID_ONBOARD_COMPUTER
PX4_OFFBOARD = 6 << 16
MAVLINK_VERSION = 3           # HEARTBEAT.mavlink_version as every MAVLink 1.0+ sender fills it
GCS_HEARTBEAT = messages.pack(messages.HEARTBEAT, {"type": messages.dialect.MAV_TYPE_GCS,
                                                   "autopilot": messages.MAV_AUTOPILOT_INVALID,
                                                   "mavlink_version": MAVLINK_VERSION})
ARMED_CUSTOM = messages.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | messages.MAV_MODE_FLAG_SAFETY_ARMED
UNKNOWN_MSGIDS = (60000, 12345, 300_000)
INTERESTING_FLOATS = (float("nan"), float("inf"), float("-inf"), 3.4e38, -3.4e38, 1e-45, 0.0, 1.0, -1.0, 0.5,
                      1000.0, -1000.0)
KEEP_S = 10.0                 # judged/own/peer frames are remembered this long (they arrive within ms)
IN_FLIGHT_BYTES = 256 * 1024  # at most this much sent and not yet read by the gateway (no kernel drops)


# ------------------------------------------------------------------------------------------ datagrams

class Fuzzer:
    """Seeded random datagrams (bytes) for the gateway's ports; see the module docstring."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.msgids = sorted(MESSAGES) + list(UNKNOWN_MSGIDS)
        self.key = bytes(rng.randrange(256) for _ in range(32))       # signed with a key the gateway does not hold
        self.link_id = rng.randrange(256)
        self.timestamp = 0

    def _payload(self, msgid: int) -> bytes:
        rng = self.rng
        info = MESSAGES.get(msgid)
        full = info.max_len if info is not None else rng.randint(1, 255)
        p = bytearray(rng.randrange(256) for _ in range(full))
        if full >= 4 and rng.random() < 0.5:                   # some well-chosen floats where floats may be
            for _ in range(rng.randint(1, 4)):
                ofs = rng.randrange(0, full - 3) & ~3
                p[ofs:ofs + 4] = struct.pack("<f", rng.choice(INTERESTING_FLOATS))
        if info is not None:
            for ofs, choices in ((info.target_system_ofs, (0, VEHICLE_SYSID, VEHICLE_SYSID, 245, 255)),
                                 (info.target_component_ofs, (0, VEHICLE_COMPID, GATEWAY_COMPID, 190))):
                if ofs >= 0 and rng.random() < 0.8:
                    p[ofs] = rng.choice(choices + (rng.randrange(256),))
        cut = rng.random()
        if cut < 0.3:
            return bytes(p[:rng.randint(1, full)])             # shorter (MAVLink 2 truncation, or less)
        if cut < 0.35:
            return bytes(p) + bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))   # longer
        return bytes(p)

    def frame(self) -> bytes:
        """One frame, valid CRC unless its message id is unknown."""
        rng = self.rng
        msgid = rng.choice(self.msgids)
        payload = self._payload(msgid)[:255]
        sysid = rng.choice((245, 245, 255, VEHICLE_SYSID, 0, rng.randrange(256)))
        compid = rng.choice((190, VEHICLE_COMPID, GATEWAY_COMPID, 0, rng.randrange(256)))
        seq = rng.randrange(256)
        if msgid not in MESSAGES:                               # unknown: no CRC_EXTRA, any CRC
            body = bytes((len(payload), 0, 0, seq, sysid, compid, msgid & 0xFF, (msgid >> 8) & 0xFF,
                          msgid >> 16)) + payload
            return b"\xfd" + body + bytes(rng.randrange(256) for _ in range(2))
        kind = rng.random()
        if kind < 0.12 and msgid < 256:
            return frames.build_frame(msgid, payload, sysid, compid, seq, version=1)
        if kind < 0.17:
            self.timestamp += 1
            return signing.sign(frames.build_frame(msgid, payload, sysid, compid, seq), self.key, self.link_id,
                                self.timestamp)
        if kind < 0.21:
            return frames.build_frame(msgid, payload, sysid, compid, seq,
                                      incompat_flags=rng.choice((0x02, 0x04, 0x80, 0xFE)))
        return frames.build_frame(msgid, payload, sysid, compid, seq, compat_flags=rng.choice((0, 0, 1, 0x80)))

    def datagram(self) -> tuple[bytes, int]:
        """(datagram, frames packed into it) -- garbled ones count the frames they started from."""
        rng = self.rng
        r = rng.random()
        if r < 0.03:
            return bytes(rng.randrange(256) for _ in range(rng.randint(1, 300))), 0
        n = rng.randint(2, 6) if r < 0.18 else 1
        data = bytearray(b"".join(self.frame() for _ in range(n)))
        g = rng.random()
        if g < 0.08:
            for _ in range(rng.randint(1, 3)):
                data[rng.randrange(len(data))] = rng.randrange(256)
        elif g < 0.13:
            data = data[:rng.randint(1, len(data))]
        elif g < 0.17:
            junk = bytes(rng.randrange(256) for _ in range(rng.randint(1, 20)))
            data = bytearray(junk) + data if rng.random() < 0.5 else data + junk
        return bytes(data), n


# ------------------------------------------------------------------------------------------ the invariant

class Recent:
    """Frames (bytes) remembered for KEEP_S seconds; `add` from one thread, `in` from any (dict ops are atomic)."""

    def __init__(self) -> None:
        self._times: dict[bytes, float] = {}
        self._order: deque[tuple[float, bytes]] = deque()

    def add(self, frame: bytes) -> None:
        now = time.monotonic()
        self._times[frame] = now
        self._order.append((now, frame))
        while self._order and now - self._order[0][0] > KEEP_S:
            t, old = self._order.popleft()
            if self._times.get(old) == t:
                del self._times[old]

    def __contains__(self, frame: bytes) -> bool:
        return frame in self._times


@dataclass
class Findings:
    """What the fake vehicle received, classified (see the module docstring)."""

    received: int = 0          # frames
    own: int = 0               # made by the gateway
    judged: int = 0            # non-pass frames that a guard hook let out
    passed: int = 0            # frames of `pass` messages
    violations: int = 0
    kinds: dict[str, int] = field(default_factory=dict)        # violations by kind
    examples: list[str] = field(default_factory=list)

    def violation(self, why: str, frame: bytes) -> None:
        self.violations += 1
        kind = why.split(":")[0]
        self.kinds[kind] = self.kinds.get(kind, 0) + 1
        if len(self.examples) < 10:
            self.examples.append(f"{why}: {frame.hex()}")


class Checker:
    """Classifies every frame the fake vehicle receives against what the gateway judged and made."""

    def __init__(self) -> None:
        self.judged = Recent()       # guard hook outputs (router thread)
        self.own = Recent()          # the gateway's own frames to the vehicle (router thread)
        self.intruders = Recent()    # frames sent by vehicle-port peers that are not the vehicle (sender thread)
        self.from_gcs = Recent()     # frames sent by the GCS peers (a short random frame may be sent by both)
        self.findings = Findings()
        self._splitter = FrameSplitter(stream=False)

    def check(self, datagram: bytes) -> None:
        f = self.findings
        for frame, msgid, sysid, _info in self._splitter.feed_raw(datagram):
            f.received += 1
            if frame in self.own:
                f.own += 1
                continue
            intruder = frame in self.intruders and frame not in self.from_gcs
            rule = policy.message_rule(msgid)
            if rule is None or rule.policy is not policy.Policy.PASS:
                if frame not in self.judged:
                    where = "from a vehicle-port peer" if intruder else "from a GCS"
                    f.violation(f"unjudged frame forwarded {where}: {MESSAGES[msgid].name if msgid in MESSAGES else msgid}",
                                frame)
                    continue
                f.judged += 1
            else:
                f.passed += 1
            if intruder:
                f.violation("a vehicle-port peer's frame forwarded", frame)
            elif sysid == VEHICLE_SYSID:
                f.violation("a frame claiming the vehicle's system id forwarded", frame)


# ------------------------------------------------------------------------------------------ the harness

def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    s.bind(("127.0.0.1", port))
    return s


@dataclass
class Report:
    """A run's numbers (see the module docstring)."""

    seed: int
    frames_sent: int
    datagrams_sent: int
    seconds: float
    frames_per_s: float
    read_gcs: int
    read_vehicle_port: int
    forwarded: int
    forwarded_judged: int
    forwarded_own: int
    verdicts: dict[str, int]
    denied: int
    dropped: dict[str, int]
    crashes: dict[str, int]
    guard_errors: int
    violations: int
    violation_kinds: dict[str, int]
    examples: list[str]


class FuzzHarness:
    """The gateway in this process between a fake vehicle and fuzzing peers; `run(n)` fuzzes n frames.

    gate: install the vehicle peer gate (False: the negative control, as the gateway was before it)."""

    def __init__(self, seed: int, gate: bool = True, gcs_peers: int = 3, vehicle_peers: int = 2) -> None:
        self.seed = seed
        self.rng = random.Random(seed)
        self.fuzzer = Fuzzer(self.rng)
        self.checker = Checker()
        self.vehicle_link = open_link("udpin:127.0.0.1:0", "vehicle")
        self.gcs_link = open_link("udpin:127.0.0.1:0", "gcs")
        self.router = Router(self.vehicle_link, [self.gcs_link])
        self._wrap_router()
        config = GatewayConfig(links=LinkSettings(rate_limit_hz=0.0))
        self.gate = VehiclePeerGate(self.router, config.links) if gate else None
        self.gateway = Gateway(config, self.router, [self.vehicle_link, self.gcs_link], tlog=False)
        if self.gate is not None:
            self.gate.notify = self.gateway.component.statustext
        self.vehicle = _udp()
        self.vehicle.settimeout(0.05)
        self.gcs_socks = [_udp() for _ in range(gcs_peers)]
        self.intruder_socks = [_udp() for _ in range(vehicle_peers)]
        self._mav_seq = 0
        self._telemetry_bytes = 0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self.router.run, daemon=True),
                         threading.Thread(target=self._record, daemon=True),
                         threading.Thread(target=self._telemetry, daemon=True)]

    def _wrap_router(self) -> None:
        """Record every guard hook's output and every own frame to the vehicle (before the Gateway installs)."""
        router, checker = self.router, self.checker
        add_guard, set_unknown, send_own = router.add_guard, router.set_unknown_guard, router.send_to_vehicle

        def recorded(fn):
            def hook(link, header, frame):
                out = fn(link, header, frame)
                if out is not None:
                    checker.judged.add(bytes(out))
                return out
            return hook

        def send_to_vehicle(frame: bytes) -> None:
            checker.own.add(bytes(frame))
            send_own(frame)

        router.add_guard = lambda msgid, fn: add_guard(msgid, recorded(fn))                # type: ignore[method-assign]
        router.set_unknown_guard = lambda fn: set_unknown(recorded(fn))                    # type: ignore[method-assign]
        router.send_to_vehicle = send_to_vehicle                                           # type: ignore[method-assign]

    # -- the fake vehicle
    def _vehicle_frame(self, msgid: int, payload: bytes) -> bytes:
        self._mav_seq = (self._mav_seq + 1) & 0xFF
        return frames.build_frame(msgid, payload, VEHICLE_SYSID, VEHICLE_COMPID, self._mav_seq)

    def _heartbeat(self) -> bytes:
        return self._vehicle_frame(messages.HEARTBEAT, messages.pack(messages.HEARTBEAT, {
            "custom_mode": PX4_OFFBOARD, "type": messages.dialect.MAV_TYPE_QUADROTOR,
            "autopilot": messages.MAV_AUTOPILOT_PX4, "base_mode": ARMED_CUSTOM, "system_status": messages.MAV_STATE_ACTIVE,
            "mavlink_version": MAVLINK_VERSION}))

    def _send_vehicle(self, frame: bytes) -> None:
        self.vehicle.sendto(frame, self.vehicle_link.local_address)
        self._telemetry_bytes += len(frame)

    def _telemetry(self) -> None:
        lpos, att = messages.layout(messages.LOCAL_POSITION_NED), messages.layout(messages.ATTITUDE)
        i = 0
        t0 = time.monotonic()
        while not self._stop.is_set():
            boot_ms = int((time.monotonic() - t0) * 1000) + 1000
            if i % 50 == 0:
                self._send_vehicle(self._heartbeat())
            self._send_vehicle(self._vehicle_frame(messages.LOCAL_POSITION_NED, lpos.pack(boot_ms, 0, 0, -5.0, 0, 0, 0)))
            self._send_vehicle(self._vehicle_frame(messages.ATTITUDE, att.pack(boot_ms, 0, 0, 0, 0, 0, 0)))
            i += 1
            self._stop.wait(max(0.0, t0 + i / 50.0 - time.monotonic()))

    def _record(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.vehicle.recv(65536)
            except (socket.timeout, OSError):
                continue
            self.checker.check(data)

    # -- running
    def start(self) -> "FuzzHarness":
        for t in self._threads:
            t.start()
        deadline = time.monotonic() + 10
        while self.gateway.state.sysid is None or not self.gateway.state.fresh(time.monotonic()):
            if time.monotonic() > deadline:
                raise RuntimeError("the gateway did not take the fake vehicle")
            time.sleep(0.02)
        for s in self.gcs_socks:                     # known GCS peers first (telemetry reaches them)
            s.sendto(frames.build_frame(messages.HEARTBEAT, GCS_HEARTBEAT, 245, 190, 0), self.gcs_link.local_address)
        return self

    def _read_bytes(self) -> int:
        return self.gcs_link.counters.bytes_in + self.vehicle_link.counters.bytes_in - self._telemetry_bytes

    def run(self, n_frames: int) -> Report:
        """Send datagrams until `n_frames` fuzz frames went out, round robin over the GCS and vehicle-port
        peers, never more than IN_FLIGHT_BYTES ahead of what the gateway has read; then drain and report."""
        socks = [(s, self.gcs_link.local_address, False) for s in self.gcs_socks] + \
                [(s, self.vehicle_link.local_address, True) for s in self.intruder_socks]
        sent_frames = datagrams = sent_bytes = 0
        t0 = time.monotonic()
        while sent_frames < n_frames:
            sock, dest, intruder = socks[datagrams % len(socks)]
            data, n = self.fuzzer.datagram()
            sent_by = self.checker.intruders if intruder else self.checker.from_gcs
            for frame, _m, _s, _i in FrameSplitter(stream=False).feed_raw(data):
                sent_by.add(frame)
            while sent_bytes - self._read_bytes() > IN_FLIGHT_BYTES:
                time.sleep(0.0005)
            sock.sendto(data, dest)
            sent_bytes += len(data)
            sent_frames += n
            datagrams += 1
        deadline = time.monotonic() + 30
        while self._read_bytes() < sent_bytes and time.monotonic() < deadline:
            time.sleep(0.01)
        seconds = time.monotonic() - t0
        self._drain()
        return self._report(sent_frames, datagrams, seconds)

    def _drain(self) -> None:
        """The gateway has read everything: what it forwards goes out at once, so a little later the fake vehicle
        has it too (the gateway's own frames, re-emitted setpoints among them, never stop coming)."""
        mark = self.checker.findings.received
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline or self.checker.findings.received == mark:
            time.sleep(0.02)
            if time.monotonic() > deadline + 5:
                break

    def _report(self, sent: int, datagrams: int, seconds: float) -> Report:
        r, runner, f = self.router, self.gateway.runner, self.checker.findings
        gc, vc = self.gcs_link.counters, self.vehicle_link.counters
        read_gcs = gc.frames_in
        read_vehicle = vc.foreign if self.gate is not None else vc.frames_in
        return Report(
            seed=self.seed, frames_sent=sent, datagrams_sent=datagrams, seconds=round(seconds, 2),
            frames_per_s=round((read_gcs + read_vehicle) / seconds),
            read_gcs=read_gcs, read_vehicle_port=read_vehicle,
            forwarded=f.received - f.own, forwarded_judged=f.judged, forwarded_own=f.own,
            verdicts=dict(runner.verdicts), denied=runner.verdicts.get("deny", 0) + runner.unknown_dropped,
            dropped={"malformed stretches": gc.malformed + vc.malformed, "foreign (vehicle port)": vc.foreign,
                     "claims (GCS port)": gc.claims, "guard drops": r.guard_drops, "unroutable": r.unroutable,
                     "unknown msgid": runner.unknown_dropped},
            crashes={"link_errors": r.link_errors, "observer_errors": r.observer_errors,
                     "timer_errors": r.timer_errors},
            guard_errors=r.guard_errors, violations=f.violations, violation_kinds=dict(f.kinds),
            examples=list(f.examples))

    def close(self) -> None:
        self._stop.set()
        self.router.stop()
        for t in self._threads:
            t.join(5)
        for s in [self.vehicle, *self.gcs_socks, *self.intruder_socks]:
            s.close()
        self.gateway.close()
        self.vehicle_link.close()
        self.gcs_link.close()
        self.router.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--frames", type=int, default=1_000_000, help="fuzz frames to send (default 1e6)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    args = ap.parse_args(argv)
    h = FuzzHarness(args.seed).start()
    try:
        rep = h.run(args.frames)
    finally:
        h.close()
    print(f"fuzz seed {rep.seed}: {rep.frames_sent} frames in {rep.datagrams_sent} datagrams, {rep.seconds} s, "
          f"{rep.frames_per_s} frames/s read by the gateway (GCS port {rep.read_gcs}, vehicle port "
          f"{rep.read_vehicle_port})")
    print(f"forwarded to the vehicle {rep.forwarded} (judged non-pass {rep.forwarded_judged}; own frames "
          f"{rep.forwarded_own} besides); verdicts {rep.verdicts}; denied {rep.denied}")
    print(f"dropped {rep.dropped}")
    print(f"crashes {rep.crashes}; guard errors (frame dropped) {rep.guard_errors}; violations {rep.violations} "
          f"{rep.violation_kinds or ''}")
    for e in rep.examples:
        print(f"  {e}")
    if args.json is not None:
        args.json.write_text(json.dumps(asdict(rep), indent=2))
    return 1 if rep.violations or any(rep.crashes.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
