"""The guard runner toward a signing vehicle: rewritten frames signed with the vehicle key (header, payload and
the client's ids kept), frames forwarded unchanged keep the client's signature, and without the vehicle key
every frame the gateway would change or keep re-judging is dropped with a STATUSTEXT, never the original."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gateway_guards_support import GCS, decode, gcs_frame, make_guards, make_state
from gateway.mavlink import frames
from gateway.mavlink import signing as S

VKEY = bytes(range(40, 72))
POS = 0b110111111000
NOW_UNIX = 1_765_000_000.0


def signing_vehicle(key: bytes | None) -> S.VehicleSigning:
    vs = S.VehicleSigning(S.Signer(key, clock=S.TimestampClock(lambda: NOW_UNIX)) if key else None)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = VKEY, True, 1
    vs.observe(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav))     # the vehicle signs its frames
    return vs


def position(z: float) -> tuple[frames.FrameHeader, bytes]:
    return gcs_frame(GCS.set_position_target_local_ned_encode(77, 1, 1, 1, POS, 1.0, 2.0, z, 0, 0, 0, 0, 0, 0,
                                                              0.25, 0.0))


def takeoff(height_m: float) -> tuple[frames.FrameHeader, bytes]:
    return gcs_frame(GCS.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, float("nan"),
                                             47.3977420, 8.5455940, 488.0 + height_m))


def test_rewritten_frames_are_signed_with_the_vehicle_key() -> None:
    g = make_guards(make_state(z=-2.0))
    g.runner.vehicle_signing = signing_vehicle(VKEY)
    header, frame = position(-12.0)                       # 12 m: clamped to 8.5 m (REWRITE)
    out = g.play(header, frame)
    assert out is not None and out != frame
    assert S.Verifier(VKEY, S.TimestampClock(lambda: NOW_UNIX)).verify(out) is S.Result.OK
    assert out[-13] == S.GATEWAY_LINK_ID and (out[5], out[6]) == (245, 190)
    assert decode(out).z == -8.5
    header, frame = position(-3.0)                        # within the band: forwarded as it came
    assert g.play(header, frame) is frame


def test_without_the_vehicle_key_changes_and_setpoints_are_dropped() -> None:
    g = make_guards(make_state(z=-2.0))
    vs = g.runner.vehicle_signing = signing_vehicle(None)
    assert not vs.can_rewrite()
    for z in (-12.0, -3.0):                               # clamped (REWRITE) and passed setpoints alike
        header, frame = position(z)
        assert g.play(header, frame) is None
    assert vs.refused == 2 and g.rec.to_vehicle == []
    assert ("SET_POSITION_TARGET_LOCAL_NED dropped: signing key needed", 4) in g.rec.texts
    header, frame = takeoff(20.0)                         # clamped takeoff: the changed command is dropped
    assert g.play(header, frame) is None and vs.refused == 3
    header, frame = takeoff(5.0)                          # a command passed unchanged keeps going
    assert g.play(header, frame) is frame


def test_with_another_key_than_the_vehicles_the_gateway_fails_closed() -> None:
    g = make_guards(make_state(z=-2.0))
    vs = g.runner.vehicle_signing = signing_vehicle(bytes(32))
    assert vs.key_mismatch and not vs.can_rewrite()
    header, frame = position(-12.0)
    assert g.play(header, frame) is None
    assert ("SET_POSITION_TARGET_LOCAL_NED dropped: vehicle signs with another key", 4) in g.rec.texts


def test_a_vehicle_that_does_not_sign_gets_unsigned_rewrites() -> None:
    g = make_guards(make_state(z=-2.0))
    header, frame = position(-12.0)
    out = g.play(header, frame)
    assert out is not None and not out[2] & frames.IFLAG_SIGNED and decode(out).z == -8.5


def test_setup_signing_is_never_forwarded_even_when_signed() -> None:
    g = make_guards(make_state(z=-2.0))
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = VKEY, True, 1
    frame = mav.setup_signing_encode(1, 1, list(bytes(32)), 0).pack(mav)   # all zero: disables signing
    assert g.play(frames.parse_header(frame), frame) is None
    assert any("SETUP_SIGNING denied" in text for text, _ in g.rec.texts)
