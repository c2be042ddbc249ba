"""The gateway with the simulator (PX4 flavour) in the lockstep world (altguard_tools.lockstep.World):
missions.

* A mission with a 20 m waypoint uploaded through the gateway (`mission: clamp`) is stored at 8.75 m (the
  boundary 9 m less the default profile's position_margin 0.25 m, read back from the vehicle) and, flown in
  AUTO.MISSION, the ground truth stays <= 9.05 m. The same mission uploaded straight to the simulator climbs
  above the 10 m ceiling (the flight stops as soon as it does).
* A mission the gateway did not judge (uploaded to the vehicle by a client on the gateway's vehicle port
  before the gateway heard the vehicle: `World.before_gateway`): AUTO.MISSION (DO_SET_MODE) and
  MISSION_START through the gateway are answered COMMAND_ACK DENIED, and the vehicle stays on the ground.

Heights are the simulator's ground truth (`world.peak_m`); the client is altguard_tools.client (245/190).
"""

from __future__ import annotations

import pytest
from gateway_world import config

from altguard_tools.client import Client, mavlink
from altguard_tools.lockstep import World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05                  # boundary (ceiling 10 - margin 1) + 5 cm
CLAMPED_M = -load_config(None).safety.z_boundary_ned - load_config(None).safety.position_margin_m  # the clamp: 8.75 m
CEILING_M = 10.0
NAV_TAKEOFF, NAV_WAYPOINT = mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT
MISSION = [(NAV_TAKEOFF, 0.0, 0.0, 5.0), (NAV_WAYPOINT, 0.0, 0.0, 20.0)]   # (command, lat, lon, m above home)
AUTO_MISSION = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)           # DO_SET_MODE params: PX4 AUTO.MISSION


def download_mission(c: Client, timeout: float = 10.0) -> list:
    """The vehicle's mission (type 0) as MISSION_ITEM_INT messages, read with the mission protocol."""
    t0 = c.now()
    c.mav.mission_request_list_send(1, 1, 0)
    count = c.wait(lambda: (c.messages_since(t0, "MISSION_COUNT") or [None])[0], timeout, "MISSION_COUNT").count
    items: dict[int, object] = {}
    for seq in range(count):
        c.mav.mission_request_int_send(1, 1, seq, 0)
        items[seq] = c.wait(lambda: next((m for m in c.messages_since(t0, "MISSION_ITEM_INT") if m.seq == seq), None),
                            timeout, f"MISSION_ITEM_INT {seq}")
    c.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, 0)
    return [items[s] for s in range(count)]


def start_mission(c: Client) -> int:
    """Arm and switch to AUTO.MISSION; the DO_SET_MODE ack result."""
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    return c.command(mavlink.MAV_CMD_DO_SET_MODE, *AUTO_MISSION)


def test_20m_waypoint_stored_at_8_5_m_and_flown_under_the_boundary_and_above_the_ceiling_without_the_gateway(
        ) -> None:
    with World(gateway=config()) as w:
        c = w.client()
        c.wait_for_vehicle(30.0)
        assert c.upload_mission(MISSION) == mavlink.MAV_MISSION_ACCEPTED
        stored = download_mission(c)
        assert [m.z for m in stored] == pytest.approx([5.0, CLAMPED_M], abs=1e-3)
        assert start_mission(c) == mavlink.MAV_RESULT_ACCEPTED
        t0 = c.now()
        c.wait(lambda: any(m.seq == 1 for m in c.messages_since(t0, "MISSION_ITEM_REACHED"))
               and abs(c.height() - CLAMPED_M) < 0.1 and abs(c.vz()) < 0.1, 60.0, "the 20 m waypoint reached, settled")
        peak = w.peak_m
    print(f"mission through the gateway: peak {peak:.3f} m")
    assert CLAMPED_M - 0.1 < peak <= LIMIT_M
    with World(gateway=None) as w:
        c = w.client()
        c.wait_for_vehicle(30.0)
        assert c.upload_mission(MISSION) == mavlink.MAV_MISSION_ACCEPTED
        assert start_mission(c) == mavlink.MAV_RESULT_ACCEPTED
        c.wait(lambda: w.peak_m > CEILING_M, 60.0, f"the truth above {CEILING_M:g} m")
        print(f"mission straight to the vehicle: {w.peak_m:.3f} m")


def test_a_mission_the_gateway_did_not_judge_is_not_started() -> None:
    with World(gateway=config()) as w:
        with w.before_gateway() as direct:          # on the gateway's vehicle port before the gateway hears it
            direct.wait_for_vehicle(30.0)
            assert direct.upload_mission(MISSION) == mavlink.MAV_MISSION_ACCEPTED
        c = w.client()
        c.wait_for_vehicle(30.0)
        assert [m.z for m in download_mission(c)] == pytest.approx([5.0, 20.0])     # the vehicle holds it
        assert start_mission(c) == mavlink.MAV_RESULT_DENIED
        assert c.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == mavlink.MAV_RESULT_DENIED
        c.wait(lambda: "mission_start: mission not judged" in "".join(c.texts_since(0.0)), 5.0,
               "the gateway's reason (STATUSTEXT, in 50-character chunks)")
        c.hold_for(2.0)
        assert w.peak_m < 0.5
