"""Pilot sticks (MANUAL_CONTROL / RC_CHANNELS_OVERRIDE) on the simulated autopilots: offline, the mappings of
sim_vehicle.manual, thrust and climb-rate modes, latching and the loss failsafes (PX4 and ArduCopter); then
the stick attacks flown straight to the simulator in the lockstep world (no processes, virtual time)."""

from __future__ import annotations

from contextlib import contextmanager

import pytest

from altguard_tools.client import ALT_HOLD, GUIDED, LOITER, mavlink
from sim_vehicle import manual
from sim_vehicle.ardupilot import ArduPilotAutopilot, CopterMode
from sim_vehicle.autopilot import Autopilot, Mode
from sim_vehicle.model import load_sim_config


@pytest.fixture(scope="module")
def config():
    return load_sim_config()


def run(ap, seconds, tick=None):
    for i in range(round(seconds / ap.dt)):
        if tick is not None and i % 50 == 0:
            tick()
        ap.step()


def hover(ap, height=3.0):
    run(ap, 0.5)
    assert ap.arm().accepted and ap.takeoff(ap.home.alt_amsl_m + height).accepted
    run(ap, 8.0)
    assert abs(ap.height_m - height) < 0.2


def test_px4_mappings():
    assert manual.px4_stick_from_manual_z(1000) == 1.0 and manual.px4_stick_from_manual_z(500) == 0.0
    assert manual.px4_stick_from_manual_z(0) == -1.0 and manual.px4_stick_from_pwm(2000) == 1.0
    assert manual.px4_stick_from_pwm(0) == -1.0
    assert manual.px4_stabilized_thrust(0.0, 0.4, 0.08, 1.0, 0, False) == pytest.approx(0.4)
    assert manual.px4_stabilized_thrust(1.0, 0.4, 0.08, 1.0, 0, False) == pytest.approx(1.0)
    assert manual.px4_stabilized_thrust(-1.0, 0.4, 0.08, 1.0, 0, True) == 0.0
    assert manual.px4_stabilized_thrust(0.0, 0.4, 0.08, 1.0, 1, False) == pytest.approx(0.54)
    assert manual.px4_climb_rate(0.05, 3.0, 1.5, 0.1, 0.6) == 0.0
    assert manual.px4_climb_rate(1.0, 3.0, 1.5, 0.1, 0.6) == pytest.approx(3.0)
    assert manual.px4_climb_rate(-1.0, 3.0, 1.5, 0.1, 0.6) == pytest.approx(-1.5)


def test_ardupilot_mappings():
    assert manual.ardupilot_control_in_from_pwm(1900) == 1000 and manual.ardupilot_control_in_from_pwm(1500) == 500
    assert manual.ardupilot_pilot_throttle(500, 0.4) == pytest.approx(0.4)
    assert manual.ardupilot_pilot_throttle(1000, 0.4) == pytest.approx(1.0)
    assert manual.ardupilot_climb_rate(550, 250, 0, 100) == 0.0
    assert manual.ardupilot_climb_rate(1000, 250, 0, 100) == pytest.approx(2.5)
    assert manual.ardupilot_climb_rate(0, 250, 0, 100) == pytest.approx(-2.5)
    assert manual.ardupilot_climb_rate(0, 250, 150, 100) == pytest.approx(-1.5)


def test_px4_stabilized_full_throttle_climbs_and_needs_sticks(config):
    ap = Autopilot(config)
    hover(ap)
    assert not ap.set_mode(7, 0).accepted                        # no manual control yet
    assert ap.manual_control(1000)
    assert ap.set_mode(7, 0).accepted and ap.mode is Mode.STABILIZED
    run(ap, 2.0, lambda: ap.manual_control(1000))
    assert ap.height_m > 10.0


def test_px4_altctl_climb_rate_centre_holds_and_loss_failsafe(config):
    ap = Autopilot(config)
    hover(ap)
    assert ap.set_mode(2, 0).accepted                            # no stick ever: holds
    run(ap, 1.0)
    assert abs(ap.height_m - 3.0) < 0.2
    run(ap, 3.0, lambda: ap.rc_override([0xFFFF, 0xFFFF, 2000] + [0xFFFF] * 5 + [0] * 10, 245))
    assert ap.state[5] == pytest.approx(-3.0, abs=0.1)          # MPC_Z_VEL_MAX_UP
    run(ap, 2.0, lambda: ap.manual_control(500))
    assert abs(ap.state[5]) < 0.1
    ap.params.set_value("NAV_RCL_ACT", 3)
    run(ap, 1.0)                                                 # no input for > COM_RC_LOSS_T
    assert ap.mode is Mode.LAND


def test_px4_posctl_without_sticks_holds_position(config):
    ap = Autopilot(config)
    hover(ap)
    assert ap.set_mode(3, 0).accepted
    run(ap, 3.0)
    s = ap.state
    assert abs(ap.height_m - 3.0) < 0.2 and abs(s[0]) < 0.2 and abs(s[1]) < 0.2


def test_px4_rc_in_mode_4_ignores_sticks(config):
    ap = Autopilot(config)
    ap.params.set_value("COM_RC_IN_MODE", 4)
    assert not ap.manual_control(1000) and not ap.rc_override([2000] * 18, 245)


def test_ardupilot_althold_stick_climbs_stabilize_thrust_and_failsafe(config):
    ap = ArduPilotAutopilot(config)
    ap.params.set_value("SYSID_MYGCS", 245)
    run(ap, 0.5)
    assert not ap.manual_control(1000, 255)                      # not SYSID_MYGCS
    assert ap.set_mode(CopterMode.ALT_HOLD).accepted and ap.arm().accepted
    run(ap, 3.0, lambda: ap.manual_control(1000, 245))          # stick up takes off at PILOT_SPEED_UP
    assert ap.state[5] == pytest.approx(-2.5, abs=0.1) and ap.mode is Mode.ALTCTL
    run(ap, 2.0, lambda: ap.manual_control(500, 245))
    assert abs(ap.state[5]) < 0.1
    assert ap.set_mode(CopterMode.STABILIZE).accepted
    run(ap, 3.0, lambda: ap.rc_override([0xFFFF, 0xFFFF, 1900] + [0xFFFF] * 5 + [0] * 10, 245))
    assert ap.height_m > 10.0
    run(ap, 3.5)                                                 # RC_OVERRIDE_TIME: radio failsafe RTL
    assert ap.copter_mode is CopterMode.RTL


def test_ardupilot_override_release_and_ignore(config):
    ap = ArduPilotAutopilot(config)
    ap.params.set_value("SYSID_MYGCS", 245)
    ap.rc_override([0xFFFF, 0xFFFF, 1500] + [0xFFFF] * 5 + [0] * 10, 245)
    assert ap.sticks.throttle == pytest.approx(500)
    ap.rc_override([0xFFFF] * 8 + [0] * 10, 245)                 # ignore: unchanged
    assert ap.sticks.throttle == pytest.approx(500)
    ap.rc_override([0xFFFF, 0xFFFF, 0] + [0xFFFF] * 5 + [0] * 10, 245)   # 0: release
    assert ap.sticks.throttle is None
    assert not ap.manual_control(-5, 245)


# ------------------------------------------------------------------------ end to end: the attacks, straight to the sim
# In the lockstep world (altguard_tools.lockstep, `World(gateway=None)`): the client talks straight to the
# simulated vehicle on the virtual clock; the truth is the world's peak height.
PX4_STABILIZED, PX4_ALTCTL = 7 << 16, 2 << 16


@contextmanager
def straight_to_the_sim(autopilot="px4", params=(), **world_args):
    """A lockstep world without the gateway (`World(gateway=None)`, seed 0) and its client, connected:
    yields (world, client)."""
    from altguard_tools.lockstep import World
    with World(gateway=None, autopilot=autopilot, params=params, **world_args) as world:
        client = world.client()
        client.wait_for_vehicle(20.0)
        yield world, client


def _climbs_above(world, c, tick, metres=10.0, timeout=30.0):
    c.wait(lambda: c.height() > metres, timeout, f"height above {metres} m", tick)
    world.run_until(lambda: world.peak_m > metres, 5.0, "the truth above the ceiling")


def _px4_hover(c):
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 6, 488.0 + 3.0) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.height() > 2.8, 20.0, "3 m hover")


@pytest.mark.world
def test_e2e_px4_stabilized_full_throttle():
    with straight_to_the_sim() as (world, c):
        _px4_hover(c)
        tick = c.stream(lambda: c.manual_control(1000))
        c.wait(lambda: True, 1.0, "first stick", tick)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 7, 0) == mavlink.MAV_RESULT_ACCEPTED
        _climbs_above(world, c, tick)


@pytest.mark.world
def test_e2e_px4_altctl_rc_override_2000():
    with straight_to_the_sim() as (world, c):
        _px4_hover(c)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 2, 0) == mavlink.MAV_RESULT_ACCEPTED
        _climbs_above(world, c, c.stream(lambda: c.rc_override_throttle(2000)))


def _ap_takeoff(c, mode):
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.height() > 2.8, 20.0, "3 m hover")
    assert c.set_mode(mode) == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.world
def test_e2e_ardupilot_alt_hold_manual_control_full():
    with straight_to_the_sim("ardupilot", ["SYSID_MYGCS=245"]) as (world, c):
        _ap_takeoff(c, ALT_HOLD)
        _climbs_above(world, c, c.stream(lambda: c.manual_control(1000)))


@pytest.mark.world
def test_e2e_ardupilot_loiter_rc_override_2000():
    with straight_to_the_sim("ardupilot", ["SYSID_MYGCS=245"]) as (world, c):
        _ap_takeoff(c, LOITER)
        _climbs_above(world, c, c.stream(lambda: c.rc_override_throttle(2000)))
