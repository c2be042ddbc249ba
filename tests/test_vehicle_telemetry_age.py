"""TelemetryAge: the vehicle's clock offset bracketed by stamped samples and TIMESYNC, ages never too small."""

from __future__ import annotations

import math
import random

import pytest

from gateway.vehicle.telemetry_age import TelemetryAge

OFFSET = 1234.5  # gateway time - vehicle boot time, s


def _link(rng: random.Random, base: float, jitter: float) -> float:
    return base + rng.expovariate(1.0 / jitter) if jitter > 0 else base


def test_without_timesync_the_age_is_the_part_above_the_smallest_latency():
    rng = random.Random(1)
    age = TelemetryAge()
    assert age.age_s(0.0, OFFSET) is None
    worst = 0.0
    for k in range(500):
        stamp = 0.02 * k
        arrival = stamp + OFFSET + _link(rng, 0.08, 0.02)
        age.observe_sample(stamp, arrival)
        true_age = arrival - stamp - OFFSET
        got = age.age_s(stamp, arrival)
        assert got <= true_age - 0.08 + 1e-9  # the fixed 80 ms is not observable without TIMESYNC
        if true_age <= 0.2:  # with a latency bound of 0.2 s the bound holds
            assert true_age - 1e-9 <= age.age_bound_s(stamp, arrival, 0.2) <= true_age + 0.2
        worst = max(worst, true_age - 0.08 - got)
    assert not age.measured
    assert worst < 0.005  # the jitter part is measured: the smallest latency seen is close to 80 ms


def test_with_timesync_the_age_is_never_below_the_truth_and_close_to_it():
    rng = random.Random(2)
    age = TelemetryAge()
    for k in range(500):
        t_vehicle = 0.02 * k
        if k % 50 == 0:  # TIMESYNC at 1 Hz: up 30 ms, down 80 ms + jitter
            ts1 = t_vehicle + OFFSET - _link(rng, 0.03, 0.005)
            tc1 = t_vehicle
            age.observe_timesync(tc1, ts1, tc1 + OFFSET + _link(rng, 0.08, 0.02))
        arrival = t_vehicle + OFFSET + _link(rng, 0.08, 0.02)
        age.observe_sample(t_vehicle, arrival)
        true_age = arrival - t_vehicle - OFFSET
        got = age.age_s(t_vehicle, arrival)
        assert true_age - 1e-9 <= got <= true_age + age.best_rtt_s + 1e-9
        assert age.age_bound_s(t_vehicle, arrival, 5.0) == got  # measured: no allowance added
    assert age.measured
    assert 0.11 <= age.best_rtt_s <= 0.15  # 110 ms fixed + the least jitter of the last 10 answers
    lower, upper = age.offset_bounds()
    assert lower <= OFFSET <= upper


def test_age_grows_with_time_and_evidence_expires():
    age = TelemetryAge(window_s=1.0)
    age.observe_sample(10.0, 10.0 + OFFSET + 0.05)
    assert age.age_s(10.0, 10.0 + OFFSET + 0.25) == pytest.approx(0.2)
    # a later, slower sample after the window: the old (fast) evidence is gone, the new minimum applies
    age.observe_sample(12.0, 12.0 + OFFSET + 0.15)
    assert age.offset_bounds()[1] == pytest.approx(OFFSET + 0.15)


def test_reboot_starts_afresh_and_bad_input_is_ignored():
    age = TelemetryAge()
    age.observe_sample(100.0, 100.0 + OFFSET)
    age.observe_timesync(100.0, 100.0 + OFFSET - 0.01, 100.0 + OFFSET + 0.01)
    age.observe_sample(0.5, 200.0)  # the boot clock went back: a new offset
    assert age.resets == 1 and not age.measured
    assert age.offset_bounds() == (None, pytest.approx(199.5))
    for bad in ((math.nan, 1.0), (1.0, math.inf)):
        age.observe_sample(*bad)
    age.observe_timesync(1.0, 300.0, 299.0)  # answered before it was sent: ignored
    assert age.offset_bounds() == (None, pytest.approx(199.5))
    assert age.age_s(math.nan, 1.0) is None
    with pytest.raises(ValueError):
        TelemetryAge(window_s=0.0)
