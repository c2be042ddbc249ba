"""Real clients through the gateway (simulator behind it): MAVProxy driven headless on stdin (arm,
`param fetch`), MAVSDK 4.x (arm, offboard attitude with thrust 0.9 stays under the boundary). One
simulator + gateway stack is shared by the module.

Over real processes because only they show it: the `gateway` and `sim-vehicle` command lines on loopback
UDP, MAVProxy and MAVSDK (its native mavsdk_server) as clients. The guarded thrust-0.9 flight is the
suite's one such flight through the real processes; its logic, with the straight-to-the-vehicle leg, is
judged in the lockstep world (tests/test_gateway_world_sim.py), as are the MAVSDK and MAVProxy setpoint
scenarios (tests/test_gateway_world_setpoints.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import pytest

from gateway_e2e import HeadlessMavproxy
from support import REPO_ROOT, truth_flushed, wait_until

from altguard_tools import fly  # noqa: E402

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, fly.Setup, Path]]:
    out = tmp_path_factory.mktemp("clients")
    procs = fly.Processes()
    try:
        setup = fly.start_stack(procs, out, "clients", True)
        yield int(setup.client_url.rsplit(":", 1)[1]), setup, out
    finally:
        procs.stop_all()


def test_mavproxy_arms_and_fetches_the_vehicles_parameters(stack: tuple[int, fly.Setup, Path]) -> None:
    port, _setup, out = stack
    mp = HeadlessMavproxy(f"udpout:127.0.0.1:{port}", out)          # cwd: a temporary directory
    try:
        wait_until(lambda: mp.saw("online system 1"), 30, what="MAVProxy to see the vehicle")
        mark = mp.send("arm throttle")
        wait_until(lambda: mp.saw("COMPONENT_ARM_DISARM: ACCEPTED", mark), 20, what="the arm ACK")
        mark = mp.send("param fetch")
        wait_until(lambda: mp.saw("Requested parameter list", mark) and mp.saw("parameters", mark + 1), 30,
                   what="the parameter list")
        mark = mp.send("param show MPC_THR_HOVER")
        wait_until(lambda: mp.saw("MPC_THR_HOVER", mark), 10, what="MPC_THR_HOVER")
        value = next(line for line in mp.lines[mark:] if "MPC_THR_HOVER" in line).split()[-1]
        assert float(value) == pytest.approx(0.4, abs=1e-3)
    finally:
        mp.stop()
        print("\n".join(mp.lines[-30:]))


def test_mavsdk_offboard_attitude_thrust_09_stays_under_the_boundary(stack: tuple[int, fly.Setup, Path]) -> None:
    port, setup, _out = stack
    result = subprocess.run([sys.executable, str(REPO_ROOT / "tests" / "gateway_mavsdk_client.py"),
                             f"udpout://127.0.0.1:{port}", "0.9", "6"],
                            capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    cols = fly.read_truth(truth_flushed(setup.truth_log))
    peak = max(-z for z in cols["z"])
    print(f"MAVSDK thrust 0.9: true peak {peak:.3f} m, MAVSDK saw {seen['peak_height']:.3f} m")
    assert 7.5 < peak <= 9.05       # up toward the boundary (the default profile holds an unestimated vehicle lower)
    assert seen["peak_height"] <= 9.05
