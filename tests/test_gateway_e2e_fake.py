"""The gateway's command line end to end: bad arguments, a port in use, SIGTERM with the log flushed. Real
`python -m gateway.cli` processes on free loopback ports with fake vehicle and GCS sockets (what only a
process shows; the gateway's logic with fake endpoints is tested in the lockstep world:
tests/test_gateway_world_fake.py)."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gateway_e2e import FakeEndpoint, connect, gateway_process
from support import ManagedProcess, python_module, wait_until

from altguard_tools.client import mavlink

pytestmark = pytest.mark.e2e

VEHICLE, GCS_A = (1, 1), (245, 190)


@pytest.mark.parametrize("args, words", [
    (("--vehicle", "bogus:1"), "bad link URL"),
    (("--http", "127.0.0.1:99999"), "expected PORT or HOST:PORT"),     # (a missing serial device is waited for)
    (("--config", "/nonexistent/gateway.yaml"), "cannot read"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path: Path, args: tuple[str, ...], words: str) -> None:
    r = subprocess.run([sys.executable, "-m", "gateway.cli", "--vehicle", "udpin:127.0.0.1:0",
                        "--gcs", "udpin:127.0.0.1:0", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("gateway: ")


def test_port_in_use_exits_3_and_sigterm_exits_0_with_the_log_flushed(tmp_path: Path) -> None:
    with gateway_process(tmp_path) as (proc, vport, (gport,)), FakeEndpoint(vport, *VEHICLE) as veh, \
            FakeEndpoint(gport, *GCS_A) as gcs:
        connect(veh, [gcs], proc)
        second = ManagedProcess(python_module("gateway.cli", "--vehicle", f"udpin:127.0.0.1:{vport}", "--gcs",
                                              "udpin:127.0.0.1:0", "--log-dir", str(tmp_path / "second-logs")),
                                tmp_path / "second")
        with second:
            wait_until(lambda: second.returncode is not None, 30, what="the second gateway to exit")
            assert second.returncode == 3                      # a link error (the unit restarts it), not 2
        assert "cannot listen" in second.stderr_text() and len(second.stderr_text().strip().splitlines()) == 1
        veh.send(veh.mav.local_position_ned_encode(1, 0, 0, -2, 0, 0, 0))
        veh.send(veh.mav.attitude_encode(1, 0, 0, 0, 0, 0, 0))
        gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
        wait_until(lambda: any(m.get_type() == "SET_ATTITUDE_TARGET" for _, _, m in veh.messages()), 10,
                   what="the command through")
        assert proc.proc is not None
        mark = len(veh.frames())
        proc.proc.send_signal(signal.SIGTERM)
        wait_until(lambda: proc.returncode is not None, 10, what="the gateway to stop")
        assert proc.returncode == 0
        # stopped with the vehicle in OFFBOARD and a setpoint held: handed over to its hold mode (AUTO.LOITER),
        # not left on the last setpoint until its own loss timer (tests/test_gateway_world_stop.py)
        modes = [(m.param1, m.param2, m.param3) for _, _, m in veh.messages(mark)
                 if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE]
        assert modes and set(modes) == {(1.0, 4.0, 3.0)}, modes
        assert "stopping: switching vehicle to HOLD" in proc.stderr_text()
    rows = (tmp_path / "gateway-logs").glob("gateway-flight-*.csv")
    text = next(rows).read_text().splitlines()
    assert len(text) >= 2 and text[0].startswith("t,z,vz,h,nominal,filtered")
