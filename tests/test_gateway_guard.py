"""gateway.guards.attitude: SET_ATTITUDE_TARGET decoding, validation, in-place thrust rewriting, fallback."""

from __future__ import annotations

import math
import os
import struct

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402
from gateway_guards_support import thrust_guard  # noqa: E402

from gateway.guards.attitude import (BASE_LEN, FULL_LEN, MASK_THRUST_BODY, MASK_THRUST_IGNORED, ThrustGuard,  # noqa: E402
                           decode_attitude_target)
from gateway.safety.altitude_filter import AltitudeFilter  # noqa: E402
from gateway.safety.config import SafetyConfig  # noqa: E402
from gateway.vehicle.state import VehicleState  # noqa: E402

MAV = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
LEVEL = (1.0, 0.0, 0.0, 0.0)


def sat_payload(thrust: float = 0.5, q: tuple[float, ...] = LEVEL, mask: int = 7,
                thrust_body: tuple[float, float, float] | None = None, extra: bytes = b"",
                rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> bytes:
    """A SET_ATTITUDE_TARGET payload built by pymavlink, plus the thrust_body extension and unknown bytes."""
    msg = MAV.set_attitude_target_encode(1234, 1, 1, mask, list(q), *rates, thrust)
    msg.pack(MAV)
    raw = msg.get_payload()
    raw += bytes(BASE_LEN - len(raw))
    if thrust_body is not None or extra:
        raw += struct.pack("<3f", *(thrust_body or (0.0, 0.0, 0.0))) + extra
    return raw


def fresh_state(z: float = -5.0, vz: float = 0.0, now: float = 0.0) -> VehicleState:
    s = VehicleState(state_timeout=0.2)
    hb = MAV.heartbeat_encode(2, 12, 129, 6 << 16, 4)
    for msg in (hb, MAV.local_position_ned_encode(1, 0, 0, z, 0, 0, vz), MAV.attitude_encode(1, 0, 0, 0, 0, 0, 0)):
        msg.pack(MAV)
        raw = msg.get_payload()
        s.observe(msg.get_msgId(), 1, 1, raw + bytes(msg.unpacker.size - len(raw)), now)
    return s


def make_guard(state: VehicleState) -> ThrustGuard:
    return thrust_guard(state, AltitudeFilter(SafetyConfig(), 0.4), 0.4)


def test_decode_matches_pymavlink_and_the_extension() -> None:
    p = sat_payload(0.7, (0.5, 0.5, 0.5, 0.5), mask=7, thrust_body=(0.1, 0.2, -0.6))
    sp = decode_attitude_target(p)
    assert sp.thrust_field == pytest.approx(0.7) and sp.q == (0.5, 0.5, 0.5, 0.5)
    assert sp.type_mask == 7 and (sp.target_system, sp.target_component) == (1, 1)
    assert sp.thrust_body == pytest.approx((0.1, 0.2, -0.6)) and sp.thrust == pytest.approx(0.7)
    sp = decode_attitude_target(sat_payload(0.7, mask=7 | MASK_THRUST_BODY, thrust_body=(0, 0, -0.6)))
    assert sp.uses_thrust_body and sp.thrust == pytest.approx(0.6)
    short = decode_attitude_target(sat_payload(0.0, mask=0)[:20])   # v2 zero-truncated
    assert len(short.payload) == FULL_LEN and short.thrust == 0.0
    assert len(decode_attitude_target(sat_payload(0.3), version=1).payload) == BASE_LEN


def test_rewrite_changes_only_the_thrust_float_and_keeps_unknown_extension_bytes() -> None:
    extra = b"\x07\x00\x09"                                             # a future extension
    p = sat_payload(0.9, mask=7, thrust_body=(0.25, -0.5, 0.75), extra=extra)
    sp = decode_attitude_target(p)
    assert sp.payload == p                                               # longer than known: all kept
    out = sp.with_thrust(0.3)                                            # both thrust fields, all else kept
    assert len(out) == len(p) and out[:32] == p[:32] and out[36:47] == p[36:47] and out[51:] == extra
    assert struct.unpack_from("<f", out, 32)[0] == pytest.approx(0.3)
    assert struct.unpack_from("<3f", out, 39) == pytest.approx((0.25, -0.5, -0.3))
    sp = decode_attitude_target(sat_payload(0.0, mask=7 | MASK_THRUST_BODY, thrust_body=(0.25, -0.5, -0.9),
                                            extra=extra))
    out = sp.with_thrust(0.3)
    assert out[:32] == sp.payload[:32] and out[36:47] == sp.payload[36:47] and out[51:] == extra
    assert struct.unpack_from("<f", out, 32)[0] == pytest.approx(0.3)
    assert struct.unpack_from("<3f", out, 39) == pytest.approx((0.25, -0.5, -0.3))


@pytest.mark.parametrize("payload, words", [
    (sat_payload(math.nan), "thrust NaN"),
    (sat_payload(math.inf), "thrust NaN"),
    (sat_payload(1.2), "outside 0..1"),
    (sat_payload(-0.1), "outside 0..1"),
    (sat_payload(0.5, q=(0.9, 0.0, 0.0, 0.0)), "not unit"),
    (sat_payload(0.5, q=(math.nan, 0.0, 0.0, 0.0)), "quaternion NaN"),
    (sat_payload(0.5, mask=0, rates=(0.0, math.nan, 0.0)), "body rate"),
    (sat_payload(0.0, mask=7 | MASK_THRUST_BODY, thrust_body=(0.0, 0.0, -1.5)), "outside 0..1"),
    (sat_payload(0.0, mask=7 | MASK_THRUST_BODY, thrust_body=(math.nan, 0.0, -0.5)), "thrust_body NaN"),
])
def test_unjudgeable_commands_are_recognised(payload: bytes, words: str) -> None:
    assert words in decode_attitude_target(payload).problem()


def test_valid_commands_have_no_problem() -> None:
    assert decode_attitude_target(sat_payload(0.5, q=(0.9, 0, 0, 0), mask=7 | 128)).problem() == ""   # attitude ignored
    assert decode_attitude_target(sat_payload(math.nan, mask=7 | MASK_THRUST_IGNORED)).problem() == ""
    assert decode_attitude_target(sat_payload(0.5, mask=0, rates=(0.1, 0.2, 0.3))).problem() == ""


def test_inactive_filter_forwards_the_original_and_active_filter_limits() -> None:
    g = make_guard(fresh_state(z=-2.0))
    payload, d = g.decide(decode_attitude_target(sat_payload(0.45)), 0.05)
    assert payload is None and d is not None and not d.active and not d.fallback
    g = make_guard(fresh_state(z=-8.5, vz=-1.0))                         # 8.5 m, climbing at 1 m/s
    payload, d = g.decide(decode_attitude_target(sat_payload(0.9)), 0.05)
    assert payload is not None and d.active and not d.infeasible and d.reason == "ceiling"
    assert d.filtered == pytest.approx(35.93 / 73.575, abs=1e-3)          # closed form b / a
    assert struct.unpack_from("<f", payload, 32)[0] == pytest.approx(d.filtered)
    assert d.z == pytest.approx(-8.5) and d.h == pytest.approx((-8.5 + 10.0) ** 2 - 1.0, abs=1e-5)


def test_thrust_ignored_is_rewritten_to_carry_the_judged_neutral_thrust() -> None:
    g = make_guard(fresh_state(z=-8.5, vz=-1.0))                          # nothing latched: neutral (hover)
    payload, d = g.decide(decode_attitude_target(sat_payload(0.9, mask=7 | MASK_THRUST_IGNORED)), 0.0)
    out = decode_attitude_target(payload)
    assert d.nominal == pytest.approx(0.4) and not out.thrust_ignored
    assert out.thrust_field == pytest.approx(d.filtered) and d.filtered == pytest.approx(0.4)


def test_stale_state_falls_back_to_at_most_hover() -> None:
    g = make_guard(fresh_state(z=-5.0))
    payload, d = g.decide(decode_attitude_target(sat_payload(0.9)), 0.5)   # state 0.5 s old
    assert d.fallback and d.active and d.filtered == pytest.approx(0.4) and "stale" in d.reason
    assert struct.unpack_from("<f", payload, 32)[0] == pytest.approx(0.4)
    payload, d = g.decide(decode_attitude_target(sat_payload(0.3)), 0.5)   # below hover: kept
    assert payload is None and d.fallback and not d.active and d.filtered == pytest.approx(0.3)
    payload, d = make_guard(VehicleState()).decide(decode_attitude_target(sat_payload(0.9)), 0.0)
    assert d.fallback and d.reason == "no vehicle" and d.filtered == pytest.approx(0.4)


def test_invalid_command_is_replaced_by_barrier_limited_hover_with_a_sane_attitude() -> None:
    state = fresh_state(z=-5.0)
    g = make_guard(state)
    q = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)
    g.decide(decode_attitude_target(sat_payload(0.5, q=q)), 0.01)            # a valid command first
    payload, d = g.decide(decode_attitude_target(sat_payload(math.nan, q=(2, 0, 0, 0))), 0.02)
    assert d.fallback and d.active and "invalid" in d.reason and math.isnan(d.nominal)
    out = decode_attitude_target(payload)
    assert out.problem() == "" and out.thrust == pytest.approx(0.4) and out.q == pytest.approx(q)
    assert out.type_mask & 7 == 7 and not out.uses_thrust_body
    payload, d = make_guard(state).decide(decode_attitude_target(sat_payload(0.5, q=(0, 0, 0, 0))), 0.02)
    assert decode_attitude_target(payload).q == pytest.approx((1, 0, 0, 0))   # level, current heading (0)


def test_non_finite_telemetry_means_fallback() -> None:
    payload, d = make_guard(fresh_state(z=math.nan)).decide(decode_attitude_target(sat_payload(0.9)), 0.01)
    assert d.fallback and d.reason == "state not finite" and d.filtered == pytest.approx(0.4)


def _tilted_state(autopilot: int, roll: float, z: float = -8.5, vz: float = -1.0) -> VehicleState:
    """A fresh state 8.5 m up, climbing at 1 m/s, rolled by `roll` rad, from an autopilot of that kind."""
    s = VehicleState(state_timeout=0.2)
    msgs = (MAV.heartbeat_encode(2, autopilot, 129, 4, 4), MAV.local_position_ned_encode(1, 0, 0, z, 0, 0, vz),
            MAV.attitude_encode(1, roll, 0, 0, 0, 0, 0))
    for msg in msgs:
        msg.pack(MAV)
        raw = msg.get_payload()
        s.observe(msg.get_msgId(), 1, 1, raw + bytes(msg.unpacker.size - len(raw)), 0.0)
    return s


def test_ardupilot_thrust_is_judged_as_level_because_its_angle_boost_keeps_the_vertical_part() -> None:
    """PX4: a rolled vehicle's thrust has less vertical effect, so the filter allows more of it. ArduPilot
    divides thrust by the tilt cosine: the same command climbs as hard as when level, so the filter must
    allow only what it allows a level vehicle."""
    sp = decode_attitude_target(sat_payload(0.9))
    px4_level, px4_rolled, ap_level, ap_rolled = (
        make_guard(_tilted_state(ap, roll)).decide(sp, 0.0)[1].filtered
        for ap, roll in ((12, 0.0), (12, 0.4), (3, 0.0), (3, 0.4)))
    assert px4_level < 0.9 and ap_level < 0.9            # all of them limited
    assert px4_rolled > px4_level + 1e-3                 # the tilt costs PX4 vertical thrust
    assert ap_rolled == pytest.approx(ap_level, abs=1e-12)
