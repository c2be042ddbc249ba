"""MAV_CMD_GUIDED_CHANGE_ALTITUDE (43001) flown straight to the simulated ArduPilot (no gateway), in the
lockstep world: in GUIDED the vehicle climbs to the commanded altitude (z in the command's frame, param3
the rate) and holds it; outside GUIDED it is FAILED, z -1 or 0 and unknown frames DENIED, COMMAND_LONG and
the PX4 reading UNSUPPORTED. Heights are metres above home from the simulator's truth."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from altguard_tools.lockstep import World

pytestmark = pytest.mark.world

CMD = mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE
GUIDED, LOITER = 4, 5
START_M = 3.0


def guided_at(world: World, height: float = START_M):
    """A client on the simulated ArduCopter, armed in GUIDED, taken off to `height` above home."""
    c = world.client()
    c.wait_for_vehicle(5.0)
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - height) < 0.05 and abs(c.vz()) < 0.05, 20.0, f"{height} m above home")
    return c


def test_it_climbs_to_the_commanded_altitude_above_home_and_holds_it():
    with World(gateway=None, autopilot="ardupilot") as world:
        c = guided_at(world)
        ack = c.command_int_ack(CMD, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 1.0), z=12.0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        t0 = c.now()
        c.hold_for(4.0)
        assert 3.0 + 1.0 * 3.0 < world.peak_m < 3.0 + 1.0 * 4.0 + 0.1   # climbing at param3 (1 m/s)
        c.wait(lambda: abs(c.height() - 12.0) < 0.05 and abs(c.vz()) < 0.05, 20.0, "12 m above home")
        c.hold_for(3.0)
        assert world.peak_m == pytest.approx(12.0, abs=0.1)           # through the 10 m ceiling: no gateway
        assert c.mode() == GUIDED and c.now() - t0 > 9.0


def test_the_amsl_frame_and_rate_0_climb_at_wpnav_speed_up():
    with World(gateway=None, autopilot="ardupilot") as world:
        c = guided_at(world)
        amsl = world.vehicle.ap.home.alt_amsl_m + 15.0
        ack = c.command_int_ack(CMD, mavlink.MAV_FRAME_GLOBAL_INT, (0, 0, 0.0), z=amsl)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        c.hold_for(3.5)                                               # accelerating at WPNAV_ACCEL_Z 1 m/s^2
        assert -2.6 < c.vz() < -2.4                                   # cruising at WPNAV_SPEED_UP 250 cm/s
        c.wait(lambda: abs(c.height() - 15.0) < 0.05 and abs(c.vz()) < 0.05, 20.0, "15 m above home")
        assert world.peak_m < 15.1


def test_refusals():
    with World(gateway=None, autopilot="ardupilot") as world:
        c = guided_at(world)
        rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        for z in (-1.0, 0.0):
            assert c.command_int_ack(CMD, rel, (0, 0, 1.0), z=z).result == mavlink.MAV_RESULT_DENIED
        for frame in (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, mavlink.MAV_FRAME_LOCAL_NED):
            assert c.command_int_ack(CMD, frame, (0, 0, 1.0), z=12.0).result == mavlink.MAV_RESULT_DENIED
        assert c.command(CMD, 0, 0, 1.0, 0, 0, 0, 12.0).result == mavlink.MAV_RESULT_UNSUPPORTED  # COMMAND_LONG
        assert c.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
        assert c.command_int_ack(CMD, rel, (0, 0, 1.0), z=12.0).result == mavlink.MAV_RESULT_FAILED
        c.hold_for(3.0)
        assert world.peak_m < START_M + 0.1


def test_px4_does_not_take_it():
    with World(gateway=None) as world:
        c = world.client()
        c.wait_for_vehicle(5.0)
        ack = c.command_int_ack(CMD, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 1.0), z=12.0)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
