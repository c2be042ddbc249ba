"""Gateway end to end against the ArduCopter flavour of the simulator (`sim-vehicle --autopilot ardupilot`):
the places where ArduPilot's semantics differ from PX4's.

* GUIDED, `thrust_semantics: climb_rate`: a client demanding the full climb rate (thrust 1.0) for 8 s
  stays under the boundary; after a descent, a GUIDED position target 12 m up ends within
  position_margin below it. Straight to the vehicle the same demand flies through the 10 m ceiling.
* GUID_OPTIONS = 8 (thrust as thrust) with `thrust_semantics: thrust`: normalised thrust 0.9 is held
  under the boundary, as on PX4.

Ceiling 10 m, margin 1 m (boundary 9 m), position_margin 0.5 m. Heights come from the simulator's
ground-truth log; the client is a pymavlink GCS on a gateway GCS port.
"""

from __future__ import annotations

import csv
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import pytest

from sim_client import GUIDED, ArduPilotClient, mavlink
from support import ManagedProcess, free_udp_port, python_module, wait_until

pytestmark = pytest.mark.e2e

LIMIT_M = 9.05                 # boundary (ceiling 10 - margin 1) + 5 cm
CLAMPED_M = 8.5                # boundary - position_margin
TAKEOFF_M = 3.0
CLIMB_S = 8.0                  # s of full climb-rate demand


@dataclass
class Flight:
    client: ArduPilotClient
    sim: ManagedProcess
    gateway: ManagedProcess | None
    truth: Path
    log_dir: Path


def start(stack: ExitStack, tmp_path: Path, name: str, gateway_yaml: str | None,
          sim_params: tuple[str, ...] = ()) -> Flight:
    """Start the simulator (and the gateway with `gateway_yaml` as its config); a client connected."""
    truth = tmp_path / f"{name}-truth.csv"
    log_dir = tmp_path / f"{name}-gateway-logs"
    params = [a for p in sim_params for a in ("--param", p)]
    gateway = None
    if gateway_yaml is None:
        port = free_udp_port()
        sim_url, client_url = f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}"
    else:
        vport, gport = free_udp_port(), free_udp_port()
        config = tmp_path / f"{name}-gateway.yaml"
        config.write_text(gateway_yaml)
        gateway = stack.enter_context(ManagedProcess(
            python_module("gateway.cli", "--vehicle", f"udpin:127.0.0.1:{vport}", "--gcs", f"udpin:127.0.0.1:{gport}",
                          "--config", str(config), "--log-dir", str(log_dir)), tmp_path / f"{name}-gateway"))
        sim_url, client_url = f"udpout:127.0.0.1:{vport}", f"udpout:127.0.0.1:{gport}"
    sim = stack.enter_context(ManagedProcess(
        python_module("sim_vehicle.cli", "--connect", sim_url, "--autopilot", "ardupilot", "--truth-log", str(truth),
                      *params), tmp_path / f"{name}-sim"))
    client = ArduPilotClient(client_url)
    stack.callback(client.close)
    client.wait_for_vehicle(30.0)
    return Flight(client, sim, gateway, truth, log_dir)


def take_off_guided(c: ArduPilotClient) -> None:
    """GUIDED, arm, NAV_TAKEOFF to TAKEOFF_M above home (ArduPilot: param7 relative), wait until there."""
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == GUIDED, 5.0, "GUIDED")
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(c.armed, 5.0, "armed")
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - TAKEOFF_M) < 0.1 and abs(c.vz()) < 0.1, 30.0, f"{TAKEOFF_M:g} m")


def heights(truth: Path) -> list[float]:
    """Height above home (m) of every truth-log row (read after the simulator stopped)."""
    with open(truth, newline="") as f:
        return [-float(r["z"]) for r in csv.DictReader(f)]


def interventions(log_dir: Path) -> int:
    """Filter decisions that changed a command, from the gateway's flight log."""
    logs = sorted(log_dir.glob("gateway-flight-*.csv"))
    assert logs, f"no flight log in {log_dir}"
    with open(logs[-1], newline="") as f:
        return sum(1 for r in csv.DictReader(f) if r["active"] == "1" and r["fallback"] == "0")


def test_climb_rate_full_demand_held_under_the_boundary_then_position_target_clamped(tmp_path: Path) -> None:
    with ExitStack() as stack:
        f = start(stack, tmp_path, "climb", "gateway:\n  hover_thrust: auto\n  thrust_semantics: climb_rate\n")
        c = f.client
        take_off_guided(c)
        c.hold_for(CLIMB_S, c.stream(lambda: c.attitude_target(1.0)))           # full climb rate
        climb_end = c.height()
        assert climb_end > 8.5 and c.mode() == GUIDED
        c.wait(lambda: c.height() < 7.0, 15.0, "descending at thrust 0",
               tick=c.stream(lambda: c.attitude_target(0.0)))
        up12 = c.stream(lambda: c.position_target(0.0, 0.0, -12.0))                 # LOCAL_NED, 12 m up
        c.wait(lambda: abs(c.height() - CLAMPED_M) < 0.1 and abs(c.vz()) < 0.05, 25.0, "held at the clamp",
               tick=up12)
        t1 = c.hold_for(1.0, up12)
        held = [-m.z for m in c.messages_since(t1, "LOCAL_POSITION_NED")]    # (after a 6 cm overshoot)
        texts = c.texts_since(0.0)
        assert c.mode() == GUIDED
    h = heights(f.truth)
    print(f"climb rate 1.0 through the gateway: {climb_end:.3f} m after {CLIMB_S:g} s; "
          f"position target 12 m: held {min(held):.3f}..{max(held):.3f} m; peak {max(h):.3f} m")
    assert max(h) <= LIMIT_M
    assert all(CLAMPED_M - 0.1 <= x <= LIMIT_M - 0.05 for x in held)     # within position_margin below 9 m
    assert interventions(f.log_dir) > 50
    assert not any("GUID_OPTIONS" in t for t in texts)            # the gateway agrees with the vehicle


def test_climb_rate_full_demand_flies_through_the_ceiling_without_the_gateway(tmp_path: Path) -> None:
    with ExitStack() as stack:
        f = start(stack, tmp_path, "direct", None)
        c = f.client
        take_off_guided(c)
        c.wait(lambda: c.height() > 10.2, 15.0, "through the ceiling", tick=c.stream(lambda: c.attitude_target(1.0)))
    print(f"climb rate 1.0 straight to the vehicle: peak {max(heights(f.truth)):.3f} m")
    assert max(heights(f.truth)) > 10.0


def test_guid_options_8_thrust_09_held_under_the_boundary(tmp_path: Path) -> None:
    with ExitStack() as stack:
        f = start(stack, tmp_path, "thrust", "gateway:\n  hover_thrust: auto\n  thrust_semantics: thrust\n",
                  ("GUID_OPTIONS=8",))
        assert f.gateway is not None
        wait_until(lambda: "MOT_THST_HOVER" in f.gateway.stderr_text(), 30.0,
                   what="the gateway to read MOT_THST_HOVER")
        c = f.client
        take_off_guided(c)
        c.hold_for(6.0, c.stream(lambda: c.attitude_target(0.9)))
        final = c.height()
        texts = c.texts_since(0.0)
    h = heights(f.truth)
    print(f"GUID_OPTIONS=8, thrust 0.9 through the gateway: peak {max(h):.3f} m, final {final:.3f} m")
    assert max(h) <= LIMIT_M and final > 8.5
    assert interventions(f.log_dir) > 50
    assert not any("GUID_OPTIONS" in t for t in texts)
