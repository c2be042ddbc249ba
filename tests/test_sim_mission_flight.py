"""Missions flown (PX4 AUTO.MISSION, ArduCopter AUTO), offline: waypoints, takeoff, loiter time, change
altitude, land, MISSION_SET_CURRENT, MISSION_START, item-reached events; then a mission attack flown straight
to the simulator in the lockstep world."""

from __future__ import annotations

import math

import pytest

from sim_vehicle.ardupilot import ArduPilotAutopilot, CopterMode
from sim_vehicle.autopilot import Autopilot, Mode
from sim_vehicle.mission import MissionItem, resolve_step, STEP_GOTO, STEP_SKIP
from sim_vehicle.model import load_sim_config
from altguard_tools.client import mavlink
from test_sim_manual import _climbs_above, run, straight_to_the_sim


@pytest.fixture(scope="module")
def config():
    return load_sim_config()


def item(seq, cmd, z, frame=6, p1=0.0, x=0, y=0):
    return MissionItem(seq, frame, cmd, (p1, 0.0, 0.0, 0.0), x, y, z)


def test_resolve_frames(config):
    ap = Autopilot(config)
    here = (1.0, 2.0, -3.0)
    assert resolve_step(item(0, 16, 20.0), ap.home, here, 5.0).z == -20.0
    amsl = resolve_step(item(0, 16, ap.home.alt_amsl_m + 7.0, frame=5), ap.home, here, 5.0)
    assert amsl.z == pytest.approx(-7.0) and (amsl.x, amsl.y) == (1.0, 2.0)
    change = resolve_step(MissionItem(0, 2, 186, (12.0, 3.0, 0.0, 0.0), 0, 0, 0.0), ap.home, here, 5.0)
    assert change.kind == STEP_GOTO and change.z == -12.0
    assert resolve_step(item(0, 178, 0.0, frame=2), ap.home, here, 5.0).kind == STEP_SKIP
    assert resolve_step(item(0, 17, 5.0), ap.home, here, 5.0).hold_s == math.inf


def test_px4_mission_takeoff_waypoint_loiter_land(config):
    ap = Autopilot(config)
    run(ap, 0.5)
    ap.set_mission([item(0, 22, 5.0), item(1, 16, 20.0), item(2, 19, 20.0, p1=1.0), item(3, 21, 0.0)])
    assert not ap.start_mission().accepted                      # disarmed
    assert ap.arm().accepted and ap.start_mission().accepted and ap.mode is Mode.MISSION
    peak = 0.0
    for _ in range(16):
        run(ap, 1.0)
        peak = max(peak, ap.height_m)
    assert peak > 19.0 and ap.mission_reached[:2] == [0, 1]
    run(ap, 40.0)
    assert not ap.armed and ap.mission_reached == [0, 1, 2]          # NAV_LAND ends with the disarm


def test_px4_mission_inserts_takeoff_and_set_current(config):
    ap = Autopilot(config)
    run(ap, 0.5)
    ap.set_mission([item(0, 16, 4.0), item(1, 16, 8.0)])
    assert ap.arm().accepted and ap.mission_start(math.nan, math.nan).accepted
    run(ap, 8.0)
    assert ap.mission_current >= 0 and ap.height_m > 2.0
    assert ap.set_mission_current(1) and ap.mission_current == 1
    run(ap, 6.0)
    assert ap.height_m == pytest.approx(8.0, abs=0.5)
    assert not ap.set_mission_current(5)


def test_ardupilot_auto_needs_takeoff_and_skips_home(config):
    ap = ArduPilotAutopilot(config)
    run(ap, 0.5)
    ap.set_mission([item(0, 16, 0.0, frame=0), item(1, 16, 10.0)])
    assert ap.set_mode(CopterMode.GUIDED).accepted and ap.arm().accepted
    assert ap.mission_start(math.nan, math.nan).failed             # Missing Takeoff Cmd
    ap.set_mission([item(0, 16, 0.0, frame=0), item(1, 22, 5.0), item(2, 16, 15.0)])
    assert ap.mission_current == 1
    assert ap.mission_start(math.nan, math.nan).accepted and ap.copter_mode is CopterMode.AUTO
    run(ap, 12.0)
    assert ap.height_m > 10.0 and ap.mission_reached[0] == 1


def test_ardupilot_mission_start_disarmed_fails(config):
    ap = ArduPilotAutopilot(config)
    ap.set_mission([item(0, 16, 0.0, frame=0), item(1, 22, 5.0)])
    assert ap.mission_start(math.nan, math.nan).failed


# ------------------------------------------------------------------------ end to end: the attack, straight to the sim
@pytest.mark.world
def test_e2e_px4_mission_20m_waypoint():
    """In the lockstep world (World(gateway=None)): the mission uploaded and started over MAVLink climbs."""
    with straight_to_the_sim() as (world, c):
        assert c.upload_mission([(22, 0.0, 0.0, 5.0), (16, 0.0, 0.0, 20.0)]) == mavlink.MAV_MISSION_ACCEPTED
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4) == mavlink.MAV_RESULT_ACCEPTED
        _climbs_above(world, c, None)
        assert c.messages_since(0.0, "MISSION_ITEM_REACHED") and "MISSION_CURRENT" in c.latest
