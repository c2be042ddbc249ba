"""A UDP relay between `sim-vehicle` and the gateway's vehicle link, for tools that stand between the two
real processes (tools/bench_fallback.py's blackouts, tools/campaign_udp.py's delays).

`sim-vehicle --connect udpout:127.0.0.1:<sim_port>` sends to the relay's `sim_sock`; the relay sends on to
the gateway's vehicle link at `gateway_port` from `gw_sock`, and back to the vehicle's address (`sim_addr`,
learnt from its first datagram). Both sockets are bound by asking for port 0. A subclass sets up its own
state, then calls `start()`; its `_run()` is the relay's one thread, which returns once `stopping()`.
"""

from __future__ import annotations

import socket
import threading

HOST = "127.0.0.1"


class UdpRelay:
    """The relay's sockets and thread (module docstring); `close()` stops the thread and closes both."""

    def __init__(self, gateway_port: int, name: str) -> None:
        self.gateway_addr = (HOST, gateway_port)
        self.sim_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_sock.bind((HOST, 0))
        self.gw_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gw_sock.bind((HOST, 0))
        self.sim_port: int = self.sim_sock.getsockname()[1]
        self.sim_addr: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stopping(self) -> bool:
        return self._stop.is_set()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.sim_sock.close()
        self.gw_sock.close()

    def _run(self) -> None:
        raise NotImplementedError
