"""gateway.guards.position: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT frame resolution, clamping written
back in place, velocity and acceleration limits, NaN and stale-state fail safes, re-emission.

Default safety config: ceiling 10 m, margin 1 m, position_margin 0.5 m, so targets are clamped to 8.5 m
above home and velocities are limited toward 8.5 m; gamma 1/s, braking 5 m/s^2."""

from __future__ import annotations

import math
import struct

import pytest

from gateway_guards_support import (ARDUPILOT, GCS, HOME_AMSL, PX4_OFFBOARD, VEH, decode, gcs_frame, isclose32,
                                    make_guards, make_state, observe, payload_of)
from gateway.mavlink import frames
from gateway.guards.position import MASK_FORCE, MSG_SET_POSITION_TARGET_LOCAL_NED, decode_position_target
from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.config import SafetyConfig

POS = 0b110111111000        # 3576: position only (MAVProxy `position`)
MAVSDK_POS = 2552           # MAVSDK set_position_ned: position + yaw
MAVSDK_VEL = 2503           # MAVSDK set_velocity_ned: velocity + yaw
ACC_Z = 0b110011111111     # only afz used (yaw and yaw rate ignored too)
TOP = -8.5                  # NED z of the clamped target


def local(z: float = -12.0, frame: int = 1, mask: int = POS, v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0),
          x: float = 1.0, y: float = 2.0, target: int = 1, yaw: float = 0.25):
    return gcs_frame(GCS.set_position_target_local_ned_encode(77, target, 1, frame, mask, x, y, z, *v, *a, yaw, 0.0))


def global_int(alt: float, frame: int = 6, mask: int = POS, v=(0.0, 0.0, 0.0)):
    return gcs_frame(GCS.set_position_target_global_int_encode(77, 1, 1, frame, mask, 473977420, 85455940, alt,
                                                               *v, 0, 0, 0, 0.0, 0.0))


def sent(g, header, frame, now=0.05):
    out = g.play(header, frame, now)
    return None if out is None else decode(out)


def test_decode_matches_pymavlink_and_zero_truncation() -> None:
    header, frame = local(-12.0, 8, POS, v=(0.5, -0.5, 0.25), a=(0.0, 0.0, 1.5))
    sp = decode_position_target(header.msgid, payload_of(frame))
    assert (sp.x, sp.y, sp.z, sp.frame, sp.type_mask, sp.target_system) == (1.0, 2.0, -12.0, 8, POS, 1)
    assert sp.v == (0.5, -0.5, 0.25) and sp.a == (0.0, 0.0, 1.5) and sp.yaw == 0.25
    short = decode_position_target(MSG_SET_POSITION_TARGET_LOCAL_NED, bytes(10))
    assert len(short.payload) == 53 and short.z == 0.0
    header, frame = global_int(15.0, 6)
    sp = decode_position_target(header.msgid, payload_of(frame))
    assert sp.is_global and sp.x == 473977420 and sp.z == 15.0 and sp.frame == 6


@pytest.mark.parametrize("frame_id, autopilot, home_z, z_vehicle, z_in, z_out", [
    (1, 12, 0.0, -2.0, -12.0, TOP),            # LOCAL_NED: absolute
    (1, 12, -2.0, -2.0, -12.0, TOP - 2.0),     # PX4: local origin 2 m below home
    (1, ARDUPILOT, -2.0, -2.0, -12.0, TOP),    # ArduPilot: z is relative to home
    (7, 12, 0.0, -5.0, -10.0, -3.5),           # LOCAL_OFFSET_NED: 5 m + 10 m -> offset 3.5 m
    (9, 12, 0.0, -5.0, -10.0, -3.5),           # BODY_OFFSET_NED: same vertically
    (8, 12, 0.0, -2.0, -15.0, TOP),            # BODY_NED on PX4: absolute (PX4 ignores it or reads it so)
    (8, 12, -2.0, -2.0, -15.0, TOP - 2.0),     # ... in the local frame, as frame 1
    (8, 0, 0.0, 0.0, -15.0, TOP),              # BODY_NED, other autopilot, on the ground: both give 8.5 m
    (8, 0, 0.0, -2.0, -15.0, -6.5),            # ... at 2 m: offset reading binds (2 + 6.5 = 8.5)
    (8, ARDUPILOT, 0.0, -2.0, -15.0, -6.5),    # ArduPilot reads an offset: the same
    (8, 0, 0.0, -2.0, -3.0, -3.0),             # safe both ways: unchanged
])
def test_local_frames_resolved_and_clamped(frame_id, autopilot, home_z, z_vehicle, z_in, z_out) -> None:
    g = make_guards(make_state(z=z_vehicle, home_z=home_z, autopilot=autopilot))
    out = sent(g, *local(z_in, frame_id))
    assert out is not None and isclose32(out.z, z_out) and out.coordinate_frame == frame_id


@pytest.mark.parametrize("frame_id, alt, alt_out", [
    (0, HOME_AMSL + 15.0, HOME_AMSL + 8.5), (5, HOME_AMSL + 15.0, HOME_AMSL + 8.5),
    (3, 15.0, 8.5), (6, 15.0, 8.5), (6, 4.0, 4.0)])
def test_global_frames_via_home_altitude(frame_id, alt, alt_out) -> None:
    g = make_guards(make_state())
    out = sent(g, *global_int(alt, frame_id))
    assert out is not None and out.alt == pytest.approx(alt_out, abs=1e-3) and out.coordinate_frame == frame_id


def test_home_from_global_position_int_when_no_home_position() -> None:
    state = make_state(home_amsl=None)
    observe(state, VEH.global_position_int_encode(1, 0, 0, int((HOME_AMSL + 2.0) * 1000), 2000, 0, 0, 0, 0), 0.0)
    out = sent(make_guards(state), *global_int(HOME_AMSL + 15.0, 5))
    assert out.alt == pytest.approx(HOME_AMSL + 8.5, abs=1e-3)
    g = make_guards(make_state(home_amsl=None))
    assert sent(g, *global_int(HOME_AMSL + 15.0, 5)) is None                # home unknown: dropped
    assert "home altitude unknown" in g.rec.texts[-1][0]


@pytest.mark.parametrize("frame_id", [10, 11])
def test_terrain_frames_are_dropped_with_a_notice(frame_id) -> None:
    g = make_guards(make_state())
    assert sent(g, *global_int(5.0, frame_id)) is None
    assert g.reporter.counts["drop"] == 1 and "terrain" in g.rec.texts[-1][0] and g.rec.texts[-1][1] == 4


def test_unsupported_frames_are_dropped() -> None:
    g = make_guards(make_state())
    assert sent(g, *local(-3.0, 5)) is None and sent(g, *global_int(5.0, 1)) is None


def test_clamp_rewrites_only_z_and_keeps_unknown_extension_bytes() -> None:
    g = make_guards(make_state())
    header, frame = local(-12.0, 1, MAVSDK_POS)
    out = g.play(header, frame, 0.05)
    a, b = payload_of(frame), payload_of(out)
    assert a[:12] == b[:12] and a[16:] == b[16:] and struct.unpack_from("<f", b, 12)[0] == TOP
    assert out[3:10] == frame[3:10]                     # header (seq, sysid, compid, msgid) kept
    # a payload longer than the dialect knows (a future extension) keeps its extra bytes
    extra = a + b"\x05\x06"
    ext_frame = frames.build_frame(header.msgid, extra, header.sysid, header.compid, header.seq)
    out = g.play(frames.parse_header(ext_frame), ext_frame, 0.06)
    assert payload_of(out)[53:] == b"\x05\x06" and struct.unpack_from("<f", payload_of(out), 12)[0] == TOP


def test_nan_in_a_used_field_is_dropped_but_fine_when_ignored() -> None:
    g = make_guards(make_state())
    assert sent(g, *local(math.nan, 1, MAVSDK_POS)) is None
    assert "NaN" in g.rec.texts[-1][0]
    assert sent(g, *local(-3.0, 1, MAVSDK_VEL, v=(0.0, 0.0, math.inf))) is None
    out = sent(g, *local(-3.0, 1, MAVSDK_POS, v=(math.nan, math.nan, math.nan)))   # velocity ignored
    assert out is not None and out.z == -3.0
    out = sent(g, *local(math.nan, 1, MAVSDK_VEL, v=(0.0, 0.0, -0.5)))              # position ignored
    assert out is not None and out.vz == pytest.approx(-0.5)


def test_force_setpoint_with_accelerations_used_is_dropped() -> None:
    g = make_guards(make_state())
    assert sent(g, *local(0.0, 1, ACC_Z | MASK_FORCE, a=(0.0, 0.0, -1.0))) is None
    assert sent(g, *local(-3.0, 1, POS | MASK_FORCE)) is not None                   # force bit, no accel used


def shrunk_limit(z: float, vz_nominal: float, vz: float = 0.0) -> float:
    c = SafetyConfig()
    f = AltitudeFilter(c.replace(margin_m=c.margin_m + c.position_margin_m,
                                 floor_margin_m=c.floor_margin_m + c.position_margin_m), 0.4)
    return f.limit_vertical_velocity(VerticalState(z, vz), vz_nominal)


def test_climb_rate_limited_toward_the_band_top() -> None:
    g = make_guards(make_state(z=-7.0))
    out = sent(g, *local(math.nan, 1, MAVSDK_VEL, v=(0.0, 0.0, -3.0)))
    assert out.vz == pytest.approx(-1.5) and out.vz == pytest.approx(shrunk_limit(-7.0, -3.0))  # gamma (8.5 - 7)
    assert "climb 3.00 -> 1.50" in g.rec.texts[-1][0]
    out = sent(make_guards(make_state(z=-8.8)), *local(math.nan, 1, MAVSDK_VEL, v=(0.0, 0.0, 0.0)))
    assert out.vz == pytest.approx(0.3)                                              # above 8.5 m: back down
    out = sent(make_guards(make_state(z=-3.0)), *local(math.nan, 1, MAVSDK_VEL, v=(0.0, 0.0, 1.0)))
    assert out.vz == pytest.approx(1.0)                                              # descending: untouched


def test_stale_state_no_climb_and_relative_frames_dropped() -> None:
    g = make_guards(make_state(z=-3.0, now=0.0))
    late = 1.0                                                                        # state 1 s old
    out = g.play(*local(math.nan, 1, MAVSDK_VEL, v=(0.0, 0.0, -2.0)), late)
    assert decode(out).vz == 0.0 and "no fresh state" in g.rec.texts[-1][0]
    out = g.play(*local(-12.0, 1, MAVSDK_POS), late)
    assert decode(out).z == TOP                                                      # absolute: still clamped
    assert g.play(*local(-1.0, 7, MAVSDK_POS), late) is None         # relative: dropped
    assert decode(g.play(*local(-12.0, 8, MAVSDK_POS), late)).z == TOP              # BODY_NED on PX4: absolute
    g = make_guards(make_state(z=-3.0, now=0.0, autopilot=ARDUPILOT))
    assert g.play(*local(-1.0, 8, MAVSDK_POS), late) is None                         # ArduPilot: an offset


def test_acceleration_through_the_hocbf() -> None:
    state = make_state(z=-8.5, vz=-1.5)                           # HOCBF: afz >= 2.5 m/s^2 here
    g = make_guards(state)
    out = sent(g, *local(math.nan, 1, ACC_Z, a=(0.0, 0.0, -3.0)))
    expected = g.filter.filter_acceleration(state.vertical_state(0.05), -3.0).value
    assert out.afz == pytest.approx(expected, abs=1e-4) and out.afz == pytest.approx(2.5, abs=1e-3)
    assert g.reporter.last.field == "afz" and g.reporter.last.action == "limit"


def test_position_and_velocity_both_limited() -> None:
    mask = 0b110111000000                                         # position + velocity
    g = make_guards(make_state(z=-7.0))
    out = sent(g, *local(-12.0, 1, mask, v=(0.0, 0.0, -3.0)))
    assert out.z == TOP and out.vz == pytest.approx(-1.5)
    assert [e for e in ("clamp", "limit") if g.reporter.counts[e] == 1] == ["clamp", "limit"]


def test_body_frame_velocity_kept_safe_under_the_full_attitude_reading_too() -> None:
    pitch = 0.3
    g = make_guards(make_state(z=-7.0, pitch=pitch))
    out = sent(g, *local(math.nan, 8, 0b110111000111, v=(2.0, 0.0, -3.0)))         # all velocity components
    horizontal = -math.sin(pitch) * 2.0
    assert out.vz == pytest.approx((-1.5 - horizontal) / math.cos(pitch), abs=1e-4)  # PX4 reading binds
    assert horizontal + math.cos(pitch) * out.vz >= -1.5 - 1e-5 and out.vz >= -1.5
    out = sent(g, *local(math.nan, 8, 0b110111011111, v=(2.0, 0.0, -3.0)))         # vz only: yaw reading
    assert out.vz == pytest.approx(-1.5)


def test_other_system_and_disabled_filter_pass_untouched() -> None:
    g = make_guards(make_state())
    header, frame = local(-12.0, 1, target=7)
    assert g.play(header, frame, 0.05) is frame
    g = make_guards(make_state(), config=SafetyConfig(enabled=False))
    header, frame = local(-12.0, 1)
    assert g.play(header, frame, 0.05) is frame


def test_monitor_only_reports_and_forwards_unchanged() -> None:
    g = make_guards(make_state())
    g.set(monitor=True)
    header, frame = local(-12.0, 1)
    assert g.play(header, frame, 0.05) is frame
    assert g.reporter.counts["clamp"] == 1 and g.rec.texts[-1][0].startswith("monitor: target 12.0 m -> 8.5 m")
    assert g.play(*global_int(5.0, 11), 0.06) is not None             # not dropped either


def test_reemitter_tightens_a_held_climb_as_the_vehicle_rises() -> None:
    state = make_state(z=-5.0)
    g = make_guards(state)
    out = sent(g, *local(math.nan, 1, MAVSDK_VEL, v=(0.0, 0.0, -3.0)), now=0.0)
    assert out.vz == pytest.approx(-3.0)                                              # far: allowed
    g.tick(0.02)
    assert g.rec.to_vehicle == []                                                     # unchanged: not re-sent
    observe(state, VEH.local_position_ned_encode(1, 0, 0, -7.5, 0, 0, -3.0), 0.03)
    observe(state, VEH.attitude_encode(1, 0, 0, 0, 0, 0, 0), 0.03)
    g.tick(0.04)
    (msgid, payload), = g.rec.to_vehicle
    assert msgid == MSG_SET_POSITION_TARGET_LOCAL_NED
    assert struct.unpack_from("<f", payload, 24)[0] == pytest.approx(shrunk_limit(-7.5, -3.0, -3.0))
    g.tick(0.05)
    assert len(g.rec.to_vehicle) == 2                                 # the client is quiet: kept flowing
    g.tick(0.7)                                                              # older than command_timeout
    observe(state, VEH.local_position_ned_encode(1, 0, 0, -8.4, 0, 0, -1.0), 0.71)
    g.tick(0.72)
    msgid, payload = g.rec.to_vehicle[-1]                             # silent client: zero velocity, judged
    assert struct.unpack_from("<3f", payload, 16) == (0.0, 0.0, 0.0)
    assert g.runner.held.silenced == 1


def test_reemitter_only_in_offboard_and_not_for_relative_positions() -> None:
    state = make_state(z=-7.0, custom_mode=4 << 16 | 3 << 24)                       # AUTO.LOITER
    g = make_guards(state)
    sent(g, *local(math.nan, 1, MAVSDK_VEL, v=(0.0, 0.0, -3.0)), now=0.0)
    observe(state, VEH.local_position_ned_encode(1, 0, 0, -8.0, 0, 0, -3.0), 0.03)
    observe(state, VEH.attitude_encode(1, 0, 0, 0, 0, 0, 0), 0.03)
    g.tick(0.04)
    assert g.rec.to_vehicle == []
    observe(state, VEH.heartbeat_encode(2, 12, 129, PX4_OFFBOARD, 4), 0.05)
    g.tick(0.06)
    assert len(g.rec.to_vehicle) == 1
    g.runner.held.clear()                                                                # e.g. an attitude setpoint
    g.tick(0.08)
    assert len(g.rec.to_vehicle) == 1
    sent(g, *local(-1.0, 7, 0b110111000000, v=(0.0, 0.0, -3.0)), now=0.09)          # offset position + velocity
    observe(state, VEH.local_position_ned_encode(1, 0, 0, -8.2, 0, 0, -3.0), 0.1)
    g.tick(0.11)
    assert len(g.rec.to_vehicle) == 1


def test_events_are_logged_to_csv(tmp_path) -> None:
    g = make_guards(make_state(), log_dir=tmp_path)
    sent(g, *local(-12.0, 1))
    sent(g, *local(-3.0, 1))
    g.reporter.close()
    rows = g.reporter.path.read_text().splitlines()
    assert rows[0].startswith("t,source,field,action") and len(rows) == 3
    assert ",SPT_LOCAL f1,z,clamp,-12.0000,-8.5000," in rows[1] and ",pass," in rows[2]
