"""gateway.vehicle.state: decoding the vehicle's telemetry, freshness, autopilot identification, modes."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.vehicle.state import VehicleState, quaternion_to_euler  # noqa: E402

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
PX4_OFFBOARD = 6 << 16


def payload(msg: mavlink.MAVLink_message) -> tuple[int, bytes]:
    """(msgid, zero-extended payload) of a pymavlink message, as the router hands it over."""
    msg.pack(MAV)
    raw = msg.get_payload()
    return msg.get_msgId(), raw + bytes(msg.unpacker.size - len(raw))


def feed(state: VehicleState, msg: mavlink.MAVLink_message, now: float, sysid: int = 1, compid: int = 1) -> bool:
    msgid, data = payload(msg)
    return state.observe(msgid, sysid, compid, data, now)


def heartbeat(custom_mode: int = PX4_OFFBOARD, armed: bool = True, autopilot: int = 12, mav_type: int = 2):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return MAV.heartbeat_encode(mav_type, autopilot, base, custom_mode, 4)


def test_freshness_needs_position_and_attitude_younger_than_timeout() -> None:
    s = VehicleState(state_timeout=0.2)
    assert feed(s, heartbeat(), 0.0) is True                      # first sight: request rates
    assert not s.fresh(0.0) and s.vertical_state(0.0) is None
    feed(s, MAV.local_position_ned_encode(10, 1.0, 2.0, -5.0, 0.1, 0.2, -0.5), 0.00)
    assert not s.fresh(0.01) and s.stale_reason(0.01) == "stale attitude"
    feed(s, MAV.attitude_encode(10, 0.1, -0.05, 1.2, 0, 0, 0), 0.05)
    assert s.fresh(0.19) and s.stale_reason(0.19) == ""
    vs = s.vertical_state(0.19)
    assert vs is not None and math.isclose(vs.z_m, -5.0) and math.isclose(vs.vz_mps, -0.5, rel_tol=1e-6)
    assert math.isclose(vs.roll_rad, 0.1, rel_tol=1e-6) and math.isclose(vs.pitch_rad, -0.05, rel_tol=1e-6)
    assert not s.fresh(0.2)                                        # position is 0.2 s old: stale
    assert s.stale_reason(0.26) == "stale position+attitude"
    assert s.vertical_state(0.3) is None and s.last_vertical_state(0.3) == vs


def test_heights_are_relative_to_home_and_quaternion_attitude() -> None:
    s = VehicleState()
    feed(s, heartbeat(), 0.0)
    feed(s, MAV.home_position_encode(473977418, 85455939, 488000, 0.0, 0.0, 1.5, [1, 0, 0, 0], 0, 0, 0), 0.0)
    feed(s, MAV.local_position_ned_encode(10, 0, 0, -3.5, 0, 0, 0), 0.0)
    roll, pitch, yaw = 0.2, -0.1, 0.7
    cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                              math.cos(yaw / 2), math.sin(yaw / 2))
    q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy]
    feed(s, MAV.attitude_quaternion_encode(10, *q, 0, 0, 0, [0, 0, 0, 0]), 0.0)
    vs = s.vertical_state(0.01)
    assert vs is not None and math.isclose(vs.z_m, -5.0)          # 5 m above a home 1.5 m below the origin
    assert s.home_amsl_m == 488.0
    assert all(math.isclose(a, b, abs_tol=1e-6) for a, b in zip((vs.roll_rad, vs.pitch_rad), (roll, pitch)))
    assert math.isclose(quaternion_to_euler(*q)[2], yaw, abs_tol=1e-6)


def test_only_the_autopilot_component_counts() -> None:
    s = VehicleState()
    feed(s, heartbeat(autopilot=mavlink.MAV_AUTOPILOT_INVALID, mav_type=6), 0.0, sysid=255, compid=190)
    feed(s, heartbeat(autopilot=12, mav_type=30), 0.0, sysid=1, compid=100)   # a camera
    assert s.sysid is None
    feed(s, heartbeat(), 0.0)
    assert (s.sysid, s.compid) == (1, 1) and s.armed and s.external_control
    feed(s, MAV.local_position_ned_encode(10, 0, 0, -9, 0, 0, 0), 0.0, sysid=1, compid=100)
    assert s.position is None                                      # not from the autopilot
    assert feed(s, heartbeat(), 0.5, sysid=2, compid=1) is False   # a second autopilot while ours is alive


def test_modes_and_reappearance() -> None:
    s = VehicleState(reappear_gap=3.0)
    assert feed(s, heartbeat(custom_mode=(4 << 16) | (3 << 24)), 0.0)   # AUTO.LOITER
    assert not s.external_control and s.armed
    assert not feed(s, heartbeat(armed=False), 1.0)
    assert s.external_control and not s.armed
    assert feed(s, heartbeat(), 5.0)                               # silence > 3 s: reappeared
    assert feed(s, heartbeat(custom_mode=4, autopilot=3), 5.5, sysid=1, compid=1) is False
    assert s.external_control                                      # ArduPilot GUIDED
    feed(s, MAV.local_position_ned_encode(50_000, 0, 0, -1, 0, 0, 0), 6.0)
    assert feed(s, MAV.local_position_ned_encode(100, 0, 0, -1, 0, 0, 0), 6.1) is True   # rebooted


def test_landed_state_drives_airborne_and_expires() -> None:
    s = VehicleState(landed_timeout=1.0)
    feed(s, heartbeat(), 0.0)
    feed(s, MAV.local_position_ned_encode(10, 0, 0, -1, 0, 0, 0), 0.0)
    feed(s, MAV.attitude_encode(10, 0, 0, 0, 0, 0, 0), 0.0)
    assert s.vertical_state(0.0).airborne is False                 # unknown: floor barrier stays off
    feed(s, MAV.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR), 0.0)
    assert s.vertical_state(0.1).airborne is True and s.vertical_state(0.1).landing is False
    feed(s, MAV.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_LANDING), 0.1)
    assert s.vertical_state(0.15).landing is True
    feed(s, MAV.local_position_ned_encode(10, 0, 0, -1, 0, 0, 0), 1.15)
    feed(s, MAV.attitude_encode(10, 0, 0, 0, 0, 0, 0), 1.15)
    assert s.vertical_state(1.2).airborne is False


def test_latest_frame_slots_are_decoded_when_read_with_their_arrival_time() -> None:
    """The router keeps only the last LOCAL_POSITION_NED / ATTITUDE(_QUATERNION) frame and its arrival time
    in the state's slots; the state decodes them at its explicit update step (reading has no side effect),
    the newest attitude message wins, a reboot in time_boot_ms is counted there, and the slots take only the
    vehicle's autopilot (named at its HEARTBEAT)."""
    s = VehicleState(state_timeout=0.2)
    slots = s.latest
    assert all((slot.sysid, slot.compid) == (-1, -1) for slot in slots.values())
    feed(s, heartbeat(), 0.0)
    assert all((slot.sysid, slot.compid) == (1, 1) for slot in slots.values())
    pos = MAV.local_position_ned_encode(5000, 1.0, 2.0, -5.0, 0.1, 0.2, -0.5).pack(MAV)
    att = MAV.attitude_encode(5000, 0.1, 0.0, 0.0, 0, 0, 0).pack(MAV)
    att_q = MAV.attitude_quaternion_encode(5000, 1.0, 0.0, 0.0, 0.0, 0, 0, 0).pack(MAV)
    slots[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED].frame, slots[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED].t = pos, 1.00
    slots[mavlink.MAVLINK_MSG_ID_ATTITUDE].frame, slots[mavlink.MAVLINK_MSG_ID_ATTITUDE].t = att, 1.02
    slots[mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION].frame, slots[mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION].t = att_q, 1.01
    assert s.position is None and s.position_t == -math.inf               # not decoded before the update step
    assert s.update() is False
    assert s.position_t == 1.00 and s.position.z == -5.0 and s.attitude_t == 1.02
    assert math.isclose(s.attitude.roll, 0.1, rel_tol=1e-6)               # ATTITUDE came after the quaternion
    assert s.fresh(1.15) and not s.fresh(1.21)                            # ages from arrival, not from reading
    assert s.vertical_state(1.1).z_m == -5.0
    before = s.appearances
    slots[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED].frame = MAV.local_position_ned_encode(
        10, 0, 0, -1.0, 0, 0, 0).pack(MAV)                                # time_boot_ms went back: a reboot
    slots[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED].t = 2.0
    assert s.position.z == -5.0 and s.appearances == before              # reading registers nothing
    assert s.update() is True and s.appearances == before + 1 and s.position.z == -1.0
