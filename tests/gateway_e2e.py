"""Helpers for the gateway's end-to-end tests: fake vehicle/GCS UDP endpoints, starting the gateway.

A `FakeEndpoint` is a UDP socket on loopback that sends frames to one gateway port and records every
datagram it receives (with its arrival time). The gateway's links are `udpin`, so an endpoint must send
first for the gateway to know it.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from support import ManagedProcess, python_module, wait_until  # noqa: E402

from altguard_tools.processes import wait_for_line  # noqa: E402

PX4_OFFBOARD = 6 << 16
ARMED_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED


class FakeEndpoint:
    """A UDP endpoint talking to the gateway at 127.0.0.1:`port` as system `sysid`/`compid`."""

    def __init__(self, port: int, sysid: int, compid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.addr = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.received: list[tuple[float, bytes]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._recv_loop, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()

    def __enter__(self) -> "FakeEndpoint":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _recv_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except (socket.timeout, OSError):
                continue
            with self._lock:
                self.received.append((time.monotonic(), data))

    def pack(self, msg: mavlink.MAVLink_message, v1: bool = False) -> bytes:
        """Encode `msg` with this endpoint's ids and next sequence number."""
        frame = msg.pack(self.mav, force_mavlink1=v1)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def send(self, msg: mavlink.MAVLink_message, v1: bool = False) -> bytes:
        frame = self.pack(msg, v1)
        self.sock.sendto(frame, self.addr)
        return frame

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def frames(self) -> list[tuple[float, bytes]]:
        with self._lock:
            return list(self.received)

    def messages(self, since: int = 0) -> list[tuple[float, bytes, mavlink.MAVLink_message]]:
        """Received datagrams decoded by pymavlink (one frame per datagram), undecodable ones skipped."""
        out = []
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        for t, data in self.frames()[since:]:
            try:
                msg = parser.decode(bytearray(data))
            except Exception:
                continue
            out.append((t, data, msg))
        return out

    def heartbeat(self, autopilot: bool = False, custom_mode: int = PX4_OFFBOARD, armed: bool = True) -> bytes:
        if autopilot:
            base = ARMED_CUSTOM if armed else mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            return self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                       base, custom_mode, mavlink.MAV_STATE_ACTIVE))
        return self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))


BANNER_PORTS = re.compile(r"vehicle udpin:127\.0\.0\.1:(\d+)((?: \| gcs\d* udpin:127\.0\.0\.1:\d+)+)")


@contextmanager
def gateway_process(tmp_path: Path, n_gcs: int = 1, extra: tuple[str, ...] = (),
                    name: str = "gateway") -> Iterator[tuple[ManagedProcess, int, list[int]]]:
    """A running `python -m gateway.cli` whose links listen on ports it bound (asked for port 0, read from
    its start banner): (process, vehicle port, GCS ports); stopped on leaving the block."""
    argv = python_module("gateway.cli", "--vehicle", "udpin:127.0.0.1:0",
                         *[a for _ in range(n_gcs) for a in ("--gcs", "udpin:127.0.0.1:0")],
                         "--log-dir", str(tmp_path / f"{name}-logs"), *extra)
    with ManagedProcess(argv, tmp_path / name) as proc:
        assert proc.proc is not None
        banner = wait_for_line(proc.stderr_path, BANNER_PORTS.pattern, proc.proc)
        gports = [int(p) for p in re.findall(r"127\.0\.0\.1:(\d+)", banner.group(2))]
        yield proc, int(banner.group(1)), gports


def connect(vehicle: FakeEndpoint, gcss: list[FakeEndpoint], proc: ManagedProcess, timeout: float = 20.0) -> None:
    """Make the gateway know every endpoint: heartbeats until each GCS sees the vehicle's."""
    def linked() -> bool:
        assert proc.returncode is None, f"gateway exited: {proc.stderr_text()}"
        vehicle.heartbeat(autopilot=True)
        for g in gcss:
            g.heartbeat()
        return all(any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == vehicle.mav.srcSystem
                       and m.get_srcComponent() == vehicle.mav.srcComponent for _, _, m in g.messages())
                   for g in gcss)
    wait_until(linked, timeout, interval=0.1, what="the gateway to link the fake vehicle and GCSs")


STATUS_LINK = re.compile(r"(\w+) in (\d+)/s out (\d+)/s \S+ kB/s, malformed (\d+), lost (\d+)")


def last_status(proc: ManagedProcess) -> dict[str, tuple[int, int]]:
    """link name -> (malformed, lost) from the gateway's last status line on stderr."""
    lines = [ln for ln in proc.stderr_text().splitlines() if " kB/s, malformed " in ln]
    if not lines:
        return {}
    return {m.group(1): (int(m.group(4)), int(m.group(5))) for m in STATUS_LINK.finditer(lines[-1])}


def paced(rate_hz: float, duration: float, fn: Callable[[int], None], batch: int = 5) -> int:
    """Call fn(i) `rate_hz` times a second for `duration` s, in bursts of `batch`; return the count."""
    n_total = int(rate_hz * duration)
    start = time.monotonic()
    i = 0
    while i < n_total:
        for _ in range(min(batch, n_total - i)):
            fn(i)
            i += 1
        delay = start + i / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return i


class HeadlessMavproxy:
    """mavproxy.py with commands piped on stdin and its output collected line by line. It runs in `cwd` (a
    temporary directory: MAVProxy writes mav.tlog / mav.parm into its working directory)."""

    def __init__(self, master_url: str, cwd: Path) -> None:
        exe = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
        self.proc = subprocess.Popen([sys.executable, exe, f"--master={master_url}", "--no-state"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     cwd=cwd, text=True, bufsize=1)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def send(self, command: str) -> int:
        """Send one command; return the output line count before it (to look for its answer after)."""
        mark = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def saw(self, text: str, since: int = 0) -> bool:
        return any(text in line for line in self.lines[since:])

    def line_with(self, text: str, since: int = 0) -> str:
        """The first output line after `since` that contains `text` (AssertionError if none)."""
        for line in self.lines[since:]:
            if text in line:
                return line
        raise AssertionError(f"MAVProxy did not print {text!r}")

    def stop(self) -> None:
        """End of input ends MAVProxy at once (SIGTERM takes it ~5 s); terminate/kill if it does not."""
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            pass
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
