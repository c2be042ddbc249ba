"""gateway.guards.intervals: SET_MESSAGE_INTERVAL (COMMAND_LONG / COMMAND_INT) and REQUEST_DATA_STREAM may
not slow or stop the telemetry the gateway needs (default `message_rates_hz`: LOCAL_POSITION_NED 50 Hz =
20 ms, ATTITUDE 50, HOME_POSITION 1, EXTENDED_SYS_STATE 5, GLOBAL_POSITION_INT 10). Frames run through the
real runner (tests/gateway_guards_support.py)."""

from __future__ import annotations

import math
from types import MappingProxyType

import pytest

from gateway_guards_support import (ARDUPILOT, GCS, FakeRouter, decode, gcs_frame, make_guards, make_state, mavlink,
                                    payload_of)
from gateway.app import Gateway
from gateway.guards.intervals import ardupilot_stream_interval_ms
from gateway.config import GatewayConfig, GatewaySettings

LPN, ATT, GPI, HOME = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                       mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
SMI = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
POSITION, EXTRA1, EXTRA2 = (mavlink.MAV_DATA_STREAM_POSITION, mavlink.MAV_DATA_STREAM_EXTRA1,
                            mavlink.MAV_DATA_STREAM_EXTRA2)


def smi(msgid: float, interval_us: float, *, command_int: bool = False):
    if command_int:
        return gcs_frame(GCS.command_int_encode(1, 1, 0, SMI, 0, 0, msgid, interval_us, 0, 0, 0, 0, 0.0))
    return gcs_frame(GCS.command_long_encode(1, 1, SMI, 0, msgid, interval_us, 0, 0, 0, 0, 0))


def rds(stream: int, rate_hz: int, start_stop: int):
    return gcs_frame(GCS.request_data_stream_encode(1, 1, stream, rate_hz, start_stop))


def play(g, header_frame):
    """The frame the vehicle gets (decoded), or None."""
    out = g.play(*header_frame)
    return None if out is None else decode(out)


@pytest.fixture
def g():
    return make_guards(make_state())


@pytest.fixture
def ap():
    """Guards for an ArduPilot vehicle (REQUEST_DATA_STREAM read as ArduPilot's stream groups)."""
    return make_guards(make_state(autopilot=ARDUPILOT, custom_mode=4))


@pytest.mark.parametrize("interval_us, why", [(100_000.0, "100 ms > 20 ms"), (-1.0, "disable"),
                                              (0.0, "vehicle default")])
@pytest.mark.parametrize("command_int", [False, True])
def test_slower_disabled_or_default_interval_of_a_needed_message_is_rewritten_to_the_gateways(
        g, interval_us, why, command_int) -> None:
    header, frame = smi(LPN, interval_us, command_int=command_int)
    out = g.play(header, frame)
    m = decode(out)
    assert m.get_type() == ("COMMAND_INT" if command_int else "COMMAND_LONG")
    assert m.param1 == LPN and m.param2 == 20_000.0
    p_in, p_out = payload_of(frame), payload_of(out)
    assert p_out[:4] == p_in[:4] and p_out[8:] == p_in[8:]             # only param2 changed
    assert g.rec.texts == [("LOCAL_POSITION_NED interval kept at 20 ms", 5)]
    e = g.reporter.last
    assert (e.action, e.field, e.nominal, e.sent) == ("clamp", "param2", interval_us, 20_000.0)
    assert e.reason == f"LOCAL_POSITION_NED: {why}"
    assert not [x for x in g.rec.gcs_messages() if x.get_type() == "COMMAND_ACK"]   # the vehicle answers


@pytest.mark.parametrize("msgid, interval_us", [(LPN, 20_000.0), (LPN, 5_000.0), (ATT, 10_000.0), (HOME, 1e6)])
def test_faster_or_equal_requests_pass_unchanged(g, msgid, interval_us) -> None:
    header, frame = smi(msgid, interval_us)
    assert g.play(header, frame) == frame
    assert g.reporter.counts["clamp"] == 0 and not g.rec.texts


@pytest.mark.parametrize("msgid", [mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                                   mavlink.MAVLINK_MSG_ID_BATTERY_STATUS])
def test_messages_the_gateway_does_not_need_pass(g, msgid) -> None:
    header, frame = smi(msgid, -1.0)
    assert g.play(header, frame) == frame


def test_home_position_kept_at_one_hz_and_msgid_truncated_like_a_c_cast(g) -> None:
    assert play(g, smi(HOME + 0.7, -1.0)).param2 == 1e6
    assert g.rec.texts[-1][0] == "HOME_POSITION interval kept at 1000 ms"


@pytest.mark.parametrize("p1, p2, field", [(math.nan, 20_000.0, "param1"), (LPN, math.nan, "param2"),
                                           (LPN, math.inf, "param2"), (math.inf, -1.0, "param1")])
@pytest.mark.parametrize("command_int", [False, True])
def test_nan_or_inf_params_are_denied_with_an_ack(g, p1, p2, field, command_int) -> None:
    assert play(g, smi(p1, p2, command_int=command_int)) is None
    ack, = [m for m in g.rec.gcs_messages() if m.get_type() == "COMMAND_ACK"]
    assert (ack.command, ack.result) == (SMI, mavlink.MAV_RESULT_DENIED)
    assert (ack.target_system, ack.target_component) == (245, 190)
    assert g.reporter.last.action == "deny" and g.rec.texts[-1][0] == f"set_message_interval denied: {field} not finite"


def test_needed_rates_are_read_live_from_the_config(g) -> None:
    g.set(message_rates_hz=MappingProxyType({"LOCAL_POSITION_NED": 10.0, "ATTITUDE": 0.0}))
    assert play(g, smi(LPN, 50_000.0)).param2 == 50_000.0                  # 20 Hz > 10 Hz: passes now
    assert play(g, smi(LPN, 200_000.0)).param2 == 100_000.0
    assert play(g, smi(ATT, -1.0)).param2 == -1.0                          # 0 Hz: not needed


def test_the_gateway_reads_its_own_config(g) -> None:
    gw = Gateway(GatewayConfig(gateway=GatewaySettings(message_rates_hz={"ATTITUDE": 25.0})), FakeRouter(), [])
    assert gw.guards.intervals.commands == ("SET_MESSAGE_INTERVAL",)      # dispatched by its policy row
    assert gw.guards.intervals.rates() == {"ATTITUDE": 25.0}


# ------------------------------------------------------------------ REQUEST_DATA_STREAM


@pytest.mark.parametrize("stream, rate, start_stop, reset, notice", [
    (POSITION, 4, 0, {GPI: 10.0, LPN: 50.0},                            # stop
     "POSITION stream 0 Hz; kept GLOBAL_POSITION_INT 10, LOCAL_POSITION_NED 50 Hz"),
    (POSITION, 20, 1, {LPN: 50.0}, "POSITION stream 20 Hz; kept LOCAL_POSITION_NED 50 Hz"),
    (POSITION, 0, 1, {GPI: 10.0, LPN: 50.0},                            # ArduPilot: 0 Hz stops
     "POSITION stream 0 Hz; kept GLOBAL_POSITION_INT 10, LOCAL_POSITION_NED 50 Hz"),
    (EXTRA1, 10, 1, {ATT: 50.0}, "EXTRA1 stream 10 Hz; kept ATTITUDE 50 Hz"),
    (mavlink.MAV_DATA_STREAM_ALL, 4, 1, {GPI: 10.0, LPN: 50.0, ATT: 50.0},
     "ALL stream 4 Hz; kept GLOBAL_POSITION_INT 10, LOCAL_POSITION_NED 50, ATTITUDE 50 Hz"),
])
def test_a_stop_or_slow_rate_on_a_group_carrying_needed_messages_passes_and_the_gateway_asks_again(
        ap, stream, rate, start_stop, reset, notice) -> None:
    """The GCS gets what it asked for on every message of the group; the needed messages it would slow are
    requested again (after the frame: the app's request_after) at the gateway's rates. No group is raised."""
    header, frame = rds(stream, rate, start_stop)
    assert ap.play(header, frame) == frame
    assert ap.requested_after == [reset]
    assert ap.rec.texts == [(notice, 5)]
    assert ap.reporter.last.action == "clamp" and ap.reporter.last.nominal == (rate if start_stop else 0)


def test_an_unknown_autopilot_is_read_as_ardupilot_too_and_a_known_px4_not(g) -> None:
    """PX4 ignores REQUEST_DATA_STREAM: nothing to keep, nothing said. Before the vehicle is known both
    readings apply."""
    header, frame = rds(mavlink.MAV_DATA_STREAM_ALL, 4, 1)
    assert g.play(header, frame) == frame                              # PX4 (old reading: HEARTBEAT at 4 ms)
    assert not g.requested_after and not g.rec.texts
    g.model.appeared(None)
    header, frame = rds(mavlink.MAV_DATA_STREAM_ALL, 4, 1)
    assert g.play(header, frame) == frame
    assert g.requested_after == [{GPI: 10.0, LPN: 50.0, ATT: 50.0}]


@pytest.mark.parametrize("rate, interval_ms", [(4, 250), (3, 333), (50, 20), (1000, 1), (1001, 0), (32767, 0),
                                               (40000, 0), (64535, 0), (64536, 60000), (65535, 60000)])
def test_ardupilots_reading_of_the_rate_as_int16_and_c_division(rate, interval_ms) -> None:
    assert ardupilot_stream_interval_ms(rate, 1) == interval_ms
    assert ardupilot_stream_interval_ms(rate, 0) == 0


@pytest.mark.parametrize("rate", [1001, 5000, 40000, 65535])
def test_a_rate_arducopter_reads_as_a_stop_or_a_minute_is_not_taken_for_fast(ap, rate) -> None:
    """1000 / rate is 0 ms above 1000 Hz (the group stops), a rate of 32768 or more is negative (stop, or
    60 s): the needed messages of the group are requested again."""
    header, frame = rds(POSITION, rate, 1)
    assert ap.play(header, frame) == frame
    assert ap.requested_after == [{GPI: 10.0, LPN: 50.0}]


@pytest.mark.parametrize("stream, rate, start_stop", [
    (POSITION, 50, 1), (POSITION, 100, 1), (EXTRA1, 60, 1),            # fast enough
    (EXTRA2, 1, 0), (mavlink.MAV_DATA_STREAM_RC_CHANNELS, 0, 0),       # groups without needed messages
    (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, 0, 0),                   # SYS_STATUS, GPS_RAW_INT not needed
    (POSITION, 0, 2),                                                  # ArduPilot ignores start_stop 2
])
def test_fast_requests_and_unrelated_groups_pass(ap, stream, rate, start_stop) -> None:
    header, frame = rds(stream, rate, start_stop)
    assert ap.play(header, frame) == frame
    assert not ap.rec.texts and not ap.requested_after


@pytest.mark.parametrize("rate, start_stop, verb", [(20, 0, "stop"), (500, 1, "slow")])
def test_older_px4_reading_stream_id_as_message_id_is_denied_unless_ardupilot(rate, start_stop, verb) -> None:
    g = make_guards(make_state())                                      # PX4: req_stream_id 32 = LOCAL_POSITION_NED
    assert play(g, rds(LPN, rate, start_stop)) is None
    assert g.reporter.last.action == "deny"
    assert g.rec.texts[-1][0] == f"data stream request denied: would {verb} LOCAL_POSITION_NED (PX4 reading)"
    assert not [m for m in g.rec.gcs_messages() if m.get_type() == "COMMAND_ACK"]     # the message has no ack
    ardupilot = make_guards(make_state(autopilot=ARDUPILOT, custom_mode=4))
    header, frame = rds(LPN, rate, start_stop)                         # no ArduPilot group 32
    assert ardupilot.play(header, frame) == frame


def test_older_px4_reading_fast_enough_passes(g) -> None:
    header, frame = rds(LPN, 20, 1)                                    # 20 ms: 50 Hz
    assert g.play(header, frame) == frame
