"""The latency-aware filter wired in the gateway: the TIMESYNC probe, the telemetry's age from the vehicle's
own time stamps, and the thrust guard judging against the state predicted over that age (issue 12). Frames
run through the app's hooks on the fake router of tests/test_gateway_app.py."""

from __future__ import annotations

import dataclasses
import struct

import pytest

from fakes import FakeClock
from test_gateway_app import GCS, VEH, FakeRouter, decode, mavlink, paper_config, sat
from gateway.app import HOUSEKEEPING_PERIOD_S, Gateway
from gateway.config import GatewayConfig
from gateway.vehicle.telemetry_age import TelemetryAge
from gateway.vehicle.timesync import TimesyncProbe

PX4_OFFBOARD = 6 << 16


def test_the_probe_takes_answers_to_its_own_requests_only() -> None:
    age = TelemetryAge()
    probe = TimesyncProbe(age)
    tc1, ts1 = struct.unpack("<qq", probe.request(100.0))
    assert (tc1, ts1) == (0, 100_000_000_000)
    probe.answer(struct.pack("<qq", 5_000_000_000, 123), 100.01)              # another client's request
    probe.answer(struct.pack("<qq", 0, ts1), 100.01)                          # a request, not an answer
    assert not age.measured and probe.answers == 0
    probe.answer(struct.pack("<qq", 5_000_000_000, ts1), 100.004)             # vehicle boot clock 5 s
    assert age.measured and probe.answers == 1 and age.best_rtt_s == pytest.approx(0.004)
    lower, upper = age.offset_bounds()
    assert lower == pytest.approx(95.0) and upper == pytest.approx(95.004)    # gateway - vehicle clock


def make(prediction: bool) -> tuple[Gateway, FakeRouter, FakeClock]:
    cfg = paper_config()
    cfg = GatewayConfig(dataclasses.replace(cfg.safety, latency_prediction=prediction, command_latency_s=0.05),
                        cfg.gateway)
    router, clock = FakeRouter(), FakeClock(100.0)
    router.clock = clock
    return Gateway(cfg, router, [router.link], clock=clock), router, clock  # type: ignore[arg-type]


def climbing(router: FakeRouter, clock: FakeClock, boot_s: float, z: float = -8.5, vz: float = -1.5) -> None:
    """The vehicle at `-z` m climbing at `-vz` m/s (NED), its samples stamped `boot_s` on its own clock."""
    ms = int(boot_s * 1000)
    router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 129,
                                              PX4_OFFBOARD, 4))
    router.vehicle_frame(VEH.local_position_ned_encode(ms, 0, 0, z, 0, 0, vz))
    router.vehicle_frame(VEH.attitude_encode(ms, 0, 0, 0, 0, 0, 0))
    router.vehicle_frame(VEH.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))


def test_the_first_command_is_judged_on_the_vehicles_own_time_stamps_at_once() -> None:
    """No housekeeping tick needed: the newest position is the first clock sample, and without TIMESYNC
    yet its age bound adds state_timeout, so a climb at 8.5 m is limited (not a fallback)."""
    gw, router, clock = make(prediction=True)
    climbing(router, clock, 10.0)
    out = decode(router.gcs_frame(sat(0.6)))
    assert gw.counters.fallbacks == 0 and out.thrust < 0.6
    router.tick(HOUSEKEEPING_PERIOD_S)
    sent = [decode(f) for f in router.to_vehicle if decode(f).get_type() == "TIMESYNC"]
    assert len(sent) == 1 and sent[0].tc1 == 0               # and the first TIMESYNC request went out


def test_the_prediction_judges_a_climb_against_where_the_old_telemetry_says_it_is_now() -> None:
    """The vehicle was sent hover thrust at 3 m; now at 8.5 m climbing 1.5 m/s, a sample that looks fresh
    (younger than state_timeout) but is 150 ms old on the vehicle's clock (TIMESYNC): the latency-aware
    gateway judges thrust 0.6 where the vehicle will be when it acts, and limits harder than the plain one."""
    thrust = {}
    for prediction in (False, True):
        gw, router, clock = make(prediction)
        climbing(router, clock, 9.9, z=-3.0, vz=0.0)
        router.tick(HOUSEKEEPING_PERIOD_S)
        assert decode(router.gcs_frame(sat(0.4))).thrust == pytest.approx(0.4)   # what the vehicle flies
        climbing(router, clock, 10.0)
        router.tick(HOUSEKEEPING_PERIOD_S)
        request, = [decode(f) for f in router.to_vehicle if decode(f).get_type() == "TIMESYNC"]
        clock.t += 0.15                                      # no newer telemetry: 150 ms old, still fresh
        gw.observer.timesync.answer(struct.pack("<qq", int(10.0e9), request.ts1), clock.t)
        thrust[prediction] = decode(router.gcs_frame(sat(0.6))).thrust
        assert gw.counters.fallbacks == 0
        assert "vehicle clock by TIMESYNC, rtt 150.0 ms" in gw.status_line()
        period = 1.0 / gw.config.gateway.filter_rate_hz                 # the measured command-path bound:
        assert gw.model.command_latency_s() == pytest.approx(0.075 + period)   # one way + one period
    assert thrust[True] < thrust[False] < 0.6


def test_ag_lat_pred_needs_an_authenticated_link_and_then_turns_the_latency_aware_filter_on_live() -> None:
    """Either way is a relaxation (on, the prediction trusts the commands the gateway sent): unsigned it is
    refused with its reason; where the config allows relaxing, the same command at the same state is then
    judged latency-aware at once, against where the climbing vehicle will be."""
    from test_gateway_app import gcs_msg, own, texts
    from gateway.config import ParamSettings
    gw, router, clock = make(prediction=False)
    climbing(router, clock, 10.0)
    plain = decode(router.gcs_frame(sat(0.6))).thrust
    assert router.gcs_frame(gcs_msg(GCS.param_set_encode(1, 191, b"AG_LAT_PRED", 1.0, 9))) is None
    assert not gw.filter.config.latency_prediction and [m.param_value for m in own(router, "PARAM_VALUE")] == [0.0]
    assert "needs a signed link" in " ".join(texts(router))
    gw.apply_config(dataclasses.replace(gw.config, params=ParamSettings(relax="any")))
    assert router.gcs_frame(gcs_msg(GCS.param_set_encode(1, 191, b"AG_LAT_PRED", 1.0, 9))) is None
    assert gw.filter.config.latency_prediction
    assert decode(router.gcs_frame(sat(0.6))).thrust < plain < 0.6 and gw.counters.fallbacks == 0


def test_a_latency_aware_guard_that_cannot_bound_the_states_age_falls_back() -> None:
    """Fail closed: no bound on the telemetry's age (the vehicle model's `position_age` says None: no clock
    evidence yet) is a fallback with its reason, never a judgement on a state of unknown age."""
    from test_gateway_guard import fresh_state, make_guard, sat_payload
    from gateway.guards.attitude import decode_attitude_target
    guard = make_guard(fresh_state(z=-3.0, vz=0.0, now=0.0))
    guard.filter.reconfigure(dataclasses.replace(guard.filter.config, latency_prediction=True))
    _payload, decision = guard.decide(decode_attitude_target(sat_payload(0.4, mask=7)), 0.05)
    assert decision.fallback and decision.reason == "telemetry age unknown"
    guard.model.age.observe_timesync(0.001, 0.0, 0.0)     # the clock measured: the position (stamp 1 ms) 50 ms old
    assert guard.model.position_age(guard.state, 0.05) == pytest.approx(0.05)
    _payload, decision = guard.decide(decode_attitude_target(sat_payload(0.4, mask=7)), 0.05)
    assert not decision.fallback
