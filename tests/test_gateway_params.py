"""gateway.params: the PARAM protocol for the gateway's settings, validation, live apply, persistence, and
the wire encoding, checked through pymavlink-encoded requests and pymavlink-decoded answers."""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
import yaml
from pymavlink.dialects.v10 import ardupilotmega as mav1
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gateway.mavlink import frames
from gateway.config import GatewayConfig, load_config
from gateway.params import (HANDLED_MSGIDS, MAX_TEXT, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_UINT8,
                            PARAMS, ParamServer, apply_changes, config_value,
                            decimal_short, decode_set_value, load_overrides)
from gateway.safety.config import ConfigError

SYSID = 1
COMPID = 191
GCS_SYS, GCS_COMP = 255, 190


class Harness:
    """A ParamServer over a mutable config, with pymavlink on the GCS side."""

    def __init__(self, persist: Path | None, config: GatewayConfig | None = None) -> None:
        self.config = config if config is not None else load_config()
        self.applied: list[GatewayConfig] = []
        self.server = ParamServer(lambda: self.config, self._set, persist)
        self.gcs = mav2.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        self.gcs1 = mav1.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        self.decoder = mav2.MAVLink(None)
        self.texts: list[str] = []

    def _set(self, cfg: GatewayConfig) -> None:
        self.config = cfg
        self.applied.append(cfg)

    def send(self, msg, v1: bool = False, authenticated: bool = False) -> list:
        """Encode `msg` with pymavlink, cut the frame with gateway.mavlink.frames, hand it to the server the way the
        integrator does, build the answers with frames.build_frame and decode them with pymavlink."""
        wire = msg.pack(self.gcs1 if v1 else self.gcs)
        (frame, *_), = frames.FrameSplitter(stream=False).feed_raw(wire)
        header = frames.parse_header(frame)
        assert header.msgid in HANDLED_MSGIDS
        reply = self.server.handle(header.msgid, frames.full_payload(frame, header), SYSID, authenticated)
        self.texts.extend(text for _sev, text in reply.statustexts)
        out = []
        for seq, (msgid, payload) in enumerate(reply.messages):
            decoded = self.decoder.parse_buffer(frames.build_frame(msgid, payload, SYSID, COMPID, seq))
            assert decoded is not None and len(decoded) == 1
            out.append(decoded[0])
        return out

    def set(self, name: str, value: float, ptype: int = MAV_PARAM_TYPE_REAL32, tcomp: int = COMPID,
            v1: bool = False, signed: bool = False) -> list:
        """PARAM_SET; `signed`: as if it came authenticated (a set that relaxes a limit needs it)."""
        return self.send(mav2.MAVLink_param_set_message(SYSID, tcomp, name.encode(), value, ptype), v1, signed)

    def read(self, name: str = "", index: int = -1) -> list:
        return self.send(mav2.MAVLink_param_request_read_message(SYSID, COMPID, name.encode(), index))


@pytest.fixture
def h(tmp_path: Path) -> Harness:
    return Harness(tmp_path / "params.yaml")


# ------------------------------------------------------------------------------------ the table

def test_table_names_fit_and_every_key_is_a_config_field() -> None:
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names)) == 23
    cfg = GatewayConfig()
    for p in PARAMS:
        assert len(p.name) <= 16 and p.name.startswith("AG_")
        config_value(cfg, p.key)                 # raises if the field does not exist
    keys = {p.key for p in PARAMS}
    assert {"safety.ceiling_height_m", "safety.alpha", "safety.beta", "safety.enabled", "gateway.monitor_only",
            "gateway.hover_thrust", "gateway.fallback", "safety.barrier", "safety.floor_height_m"} <= keys


# ------------------------------------------------------------------------------------ list and read

def test_list_returns_every_param_with_count_index_type_and_value(h: Harness) -> None:
    msgs = h.send(mav2.MAVLink_param_request_list_message(SYSID, COMPID))
    assert [m.get_type() for m in msgs] == ["PARAM_VALUE"] * len(PARAMS)
    assert [m.param_index for m in msgs] == list(range(len(PARAMS)))
    assert {m.param_count for m in msgs} == {len(PARAMS)}
    assert [m.param_id for m in msgs] == [p.name for p in PARAMS]
    assert {m.param_type for m in msgs} == {MAV_PARAM_TYPE_REAL32}
    by_name = {m.param_id: m.param_value for m in msgs}
    assert by_name["AG_CEIL_H"] == 10.0 and by_name["AG_MARGIN"] == 1.0
    assert by_name["AG_ALPHA"] == 30.0 and by_name["AG_BETA"] == 11.0
    assert by_name["AG_FLOOR_H"] == -1.0                      # no floor
    fallback = next(p for p in PARAMS if p.name == "AG_FALLBACK").to_param(load_config().gateway.fallback)
    assert by_name["AG_BARRIER"] == 0.0 and by_name["AG_FALLBACK"] == fallback
    assert by_name["AG_ENABLE"] == 1.0 and by_name["AG_MONITOR"] == 0.0
    assert by_name["AG_HOVER_THR"] == pytest.approx(0.4, abs=1e-7)
    assert by_name["AG_FILT_RATE"] == 100.0


def test_requests_are_answered_only_when_addressed_to_the_gateway(h: Harness) -> None:
    lst = mav2.MAVLink_param_request_list_message
    assert len(h.send(lst(SYSID, 0))) == len(PARAMS)          # broadcast component
    assert len(h.send(lst(0, 0))) == len(PARAMS)              # broadcast system
    assert h.send(lst(SYSID, 1)) == []                        # the autopilot's
    assert h.send(lst(7, COMPID)) == []                       # another system
    payload = struct.pack("<BB", 7, COMPID)
    assert len(h.server.handle(21, payload, None).messages) == len(PARAMS)   # own sysid not known yet
    assert h.server.handle(0, b"\0" * 9, SYSID).messages == []               # not a PARAM message


def test_read_by_name_and_by_index(h: Harness) -> None:
    (m,) = h.read("AG_BETA")
    assert (m.param_id, m.param_value, m.param_index, m.param_count) == ("AG_BETA", 11.0, 6, len(PARAMS))
    (m,) = h.read(index=0)
    assert (m.param_id, m.param_value, m.param_index) == ("AG_CEIL_H", 10.0, 0)
    (m,) = h.read("IGNORED_NAME", index=len(PARAMS) - 1)      # the index wins over the name
    assert m.param_id == PARAMS[-1].name
    assert h.read("NO_SUCH_PARAM") == []                      # PX4 style: no answer
    assert h.read(index=len(PARAMS)) == []
    assert h.read(index=-2) == []


def test_truncated_mavlink2_payloads_are_accepted(h: Harness) -> None:
    # A list request to (1, 0) is truncated to one byte on the wire; handle() must zero-extend itself.
    assert len(h.server.handle(21, b"\x01", SYSID).messages) == len(PARAMS)


# ------------------------------------------------------------------------------------ set

def test_set_valid_value_applies_live_persists_and_survives_restart(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "params.yaml"
    h = Harness(path)
    (m,) = h.set("AG_CEIL_H", 8.0)
    assert (m.param_id, m.param_value, m.param_index) == ("AG_CEIL_H", 8.0, 0)
    assert len(h.applied) == 1 and h.config.safety.ceiling_height_m == 8.0
    assert h.server.sets_accepted == 1
    assert any("AG_CEIL_H = 8" in t for t in h.texts)
    assert yaml.safe_load(path.read_text()) == {"safety": {"ceiling_height_m": 8.0}}
    assert [p.name for p in path.parent.iterdir()] == ["params.yaml"]     # no temporary file left

    restarted = load_overrides(path, load_config())
    assert restarted.safety.ceiling_height_m == 8.0
    assert restarted.safety.alpha == 30.0 and restarted.gateway == load_config().gateway

    # a second run keeps the first run's override while adding its own
    h2 = Harness(path, restarted)
    (m,) = h2.read("AG_CEIL_H")
    assert m.param_value == 8.0
    h2.set("AG_FILT_RATE", 200.0)
    assert yaml.safe_load(path.read_text()) == {"safety": {"ceiling_height_m": 8.0},
                                                "gateway": {"filter_rate_hz": 200.0}}
    again = load_overrides(path, load_config())
    assert again.safety.ceiling_height_m == 8.0 and again.gateway.filter_rate_hz == 200.0


def test_float32_values_are_stored_as_the_decimal_the_user_typed(h: Harness) -> None:
    (m,) = h.set("AG_HOVER_THR", 0.45, signed=True)
    assert m.param_value == pytest.approx(0.45, abs=1e-7)
    assert h.config.gateway.hover_thrust == 0.45              # not 0.44999998807907104
    h.set("AG_STATE_TOUT", 0.3, signed=True)
    assert h.config.gateway.state_timeout == 0.3
    assert decimal_short(0.1) == 0.1 and decimal_short(123.456) == 123.456


def test_invalid_alpha_is_answered_with_old_value_and_reason(h: Harness, tmp_path: Path) -> None:
    (m,) = h.set("AG_ALPHA", 40.0)                            # 11^2 = 121 < 4 * 40
    assert (m.param_id, m.param_value) == ("AG_ALPHA", 30.0)
    assert h.applied == [] and h.config.safety.alpha == 30.0
    assert h.server.sets_rejected == 1
    assert not (tmp_path / "params.yaml").exists()
    text, = h.texts                                           # one text: the component chunks it
    assert text.startswith("AG_ALPHA 40 rejected: safety.beta:") and "4 alpha" in text


def test_invalid_beta_is_answered_with_old_value_and_reason(h: Harness) -> None:
    (m,) = h.set("AG_BETA", 10.0)                             # 100 < 120
    assert m.param_value == 11.0 and h.config.safety.beta == 11.0
    assert " ".join(h.texts).startswith("AG_BETA 10 rejected: beta^2")


def test_documented_order_raises_alpha_after_beta(h: Harness) -> None:
    (m,) = h.set("AG_BETA", 16.0)
    assert m.param_value == 16.0
    (m,) = h.set("AG_ALPHA", 60.0, signed=True)                # raising alpha relaxes
    assert m.param_value == 60.0
    assert (h.config.safety.alpha, h.config.safety.beta) == (60.0, 16.0)


def test_other_config_rules_are_enforced(h: Harness) -> None:
    assert h.set("AG_MARGIN", 12.0)[0].param_value == 1.0     # margin must be below the ceiling
    assert h.set("AG_THR_MIN", 1.0)[0].param_value == 0.0
    assert h.set("AG_FILT_RATE", 0.0)[0].param_value == 100.0
    assert h.set("AG_CEIL_H", math.nan)[0].param_value == 10.0
    assert h.set("AG_CEIL_H", math.inf)[0].param_value == 10.0
    assert h.applied == [] and h.server.sets_rejected == 5


def test_enum_and_bool_params(h: Harness) -> None:
    assert h.set("AG_BARRIER", 1.0, signed=True)[0].param_value == 1.0
    assert h.config.safety.barrier == "linear"
    assert h.set("AG_FALLBACK", 1.0, signed=True)[0].param_value == 1.0
    assert h.config.gateway.fallback == "hold"
    assert h.set("AG_ENABLE", 0.0, signed=True)[0].param_value == 0.0
    assert h.config.safety.enabled is False
    assert h.set("AG_BRAKE_AWARE", 1.0)[0].param_value == 1.0
    assert h.config.safety.braking_aware is True
    h.texts.clear()
    assert h.set("AG_BARRIER", 2.0)[0].param_value == 1.0     # out of the enumeration: old value
    assert "0 (quadratic) or 1 (linear)" in " ".join(h.texts)
    assert h.set("AG_MONITOR", 0.5)[0].param_value == 0.0
    assert h.config.gateway.monitor_only is False


def test_floor_negative_means_none_and_nan_is_refused(h: Harness) -> None:
    assert h.set("AG_FLOOR_H", 2.0)[0].param_value == 2.0
    assert h.config.safety.floor_height_m == 2.0
    assert h.set("AG_FLOOR_H", math.nan, signed=True)[0].param_value == 2.0     # not finite: refused
    assert h.set("AG_FLOOR_H", -1.0, signed=True)[0].param_value == -1.0
    assert h.config.safety.floor_height_m is None
    assert h.set("AG_FLOOR_H", 9.5)[0].param_value == -1.0    # above ceiling - margin: rejected


def test_hover_thrust_zero_means_auto() -> None:
    spec = next(p for p in PARAMS if p.name == "AG_HOVER_THR")
    assert spec.to_config(0.0) == "auto" and spec.to_config(0.3) == 0.3
    assert spec.to_param("auto") == 0.0 and spec.to_param(None) == 0.0 and spec.to_param(0.3) == 0.3


def test_hover_thrust_auto_is_answered_consistently(h: Harness) -> None:
    """0 means auto (the config accepts it); the answer is the value in force, and a number sets it back."""
    (m,) = h.set("AG_HOVER_THR", 0.0, signed=True)
    assert h.applied and h.config.gateway.hover_thrust == "auto" and m.param_value == 0.0
    (m,) = h.set("AG_HOVER_THR", 0.35, signed=True)
    assert h.config.gateway.hover_thrust == 0.35 and m.param_value == pytest.approx(0.35)


def test_unknown_or_foreign_set_gets_no_answer(h: Harness) -> None:
    assert h.set("MPC_THR_HOVER", 0.5) == []                  # not ours (the autopilot's)
    assert h.set("AG_CEIL_H", 8.0, tcomp=1) == []             # our name, addressed to the autopilot
    assert h.applied == [] and h.texts == []
    assert h.set("AG_CEIL_H", 8.0, tcomp=0)[0].param_value == 8.0   # broadcast component: ours


def test_set_of_same_value_answers_without_notice(h: Harness) -> None:
    (m,) = h.set("AG_CEIL_H", 10.0)
    assert m.param_value == 10.0 and h.texts == []


def test_integer_typed_set_is_read_as_c_cast_or_bytewise(h: Harness) -> None:
    bytewise_one = struct.unpack("<f", struct.pack("<i", 1))[0]
    assert h.set("AG_BARRIER", bytewise_one, ptype=MAV_PARAM_TYPE_INT32, signed=True)[0].param_value == 1.0
    assert h.config.safety.barrier == "linear"
    assert h.set("AG_BARRIER", 0.0, ptype=MAV_PARAM_TYPE_UINT8)[0].param_value == 0.0
    assert h.set("AG_FALLBACK", 1.0, ptype=MAV_PARAM_TYPE_INT32, signed=True)[0].param_value == 1.0   # C cast
    assert h.config.gateway.fallback == "hold"
    uint8_one = struct.unpack("<f", bytes((1, 0, 0, 0)))[0]
    assert decode_set_value(uint8_one, MAV_PARAM_TYPE_UINT8) == 1.0
    assert decode_set_value(0.25, MAV_PARAM_TYPE_REAL32) == 0.25


def test_mavlink1_set_round_trip(h: Harness) -> None:
    (m,) = h.set("AG_POS_MARGIN", 0.75, v1=True)
    assert (m.param_id, m.param_value) == ("AG_POS_MARGIN", 0.75)
    assert h.config.safety.position_margin_m == 0.75


def test_every_param_round_trips_its_current_value(h: Harness) -> None:
    """Setting each parameter to the value it reads back is accepted and changes nothing."""
    before = h.config
    for m in h.send(mav2.MAVLink_param_request_list_message(SYSID, COMPID)):
        (answer,) = h.set(m.param_id, m.param_value)
        assert answer.param_value == m.param_value, m.param_id
    assert h.server.sets_rejected == 0
    assert h.config.safety == before.safety and h.config.gateway == before.gateway


def test_save_failure_still_applies_and_says_so(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    h = Harness(blocker / "params.yaml")
    (m,) = h.set("AG_CEIL_H", 8.0)
    assert m.param_value == 8.0 and h.config.safety.ceiling_height_m == 8.0
    assert any("not saved" in t for t in h.texts)


def test_no_persist_path(tmp_path: Path) -> None:
    h = Harness(None)
    assert h.set("AG_CEIL_H", 8.0)[0].param_value == 8.0
    assert list(tmp_path.iterdir()) == []


def test_a_long_reason_is_one_text_the_component_sends_in_chunks(tmp_path: Path) -> None:
    h = Harness(tmp_path / "p.yaml")
    h.set("AG_ALPHA", 1000.0)
    assert len(h.texts) == 1 and 40 < len(h.texts[0]) <= MAX_TEXT


# ------------------------------------------------------------------------------------ overrides file

def test_load_overrides_missing_or_empty_file_changes_nothing(tmp_path: Path) -> None:
    base = load_config()
    assert load_overrides(tmp_path / "none.yaml", base) is base
    (tmp_path / "empty.yaml").write_text("# nothing\n")
    assert load_overrides(tmp_path / "empty.yaml", base) is base


def test_load_overrides_applies_a_consistent_pair_together(tmp_path: Path) -> None:
    p = tmp_path / "p.yaml"
    p.write_text("safety:\n  alpha: 20\n  beta: 16\n")         # both tighten 30/11
    cfg = load_overrides(p, load_config())
    assert (cfg.safety.alpha, cfg.safety.beta) == (20.0, 16.0)
    assert str(p) in cfg.source


@pytest.mark.parametrize("text, key", [
    ("safety:\n  beta: 200\n", "safety.beta"),                 # tightens, out of range
    ("safety:\n  alpha: [1]\n", "safety.alpha"),
    ("gateway:\n  fallback: land\n", "gateway.fallback"),
    ("wings:\n  span: 1\n", "wings"),
    ("- 1\n- 2\n", None),
    ("safety: [1, 2]\n", "safety"),
    ("safety: {alpha: [\n", None),
])
def test_bad_overrides_file_names_the_key(tmp_path: Path, text: str, key: str | None) -> None:
    p = tmp_path / "p.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_overrides(p, load_config())
    assert e.value.key == (key if key is not None else str(p))
    assert str(p) in str(e.value)


def test_apply_changes_rejects_unknown_keys() -> None:
    with pytest.raises(ConfigError) as e:
        apply_changes(GatewayConfig(), {"alpha": 1.0})
    assert e.value.key == "alpha"
