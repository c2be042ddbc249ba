"""End-to-end over real processes: the `sim-vehicle` command line on a free loopback UDP port, flown once by a
client over a real socket (what only a process shows: the CLI, its socket, its real-time loop, its status line
and exit). The flight's logic is tested in the lockstep world (tests/test_sim_px4_flight.py, virtual time).

One simulator serves the module (tests run in file order: identity and bad input on the ground, then arm,
takeoff, land, clean exit). Every wait is on a condition with a generous timeout, never a fixed sleep; no
assertion is on the wall clock.
"""

from __future__ import annotations

import csv
import random
import subprocess
import sys
from pathlib import Path

import pytest

from altguard_tools.client import Client, mavlink
from sim_client import simulator

pytestmark = pytest.mark.e2e

HOLD = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    with simulator(tmp_path_factory.mktemp("sim_e2e"), Client.udp) as flight:
        yield flight


def test_heartbeat_over_the_socket(sim):
    _, c, _ = sim
    hb = c.heartbeat
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and not c.armed() and c.mode() == HOLD
    assert 0.39 < c.param("MPC_THR_HOVER").param_value < 0.41


def test_garbage_datagrams_counted_on_the_status_line(sim):
    proc, c, _ = sim
    rng = random.Random(2)
    for _ in range(200):
        c.conn.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
    good = c.mav.param_request_read_encode(1, 1, b"MPC_THR_HOVER", -1).pack(c.mav)
    c.conn.write(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))              # bad CRC
    c.conn.write(b"\xfd\x05\x00\x00\x00\x01\x01\x39\x30\x00" + bytes(7))       # unknown msg id 12345
    c.attitude_target(float("nan"))
    assert 0.39 < c.param("MPC_THR_HOVER").param_value < 0.41
    assert proc.returncode is None

    def counters():
        lines = [ln for ln in proc.stderr_text().splitlines() if ln.startswith("sim-vehicle t=")]
        if not lines:
            return None
        fields = dict(f.split("=", 1) for f in lines[-1].split()[1:])
        return fields if int(fields["sp_bad"]) >= 1 and int(fields["badcrc"]) >= 1 else None
    fields = c.wait(counters, 10.0, "status line counting the bad input")
    assert int(fields["garbage"]) > 0 and int(fields["unknown"]) >= 1 and int(fields["errors"]) == 0
    assert "Traceback" not in proc.stderr_text()


def test_arm_takeoff_and_land(sim):
    _, c, _ = sim
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    home_alt = c.wait(lambda: c.latest.get("HOME_POSITION"), 5.0, "HOME_POSITION").altitude / 1000.0
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                     home_alt + 3.0) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == HOLD and abs(c.height() - 3.0) < 0.3, 30.0, "HOLD at 3 m after takeoff")
    assert c.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                     float("nan")) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == LAND, 5.0, "AUTO.LAND")
    c.wait(lambda: not c.armed(), 60.0, "disarmed after touchdown")
    assert c.height() < 0.05


def test_clean_exit_and_truth_log_without_gaps(sim):
    proc, _, truth = sim
    assert proc.stop() == 0
    with open(truth) as f:
        rows = list(csv.DictReader(f))
    assert {"HOLD", "TAKEOFF", "LAND"} <= {r["mode"] for r in rows}
    times = [float(r["t"]) for r in rows]
    assert all(0.015 < b - a < 0.025 for a, b in zip(times, times[1:]))   # 50 Hz of sim time, no gaps
    assert float(rows[-1]["z"]) == pytest.approx(0.0, abs=0.01)


def test_bad_connect_url_exits_2(tmp_path):
    for url in ("bogus", "udpin:127.0.0.1:notaport", "tcp:127.0.0.1:5760", "udpout:no.such.host.invalid:14540"):
        result = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "--connect", url], capture_output=True,
                                text=True, timeout=30, cwd=Path(__file__).resolve().parent.parent)
        assert result.returncode == 2, (url, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "--connect" in lines[0], result.stderr
