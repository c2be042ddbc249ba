"""TCP links: tcpin (listen; each client is a peer) and tcp (connect, reconnect with backoff)."""

from __future__ import annotations

import errno
import os
import select
import socket
from typing import Any

from gateway.mavlink.links.base import LinkError, LinkSpec, RawBatch, log, resolve, set_buffers
from gateway.mavlink.links.stream import RECONNECT_MAX_S, RECONNECT_MIN_S, Conn, StreamLink


def _tcp_tune(sock: socket.socket) -> None:
    sock.setblocking(False)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    set_buffers(sock)


class TcpServerLink(StreamLink):
    """tcpin:HOST:PORT: listens, accepts any number of clients; each client is a peer."""

    multi_peer = True

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        family, addr = resolve(spec.host, spec.port, socket.SOCK_STREAM, spec)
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
    def local_address(self) -> tuple[Any, ...]:
        address: tuple[Any, ...] = self.listen_sock.getsockname()
        return address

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


class TcpClientLink(StreamLink):
    """tcp:HOST:PORT: connects, and reconnects with backoff (0.25 s doubling to 5 s) when it drops."""

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        self._family, self._addr = resolve(spec.host, spec.port, socket.SOCK_STREAM, spec)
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

    def _on_closed(self, conn: Conn) -> None:
        self._schedule_retry("connection closed")

    def tick(self, now: float) -> None:
        if not self._conns and self._pending is None and now >= self._next_attempt:
            self._connect()

    def close(self) -> None:
        if self._pending is not None:
            self._pending.close()
            self._pending = None
        super().close()
