"""Which data plane routes the vehicle's frames, chosen in this one place, and the glue of the compiled one.

Two data planes, one behaviour:

* ``python``: the router of gateway.mavlink.router with the links of gateway.mavlink.links: the reference,
  and what runs wherever the compiled module is missing (no C compiler at install, ALTGUARD_PURE=1, not
  Linux).
* ``compiled``: gateway/mavlink/_dataplane.c (an optional extension, setup.py) waits on the links' sockets
  and serves their datagrams without a Python call per frame.
  - The vehicle link's pass-through datagrams: batched receive (recvmmsg), framing, CRC check (CRC_EXTRA from
    `frames.MESSAGES`, read from the dialect of gateway.mavlink.messages), the latest-frame slots
    (`Router.add_latest`), forwarding to every GCS peer (sendmmsg) and the counters.
  - The GCS links' datagrams: the same framing and CRC check, the source peer and its system ids, then each
    frame as `Router._make_pump`'s handle routes it: to the vehicle, the other GCS links and the link's other
    peers, or, targeted (a non-zero target_system), only where that system was seen (`Router.unroutable`
    otherwise); the sinks see each one (`Router._record_down`). A frame with hooks (a guard: every guarded
    setpoint and command) is served when it is alone in its datagram: a lone guard is called directly, with a
    FrameHeader made in C (the one Python call of a judged setpoint; what it raised goes to
    `Router._guard_failed`, what it changed to `Router._guard_rewrote`), other hooks through
    `Router._run_hooks`; what they returned is routed in C when it is the frame itself, a frame a guard changed
    through `Router._route_down` (handle's route, in Python), a dropped one goes to the sinks as consumed. A hook
    call that changed the links' peers, the hooks or the timers (their `peers_version`, `hooks_version`,
    `timers_version`: a timer a hook resumed is due before the run's deadline) ends the run: the rest of that
    read is kept and served by the next run, on the tables made again and to the new deadline.
  Everything else stays in Python, unchanged. Vehicle side: a datagram with any frame an observer must see
  (HEARTBEAT, COMMAND_ACK, PARAM_VALUE, ...: the observers are called for every such frame, as before), a
  slot frame outside its slot's quiet box (`LatestFrame.trip`: the Python path keeps it and calls on_trip), a
  malformed byte, an unknown message id, a non-zero target_system, an unknown source system, another source
  address, a stepped wall clock. GCS side: a malformed byte, an unknown message id (the unknown-message
  guard), a source address that is not a peer yet, a system id the peer has not shown (identity claims), a
  frame with hooks among others in one datagram. Such a datagram is handed to the Python path (`UdpLink`
  reads it before its socket), and the compiled plane keeps the rest of its read (`UdpLink.plane_holds`:
  the Python path reads no further meanwhile) to serve it, after Python routed the handed one, before it
  reads the socket again: every datagram in the order it came, each on the state the ones before it left.
  Timers and own frames are Python's; where a deadline comes with nothing else for Python, the plane calls the
  router's turn from within its run (`run`'s on_due: what it served so far counted first), and waits on,
  instead of returning (the next run would only be set up again the same way).
  tests/test_dataplane_differential.py (and tools/diff_dataplane.py at scale) compares the two.

The compiled plane serves only where it can give the same results (`CompiledPlane.unsupported`): a UDP
(IPv4) vehicle link and UDP GCS links on the operating system's sockets, no admission on the vehicle link (a
signing vehicle), no rate limit on it; a GCS link's datagrams only with no admission on it (a signing GCS
link) and IPv4 (`CompiledPlane.gcs_servable`; else that link's frames all go the Python way); its peers' rate
limit (token buckets, `Link._over_rate`) is kept by the plane for the datagrams it serves. The sinks (the
tlog) are shown every datagram it serves as the Python pump shows them (`record_batch`, one call per
datagram, with the wall time); one difference there: a sink that raises is counted in the router's
link_errors and logged, and the frames go on (the Python pump would drop the rest of that read); the same for
a sink or `Router._run_hooks` that raises on a GCS frame. Elsewhere
the router runs the Python plane and says why (`Router.data_plane`, the status line). One more difference,
of scheduling only: the compiled plane serves the vehicle's datagrams as they come, without the Python
loop's per-turn budget, so `LinkCounters.full_turns` counts only the turns of the Python path.

Selection: ALTGUARD_DATAPLANE = ``auto`` (default: compiled if the module imports) | ``python`` |
``compiled`` (DataPlaneError if the module is missing).
"""

from __future__ import annotations

import importlib
import os
import socket
from types import ModuleType
from typing import TYPE_CHECKING, Any, Callable, Mapping

from gateway.mavlink.frames import MESSAGES, FrameHeader
from gateway.mavlink.links.base import SYSTEM
from gateway.mavlink.links.udp import UdpLink

if TYPE_CHECKING:
    from gateway.mavlink.router import Router

ENV_VAR = "ALTGUARD_DATAPLANE"
CHOICES = ("auto", "python", "compiled")

# the per-msgid actions of the compiled plane's table (_dataplane.c)
FORWARD, KEEP, PYTHON = 0, 1, 2
# and of its table for GCS frames
HOOKS = 1
MAX_GCS = 8          # GCS links the compiled plane serves (_dataplane.c MAX_GCS)


def _sysid_bits(sysids: Any) -> bytes:
    """A set of system ids as the compiled plane takes it: 32 bytes, bit s set for system s."""
    bits = bytearray(32)
    for s in sysids:
        if 0 <= s < 256:
            bits[s >> 3] |= 1 << (s & 7)
    return bytes(bits)


class DataPlaneError(Exception):
    """ALTGUARD_DATAPLANE asks for what cannot run (an unknown value, or compiled without the module)."""


def compiled_module() -> ModuleType | None:
    """The compiled data plane module, or None where it was not built."""
    try:
        return importlib.import_module("gateway.mavlink._dataplane")
    except ImportError:
        return None


def selected(env: Mapping[str, str] = os.environ) -> str:
    """The data plane ALTGUARD_DATAPLANE selects: "compiled" or "python". Raises DataPlaneError."""
    choice = env.get(ENV_VAR, "auto").strip().lower() or "auto"
    if choice not in CHOICES:
        raise DataPlaneError(f"{ENV_VAR}={choice!r}: one of {', '.join(CHOICES)}")
    built = compiled_module() is not None
    if choice == "compiled" and not built:
        raise DataPlaneError(f"{ENV_VAR}=compiled but the compiled data plane (gateway/mavlink/_dataplane.c) is not "
                             "built (no C compiler at install, ALTGUARD_PURE=1, or not Linux)")
    return "compiled" if choice != "python" and built else "python"


def describe(env: Mapping[str, str] = os.environ) -> str:
    """One phrase for `gateway --version`: the data plane selected, and why the Python one if by default."""
    try:
        name = selected(env)
    except DataPlaneError as e:
        return f"error: {e}"
    if name == "python" and compiled_module() is None:
        return "python (compiled module not built)"
    return name


def _address(family: int, address: Any) -> tuple[int, bytes, int, int, int]:
    """A UDP address tuple as the compiled plane takes it: (family, packed address, port, flowinfo, scope)."""
    packed = socket.inet_pton(family, address[0].split("%")[0])     # the scope is address[3]
    if family == socket.AF_INET6:
        return family, packed, address[1], address[2] if len(address) > 2 else 0, address[3] if len(address) > 3 else 0
    return family, packed, address[1], 0, 0


class CompiledPlane:
    """The compiled data plane of one router: builds its tables from the router's hooks, keeps its copy of
    the links' peers in step (`Link.peers_version`) and runs the wait of the router's loop (`run`)."""

    def __init__(self, router: "Router", module: ModuleType, pumps: dict[int, Callable[[], None]],
                 wake_fd: int, drain_wake: Callable[[], None]) -> None:
        self.router = router
        vehicle = router.vehicle
        assert isinstance(vehicle, UdpLink)
        self.vehicle: UdpLink = vehicle
        self._hooks_version = router.hooks_version
        self.plane = module.Plane(vehicle.fileno(), vehicle._stamped, self.table(router))
        self.plane.set_slots(list(router._latest.values()))
        self.plane.set_sinks([sink.record_batch for sink in router._sinks])
        self._pump_of_fd = {link.fileno(): pumps[id(link)] for link in router.links}
        self._pump_of_fd[wake_fd] = drain_wake
        self._vehicle_pump = pumps[id(vehicle)]
        self._extra = [g.fileno() for g in router.gcs_links] + [wake_fd]
        self._versions: tuple[int, ...] | None = None
        self._due_of: Callable[[], float | None] | None = None      # run()'s on_due, and the plane's for it
        self._due: Callable[[tuple[Any, ...]], Any] | None = None
        self.served = 0                  # frames the compiled plane served (the rest went the Python way)
        # the GCS side: the links whose datagrams it serves (the others go the Python way, every frame)
        gcs = router.gcs_links
        self.gcs_enabled = [self.gcs_servable(router, g) is None for g in gcs] if len(gcs) <= MAX_GCS else \
            [False] * len(gcs)
        self._gcs_mask = sum(1 << k for k, on in enumerate(self.gcs_enabled) if on)
        self._gcs_pumps = [pumps[id(g)] for g in gcs]
        self._set_gcs()
        self._set_down()

    def _set_gcs(self) -> None:
        """The GCS links as the plane serves them (made again when a link's rate limit changed: `_sync`)."""
        gcs = self.router.gcs_links
        if len(gcs) <= MAX_GCS:
            self.plane.set_gcs([(g, g._splitter, g.multi_peer, g._fixed is not None, on,   # type: ignore[attr-defined]
                                 g.rate_hz, g.rate_burst) for g, on in zip(gcs, self.gcs_enabled)])

    @property
    def gcs_served(self) -> int:
        """GCS frames the compiled plane served."""
        return int(self.plane.gcs_served())

    @staticmethod
    def gcs_servable(router: "Router", link: Any) -> str | None:
        """Why the compiled plane cannot serve GCS link `link`'s datagrams with the Python path's results (they
        go the Python way, every frame), or None when it can."""
        if not isinstance(link, UdpLink) or link.platform is not SYSTEM:
            return "not a UDP link on the system's sockets"
        if link.sock.family != socket.AF_INET:
            return "IPv6 link"
        if id(link) in router._admissions:
            return "signed GCS link"
        return None

    @staticmethod
    def down_table(router: "Router") -> bytes:
        """65536 records of (known, crc_extra, action, target_system offset + 1) for GCS frames: _dataplane.c."""
        table = bytearray(65536 * 4)
        hooked = router._hooks_down
        for msgid, info in MESSAGES.items():
            if msgid > 0xFFFF:
                continue
            action = HOOKS if msgid in hooked else FORWARD
            table[4 * msgid:4 * msgid + 4] = bytes((1, info.crc_extra, action, info.target_system_ofs + 1))
        return bytes(table)

    def _set_down(self) -> None:
        r = self.router
        self.plane.set_header(FrameHeader, r._guard_failed, r._guard_rewrote)
        self.plane.set_down(self.down_table(r), r._hooks_down, r._run_hooks, r._route_down,
                            r._record_down if r._sinks else None, r)

    @staticmethod
    def unsupported(router: "Router") -> str | None:
        """Why the compiled plane cannot serve this router's vehicle link with the Python path's results,
        or None when it can."""
        links = router.links
        if not all(isinstance(link, UdpLink) for link in links):
            return "a link is not UDP"
        if any(link.platform is not SYSTEM for link in links):
            return "links on a simulated platform"
        if router.vehicle.sock.family != socket.AF_INET:     # type: ignore[attr-defined]
            return "IPv6 vehicle link"      # its address tuples (scope ids) are left to the Python path
        if id(router.vehicle) in router._admissions:
            return "signed vehicle link"
        if router.vehicle.rate_hz:
            return "rate-limited vehicle link"
        if len(router._latest) > 16 or len(links) > 63:
            return "too many slots or links"
        return None

    @staticmethod
    def table(router: "Router") -> bytes:
        """65536 records of (known, crc_extra, action, target_system offset + 1 or slot number): _dataplane.c."""
        table = bytearray(65536 * 4)
        slots = {msgid: i for i, msgid in enumerate(router._latest)}
        observed = router._hooks_up
        for msgid, info in MESSAGES.items():
            if msgid > 0xFFFF:
                continue
            if msgid in observed or (msgid in slots and info.target_system_ofs >= 0):
                action, extra = PYTHON, 0
            elif msgid in slots:
                action, extra = KEEP, slots[msgid]
            else:
                action, extra = FORWARD, info.target_system_ofs + 1
            table[4 * msgid:4 * msgid + 4] = bytes((1, info.crc_extra, action, extra))
        return bytes(table)

    def _sync(self) -> None:
        """Hand the plane the links' current peers, and the table, when they changed."""
        router = self.router
        if router.hooks_version != self._hooks_version:
            self._hooks_version = router.hooks_version
            self.plane.set_table(self.table(router))
            self._set_down()
            self._versions = None
        v = self.vehicle
        gcs = router.gcs_links
        versions = (v.peers_version, router.timers_version, *(g.peers_version for g in gcs))
        if versions == self._versions:
            return
        if self._versions is not None and self._gcs_mask:
            self._set_gcs()              # (Link.set_peer_limits bumps peers_version: the rate may have changed)
        self._versions = versions
        family = v.sock.family
        peers = v.peers
        sysids = bytearray(32)
        addr = None
        if len(peers) == 1:
            for s in peers[0].sysids:
                sysids[s >> 3] |= 1 << (s & 7)
            addr = _address(family, peers[0].address)
        self.plane.set_vehicle_peer(addr, v._fixed is not None and v.gate is None, bytes(sysids))
        self.plane.set_dests([(g.fileno(), g.counters, [_address(g.sock.family, p.address) for p in g.peers],  # type: ignore[attr-defined]
                               [_sysid_bits(p.sysids) for p in g.peers], _sysid_bits(g.sysids), g.peers)
                              for g in gcs])
        if self._gcs_mask:
            self.plane.set_vehicle_dest((v.fileno(), v.counters, [_address(family, p.address) for p in peers],
                                         [_sysid_bits(p.sysids) for p in peers], _sysid_bits(v.sysids)))
            self.plane.set_watch([(router, "hooks_version", router.hooks_version),
                                  (router, "timers_version", router.timers_version),
                                  (v, "peers_version", v.peers_version),
                                  *((g, "peers_version", g.peers_version) for g in gcs)])

    def run(self, timeout: float, on_due: Callable[[], float | None] | None = None) -> list[Callable[[], None]]:
        """Wait up to `timeout` s serving the vehicle's pass-through datagrams; return the pumps the router's
        turn must serve (links ready, the vehicle link when it has datagrams handed over, the wake-up pipe).

        on_due(): called where the time is up with nothing for the router's turn but its timers (no link ready,
        nothing handed over or kept), after what the run served so far is in the links' state as at its end:
        the wait to go on with (s; `Router._wait_s`), or None to end the run there (`Router.run`'s `_on_due`)."""
        self._sync()
        v = self.vehicle
        router = self.router
        backlogged = router._backlogged
        serve = not v._pending and id(v) not in backlogged
        if v._pending:
            timeout = 0.0                # datagrams handed over and not yet read: the vehicle's pump runs now
        gserve = self._gcs_mask
        if gserve:
            for k, g in enumerate(router.gcs_links):
                if g._pending or id(g) in backlogged:        # type: ignore[attr-defined]
                    gserve &= ~(1 << k)
                    timeout = 0.0
        due = self._due if on_due is self._due_of else self._make_due(on_due)
        ready, handed, served, arrival_t, drained_t, last, sink_errors, holding, gout = self.plane.run(
            timeout, self._extra, serve, v._wall_offset, v._drained_t, v.counters, gserve, due)
        self._absorb(served, arrival_t, drained_t, last, sink_errors, holding)
        pumps = self._pump_of_fd
        out = [pumps[fd] for fd in ready]
        if handed:
            v._pending.extend(handed)
        if v._pending:
            if self._vehicle_pump not in out:
                out.append(self._vehicle_pump)
        if gout is not None:
            gcs = router.gcs_links
            for k, g_handed, g_holding in gout:
                g = gcs[k]
                g.plane_holds = bool(g_holding)
                if g_handed:
                    g._pending.extend(g_handed)
        if gserve:
            for k, g in enumerate(router.gcs_links):
                if g._pending and self._gcs_pumps[k] not in out:     # type: ignore[attr-defined]
                    out.append(self._gcs_pumps[k])
        return out

    def _make_due(self, on_due: Callable[[], float | None] | None) -> Callable[[tuple[Any, ...]], Any] | None:
        """The plane's on_due for `run`'s (made once for the router's loop): what the run served so far absorbed,
        then on_due(); its wait with the vehicle link's wall offset now (a link tick follows the wall clock)."""
        due = None
        if on_due is not None:
            v = self.vehicle
            absorb = self._absorb

            def due(result: tuple[Any, ...]) -> tuple[float, float] | None:
                absorb(*result)
                timeout = on_due()
                return None if timeout is None else (timeout, v._wall_offset)
        self._due_of, self._due = on_due, due
        return due

    def _absorb(self, served: int, arrival_t: float, drained_t: float, last: float | None, sink_errors: int,
                holding: bool) -> None:
        """What the plane served (since the run began, or since its last on_due), into the vehicle link's state
        and the router's counters, as the Python path keeps them."""
        v = self.vehicle
        v.plane_holds = holding
        if sink_errors:
            router = self.router
            router.link_errors += sink_errors
            router._err_log("router: a sink or a hook raised on frames the compiled plane served")
        v._drained_t = drained_t
        if served:
            self.served += served
            v.arrival_t = arrival_t
            v._splitter.frames += served
            peer = v._peer_list[0]
            if last is not None:                  # the plane gives the time of the last datagram it served
                peer.last_rx = last
            v.current_peer = peer

    def quiet(self) -> bool:
        """Whether the next run would wait as this one did: no link with datagrams handed over or a backlog, the
        tables and peers it was given unchanged (`_sync` would do nothing)."""
        router = self.router
        v = self.vehicle
        if v._pending or router._backlogged or router.hooks_version != self._hooks_version:
            return False
        versions = (v.peers_version, router.timers_version, *(g.peers_version for g in router.gcs_links))
        if versions != self._versions:
            return False
        return not any(getattr(g, "_pending", None) for g in router.gcs_links)

    def release(self) -> None:
        """The router's loop stops running the plane: the datagrams it kept from a read go to the vehicle
        link's Python path (`UdpLink.read_raw` reads them before its socket)."""
        handed = self.plane.release()
        if handed:
            self.vehicle._pending.extend(handed)
        self.vehicle.plane_holds = False
        gcs = self.router.gcs_links
        for k, g_handed in self.plane.release_gcs():
            gcs[k]._pending.extend(g_handed)
        for g in gcs:
            if isinstance(g, UdpLink):
                g.plane_holds = False
