"""UDP links: udpin (listen, answer every peer seen) and udpout (send to one address, read its replies), with
kernel receive times where Linux gives them."""

from __future__ import annotations

import math
import socket
import sys
from collections import deque
from typing import Any, Generator

from gateway.mavlink.frames import FrameSplitter
from gateway.mavlink.links.base import (READ_BATCH, SYSTEM, Link, LinkError, LinkSpec, Peer, Platform, RawBatch,
                                        RawFrame, log, resolve, set_buffers)
from gateway.mavlink.links.kernel_time import SO_TIMESTAMPNS, TIMESTAMP_SPACE, stamp_of

_CLOCK_STEP_S = 0.002   # a kernel timestamp this far outside its possible window: the wall clock was stepped


class UdpLink(Link):
    """udpin (listen, answer every peer seen) or udpout (send to one address, read its replies)."""

    def __init__(self, spec: LinkSpec, name: str, platform: Platform = SYSTEM) -> None:
        super().__init__(spec, name, platform)
        family, addr = resolve(spec.host, spec.port, socket.SOCK_DGRAM, spec)
        sock = platform.socket(family, socket.SOCK_DGRAM)
        try:
            #: the receive buffer the kernel gave (bytes, as getsockopt reports it; 0: unknown): `set_buffers`
            self.rcvbuf_bytes = set_buffers(sock)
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
        # datagrams the compiled data plane read and handed back, read before the socket (gateway.mavlink.dataplane):
        # (data, source address, kernel receive time (wall s) or None)
        self._pending: deque[tuple[bytes, Any, float | None]] = deque()
        # the compiled data plane keeps the rest of a read that one of them interrupted: no reading the socket
        self.plane_holds = False
        self._peers: dict[object, Peer] = {}
        self._fixed: Peer | None = None
        if spec.kind == "udpin":
            self.multi_peer = True
        else:
            self._fixed = Peer(self, addr)
            self._peer_list.append(self._fixed)

    @property
    def local_address(self) -> tuple[Any, ...]:
        """The bound (host, port) of the socket (useful with port 0)."""
        address: tuple[Any, ...] = self.sock.getsockname()
        return address

    def fileno(self) -> int:
        fd: int = self.sock.fileno()
        return fd

    def stamp_arrivals(self) -> bool:
        """Take each datagram's arrival time from the kernel (SO_TIMESTAMPNS, Linux) instead of the read
        time, so that datagrams that waited in the socket's backlog are known for as old as they are.
        Return False where the OS does not offer it or stamps at read time (`kernel_stamps_arrivals`): the
        read time is used."""
        if not sys.platform.startswith("linux"):
            return False
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)   # first: it keeps them on past the probe
        if not self.platform.stamps_arrivals():
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 0)
            return False
        self._wall_offset = self.platform.wall_offset()
        self._drained_t = self.platform.monotonic()   # nothing in the socket arrived stamped before this
        self._stamped = True
        self._recv = self._recv_stamped
        return True

    def _recv_stamped(self, bufsize: int) -> tuple[bytes, object]:
        """recvfrom that also sets `arrival_t` from the kernel's receive time (`_arrive`)."""
        data, ancillary, _flags, addr = self.sock.recvmsg(bufsize, TIMESTAMP_SPACE)
        self._arrive(stamp_of(ancillary))
        return data, addr

    def _arrive(self, wall: float | None) -> None:
        """Set `arrival_t` from a datagram's kernel receive time `wall` (CLOCK_REALTIME s, None: not stamped),
        mapped to the monotonic clock with the offset `tick` keeps.

        The datagram arrived after the last read that emptied the socket and before now: a mapped time
        outside that window means the wall clock was stepped (NTP at boot, a restored VM), so the offset is
        taken again (counted in `clock_steps`). The arrival is then kept between that read and the start of
        this one (one that came while this read goes on counts from its start: older, never newer, than
        it is). A datagram the kernel did not stamp gets the read time (counted in `unstamped`)."""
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
            return
        self.counters.unstamped += 1
        self.arrival_t = self._read_t

    def read_raw(self) -> Generator[RawBatch, None, None]:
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
        pending = self._pending
        held = self.plane_holds
        try:
            for _ in range(READ_BATCH):
                if pending:      # read by the compiled data plane already, in order, before the socket's
                    data, addr, wall = pending.popleft()
                    if self._stamped:
                        self._arrive(wall)
                elif held:       # it serves the rest of that read before the socket's next datagram
                    break
                else:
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

    def _new_source(self, addr: object, raws: list[RawFrame], now: float) -> Peer | None:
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
        self.peers_version += 1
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
        self.peers_version += 1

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

