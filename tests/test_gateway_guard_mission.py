"""gateway.guards.mission: MISSION_ITEM_INT / MISSION_ITEM altitudes by frame, clamped in place or the upload
refused with MISSION_ACK (to the uploading GCS, in the vehicle's name), terrain refused, landing items only
held under the ceiling; every altitude-bearing command judged (DO_CHANGE_ALTITUDE param1 under every reading,
rally points, the fence return point), fence area items passed, unknown items refused; the judged mission
(complete upload + the vehicle's MISSION_ACK, fed as the app's observer does) and what unjudges it; the
mode guard's MISSION_START / AUTO.MISSION and MISSION_SET_CURRENT gated on it. Home 488 m AMSL, band top
8.5 m above home."""

from __future__ import annotations

import math

import pytest

from gateway_guards_support import (GCS, HOME_AMSL, PX4, VEH, decode, gcs_frame, make_guards, make_state, mavlink,
                                    observe, payload_of)
from gateway.guards.mission import ALTITUDE_COMMANDS, MISSION_ACCEPTED as MAV_MISSION_ACCEPTED
from gateway.mavlink.frames import parse_header
from gateway.mavlink.messages import (COMMAND_NUMBERS, MAV_MISSION_DENIED, MAV_MISSION_INVALID_PARAM7,
                                      MAV_MISSION_UNSUPPORTED_FRAME, MAV_RESULT_DENIED)
from gateway.safety.config import SafetyConfig

WAYPOINT, LAND, TAKEOFF, CHANGE_SPEED = 16, 21, 22, 178


def item(z: float, frame: int = 6, seq: int = 1, command: int = WAYPOINT, mission_type: int = 0):
    return gcs_frame(GCS.mission_item_int_encode(1, 1, seq, frame, command, 0, 1, 0.0, 2.0, 0.0, math.nan,
                                                 473977420, 85455940, z, mission_type))


def legacy_item(z: float, frame: int = 3, seq: int = 1):
    return gcs_frame(GCS.mission_item_encode(1, 1, seq, frame, WAYPOINT, 0, 1, 0, 0, 0, 0, 47.3977, 8.5455, z, 0))


def count(n: int, mission_type: int = 0):
    return gcs_frame(GCS.mission_count_encode(1, 1, n, mission_type))


def run(g, header_frame, now=0.05):
    header, frame = header_frame
    out = g.play(header, frame, now)
    return None if out is None else decode(out)


def acks(g):
    return [m for m in g.rec.gcs_messages() if m.get_type() == "MISSION_ACK"]


@pytest.mark.parametrize("frame_id, z, z_out", [
    (6, 30.0, 8.5), (3, 30.0, 8.5), (5, HOME_AMSL + 30.0, HOME_AMSL + 8.5), (0, HOME_AMSL + 30.0, HOME_AMSL + 8.5),
    (1, -30.0, -8.5), (6, 5.0, 5.0)])
def test_clamp_by_frame(frame_id, z, z_out) -> None:
    g = make_guards(make_state())
    out = run(g, item(z, frame_id))
    assert out.z == pytest.approx(z_out, abs=1e-3) and out.frame == frame_id and out.seq == 1


def test_clamp_rewrites_only_z() -> None:
    g = make_guards(make_state())
    header, frame = item(30.0)
    out = g.play(header, frame, 0.05)
    a, b = payload_of(frame), payload_of(out)
    assert a[:24] == b[:24] and a[28:] == b[28:] and math.isnan(decode(out).param4)
    assert g.rec.texts[-1][0] == "mission item 1: 30.0 -> 8.5 m" and g.reporter.counts["clamp"] == 1
    header, frame = item(5.0)
    assert g.play(header, frame, 0.05) is frame                # in the band: the same frame


def test_legacy_mission_item() -> None:
    g = make_guards(make_state())
    out = run(g, legacy_item(30.0))
    assert out.get_type() == "MISSION_ITEM" and out.z == pytest.approx(8.5) and out.x == pytest.approx(47.3977)


def test_non_position_items_pass_and_landing_only_held_under_the_ceiling() -> None:
    g = make_guards(make_state(), config=SafetyConfig(floor_height_m=2.0))           # band 3.0 .. 8.5 m
    header, frame = item(100.0, 2, command=CHANGE_SPEED)
    assert g.play(header, frame, 0.05) is frame
    assert run(g, item(0.0, command=LAND)).z == 0.0                                   # not lifted to the floor
    assert run(g, item(30.0, command=LAND)).z == pytest.approx(8.5)
    assert math.isnan(run(g, item(math.nan, command=LAND)).z)
    assert run(g, item(1.0, command=TAKEOFF)).z == pytest.approx(3.0)                 # the floor counts here


def test_reject_mode_refuses_the_upload_with_mission_ack() -> None:
    g = make_guards(make_state(), mission="reject")
    g.play(*count(3), 0.0)
    assert run(g, item(5.0, seq=0)) is not None
    assert run(g, item(30.0, seq=1)) is None
    ack, = acks(g)
    assert (ack.target_system, ack.target_component, ack.type, ack.mission_type) == (245, 190,
                                                                                       MAV_MISSION_INVALID_PARAM7, 0)
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)
    assert g.rec.texts[-1] == ("mission refused: item 1 at 30.0 m", 4) and g.reporter.counts["deny"] == 1
    assert run(g, item(5.0, seq=2)) is None and len(acks(g)) == 2                   # rest of the upload dropped
    g.play(*count(1), 1.0)                                       # a new upload
    assert run(g, item(5.0, seq=0)) is not None


def test_refusal_is_per_mission_type() -> None:
    g = make_guards(make_state(), mission="reject")
    assert run(g, item(30.0, seq=0, mission_type=2)) is None                          # a rally point too high
    assert acks(g)[0].mission_type == 2
    assert run(g, item(5.0, seq=0, mission_type=0)) is not None


@pytest.mark.parametrize("mode", ["clamp", "reject"])
@pytest.mark.parametrize("frame_id, ack_type, words", [
    (10, MAV_MISSION_UNSUPPORTED_FRAME, "terrain"), (11, MAV_MISSION_UNSUPPORTED_FRAME, "terrain"),
    (7, MAV_MISSION_UNSUPPORTED_FRAME, "frame 7 unsupported")])
def test_terrain_and_unsupported_frames_refused_in_both_modes(mode, frame_id, ack_type, words) -> None:
    g = make_guards(make_state(), mission=mode)
    assert run(g, item(5.0, frame_id)) is None
    assert acks(g)[0].type == ack_type and words in g.rec.texts[-1][0]


def test_unjudgeable_items_refused() -> None:
    g = make_guards(make_state(home_amsl=None))
    assert run(g, item(HOME_AMSL + 5.0, 5)) is None and acks(g)[0].type == MAV_MISSION_DENIED
    g = make_guards(make_state())
    assert run(g, item(math.nan)) is None and acks(g)[0].type == MAV_MISSION_INVALID_PARAM7


def test_other_targets_pass_and_monitor_only_changes_nothing() -> None:
    g = make_guards(make_state(), mission="reject")
    header, frame = gcs_frame(GCS.mission_item_int_encode(7, 1, 0, 6, WAYPOINT, 0, 1, 0, 0, 0, 0, 0, 0, 30.0, 0))
    assert g.play(header, frame, 0.05) is frame
    g.set(monitor=True)
    header, frame = item(30.0)
    assert g.play(header, frame, 0.05) is frame
    assert acks(g) == [] and g.rec.texts[-1][0].startswith("monitor: mission refused")
    g = make_guards(make_state(), config=SafetyConfig(enabled=False))
    header, frame = item(30.0)
    assert g.play(header, frame, 0.05) is frame


# ---------------------------------------------------------------------------- every altitude-bearing item

CMD = COMMAND_NUMBERS
NAMES = {number: name for name, number in CMD.items()}


def item_cmd(name: str, z: float = 30.0, frame: int = 6, seq: int = 1, mission_type: int = 0,
             p1: float = 0.0, p2: float = 2.0):
    return gcs_frame(GCS.mission_item_int_encode(1, 1, seq, frame, CMD[name], 0, 1, p1, p2, 0.0, math.nan,
                                                 473977420, 85455940, z, mission_type))


@pytest.mark.parametrize("name", sorted(NAMES[c] for c in ALTITUDE_COMMANDS))
def test_every_altitude_command_is_clamped(name) -> None:
    g = make_guards(make_state())
    assert run(g, item_cmd(name)).z == pytest.approx(8.5)


@pytest.mark.parametrize("param2, frame_id, p1, p1_out", [
    (3, 2, 30.0, 8.5),                          # relative by param2; PX4 also as AMSL (488 + 8.5 is higher)
    (1, 2, 30.0, 8.5),                          # local frame in param2: a height above home, as the command guard
    (0, 2, HOME_AMSL + 30.0, HOME_AMSL + 8.5),  # AMSL
    (0, 6, HOME_AMSL + 30.0, 8.5)])             # AMSL by param2, relative by the item's global frame: both safe
def test_change_altitude_param1_safe_under_every_reading(param2, frame_id, p1, p1_out) -> None:
    g = make_guards(make_state())
    header, frame = item_cmd("DO_CHANGE_ALTITUDE", z=0.0, frame=frame_id, p1=p1, p2=param2)
    out = g.play(header, frame, 0.05)
    assert decode(out).param1 == pytest.approx(p1_out, abs=1e-3)
    a, b = payload_of(frame), payload_of(out)
    assert a[4:] == b[4:]                       # only param1 rewritten
    assert run(g, item_cmd("DO_CHANGE_ALTITUDE", z=0.0, frame=2, p1=5.0, p2=3)).param1 == 5.0


@pytest.mark.parametrize("p2, p1, words", [(math.nan, 5.0, "param2"), (10, 5.0, "terrain"), (3, math.nan, "param1"),
                                           (2, 5.0, "frame 2")])
def test_change_altitude_unjudgeable_refused(p2, p1, words) -> None:
    g = make_guards(make_state())
    assert run(g, item_cmd("DO_CHANGE_ALTITUDE", frame=2, p1=p1, p2=p2)) is None
    assert len(acks(g)) == 1 and words in g.rec.texts[-1][0]


def test_rally_points_and_fence_return_point_clamped_fence_area_passes() -> None:
    g = make_guards(make_state())
    assert run(g, item_cmd("NAV_RALLY_POINT", mission_type=2)).z == pytest.approx(8.5)
    assert run(g, item_cmd("NAV_FENCE_RETURN_POINT", mission_type=1)).z == pytest.approx(8.5)
    header, frame = item_cmd("NAV_FENCE_POLYGON_VERTEX_INCLUSION", z=100.0, mission_type=1, p1=4)
    assert g.play(header, frame, 0.05) is frame                     # no altitude flown to
    header, frame = item_cmd("NAV_FENCE_CIRCLE_EXCLUSION", z=100.0, mission_type=1, p1=20)
    assert g.play(header, frame, 0.05) is frame


@pytest.mark.parametrize("name, mission_type", [
    ("NAV_WAYPOINT", 1), ("NAV_WAYPOINT", 2), ("NAV_RALLY_POINT", 0), ("NAV_RETURN_TO_LAUNCH", 0),
    ("DO_SET_MODE", 0), ("DO_SET_SERVO", 0), ("DO_SET_HOME", 0), ("NAV_GUIDED_ENABLE", 0), ("NAV_ALTITUDE_WAIT", 0),
    ("NAV_TAKEOFF_LOCAL", 0), ("DO_FOLLOW", 0)])
def test_items_not_judged_refuse_the_upload(name, mission_type) -> None:
    g = make_guards(make_state())
    assert run(g, item_cmd(name, z=5.0, mission_type=mission_type)) is None
    ack, = acks(g)
    assert ack.type == MAV_MISSION_DENIED and ack.mission_type == mission_type
    assert g.rec.texts[-1][0].startswith("mission refused: ")


def test_unknown_command_refused() -> None:
    g = make_guards(make_state())
    header, frame = gcs_frame(GCS.mission_item_int_encode(1, 1, 0, 6, 60001, 0, 1, 0, 0, 0, 0, 0, 0, 5.0, 0))
    assert g.play(header, frame, 0.05) is None
    assert g.rec.texts[-1][0] == "mission refused: unknown command 60001"


@pytest.mark.parametrize("name", ["DO_JUMP", "CONDITION_DELAY", "DO_CHANGE_SPEED", "CONDITION_YAW", "DO_SET_ROI",
                                  "DO_DIGICAM_CONTROL", "DO_GRIPPER", "DO_LAND_START"])
def test_flow_and_policy_pass_items_pass_unjudged(name) -> None:
    g = make_guards(make_state())
    header, frame = item_cmd(name, z=100.0, frame=2)
    assert g.play(header, frame, 0.05) is frame and acks(g) == []


# ---------------------------------------------------------------------------- judged mission

def vehicle_ack(g, ack_type: int = MAV_MISSION_ACCEPTED, mission_type: int = 0, to=(245, 190), src=(1, 1)) -> None:
    """The vehicle's MISSION_ACK as the app's observer hands it over."""
    veh = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    frame = GCS.mission_ack_encode(*to, ack_type, mission_type).pack(veh)
    header = parse_header(frame)
    g.mission.observe_vehicle_ack(header, payload_of(frame))


def upload(g, zs=(5.0, 30.0), mission_type: int = 0, now: float = 0.0) -> list:
    g.play(*count(len(zs), mission_type), now)
    name = "NAV_RALLY_POINT" if mission_type == 2 else "NAV_WAYPOINT"
    return [run(g, item_cmd(name, z=z, seq=i, mission_type=mission_type), now) for i, z in enumerate(zs)]


def judged_upload(g) -> None:
    upload(g)
    vehicle_ack(g)
    assert g.mission.mission_judged()


def command_result(g, name: str, *params: float) -> int | None:
    """COMMAND_ACK result for a command through the guards; None if it was forwarded."""
    n = len(g.rec.to_gcs)
    out = g.play(*gcs_frame(GCS.command_long_encode(1, 1, CMD[name], 0, *params, *[0.0] * (7 - len(params)))))
    if out is not None:
        return None
    ack, = [m for m in g.rec.gcs_messages()[n:] if m.get_type() == "COMMAND_ACK"]
    return ack.result


def test_a_complete_accepted_upload_is_judged_and_starts_the_mission() -> None:
    g = make_guards(make_state())
    assert not g.mission.mission_judged()                           # booted with a mission never seen
    assert command_result(g, "MISSION_START") == MAV_RESULT_DENIED
    assert command_result(g, "DO_SET_MODE", 1, 4, 4) == MAV_RESULT_DENIED           # AUTO.MISSION
    out = upload(g)
    assert out[1].z == pytest.approx(8.5)
    assert not g.mission.mission_judged()                           # until the vehicle accepts it
    vehicle_ack(g)
    assert g.mission.mission_judged()
    assert command_result(g, "MISSION_START") is None
    assert command_result(g, "DO_SET_MODE", 1, 4, 4) is None
    assert command_result(g, "DO_SET_MISSION_CURRENT", 1) is None
    vehicle_ack(g)                                                  # the ack repeated (a re-sent last item)
    assert g.mission.mission_judged()


def test_other_mission_types_are_tracked_apart() -> None:
    g = make_guards(make_state())
    upload(g, mission_type=2)
    vehicle_ack(g, mission_type=2)
    assert g.mission.mission_judged(2) and not g.mission.mission_judged()
    judged_upload(g)
    g.play(*count(1, 2), 1.0)
    assert not g.mission.mission_judged(2) and g.mission.mission_judged()


def test_refused_incomplete_failed_or_unmatched_uploads_are_not_judged() -> None:
    g = make_guards(make_state(), mission="reject")                 # refused, accepted anyway (no item 1)
    upload(g)
    vehicle_ack(g)
    assert not g.mission.mission_judged()
    g = make_guards(make_state())                                   # incomplete: item 1 never sent
    g.play(*count(2), 0.0)
    run(g, item_cmd("NAV_WAYPOINT", z=5.0, seq=0))
    vehicle_ack(g)
    assert not g.mission.mission_judged()
    g = make_guards(make_state())                                   # the vehicle refused it
    judged_upload(g)
    upload(g)
    vehicle_ack(g, MAV_MISSION_DENIED)
    assert not g.mission.mission_judged()
    g = make_guards(make_state())                                   # accepted for an upload never seen
    judged_upload(g)
    vehicle_ack(g, to=(255, 230))
    assert not g.mission.mission_judged()


def test_a_new_count_and_a_reappearance_unjudge() -> None:
    g = make_guards(make_state())
    judged_upload(g)
    g.play(*count(3), 1.0)
    assert not g.mission.mission_judged()
    judged_upload(g)
    observe(g.state, VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, PX4, 129, 0, 4), 10.0)   # after a gap
    assert not g.mission.mission_judged()
    assert command_result(g, "MISSION_START") == MAV_RESULT_DENIED


def test_acks_from_another_component_are_ignored() -> None:
    g = make_guards(make_state())
    upload(g)
    vehicle_ack(g, src=(1, 100))
    assert not g.mission.mission_judged()
    vehicle_ack(g)
    assert g.mission.mission_judged()
    vehicle_ack(g, MAV_MISSION_DENIED, src=(1, 100))
    assert g.mission.mission_judged()


def test_monitor_only_clamps_are_not_judged() -> None:
    g = make_guards(make_state())
    g.set(monitor=True)
    upload(g)                                                       # item 1 reaches the vehicle at 30 m
    vehicle_ack(g)
    assert not g.mission.mission_judged()
    upload(g, zs=(5.0, 6.0))                                        # nothing to change: judged
    vehicle_ack(g)
    assert g.mission.mission_judged()


def test_clear_all_is_judged_once_accepted() -> None:
    g = make_guards(make_state())
    header, frame = gcs_frame(GCS.mission_clear_all_encode(1, 1, 0))
    assert g.play(header, frame, 0.0) is frame
    assert not g.mission.mission_judged()
    vehicle_ack(g)
    assert g.mission.mission_judged()
    g.play(*gcs_frame(GCS.mission_clear_all_encode(1, 1, 255)), 0.0)                # MAV_MISSION_TYPE_ALL
    vehicle_ack(g, mission_type=255)
    assert all(g.mission.mission_judged(t) for t in (0, 1, 2))


def test_count_zero_is_an_empty_judged_mission() -> None:
    g = make_guards(make_state())
    g.play(*count(0), 0.0)
    vehicle_ack(g)
    assert g.mission.mission_judged()


def test_partial_write_is_refused_and_unjudges() -> None:
    g = make_guards(make_state())
    judged_upload(g)
    assert g.play(*gcs_frame(GCS.mission_write_partial_list_encode(1, 1, 1, 1, 0)), 1.0) is None
    ack, = acks(g)
    assert ack.type == MAV_MISSION_DENIED and (ack.target_system, ack.target_component) == (245, 190)
    assert g.rec.texts[-1][0] == "mission refused: partial write not judged"
    assert not g.mission.mission_judged()
    assert run(g, item_cmd("NAV_WAYPOINT", z=5.0, seq=1)) is None    # its items dropped with the ack


def test_mission_set_current_only_with_a_judged_mission() -> None:
    g = make_guards(make_state())
    header, frame = gcs_frame(GCS.mission_set_current_encode(1, 1, 1))
    assert g.play(header, frame, 0.0) is None
    assert g.rec.texts[-1] == ("MISSION_SET_CURRENT denied: mission not judged", 4)
    assert g.rec.to_gcs == []                                       # no ack exists for it
    judged_upload(g)
    header, frame = gcs_frame(GCS.mission_set_current_encode(1, 1, 1))
    assert g.play(header, frame, 1.0) is frame


def test_set_mode_message_to_auto_mission_needs_a_judged_mission() -> None:
    g = make_guards(make_state())
    header, frame = gcs_frame(GCS.set_mode_encode(1, 1, 4 << 16 | 4 << 24))
    assert g.play(header, frame, 0.0) is None
    judged_upload(g)
    header, frame = gcs_frame(GCS.set_mode_encode(1, 1, 4 << 16 | 4 << 24))
    assert g.play(header, frame, 1.0) is frame
