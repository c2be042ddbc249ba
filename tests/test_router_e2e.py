"""Router transparency end to end: a router process, 1 kHz both ways for 5 s, zero loss, byte identity.

The router runs in its own process (the tiny runner below), so the test's senders and receivers do
not share its interpreter; the CLI-level version of this test belongs to the gateway tests.
"""

from __future__ import annotations

import os
import selectors
import socket
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from altguard_tools.processes import wait_for_line
from tests.support import ManagedProcess, wait_until

RUNNER = """
import signal, sys
from gateway.mavlink.links import open_link
from gateway.mavlink.router import Router
links = [open_link(u, n) for n, u in zip(("vehicle", "gcs1", "gcs2"), sys.argv[1:])]
router = Router(links[0], links[1:])
signal.signal(signal.SIGINT, lambda *_: router.stop())
signal.signal(signal.SIGTERM, lambda *_: router.stop())
print("ready", *(link.local_address[1] for link in links), flush=True)
router.run()
for link in links:
    print(link.name, link.counters.as_dict(), flush=True)
"""

RATE_HZ = 1000
DURATION_S = 5.0


def _frames(sysid: int, compid: int, n: int) -> list[bytes]:
    """n distinct frames of a few kinds (v2, signed, v1), numbered in their fields."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    signed = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    out = []
    for i in range(n):
        k = i % 10
        if k == 0:
            out.append(signed.system_time_encode(i, i).pack(signed))
        elif k == 1:
            out.append(mav.system_time_encode(i, i).pack(mav, force_mavlink1=True))
        elif k == 2:
            out.append(mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
        else:
            out.append(mav.system_time_encode(i * 1000, i).pack(mav))
    return out


def _heartbeat(sysid: int, compid: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0))
    return s


@pytest.mark.e2e
def test_transparent_at_1khz_both_ways_for_5s(tmp_path) -> None:
    urls = ["udpin:127.0.0.1:0"] * 3          # the runner binds port 0 and prints the ports it got
    with ManagedProcess([sys.executable, "-c", RUNNER, *urls], tmp_path / "router") as proc:
        assert proc.proc is not None
        ready = wait_for_line(proc.stdout_path, r"ready (\d+) (\d+) (\d+)\n", proc.proc, timeout=20)
        ports = [int(p) for p in ready.groups()]
        vehicle, gcs1, gcs2 = (_sock() for _ in range(3))
        addr = {vehicle: ("127.0.0.1", ports[0]), gcs1: ("127.0.0.1", ports[1]), gcs2: ("127.0.0.1", ports[2])}
        received: dict[socket.socket, list[bytes]] = {s: [] for s in addr}
        announce = {vehicle: _heartbeat(1, 1), gcs1: _heartbeat(255, 190), gcs2: _heartbeat(254, 190)}
        # announce every client, until each has heard from the others (the router knows all peers)
        sel = selectors.DefaultSelector()
        for s in addr:
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ)

        def drain(timeout: float) -> None:
            for key, _ in sel.select(timeout):
                while True:
                    try:
                        received[key.fileobj].append(key.fileobj.recv(65536))
                    except BlockingIOError:
                        break

        def announced() -> bool:
            for s in addr:
                s.sendto(announce[s], addr[s])
            drain(0.05)
            return all(len(received[s]) >= 2 for s in addr)

        wait_until(announced, 20, interval=0, what="all clients announced")
        for s in addr:
            received[s].clear()

        n = int(RATE_HZ * DURATION_S)
        up = _frames(1, 1, n)
        down = _frames(255, 190, n)
        stop = threading.Event()

        def receive() -> None:
            while not stop.is_set():
                drain(0.05)

        rx = threading.Thread(target=receive)
        rx.start()
        t0 = time.monotonic()
        for i in range(n):
            due = t0 + i / RATE_HZ
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            vehicle.sendto(up[i], addr[vehicle])
            gcs1.sendto(down[i], addr[gcs1])
        elapsed = time.monotonic() - t0
        def data(s: socket.socket) -> list[bytes]:          # without late announcement heartbeats
            return [f for f in received[s] if f not in heartbeats]

        heartbeats = set(announce.values())
        wait_until(lambda: len(data(gcs1)) >= n and len(data(gcs2)) >= 2 * n
                   and len(data(vehicle)) >= n, 20, what="all frames received")
        stop.set()
        rx.join(5)
        # generous: a loaded machine
        assert elapsed < DURATION_S * 4, f"sender too slow for {RATE_HZ} Hz: {elapsed:.1f} s"
        assert data(vehicle) == down                     # byte identity, order, nothing lost
        assert data(gcs1) == up
        got2 = data(gcs2)
        assert [f for f in got2 if f[5] == 1 or (f[0] == 0xFE and f[3] == 1)] == up
        assert [f for f in got2 if f[5] == 255 or (f[0] == 0xFE and f[3] == 255)] == down
        for s in addr:
            s.close()
        assert proc.stop() == 0
        assert "'malformed': 0" in proc.stdout_text() and "'dropped': 0" in proc.stdout_text()
