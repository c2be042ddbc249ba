"""gateway.vehicle.streams: when the gateway's own state streams are slow and due for a new request."""

from __future__ import annotations

import math

import pytest

from gateway.vehicle.streams import SAMPLES_PER_STATE_TIMEOUT, StreamWatch, needed_rate_hz

LPN, ATT, HOME = 32, 30, 242


def fed(watch: StreamWatch, msgid: int, hz: float, t0: float, t1: float) -> None:
    """Arrivals of `msgid` every 1 / hz from t0 up to (not including) t1."""
    n = 0
    while (t := t0 + n / hz) < t1 - 1e-9:
        watch.arrived(msgid, t)
        n += 1


def test_needed_rate_is_two_samples_per_state_timeout() -> None:
    assert SAMPLES_PER_STATE_TIMEOUT == 2.0
    assert needed_rate_hz(0.2) == pytest.approx(10.0)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            needed_rate_hz(bad)


def test_streams_at_their_rate_are_not_slow_and_nothing_is_due() -> None:
    w = StreamWatch()
    w.start({LPN: 50.0, ATT: 50.0, HOME: 1.0}, 0.0)
    fed(w, LPN, 50.0, 0.0, 10.0)
    fed(w, ATT, 55.0, 0.0, 10.0)
    fed(w, HOME, 1.0, 0.5, 10.0)
    assert w.slow(10.0) == {} and w.due(10.0) == {}
    assert w.rate_hz(LPN, 10.0) == pytest.approx(50.0, rel=0.05)


def test_a_stopped_50hz_stream_is_slow_120ms_after_its_last_frame_and_due_at_once() -> None:
    w = StreamWatch()
    w.start({LPN: 50.0, ATT: 50.0}, 0.0)
    fed(w, LPN, 50.0, 0.0, 5.0)                         # last frame at 4.98 s
    fed(w, ATT, 50.0, 0.0, 6.0)
    assert LPN not in w.slow(4.98 + 0.115)
    assert LPN in w.slow(4.98 + 0.125)
    assert w.due(4.98 + 0.125) == {LPN: 50.0}
    assert w.re_requests == {LPN: 1}


def test_a_stream_slowed_to_4hz_is_slow_at_its_first_long_gap() -> None:
    w = StreamWatch()
    w.start({LPN: 50.0}, 0.0)
    fed(w, LPN, 50.0, 0.0, 3.0)
    fed(w, LPN, 4.0, 3.0, 4.0)                          # 3.0, 3.25, 3.5, 3.75
    assert w.slow(3.9) == {LPN: pytest.approx(w.rate_hz(LPN, 3.9))}
    assert w.rate_hz(LPN, 3.9) < 10.0


def test_a_stream_that_stays_slow_is_due_again_at_doubling_intervals_and_at_once_after_it_flowed() -> None:
    w = StreamWatch(retry_s=2.0, max_retry_s=8.0)
    w.start({LPN: 50.0}, 0.0)
    fed(w, LPN, 50.0, 0.0, 3.0)
    assert w.due(3.5) == {LPN: 50.0}
    assert w.due(4.0) == {} and w.due(7.4) == {}
    assert w.due(7.5) == {LPN: 50.0}                  # 4 s later
    assert w.due(15.4) == {} and w.due(15.5) == {LPN: 50.0}     # 8 s later: the most
    assert w.due(23.5) == {LPN: 50.0}
    fed(w, LPN, 50.0, 24.0, 30.0)
    assert w.due(30.0) == {}                          # flows: the interval is back to retry_s
    assert w.due(30.5) == {LPN: 50.0}                 # stopped again: at once
    assert w.re_requests[LPN] == 5


def test_after_start_the_first_request_has_start_grace_s_to_take_effect() -> None:
    w = StreamWatch(retry_s=2.0, start_grace_s=1.0)
    w.start({LPN: 50.0, HOME: 0.0}, 10.0)
    assert w.watched == frozenset({LPN})                # 0 Hz: not asked for, not watched
    assert LPN in w.slow(10.5) and w.due(10.5) == {}    # nothing arrived yet, but just requested
    assert w.due(11.0) == {LPN: 50.0}
    w.start({LPN: 50.0}, 12.0)
    fed(w, LPN, 50.0, 12.1, 13.0)
    assert w.slow(13.0) == {} and w.due(13.0) == {}


def test_a_restart_forgets_the_old_arrivals_and_unwatched_messages_are_ignored() -> None:
    w = StreamWatch()
    w.start({LPN: 50.0}, 0.0)
    fed(w, LPN, 50.0, 0.0, 1.0)
    w.arrived(HOME, 0.5)
    w.start({ATT: 50.0}, 1.0)
    assert w.watched == frozenset({ATT})
    with pytest.raises(KeyError):
        w.rate_hz(LPN, 1.0)


def test_bad_settings_are_refused() -> None:
    for kwargs in (dict(window=0), dict(slow_factor=1.0), dict(retry_s=0.0), dict(slow_factor=math.nan),
                   dict(start_grace_s=3.0), dict(start_grace_s=-1.0), dict(max_retry_s=1.0)):
        with pytest.raises(ValueError):
            StreamWatch(**kwargs)


def test_counts_polled_from_a_latest_frame_slot_tell_a_slowed_stream_from_a_healthy_one() -> None:
    """A reader polling every 0.1 s sees how many frames arrived since and when the last one did."""
    w = StreamWatch()
    w.start({LPN: 50.0}, 0.0)
    for k in range(1, 31):                           # 3 s at 50 Hz: 5 frames per poll
        w.arrived(LPN, k * 0.1 - 0.001, 5)
        assert w.slow(k * 0.1) == {}
    for k in range(31, 41):                          # then 1 s at 20 Hz: 2 frames per poll
        w.arrived(LPN, k * 0.1 - 0.001, 2)
    assert LPN in w.slow(4.0)
    w.arrived(LPN, 4.099, 5)                         # back to 50 Hz
    assert w.slow(4.1) == {}
    assert LPN in w.slow(4.1 + 0.21)                 # stopped: noticed within 2 poll periods


# ---------------------------------------------------------------------------------------------- in the gateway

def test_the_gateway_requests_a_stream_that_stopped_again_with_a_notice() -> None:
    """The app on a fake router: the vehicle streams LOCAL_POSITION_NED and ATTITUDE at 50 Hz and acks
    every SET_MESSAGE_INTERVAL; LOCAL_POSITION_NED then stops (as if another GCS had stopped it)."""
    from test_gateway_app import VEH, decode, make, mavlink

    gw, router, clock = make()
    acked = [0]

    def interval_requests(since: int = 0) -> list:
        return [m for m in map(decode, router.to_vehicle[since:]) if m.get_type() == "COMMAND_LONG"
                and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]

    def fly(seconds: float, position: bool = True) -> None:
        end = clock.t + seconds
        while clock.t < end - 1e-9:
            step = round(clock.t * 1000)
            if step % 1000 == 0:
                router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                          129, 6 << 16, 4))
            if position:
                router.vehicle_frame(VEH.local_position_ned_encode(step, 0, 0, -2.0, 0, 0, 0))
            router.vehicle_frame(VEH.attitude_encode(step, 0, 0, 0, 0, 0, 0))
            if step % 100 == 0:
                router.tick(0.1)
            while acked[0] < len(interval_requests()):
                acked[0] += 1
                router.vehicle_frame(VEH.command_ack_encode(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 1, 191))
            clock.t += 0.02

    fly(3.0)
    initial = interval_requests()
    assert {int(m.param1) for m in initial} == {0, 30, 32, 33, 83, 242, 245}
    assert LPN not in gw.observer.streams.slow(clock.t)
    mark = len(router.to_vehicle)
    fly(0.4, position=False)
    again = [m for m in interval_requests(mark) if int(m.param1) == LPN]
    assert len(again) == 1 and again[0].param2 == pytest.approx(20000.0)
    notices = [m.text for m in map(decode, router.to_gcs) if m.get_type() == "STATUSTEXT"]
    assert any("slow telemetry" in t and "LOCAL_POSITION_NED" in t for t in notices)
    mark = len(router.to_vehicle)
    fly(1.0, position=False)                              # still stopped: not again before retry_s
    assert not [m for m in interval_requests(mark) if int(m.param1) == LPN]
    assert gw.observer.streams.re_requests[LPN] == 1


# ---------------------------------------------------------------------------------------------- the config

@pytest.mark.parametrize("gateway, key", [
    (dict(message_rates_hz={"LOCAL_POSITION_NED": 4.0, "ATTITUDE": 50.0}), "LOCAL_POSITION_NED"),
    (dict(message_rates_hz={"LOCAL_POSITION_NED": 50.0, "ATTITUDE": 0.0}), "ATTITUDE"),
    (dict(state_timeout=0.05, message_rates_hz={"LOCAL_POSITION_NED": 50.0, "ATTITUDE": 25.0}), "ATTITUDE"),
])
def test_the_config_refuses_a_state_stream_rate_below_what_state_timeout_needs(gateway: dict, key: str) -> None:
    from gateway.config import ConfigError, GatewaySettings
    with pytest.raises(ConfigError) as e:
        GatewaySettings(**gateway)
    assert e.value.key == f"gateway.message_rates_hz.{key}" and "state_timeout" in e.value.reason


def test_the_config_takes_either_attitude_message_and_the_default_rates() -> None:
    from gateway.config import GatewaySettings
    GatewaySettings(message_rates_hz={"LOCAL_POSITION_NED": 10.0, "ATTITUDE": 0.0, "ATTITUDE_QUATERNION": 50.0})
    assert GatewaySettings().message_rates_hz["LOCAL_POSITION_NED"] >= needed_rate_hz(GatewaySettings().state_timeout)
