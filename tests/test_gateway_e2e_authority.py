"""Authority end to end on real `gateway` and `sim-vehicle` processes: what only processes show.

* Re-acquisition: the simulator restarted (a new process: a new source port, the same system id) is the
  vehicle again once the old port has been silent for links.vehicle_switch_s (2 s here); the GCS is told and
  its requests reach it.

Injection, spoofing, GCS-side claims and peer churn are tested in the lockstep world:
tests/test_gateway_world_authority.py.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from sim_client import Client
from support import ManagedProcess, free_udp_port, python_module

pytestmark = pytest.mark.e2e


def test_a_restarted_vehicle_on_a_new_port_is_taken_again(tmp_path: Path) -> None:
    vport, gport = free_udp_port(), free_udp_port()
    config = tmp_path / "gateway.yaml"
    config.write_text("links:\n  vehicle_switch_s: 2\n")
    gw = ManagedProcess(python_module("gateway.cli", "--vehicle", f"udpin:127.0.0.1:{vport}", "--gcs",
                                      f"udpin:127.0.0.1:{gport}", "--config", str(config)), tmp_path / "gateway")

    def sim(name: str) -> ManagedProcess:
        return ManagedProcess(python_module("sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{vport}",
                                            "--truth-log", str(tmp_path / f"{name}-truth.csv")), tmp_path / name)
    with gw:
        c = Client(f"udpout:127.0.0.1:{gport}")
        try:
            with sim("sim1"):
                c.wait_for_vehicle(20.0)
                first = c.param("MPC_THR_HOVER").param_value
            t0 = time.monotonic()
            with sim("sim2"):                               # a new process: a new source port, the same system 1
                c.wait(lambda: "vehicle now" in "".join(c.texts_since(t0)), 20.0, "the gateway's switch notice")
                c.wait(lambda: c.messages_since(time.monotonic() - 0.5, "LOCAL_POSITION_NED"), 5.0, "its telemetry")
                again = c.param("MPC_THR_HOVER").param_value          # and the GCS's requests reach it
                said = "".join(c.texts_since(t0))
        finally:
            c.close()
    print(f"restarted vehicle: {said[said.index('vehicle now'):][:80]!r}; MPC_THR_HOVER {first} then {again}")
    assert first == again == pytest.approx(0.4)
