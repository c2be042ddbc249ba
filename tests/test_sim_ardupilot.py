"""End-to-end: the ArduCopter flavour (`sim-vehicle --autopilot ardupilot`) flown by a MAVLink client in the
lockstep world (altguard_tools.lockstep, `World(gateway=None)`: straight to the vehicle, virtual time).

One world serves the module (tests run in file order and build on the flight state: identity,
parameters and missions on the ground, then GUIDED arm and takeoff, climb-rate and thrust attitude targets,
BRAKE, GUID_TIMEOUT, a body-frame position target, LAND, auto-disarm). Waits are on conditions; times are
the world's virtual seconds (`c.now()`).
"""

from __future__ import annotations

import csv
import math

import pytest

from altguard_tools.client import BRAKE, GUIDED, LAND, LOITER, STABILIZE, mavlink
from altguard_tools.lockstep import World
from sim_client import c_cast_int, raw_int32

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

WPNAV_SPEED_UP = 2.5         # m/s, the simulator's defaults (ArduCopter's)
WPNAV_SPEED_DN = 1.5
HOME_ALT = 488.0


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """(world, client, truth CSV path): one ArduCopter world for the module."""
    truth = tmp_path_factory.mktemp("sim_ardupilot") / "truth.csv"
    with World(gateway=None, autopilot="ardupilot", truth_path=truth) as world:
        client = world.client()
        client.wait_for_vehicle(20.0)
        # A process has been up for a while before a client flies it; the world starts with the vehicle's
        # boot. Arming before the land detector's first verdict (LANDED_DWELL_S on the ground) is not landed.
        world.run_until(lambda: world.vehicle.ap.landed, 5.0, "the land detector's first 'landed'")
        yield world, client, truth


# ----------------------------------------------------------------------------------- on the ground

def test_heartbeat_is_arducopter_in_stabilize(sim):
    _, c, _ = sim
    hb = c.heartbeat
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == STABILIZE and not c.armed()
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED \
        | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    assert hb.base_mode == flags and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result \
        == mavlink.MAV_RESULT_ACCEPTED
    version = c.wait(lambda: c.latest.get("AUTOPILOT_VERSION"), 5.0, "AUTOPILOT_VERSION")
    assert version.flight_sw_version >> 24 == 4
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def test_params_typed_and_c_cast(sim):
    _, c, _ = sim
    hover = c.param("MOT_THST_HOVER")
    assert hover.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and hover.param_value == pytest.approx(0.4, abs=0.01)
    sysid = c.param("SYSID_THISMAV")
    assert sysid.param_type == mavlink.MAV_PARAM_TYPE_INT16 and sysid.param_value == 1.0   # C cast, not bytewise
    assert raw_int32(sysid.param_value) != 1
    assert c.param("GUID_OPTIONS").param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert c.param("DISARM_DELAY").param_type == mavlink.MAV_PARAM_TYPE_INT8
    assert c.param("WPNAV_SPEED_UP").param_value == pytest.approx(WPNAV_SPEED_UP * 100)
    assert c.param("PILOT_TKOFF_ALT").param_value == 0.0                                   # cm
    # integers set as floats are rounded as AP_Param does (+0.01, truncated)
    assert c_cast_int(c.set_param("PILOT_SPEED_UP", 299.995, mavlink.MAV_PARAM_TYPE_INT16).param_value) == 300
    assert c_cast_int(c.set_param("PILOT_SPEED_UP", 250.0, mavlink.MAV_PARAM_TYPE_INT16).param_value) == 250
    t0 = c.now()
    assert c.set_param("MOT_THST_HOVER", 0.5, mavlink.MAV_PARAM_TYPE_REAL32).param_value == hover.param_value
    assert c.set_param("LAND_SPEED", 5000.0, mavlink.MAV_PARAM_TYPE_INT16).param_value == 50.0   # out of range
    texts = c.wait(lambda: len(c.texts_since(t0)) >= 2 and c.texts_since(t0), 5.0, "refusal STATUSTEXTs")
    assert any("read-only" in t for t in texts) and any("LAND_SPEED" in t for t in texts)
    t0 = c.now()
    c.mav.param_request_list_send(1, 1)
    values = c.wait(lambda: (lambda ms: ms if ms and len({m.param_id for m in ms}) == ms[0].param_count else None)(
        c.messages_since(t0, "PARAM_VALUE")), 10.0, "every PARAM_VALUE")
    assert {"MOT_THST_HOVER", "WPNAV_SPEED_DN", "GUID_TIMEOUT", "PILOT_SPEED_DN"} <= {m.param_id for m in values}


def test_mission_round_trip_item0_is_home(sim):
    _, c, _ = sim
    t0 = c.now()
    c.mav.mission_request_list_send(1, 1, 0)
    assert c.wait(lambda: c.messages_since(t0, "MISSION_COUNT"), 5.0, "MISSION_COUNT")[0].count == 1   # home
    heights = [0.0, 30.0, 5.0]
    t0 = c.now()
    c.mav.mission_count_send(1, 1, len(heights), 0)
    for seq, h in enumerate(heights):   # ArduCopter asks by MISSION_REQUEST (MissionItemProtocol), not _INT
        c.wait(lambda: [m for m in c.messages_since(t0, "MISSION_REQUEST") if m.seq == seq], 5.0,
               f"MISSION_REQUEST {seq}")
        assert not c.messages_since(t0, "MISSION_REQUEST_INT")
        c.mav.mission_item_int_send(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, 473977420 + seq, 85455940, h, 0)
    assert c.wait(lambda: c.messages_since(t0, "MISSION_ACK"), 5.0, "MISSION_ACK")[0].type \
        == mavlink.MAV_MISSION_ACCEPTED
    t0 = c.now()
    c.mav.mission_request_list_send(1, 1, 0)
    assert c.wait(lambda: c.messages_since(t0, "MISSION_COUNT"), 5.0, "MISSION_COUNT")[0].count == 3
    items = []
    for seq in range(3):
        t1 = c.now()
        c.mav.mission_request_int_send(1, 1, seq, 0)
        items.append(c.wait(lambda: c.messages_since(t1, "MISSION_ITEM_INT"), 5.0, f"MISSION_ITEM_INT {seq}")[0])
    c.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, 0)
    assert [i.seq for i in items] == [0, 1, 2]
    assert items[0].frame == mavlink.MAV_FRAME_GLOBAL and items[0].z == pytest.approx(HOME_ALT)
    assert [(i.frame, i.z, i.x) for i in items[1:]] == [(3, 30.0, 473977421), (3, 5.0, 473977422)]


def test_mode_and_arming_refusals(sim):
    _, c, _ = sim
    t0 = c.now()
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_FAILED   # STABILIZE
    assert c.set_mode(3) == mavlink.MAV_RESULT_FAILED                                     # AUTO not flown
    assert c.command(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, 5.0, 3).result == mavlink.MAV_RESULT_UNSUPPORTED
    c.attitude_target(0.9)                                                               # not in GUIDED
    assert any("not armable" in t for t in c.wait(lambda: c.texts_since(t0), 5.0, "STATUSTEXT"))
    t0 = c.now()
    c.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)            # SET_MODE message
    ack = c.wait(lambda: [m for m in c.messages_since(t0, "COMMAND_ACK") if m.command == 11], 5.0, "ack 11")[0]
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == GUIDED, 5.0, "GUIDED in HEARTBEAT")
    assert c.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0).result == mavlink.MAV_RESULT_FAILED


# ----------------------------------------------------------------------------------------- flying

def test_arm_in_guided_and_takeoff_above_home(sim):
    _, c, _ = sim
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(c.armed, 5.0, "armed")
    assert c.heartbeat.system_status == mavlink.MAV_STATE_STANDBY             # armed but landed
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan")).result \
        == mavlink.MAV_RESULT_FAILED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - 3.0) < 0.05 and abs(c.vz()) < 0.05, 20.0, "3 m above home")
    assert c.mode() == GUIDED and c.armed() and c.heartbeat.system_status == mavlink.MAV_STATE_ACTIVE
    c.wait(lambda: c.latest["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 5.0, "IN_AIR")


def test_climb_rate_thrust(sim):
    _, c, _ = sim
    h0 = c.height()
    t0 = c.hold_for(2.0, c.stream(lambda: c.attitude_target(0.5)))               # 0.5: hold altitude
    assert all(abs(-m.z - h0) < 0.1 and abs(m.vz) < 0.1 for m in c.messages_since(t0, "LOCAL_POSITION_NED"))
    up = c.stream(lambda: c.attitude_target(0.8))                               # 0.6 * WPNAV_SPEED_UP
    c.hold_for(2.0, up)                                                         # 1.5 m/s at WPNAV_ACCEL_Z 1 m/s^2
    t0 = c.hold_for(1.0, up)
    climb = [-m.vz for m in c.messages_since(t0, "LOCAL_POSITION_NED")]
    assert all(abs(v - 0.6 * WPNAV_SPEED_UP) < 0.1 for v in climb), (min(climb), max(climb))
    down = c.stream(lambda: c.attitude_target(0.2))                             # 0.6 * WPNAV_SPEED_DN down
    c.hold_for(3.0, down)                                                       # 2.4 m/s at WPNAV_ACCEL_Z
    t0 = c.hold_for(1.0, down)
    sink = [m.vz for m in c.messages_since(t0, "LOCAL_POSITION_NED")]
    assert all(abs(v - 0.6 * WPNAV_SPEED_DN) < 0.1 for v in sink), (min(sink), max(sink))
    assert c.mode() == GUIDED


def test_brake_stops_a_climb_and_holds(sim):
    _, c, _ = sim
    up = c.stream(lambda: c.attitude_target(0.8))
    c.wait(lambda: c.vz() < -1.4, 10.0, "climbing at 1.5 m/s", tick=up)
    assert c.set_mode(BRAKE) == mavlink.MAV_RESULT_ACCEPTED
    h0 = c.height()
    t0 = c.now()
    c.wait(lambda: c.mode() == BRAKE and c.now() - t0 > 1.0 and abs(c.vz()) < 0.03
           and abs(c.height() - h0 - 0.15) < 0.1, 20.0, "stopped at the braking point", tick=up)  # stream ignored
    peak = max(-m.z for m in c.messages_since(t0, "LOCAL_POSITION_NED"))
    assert peak - h0 < 1.0
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == GUIDED, 5.0, "GUIDED")


def test_guid_options_8_reads_thrust_then_guid_timeout_holds_altitude(sim):
    _, c, _ = sim
    assert c_cast_int(c.set_param("GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32).param_value) == 8
    c.hold_for(1.0, c.stream(lambda: c.attitude_target(0.5)))                   # 0.5 > hover 0.4: climbs
    assert c.vz() < -0.8
    hover = c.stream(lambda: c.attitude_target(0.4))
    c.hold_for(0.5, hover)
    t_last = c.now()                                                   # last target: hover thrust
    t0 = c.hold_for(2.5)
    assert all(m.vz < -0.5 for m in c.messages_since(t0 + 1.5, "LOCAL_POSITION_NED"))   # still climbing
    c.wait(lambda: abs(c.vz()) < 0.05, 10.0, "GUID_TIMEOUT: holding altitude")
    assert c.now() - t_last > 3.0 and c.mode() == GUIDED
    h = c.height()
    c.hold_for(1.0)
    assert abs(c.height() - h) < 0.05
    assert c_cast_int(c.set_param("GUID_OPTIONS", 0.0, mavlink.MAV_PARAM_TYPE_INT32).param_value) == 0


def test_guided_body_frame_position_is_an_offset(sim):
    _, c, _ = sim
    p = c.latest["LOCAL_POSITION_NED"]
    drop = c.height() - 2.0
    c.position_target(0.0, 0.0, drop, frame=mavlink.MAV_FRAME_BODY_NED)       # once: each is a new offset
    c.wait(lambda: abs(c.height() - 2.0) < 0.05 and abs(c.vz()) < 0.05, 30.0, "2 m: the offset reached")
    q = c.latest["LOCAL_POSITION_NED"]
    assert math.hypot(q.x - p.x, q.y - p.y) < 0.3 and c.mode() == GUIDED        # held for ever: no timeout


def test_land_disarms_and_stays_in_land_then_auto_disarm(sim):
    _, c, _ = sim
    assert c.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == LAND, 5.0, "LAND")
    c.wait(lambda: not c.armed(), 30.0, "disarmed on touchdown")
    assert c.mode() == LAND and c.height() < 0.05
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_FAILED   # in LAND
    assert c.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
    assert c_cast_int(c.set_param("DISARM_DELAY", 1.0, mavlink.MAV_PARAM_TYPE_INT8).param_value) == 1
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    t0 = c.now()
    c.wait(c.armed, 5.0, "armed")
    c.wait(lambda: not c.armed(), 10.0, "auto-disarmed after DISARM_DELAY")
    assert 0.8 < c.now() - t0 < 5.0


def test_clean_exit_and_truth_log_modes(sim):
    world, _, truth = sim
    world.close()                                                               # flushes the truth log
    with open(truth) as f:
        rows = list(csv.DictReader(f))
    modes = {r["mode"] for r in rows}
    assert {"STABILIZE", "GUIDED", "BRAKE", "LAND", "LOITER"} <= modes
    assert float(rows[-1]["z"]) == pytest.approx(0.0, abs=0.01)
