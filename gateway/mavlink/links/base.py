"""The base of every link: the platform (sockets and clocks), the URL spec, counters, peers, the vehicle
gate and identity-claim protocols, and `Link` with the peer bookkeeping every kind shares (see the package
docstring, gateway.mavlink.links)."""

from __future__ import annotations

import logging
import math
import socket
import sys
import time
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Callable, Generator, Protocol

from gateway.mavlink.frames import FrameHeader, MsgInfo, parse_header
from gateway.mavlink.links.kernel_time import kernel_stamps_arrivals

if TYPE_CHECKING:
    from gateway.mavlink.links.stream import Conn

log = logging.getLogger("gateway.mavlink.links")

SOCKET_BUFFER_BYTES = 4 * 1024 * 1024
READ_BATCH = 64            # datagrams / reads per read_raw() call, so one busy link cannot starve others
DEFAULT_PEER_IDLE_S = 10.0  # a udpin peer silent this long is forgotten (GCSs send a HEARTBEAT every second)
DEFAULT_MAX_PEERS = 16      # peers per multi-peer link; a new one beyond this replaces the longest idle

RawFrame = tuple[bytes, int, int, "MsgInfo | None"]
"""(frame, msgid, sysid, MsgInfo or None: a msgid the dialect does not know, not CRC-checked)."""
RawBatch = tuple["Peer", list[RawFrame]]
"""(peer the data came from, [RawFrame]): what read_raw() yields."""


@dataclass(frozen=True)
class Platform:
    """What a link needs from the machine. socket(family, type): a datagram socket object with the
    methods of `socket.socket` that UdpLink uses (bind, sendto, recvfrom, recvmsg, setsockopt, getsockname,
    setblocking, fileno, close, family). monotonic / wall: seconds (time.monotonic, time.time).
    stamps_arrivals(): whether datagrams are stamped with their arrival time (SO_TIMESTAMPNS), asked
    after the socket enabled the option (`kernel_stamps_arrivals` for the operating system)."""

    socket: Callable[[int, int], Any]
    monotonic: Callable[[], float]
    wall: Callable[[], float]
    stamps_arrivals: Callable[[], bool]

    def wall_offset(self, tries: int = 5) -> float:
        """wall() - monotonic() (s), from the tightest of a few bracketed readings: a reading interrupted
        by the scheduler would put every kernel timestamp off by the interruption."""
        best = (math.inf, 0.0)
        for _ in range(tries):
            a = self.monotonic()
            wall = self.wall()
            b = self.monotonic()
            best = min(best, (b - a, wall - (a + b) / 2))
        return best[1]


class LinkError(Exception):
    """A link cannot be made: bad URL, port in use, missing device. str(e) is one clear line."""


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """A parsed link URL. kind: 'udpin' | 'udpout' | 'tcp' | 'tcpin' | 'serial'."""

    kind: str
    url: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    flow_control: bool = False     # serial: RTS/CTS



@dataclass(slots=True)
class LinkCounters:
    """Per-link counters. frames_out/bytes_out count every copy written (one per peer)."""

    frames_in: int = 0
    frames_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    malformed: int = 0       # malformed stretches (bad CRC, truncated, garbage), see FrameSplitter
    dropped: int = 0         # frames not written: send failed, EAGAIN, queue full, no peer/connection
    no_peer: int = 0         # of those, frames sent while the link had no peer (e.g. no GCS connected yet)
    unknown_msgid: int = 0   # frames forwarded without CRC check (msgid not in the dialect)
    foreign: int = 0         # vehicle link: frames read from a peer that is not the vehicle peer (dropped)
    claims: int = 0          # GCS links: frames claiming the vehicle's or the gateway's identity (dropped)
    rate_limited: int = 0    # frames dropped by their peer's rate limit
    peers_expired: int = 0   # UDP peers forgotten after peer_idle_s without a datagram
    peers_evicted: int = 0   # peers dropped to make room for a new one (max_peers)
    full_turns: int = 0      # router loop turns in which the link used its whole frame budget (the rest waited)
    clock_steps: int = 0     # stamped UDP links: wall-clock steps seen in kernel receive times (offset retaken)
    unstamped: int = 0       # stamped UDP links: datagrams the kernel gave no receive time (read time used)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __getitem__(self, key: str) -> int:
        value: int = getattr(self, key)
        return value


class Peer:
    """One remote end of a link: a UDP address or a stream connection, with the system ids seen.

    created_t / last_rx: monotonic s (the link platform's) of its first and its last datagram (read); a peer whose
    last_rx is still its created_t has sent one read only (the first to go when the link is full).
    tokens / token_t: its rate-limit bucket (frames) and when it was last refilled (links with a rate).
    """

    __slots__ = ("link", "address", "sysids", "conn", "created_t", "last_rx", "tokens", "token_t")

    def __init__(self, link: "Link", address: object, conn: "Conn | None" = None, now: float | None = None) -> None:
        self.link = link
        self.address = address
        self.sysids: set[int] = set()
        self.conn = conn
        t = link.platform.monotonic() if now is None else now
        self.created_t = self.last_rx = self.token_t = t
        self.tokens = link.rate_burst

    def __repr__(self) -> str:
        return f"Peer({self.link.name}, {self.address})"


class VehicleGate(Protocol):
    """Chooses the one peer of the vehicle link (gateway.mavlink.vehicle_peer.VehiclePeerGate)."""

    def admit(self, link: "Link", address: object, raws: list[RawFrame], now: float, current: Peer | None,
              locked: bool) -> bool:
        """Frames `raws` came from `address`, which is not the vehicle peer `current`: True makes it the
        vehicle peer; False drops them (the gate counts and reports them). `locked`: the link's vehicle peer
        is fixed (a configured address, udpout): never True."""


class IdentityClaims(Protocol):
    """Identities a GCS link's peers may not use (gateway.mavlink.vehicle_peer.VehiclePeerGate)."""

    def is_claim(self, sysid: int, frame: bytes) -> bool:
        """True if a GCS frame from system `sysid` claims the vehicle's or the gateway's identity."""

    def on_claim(self, link: "Link", peer: Peer, sysid: int, now: float) -> None:
        """A claim from `peer` was dropped (counted by the link): report it."""


SYSTEM = Platform(socket.socket, time.monotonic, time.time, kernel_stamps_arrivals)
"""The operating system: real sockets and clocks."""


def resolve(host: str, port: int, socktype: int, spec: LinkSpec) -> tuple[int, Any]:
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socktype)
    except socket.gaierror as e:
        raise LinkError(f"{spec.url}: cannot resolve host {host!r}: {e.strerror}") from None
    family, _, _, _, addr = infos[0]
    return family, addr


# Linux's SO_RCVBUFFORCE (asm-generic/socket.h; the socket module does not name it): beyond rmem_max, with
# CAP_NET_ADMIN. None elsewhere.
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33) if sys.platform.startswith("linux") else None


def set_buffers(sock: socket.socket) -> int:
    """Ask for SOCKET_BUFFER_BYTES of receive and send buffer; return the receive buffer the kernel gave
    (getsockopt SO_RCVBUF, bytes; 0 where it cannot say).

    The kernel caps SO_RCVBUF at net.core.rmem_max (Linux's stock 212,992 bytes: a few ms of a 40k msg/s
    flood; docs/operator-guide.md says how to raise it), so on Linux SO_RCVBUFFORCE is tried first: it
    is not capped, and works where the process has CAP_NET_ADMIN (a service run as root); elsewhere it fails
    and SO_RCVBUF gets what rmem_max allows. Linux reports twice the size granted (its bookkeeping
    overhead), as it accounts it."""
    for opt in ((socket.SO_RCVBUF,) if _SO_RCVBUFFORCE is None else (_SO_RCVBUFFORCE, socket.SO_RCVBUF)):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
            break
        except OSError:
            pass     # no CAP_NET_ADMIN for the forced size; SO_RCVBUF is capped at rmem_max: what we got will do
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER_BYTES)
    except OSError:
        pass         # capped at net.core.wmem_max
    try:
        got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except (OSError, AttributeError):
        return 0
    return got if isinstance(got, int) else 0


class Link:
    """Base of all links. Subclasses implement fileno, read_raw, send and the peer bookkeeping."""

    multi_peer = False   # True for links that can have several peers (udpin, tcpin)

    def __init__(self, spec: LinkSpec, name: str, platform: Platform = SYSTEM) -> None:
        self.spec = spec
        self.name = name
        self.platform = platform
        self.counters = LinkCounters()
        self.sysids: set[int] = set()
        self._peer_list: list[Peer] = []
        self.peer_idle_s = DEFAULT_PEER_IDLE_S
        self.max_peers = DEFAULT_MAX_PEERS
        self.rate_hz = 0.0                            # frames/s per peer (token bucket); 0: no limit
        self.rate_burst = 0.0                         # frames a peer may send at once
        self.arrival_t = -math.inf                    # monotonic s the batch read_raw last yielded arrived
        self.current_peer: Peer | None = None         # the peer whose frames the router is routing now
        self.gate: VehicleGate | None = None          # the vehicle link: its one peer is chosen by the gate
        self.claims: IdentityClaims | None = None     # GCS links: identities their peers may not use
        self.peers_version = 0                        # bumped when the peers or their system ids change

    @property
    def bound_url(self) -> str:
        """The link's URL with the port it really listens on: a udpin or tcpin link asked for port 0 is
        bound by the operating system to a free one (the start banner says which)."""
        spec = self.spec
        if spec.kind in ("udpin", "tcpin") and spec.port == 0:
            return f"{spec.kind}:{spec.host}:{self.local_address[1]}"   # type: ignore[attr-defined]
        return spec.url

    # -- peer bookkeeping
    def set_peer_limits(self, idle_s: float = DEFAULT_PEER_IDLE_S, max_peers: int = DEFAULT_MAX_PEERS,
                        rate_hz: float = 0.0, burst: float = 0.0) -> None:
        """udpin peers are forgotten after `idle_s` s without a datagram; at most `max_peers` peers (udpin
        clients, tcpin connections; the longest idle one-read peer goes first, then the longest idle); each
        peer may send `rate_hz` frames/s with bursts of `burst` frames (token bucket; 0: no limit), frames
        beyond are dropped and counted (rate_limited). Raises ValueError for a bad value."""
        if not idle_s > 0 or not max_peers >= 1 or not rate_hz >= 0 or (rate_hz > 0 and not burst >= 1):
            raise ValueError(f"bad peer limits: idle {idle_s}, max {max_peers}, rate {rate_hz}, burst {burst}")
        self.peer_idle_s = float(idle_s)
        self.max_peers = int(max_peers)
        self.rate_hz = float(rate_hz)
        self.rate_burst = float(burst) if rate_hz > 0 else 0.0
        for p in self._all_peers():
            p.tokens = self.rate_burst
        self.peers_version += 1          # (the compiled data plane keeps the limits too)

    def _all_peers(self) -> list[Peer]:
        """Every peer the link holds, also those it does not send to (a vehicle link's other connections)."""
        return list(self._peer_list)

    def forget_sysid(self, sysid: int) -> None:
        """Forget that any peer showed `sysid` (it became the vehicle's: a GCS frame from it is a claim)."""
        for p in self._all_peers():
            p.sysids.discard(sysid)
        self.sysids.discard(sysid)
        self.peers_version += 1

    def _rebuild_sysids(self) -> None:
        self.peers_version += 1
        self.sysids.clear()
        for p in self._peer_list:
            self.sysids.update(p.sysids)

    @staticmethod
    def _eviction_victim(candidates: list[Peer]) -> Peer:
        """The peer to drop for a new one: one that sent a single read first, then the longest idle."""
        return min(candidates, key=lambda p: (p.last_rx > p.created_t, p.last_rx))

    def _screen(self, peer: Peer, raws: list[RawFrame], now: float) -> list[RawFrame]:
        """The slow path for frames of a system id `peer` has not shown (or of an unknown msgid): drop the
        claims of a protected identity (GCS links), note the others' system ids (CRC-checked frames only).
        Returns the frames to route."""
        claims = self.claims
        seen = peer.sysids
        keep: list[RawFrame] = []
        for fr in raws:
            sysid = fr[2]
            if sysid not in seen:
                if claims is not None and claims.is_claim(sysid, fr[0]):
                    self.counters.claims += 1
                    claims.on_claim(self, peer, sysid, now)
                    continue
                if fr[3] is not None:
                    seen.add(sysid)
                    self.sysids.add(sysid)
                    self.peers_version += 1
            keep.append(fr)
        return keep

    def _over_rate(self, peer: Peer, n: int, now: float) -> bool:
        """Take `n` frames from `peer`'s token bucket; True (and counted) if it has not got them."""
        t = peer.tokens + (now - peer.token_t) * self.rate_hz
        if t > self.rate_burst:
            t = self.rate_burst
        peer.token_t = now
        if t < n:
            peer.tokens = t
            self.counters.rate_limited += n
            return True
        peer.tokens = t - n
        return False

    @property
    def peers(self) -> list[Peer]:
        """Current peers (a copy)."""
        return list(self._peer_list)

    @property
    def peer_count(self) -> int:
        """Number of current peers."""
        return len(self._peer_list)

    def fileno(self) -> int:
        raise NotImplementedError

    def read_raw(self) -> Generator[RawBatch, None, None]:
        """Drain available input, yielding (peer, [(frame, msgid, sysid, MsgInfo|None)]) per read.

        A generator, so that the router forwards each datagram before reading the next. Never blocks.
        """
        raise NotImplementedError

    def stamp_arrivals(self) -> bool:
        """Take `arrival_t` from the kernel's receive time where the link can; False: the read time is used."""
        return False

    def read(self) -> list[tuple[FrameHeader, bytes]]:
        """Drain available input as (header, frame) pairs. Never blocks."""
        return [(parse_header(f), f) for _peer, raws in self.read_raw() for f, _m, _s, _i in raws]

    def send(self, frame: bytes) -> None:
        """Send `frame` to every peer (dropped and counted when there is none)."""
        raise NotImplementedError

    def send_except(self, frame: bytes, exclude: Peer) -> None:
        """Send `frame` to every peer but `exclude`."""
        for p in self._peer_list:
            if p is not exclude:
                self._send_peer(frame, p)

    def send_to_system(self, frame: bytes, sysid: int, exclude: Peer | None = None) -> bool:
        """Send `frame` to the peers that have shown system `sysid`; return whether there was one."""
        sent = False
        for p in self._peer_list:
            if sysid in p.sysids and p is not exclude:
                self._send_peer(frame, p)
                sent = True
        return sent

    def _send_peer(self, frame: bytes, peer: Peer) -> None:
        raise NotImplementedError

    def tick(self, now: float) -> None:
        """Periodic housekeeping (reconnects); `now` is the platform's monotonic time."""

    def close(self) -> None:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

