"""The gateway against the ArduCopter flavour of the simulator (`sim-vehicle --autopilot ardupilot`) in the
lockstep world (altguard_tools.lockstep.World): the places where ArduPilot's semantics differ from PX4's.

* GUIDED, `thrust_semantics: climb_rate`: a client demanding the full climb rate (thrust 1.0) for 8 s
  stays under the boundary; after a descent, a GUIDED position target 12 m up ends within
  position_margin below it. Straight to the vehicle the same demand flies through the 10 m ceiling.
* GUID_OPTIONS = 8 (thrust as thrust) with `thrust_semantics: thrust`: normalised thrust 0.9 is held
  under the boundary, as on PX4.

Ceiling 10 m, margin 1 m (boundary 9 m), position_margin 0.25 m (the default profile's). Heights are the
simulator's ground truth (`world.peak_m`); the client is altguard_tools.client's ArduPilotClient on the
gateway's GCS port.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway_world import config, interventions

from altguard_tools.client import GUIDED, ArduPilotClient, mavlink
from gateway.config import load_config
from altguard_tools.lockstep import World

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05                 # boundary (ceiling 10 - margin 1) + 5 cm
CLAMPED_M = -load_config(None).safety.z_boundary_ned - load_config(None).safety.position_margin_m  # the clamp, 8.75 m
TAKEOFF_M = 3.0
CLIMB_S = 8.0                  # s of full climb-rate demand


def start(world: World) -> ArduPilotClient:
    c = world.client()
    assert isinstance(c, ArduPilotClient)
    c.wait_for_vehicle(30.0)
    return c


def take_off_guided(c: ArduPilotClient) -> None:
    """GUIDED, arm, NAV_TAKEOFF to TAKEOFF_M above home (ArduPilot: param7 relative), wait until there."""
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == GUIDED, 5.0, "GUIDED")
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(c.armed, 5.0, "armed")
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - TAKEOFF_M) < 0.1 and abs(c.vz()) < 0.1, 30.0, f"{TAKEOFF_M:g} m")


def test_climb_rate_full_demand_held_under_the_boundary_then_position_target_clamped(tmp_path: Path) -> None:
    gateway = config("gateway:\n  hover_thrust: auto\n  thrust_semantics: climb_rate\n")
    with World(gateway=gateway, autopilot="ardupilot", log_dir=tmp_path) as w:
        c = start(w)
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
        peak = w.peak_m
    print(f"climb rate 1.0 through the gateway: {climb_end:.3f} m after {CLIMB_S:g} s; "
          f"position target 12 m: held {min(held):.3f}..{max(held):.3f} m; peak {peak:.3f} m")
    assert peak <= LIMIT_M
    assert all(CLAMPED_M - 0.1 <= x <= LIMIT_M - 0.05 for x in held)     # within position_margin below 9 m
    assert interventions(tmp_path) > 50
    assert not any("GUID_OPTIONS" in t for t in texts)            # the gateway agrees with the vehicle


def test_climb_rate_full_demand_flies_through_the_ceiling_without_the_gateway() -> None:
    with World(gateway=None, autopilot="ardupilot") as w:
        c = start(w)
        take_off_guided(c)
        c.wait(lambda: c.height() > 10.2, 15.0, "through the ceiling", tick=c.stream(lambda: c.attitude_target(1.0)))
        peak = w.peak_m
    print(f"climb rate 1.0 straight to the vehicle: peak {peak:.3f} m")
    assert peak > 10.0


def test_guid_options_8_thrust_09_held_under_the_boundary(tmp_path: Path) -> None:
    gateway = config("gateway:\n  hover_thrust: auto\n  thrust_semantics: thrust\n")
    with World(gateway=gateway, autopilot="ardupilot", params=("GUID_OPTIONS=8",), log_dir=tmp_path) as w:
        c = start(w)
        w.run_until(lambda: "MOT_THST_HOVER" in w.status_line(), 30.0, "the gateway to read MOT_THST_HOVER")
        take_off_guided(c)
        c.hold_for(6.0, c.stream(lambda: c.attitude_target(0.9)))
        final = c.height()
        texts = c.texts_since(0.0)
        peak = w.peak_m
    print(f"GUID_OPTIONS=8, thrust 0.9 through the gateway: peak {peak:.3f} m, final {final:.3f} m")
    assert peak <= LIMIT_M and final > 8.5
    assert interventions(tmp_path) > 50
    assert not any("GUID_OPTIONS" in t for t in texts)
