"""gateway.mavlink.signing against pymavlink's own signing: keys, sign, verify (replay, one-minute window), the
GCS gate's modes and `authenticated`, the vehicle side's fail-closed rule, the `signing:` settings."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gateway.guards import policy
from gateway.mavlink import frames as F
from gateway.mavlink import signing as S
from gateway.safety.config import ConfigError
from fakes import FakeLink, FakeRouter

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))
NOW_UNIX = 1_765_000_000.0                      # a fixed wall clock for the tests (Dec 2025)
NOW_TS = S.unix_to_timestamp(NOW_UNIX)


def signed_mav(key: bytes = KEY, link_id: int = 3, timestamp: int = NOW_TS, sysid: int = 255,
               compid: int = 190) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    mav.signing.sign_outgoing = True
    return mav


def plain_mav(sysid: int = 255, compid: int = 190) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def thrust_frame(mav: mavlink.MAVLink, thrust: float = 0.7) -> bytes:
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, thrust).pack(mav)


def heartbeat(mav: mavlink.MAVLink) -> bytes:
    return mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)


def verifier(key: bytes | None = KEY, wall: float = NOW_UNIX) -> S.Verifier:
    return S.Verifier(key, S.TimestampClock(lambda: wall))


def decoder(key: bytes) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None)
    mav.signing.secret_key = key
    return mav


def block(frame: bytes) -> tuple[int, int]:
    """(link id, timestamp) of a signed frame."""
    return frame[-13], int.from_bytes(frame[-12:-6], "little")


# --------------------------------------------------------------------------------------------- verify

def test_pymavlink_signed_frames_verify_and_replays_are_refused() -> None:
    mav = signed_mav()
    a, b = thrust_frame(mav), thrust_frame(mav)
    v = verifier()
    assert v.verify(a) is S.Result.OK
    assert v.verify(b) is S.Result.OK
    assert v.verify(b) is S.Result.REPLAY            # the same frame again
    assert v.verify(a) is S.Result.REPLAY            # an older one of the same stream
    assert v.streams == {(255, 190, 3): block(b)[1]}
    assert v.counts["ok"] == 2 and v.counts["replay"] == 2


def test_streams_are_per_sysid_compid_link_id() -> None:
    v = verifier()
    assert v.verify(thrust_frame(signed_mav(link_id=3, timestamp=NOW_TS + 50))) is S.Result.OK
    # same timestamp, another link id / component / system: other streams, accepted
    for mav in (signed_mav(link_id=4, timestamp=NOW_TS + 50), signed_mav(compid=191, timestamp=NOW_TS + 50),
                signed_mav(sysid=254, timestamp=NOW_TS + 50)):
        assert v.verify(thrust_frame(mav)) is S.Result.OK
    assert len(v.streams) == 4


def test_wrong_key_unsigned_truncated_and_tampered_frames() -> None:
    v = verifier()
    assert v.verify(thrust_frame(signed_mav(key=OTHER))) is S.Result.BAD_SIGNATURE
    assert v.verify(thrust_frame(plain_mav())) is S.Result.UNSIGNED
    v1 = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(plain_mav(), force_mavlink1=True)
    assert v1[0] == 0xFE and v.verify(v1) is S.Result.UNSIGNED
    good = thrust_frame(signed_mav())
    assert v.verify(good[:-1]) is S.Result.BAD_SIGNATURE
    tampered = bytearray(good)
    tampered[-1] ^= 0x01                              # the signature
    assert v.verify(bytes(tampered)) is S.Result.BAD_SIGNATURE
    later_ts = bytearray(good)
    later_ts[-8] ^= 0x01                              # the timestamp: the signature covers it
    assert v.verify(bytes(later_ts)) is S.Result.BAD_SIGNATURE
    assert verifier(key=None).verify(good) is S.Result.BAD_SIGNATURE
    assert v.verify(good) is S.Result.OK              # none of the bad ones recorded a timestamp


def test_a_forged_frame_does_not_advance_its_stream() -> None:
    """pymavlink records a stream's timestamp before checking the signature; the spec (and the C library)
    check the signature first, so a forged far-future frame cannot lock the real sender out."""
    v = verifier()
    forged = thrust_frame(signed_mav(key=OTHER, timestamp=NOW_TS + 10**9))
    assert v.verify(forged) is S.Result.BAD_SIGNATURE
    assert v.verify(thrust_frame(signed_mav(timestamp=NOW_TS))) is S.Result.OK


def test_new_stream_one_minute_window() -> None:
    v = verifier()
    assert v.verify(thrust_frame(signed_mav(timestamp=NOW_TS - S.NEW_STREAM_WINDOW - 1))) is S.Result.OLD_STREAM
    assert v.verify(thrust_frame(signed_mav(timestamp=NOW_TS - S.NEW_STREAM_WINDOW))) is S.Result.OK
    # a known stream is judged by its own last timestamp only
    assert v.verify(thrust_frame(signed_mav(timestamp=NOW_TS - S.NEW_STREAM_WINDOW + 1))) is S.Result.OK
    assert S.NEW_STREAM_WINDOW == 6_000_000          # one minute of 10 us units


def test_accepted_timestamps_advance_the_local_timestamp() -> None:
    """The local timestamp follows the newest accepted one; new streams are judged against it."""
    v = verifier()
    ahead = NOW_TS + 10 * S.NEW_STREAM_WINDOW
    assert v.verify(thrust_frame(signed_mav(link_id=1, timestamp=ahead))) is S.Result.OK
    assert v.clock.now() == ahead
    assert v.verify(thrust_frame(signed_mav(link_id=2, timestamp=NOW_TS))) is S.Result.OLD_STREAM


def test_stream_table_is_bounded() -> None:
    v = S.Verifier(KEY, S.TimestampClock(lambda: NOW_UNIX), max_streams=2)
    assert v.verify(thrust_frame(signed_mav(link_id=1))) is S.Result.OK
    assert v.verify(thrust_frame(signed_mav(link_id=2))) is S.Result.OK
    assert v.verify(thrust_frame(signed_mav(link_id=3))) is S.Result.TOO_MANY_STREAMS
    assert v.verify(thrust_frame(signed_mav(link_id=1, timestamp=NOW_TS + 9))) is S.Result.OK


# ----------------------------------------------------------------------------------------------- sign

def test_sign_is_byte_for_byte_pymavlink() -> None:
    for link_id, ts in ((0, 1), (3, NOW_TS), (255, S.TIMESTAMP_MAX)):
        ref = thrust_frame(signed_mav(link_id=link_id, timestamp=ts))
        ours = S.sign(thrust_frame(plain_mav()), KEY, link_id, ts)
        assert ours == ref
        assert block(ours) == (link_id, ts)


def test_signed_frames_are_accepted_by_pymavlink_and_keep_header_and_payload() -> None:
    src = thrust_frame(plain_mav(sysid=12, compid=34), 0.25)
    out = S.sign(src, KEY, 7, NOW_TS)
    assert out[2] == F.IFLAG_SIGNED and out[3:10] == src[3:10] and out[10:10 + src[1]] == src[10:10 + src[1]]
    h = F.parse_header(out)
    assert h.signed and F.check_crc(out, h) and len(out) == len(src) + 13
    dec = decoder(KEY)
    msg = dec.decode(bytearray(out))
    assert msg.get_signed() and dec.signing.goodsig_count == 1 and msg.thrust == pytest.approx(0.25)
    with pytest.raises(mavlink.MAVError):
        decoder(OTHER).decode(bytearray(out))


def test_sign_replaces_an_existing_signature() -> None:
    theirs = thrust_frame(signed_mav(key=OTHER, link_id=9, timestamp=5))
    ours = S.sign(theirs, KEY, 191, NOW_TS)
    assert len(ours) == len(theirs) and block(ours) == (191, NOW_TS)
    assert ours == S.sign(thrust_frame(plain_mav()), KEY, 191, NOW_TS)
    assert verifier().verify(ours) is S.Result.OK


def test_sign_refuses_what_cannot_be_signed() -> None:
    v1 = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(plain_mav(), force_mavlink1=True)
    with pytest.raises(ValueError, match="MAVLink 2"):
        S.sign(v1, KEY, 0, 1)
    unknown = b"\xfd\x01\x00\x00\x00\x01\x01\x60\xea\x00\x05\x00\x00"    # msgid 60000, not in the dialect
    with pytest.raises(ValueError, match="not in the dialect"):
        S.sign(unknown, KEY, 0, 1)
    with pytest.raises(ValueError, match="32 bytes"):
        S.sign(thrust_frame(plain_mav()), b"short", 0, 1)
    with pytest.raises(ValueError, match="48 bits"):
        S.sign(thrust_frame(plain_mav()), KEY, 0, S.TIMESTAMP_MAX + 1)


def test_signer_timestamps_strictly_increase_even_when_the_clock_goes_back() -> None:
    wall = [NOW_UNIX]
    signer = S.Signer(KEY, clock=S.TimestampClock(lambda: wall[0]))
    frames = []
    for t in (NOW_UNIX, NOW_UNIX, NOW_UNIX - 100.0, NOW_UNIX + 1.0):
        wall[0] = t
        frames.append(signer.sign(thrust_frame(plain_mav())))
    ts = [block(f)[1] for f in frames]
    assert ts[0] == NOW_TS and ts[1] == NOW_TS + 1 and ts[2] == NOW_TS + 2
    assert ts[3] == S.unix_to_timestamp(NOW_UNIX + 1.0)
    assert all(block(f)[0] == S.GATEWAY_LINK_ID for f in frames) and signer.signed == 4
    v = verifier()
    assert [v.verify(f) for f in frames] == [S.Result.OK] * 4


def test_clock_observe_never_lets_next_fall_behind() -> None:
    c = S.TimestampClock(lambda: NOW_UNIX)
    c.observe(NOW_TS + 500)
    assert c.now() == NOW_TS + 500 and c.next() == NOW_TS + 501
    c.observe(NOW_TS)                                # older: no effect
    assert c.next() == NOW_TS + 502
    assert S.unix_to_timestamp(S.SIGNING_EPOCH_UNIX_S + 1.5) == 150_000
    assert S.unix_to_timestamp(0.0) == 0


def test_frames_signed_by_us_verify_in_pymavlink_with_its_replay_rules() -> None:
    """pymavlink as the receiver (a signing GCS or autopilot library): our timestamps are accepted in order."""
    dec = decoder(KEY)
    dec.signing.timestamp = NOW_TS
    signer = S.Signer(KEY, link_id=5, clock=S.TimestampClock(lambda: NOW_UNIX))
    for _ in range(3):
        assert dec.decode(bytearray(signer.sign(thrust_frame(plain_mav())))).get_signed()
    assert dec.signing.goodsig_count == 3 and dec.signing.stream_timestamps[(5, 255, 190)] == NOW_TS + 2


# ----------------------------------------------------------------------------------------------- keys

def test_key_files(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex().upper() + "\n")
    assert S.read_key_file(raw) == KEY and S.read_key_file(hexf) == KEY
    bad = tmp_path / "bad.key"
    bad.write_bytes(b"x" * 31)
    with pytest.raises(S.KeyFileError, match="bad.key: a key file holds 32 bytes or 64 hex digits, found 31"):
        S.read_key_file(bad)
    notes = tmp_path / "nothex.key"
    notes.write_text("z" * 64)
    with pytest.raises(S.KeyFileError, match="nothex.key"):
        S.read_key_file(notes)
    with pytest.raises(S.KeyFileError, match="missing.key: cannot read the key"):
        S.read_key_file(tmp_path / "missing.key")


def test_passphrase_file_gives_mavproxys_key(tmp_path: Path) -> None:
    from MAVProxy.modules.mavproxy_signing import SigningModule
    mavproxy_key = SigningModule.passphrase_to_key(None, "correct horse")   # self is not used
    p = tmp_path / "gcs.pass"
    p.write_text("correct horse\r\nsecond line ignored\n")
    assert S.read_passphrase_file(p) == mavproxy_key == hashlib.sha256(b"correct horse").digest()
    assert S.key_from_passphrase("correct horse") == mavproxy_key
    empty = tmp_path / "empty.pass"
    empty.write_text("\n")
    with pytest.raises(S.KeyFileError, match="empty.pass: the first line"):
        S.read_passphrase_file(empty)


# ----------------------------------------------------------------------------------------------- gates

def route(router: FakeRouter, link: FakeLink, *frames: bytes) -> list[tuple[bytes, bool]]:
    """What the router routes from `link`, each frame with `authenticated` asked while it is routed."""
    admit = router.admissions.get(id(link))
    out = []
    for f in frames:
        if admit is None or admit(f, F.parse_header(f).msgid):
            out.append((f, S.authenticated(link, f)))
    return out


PASS_IDS = policy.message_ids(policy.Policy.PASS)


class Ticker:
    """A clock that moves on by `step` s at every reading."""

    def __init__(self, step: float = S.NOTICE_GAP_S) -> None:
        self.t, self.step = 0.0, step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


def gate_on(mode: str, notes: list[str] | None = None, t: list[float] | None = None
            ) -> tuple[FakeRouter, FakeLink, S.GcsGate]:
    link = FakeLink("gcs")
    router = FakeRouter(FakeLink("vehicle"), link)
    clock = (lambda: t[0]) if t is not None else Ticker()
    gate = S.GcsGate("gcs", verifier(), mode, PASS_IDS, notes.append if notes is not None else None, clock)
    gate.install(router, link)
    return router, link, gate


def test_required_drops_unsigned_bad_and_replayed_frames() -> None:
    notes: list[str] = []
    router, link, gate = gate_on("required", notes)
    mav = signed_mav()
    good = [thrust_frame(mav), heartbeat(mav)]
    unsigned = [thrust_frame(plain_mav()), heartbeat(plain_mav())]
    forged = thrust_frame(signed_mav(key=OTHER))
    out = route(router, link, *good, *unsigned, forged, good[0])         # good[0] again: a replay
    assert out == [(good[0], True), (good[1], True)]
    assert gate.dropped == {"unsigned": 2, "bad_signature": 1, "replay": 1}
    assert notes == ["gcs: unsigned SET_ATTITUDE_TARGET dropped (signing required)",
                     "gcs: unsigned HEARTBEAT dropped (signing required)",
                     "gcs: bad signature SET_ATTITUDE_TARGET dropped (signing required)",
                     "gcs: replay SET_ATTITUDE_TARGET dropped (signing required)"]
    assert "gcs sig ok 2 unsigned 2 bad 1 replay 1 drop 4" == gate.status()


def test_required_for_control_lets_pass_messages_through_unauthenticated() -> None:
    router, link, gate = gate_on("required_for_control")
    hb, sp = heartbeat(plain_mav()), thrust_frame(plain_mav())
    param_set = plain_mav().param_set_encode(1, 191, b"AG_ENABLE", 0, 9).pack(plain_mav())
    signed_sp = thrust_frame(signed_mav())
    assert route(router, link, hb, sp, param_set, signed_sp) == [(hb, False), (signed_sp, True)]
    assert gate.dropped == {"unsigned": 2}
    assert mavlink.MAVLINK_MSG_ID_HEARTBEAT in PASS_IDS and mavlink.MAVLINK_MSG_ID_PARAM_SET not in PASS_IDS


def test_optional_routes_everything_and_marks_only_good_signatures() -> None:
    router, link, gate = gate_on("optional")
    mav = signed_mav()
    good = thrust_frame(mav)
    unsigned, forged = thrust_frame(plain_mav()), thrust_frame(signed_mav(key=OTHER))
    out = route(router, link, good, unsigned, forged, good)
    assert out == [(good, True), (unsigned, False), (forged, False), (good, False)]   # the replay: False
    assert not gate.dropped


def test_authenticated_is_only_true_for_the_frame_being_routed() -> None:
    router, link, gate = gate_on("optional")
    good, later = thrust_frame(signed_mav()), thrust_frame(plain_mav(), 0.3)
    assert route(router, link, good) == [(good, True)]
    assert S.authenticated(link, bytearray(good))     # the same bytes, copied, while it is routed
    assert not S.authenticated(link, later)           # another frame
    assert route(router, link, later) == [(later, False)]
    assert not S.authenticated(link, good)            # once the next frame is routed
    assert not S.authenticated(FakeLink("gcs"), good)  # a link without a gate


def test_drop_notices_are_rate_limited_per_reason_and_message() -> None:
    notes: list[str] = []
    t = [0.0]
    router, link, gate = gate_on("required", notes, t)
    route(router, link, *[thrust_frame(plain_mav())] * 3)
    t[0] = S.NOTICE_GAP_S
    route(router, link, heartbeat(plain_mav()), thrust_frame(plain_mav()))
    t[0] = S.DROP_NOTICE_PERIOD_S + 0.1
    route(router, link, thrust_frame(plain_mav()), heartbeat(plain_mav()))   # the second: within the gap
    assert notes == ["gcs: unsigned SET_ATTITUDE_TARGET dropped (signing required)",
                     "gcs: unsigned HEARTBEAT dropped (signing required)",
                     "gcs: unsigned SET_ATTITUDE_TARGET dropped (signing required)"]
    assert gate.dropped["unsigned"] == 7              # every drop counted, said or not


def test_a_flood_of_unknown_message_ids_is_said_once_and_kept_in_bounded_memory() -> None:
    notes: list[str] = []
    router, link, gate = gate_on("required", notes, [0.0])
    flood = [bytes((0xFD, 1, 0, 0, 0, 245, 190)) + (60000 + i).to_bytes(3, "little") + b"\x05\x00\x00"
             for i in range(500)]
    route(router, link, *flood)
    assert gate.dropped["unsigned"] == 500
    assert notes == ["gcs: unsigned unknown message dropped (signing required)"] and len(gate._noticed) == 1


# -------------------------------------------------------------------------------------------- vehicle

def test_vehicle_signing_fails_closed_without_a_key() -> None:
    vs = S.VehicleSigning(None)
    assert vs.can_rewrite() and vs.observe(heartbeat(plain_mav(1, 1))) == ""
    frame = thrust_frame(plain_mav())
    assert vs.sign(frame) is frame                    # no key: unchanged
    note = vs.observe(heartbeat(signed_mav(sysid=1, compid=1)))
    assert "signing key needed" in note and not vs.can_rewrite()
    assert vs.observe(heartbeat(signed_mav(sysid=1, compid=1, timestamp=NOW_TS + 9))) == ""   # said once
    assert "if the vehicle signs" in vs.start_notice()


def test_vehicle_signing_signs_with_the_vehicle_key_and_detects_another_key() -> None:
    vs = S.VehicleSigning(S.Signer(KEY, clock=S.TimestampClock(lambda: NOW_UNIX)))
    assert vs.observe(heartbeat(signed_mav(sysid=1, compid=1))) == "" and vs.can_rewrite()
    out = vs.sign(thrust_frame(plain_mav()))
    assert block(out) == (S.GATEWAY_LINK_ID, NOW_TS + 1)   # after the vehicle's timestamp NOW_TS
    assert verifier().verify(out) is S.Result.OK
    note = vs.observe(heartbeat(signed_mav(key=OTHER, sysid=1, compid=1)))
    assert "another key" in note and not vs.can_rewrite() and "KEY MISMATCH" in vs.status()


# ------------------------------------------------------------------------------------------- settings

def write_key(tmp_path: Path, name: str, key: bytes = KEY) -> str:
    p = tmp_path / name
    p.write_bytes(key)
    return str(p)


def test_settings_defaults_and_keys(tmp_path: Path) -> None:
    s = S.SigningSettings.from_dict(None)
    assert s.gcs == "off" and s.key("vehicle") is None
    assert S.SigningSettings.from_dict({"gcs": False}).gcs == "off"       # YAML's bare `off`
    pas = tmp_path / "p.txt"
    pas.write_text("pw\n")
    s = S.SigningSettings.from_dict({"gcs": "required", "keys": {"vehicle": write_key(tmp_path, "v.key", OTHER),
                                                                 "gcs1": write_key(tmp_path, "g1.key")},
                                     "passphrases": {"gcs": str(pas)}})
    assert s.key("vehicle") == OTHER and s.key("gcs1") == KEY
    assert s.key("gcs0") == s.key("gcs") == hashlib.sha256(b"pw").digest()


@pytest.mark.parametrize("data, key, reason", [
    ({"gcs": "always"}, "signing.gcs", "must be one of off, optional, required_for_control, required"),
    ({"gcs": True}, "signing.gcs", "must be one of"),
    ({"mode": "off"}, "signing.mode", "unknown key"),
    ({"keys": ["a"]}, "signing.keys", "must be a mapping"),
    ({"keys": {"radio": "/x"}}, "signing.keys.radio", "unknown link name"),
    ({"keys": {"gcs": 3}}, "signing.keys.gcs", "must be a file path"),
    ({"keys": {"vehicle": "/nonexistent/v.key"}}, "signing.keys.vehicle", "cannot read the key"),
    ({"gcs": "required_for_control", "keys": {"vehicle": "VKEY"}}, "signing.gcs", "needs a GCS key"),
    ({"keys": {"gcs": "VKEY"}, "passphrases": {"gcs": "VKEY"}}, "signing.passphrases.gcs", "give one of them"),
])
def test_settings_errors_name_the_key(tmp_path: Path, data: dict, key: str, reason: str) -> None:
    vkey = write_key(tmp_path, "v.key")
    for table in ("keys", "passphrases"):
        if isinstance(data.get(table), dict):
            data[table] = {k: (vkey if v == "VKEY" else v) for k, v in data[table].items()}
    with pytest.raises(ConfigError) as e:
        S.SigningSettings.from_dict(data)
    assert e.value.key == key and reason in e.value.reason


def test_setup_installs_gates_by_mode(tmp_path: Path) -> None:
    keys = {"vehicle": write_key(tmp_path, "v.key", OTHER), "gcs0": write_key(tmp_path, "g.key")}

    def router() -> FakeRouter:
        return FakeRouter(FakeLink("vehicle"), FakeLink("gcs0"), FakeLink("gcs1"))

    assert S.setup(S.SigningSettings(), router(), PASS_IDS).status() == "signing off"
    r = router()
    off = S.setup(S.SigningSettings.from_dict({"keys": keys}), r, PASS_IDS)
    assert off.gates == [] and off.vehicle.signer.key == OTHER
    assert set(r.admissions) == {id(r.vehicle)}          # the vehicle link's admission only
    assert off.status() == "vehicle sig unsigned key signed 0 refused 0 drop 0"
    r = router()
    opt = S.setup(S.SigningSettings.from_dict({"gcs": "optional", "keys": keys}), r, PASS_IDS)
    assert [g.name for g in opt.gates] == ["gcs0"]    # gcs1 has no key: nothing to verify
    with pytest.raises(ValueError, match="already"):
        opt.gates[0].install(r, r.gcs_links[0])
    r = router()
    notes: list[str] = []
    req = S.setup(S.SigningSettings.from_dict({"gcs": "required", "keys": keys}), r, PASS_IDS, notes.append,
                  Ticker())
    assert [g.name for g in req.gates] == ["gcs0", "gcs1"]
    g0, g1 = r.gcs_links
    own = r.signers[id(g0)](heartbeat(plain_mav(1, 191)))   # the gateway's own frames to gcs0: its key
    assert S.Verifier(KEY).verify(own) is S.Result.OK and own[-13] == S.GATEWAY_LINK_ID
    assert id(g1) not in r.signers                    # no key: nothing to sign with
    # gcs1 has no key under `required`: nothing from it is authenticated, all of it is dropped
    signed = thrust_frame(signed_mav(timestamp=S.TimestampClock().next()))     # the real clock: a fresh stream
    assert route(r, g1, signed, heartbeat(plain_mav())) == []
    assert route(r, g0, signed) == [(signed, True)]
    assert "gcs1: signature required" in req.start_notices()
    assert "gcs0: key is not the vehicle key: a signing vehicle refuses its frames forwarded unchanged" \
        in req.start_notices()
    assert notes == ["gcs1: bad signature SET_ATTITUDE_TARGET dropped (signing required)",
                     "gcs1: unsigned HEARTBEAT dropped (signing required)"]
    notes.clear()
    # the vehicle's heartbeats tell whether it signs (with the vehicle key here: nothing to say)
    r.from_vehicle(heartbeat(signed_mav(key=OTHER, sysid=1, compid=1, timestamp=S.TimestampClock().next())))
    assert req.vehicle.vehicle_signs and req.vehicle.can_rewrite() and notes == []
    r = router()
    t = [100.0]
    nokey = S.setup(S.SigningSettings.from_dict({"gcs": "optional"}), r, PASS_IDS, notes.append, lambda: t[0])
    vmav = signed_mav(key=OTHER, sysid=1, compid=1)
    r.from_vehicle(heartbeat(vmav))
    assert not nokey.vehicle.can_rewrite() and notes == [nokey.vehicle.notice()]
    t[0] += S.VEHICLE_NOTICE_PERIOD_S - 0.1
    r.from_vehicle(heartbeat(vmav))
    assert len(notes) == 1
    t[0] += 0.2
    r.from_vehicle(heartbeat(vmav))                   # repeated while it holds, for GCSs that came later
    assert notes == [nokey.vehicle.notice()] * 2


def test_signing_section_of_the_gateway_config(tmp_path: Path) -> None:
    from gateway.config import GatewayConfig, load_config
    key = write_key(tmp_path, "g.key")
    path = tmp_path / "gw.yaml"
    path.write_text(f"signing:\n  gcs: off\n  keys:\n    gcs: {key}\n")
    c = load_config(path)
    assert c.signing.gcs == "off" and c.signing.key("gcs") == KEY
    assert GatewayConfig().signing.gcs == "off"
    with pytest.raises(ConfigError, match=r"^signing.gcs: required needs a GCS key"):
        GatewayConfig.from_dict({"signing": {"gcs": "required"}})


def test_vehicle_link_admission_with_the_key() -> None:
    """Once the vehicle's frames verified with the key, unsigned, forged and replayed frames on the vehicle
    link are dropped (the vehicle's state comes from what it signed); RADIO_STATUS passes unsigned."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        r = FakeRouter(FakeLink("vehicle"), FakeLink("gcs"))
        notes: list[str] = []
        sig = S.setup(S.SigningSettings.from_dict({"keys": {"vehicle": write_key(Path(tmp), "v.key")}}), r,
                      PASS_IDS, notes.append, Ticker(S.DROP_NOTICE_PERIOD_S))
    vehicle = r.vehicle
    vmav = signed_mav(sysid=1, compid=1, timestamp=S.TimestampClock().next())
    spoof = plain_mav(1, 1).local_position_ned_encode(0, 0, 0, 0.0, 0, 0, 0).pack(plain_mav(1, 1))
    assert route(r, vehicle, spoof) == [(spoof, False)]       # before the vehicle showed it signs: routed
    hb = heartbeat(vmav)
    assert route(r, vehicle, hb) == [(hb, False)] and sig.vehicle.verified
    radio = plain_mav(1, 68).radio_status_encode(200, 190, 50, 40, 30, 0, 0).pack(plain_mav(1, 68))
    forged = heartbeat(signed_mav(key=OTHER, sysid=1, compid=1, timestamp=S.TimestampClock().next()))
    assert route(r, vehicle, spoof, hb, forged, radio) == [(radio, False)]
    assert sig.vehicle.dropped == {"unsigned": 1, "replay": 1, "bad_signature": 1}
    assert notes[0] == "vehicle link: unsigned frame dropped (the vehicle signs)" and len(notes) == 3
    assert sig.status().startswith("vehicle sig unsigned key signed 0 refused 0 drop 3")
