"""Router benchmark: one-way latency and saturation throughput through MAVLink forwarders on loopback UDP.

    python tools/bench_router.py [--repeats 3] [--quick] [--only direct,copy,router,gateway,mavproxy]

Forwarders, each between a "vehicle" socket and a "GCS" socket of this tool:

* direct:    no hop, the two sockets talk to each other (the floor);
* copy:      a bare Python socket-copy relay (two udpin sockets, recvfrom -> sendto; run from this file
             in its own process): the baseline the ratios refer to;
* router:    a minimal runner around gateway.mavlink.router.Router (links + router, nothing else);
* gateway:   the real gateway, ``python -m gateway.cli --vehicle udpin:... --gcs udpin:...`` (replaced
             by the router runner, and said so, when gateway/cli.py does not exist);
* mavproxy:  ``mavproxy.py --master udpin:... --out udpout:... --daemon`` (skipped if not installed).

Latency: SYSTEM_TIME frames (a message nothing in the gateway observes or guards) carry the send time
(time.perf_counter_ns, CLOCK_MONOTONIC) in time_unix_usec and a sequence number in time_boot_ms; sent
at 100 Hz and 1 kHz, vehicle->GCS and GCS->vehicle, by one single-threaded loop of this process that
also receives. Latency = receive time - send time, one way. Saturation: a sender process offers
vehicle->GCS traffic at fixed rates and then unpaced; a receiver process counts distinct sequence
numbers. Reported: delivered msg/s and loss. Every figure is the median over the repeats. All
forwarders run at once (an idle one costs nothing) and are measured in turn within each repeat, so
that changes in the load on the machine spread over all of them.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing as mp
import os
import selectors
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

os.environ.setdefault("MAVLINK20", "1")

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from gateway.mavlink.frames import build_frame  # noqa: E402

MSG_SYSTEM_TIME = 2
MSG_HEARTBEAT = 0
VEHICLE_SYSID, GCS_SYSID = 1, 255
BUF = 4 << 20
SATURATION_RATES = (20_000, 40_000, 60_000, 80_000, 100_000, 0)   # 0 = unpaced
LOSS_OK = 0.001                                     # < 0.1 %


# ------------------------------------------------------------------------------------------ frames
def time_frame(sysid: int, seq: int, t_ns: int) -> bytes:
    """SYSTEM_TIME carrying t_ns and seq (payload: uint64 time_unix_usec, uint32 time_boot_ms)."""
    return build_frame(MSG_SYSTEM_TIME, struct.pack("<QI", t_ns, seq & 0xFFFFFFFF), sysid, 1, seq & 0xFF)


def heartbeat(sysid: int) -> bytes:
    return build_frame(MSG_HEARTBEAT, struct.pack("<IBBBBB", 0, 6, 8, 0, 4, 3), sysid, 1, 0)


def parse_time_frame(data: bytes, sysid: int) -> tuple[int, int] | None:
    """(t_ns, seq) of a SYSTEM_TIME v2 frame from `sysid`, else None."""
    if len(data) < 12 or data[0] != 0xFD or data[7] != MSG_SYSTEM_TIME or data[8] or data[9] or data[5] != sysid:
        return None
    p = data[10:10 + data[1]].ljust(12, b"\0")
    t_ns, seq = struct.unpack_from("<QI", p)
    return t_ns, seq


def udp_socket(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        s.setsockopt(socket.SOL_SOCKET, opt, BUF)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------- the socket copy
def run_relay(port_a: int, port_b: int) -> None:
    """The baseline: two udpin sockets; whatever arrives on one goes to the last peer of the other."""
    a, b = udp_socket(port_a), udp_socket(port_b)
    peer = {a: None, b: None}
    other = {a: b, b: a}
    sel = selectors.DefaultSelector()
    sel.register(a, selectors.EVENT_READ)
    sel.register(b, selectors.EVENT_READ)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    while True:
        for key, _ in sel.select():
            s = key.fileobj
            o = other[s]
            while True:
                try:
                    data, addr = s.recvfrom(65536)
                except BlockingIOError:
                    break
                peer[s] = addr
                dest = peer[o]
                if dest is not None:
                    try:
                        o.sendto(data, dest)
                    except BlockingIOError:
                        pass


def run_router(port_a: int, port_b: int) -> None:
    """The bare Router between udpin:A (vehicle) and udpin:B (GCS)."""
    from gateway.mavlink.links import open_link
    from gateway.mavlink.router import Router
    router = Router(open_link(f"udpin:127.0.0.1:{port_a}", "vehicle"),
                    [open_link(f"udpin:127.0.0.1:{port_b}", "gcs")])
    signal.signal(signal.SIGTERM, lambda *_: router.stop())
    signal.signal(signal.SIGINT, lambda *_: router.stop())
    router.run()


# ------------------------------------------------------------------------------------ forwarders
@dataclass
class Endpoints:
    """The tool's two sockets and where each sends (None: learned from the first datagram)."""

    vehicle: socket.socket
    gcs: socket.socket
    vehicle_dest: tuple | None
    gcs_dest: tuple | None


@dataclass
class Forwarder:
    name: str
    note: str = ""

    @contextlib.contextmanager
    def started(self, workdir: Path) -> Iterator[Endpoints]:
        raise NotImplementedError


class Direct(Forwarder):
    @contextlib.contextmanager
    def started(self, workdir: Path) -> Iterator[Endpoints]:
        v, g = udp_socket(), udp_socket()
        try:
            yield Endpoints(v, g, g.getsockname(), v.getsockname())
        finally:
            v.close()
            g.close()


class Process(Forwarder):
    """A forwarder process listening on udpin A (vehicle side); GCS side udpin B unless gcs_out."""

    def __init__(self, name: str, argv_fn, note: str = "", gcs_out: bool = False) -> None:
        super().__init__(name, note)
        self.argv_fn = argv_fn
        self.gcs_out = gcs_out

    @contextlib.contextmanager
    def started(self, workdir: Path) -> Iterator[Endpoints]:
        a, b = free_port(), free_port()
        g = udp_socket(b) if self.gcs_out else udp_socket()
        v = udp_socket()
        log = open(workdir / f"{self.name}.log", "wb")
        proc = subprocess.Popen(self.argv_fn(a, b), stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                cwd=workdir, env={**os.environ, "PYTHONPATH": str(REPO)},
                                start_new_session=True)
        try:
            yield Endpoints(v, g, ("127.0.0.1", a), None if self.gcs_out else ("127.0.0.1", b))
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
            log.close()
            v.close()
            g.close()


def handshake(ep: Endpoints, timeout: float = 60.0) -> None:
    """Announce both sides until each receives the other's heartbeat (peers learned everywhere)."""
    deadline = time.monotonic() + timeout
    got_v = got_g = False
    sel = selectors.DefaultSelector()
    sel.register(ep.vehicle, selectors.EVENT_READ)
    sel.register(ep.gcs, selectors.EVENT_READ)
    hv, hg = heartbeat(VEHICLE_SYSID), heartbeat(GCS_SYSID)
    try:
        while not (got_v and got_g):
            if time.monotonic() > deadline:
                raise RuntimeError("forwarder did not pass heartbeats both ways")
            ep.vehicle.sendto(hv, ep.vehicle_dest)
            if ep.gcs_dest is not None:
                ep.gcs.sendto(hg, ep.gcs_dest)
            for key, _ in sel.select(0.1):
                s = key.fileobj
                while True:
                    try:
                        data, addr = s.recvfrom(65536)
                    except BlockingIOError:
                        break
                    if s is ep.gcs and data[:1] == b"\xfd" and data[5] == VEHICLE_SYSID:
                        got_g = True
                        if ep.gcs_dest is None:
                            ep.gcs_dest = addr
                    elif s is ep.vehicle and data[:1] == b"\xfd" and data[5] == GCS_SYSID:
                        got_v = True
        time.sleep(0.2)
        drain(ep.vehicle)
        drain(ep.gcs)
    finally:
        sel.close()


def drain(s: socket.socket) -> int:
    n = 0
    while True:
        try:
            s.recv(65536)
            n += 1
        except BlockingIOError:
            return n


# -------------------------------------------------------------------------------------- latency
@dataclass
class Latency:
    p50_us: float
    p99_us: float
    loss: float


def measure_latency(tx: socket.socket, dest: tuple, rx: socket.socket, sysid: int, rate_hz: float,
                    duration_s: float) -> Latency:
    """Send at rate_hz for duration_s from tx to dest; receive on rx in the same loop."""
    n = int(rate_hz * duration_s)
    period_ns = int(1e9 / rate_hz)
    sel = selectors.DefaultSelector()
    sel.register(rx, selectors.EVENT_READ)
    lat: dict[int, int] = {}
    now = time.perf_counter_ns
    t_next = now() + period_ns
    sent = 0
    end = None
    try:
        while True:
            t = now()
            if sent < n and t >= t_next:
                tx.sendto(time_frame(sysid, sent, now()), dest)
                sent += 1
                t_next += period_ns
                if sent == n:
                    end = t + 500_000_000
                continue
            if end is not None and (t >= end or len(lat) == n):
                break
            wait = (t_next - t) if sent < n else (end - t)
            for _key, _ in sel.select(max(0.0, wait / 1e9)):
                while True:
                    try:
                        data = rx.recv(65536)
                    except BlockingIOError:
                        break
                    t_rx = now()
                    parsed = parse_time_frame(data, sysid)
                    if parsed is not None:
                        lat.setdefault(parsed[1], t_rx - parsed[0])
    finally:
        sel.close()
    skip = min(len(lat) // 20, int(rate_hz * 0.1))   # drop the first 0.1 s (or 5 %): warm-up
    vals = sorted(v for k, v in lat.items() if k >= skip)
    if not vals:
        return Latency(float("nan"), float("nan"), 1.0)
    p50 = vals[len(vals) // 2] / 1000
    p99 = vals[min(len(vals) - 1, int(len(vals) * 0.99))] / 1000
    return Latency(p50, p99, 1 - len(lat) / n)


# ----------------------------------------------------------------------------------- saturation
@dataclass
class Throughput:
    offered: int       # msg/s, 0 = unpaced
    sent_rate: float   # msg/s actually sent
    delivered: float   # msg/s received
    loss: float


POOL = 4096     # distinct frames the saturation sender cycles through (sequence numbers mod POOL)


def _sender(sock: socket.socket, dest: tuple, rate: int, duration_s: float, go, result) -> None:
    """Send `rate` msg/s (0: as fast as possible) for duration_s; report (sent, elapsed s)."""
    frames = [time_frame(VEHICLE_SYSID, i, 0) for i in range(POOL)]
    sendto = sock.sendto
    go.wait()
    t0 = time.perf_counter()
    sent = 0
    if rate:
        n = int(rate * duration_s)
        per_s = float(rate)
        while sent < n:
            target = min(n, int((time.perf_counter() - t0) * per_s) + 1)
            while sent < target:
                try:
                    sendto(frames[sent % POOL], dest)
                except BlockingIOError:
                    pass
                sent += 1
            if sent < n:
                time.sleep(0.0005)
    else:
        deadline = t0 + duration_s
        while True:
            for f in frames:
                try:
                    sendto(f, dest)
                except BlockingIOError:
                    pass
            sent += POOL
            if time.perf_counter() > deadline:
                break
    result.send((sent, time.perf_counter() - t0))


def _receiver(sock: socket.socket, go, stop, result) -> None:
    """Count SYSTEM_TIME frames from the vehicle; report (count, first-to-last receive time s)."""
    count = 0
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    go.wait()
    recv = sock.recv
    now = time.perf_counter
    first = last = 0.0
    while True:
        if not sel.select(0.05):
            if stop.is_set() and now() - last > 0.3:
                break
            continue
        while True:
            try:
                data = recv(65536)
            except BlockingIOError:
                break
            if len(data) >= 12 and data[7] == MSG_SYSTEM_TIME and data[5] == VEHICLE_SYSID:
                count += 1
        last = now()
        if not first:
            first = last
    result.send((count, last - first))


def measure_throughput(ep: Endpoints, rate: int, duration_s: float) -> Throughput:
    """Offer vehicle->GCS traffic at `rate` (0: unpaced) from one process, count it in another.

    delivered = frames received / time from first to last reception (for a saturated forwarder:
    the rate it forwards at); loss = 1 - received / sent.
    """
    ctx = mp.get_context("fork")
    go, stop = ctx.Event(), ctx.Event()
    s_out, s_in = ctx.Pipe()
    r_out, r_in = ctx.Pipe()
    rx = ctx.Process(target=_receiver, args=(ep.gcs, go, stop, r_in))
    tx = ctx.Process(target=_sender, args=(ep.vehicle, ep.vehicle_dest, rate, duration_s, go, s_in))
    rx.start()
    tx.start()
    time.sleep(0.3)                                     # the sender builds its frames
    go.set()
    sent, elapsed = s_out.recv()
    tx.join()
    stop.set()
    received, span = r_out.recv()
    rx.join()
    return Throughput(rate, sent / elapsed, received / span if span > 0 else 0.0,
                      1 - received / sent if sent else 1.0)


# ------------------------------------------------------------------------------------------- main
@dataclass
class Result:
    latency: dict[tuple[str, int], list[Latency]] = field(default_factory=dict)   # (direction, rate)
    throughput: dict[int, list[Throughput]] = field(default_factory=dict)


def make_forwarders(only: set[str] | None) -> list[Forwarder]:
    me = [sys.executable, str(Path(__file__).resolve())]
    fws: list[Forwarder] = [
        Direct("direct", "no hop"),
        Process("copy", lambda a, b: me + ["--relay", str(a), str(b)], "bare Python socket copy (baseline)"),
        Process("router", lambda a, b: me + ["--router", str(a), str(b)], "gateway.mavlink.router.Router alone"),
    ]
    if (REPO / "gateway" / "cli.py").exists():
        fws.append(Process("gateway", lambda a, b: [sys.executable, "-m", "gateway.cli",
                                                     "--vehicle", f"udpin:127.0.0.1:{a}",
                                                     "--gcs", f"udpin:127.0.0.1:{b}"],
                           "python -m gateway.cli (full gateway, default config)"))
    else:
        fws.append(Process("gateway", lambda a, b: me + ["--router", str(a), str(b)],
                           "gateway/cli.py missing: minimal Router runner instead"))
    mavproxy = shutil.which("mavproxy.py")
    if mavproxy:
        fws.append(Process("mavproxy", lambda a, b: [sys.executable, mavproxy, f"--master=udpin:127.0.0.1:{a}",
                                                      f"--out=udpout:127.0.0.1:{b}", "--daemon",
                                                      "--state-basedir=.", "--nowait"],
                           "MAVProxy --daemon", gcs_out=True))
    return [f for f in fws if only is None or f.name in only]


def fmt(x: float, digits: int = 0) -> str:
    return "-" if x != x else f"{x:,.{digits}f}"


def report(fws: list[Forwarder], results: dict[str, Result], rates: tuple[int, ...], repeats: int) -> str:
    lines = []
    med = statistics.median

    def lat(name: str, d: str, r: int) -> Latency | None:
        vals = results[name].latency.get((d, r))
        if not vals:
            return None
        return Latency(med(v.p50_us for v in vals), med(v.p99_us for v in vals), med(v.loss for v in vals))

    base = "copy" if "copy" in results else None

    def slot_ratio(name: str, d: str, r: int) -> float:
        """Median over repeats of p50 / copy p50, each pair measured back to back."""
        if base is None:
            return float("nan")
        pairs = zip(results[name].latency[(d, r)], results[base].latency[(d, r)])
        return med(x.p50_us / b.p50_us for x, b in pairs)

    lines.append(f"One-way latency, us (median over {repeats} repeats); x copy = median of the per-repeat "
                 "ratios p50 / socket-copy p50")
    groups = [(d, r) for d in ("v->g", "g->v") for r in rates]
    lines.append(f"{'':<10}" + "".join(f" | {f'{d} {r} Hz':^22}" for d, r in groups))
    head = f"{'forwarder':<10}" + "".join(f" | {'p50':>7}{'p99':>8}{'x copy':>7}" for _ in groups)
    lines.append(head)
    lines.append("-" * len(head))
    losses = []
    for fw in fws:
        row = f"{fw.name:<10}"
        for d, r in groups:
            x = lat(fw.name, d, r)
            if x is None:
                row += f" | {'':>22}"
                continue
            row += f" | {fmt(x.p50_us):>7}{fmt(x.p99_us):>8}{fmt(slot_ratio(fw.name, d, r), 2):>7}"
            if x.loss > 0:
                losses.append(f"{fw.name} {d} {r} Hz {x.loss:.2%}")
        lines.append(row)
    lines.append("latency-run loss (median): " + (", ".join(losses) if losses else "none"))
    lines.append("")
    lines.append("Saturation, vehicle -> GCS: delivered msg/s (loss) per offered rate; "
                 "'max ok' = highest delivered rate with < 0.1 % loss")
    sat_rates = sorted({t.offered for r in results.values() for ts in r.throughput.values() for t in ts},
                       key=lambda x: x or 1e12)
    head = f"{'forwarder':<10}" + "".join(f" | {('unpaced: sent -> got' if r == 0 else f'{r // 1000}k offered'):>26}"
                                          for r in sat_rates) + " |  max ok | x copy"
    lines.append(head)
    lines.append("-" * len(head))

    def max_ok(name: str) -> float:
        ok = 0.0
        for r in sat_rates:
            ts = results[name].throughput.get(r)
            if ts and med(t.loss for t in ts) < LOSS_OK:
                ok = max(ok, med(t.delivered for t in ts))
        return ok

    for fw in fws:
        row = f"{fw.name:<10}"
        for r in sat_rates:
            ts = results[fw.name].throughput.get(r)
            if not ts:
                row += f" | {'':>26}"
                continue
            cell = f"{fmt(med(t.delivered for t in ts))} ({med(t.loss for t in ts):.2%})"
            if r == 0:
                cell = f"{fmt(med(t.sent_rate for t in ts) / 1000)}k -> " + cell
            row += f" | {cell:>26}"
        ok = max_ok(fw.name)
        ratio = ok / max_ok(base) if base and max_ok(base) else float("nan")
        row += f" | {fmt(ok):>7} | {fmt(ratio, 2):>6}"
        lines.append(row)
    lines.append("")
    for fw in fws:
        lines.append(f"  {fw.name:<9} {fw.note}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="shorter runs (about a third of the time)")
    ap.add_argument("--only", help="comma-separated forwarder names")
    ap.add_argument("--no-saturation", action="store_true")
    ap.add_argument("--relay", nargs=2, type=int, metavar=("PORT_A", "PORT_B"), help=argparse.SUPPRESS)
    ap.add_argument("--router", nargs=2, type=int, metavar=("PORT_A", "PORT_B"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.relay:
        run_relay(*args.relay)
        return 0
    if args.router:
        run_router(*args.router)
        return 0
    lat_s = {100: 1.0 if args.quick else 2.0, 1000: 0.5 if args.quick else 1.5}
    sat_s = 0.5 if args.quick else 1.0
    rates = (100, 1000)
    fws = make_forwarders(set(args.only.split(",")) if args.only else None)
    results = {fw.name: Result() for fw in fws}
    with tempfile.TemporaryDirectory(prefix="bench_router_") as tmp, contextlib.ExitStack() as stack:
        eps = {}
        for fw in fws:                                  # all up at once; idle ones cost nothing
            eps[fw.name] = stack.enter_context(fw.started(Path(tmp)))
            handshake(eps[fw.name])
        for rep in range(args.repeats):
            t0 = time.monotonic()
            for r in rates:                             # interleaved: every forwarder measured in each
                for d in ("v->g", "g->v"):              # slot, one after the other (load drift cancels
                    for fw in fws:                      # in the per-slot ratios)
                        ep = eps[fw.name]
                        if d == "v->g":
                            m = measure_latency(ep.vehicle, ep.vehicle_dest, ep.gcs, VEHICLE_SYSID, r, lat_s[r])
                        else:
                            m = measure_latency(ep.gcs, ep.gcs_dest, ep.vehicle, GCS_SYSID, r, lat_s[r])
                        results[fw.name].latency.setdefault((d, r), []).append(m)
            if not args.no_saturation:
                for r in SATURATION_RATES:
                    for fw in fws:
                        ep = eps[fw.name]
                        results[fw.name].throughput.setdefault(r, []).append(measure_throughput(ep, r, sat_s))
                        time.sleep(0.2)
                        drain(ep.gcs)
                        drain(ep.vehicle)
            print(f"repeat {rep + 1}/{args.repeats} done in {time.monotonic() - t0:.1f} s",
                  file=sys.stderr, flush=True)
    print(report(fws, results, rates, args.repeats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
