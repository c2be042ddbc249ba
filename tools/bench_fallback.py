#!/usr/bin/env python3
"""Fallback latency after telemetry loss: from the last telemetry datagram the gateway got to the first
fallback command reaching the vehicle, measured at a UDP relay between `sim-vehicle` and the gateway.

    python tools/bench_fallback.py [--trials 20] [--cut 0.5] [--out DIR] [--json]

The relay (`BlackoutRelay`) forwards every datagram both ways and drops the vehicle -> gateway ones while a
cut is in force: the vehicle keeps flying and keeps receiving the gateway's commands, the gateway hears
nothing (a telemetry blackout, as a radio fade would do on the downlink only). One flight: this script, as
an offboard client, arms, switches to OFFBOARD and streams full thrust; the gateway's filter holds the
vehicle at the 9 m boundary. Each trial waits until the vehicle is settled there (in OFFBOARD: the
gateway's fallback asks for HOLD, so the client switches back), cuts the telemetry for `--cut` s and
finds, among the SET_ATTITUDE_TARGET frames the relay got from the gateway after the last forwarded
telemetry datagram, the first whose thrust differs from the first one (the filter's output on the frozen
last state: with a constant nominal it can only change when the fallback takes over). The latency is
that frame's arrival at the relay minus the last forwarded datagram's, both on this process's monotonic
clock. It is state_timeout (0.2 s) plus up to one re-emission period (1 / filter_rate_hz) plus the
loopback and scheduling delays.

Prints p50/max (and every trial with --verbose); --json prints them as JSON. Every process started is
stopped at the end, on error and on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import selectors
import statistics
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from altguard_tools.relay import UdpRelay  # noqa: E402

if __package__:                                  # installed: altguard_tools.bench_fallback
    from . import fly
    from .client import Client
    from .launch import require
    from .processes import wait_for_line
else:                                            # python tools/bench_fallback.py
    import fly  # noqa: E402
    from client import Client  # noqa: E402
    from launch import require  # noqa: E402
    from processes import wait_for_line  # noqa: E402

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
SAT = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
PX4_OFFBOARD_MAIN = 6
GATEWAY_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER      # the gateway's own component (191)
RECOVER_S = 1.2             # s of telemetry after a cut before the next: fresh state, a new HEARTBEAT (1 Hz)


@dataclass
class Cut:
    """One telemetry cut at the relay (monotonic s of this process). `last_forwarded_t`: the last vehicle ->
    gateway datagram forwarded before it; `height_m`/`climb_mps`: the vehicle's last LOCAL_POSITION_NED
    then (m above the local origin, m/s up)."""

    start_t: float
    duration_s: float
    last_forwarded_t: float
    height_m: float
    climb_mps: float

    @property
    def end_t(self) -> float:
        return self.start_t + self.duration_s


@dataclass
class RelayRecord:
    """What the relay saw: the vehicle's last LOCAL_POSITION_NED (height m, climb m/s, both up) and the
    arrival times of all of them, the gateway's SET_ATTITUDE_TARGET thrusts (arrival t, thrust), the
    COMMAND_LONGs of the gateway's own component (arrival t, MAV_CMD), the cuts made."""

    height_m: float = math.nan
    climb_mps: float = math.nan
    position_times: list[float] = field(default_factory=list)
    thrusts: list[tuple[float, float]] = field(default_factory=list)
    own_commands: list[tuple[float, int]] = field(default_factory=list)
    cuts: list[Cut] = field(default_factory=list)
    dropped: int = 0
    blocked: int = 0


class RelayLogic:
    """What a blackout relay decides, on whatever clock its owner passes (`now`, s): vehicle -> gateway
    datagrams are dropped during a cut; gateway -> vehicle ones pass, except the COMMAND_LONGs of the
    gateway's own component (191; not the ones it forwards from GCSs) whose MAV_CMD is in `blocked_commands`
    (a lost hold request; counted in `record.blocked`). A cut starts at `cut(now, duration)` or, armed with
    `cut_when(pred, duration)`, right after the first vehicle datagram whose LOCAL_POSITION_NED makes
    `pred(height, climb)` true (so the cut follows the vehicle's state, not a client's view). The UDP relay
    (BlackoutRelay) and the lockstep world's (tests/test_gateway_world_blackout.py) both use it."""

    def __init__(self, blocked_commands: Sequence[int] = ()) -> None:
        self.blocked_commands = frozenset(blocked_commands)
        self.record = RelayRecord()
        self.cut_until = -math.inf
        self._armed: tuple[Callable[[float, float], bool], float] | None = None
        self._last_forwarded_t = -math.inf
        self._from_sim = mavlink.MAVLink(None)
        self._from_gw = mavlink.MAVLink(None)

    def cut(self, now: float, duration_s: float) -> Cut:
        """Drop vehicle -> gateway datagrams from `now` for `duration_s`."""
        r = self.record
        cut = Cut(now, duration_s, self._last_forwarded_t, r.height_m, r.climb_mps)
        r.cuts.append(cut)
        self.cut_until = now + duration_s
        return cut

    def cut_when(self, predicate: Callable[[float, float], bool], duration_s: float) -> None:
        """Cut for `duration_s` once the vehicle's LOCAL_POSITION_NED satisfies predicate(height, climb)."""
        self._armed = (predicate, duration_s)

    def from_vehicle(self, data: bytes, now: float) -> bytes | None:
        """A vehicle -> gateway datagram: what to forward (None: dropped by a cut)."""
        for msg in self._parse(self._from_sim, data):
            if msg.get_msgId() == LPN:
                self.record.height_m, self.record.climb_mps = -msg.z, -msg.vz
                self.record.position_times.append(now)
                if self._armed is not None and self._armed[0](-msg.z, -msg.vz):
                    self.cut(now, self._armed[1])
                    self._armed = None
        if now < self.cut_until:
            self.record.dropped += 1
            return None
        self._last_forwarded_t = now
        return data

    def from_gateway(self, data: bytes, now: float) -> bytes | None:
        """A gateway -> vehicle datagram: what to forward (the blocked commands taken out; None: nothing)."""
        msgs = self._parse(self._from_gw, data)
        if self.blocked_commands and any(self._blocked(m) for m in msgs):
            data = b"".join(m.get_msgbuf() for m in msgs if not self._blocked(m))
            self.record.blocked += 1
        for msg in msgs:
            if msg.get_msgId() == SAT:
                self.record.thrusts.append((now, msg.thrust))
            elif msg.get_type() == "COMMAND_LONG" and msg.get_srcComponent() == GATEWAY_COMPID:
                self.record.own_commands.append((now, msg.command))
        return data or None

    def _blocked(self, msg: mavlink.MAVLink_message) -> bool:
        return (msg.get_type() == "COMMAND_LONG" and msg.get_srcComponent() == GATEWAY_COMPID
                and msg.command in self.blocked_commands)

    @staticmethod
    def _parse(parser: mavlink.MAVLink, data: bytes) -> list:
        try:
            return [m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        except mavlink.MAVError:
            return []


class BlackoutRelay(UdpRelay):
    """A UDP relay (`altguard_tools.relay.UdpRelay`): what passes is `RelayLogic`'s decision on the monotonic
    clock, taken on the relay's thread. `inject_to_vehicle(frame)` sends a frame to the vehicle as if from
    another GCS link of the vehicle."""

    def __init__(self, gateway_port: int, blocked_commands: Sequence[int] = ()) -> None:
        super().__init__(gateway_port, "blackout-relay")
        self.logic = RelayLogic(blocked_commands)
        self._lock = threading.Lock()
        self.start()

    @property
    def record(self) -> RelayRecord:
        return self.logic.record

    def __enter__(self) -> "BlackoutRelay":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ control (any thread)
    def cut(self, duration_s: float) -> Cut:
        """Drop vehicle -> gateway datagrams from now for `duration_s`."""
        with self._lock:
            return self.logic.cut(time.monotonic(), duration_s)

    def cut_when(self, predicate: Callable[[float, float], bool], duration_s: float) -> None:
        """RelayLogic.cut_when."""
        with self._lock:
            self.logic.cut_when(predicate, duration_s)

    @property
    def cutting(self) -> bool:
        return time.monotonic() < self.logic.cut_until

    def snapshot(self) -> RelayRecord:
        """A copy of the record so far."""
        with self._lock:
            r = self.record
            return RelayRecord(r.height_m, r.climb_mps, list(r.position_times), list(r.thrusts),
                               list(r.own_commands), list(r.cuts), r.dropped, r.blocked)

    def inject_to_vehicle(self, frame: bytes) -> None:
        if self.sim_addr is not None:
            self.sim_sock.sendto(frame, self.sim_addr)

    # ------------------------------------------------------------------ the relay thread
    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sim_sock, selectors.EVENT_READ, self._from_vehicle)
        sel.register(self.gw_sock, selectors.EVENT_READ, self._from_gateway)
        while not self.stopping():
            for key, _ in sel.select(timeout=0.05):
                try:
                    data, addr = key.fileobj.recvfrom(65536)  # type: ignore[union-attr]
                except OSError:
                    continue
                key.data(data, addr)
        sel.close()

    def _from_vehicle(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sim_addr = addr
        with self._lock:
            out = self.logic.from_vehicle(data, time.monotonic())
        if out is not None:
            self.gw_sock.sendto(out, self.gateway_addr)

    def _from_gateway(self, data: bytes, _addr: tuple[str, int]) -> None:
        with self._lock:
            out = self.logic.from_gateway(data, time.monotonic())
        if self.sim_addr is not None and out is not None:
            self.sim_sock.sendto(out, self.sim_addr)


# ----------------------------------------------------------------------------------------- the stack

@dataclass
class RelayedStack:
    """The processes of one flight through the relay, and where the client connects."""

    relay: BlackoutRelay
    client_url: str
    truth_log: Path
    gateway_log_dir: Path


def start_relayed_stack(procs: fly.Processes, out_dir: Path, name: str, gateway_args: Sequence[str] = (),
                        sim_args: Sequence[str] = (), blocked_commands: Sequence[int] = ()) -> RelayedStack:
    """`gateway` (vehicle and GCS links udpin on ports it binds, read from its banner), the relay in front
    of its vehicle port (`blocked_commands`: see BlackoutRelay), `sim-vehicle` sending to the relay. The
    caller closes the relay and stops `procs`."""
    log_dir = out_dir / f"{name}-gateway"
    truth = out_dir / f"{name}-truth.csv"
    py = sys.executable
    gateway = procs.start([py, "-m", "gateway.cli", "--vehicle", "udpin:127.0.0.1:0", "--gcs",
                           "udpin:127.0.0.1:0", "--log-dir", str(log_dir), "--no-tlog", *gateway_args],
                          out_dir / f"{name}-gateway")
    banner = wait_for_line(out_dir / f"{name}-gateway.log",
                               r"vehicle udpin:127\.0\.0\.1:(\d+) \| gcs udpin:127\.0\.0\.1:(\d+)", gateway)
    vport, gport = int(banner.group(1)), int(banner.group(2))
    relay = BlackoutRelay(vport, blocked_commands)
    procs.start([py, "-m", "sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{relay.sim_port}",
                 "--truth-log", str(truth), *sim_args], out_dir / f"{name}-sim")
    return RelayedStack(relay, f"udpout:127.0.0.1:{gport}", truth, log_dir)


@contextmanager
def relayed_flight(out_dir: Path, name: str, gateway_args: Sequence[str] = (), sim_args: Sequence[str] = (),
                   blocked_commands: Sequence[int] = ()) -> Iterator[tuple[RelayedStack, Client]]:
    """`start_relayed_stack` and an OFFBOARD client that took off; everything stopped and closed on exit."""
    procs = fly.Processes()
    client: Client | None = None
    stack: RelayedStack | None = None
    try:
        stack = start_relayed_stack(procs, out_dir, name, gateway_args, sim_args, blocked_commands)
        client = Client.udp(stack.client_url)
        fly.take_off_offboard(client)
        yield stack, client
    finally:
        if client is not None:
            client.close()
        if stack is not None:
            stack.relay.close()
        procs.stop_all()


def stream_until(client: Client, thrust: float, done: Callable[[], bool], timeout_s: float,
                 what: str, period_s: float = 0.02) -> None:
    """Stream level SET_ATTITUDE_TARGET with `thrust` every `period_s` until `done()`; AssertionError after
    `timeout_s`."""
    client.wait(done, timeout_s, what, client.stream(lambda: fly.send_attitude(client, 0.0, 0.0, 0.0, thrust),
                                                     period_s))


def ensure_offboard(client: Client, thrust: float, timeout_s: float = 10.0) -> None:
    """Back to OFFBOARD (DO_SET_MODE, resent every second) while streaming `thrust`."""
    last = [-math.inf]
    send = client.stream(lambda: fly.send_attitude(client, 0.0, 0.0, 0.0, thrust), 0.02)

    def tick() -> None:
        send()
        if client.now() - last[0] > 1.0:
            last[0] = client.now()
            client.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1.0, float(PX4_OFFBOARD_MAIN),
                                         0.0, 0.0, 0.0, 0.0, 0.0)

    client.wait(lambda: fly.custom_main_mode(client) == PX4_OFFBOARD_MAIN, timeout_s, "OFFBOARD", tick)


def fallback_latency(record: RelayRecord, cut: Cut, tol: float = 1e-6) -> float:
    """s from the last forwarded telemetry datagram before `cut` to the first gateway command after it whose
    thrust differs from the first one computed on the frozen state (see the module docstring); nan if none
    arrived before the cut ended."""
    after = [(t, th) for t, th in record.thrusts if cut.last_forwarded_t + 0.02 <= t <= cut.end_t]
    if not after:
        return math.nan
    reference = after[0][1]
    return next((t - cut.last_forwarded_t for t, th in after if abs(th - reference) > tol), math.nan)


def run_trials(trials: int, cut_s: float, out_dir: Path, verbose: bool = False) -> list[float]:
    """One flight, `trials` cuts at the boundary (see the module docstring); the latencies (s)."""
    latencies: list[float] = []
    with relayed_flight(out_dir, "bench-fallback") as (stack, client):
        relay = stack.relay
        for i in range(trials):
            ensure_offboard(client, 1.0)

            def settled() -> bool:
                r = relay.snapshot()
                return r.height_m > 8.5 and abs(r.climb_mps) < 0.3
            stream_until(client, 1.0, settled, 30.0, "the vehicle settled at the boundary")
            cut = relay.cut(cut_s)
            # after the cut, telemetry flows again for RECOVER_S: the gateway's state is fresh and the client
            # has seen a new HEARTBEAT (its mode) before the next trial
            stream_until(client, 1.0, lambda: time.monotonic() > cut.end_t + RECOVER_S, cut_s + RECOVER_S + 5.0,
                         "the end of the cut")
            latency = fallback_latency(relay.snapshot(), cut)
            latencies.append(latency)
            if verbose:
                print(f"trial {i + 1}: {latency * 1000:.1f} ms (cut at {cut.height_m:.2f} m, last datagram at "
                      f"{cut.last_forwarded_t:.4f} s)", file=sys.stderr)
    return latencies


def summary(latencies: Sequence[float]) -> dict[str, float]:
    """p50 and max (ms) of the measured latencies, and how many trials measured none."""
    ok = [x for x in latencies if math.isfinite(x)]
    return {"trials": len(latencies), "missing": len(latencies) - len(ok),
            "p50_ms": statistics.median(ok) * 1000 if ok else math.nan,
            "max_ms": max(ok) * 1000 if ok else math.nan, "min_ms": min(ok) * 1000 if ok else math.nan}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=20, help="telemetry cuts (default 20)")
    ap.add_argument("--cut", type=float, default=0.5, help="seconds each cut lasts (default 0.5)")
    ap.add_argument("--out", type=Path, default=None, help="directory for the logs (default: a temporary one)")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    ap.add_argument("--verbose", action="store_true", help="print every trial")
    args = ap.parse_args(argv)
    missing = require("bench_fallback", ("numpy", "scipy"))     # the sim-vehicle it starts
    if missing is not None:
        print(missing, file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-fallback-") as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        try:
            s = summary(run_trials(args.trials, args.cut, out, args.verbose))
        except (TimeoutError, AssertionError, KeyboardInterrupt) as e:     # the client's waits: AssertionError
            print(f"bench_fallback: {e or 'interrupted'} (logs in {out})", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(s))
    else:
        print(f"fallback latency after telemetry loss over {s['trials']} trials: p50 {s['p50_ms']:.1f} ms, "
              f"max {s['max_ms']:.1f} ms (min {s['min_ms']:.1f} ms; {s['missing']} without a fallback)")
    return 0 if s["missing"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
