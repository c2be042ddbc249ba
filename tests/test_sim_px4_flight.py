"""End-to-end: the PX4 flavour of the simulated vehicle flown by a MAVLink client in the lockstep world
(altguard_tools.lockstep, `World(gateway=None)`: straight to the vehicle, one virtual clock).

One world serves the whole module (tests run in file order and build on each other's flight state:
identity and protocol checks on the ground, then arm, takeoff, offboard, setpoint loss, land). Every wait
is on a condition with a generous timeout; times are the world's virtual seconds (`c.now()`). The
`sim-vehicle` command line over real UDP is tests/test_sim_e2e.py.
"""

from __future__ import annotations

import csv
import math
import random
import struct

import pytest

from altguard_tools.client import POSITION_MASK, SETPOINT_PERIOD_S, mavlink
from altguard_tools.lockstep import World
from sim_vehicle.cli import status_line

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

HOLD = (4 << 16) | (3 << 24)
TAKEOFF = (4 << 16) | (2 << 24)
LAND = (4 << 16) | (6 << 24)
OFFBOARD = 6 << 16
VELOCITY_MASK = 7 | 448 | 1024 | 2048  # velocity only: position, acceleration, yaw, yaw rate ignored


class Streamer:
    """Calls `send()` every SETPOINT_PERIOD_S of `clock` when ticked (used as the `tick` of Client.wait)."""

    def __init__(self, clock, send) -> None:
        self.clock = clock
        self.send = send
        self.last = -math.inf

    def __call__(self) -> None:
        if self.clock() - self.last >= SETPOINT_PERIOD_S:
            self.last = self.clock()
            self.send()


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """(world, client, truth CSV path): one PX4 world for the module."""
    truth = tmp_path_factory.mktemp("sim_px4") / "truth.csv"
    with World(gateway=None, truth_path=truth) as world:
        client = world.client()
        client.wait_for_vehicle(20.0)
        yield world, client, truth


# ----------------------------------------------------------------------------------- on the ground

def test_heartbeat_identity_and_version(sim):
    _, c, _ = sim
    hb = c.heartbeat
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not c.armed() and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert c.mode() == HOLD
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) \
        == mavlink.MAV_RESULT_ACCEPTED
    version = c.wait(lambda: c.latest.get("AUTOPILOT_VERSION"), 5.0, "AUTOPILOT_VERSION")
    for cap in ("MAVLINK2", "PARAM_FLOAT", "PARAM_ENCODE_BYTEWISE", "COMMAND_INT", "SET_ATTITUDE_TARGET",
                "SET_POSITION_TARGET_LOCAL_NED", "MISSION_INT"):
        assert version.capabilities & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    c.wait(lambda: all(k in c.latest for k in ("ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT",
                                                "HOME_POSITION", "EXTENDED_SYS_STATE", "SYS_STATUS",
                                                "GPS_RAW_INT")), 10.0, "every telemetry stream")
    assert c.latest["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert c.command(mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 1.0) == mavlink.MAV_RESULT_UNSUPPORTED


def test_params_float_and_int32_bytewise(sim):
    _, c, _ = sim
    hover = c.param("MPC_THR_HOVER")
    assert hover.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and 0.39 < hover.param_value < 0.41
    assert c.param("COM_OF_LOSS_T").param_value == pytest.approx(0.5)
    assert c.param("MIS_TAKEOFF_ALT").param_value == pytest.approx(2.5)
    sysid = c.param("MAV_SYS_ID")
    assert sysid.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    # float round trip
    v = c.set_param_raw("MIS_TAKEOFF_ALT", struct.pack("<f", 3.25), mavlink.MAV_PARAM_TYPE_REAL32)
    assert v.param_value == pytest.approx(3.25)
    assert c.param("MIS_TAKEOFF_ALT").param_value == pytest.approx(3.25)
    # INT32 round trip, bytewise as PX4 encodes it
    v = c.set_param_raw("COM_RC_IN_MODE", struct.pack("<i", 1), mavlink.MAV_PARAM_TYPE_INT32)
    assert v.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 1
    # read-only: the value is echoed unchanged
    v = c.set_param_raw("MPC_THR_HOVER", struct.pack("<f", 0.7), mavlink.MAV_PARAM_TYPE_REAL32)
    assert v.param_value == pytest.approx(hover.param_value)
    # the full list
    t0 = c.now()
    c.mav.param_request_list_send(1, 1)
    values = c.wait(lambda: (lambda ms: ms if ms and len({m.param_id for m in ms}) == ms[0].param_count else None)(
        c.messages_since(t0, "PARAM_VALUE")), 10.0, "every PARAM_VALUE")
    names = {m.param_id for m in values}
    assert {"MPC_THR_HOVER", "MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MAV_SYS_ID", "NAV_DLL_ACT"} <= names


def test_ftp_nak_mission_handshake_and_intervals(sim):
    _, c, _ = sim
    t0 = c.now()
    request = struct.pack("<HBBBBBBI", 7, 0, 4, 0, 0, 0, 0, 0) + b"@PARAM/param.pck\x00"   # OpenFileRO
    c.mav.file_transfer_protocol_send(0, 1, 1, list(request) + [0] * (251 - len(request)))
    ftp = c.wait(lambda: c.messages_since(t0, "FILE_TRANSFER_PROTOCOL"), 5.0, "FTP reply")[0]
    seq, _session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(ftp.payload))
    assert (seq, opcode, size, req_opcode) == (8, 129, 1, 4)
    # mission: empty list, then an upload of two items, then a download of the count
    t0 = c.now()
    c.mav.mission_request_list_send(1, 1, 0)
    assert c.wait(lambda: c.messages_since(t0, "MISSION_COUNT"), 5.0, "MISSION_COUNT")[0].count == 0
    t0 = c.now()
    c.mav.mission_count_send(1, 1, 2, 0)
    for seq in range(2):
        req = c.wait(lambda: [m for m in c.messages_since(t0, "MISSION_REQUEST_INT") if m.seq == seq], 5.0,
                     f"MISSION_REQUEST_INT {seq}")[0]
        assert req.target_system == 245
        c.mav.mission_item_int_send(1, 1, seq, 6, 16, 0, 1, 0, 0, 0, float("nan"), 473977420, 85455940, 5.0, 0)
    ack = c.wait(lambda: c.messages_since(t0, "MISSION_ACK"), 5.0, "MISSION_ACK")[0]
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    t0 = c.now()
    c.mav.mission_request_list_send(1, 1, 0)
    assert c.wait(lambda: c.messages_since(t0, "MISSION_COUNT"), 5.0, "MISSION_COUNT")[0].count == 2
    # message intervals: disable GPS_RAW_INT, then HOME_POSITION at 20 Hz
    gps = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gps, -1) == mavlink.MAV_RESULT_ACCEPTED
    t0 = c.now()
    c.wait(lambda: c.now() - t0 > 1.5, 5.0, "1.5 s")
    assert not c.messages_since(t0 + 0.3, "GPS_RAW_INT")
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gps, 0) == mavlink.MAV_RESULT_ACCEPTED
    home = mavlink.MAVLINK_MSG_ID_HOME_POSITION
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, home, 50_000) == mavlink.MAV_RESULT_ACCEPTED
    t0 = c.now()
    c.wait(lambda: len(c.messages_since(t0, "HOME_POSITION")) >= 10, 5.0, "HOME_POSITION at 20 Hz")
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, home, 0) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000) == mavlink.MAV_RESULT_DENIED


def test_denied_paths(sim):
    _, c, _ = sim
    t0 = c.now()
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_DENIED   # no setpoint stream
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7) == mavlink.MAV_RESULT_DENIED  # disarmed
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4) == mavlink.MAV_RESULT_DENIED   # AUTO.MISSION
    texts = [m.text for m in c.messages_since(t0, "STATUSTEXT")]
    assert any("Offboard denied" in t for t in texts) and any("Takeoff denied" in t for t in texts)
    assert c.mode() == HOLD and not c.armed()


def test_garbage_and_bad_setpoints_survived(sim):
    world, c, _ = sim
    rng = random.Random(2)
    for _ in range(200):
        c.conn.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
    good = c.mav.param_request_read_encode(1, 1, b"MPC_THR_HOVER", -1).pack(c.mav)
    c.conn.write(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))              # bad CRC
    c.conn.write(b"\xfd\x05\x00\x00\x00\x01\x01\x39\x30\x00" + bytes(7))       # unknown msg id 12345
    c.conn.write(good[:12])                                                  # truncated
    for bad in (float("nan"), float("inf"), 1.5, -0.2):
        c.attitude_target(bad)
    c.attitude_target(0.5, q=(0.1, 0.0, 0.0, 0.0))                             # not a unit quaternion
    c.position_target(float("nan"), 0.0, -5.0)
    c.position_target(0.0, 0.0, -1e9)
    c.position_target(0.0, 0.0, -5.0, frame=11)                              # terrain frame
    c.mav.set_position_target_global_int_send(0, 1, 1, 6, POSITION_MASK, 0, 0, float("inf"), 0, 0, 0, 0, 0, 0, 0, 0)
    # still answering, not crashed, and the bad input counted in the status line (`sim-vehicle`'s)
    assert 0.39 < c.param("MPC_THR_HOVER").param_value < 0.41

    def counters():
        line = status_line(world.vehicle.ap, world.vehicle.vehicle, 0)
        fields = dict(f.split("=", 1) for f in line.split()[1:])
        return fields if int(fields["sp_bad"]) >= 9 and int(fields["badcrc"]) >= 1 else None
    fields = c.wait(counters, 10.0, "status line counting the bad input")
    assert int(fields["garbage"]) > 0 and int(fields["unknown"]) >= 1 and int(fields["errors"]) == 0


# ----------------------------------------------------------------------------------------- flying

def test_arm_takeoff_to_5m_then_hold(sim):
    _, c, _ = sim
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(c.armed, 5.0, "armed in HEARTBEAT")
    assert c.heartbeat.system_status == mavlink.MAV_STATE_ACTIVE
    home_alt = c.latest["HOME_POSITION"].altitude / 1000.0
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                     home_alt + 5.0) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == TAKEOFF or c.mode() == HOLD, 5.0, "AUTO.TAKEOFF")
    c.wait(lambda: c.mode() == HOLD, 30.0, "HOLD after takeoff")
    t0 = c.now()
    c.wait(lambda: c.now() - t0 > 1.5, 5.0, "1.5 s of HOLD")
    heights = [-m.z for m in c.messages_since(t0, "LOCAL_POSITION_NED")]
    assert heights and all(abs(h - 5.0) <= 0.3 for h in heights), (min(heights), max(heights))
    c.wait(lambda: c.latest["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 5.0,
           "landed state IN_AIR")                           # EXTENDED_SYS_STATE is a 1 Hz stream
    gpi = c.latest["GLOBAL_POSITION_INT"]
    assert gpi.relative_alt == pytest.approx(5000, abs=300)
    assert gpi.alt == pytest.approx((home_alt + 5.0) * 1000, abs=300)


def test_command_int_reposition_relative_altitude(sim):
    _, c, _ = sim
    t0 = c.now()
    unset = 2**31 - 1                                       # INT32_MAX: keep the current lat/lon
    c.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                           -1, 0, 0, float("nan"), unset, unset, 5.5)
    ack = c.wait(lambda: [m for m in c.messages_since(t0, "COMMAND_ACK") if m.command == 192], 5.0, "ack")[0]
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - 5.5) < 0.05 and abs(c.latest["LOCAL_POSITION_NED"].vz) < 0.05, 20.0,
           "hold at 5.5 m")
    assert c.mode() == HOLD


def test_disarm_and_arm_refused_in_air(sim):
    _, c, _ = sim
    t0 = c.now()
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED
    assert any("not landed" in m.text for m in c.messages_since(t0, "STATUSTEXT"))
    assert c.armed()


def test_offboard_position_setpoint(sim):
    _, c, _ = sim
    target = (2.0, -1.0, -6.0)
    stream = Streamer(c.now, lambda: c.position_target(*target))
    c.wait(lambda: stream.last > 0 and c.now() - stream.last < 0.2, 2.0, "stream started", tick=stream)
    c.wait(lambda: c.now() - stream.last > 0.04, 1.0, "a few setpoints", tick=stream)
    result = None

    def switch():
        nonlocal result
        stream()
        if result is None:
            c.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            result = "sent"
    t0 = c.now()
    ack = c.wait(lambda: [m for m in c.messages_since(t0, "COMMAND_ACK") if m.command == 176], 5.0,
                 "DO_SET_MODE ack", tick=switch)[0]
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == OFFBOARD, 5.0, "OFFBOARD in HEARTBEAT", tick=stream)

    def there():
        p = c.latest["LOCAL_POSITION_NED"]
        return math.dist((p.x, p.y, p.z), target) < 0.2 and abs(p.vz) < 0.2
    c.wait(there, 30.0, "offboard position reached", tick=stream)
    assert c.mode() == OFFBOARD


def test_offboard_velocity_setpoint(sim):
    _, c, _ = sim
    stream = Streamer(c.now, lambda: c.position_target(0, 0, 0, vx=0.5, vy=0.0, vz=0.0, type_mask=VELOCITY_MASK))
    c.wait(lambda: abs(c.latest["LOCAL_POSITION_NED"].vx - 0.5) < 0.1 and abs(c.latest["LOCAL_POSITION_NED"].vz) < 0.2,
           20.0, "vx = 0.5 m/s", tick=stream)
    t0 = c.now()
    c.wait(lambda: c.now() - t0 > 1.0, 3.0, "1 s", tick=stream)
    vx = [m.vx for m in c.messages_since(t0, "LOCAL_POSITION_NED")]
    assert all(abs(v - 0.5) < 0.15 for v in vx), (min(vx), max(vx))
    assert c.mode() == OFFBOARD


def test_offboard_attitude_thrust_climbs_above_hover_descends_below(sim):
    _, c, _ = sim
    hover = c.param("MPC_THR_HOVER").param_value
    h0 = c.height()
    up = Streamer(c.now, lambda: c.attitude_target(hover + 0.06))
    c.wait(lambda: c.height() > h0 + 1.0 and c.latest["LOCAL_POSITION_NED"].vz < -0.5, 10.0, "climb", tick=up)
    assert c.mode() == OFFBOARD
    # below hover, sent as thrust_body[2] (type_mask bit 32; thrust field deliberately far off)
    down = Streamer(c.now, lambda: c.attitude_target(0.9, type_mask=7 | 32, thrust_body_z=-(hover - 0.06)))
    c.wait(lambda: c.latest["LOCAL_POSITION_NED"].vz > 0.5, 10.0, "descent", tick=down)
    assert c.mode() == OFFBOARD and c.height() > 3.0


def test_setpoint_loss_falls_back_to_hold(sim):
    _, c, truth = sim
    t_last = c.now()
    c.wait(lambda: c.mode() == HOLD, 5.0, "HOLD after setpoint loss")
    assert c.now() - t_last >= 0.45
    assert any("lost" in m.text for m in c.messages_since(t_last, "STATUSTEXT"))
    c.wait(lambda: abs(c.latest["LOCAL_POSITION_NED"].vz) < 0.1 and c.height() > 2.0, 20.0, "holding")


def test_land_and_disarm_on_touchdown(sim):
    _, c, _ = sim
    assert c.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                     float("nan")) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == LAND, 5.0, "AUTO.LAND")
    c.wait(lambda: not c.armed(), 60.0, "disarmed after touchdown")
    assert c.height() < 0.05
    c.wait(lambda: c.latest["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, 5.0,
           "landed state ON_GROUND")


def test_clean_exit_and_truth_log(sim):
    world, c, truth = sim
    world.close()                                                    # flushes and closes the truth log
    with open(truth) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys()) == ("t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,omega1,omega2,tilt1,tilt2,u_z,"
                                    "mode,armed").split(",")
    modes = {r["mode"] for r in rows}
    assert {"HOLD", "TAKEOFF", "OFFBOARD", "LAND"} <= modes
    times = [float(r["t"]) for r in rows]
    assert all(0.015 < b - a < 0.025 for a, b in zip(times, times[1:]))   # 50 Hz, no gaps
    assert float(rows[-1]["z"]) == pytest.approx(0.0, abs=0.01)      # on the ground at the end
    landing = [r for r in rows if r["mode"] == "LAND"]
    assert landing and all(r["armed"] == "1" for r in landing[:-20])  # armed while landing
    assert max(-float(r["z"]) for r in rows) < 12.0
