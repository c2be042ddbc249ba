"""sd_notify (gateway.notify) against a real AF_UNIX datagram socket standing in for systemd: READY/STATUS,
WATCHDOG, STOPPING, a path or an abstract name, the watchdog period from $WATCHDOG_USEC (and only for our
$WATCHDOG_PID); WATCHDOG=1 comes from the router's loop, so a loop held up sends none until it turns again;
and the gateway process under $NOTIFY_SOCKET says READY=1 once routing, keeps the watchdog fed, and says
STOPPING=1 on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gateway.mavlink.links import open_link
from gateway.mavlink.router import Router
from gateway.notify import Notifier
from support import free_udp_port

pytestmark = pytest.mark.io          # real sockets and gateway processes


class FakeSystemd:
    """The notify socket: collects every datagram."""

    def __init__(self, address: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(10)

    def next(self, timeout: float = 10.0) -> dict[str, str]:
        self.sock.settimeout(timeout)
        data = self.sock.recv(4096).decode()
        return dict(line.split("=", 1) for line in data.splitlines())

    def until(self, key: str, timeout: float = 20.0) -> list[dict[str, str]]:
        """Every notification up to and including the first with `key`."""
        seen = []
        while True:
            seen.append(self.next(timeout))
            if key in seen[-1]:
                return seen

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def systemd(tmp_path: Path):  # noqa: ANN201
    fake = FakeSystemd(str(tmp_path / "notify"))
    yield fake
    fake.close()


def test_notifications_reach_the_socket(tmp_path: Path, systemd: FakeSystemd) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify")})
    assert n.enabled and n.watchdog_period_s is None
    assert n.ready("routing")
    assert systemd.next() == {"READY": "1", "STATUS": "routing"}
    assert n.watchdog() and systemd.next() == {"WATCHDOG": "1"}
    assert n.stopping() and systemd.next() == {"STOPPING": "1"}
    assert n.sent == 3 and n.failures == 0
    n.close()


def test_an_abstract_socket_name_and_a_gone_manager() -> None:
    name = f"altguard-test-{os.getpid()}"
    fake = FakeSystemd("\0" + name)
    n = Notifier({"NOTIFY_SOCKET": "@" + name})
    try:
        assert n.notify(STATUS="x") and fake.next() == {"STATUS": "x"}
    finally:
        fake.close()
    assert not n.watchdog() and n.failures == 1                # nobody listens any more: counted, not raised
    n.close()


def test_outside_systemd_nothing_is_sent() -> None:
    n = Notifier({})
    assert not n.enabled and not n.ready("x") and n.sent == 0 and n.watchdog_period_s is None


@pytest.mark.parametrize("env, period", [
    ({"WATCHDOG_USEC": "5000000"}, 2.5),
    ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(os.getpid())}, 2.5),
    ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}, None),     # meant for another process
    ({"WATCHDOG_USEC": "0"}, None),
    ({"WATCHDOG_USEC": "soon"}, None),
])
def test_the_watchdog_period_is_half_of_watchdog_usec(env: dict[str, str], period: float | None) -> None:
    assert Notifier({"NOTIFY_SOCKET": "/run/x", **env}).watchdog_period_s == period


def test_watchdog_only_while_the_router_loop_turns(tmp_path: Path, systemd: FakeSystemd) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "100000"})
    assert n.watchdog_period_s == 0.05
    links = [open_link("udpin:127.0.0.1:0", "vehicle"), open_link("udpin:127.0.0.1:0", "gcs")]
    router = Router(links[0], links[1:])
    router.call_every(n.watchdog_period_s, n.watchdog)
    held, release = threading.Event(), threading.Event()

    def hold_the_loop() -> None:
        held.set()
        release.wait(10)

    thread = threading.Thread(target=router.run, daemon=True)
    thread.start()
    try:
        assert systemd.next() == {"WATCHDOG": "1"} and systemd.next() == {"WATCHDOG": "1"}
        router.call_soon(hold_the_loop)
        assert held.wait(10)
        while True:                                   # drain what was sent before the loop was held
            try:
                systemd.next(timeout=0.01)
            except socket.timeout:
                break
        with pytest.raises(socket.timeout):           # 6 watchdog periods without a turn: nothing
            systemd.next(timeout=0.3)
        release.set()
        assert systemd.next() == {"WATCHDOG": "1"}    # the loop turns again
    finally:
        release.set()
        router.stop()
        thread.join(10)
        for link in links:
            link.close()
        router.close()
        n.close()


def test_the_gateway_process_is_ready_feeds_the_watchdog_and_says_stopping(tmp_path: Path,
                                                                           systemd: FakeSystemd) -> None:
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "400000"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "--vehicle", f"udpin:127.0.0.1:{free_udp_port()}",
                             "--gcs", f"udpin:127.0.0.1:{free_udp_port()}", "--param-file", "none",
                             "--status-interval", "0"], env=env, cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        before = systemd.until("READY")
        assert before[-1]["READY"] == "1" and before[-1]["STATUS"] == "routing"
        kinds = [next(iter(systemd.next())) for _ in range(8)]
        assert kinds.count("WATCHDOG") >= 3 and "STATUS" in kinds       # the short status line, each second
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
        assert "STOPPING" in systemd.until("STOPPING")[-1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        assert proc.stderr is not None
        proc.stderr.close()


def test_a_gateway_process_whose_loop_hangs_stops_feeding_the_watchdog(tmp_path: Path,
                                                                       systemd: FakeSystemd) -> None:
    """A real hang: the status file's temporary file is replaced by a FIFO nobody reads, so the router
    thread's next status write blocks in open() (as on a hung file system). No WATCHDOG=1 (nor anything
    else) comes while it hangs, which is what lets systemd restart a hung gateway; once the FIFO is read
    the loop turns again and the watchdog is fed again."""
    status = tmp_path / "status.json"
    fifo = tmp_path / "status.json.tmp"
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "400000"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "--vehicle", f"udpin:127.0.0.1:{free_udp_port()}",
                             "--gcs", f"udpin:127.0.0.1:{free_udp_port()}", "--param-file", "none",
                             "--status-interval", "0", "--status-file", str(status)], env=env, cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        systemd.until("READY")
        assert "WATCHDOG" in systemd.until("WATCHDOG")[-1]
        deadline = time.monotonic() + 20
        while True:                    # between two writes the temporary file does not exist: take its place
            try:
                os.mkfifo(fifo)
                break
            except FileExistsError:
                assert time.monotonic() < deadline, "the status file's temporary file never went away"
        quiet = False
        while time.monotonic() < deadline:      # the next write (within a second) hangs: silence
            try:
                systemd.next(timeout=1.0)       # 5 watchdog periods
            except socket.timeout:
                quiet = True
                break
        assert quiet, "the watchdog was fed while the loop hung"
        assert proc.poll() is None
        with open(fifo, "rb") as f:             # the blocked writer goes on
            assert json.loads(f.read())["schema"] == "altguard-status/1"
        assert "WATCHDOG" in systemd.until("WATCHDOG", timeout=10)[-1]    # the loop turns again
        assert "WATCHDOG" in systemd.until("WATCHDOG", timeout=10)[-1]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
        assert "STOPPING" in systemd.until("STOPPING")[-1]
    finally:
        if fifo.exists() and proc.poll() is None:          # never leave the gateway blocked on the FIFO
            fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
            os.close(fd)
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        assert proc.stderr is not None
        proc.stderr.close()
