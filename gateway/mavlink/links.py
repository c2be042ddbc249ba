"""MAVLink links: UDP (in/out), TCP (client/server) and serial, non-blocking, with per-link counters.

URLs as MAVProxy and pymavlink write them (see parse_url); open one with ``open_link(url, name)``.

A link has *peers*: the remote ends it talks to. ``udpin`` remembers every address a valid frame came
from, ``tcpin`` has one peer per accepted client, ``udpout``/``tcp``/serial have exactly one. Each peer
records the system ids it has sent (CRC-checked frames only), which the router uses for targeted
frames; ``Link.sysids`` is the union over the link's peers.

Peer bookkeeping (``set_peer_limits``): a ``udpin`` peer that sends nothing for ``peer_idle_s`` (default
10 s; a GCS HEARTBEAT every second keeps it) is forgotten at the next ``tick``; a multi-peer link holds at
most ``max_peers`` (default 16): a new one replaces a peer that sent a single read, the longest idle of
those first, else the longest idle peer; each peer may have a token-bucket rate limit (frames/s and
burst, off by default). The vehicle link has a ``gate`` (gateway.mavlink.vehicle_peer): it holds and
sends to exactly one peer, the vehicle, and what other sources send is handed to the gate and dropped.
GCS links may have ``claims``: frames from a system id the peer has not shown yet are checked, and those
claiming a protected identity (the vehicle's) are dropped. Every drop is counted in ``LinkCounters``.

Links take their sockets and clocks from a `Platform` (default `SYSTEM`: the operating system's sockets,
time.monotonic() and time.time(), kernel receive times where Linux gives them). UDP links also run on
another platform (the lockstep harness, altguard_tools.lockstep: in-memory datagrams on a virtual clock);
that is the one seam, so their logic is the same bytes either way.

Every link presents one file descriptor (``fileno()``) to the router's selector: the socket itself
for UDP, an internal epoll set (listening socket, clients, pending connect, pending output) for TCP
and serial. When it is readable the router iterates ``read_raw()``, which drains the link (up to a
batch limit) and yields the frames of each read as soon as it is read. ``tick(now)`` does the slow work (reconnects) and is called by
the router about ten times a second.

Sending never blocks: UDP datagrams that the kernel refuses (EAGAIN, no route) are counted as
``dropped``; stream links queue up to 1 MiB of output and drop whole frames beyond that, or while
disconnected. Linux only (epoll). Serial links are in ``gateway.mavlink.serial_link`` (pyserial).
"""

from __future__ import annotations

import errno
import logging
import math
import os
import re
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, fields
from typing import Any, Callable, Iterator, Protocol

from gateway.mavlink.frames import FrameHeader, FrameSplitter, MsgInfo, parse_header

log = logging.getLogger("gateway.mavlink.links")

SOCKET_BUFFER_BYTES = 4 * 1024 * 1024
STREAM_TX_LIMIT_BYTES = 1024 * 1024
READ_BATCH = 64            # datagrams / reads per read_raw() call, so one busy link cannot starve others
RECONNECT_MIN_S = 0.25
RECONNECT_MAX_S = 5.0
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # Linux's value; Python does not export it
_TIMESPEC = struct.Struct("@qq")                           # struct timespec: tv_sec, tv_nsec
_TIMESTAMP_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)
_CLOCK_STEP_S = 0.002   # a kernel timestamp this far outside its possible window: the wall clock was stepped
_PROBE_GAP_S = 0.002    # kernel_stamps_arrivals: the time between its two datagrams
DEFAULT_PEER_IDLE_S = 10.0  # a udpin peer silent this long is forgotten (GCSs send a HEARTBEAT every second)
DEFAULT_MAX_PEERS = 16      # peers per multi-peer link; a new one beyond this replaces the longest idle

RawBatch = tuple["Peer", list[tuple[bytes, int, int, "MsgInfo | None"]]]
"""(peer the data came from, [(frame, msgid, sysid, MsgInfo or None)]): what read_raw() yields."""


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


_URL_FORMS = ("udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:BCAST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or "
              "DEVICE[,BAUD][,rtscts] / DEVICE:BAUD")
_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "udpbcast": "udpout", "tcp": "tcp",
            "tcpin": "tcpin"}


def parse_url(url: str) -> LinkSpec:
    """Parse a link URL. Raises LinkError with the reason.

    ``udpin:HOST:PORT`` listen (``udp:`` is an alias, as in pymavlink); ``udpout:HOST:PORT`` send to
    HOST:PORT and receive its replies (``udpbcast:`` is the same toward a broadcast address, as MAVProxy
    users write it); ``tcp:HOST:PORT`` connect (and reconnect); ``tcpin:HOST:PORT`` listen for TCP
    clients; a path is a serial device (``gateway.mavlink.serial_link.parse_serial``). ``scheme://`` is
    accepted too. PORT 0 (an ephemeral port) is allowed for the listening kinds.
    """
    text = url.strip()
    m = re.fullmatch(r"([A-Za-z]+):(?://)?(.*)", text)
    if m and m.group(1).lower() in _SCHEMES:
        kind = _SCHEMES[m.group(1).lower()]
        rest = m.group(2)
        host, sep, port_text = rest.rpartition(":")
        host = host.strip("[]")
        if not sep or not host or not port_text.isdigit():
            raise LinkError(f"bad link URL {url!r}: expected {kind}:HOST:PORT")
        port = int(port_text)
        if not (0 <= port <= 65535) or (port == 0 and kind in ("udpout", "tcp")):
            raise LinkError(f"bad link URL {url!r}: port {port} out of range")
        return LinkSpec(kind=kind, url=text, host=host, port=port)
    if text.startswith("/"):
        from gateway.mavlink.serial_link import parse_serial
        return parse_serial(text)
    raise LinkError(f"bad link URL {url!r}: expected {_URL_FORMS}")


def open_link(url: str | LinkSpec, name: str | None = None, platform: Platform | None = None) -> "Link":
    """Create and open the link for a URL or spec (sockets bound, device opened). Raises LinkError. A
    platform other than SYSTEM (the default) has UDP links only."""
    platform = SYSTEM if platform is None else platform
    spec = url if isinstance(url, LinkSpec) else parse_url(url)
    name = name or spec.url
    if spec.kind in ("udpin", "udpout"):
        return UdpLink(spec, name, platform)
    if platform is not SYSTEM:
        raise LinkError(f"{spec.url}: only UDP links run on this platform")
    if spec.kind == "tcp":
        return TcpClientLink(spec, name)
    if spec.kind == "tcpin":
        return TcpServerLink(spec, name)
    from gateway.mavlink.serial_link import SerialLink
    return SerialLink(spec, name)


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
        return getattr(self, key)


class Peer:
    """One remote end of a link: a UDP address or a stream connection, with the system ids seen.

    created_t / last_rx: monotonic s (the link platform's) of its first and its last datagram (read); a peer whose
    last_rx is still its created_t has sent one read only (the first to go when the link is full).
    tokens / token_t: its rate-limit bucket (frames) and when it was last refilled (links with a rate).
    """

    __slots__ = ("link", "address", "sysids", "conn", "created_t", "last_rx", "tokens", "token_t")

    def __init__(self, link: "Link", address: object, conn: "_Conn | None" = None, now: float | None = None) -> None:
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

    def admit(self, link: "Link", address: object, raws: list, now: float, current: Peer | None,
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


def kernel_stamps_arrivals(timeout_s: float = 1.0) -> bool:
    """Whether the kernel stamps a datagram when it arrives (SO_TIMESTAMPNS), tried on a loopback socket.

    Linux turns receive timestamps on for the whole system only some time after the first socket asks
    for them (and off again some time after the last one stops: ask on the socket that needs them before
    probing); until then, and on kernels that never do, a datagram is stamped when it is read, which
    would make a backlog look fresh. Waits (up to `timeout_s`) until two datagrams sent `_PROBE_GAP_S`
    apart and read back to back are stamped that far apart (differences only: any wall-clock step cancels)."""
    try:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    except OSError:
        return False
    try:
        probe.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        probe.bind(("127.0.0.1", 0))
        probe.settimeout(timeout_s)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            probe.sendto(b"a", probe.getsockname())
            time.sleep(_PROBE_GAP_S)
            probe.sendto(b"b", probe.getsockname())
            first = _stamp_of(probe.recvmsg(16, _TIMESTAMP_SPACE)[1])
            second = _stamp_of(probe.recvmsg(16, _TIMESTAMP_SPACE)[1])
            if first is not None and second is not None and second - first >= _PROBE_GAP_S / 2:
                return True
    except OSError:
        return False
    finally:
        probe.close()
    return False


SYSTEM = Platform(socket.socket, time.monotonic, time.time, kernel_stamps_arrivals)
"""The operating system: real sockets and clocks."""


def _stamp_of(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """The SO_TIMESTAMPNS receive time (s, CLOCK_REALTIME) in a recvmsg's ancillary data, else None."""
    for level, kind, raw in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(raw) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(raw)
            return sec + nsec * 1e-9
    return None


def _resolve(host: str, port: int, socktype: int, spec: LinkSpec) -> tuple[int, tuple]:
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socktype)
    except socket.gaierror as e:
        raise LinkError(f"{spec.url}: cannot resolve host {host!r}: {e.strerror}") from None
    family, _, _, _, addr = infos[0]
    return family, addr


def _set_buffers(sock: socket.socket) -> None:
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
        except OSError:
            pass     # the kernel caps it at net.core.{r,w}mem_max; whatever we got will do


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

    def _all_peers(self) -> list[Peer]:
        """Every peer the link holds, also those it does not send to (a vehicle link's other connections)."""
        return list(self._peer_list)

    def forget_sysid(self, sysid: int) -> None:
        """Forget that any peer showed `sysid` (it became the vehicle's: a GCS frame from it is a claim)."""
        for p in self._all_peers():
            p.sysids.discard(sysid)
        self.sysids.discard(sysid)

    def _rebuild_sysids(self) -> None:
        self.sysids.clear()
        for p in self._peer_list:
            self.sysids.update(p.sysids)

    @staticmethod
    def _eviction_victim(candidates: list[Peer]) -> Peer:
        """The peer to drop for a new one: one that sent a single read first, then the longest idle."""
        return min(candidates, key=lambda p: (p.last_rx > p.created_t, p.last_rx))

    def _screen(self, peer: Peer, raws: list, now: float) -> list:
        """The slow path for frames of a system id `peer` has not shown (or of an unknown msgid): drop the
        claims of a protected identity (GCS links), note the others' system ids (CRC-checked frames only).
        Returns the frames to route."""
        claims = self.claims
        seen = peer.sysids
        keep = []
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

    def read_raw(self) -> Iterator[RawBatch]:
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


# ------------------------------------------------------------------------------------------------ UDP
class UdpLink(Link):
    """udpin (listen, answer every peer seen) or udpout (send to one address, read its replies)."""

    def __init__(self, spec: LinkSpec, name: str, platform: Platform = SYSTEM) -> None:
        super().__init__(spec, name, platform)
        family, addr = _resolve(spec.host, spec.port, socket.SOCK_DGRAM, spec)
        sock = platform.socket(family, socket.SOCK_DGRAM)
        try:
            _set_buffers(sock)
            if spec.kind == "udpin":
                sock.bind(addr)
            else:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
                sock.bind(("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0))
        except OSError as e:
            sock.close()
            what = "cannot listen" if spec.kind == "udpin" else "cannot open socket"
            raise LinkError(f"{spec.url}: {what}: {e.strerror or e}") from None
        sock.setblocking(False)
        self.sock = sock
        self._recv = sock.recvfrom
        self._read_t = -math.inf                      # monotonic s of the current read_raw call
        self._stamped = False                         # arrival_t from the kernel's receive time
        self._wall_offset = 0.0                       # platform wall - monotonic, s (stamped arrivals)
        self._drained_t = -math.inf                   # monotonic s: start of the last read that emptied the socket
        self._splitter = FrameSplitter(stream=False)
        self._peers: dict[object, Peer] = {}
        self._fixed: Peer | None = None
        if spec.kind == "udpin":
            self.multi_peer = True
        else:
            self._fixed = Peer(self, addr)
            self._peer_list.append(self._fixed)

    @property
    def local_address(self) -> tuple:
        """The bound (host, port) of the socket (useful with port 0)."""
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def stamp_arrivals(self) -> bool:
        """Take each datagram's arrival time from the kernel (SO_TIMESTAMPNS, Linux) instead of the read
        time, so that datagrams that waited in the socket's backlog are known for as old as they are.
        Return False where the OS does not offer it or stamps at read time (`kernel_stamps_arrivals`): the
        read time is used."""
        if not sys.platform.startswith("linux"):
            return False
        self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)   # first: it keeps them on past the probe
        if not self.platform.stamps_arrivals():
            self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 0)
            return False
        self._wall_offset = self.platform.wall_offset()
        self._drained_t = self.platform.monotonic()   # nothing in the socket arrived stamped before this
        self._stamped = True
        self._recv = self._recv_stamped
        return True

    def _recv_stamped(self, bufsize: int) -> tuple[bytes, object]:
        """recvfrom that also sets `arrival_t` from the kernel's receive time (CLOCK_REALTIME, mapped to the
        monotonic clock with the offset `tick` keeps).

        The datagram arrived after the last read that emptied the socket and before now: a mapped time
        outside that window means the wall clock was stepped (NTP at boot, a restored VM), so the offset is
        taken again (counted in `clock_steps`). The arrival is then kept between that read and the start of
        this one (one that came while this read goes on counts from its start: older, never newer, than
        it is). A datagram the kernel did not stamp gets the read time (counted in `unstamped`)."""
        data, ancillary, _flags, addr = self.sock.recvmsg(bufsize, _TIMESTAMP_SPACE)
        wall = _stamp_of(ancillary)
        if wall is not None:
            earliest, latest = self._drained_t, self._read_t
            t = wall - self._wall_offset
            stepped = t < earliest - _CLOCK_STEP_S or (t > latest + _CLOCK_STEP_S
                                                       and t > self.platform.monotonic() + _CLOCK_STEP_S)
            if stepped:
                self.counters.clock_steps += 1
                self._wall_offset = self.platform.wall_offset()
                t = wall - self._wall_offset
            self.arrival_t = min(max(t, earliest), latest)
            return data, addr
        self.counters.unstamped += 1
        self.arrival_t = self._read_t
        return data, addr

    def read_raw(self) -> Iterator[RawBatch]:
        sp = self._splitter
        peers = self._peers
        fixed = self._fixed
        strict = fixed is not None and self.gate is not None   # vehicle link: its one address only
        rate = self.rate_hz
        bad0 = sp.malformed
        unk0 = sp.unknown_msgid
        nbytes = nframes = 0
        now = self.arrival_t = self._read_t = self.platform.monotonic()   # the read time, before any backlog
        recv = self._recv
        try:
            for _ in range(READ_BATCH):
                try:
                    data, addr = recv(65536)
                except (BlockingIOError, InterruptedError):
                    self._drained_t = now
                    break
                except OSError:  # e.g. ICMP port unreachable reported on the socket: nothing to read
                    continue
                nbytes += len(data)
                raws = sp.feed_raw(data)
                if not raws:
                    continue
                nframes += len(raws)
                peer = fixed or peers.get(addr)
                if peer is None or (strict and addr != peer.address):
                    peer = self._new_source(addr, raws, now)
                    if peer is None:
                        continue
                peer.last_rx = now
                if rate and self._over_rate(peer, len(raws), now):
                    continue
                seen = peer.sysids
                for fr in raws:
                    if fr[2] not in seen:
                        raws = self._screen(peer, raws, now)
                        break
                if raws:
                    yield peer, raws
        finally:
            c = self.counters
            c.bytes_in += nbytes
            c.frames_in += nframes
            c.malformed += sp.malformed - bad0
            c.unknown_msgid += sp.unknown_msgid - unk0

    def _new_source(self, addr: object, raws: list, now: float) -> Peer | None:
        """Datagrams from an address that is not a peer: on the vehicle link the gate decides whether it
        becomes the one (vehicle) peer; elsewhere it becomes a peer, replacing one if the link is full."""
        gate = self.gate
        if gate is not None:
            current = self._peer_list[0] if self._peer_list else None
            if not gate.admit(self, addr, raws, now, current, self._fixed is not None):
                return None
            if current is not None:
                self._remove_peer(current)
            log.info("%s: vehicle peer %s%s", self.name, addr,
                     "" if current is None else f" (was {current.address})")
        elif len(self._peers) >= self.max_peers:
            self._remove_peer(self._eviction_victim(list(self._peers.values())))
            self.counters.peers_evicted += 1
        peer = self._peers[addr] = Peer(self, addr, now=now)
        self._peer_list.append(peer)
        log.info("%s: new peer %s", self.name, addr)
        return peer

    def _remove_peer(self, peer: Peer) -> None:
        self._peers.pop(peer.address, None)
        self._peer_list.remove(peer)
        self._rebuild_sysids()

    def set_fixed_peer(self, host: str, port: int) -> None:
        """udpin: HOST:PORT becomes the link's one peer for good (frames are sent to it at once; on the
        vehicle link, datagrams from any other address go to the gate, which drops them). Raises LinkError."""
        family = self.sock.family
        try:
            infos = socket.getaddrinfo(host, port, family, socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise LinkError(f"{self.spec.url}: cannot resolve peer {host!r}: {e.strerror}") from None
        addr = infos[0][4]
        self._peers.clear()
        self._peer_list.clear()
        self.sysids.clear()
        self._fixed = Peer(self, addr)
        self._peer_list.append(self._fixed)
        self.multi_peer = False

    def tick(self, now: float) -> None:
        """Follow the wall clock (stamped arrivals); forget udpin peers idle for more than peer_idle_s (never
        the vehicle link's one peer)."""
        if self._stamped:
            self._wall_offset = self.platform.wall_offset()
        if self._fixed is not None or self.gate is not None:
            return
        idle = self.peer_idle_s
        for p in [p for p in self._peer_list if now - p.last_rx > idle]:
            self._remove_peer(p)
            self.counters.peers_expired += 1
            log.info("%s: peer %s idle for %.0f s, forgotten", self.name, p.address, now - p.last_rx)

    def send(self, frame: bytes) -> None:
        plist = self._peer_list
        c = self.counters
        if not plist:
            c.dropped += 1
            c.no_peer += 1
            return
        sendto = self.sock.sendto
        for p in plist:
            try:
                sendto(frame, p.address)
            except OSError:  # EAGAIN (buffer full), unreachable, ...: a datagram link may lose frames
                c.dropped += 1
                continue
            c.frames_out += 1
            c.bytes_out += len(frame)

    def _send_peer(self, frame: bytes, peer: Peer) -> None:
        c = self.counters
        try:
            self.sock.sendto(frame, peer.address)
        except OSError:      # EAGAIN (buffer full), unreachable, ...: a datagram link may lose frames
            c.dropped += 1
            return
        c.frames_out += 1
        c.bytes_out += len(frame)

    def close(self) -> None:
        self.sock.close()


# --------------------------------------------------------------------------------------------- streams
class _Conn:
    """A non-blocking byte stream (TCP socket or tty fd) with its splitter and output queue."""

    __slots__ = ("fd", "closer", "splitter", "txbuf", "peer", "want_write")

    def __init__(self, fd: int, closer, peer: Peer) -> None:
        self.fd = fd
        self.closer = closer
        self.splitter = FrameSplitter(stream=True)
        self.txbuf = bytearray()
        self.peer = peer
        self.want_write = False


class _StreamLink(Link):
    """Common machinery of TCP and serial links: an internal epoll over connections."""

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        self._ep = select.epoll()
        self._conns: dict[int, _Conn] = {}

    def fileno(self) -> int:
        return self._ep.fileno()

    def _all_peers(self) -> list[Peer]:
        return [c.peer for c in self._conns.values()]

    # -- connections
    def _add_conn(self, fd: int, closer, address: object) -> _Conn:
        """A new connection. On a multi-peer link beyond max_peers the longest idle one is closed first; on
        the vehicle link a tcpin client is not sent to before the gate made it the vehicle peer."""
        if self.multi_peer and len(self._conns) >= self.max_peers:
            victim = self._eviction_victim(self._all_peers())
            self.counters.peers_evicted += 1
            assert victim.conn is not None
            self._drop_conn(victim.conn, f"more than {self.max_peers} peers")
        peer = Peer(self, address)
        conn = _Conn(fd, closer, peer)
        peer.conn = conn
        self._conns[fd] = conn
        if self.gate is None or not self.multi_peer:
            self._peer_list.append(peer)
        self._ep.register(fd, select.EPOLLIN)
        return conn

    def _drop_conn(self, conn: _Conn, reason: str) -> None:
        if self._conns.pop(conn.fd, None) is None:
            return
        log.info("%s: %s closed (%s)", self.name, conn.peer.address, reason)
        try:
            self._ep.unregister(conn.fd)
        except (OSError, ValueError):
            pass
        if conn.peer in self._peer_list:
            self._peer_list.remove(conn.peer)
            self._rebuild_sysids()
        if conn.txbuf:
            self.counters.dropped += 1
        conn.closer()
        self._on_closed(conn)

    def _on_closed(self, conn: _Conn) -> None:
        """Hook for subclasses (schedule a reconnect)."""

    def _admit(self, peer: Peer, raws: list, now: float) -> bool:
        """Vehicle link, tcpin: a client that is not the vehicle peer; the gate may make it the one."""
        assert self.gate is not None
        current = self._peer_list[0] if self._peer_list else None
        if not self.gate.admit(self, peer.address, raws, now, current, False):
            return False
        self._peer_list[:] = [peer]
        self._rebuild_sysids()
        log.info("%s: vehicle peer %s%s", self.name, peer.address,
                 "" if current is None else f" (was {current.address})")
        return True

    def _on_event(self, fd: int, events: int, out: list[RawBatch]) -> None:
        conn = self._conns.get(fd)
        if conn is None:
            return
        if events & select.EPOLLOUT:
            self._flush(conn)
        if events & (select.EPOLLIN | select.EPOLLHUP | select.EPOLLERR):
            self._read_conn(conn, out, hangup=bool(events & (select.EPOLLHUP | select.EPOLLERR)))

    def read_raw(self) -> Iterator[RawBatch]:
        out: list[RawBatch] = []
        for fd, events in self._ep.poll(0):
            self.arrival_t = self.platform.monotonic()         # the read time, before the reads are processed
            self._on_event(fd, events, out)
            yield from out
            out.clear()

    empty_read_is_eof = True   # sockets: b"" is the end; ttys (VMIN=0) return b"" when idle

    def _read_conn(self, conn: _Conn, out: list[RawBatch], hangup: bool = False) -> None:
        c = self.counters
        sp = conn.splitter
        bad0 = sp.malformed
        unk0 = sp.unknown_msgid
        reason = None
        peer = conn.peer
        now = self.platform.monotonic()
        for _ in range(READ_BATCH):
            try:
                data = os.read(conn.fd, 65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                reason = e.strerror or str(e)
                break
            if not data:
                if self.empty_read_is_eof or hangup:
                    reason = "end of stream"
                break
            c.bytes_in += len(data)
            raws = sp.feed_raw(data)
            if not raws:
                continue
            c.frames_in += len(raws)
            peer.last_rx = now
            if self.gate is not None and peer not in self._peer_list and not self._admit(peer, raws, now):
                continue
            if self.rate_hz and self._over_rate(peer, len(raws), now):
                continue
            raws = self._screen(peer, raws, now)
            if raws:
                out.append((peer, raws))
        c.malformed += sp.malformed - bad0
        c.unknown_msgid += sp.unknown_msgid - unk0
        if reason is not None:
            self._drop_conn(conn, reason)

    # -- output
    def send(self, frame: bytes) -> None:
        plist = self._peer_list
        if not plist:
            self.counters.dropped += 1
            self.counters.no_peer += 1
            return
        for p in plist:
            self._send_peer(frame, p)

    def _send_peer(self, frame: bytes, peer: Peer) -> None:
        conn = peer.conn
        c = self.counters
        if conn is None or conn.fd not in self._conns:
            c.dropped += 1
            return
        if conn.txbuf:
            if len(conn.txbuf) + len(frame) > STREAM_TX_LIMIT_BYTES:
                c.dropped += 1
                return
            conn.txbuf += frame
        else:
            try:
                n = os.write(conn.fd, frame)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as e:
                c.dropped += 1
                self._drop_conn(conn, e.strerror or str(e))
                return
            if n < len(frame):
                conn.txbuf += frame[n:]
        c.frames_out += 1
        c.bytes_out += len(frame)
        if conn.txbuf and not conn.want_write:
            conn.want_write = True
            self._ep.modify(conn.fd, select.EPOLLIN | select.EPOLLOUT)

    def _flush(self, conn: _Conn) -> None:
        if conn.txbuf:
            try:
                n = os.write(conn.fd, conn.txbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self._drop_conn(conn, e.strerror or str(e))
                return
            del conn.txbuf[:n]
        if not conn.txbuf and conn.want_write:
            conn.want_write = False
            self._ep.modify(conn.fd, select.EPOLLIN)

    def close(self) -> None:
        for conn in list(self._conns.values()):
            self._drop_conn(conn, "link closed")
        self._ep.close()


def _tcp_tune(sock: socket.socket) -> None:
    sock.setblocking(False)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    _set_buffers(sock)


class TcpServerLink(_StreamLink):
    """tcpin:HOST:PORT: listens, accepts any number of clients; each client is a peer."""

    multi_peer = True

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        family, addr = _resolve(spec.host, spec.port, socket.SOCK_STREAM, spec)
        lsock = socket.socket(family, socket.SOCK_STREAM)
        try:
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lsock.bind(addr)
            lsock.listen(16)
        except OSError as e:
            lsock.close()
            self._ep.close()
            raise LinkError(f"{spec.url}: cannot listen: {e.strerror or e}") from None
        lsock.setblocking(False)
        self.listen_sock = lsock
        self._ep.register(lsock.fileno(), select.EPOLLIN)

    @property
    def local_address(self) -> tuple:
        return self.listen_sock.getsockname()

    def _on_event(self, fd: int, events: int, out: list[RawBatch]) -> None:
        if fd == self.listen_sock.fileno():
            self._accept()
        else:
            super()._on_event(fd, events, out)

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self.listen_sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                log.warning("%s: accept failed: %s", self.name, e)
                return
            _tcp_tune(sock)
            self._add_conn(sock.fileno(), sock.close, addr)   # the bound close keeps the socket alive
            log.info("%s: client %s connected", self.name, addr)

    def close(self) -> None:
        super().close()
        self.listen_sock.close()


class TcpClientLink(_StreamLink):
    """tcp:HOST:PORT: connects, and reconnects with backoff (0.25 s doubling to 5 s) when it drops."""

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        self._family, self._addr = _resolve(spec.host, spec.port, socket.SOCK_STREAM, spec)
        self._pending: socket.socket | None = None     # a connect in progress
        self._backoff = RECONNECT_MIN_S
        self._next_attempt = 0.0
        self._connect()

    @property
    def connected(self) -> bool:
        return bool(self._conns)

    def _connect(self) -> None:
        sock = socket.socket(self._family, socket.SOCK_STREAM)
        _tcp_tune(sock)
        err = sock.connect_ex(self._addr)
        if err in (0, errno.EINPROGRESS):
            self._pending = sock
            self._ep.register(sock.fileno(), select.EPOLLOUT)
        else:
            sock.close()
            self._schedule_retry(os.strerror(err))

    def _schedule_retry(self, reason: str) -> None:
        self._next_attempt = self.platform.monotonic() + self._backoff
        log.info("%s: not connected (%s), retrying in %.2f s", self.name, reason, self._backoff)
        self._backoff = min(self._backoff * 2, RECONNECT_MAX_S)

    def _on_event(self, fd: int, events: int, out: list[RawBatch]) -> None:
        sock = self._pending
        if sock is not None and fd == sock.fileno():
            self._ep.unregister(fd)
            self._pending = None
            err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                sock.close()
                self._schedule_retry(os.strerror(err))
                return
            self._add_conn(sock.fileno(), sock.close, self._addr)
            self._backoff = RECONNECT_MIN_S
            log.info("%s: connected", self.name)
        else:
            super()._on_event(fd, events, out)

    def _on_closed(self, conn: _Conn) -> None:
        self._schedule_retry("connection closed")

    def tick(self, now: float) -> None:
        if not self._conns and self._pending is None and now >= self._next_attempt:
            self._connect()

    def close(self) -> None:
        if self._pending is not None:
            self._pending.close()
            self._pending = None
        super().close()
