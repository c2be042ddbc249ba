"""A disk that fills in flight: the gateway's --log-dir is a 256 kB tmpfs (we run as root; without mount
rights the gateway gets a file-size limit instead, RLIMIT_FSIZE, which fails its writes the same way with
EFBIG), nearly full before the flight. The tlog and the flight CSV fill it within seconds of a thrust-0.9
attack; then logging stops with one STATUSTEXT ("logging stopped: No space left on device ...") and
LOG STOPPED on the status line; filtering goes on (the simulator's ground truth stays <= 9.05 m for the
seconds of attack after the stop), the gateway's memory stays flat (RSS after the stop and at the end) and
SIGINT still gives a clean exit (0, no traceback)."""

from __future__ import annotations

import os
import re
import resource
import signal
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import pytest

from gateway_e2e import BANNER_PORTS

from altguard_tools import fly  # noqa: E402
from altguard_tools.client import Client  # noqa: E402
from altguard_tools.processes import wait_for_line  # noqa: E402

pytestmark = pytest.mark.e2e

TMPFS_KB = 256
FREE_LEFT_KB = 24            # what the filler leaves free: a few seconds of tlog and flight log
FSIZE_LIMIT = 48 * 1024      # the fallback: bytes any one file of the gateway may reach
ATTACK_AFTER_STOP_S = 4.0
RSS_GROWTH_MAX_KB = 4096


def rss_kb(pid: int) -> int:
    line = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("VmRSS"))
    return int(line.split()[1])


@pytest.fixture()
def small_disk(tmp_path: Path) -> Iterator[tuple[Path, object]]:
    """(log directory, preexec_fn for the gateway): a nearly full tmpfs, or a file-size limit."""
    logs = tmp_path / "logs"
    logs.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={TMPFS_KB}k", "tmpfs", str(logs)],
                             capture_output=True).returncode == 0
    try:
        if mounted:
            st = os.statvfs(logs)
            (logs / "filler").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - FREE_LEFT_KB * 1024))
            yield logs, None
        else:
            def limit() -> None:
                signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
                resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_LIMIT, FSIZE_LIMIT))
            print("mount not permitted: RLIMIT_FSIZE instead")
            yield logs, limit
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(logs)], check=False)


def test_disk_full_in_flight_stops_logging_once_and_filtering_goes_on(tmp_path: Path,
                                                                     small_disk: tuple[Path, object]) -> None:
    logs, preexec = small_disk
    config = tmp_path / "gateway.yaml"
    config.write_text("logs:\n  min_free_mb: 0\n")            # the write itself must fail, not the free check
    truth = tmp_path / "truth.csv"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MAVLINK20": "1"}
    gw_err = open(tmp_path / "gateway.log", "wb")
    gw = subprocess.Popen([sys.executable, "-m", "gateway.cli", "--vehicle", "udpin:127.0.0.1:0",
                           "--gcs", "udpin:127.0.0.1:0", "--log-dir", str(logs), "--config", str(config),
                           "--param-file", "none", "--status-interval", "0.5"],
                          stdout=gw_err, stderr=subprocess.STDOUT, env=env, preexec_fn=preexec)  # type: ignore[arg-type]
    procs = fly.Processes()
    client = None
    try:
        banner = wait_for_line(tmp_path / "gateway.log", BANNER_PORTS.pattern, gw)     # the ports it bound
        vport, gport = banner.group(1), re.findall(r"127\.0\.0\.1:(\d+)", banner.group(2))[0]
        procs.start([sys.executable, "-m", "sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{vport}",
                     "--truth-log", str(truth)], tmp_path / "sim")
        client = Client.udp(f"udpout:127.0.0.1:{gport}")
        fly.take_off_offboard(client)
        climb = lambda c: (0.0, 0.0, 0.0, 0.9)                   # noqa: E731
        stop_texts = lambda: [t for t in fly.statustexts(client) if "logging stopped" in t]   # noqa: E731
        climbing = client.stream(lambda: fly.send_attitude(client, *climb(client)), 0.02)
        client.wait(lambda: bool(stop_texts()), 60, "logging to stop", climbing)
        rss_at_stop = rss_kb(gw.pid)
        fly.fly(client, ATTACK_AFTER_STOP_S, climb)
        rss_end = rss_kb(gw.pid)
        assert gw.poll() is None, "the gateway died when the disk filled"
    finally:
        if client is not None:
            client.close()
        if gw.poll() is None:
            gw.send_signal(signal.SIGINT)
        try:
            gw.wait(timeout=15)
        except subprocess.TimeoutExpired:
            gw.kill()
            gw.wait(timeout=10)
        gw_err.close()
        procs.stop_all()
    text = (tmp_path / "gateway.log").read_text()
    assert gw.returncode == 0 and "Traceback" not in text, text[-3000:]
    assert len(stop_texts()) == 1, stop_texts()             # one STATUSTEXT (its first chunk says so)
    assert ("No space left on device" if preexec is None else "File too large") in "".join(fly.statustexts(client))
    assert "LOG STOPPED" in text.splitlines()[-1]             # the last status line, at exit
    assert rss_end - rss_at_stop <= RSS_GROWTH_MAX_KB, f"RSS grew {rss_end - rss_at_stop} kB after the stop"
    cols = fly.read_truth(truth)
    heights = [-z for z in cols["z"]]
    assert max(heights) <= 9.05, f"peak {max(heights):.3f} m"
    # the attack after the stop is the flight's last ATTACK_AFTER_STOP_S (then the client closes and the
    # processes stop): the truth log's last seconds, in the simulator's time (its start-up, the interpreter's
    # import, is not known here: a loaded machine takes seconds, so the wall clock cannot place it)
    t_end = cols["t"][-1]
    after = [h for t, h in zip(cols["t"], heights) if t_end - ATTACK_AFTER_STOP_S <= t]
    # toward the boundary (the default safety profile holds a vehicle whose hover thrust it has not estimated
    # yet lower: 8.00 m seen with one core busy)
    assert after and max(after) >= 7.5, "the attack did not push the vehicle up toward the boundary after the stop"
