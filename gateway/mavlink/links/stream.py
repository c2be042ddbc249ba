"""Byte-stream links (TCP, serial): connections in an internal epoll set, each with its frame splitter and
output queue (up to STREAM_TX_LIMIT_BYTES; whole frames dropped beyond it, or while disconnected)."""

from __future__ import annotations

import os
import select
from typing import Callable, Generator

from gateway.mavlink.frames import FrameSplitter
from gateway.mavlink.links.base import READ_BATCH, Link, LinkSpec, Peer, RawBatch, RawFrame, log

STREAM_TX_LIMIT_BYTES = 1024 * 1024
RECONNECT_MIN_S = 0.25     # reconnect / reopen backoff: doubling from this
RECONNECT_MAX_S = 5.0      # to this


class Conn:
    """A non-blocking byte stream (TCP socket or tty fd) with its splitter and output queue."""

    __slots__ = ("fd", "closer", "splitter", "txbuf", "peer", "want_write")

    def __init__(self, fd: int, closer: Callable[[], None], peer: Peer) -> None:
        self.fd = fd
        self.closer = closer
        self.splitter = FrameSplitter(stream=True)
        self.txbuf = bytearray()
        self.peer = peer
        self.want_write = False


class StreamLink(Link):
    """Common machinery of TCP and serial links: an internal epoll over connections."""

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        self._ep = select.epoll()
        self._conns: dict[int, Conn] = {}

    def fileno(self) -> int:
        return self._ep.fileno()

    def _all_peers(self) -> list[Peer]:
        return [c.peer for c in self._conns.values()]

    # -- connections
    def _add_conn(self, fd: int, closer: Callable[[], None], address: object) -> Conn:
        """A new connection. On a multi-peer link beyond max_peers the longest idle one is closed first; on
        the vehicle link a tcpin client is not sent to before the gate made it the vehicle peer."""
        if self.multi_peer and len(self._conns) >= self.max_peers:
            victim = self._eviction_victim(self._all_peers())
            self.counters.peers_evicted += 1
            assert victim.conn is not None
            self._drop_conn(victim.conn, f"more than {self.max_peers} peers")
        peer = Peer(self, address)
        conn = Conn(fd, closer, peer)
        peer.conn = conn
        self._conns[fd] = conn
        if self.gate is None or not self.multi_peer:
            self._peer_list.append(peer)
        self._ep.register(fd, select.EPOLLIN)
        return conn

    def _drop_conn(self, conn: Conn, reason: str) -> None:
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

    def _on_closed(self, conn: Conn) -> None:
        """Hook for subclasses (schedule a reconnect)."""

    def _admit(self, peer: Peer, raws: list[RawFrame], now: float) -> bool:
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

    def read_raw(self) -> Generator[RawBatch, None, None]:
        out: list[RawBatch] = []
        for fd, events in self._ep.poll(0):
            self.arrival_t = self.platform.monotonic()         # the read time, before the reads are processed
            self._on_event(fd, events, out)
            yield from out
            out.clear()

    empty_read_is_eof = True   # sockets: b"" is the end; ttys (VMIN=0) return b"" when idle

    def _read_conn(self, conn: Conn, out: list[RawBatch], hangup: bool = False) -> None:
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

    def _flush(self, conn: Conn) -> None:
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

