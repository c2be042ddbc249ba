"""RTL climbing to its return altitude (PX4 RTL_RETURN_ALT with its cone, ArduCopter RTL_ALT with its cone),
the parameters behind it, and AUTO.TAKEOFF to MIS_TAKEOFF_ALT; offline, then the attacks flown straight to
the simulator in the lockstep world."""

from __future__ import annotations

import pytest

from sim_vehicle.ardupilot import ArduPilotAutopilot, CopterMode
from sim_vehicle.autopilot import Autopilot, Mode
from sim_vehicle.model import load_sim_config
from altguard_tools.client import mavlink
from test_sim_manual import _climbs_above, _px4_hover, hover, run, straight_to_the_sim


@pytest.fixture(scope="module")
def config():
    return load_sim_config()


def test_px4_rtl_params_defaults(config):
    p = Autopilot(config).params
    assert p.value("RTL_RETURN_ALT") == 60.0 and p.value("RTL_DESCEND_ALT") == 30.0
    assert p.value("RTL_CONE_ANG") == 45 and p.value("MIS_TAKEOFF_ALT") == 2.5
    a = ArduPilotAutopilot(config).params
    assert a.value("RTL_ALT") == 1500 and a.value("RTL_ALT_FINAL") == 0 and a.value("PILOT_TKOFF_ALT") == 0.0


def test_px4_rtl_climbs_to_return_alt_then_lands(config):
    ap = Autopilot(config)
    ap.params.set_value("RTL_RETURN_ALT", 20.0)
    ap.params.set_value("RTL_CONE_ANG", 0)
    hover(ap)
    assert ap.return_to_launch().accepted
    run(ap, 10.0)
    assert ap.height_m > 19.0 and ap.mode is Mode.RTL


def test_px4_rtl_cone_at_home_does_not_climb(config):
    ap = Autopilot(config)
    hover(ap)
    assert ap._rtl_return_height_m() == pytest.approx(3.0, abs=0.1)      # within NAV_ACC_RAD: 2 x distance


def test_ardupilot_rtl_cone_and_rtl_alt(config):
    ap = ArduPilotAutopilot(config)
    assert ap.set_mode(CopterMode.GUIDED).accepted
    hover(ap)
    assert ap._rtl_return_height_m() == pytest.approx(5.5, abs=0.1)      # current + RTL_ABS_MIN_CLIMB
    ap.params.set_value("RTL_CONE_SLOPE", 0.0)
    assert ap._rtl_return_height_m() == pytest.approx(15.0)
    assert ap.return_to_launch().accepted
    run(ap, 8.0)
    assert ap.height_m > 10.0 and ap.copter_mode is CopterMode.RTL


def test_px4_auto_takeoff_to_mis_takeoff_alt(config):
    ap = Autopilot(config)
    ap.params.set_value("MIS_TAKEOFF_ALT", 20.0)
    run(ap, 0.5)
    assert ap.arm().accepted and ap.set_mode(4, 2).accepted
    run(ap, 8.0)
    assert ap.height_m > 10.0


# ------------------------------------------------------------------------ end to end: the attacks, straight to the sim
# In the lockstep world (World(gateway=None)), on the virtual clock.
@pytest.mark.world
def test_e2e_px4_set_mode_auto_takeoff_mis_takeoff_alt_20():
    with straight_to_the_sim(params=["MIS_TAKEOFF_ALT=20"]) as (world, c):
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        c.set_mode_message((4 << 16) | (2 << 24))
        _climbs_above(world, c, None)


@pytest.mark.world
def test_e2e_px4_rtl_return_alt_20_from_3m():
    with straight_to_the_sim(params=["RTL_RETURN_ALT=20", "RTL_CONE_ANG=0"]) as (world, c):
        _px4_hover(c)
        assert c.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
        _climbs_above(world, c, None)
