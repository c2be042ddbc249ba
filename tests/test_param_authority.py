"""gateway.params, the parameter authority: ranges checked identically for the YAML file and PARAM_SET,
non-finite values refused in every encoding, relaxing sets refused unless authenticated (or `params.relax`
says otherwise) while tightening is always taken, the config file as the floor for the param file, and the
relaxed state (status, announcement). PARAM_SETs are pymavlink-encoded and cut by gateway.mavlink.frames."""

from __future__ import annotations

import logging
import math
import os
import struct
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gateway.config import GatewayConfig, load_config
from gateway.mavlink import frames
from gateway.params import (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_UINT8, PARAMS,
                            ParamServer, apply_changes, config_value, float32, load_overrides, relaxations,
                            spec_for, split_overrides)
from gateway.safety.config import ConfigError

SYSID, COMPID = 1, 191
#: A config with room to relax every parameter within its range (a floor, braking awareness, a robust margin,
#: thrust limits inside 0..1, latency awareness, the hold fallback); the rest is the packaged default.
ROOM = ("safety:\n  floor_height_m: 1.0\n  thrust_min: 0.1\n  thrust_max: 0.9\n  robust_delta_mps2: 1.0\n"
        "  braking_aware: true\n  latency_prediction: true\n  command_latency_s: 0.1\ngateway:\n  fallback: hold\n")
#: From ROOM: a value that relaxes each parameter and one that tightens it (None: no direction tightens).
RELAX_TIGHTEN = {
    "AG_CEIL_H": (20.0, 8.0), "AG_MARGIN": (0.5, 1.5), "AG_FLOOR_H": (-1.0, 2.0), "AG_FLOOR_MARGIN": (0.3, 0.7),
    "AG_BARRIER": (1.0, None), "AG_ALPHA": (30.02, 20.0), "AG_BETA": (10.96, 12.0), "AG_ENABLE": (0.0, None),
    "AG_MONITOR": (1.0, None), "AG_FILT_RATE": (50.0, 200.0), "AG_STATE_TOUT": (0.5, 0.1),
    "AG_CMD_TOUT": (1.0, 0.3), "AG_HOVER_THR": (0.5, None), "AG_THR_MIN": (0.2, 0.05), "AG_THR_MAX": (1.0, 0.8),
    "AG_POS_MARGIN": (0.1, 0.75), "AG_VEL_GAMMA": (2.0, 0.5), "AG_ROBUST_DELTA": (0.5, 2.0),
    "AG_BRAKE_AWARE": (0.0, None), "AG_BRAKE_ACCEL": (7.0, 3.0), "AG_FALLBACK": (0.0, 2.0),
    "AG_LAT_PRED": (0.0, None), "AG_CMD_LAT": (0.05, 0.2),
}


def room() -> GatewayConfig:
    return GatewayConfig.from_dict(yaml.safe_load(ROOM), source="room")


class Server:
    """A ParamServer over a mutable config; sets are pymavlink-encoded PARAM_SET frames."""

    def __init__(self, config: GatewayConfig, persist: Path | None = None) -> None:
        self.config = config
        self.server = ParamServer(lambda: self.config, self._apply, persist)
        self.gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.texts: list[tuple[int, str]] = []

    def _apply(self, cfg: GatewayConfig) -> None:
        self.config = cfg

    def set(self, name: str, value: float, ptype: int = MAV_PARAM_TYPE_REAL32, signed: bool = False,
            raw4: bytes | None = None) -> float:
        """PARAM_SET (with the 4 value bytes `raw4` if given); the PARAM_VALUE answer's value."""
        msg = mav2.MAVLink_param_set_message(SYSID, COMPID, name.encode(), 0.0 if raw4 else value, ptype)
        wire = msg.pack(self.gcs)
        if raw4 is not None:                                   # the value bytes exactly, CRC recomputed
            payload = raw4 + struct.pack("<BB16sB", SYSID, COMPID, name.encode(), ptype)
            wire = msg._pack(self.gcs, msg.crc_extra, payload)
        (frame, *_), = frames.FrameSplitter(stream=False).feed_raw(wire)
        header = frames.parse_header(frame)
        reply = self.server.handle(header.msgid, frames.full_payload(frame, header), SYSID, signed)
        self.texts.extend(reply.statustexts)
        (msgid, payload), = reply.messages
        value_out, _count, _index, raw_id, ptype_out = struct.unpack("<fHH16sB", payload)
        assert raw_id.rstrip(b"\0").decode() == name and ptype_out == MAV_PARAM_TYPE_REAL32
        return value_out

    def text(self) -> str:
        return " ".join(t for _sev, t in self.texts)


def now_value(s: Server, name: str) -> float:
    """The parameter's value in force as a PARAM_VALUE carries it (float32)."""
    spec = spec_for(name)
    return float32(spec.to_param(config_value(s.config, spec.key)))


# ------------------------------------------------------------------------------------------ ranges

OUT_OF_RANGE = [
    ("AG_HOVER_THR", "gateway", "hover_thrust", 1e-9), ("AG_HOVER_THR", "gateway", "hover_thrust", 0.97),
    ("AG_STATE_TOUT", "gateway", "state_timeout", 1e-9), ("AG_STATE_TOUT", "gateway", "state_timeout", 2.0),
    ("AG_CEIL_H", "safety", "ceiling_height_m", 3.4e38), ("AG_CEIL_H", "safety", "ceiling_height_m", 121.0),
    ("AG_FILT_RATE", "gateway", "filter_rate_hz", 1.0), ("AG_FILT_RATE", "gateway", "filter_rate_hz", 19.9),
    ("AG_THR_MIN", "safety", "thrust_min", 0.95), ("AG_ALPHA", "safety", "alpha", 20000.0),
    ("AG_BETA", "safety", "beta", 300.0), ("AG_BRAKE_ACCEL", "safety", "brake_accel_mps2", 20.0),
    ("AG_MARGIN", "safety", "margin_m", 0.05), ("AG_CMD_TOUT", "gateway", "command_timeout", 1e-9),
    ("AG_VEL_GAMMA", "safety", "velocity_gamma", 50.0), ("AG_ROBUST_DELTA", "safety", "robust_delta_mps2", 9.0),
]


@pytest.mark.parametrize("name, section, key, value", OUT_OF_RANGE)
def test_a_value_out_of_range_is_refused_alike_by_the_file_and_by_a_signed_set(
        tmp_path: Path, name: str, section: str, key: str, value: float) -> None:
    p = tmp_path / "gw.yaml"
    p.write_text(yaml.safe_dump({section: {key: value}}))
    with pytest.raises(ConfigError) as e:
        load_config(p)
    eq25 = name == "AG_ALPHA"                              # with beta 11, alpha 20000 first breaks eq. 25
    assert e.value.key == ("safety.beta" if eq25 else f"{section}.{key}")
    s = Server(load_config())
    before = now_value(s, name)
    assert s.set(name, value, signed=True) == pytest.approx(before)          # old value answered
    assert s.server.sets_rejected == 1 and s.server.sets_accepted == 0
    assert f"{name} " in s.text() and "rejected" in s.text()


def test_every_range_bound_is_accepted_and_just_outside_refused() -> None:
    """The bounds in the table are the numbers the validation uses: lo and hi pass, lo - e and hi + e fail."""
    base = room()
    for spec in PARAMS:
        if spec.kind not in ("real", "hover", "floor"):
            continue
        hi = spec.bound_hi({"params.max_ceiling_m": base.params.max_ceiling_m})
        for v, ok in ((spec.lo, True), (hi, True), (spec.lo - 1e-3, spec.kind == "floor"), (hi * 1.01 + 1e-3, False)):
            try:
                spec.check(v, {"params.max_ceiling_m": base.params.max_ceiling_m})
                passed = True
            except ConfigError as e:
                passed = False
                assert e.key == spec.key and spec.name in e.reason
            assert passed == ok or (spec.kind == "floor" and v < 0), (spec.name, v)


def load_error(path: Path, text: str) -> ConfigError:
    """The ConfigError loading `text` as the config file at `path` raises."""
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    return e.value


def test_max_ceiling_is_a_config_key_for_the_file_and_the_set(tmp_path: Path) -> None:
    p = tmp_path / "gw.yaml"
    e = load_error(p, "params:\n  max_ceiling_m: 50\nsafety:\n  ceiling_height_m: 60\n")
    assert e.key == "safety.ceiling_height_m" and "params.max_ceiling_m" in e.reason
    p.write_text("params:\n  max_ceiling_m: 50\n  relax: any\n")
    s = Server(load_config(p))
    assert s.set("AG_CEIL_H", 60.0) == 10.0 and s.set("AG_CEIL_H", 50.0) == 50.0
    for bad, key in (("params:\n  relax: sometimes\n", "params.relax"), ("params:\n  max_ceiling_m: -1\n",
                                                                           "params.max_ceiling_m"),
                     ("params:\n  ceiling: 3\n", "params.ceiling")):
        p.write_text(bad)
        with pytest.raises(ConfigError) as e:
            load_config(p)
        assert e.value.key == key


def test_the_faster_hocbf_root_must_not_exceed_the_filter_rate(tmp_path: Path) -> None:
    """alpha 100, beta 30: roots 3.8 and 26.2 1/s; at 20 Hz the faster one is too fast, at 100 Hz not."""
    p = tmp_path / "gw.yaml"
    e = load_error(p, "safety:\n  alpha: 100\n  beta: 30\ngateway:\n  filter_rate_hz: 20\n")
    assert e.key == "safety.beta" and "p2 = 26.18" in e.reason
    p.write_text("safety:\n  alpha: 100\n  beta: 30\n")
    s = Server(load_config(p))
    assert s.set("AG_FILT_RATE", 20.0, signed=True) == 100.0                 # rate below p2: refused
    assert "safety.beta" in s.text()
    assert s.set("AG_FILT_RATE", 30.0, signed=True) == 30.0


def test_the_adapted_hocbf_root_must_not_exceed_the_filter_rate(tmp_path: Path) -> None:
    """Once the hover estimate converged the default profile judges with adaptive_alpha / adaptive_beta:
    900 / 60 gives p1 = p2 = 30 1/s, too fast for 25 Hz though the unadapted 30 / 11 (5, 6 1/s) is not; the
    paper profile does not adapt, so its gains alone are checked."""
    p = tmp_path / "gw.yaml"
    e = load_error(p, "safety:\n  adaptive_alpha: 900\n  adaptive_beta: 60\ngateway:\n  filter_rate_hz: 25\n")
    assert e.key == "safety.adaptive_beta" and "p2 = 30 1/s once adapted" in e.reason
    p.write_text("safety:\n  adaptive_alpha: 900\n  adaptive_beta: 60\ngateway:\n  filter_rate_hz: 30\n")
    assert load_config(p).gateway.filter_rate_hz == 30.0
    p.write_text("safety:\n  profile: paper\n  adaptive_alpha: 900\n  adaptive_beta: 60\n"
                 "gateway:\n  filter_rate_hz: 25\n")
    assert load_config(p).gateway.filter_rate_hz == 25.0


# ------------------------------------------------------------------------------------------ encodings

NAN_BYTES = struct.pack("<f", math.nan)
INF_BYTES = struct.pack("<f", math.inf)


@pytest.mark.parametrize("ptype, raw4", [
    (MAV_PARAM_TYPE_REAL32, NAN_BYTES), (MAV_PARAM_TYPE_REAL32, INF_BYTES),
    (MAV_PARAM_TYPE_REAL32, struct.pack("<f", -math.inf)),
    (MAV_PARAM_TYPE_INT32, NAN_BYTES),            # bytewise this is int 2143289344 (the old 2.1e9)
    (MAV_PARAM_TYPE_INT32, INF_BYTES), (MAV_PARAM_TYPE_UINT8, NAN_BYTES),
])
def test_non_finite_values_are_refused_in_every_encoding(ptype: int, raw4: bytes) -> None:
    for name in ("AG_CEIL_H", "AG_STATE_TOUT", "AG_FLOOR_H", "AG_ENABLE", "AG_HOVER_THR"):
        s = Server(GatewayConfig.from_dict(yaml.safe_load(ROOM) | {"params": {"relax": "any"}}))
        before = now_value(s, name)
        assert s.set(name, 0.0, ptype, raw4=raw4) == before, name
        assert s.server.sets_rejected == 1 and "not finite" in s.text()
        assert s.config == s.server.floor


def test_integer_encodings_of_an_in_range_value_still_work() -> None:
    s = Server(room())
    assert s.set("AG_FILT_RATE", 200.0, MAV_PARAM_TYPE_INT32) == 200.0            # C cast (ArduPilot style)
    assert s.set("AG_FALLBACK", 0.0, MAV_PARAM_TYPE_INT32, raw4=struct.pack("<i", 2)) == 2.0   # bytewise (PX4)
    assert s.set("AG_CEIL_H", 0.0, MAV_PARAM_TYPE_INT32, raw4=struct.pack("<i", 2 ** 31 - 1)) == 10.0  # range


# ------------------------------------------------------------------------------------------ relaxing

def test_the_direction_table_covers_every_parameter() -> None:
    assert set(RELAX_TIGHTEN) == {p.name for p in PARAMS}
    assert {p.name for p in PARAMS if p.relax == "change"} == {"AG_HOVER_THR", "AG_LAT_PRED"}
    for name, (relax, tighten) in RELAX_TIGHTEN.items():
        spec = spec_for(name)
        base = config_value(room(), spec.key)
        assert spec.relaxes(base, spec.to_config(relax)), name
        if tighten is not None:
            assert not spec.relaxes(base, spec.to_config(tighten)), name
            assert spec.relaxes(spec.to_config(tighten), base), name       # and back relaxes


@pytest.mark.parametrize("name", list(RELAX_TIGHTEN))
def test_relaxing_is_refused_unsigned_accepted_signed_and_tightening_always_taken(name: str) -> None:
    relax, tighten = RELAX_TIGHTEN[name]
    s = Server(room())
    before = now_value(s, name)
    assert s.set(name, relax) == before                         # unsigned: unchanged value answered
    assert s.server.sets_refused == 1 and s.config == s.server.floor
    assert f"{name} {relax:g} refused" in s.text() and "needs a signed link" in s.text()
    assert s.set(name, relax, signed=True) == pytest.approx(relax)
    assert s.server.relaxed == (name,)
    if tighten is not None:
        t = Server(room())
        assert t.set(name, tighten) == pytest.approx(tighten)     # unsigned tightening
        assert t.server.sets_refused == 0 and t.server.relaxed == ()
        assert t.set(name, before) == pytest.approx(tighten)      # back up is relaxing again: refused


def test_relax_any_takes_unsigned_relaxations_and_never_refuses_signed_ones() -> None:
    cfg = GatewayConfig.from_dict(yaml.safe_load(ROOM) | {"params": {"relax": "any"}})
    s = Server(cfg)
    assert s.set("AG_ENABLE", 0.0) == 0.0 and s.config.safety.enabled is False
    cfg = GatewayConfig.from_dict(yaml.safe_load(ROOM) | {"params": {"relax": "never"}})
    n = Server(cfg)
    assert n.set("AG_ENABLE", 0.0, signed=True) == 1.0 and "params.relax is never" in n.text()
    assert n.set("AG_CEIL_H", 8.0) == 8.0                          # tightening still taken


def test_the_documented_attacks_are_refused_unsigned() -> None:
    """The issue's list: AG_ENABLE 0, AG_MONITOR 1, AG_CEIL_H 1000, AG_THR_MIN 0.95, AG_ALPHA 20000 after
    AG_BETA 300, AG_FILT_RATE 1; broadcast (target component 0) too."""
    s = Server(load_config())
    for name, value in (("AG_ENABLE", 0.0), ("AG_MONITOR", 1.0), ("AG_CEIL_H", 1000.0), ("AG_THR_MIN", 0.95),
                        ("AG_BETA", 300.0), ("AG_ALPHA", 20000.0), ("AG_FILT_RATE", 1.0)):
        s.set(name, value)
    assert s.config == s.server.floor and s.server.sets_accepted == 0
    payload = mav2.MAVLink_param_set_message(0, 0, b"AG_ENABLE", 0.0, MAV_PARAM_TYPE_REAL32).pack(s.gcs)
    (frame, *_), = frames.FrameSplitter(stream=False).feed_raw(payload)
    s.server.handle(23, frames.full_payload(frame, frames.parse_header(frame)), SYSID)
    assert s.config.safety.enabled is True
    assert (s.server.sets_refused, s.server.sets_rejected) == (3, 5)      # relaxing refused; out of range rejected


# ------------------------------------------------------------------------------------------ the floor

def test_param_file_values_that_relax_the_config_file_are_ignored_with_a_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "params.yaml"
    path.write_text("safety:\n  enabled: false\n  ceiling_height_m: 8.0\n  alpha: 40.0\n"
                    "gateway:\n  monitor_only: true\n  unknown_messages: pass\n  filter_rate_hz: 200.0\n")
    base = load_config()
    with caplog.at_level(logging.WARNING, logger="gateway.params"):
        cfg = load_overrides(path, base)
    assert cfg.safety.enabled is True and cfg.gateway.monitor_only is False and cfg.safety.alpha == 30.0
    assert cfg.gateway.unknown_messages == "drop"                # not a parameter: never from the param file
    assert cfg.safety.ceiling_height_m == 8.0 and cfg.gateway.filter_rate_hz == 200.0    # tightening kept
    assert cfg.floor is base and relaxations(base, cfg) == []
    logged = caplog.text
    for key in ("safety.enabled", "gateway.monitor_only", "safety.alpha", "gateway.unknown_messages"):
        assert f"ignored {key}" in logged
    s = Server(cfg, path)
    start = " ".join(t for _sev, t in s.server.start_reply().statustexts)
    assert "ignored safety.enabled" in start and "ignored gateway.unknown_messages" in start
    assert s.server.announcement().statustexts == [] and s.server.relaxed_status == ""
    # the next write drops the ignored keys and keeps the tightening ones
    assert s.set("AG_MARGIN", 1.5) == 1.5
    assert yaml.safe_load(path.read_text()) == {"safety": {"ceiling_height_m": 8.0, "margin_m": 1.5},
                                                "gateway": {"filter_rate_hz": 200.0}}


def test_an_accepted_relaxation_applies_live_is_announced_and_not_saved(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    s = Server(load_config(), path)
    assert s.set("AG_CEIL_H", 8.0) == 8.0                      # tightening: saved
    assert s.set("AG_CEIL_H", 20.0, signed=True) == 20.0        # relaxing the file (10): live, not saved
    assert s.server.relaxed == ("AG_CEIL_H",)
    assert s.server.relaxed_status == "RELAXED AG_CEIL_H 20 (file 10)"
    assert "params set 2 bad 0 refused 0 RELAXED AG_CEIL_H 20 (file 10)" == s.server.status()
    assert "RELAXED (file 10), not saved" in s.text()
    (sev, text), = s.server.announcement().statustexts
    assert sev == 4 and text.startswith("limits relaxed: AG_CEIL_H 20")        # MAV_SEVERITY_WARNING
    assert yaml.safe_load(path.read_text()) in (None, {})     # the tightening 8 was replaced, 20 not saved
    restarted = load_overrides(path, load_config())
    assert restarted.safety.ceiling_height_m == 10.0
    assert s.set("AG_CEIL_H", 10.0) == 10.0 and s.server.relaxed == ()      # back to the file: tightening


def test_split_overrides_keeps_wrong_types_for_the_validation_to_name() -> None:
    kept, ignored = split_overrides(load_config(), {"safety.alpha": [1], "safety.beta": 20.0, "gateway.x": 1})
    assert kept == {"safety.alpha": [1], "safety.beta": 20.0} and set(ignored) == {"gateway.x"}
    with pytest.raises(ConfigError) as e:
        apply_changes(load_config(), kept)
    assert e.value.key == "safety.alpha"


# ------------------------------------------------------------------------------------------ in the app

def test_the_gateway_says_ignored_values_at_start_and_the_relaxed_state_every_minute(tmp_path: Path) -> None:
    from fakes import FakeClock
    from test_gateway_app import GCS, FakeRouter, decode

    from gateway.app import Gateway
    from gateway.params import RELAXED_ANNOUNCE_PERIOD_S

    path = tmp_path / "params.yaml"
    path.write_text("safety:\n  enabled: false\ngateway:\n  filter_rate_hz: 200.0\n")
    base = GatewayConfig.from_dict({"params": {"relax": "any"}})
    cfg = load_overrides(path, base)                       # as the CLI does
    router, clock = FakeRouter(), FakeClock(100.0)
    gw = Gateway(cfg, router, [router.link], clock=clock, param_file=path)  # type: ignore[arg-type]

    def texts() -> list[str]:
        out = [decode(f) for f in router.to_gcs]
        return [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert any("ignored safety.enabled" in t for t in texts()) and gw.config.safety.enabled is True
    assert RELAXED_ANNOUNCE_PERIOD_S in [p for p, _fn in router.timers]
    router.tick(RELAXED_ANNOUNCE_PERIOD_S)
    assert not any("limits relaxed" in t for t in texts())             # nothing relaxed yet
    frame = GCS.param_set_encode(1, 191, b"AG_CEIL_H", 20.0, MAV_PARAM_TYPE_REAL32).pack(GCS)
    assert router.gcs_frame(frame) is None                             # ours: answered, not forwarded
    assert gw.config.safety.ceiling_height_m == 20.0 and gw.filter.config.ceiling_height_m == 20.0
    router.tick(RELAXED_ANNOUNCE_PERIOD_S)
    assert any(t.startswith("altguard: limits relaxed: AG_CEIL_H 20 (file 10)") for t in texts())
    assert "RELAXED AG_CEIL_H 20 (file 10)" in gw.status_line()
    gw.close()


def test_the_gateway_refuses_an_unsigned_relaxing_set_from_a_link_without_signing() -> None:
    from test_gateway_app import GCS, FakeRouter, decode

    from gateway.app import Gateway

    router = FakeRouter()
    gw = Gateway(load_config(), router, [router.link])  # type: ignore[arg-type]
    assert router.gcs_frame(GCS.param_set_encode(1, 191, b"AG_ENABLE", 0.0, MAV_PARAM_TYPE_REAL32).pack(GCS)) is None
    answers = [decode(f) for f in router.to_gcs]
    (value,) = [m.param_value for m in answers if m.get_type() == "PARAM_VALUE" and m.param_id == "AG_ENABLE"]
    assert value == 1.0 and gw.config.safety.enabled is True
    assert any("AG_ENABLE 0 refused" in m.text for m in answers if m.get_type() == "STATUSTEXT")
    assert "params set 0 bad 0 refused 1" in gw.status_line()
    gw.close()


def test_monitor_only_from_the_command_line_is_a_relaxation_announced_at_start() -> None:
    cfg = load_config().with_monitor_only(True)
    s = Server(cfg)
    assert s.server.relaxed == ("AG_MONITOR",)
    (sev, text), = s.server.start_reply().statustexts
    assert text == "limits relaxed: AG_MONITOR 1 (file 0)"
    assert s.set("AG_MONITOR", 0.0) == 0.0 and s.server.relaxed == ()      # back to the file: tightening
