#!/usr/bin/env python3
"""Differential test of the router's two data planes: the same frame streams through the pure-Python router and
through the compiled one (gateway.mavlink.dataplane), every byte sent, every counter and every verdict compared.

    python tools/diff_dataplane.py [--frames 1000000] [--seed 1] [--json FILE]
    python -m altguard_tools.diff_dataplane ...

One rig per data plane (`Rig`), in this process, on loopback UDP: a Router with a udpin vehicle link and two
udpin GCS links, the vehicle peer gate (gateway.mavlink.vehicle_peer), the gateway's kind of hooks (latest-frame
slots for ATTITUDE and LOCAL_POSITION_NED of the vehicle (1, 1); observers that log every HEARTBEAT,
COMMAND_ACK, PARAM_VALUE and TIMESYNC they see; guards on SET_ATTITUDE_TARGET (thrust clamped to 0.6: a
rewrite), COMMAND_LONG (dropped), MISSION_REQUEST_LIST (passed, raising or returning what is not a frame) and
unknown ids (dropped); a quiet box on the LOCAL_POSITION_NED slot (`LatestFrame.trip`, its calls logged); a sink
recording like the tlog; a timer every TIMER_S, as the gateway's filter tick
reads the vehicle link: the compiled plane calls the timers within its run, `Plane.run`'s on_due), routed by
`Router.run` in a thread. Sockets of the
tool: the vehicle, a foreign source on the vehicle port, two GCS peers on GCS link 1 and one on link 2.

The streams (`streams`, seeded), sent in chunks each closed by a sentinel every receiver must see before the
next chunk goes (so nothing is lost to a full socket buffer and both rigs get the same input):
* vehicle telemetry floods: ATTITUDE / LOCAL_POSITION_NED, one to eight frames per datagram, MAVLink 1 and 2,
  some from another component (not the slot's source), a HEARTBEAT now and then;
* every message of the dialect once from the vehicle, with seeded payloads (targeted ones included);
* the fuzz corpus (tools/fuzz.py `Fuzzer`): random ids, payloads, source ids, signed frames, unknown incompat
  flags, garbled, truncated, concatenated datagrams and junk, from the vehicle, the foreign source and the
  GCS peers.

Compared (`Rig.results`): the datagrams each tool socket received, in order; every link counter (but
`full_turns`, a scheduling count: see gateway.mavlink.dataplane), the splitters' counters, the router's
counters, the slots' frames and counts, the observers' and guards' logs (what each saw, in order), the gate's
counters, what the sink (as a tlog) was shown (the frames of every vehicle datagram, every GCS frame's
disposition; not the times), how many timer calls saw the vehicle link's counters behind its slots (none may;
the timer calls themselves are a scheduling count, reported, not compared). The compiled rig also reports how many frames its compiled plane served (it must be most).
Exit code 1 when anything differs (the first differences are printed). tests/test_dataplane_differential.py
runs a bounded run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import selectors
import socket
import struct
import sys
import threading
import time
from typing import Any, Iterator

from gateway.mavlink import frames, messages
from gateway.mavlink.dataplane import ENV_VAR, compiled_module
from gateway.mavlink.frames import MESSAGES, build_frame
from gateway.mavlink.links import open_link
from gateway.mavlink.router import LatestFrame, Router
from gateway.mavlink.vehicle_peer import LinkSettings, VehiclePeerGate
from altguard_tools.fuzz import Fuzzer

VEHICLE = (1, 1)
GCS = (255, 190)
CHUNK = 400                    # datagrams per chunk (then the sentinel): well inside every socket buffer
TIMER_S = 0.002                # the rig's timer (the gateway's filter tick is 0.01 s)
TIMEOUT_S = 20.0               # a sentinel not seen in this long: the rig is stuck (an error, not a wait)
_THRUST = struct.Struct("<f")


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.setblocking(False)
    return s


def heartbeat(sysid: int, compid: int, autopilot: int, seq: int = 0) -> bytes:
    p = struct.pack("<IBBBBB", 0, 2 if autopilot != 8 else 6, autopilot, 0x81, 4, 3)
    return build_frame(messages.HEARTBEAT, p, sysid, compid, seq)


def sentinel(n: int) -> bytes:
    """A vehicle frame no hook sees (SYSTEM_TIME), its time_unix_usec = n: everything before it was routed."""
    return build_frame(messages.MSG_IDS["SYSTEM_TIME"], struct.pack("<QI", n, 0), *VEHICLE, n & 0xFF)


def gcs_marker(n: int, sysid: int = GCS[0]) -> bytes:
    """A GCS HEARTBEAT with custom_mode = n: the end of one GCS peer's part of a chunk."""
    p = struct.pack("<IBBBBB", n & 0xFFFFFFFF, 6, 8, 0, 4, 3)
    return build_frame(messages.HEARTBEAT, p, sysid, GCS[1], n & 0xFF)


# ------------------------------------------------------------------------------------------------ streams
FrameSpec = tuple[int, bytes, int, int, int]
"""(msgid, payload, compid, seq, version): a GCS frame made by the rig when it sends it, from the GCS system it
uses then (`Rig.feed`: one the fuzz has not made the vehicle's, whose frames would be claims)."""
Datagram = tuple[str, "bytes | tuple[FrameSpec, ...]"]
"""(source socket name: "vehicle", "foreign", "gcs1a", "gcs1b", "gcs2"; the datagram, or the frames of a GCS
datagram as FrameSpecs)."""


def _telemetry(rng: random.Random, n: int) -> bytes:
    out = []
    for k in range(rng.randint(1, 8) if rng.random() < 0.3 else 1):
        msgid = messages.ATTITUDE if (n + k) & 1 else messages.LOCAL_POSITION_NED
        info = MESSAGES[msgid]
        payload = bytes(rng.randrange(256) for _ in range(info.max_len))
        compid = VEHICLE[1] if rng.random() < 0.95 else 2
        version = 1 if rng.random() < 0.1 else 2
        out.append(build_frame(msgid, payload, VEHICLE[0], compid, n + k, version=version))
    return b"".join(out)


def _with_target(msgid: int, payload: bytearray, target: int) -> bytes:
    ofs = MESSAGES[msgid].target_system_ofs
    if ofs >= 0:
        payload[ofs] = target
    return bytes(payload)


def _gcs_traffic(rng: random.Random, n: int) -> tuple[FrameSpec, ...]:
    """One GCS datagram of what a GCS sends (the compiled plane's GCS side serves most): a guarded setpoint
    alone (SET_ATTITUDE_TARGET, passed or rewritten by the rig's guard; COMMAND_LONG, dropped), or one to four
    frames without hooks (PARAM_REQUEST_READ, PARAM_REQUEST_LIST, MANUAL_CONTROL, TIMESYNC) or with a guard that
    fails now and then (MISSION_REQUEST_LIST), targeted to the vehicle, to a GCS system, to a system seen nowhere
    or broadcast; now and then a guarded frame with others in one datagram (the Python path's), MAVLink 1 or 2,
    component 190 of the GCS system the rig uses when it sends them."""
    version = 1 if rng.random() < 0.1 else 2
    target = rng.choice((1, 1, 1, 0, GCS[0], 77))
    r = rng.random()
    if r < 0.45 or r > 0.97:
        msgid = messages.SET_ATTITUDE_TARGET if rng.random() < 0.8 else messages.COMMAND_LONG
        payload = bytearray(rng.randrange(256) for _ in range(MESSAGES[msgid].max_len))
        if msgid == messages.SET_ATTITUDE_TARGET:
            payload[32:36] = _THRUST.pack(rng.random())
        first = (msgid, _with_target(msgid, payload, target), GCS[1], n & 0xFF, version)
        if r <= 0.97:
            return (first,)
        out = [first]
    else:
        out = []
    for k in range(rng.randint(1, 4)):
        msgid = rng.choice((messages.MSG_IDS["PARAM_REQUEST_READ"], messages.MSG_IDS["PARAM_REQUEST_LIST"],
                            messages.MSG_IDS["MISSION_REQUEST_LIST"], messages.MSG_IDS["MANUAL_CONTROL"],
                            messages.TIMESYNC))
        payload = bytearray(rng.randrange(256) for _ in range(MESSAGES[msgid].max_len))
        out.append((msgid, _with_target(msgid, payload, rng.choice((1, 0, GCS[0], 77))), GCS[1], (n + k) & 0xFF,
                    version))
    return tuple(out)


def streams(frames_total: int, seed: int) -> Iterator[Datagram]:
    """Seeded datagrams of the mix of the module docstring, about `frames_total` frames in all."""
    rng = random.Random(seed)
    fuzz = Fuzzer(random.Random(seed + 1))
    n = 0
    # every message of the dialect once from the vehicle (v2; v1 too where the id fits)
    for msgid, info in sorted(MESSAGES.items()):
        payload = bytes(rng.randrange(256) for _ in range(info.max_len))
        if info.target_system_ofs >= 0 and rng.random() < 0.5:
            payload = payload[:info.target_system_ofs] + bytes((0,)) + payload[info.target_system_ofs + 1:]
        yield "vehicle", build_frame(msgid, payload, *VEHICLE, n & 0xFF)
        if msgid < 256:
            yield "vehicle", build_frame(msgid, payload[:info.min_len], *VEHICLE, n & 0xFF, version=1)
        n += 2
    sources = ("vehicle", "vehicle", "foreign", "gcs1a", "gcs1b", "gcs2")
    while n < frames_total:
        # runs of telemetry (a flood: what the compiled plane serves) between runs of fuzz datagrams
        for _ in range(rng.randint(20, 300)):
            if rng.random() < 0.01:
                yield "vehicle", heartbeat(*VEHICLE, 12, n & 0xFF)
                n += 1
            else:
                data = _telemetry(rng, n)
                n += max(1, len(data) // 40)
                yield "vehicle", data
        for _ in range(rng.randint(1, 60)):
            data, k = fuzz.datagram()
            n += max(1, k)
            yield rng.choice(sources), data
        # and what the GCSs send (the compiled plane's GCS side)
        for _ in range(rng.randint(10, 80)):
            specs = _gcs_traffic(rng, n)
            n += len(specs)
            yield rng.choice(("gcs1a", "gcs1b", "gcs2")), specs


# -------------------------------------------------------------------------------------------------- the rig
class Rig:
    """One router on one data plane, its hooks and the tool's sockets (module docstring)."""

    def __init__(self, plane: str) -> None:
        self.plane = plane
        os.environ[ENV_VAR] = plane
        self.vehicle_link = open_link("udpin:127.0.0.1:0", "vehicle")
        self.gcs_links = [open_link("udpin:127.0.0.1:0", "gcs1"), open_link("udpin:127.0.0.1:0", "gcs2")]
        self.router = Router(self.vehicle_link, self.gcs_links)
        # the GCS peers' rate limit with a bucket no stream here empties (its outcome would depend on timing):
        # both planes keep the buckets, and let every frame through
        self.gate = VehiclePeerGate(self.router, LinkSettings(rate_limit_hz=1e6, rate_burst=1_000_000))
        self.log: list[tuple[Any, ...]] = []            # what the observers and guards saw, in order
        self.slots = {m: LatestFrame() for m in (messages.ATTITUDE, messages.LOCAL_POSITION_NED)}
        for msgid, slot in self.slots.items():
            slot.sysid, slot.compid = VEHICLE
            self.router.add_latest(msgid, slot)
        # the flight guard's quiet box (LatestFrame.trip) on the positions: the random payloads' z or vz below
        # -1e30, or not a number, leave it (a few in a hundred: both planes call on_trip for the same frames;
        # the lag bounds are open, as the arrival times are each rig's own)
        positions = self.slots[messages.LOCAL_POSITION_NED]
        positions.trip = (-1e30, -1e30, -math.inf, math.inf)
        positions.on_trip = lambda: self.log.append(("trip", positions.frame))
        for msgid in (messages.HEARTBEAT, messages.COMMAND_ACK, messages.PARAM_VALUE, messages.TIMESYNC):
            self.router.add_observer(msgid, self._observe, from_vehicle=True)
        self.router.add_observer(messages.HEARTBEAT, self._observe, from_vehicle=False)
        self.router.add_guard(messages.SET_ATTITUDE_TARGET, self._clamp_thrust)
        self.router.add_guard(messages.COMMAND_LONG, self._drop)
        self.router.add_guard(messages.MSG_IDS["MISSION_REQUEST_LIST"], self._unreliable)
        self.router.set_unknown_guard(self._drop)
        self.recorded: list[tuple[Any, ...]] = []       # what the sink (a tlog) was shown, without the times
        self.router.add_sink(self)
        self.ticks = 0                   # timer calls (a scheduling count: not compared)
        self.lagging = 0                 # timer calls that saw the vehicle link's counters behind its slots
        self.router.call_every(TIMER_S, self._tick)
        self.socks = {name: _udp() for name in ("vehicle", "foreign", "gcs1a", "gcs1b", "gcs2")}
        vport = self.vehicle_link.local_address[1]
        self.dest = {"vehicle": vport, "foreign": vport, "gcs1a": self.gcs_links[0].local_address[1],
                     "gcs1b": self.gcs_links[0].local_address[1], "gcs2": self.gcs_links[1].local_address[1]}
        self.received: dict[str, list[bytes]] = {name: [] for name in self.socks}
        self._thread = threading.Thread(target=self.router.run, daemon=True)
        self._awaited: dict[str, set[bytes]] = {}
        self._sel = selectors.DefaultSelector()
        for name, s in self.socks.items():
            self._sel.register(s, selectors.EVENT_READ, name)

    # -- hooks
    def _observe(self, link: Any, header: frames.FrameHeader, frame: bytes) -> None:
        self.log.append(("observe", link.name, header.msgid, frame))

    def _clamp_thrust(self, link: Any, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        p = frames.full_payload(frame, header)
        thrust = _THRUST.unpack_from(p, 32)[0]
        if thrust == thrust and thrust <= 0.6:
            self.log.append(("pass", link.name, frame))
            return frame
        out = frames.repack(frame, header, p[:32] + _THRUST.pack(0.6) + p[36:])
        self.log.append(("rewrite", link.name, frame, out))
        return out

    def _tick(self) -> None:
        """A timer as the gateway's filter tick reads the vehicle link: every frame a slot took is counted in
        the link's frames_in by then (the compiled plane calls the timers in its run: it adds its counters
        first)."""
        self.ticks += 1
        if self.vehicle_link.counters.frames_in < sum(s.count for s in self.slots.values()):
            self.lagging += 1

    # -- the sink (Router.add_sink), as a tlog: every vehicle datagram's frames, every GCS frame's disposition
    def record_batch(self, raws: Any, t: float | None = None) -> None:
        self.recorded.append(("batch", [r[0] for r in raws], type(t).__name__))

    def record_frame(self, frame: bytes, disposition: Any, original: bytes | None = None) -> None:
        self.recorded.append(("frame", frame, disposition.value, original))

    def _unreliable(self, link: Any, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        """A guard that fails: by target_component % 3, passes the frame, raises (a guard error: dropped) or
        returns what is not a frame (a guard error too)."""
        how = frames.full_payload(frame, header)[1] % 3
        self.log.append(("unreliable", link.name, how, header, frame))
        if how == 1:
            raise ValueError("a guard that fails")
        return frame if how == 0 else b"\x00junk"

    def _drop(self, link: Any, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        self.log.append(("drop", link.name, header.msgid, frame))
        return None

    # -- running
    def start(self) -> None:
        """Start routing and make the peers known, the same steps on both planes: each GCS peer's HEARTBEAT
        (seen by those before it), then the vehicle's (seen by all)."""
        self._thread.start()
        deadline = time.monotonic() + TIMEOUT_S
        self._send("gcs1a", gcs_marker(0))
        while self.gcs_links[0].peer_count < 1:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.plane}: the rig did not start")
            time.sleep(0.01)
        self._send_and_wait([], "gcs1b", gcs_marker(1), "start", only=("gcs1a",))
        self._send_and_wait([], "gcs2", gcs_marker(2), "start", only=("gcs1a", "gcs1b"))
        self._send_and_wait([], "vehicle", heartbeat(*VEHICLE, 12), "start")

    def _send(self, name: str, data: bytes) -> None:
        self.socks[name].sendto(data, ("127.0.0.1", self.dest[name]))

    def _drain(self, timeout: float) -> None:
        for key, _ in self._sel.select(timeout):
            s, name = key.fileobj, key.data
            while True:
                try:
                    data = s.recv(65536)   # type: ignore[union-attr]
                except BlockingIOError:
                    break
                self.received[name].append(data)
                if data in self._awaited.get(name, ()):
                    self._awaited[name].discard(data)

    def _send_and_wait(self, datagrams: list[Datagram], marker_from: str, marker: bytes, what: str,
                       only: tuple[str, ...] = ("gcs1a", "gcs1b", "gcs2")) -> None:
        """Send `datagrams`, then `marker` from `marker_from`; wait until every GCS peer but the sender got
        the marker: everything sent before it was routed (each path keeps its order)."""
        for name, data in datagrams:
            self._send(name, data)
        self._awaited = {n: {marker} for n in only if n != marker_from}
        self._send(marker_from, marker)
        deadline = time.monotonic() + TIMEOUT_S
        while any(self._awaited.values()):
            self._drain(0.05)
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.plane}: {what} not routed")

    def feed(self, chunk: list[Datagram], number: int) -> None:
        """Send one chunk source by source (the vehicle port's first, then each GCS peer's), each closed by
        a marker, so that the order in which the router meets the frames is the same on both planes."""
        vehicle_side = [d for d in chunk if d[0] in ("vehicle", "foreign")]
        self._send_and_wait(vehicle_side, "vehicle", sentinel(number), f"sentinel {number}")
        for k, name in enumerate(("gcs1a", "gcs1b", "gcs2")):
            mine = [d for d in chunk if d[0] == name]
            if mine:
                # from a system the fuzz has not made the vehicle's (its frames would be dropped as claims)
                sysid = next(s for s in range(255, 0, -1) if s not in self.gate.sysids)
                mine = [(src, data if isinstance(data, bytes) else
                         b"".join(build_frame(m, p, sysid, c, q, version=v) for m, p, c, q, v in data))
                        for src, data in mine]
                marker = gcs_marker(3 * number + k + 3, sysid)
                self._send_and_wait(mine, name, marker, f"{name} marker {number}")

    def stop(self) -> None:
        self.router.stop()
        self._thread.join(10)
        self._drain(0.01)

    def results(self) -> dict[str, Any]:
        links = [self.vehicle_link, *self.gcs_links]
        counters = {}
        for link in links:
            c = link.counters.as_dict()
            c.pop("full_turns")
            sp = link._splitter     # type: ignore[attr-defined]
            counters[link.name] = c
            counters[link.name + ".splitter"] = {k: getattr(sp, k) for k in sp.__slots__ if not k.startswith("_")
                                                 and k != "stream"}
        r = self.router
        names = {s.getsockname()[1]: name for name, s in self.socks.items()}
        return {
            "received": self.received,
            "counters": counters,
            "timer lagging the counters": self.lagging,
            "router": {k: getattr(r, k) for k in ("observer_errors", "guard_errors", "timer_errors", "guard_drops",
                                                  "unroutable", "link_errors")},
            "slots": {m: (s.frame, s.count) for m, s in self.slots.items()},
            "log": self.log,
            "recorded": self.recorded,
            "gate": {"switches": self.gate.switches, "sysids": sorted(self.gate.sysids)},
            "peers": {link.name: sorted((names.get(p.address[1], "?"), sorted(p.sysids)) for p in link.peers)
                      for link in links},
        }

    def close(self) -> None:
        for s in self.socks.values():
            s.close()
        for link in [self.vehicle_link, *self.gcs_links]:
            link.close()
        self.router.close()
        self._sel.close()


def run_plane(plane: str, frames_total: int, seed: int) -> tuple[dict[str, Any], float, tuple[int, int], int]:
    """Route the streams on one data plane: (results, seconds, (vehicle frames, GCS frames) the compiled plane
    served, the rig's timer calls)."""
    rig = Rig(plane)
    t0 = time.monotonic()
    try:
        rig.start()
        chunk: list[Datagram] = []
        number = 0
        for dg in streams(frames_total, seed):
            chunk.append(dg)
            if len(chunk) >= CHUNK:
                rig.feed(chunk, number)
                number += 1
                chunk = []
        rig.feed(chunk, number)
        rig.stop()
        plane = rig.router.plane
        served = (plane.served, plane.gcs_served) if plane is not None else (0, 0)
        return rig.results(), time.monotonic() - t0, served, rig.ticks
    finally:
        rig.close()


def differences(a: Any, b: Any, path: str = "", out: list[str] | None = None, limit: int = 10) -> list[str]:
    """The first `limit` places where two results differ (path: what differs)."""
    out = [] if out is None else out
    if len(out) >= limit:
        return out
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'python' if k in a else 'compiled'}")
            else:
                differences(a[k], b[k], f"{path}/{k}", out, limit)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: {len(a)} items (python) vs {len(b)} (compiled)")
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                differences(x, y, f"{path}[{i}]", out, limit)
                break
    elif a != b:
        out.append(f"{path}: {a!r:.120} (python) vs {b!r:.120} (compiled)")
    return out


def compare(frames_total: int, seed: int) -> dict[str, Any]:
    """Both planes on the same streams: {"equal", "differences", "python_s", "compiled_s", "served", ...}."""
    if compiled_module() is None:
        raise RuntimeError("the compiled data plane is not built (gateway/mavlink/_dataplane.c)")
    saved = os.environ.get(ENV_VAR)
    try:
        py, py_s, _, py_ticks = run_plane("python", frames_total, seed)
        cc, cc_s, (served, gcs_served), cc_ticks = run_plane("compiled", frames_total, seed)
    finally:
        if saved is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = saved
    diffs = differences(py, cc)
    read = py["counters"]["vehicle"]["frames_in"]
    return {"equal": not diffs, "differences": diffs, "python_s": py_s, "compiled_s": cc_s, "served": served,
            "vehicle_frames_in": read, "gcs_served": gcs_served,
            "gcs_frames_in": sum(py["counters"][name]["frames_in"] for name in ("gcs1", "gcs2")), "datagrams_received": sum(len(v) for v in py["received"].values()),
            "log_entries": len(py["log"]), "trips": sum(1 for e in py["log"] if e[0] == "trip"),
            "frames": frames_total, "seed": seed,
            "timer_calls": {"python": py_ticks, "compiled": cc_ticks}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", help="also write the result here")
    args = ap.parse_args(argv)
    r = compare(args.frames, args.seed)
    print(f"diff_dataplane: {args.frames} frames (seed {args.seed}): vehicle frames read {r['vehicle_frames_in']}, "
          f"of them served by the compiled plane {r['served']}; GCS frames read {r['gcs_frames_in']}, served "
          f"{r['gcs_served']}; datagrams received by the tool "
          f"{r['datagrams_received']}, hook log entries {r['log_entries']}; timer calls "
          f"{r['timer_calls'].get('python', 0)} / {r['timer_calls'].get('compiled', 0)}; python {r['python_s']:.1f} s, "
          f"compiled {r['compiled_s']:.1f} s: " + ("IDENTICAL" if r["equal"] else "DIFFERENT"))
    for d in r["differences"]:
        print("  " + d)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)
    return 0 if r["equal"] else 1


if __name__ == "__main__":
    sys.exit(main())
