"""gateway.guards.mission: MISSION_ITEM_INT / MISSION_ITEM altitudes by frame, clamped in place or the upload
refused with MISSION_ACK (to the uploading GCS, in the vehicle's name), terrain refused, landing items only
held under the ceiling. Home 488 m AMSL, band top 8.5 m above home."""

from __future__ import annotations

import math

import pytest

from gateway_guards_support import GCS, HOME_AMSL, decode, gcs_frame, make_guards, make_state, payload_of
from gateway.mavlink.messages import MAV_MISSION_DENIED, MAV_MISSION_INVALID_PARAM7, MAV_MISSION_UNSUPPORTED_FRAME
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
    g.settings["monitor"] = True
    header, frame = item(30.0)
    assert g.play(header, frame, 0.05) is frame
    assert acks(g) == [] and g.rec.texts[-1][0].startswith("monitor: mission refused")
    g = make_guards(make_state(), config=SafetyConfig(enabled=False))
    header, frame = item(30.0)
    assert g.play(header, frame, 0.05) is frame
