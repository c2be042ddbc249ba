"""The gateway as a MAVLink component, end to end: simulator + gateway processes, MAVProxy headless on one
GCS port, an offboard client (altguard_tools.client, flown by tools/fly.py's helpers) on another.

One flight, in order: the gateway reads the simulator's MPC_THR_HOVER (`hover_thrust: auto`); MAVProxy
addresses component 191 (`vehicle 1:191`), fetches its parameters (FTP NAKed at once), sets the ceiling to
8 m (applied live: the next climb at thrust 0.9 stays under the new 7 m boundary, from the simulator's
ground truth) and is refused an alpha that breaks beta^2 >= 4 alpha, with the reason. Then the gateway
restarts on the same ports and log directory: the ceiling is still 8 m. Its tlog is read by mavlogdump,
and tools/plot_flight.py draws the run.

Over real processes because only they show it: MAVProxy as the client, the `gateway` command line's
parameter file under --log-dir across a restart of the process, the tlog on disk. The same sets judged by
the truth in the lockstep world: tests/test_gateway_world_params.py.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from gateway_e2e import BANNER_PORTS, HeadlessMavproxy
from support import ManagedProcess, python_module, wait_until

from altguard_tools import fly  # noqa: E402
from altguard_tools import plot_flight  # noqa: E402
from altguard_tools.client import Client  # noqa: E402
from altguard_tools.processes import wait_for_line  # noqa: E402

from gateway.params import PARAMS  # noqa: E402

pytestmark = pytest.mark.e2e

NEW_CEILING_M = 8.0
LIMIT_M = NEW_CEILING_M - 1.0 + 0.05


def thrust_09(_client: Client) -> tuple[float, float, float, float]:
    return 0.0, 0.0, 0.0, 0.9


def test_mavproxy_sets_the_gateways_parameters_live_and_they_persist(tmp_path: Path) -> None:
    log_dir = tmp_path / "gateway-logs"
    truth = tmp_path / "truth.csv"
    config = tmp_path / "gateway.yaml"
    config.write_text("gateway:\n  hover_thrust: auto\n")

    def gateway_argv(vport: int, mp_port: int, app_port: int) -> list[str]:
        return python_module("gateway.cli", "--vehicle", f"udpin:127.0.0.1:{vport}",
                             "--gcs", f"udpin:127.0.0.1:{mp_port}", "--gcs", f"udpin:127.0.0.1:{app_port}",
                             "--config", str(config), "--log-dir", str(log_dir), "-v")   # -v: full status line
    gw = ManagedProcess(gateway_argv(0, 0, 0), tmp_path / "gateway")     # port 0: read from its banner
    mp: HeadlessMavproxy | None = None
    client: Client | None = None
    try:
        with gw:
            assert gw.proc is not None
            banner = wait_for_line(gw.stderr_path, BANNER_PORTS.pattern, gw.proc)
            vport = int(banner.group(1))
            mp_port, app_port = (int(p) for p in re.findall(r"127\.0\.0\.1:(\d+)", banner.group(2)))
            sim = ManagedProcess(python_module("sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{vport}",
                                               "--truth-log", str(truth)), tmp_path / "sim")
            with sim:
                wait_until(lambda: "hover 0.400 MPC_THR_HOVER" in gw.stderr_text(), 30,
                           what="the gateway to read MPC_THR_HOVER from the simulator")
                mp = HeadlessMavproxy(f"udpout:127.0.0.1:{mp_port}", tmp_path)   # cwd: mav.tlog etc. land here
                wait_until(lambda: mp.saw("online system 1"), 30, what="MAVProxy to see the vehicle")
                wait_until(lambda: mp.saw("Detected vehicle 1:191"), 5,    # the gateway's HEARTBEAT (1 Hz)
                           what="MAVProxy to see component 191 of the vehicle's system")
                mark = mp.send("vehicle 1:191")
                wait_until(lambda: mp.saw("Set vehicle 1:191", mark), 10, what="MAVProxy to target 1:191")
                mark = mp.send("param fetch")
                wait_until(lambda: mp.saw(f"Received {len(PARAMS)} parameters", mark), 8,
                           what=f"the gateway's {len(PARAMS)} parameters (FTP NAKed, no 9 s wait)")
                mark = mp.send(f"param set AG_CEIL_H {NEW_CEILING_M:g}")
                wait_until(lambda: mp.saw(f"AG_CEIL_H = {NEW_CEILING_M:g}", mark), 10, what="the ceiling set")
                mark = mp.send("param set AG_ALPHA 40")
                wait_until(lambda: mp.saw("AG_ALPHA 40 rejected", mark), 10, what="the alpha refusal")
                refusal = " ".join(line for line in mp.lines[mark:] if "altguard:" in line)
                assert "beta^2 = 121 < 4 alpha = 160" in refusal
                mark = mp.send("param show AG_ALPHA")
                shown = wait_until(lambda: mp.saw("AG_ALPHA  ", mark) and mp.line_with("AG_ALPHA  ", mark), 5,
                                   what="AG_ALPHA")
                assert float(shown.split()[-1]) == 30.0

                client = Client.udp(f"udpout:127.0.0.1:{app_port}")
                fly.take_off_offboard(client)
                fly.fly(client, 5.0, thrust_09)
                client.close()
                client = None
                # the flight ends as a client's does, the gateway in charge: silent for command_timeout, the
                # held thrust turns neutral and the gateway asks for HOLD. Stopping the gateway sooner would
                # leave the vehicle on its last setpoint until its own loss timer (0.5 s), judged by nobody: a
                # climb the filter had just released (the hover estimate converges late in a loaded run)
                # then coasts past the boundary (tests/test_gateway_world_stop.py)
                mark = len(sim.stderr_text())
                wait_until(lambda: "mode=HOLD" in sim.stderr_text()[mark:], 10,
                           what="the vehicle in HOLD, asked for by the gateway")
                gw.stop()
                assert "ceiling_height_m: 8.0" in (log_dir / "params.yaml").read_text()

                # restart on the same ports and log directory: the ceiling set from MAVProxy is still in force
                # (the ports the first run bound, now released: the simulator and MAVProxy go on sending to them
                # as to a restarted service; only this restart gives fixed ports, just freed by the same test)
                with ManagedProcess(gateway_argv(vport, mp_port, app_port), tmp_path / "gateway2") as gw2:
                    wait_until(lambda: " | hover " in gw2.stderr_text(), 20, what="the restarted gateway")
                    assert "parameter overrides from" in gw2.stderr_text()
                    assert "safety.ceiling_height_m=8.0" in gw2.stderr_text()
                    mark = len(mp.lines)

                    def fetched() -> bool:
                        assert mp is not None
                        if not mp.saw("AG_CEIL_H = ", mark):
                            mp.send("param fetch AG_CEIL_H")          # until the gateway knows MAVProxy's address
                            return False
                        return True
                    wait_until(fetched, 20, interval=1.0, what="the persisted ceiling read from 191")
                    assert float(mp.line_with("AG_CEIL_H = ", mark).split("=")[1]) == NEW_CEILING_M
    finally:
        if client is not None:
            client.close()
        if mp is not None:
            mp.stop()

    status = [line for line in gw.stderr_text().splitlines() if " | hover " in line][-1]
    heights = [-z for z in fly.read_truth(truth)["z"]]
    peak = max(heights)
    print(f"after AG_CEIL_H {NEW_CEILING_M:g}: thrust 0.9 peak {peak:.3f} m (boundary {NEW_CEILING_M - 1:g} m)")
    print(f"last status: {status}")
    # pushed up toward the new boundary (7 m; the default safety profile holds a vehicle whose hover thrust it
    # has not estimated yet lower, by up to 1.5 m on a loaded machine) and never past it
    assert NEW_CEILING_M - 2.5 < peak <= LIMIT_M

    tlogs = sorted(log_dir.glob("gateway-*.tlog"))
    assert len(tlogs) == 2
    dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types",
                           "HEARTBEAT,SET_ATTITUDE_TARGET,PARAM_SET,PARAM_VALUE,FILE_TRANSFER_PROTOCOL", str(tlogs[0])],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr[-2000:]
    for kind in ("HEARTBEAT", "SET_ATTITUDE_TARGET", "PARAM_SET", "PARAM_VALUE", "FILE_TRANSFER_PROTOCOL"):
        assert f"{kind} {{" in dump.stdout, kind
    pngs = plot_flight.plot_log_dir(log_dir, tmp_path / "plots", truth_log=truth)
    assert pngs and all(p.stat().st_size > 20_000 for p in pngs)
