"""Latency-aware prediction: exact for constant acceleration, error bound holds, the filter uses it."""

from __future__ import annotations

import math
import random

import pytest

from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.barriers import GRAVITY_MPS2 as G
from gateway.safety.config import SafetyConfig
from gateway.safety.prediction import CommandWindow, PriorCommand, predict

HOVER = 0.4


def _fly_constant(z: float, vz: float, a: float, horizon: float, steps: int = 1000) -> tuple[float, float]:
    """Integrate z'' = a step by step (each step exact for constant acceleration)."""
    dt = horizon / steps
    for _ in range(steps):
        z += vz * dt + 0.5 * a * dt * dt
        vz += a * dt
    return z, vz


@pytest.mark.parametrize("z, vz, a, horizon", [
    (-8.0, -2.0, -3.0, 0.15), (-5.0, 0.0, 9.81, 0.3), (0.0, 1.5, -14.7, 0.05), (-9.2, -4.0, 2.0, 0.0),
])
def test_exact_for_constant_acceleration(z, vz, a, horizon):
    p = predict(z, vz, a, horizon)
    z_true, vz_true = _fly_constant(z, vz, a, horizon)
    assert p.z_m == pytest.approx(z_true, abs=1e-9)
    assert p.vz_mps == pytest.approx(vz_true, abs=1e-9)
    assert (p.z_error_m, p.vz_error_mps, p.horizon_s) == (0.0, 0.0, horizon)
    assert p.toward_ceiling == (p.z_m, p.vz_mps) == p.toward_floor


def test_error_bound_holds_for_any_acceleration_within_it():
    rng = random.Random(7)
    for _ in range(300):
        z, vz, a = rng.uniform(-10, 0), rng.uniform(-5, 5), rng.uniform(-10, 10)
        horizon, eps = rng.uniform(0.0, 0.4), rng.uniform(0.0, 5.0)
        ez, ev = rng.uniform(0.0, 0.05), rng.uniform(0.0, 0.2)
        p = predict(z + rng.uniform(-ez, ez), vz + rng.uniform(-ev, ev), a, horizon, eps, ez, ev)
        # the truth flies from (z, vz) with an acceleration wandering within a +- eps
        zt, vt, dt = z, vz, horizon / 200
        for _ in range(200):
            at = a + rng.uniform(-eps, eps)
            zt += vt * dt + 0.5 * at * dt * dt
            vt += at * dt
        assert abs(zt - p.z_m) <= p.z_error_m + 1e-9
        assert abs(vt - p.vz_mps) <= p.vz_error_mps + 1e-9
        zc, vc = p.toward_ceiling
        zf, vf = p.toward_floor
        assert zc <= zt + 1e-9 and vc <= vt + 1e-9  # NED: the ceiling corner is higher and faster up
        assert zf >= zt - 1e-9 and vf >= vt - 1e-9


def test_error_bound_formula():
    p = predict(-5.0, -1.0, 0.0, 0.2, accel_error_mps2=2.0, z_error_m=0.03, vz_error_mps=0.1)
    assert p.z_error_m == pytest.approx(0.03 + 0.1 * 0.2 + 0.5 * 2.0 * 0.04)
    assert p.vz_error_mps == pytest.approx(0.1 + 2.0 * 0.2)


@pytest.mark.parametrize("args", [
    (math.nan, 0.0, 0.0, 0.1), (0.0, math.inf, 0.0, 0.1), (0.0, 0.0, 0.0, -0.1), (0.0, 0.0, 0.0, 0.1, -1.0),
    (0.0, 0.0, 0.0, 0.1, 0.0, -0.01), (0.0, 0.0, math.nan, 0.1),
])
def test_bad_input_raises(args):
    with pytest.raises(ValueError):
        predict(*args)


def test_command_window_prior_over_what_may_still_act():
    w = CommandWindow(keep_s=1.0)
    assert w.prior(0.0, 0.1, 0.05) is None
    for t, value in ((0.0, 0.9), (0.1, 0.5), (0.2, 0.4), (0.3, 0.45)):
        w.record(t, value)
    assert w.prior(0.3, 0.0, 0.0) == PriorCommand.steady(0.45)  # no delay, no age: only the last one acts
    # state 0.15 s old, latency 0.05: horizon [0.15, 0.35]. Candidates: [0.15, 0.2) 0.5; [0.2, 0.25) 0.5
    # and 0.4; [0.25, 0.3) 0.4; [0.3, 0.35) 0.4 and 0.45
    p = w.prior(0.3, 0.15, 0.05)
    mids = ((0.15, 0.5), (0.2, 0.45), (0.25, 0.4), (0.3, 0.425))
    halves = ((0.15, 0.0), (0.2, 0.05), (0.25, 0.0), (0.3, 0.025))
    assert p.velocity_level == pytest.approx(sum(m * 0.05 for _, m in mids) / 0.2)
    assert p.position_level == pytest.approx(
        sum(m * 0.05 * (0.35 - t - 0.025) for t, m in mids) / (0.5 * 0.2 * 0.2))
    assert p.deviation_s == pytest.approx(sum(h * 0.05 for _, h in halves))
    assert p.deviation_s2 == pytest.approx(sum(h * 0.05 * (0.35 - t) for t, h in halves))
    w.record(5.0, 0.6)  # everything older than keep_s is forgotten except what acted at 5.0 - 1.0
    assert tuple(w.prior(5.0, 1.0, 0.0)) == pytest.approx((0.45, 0.45, 0.0, 0.0))
    w.clear()
    assert w.prior(5.0, 0.1, 0.0) is None
    with pytest.raises(ValueError):
        w.record(1.0, math.nan)
    assert PriorCommand.steady(0.4) == PriorCommand(0.4, 0.4, 0.0, 0.0)
    assert PriorCommand.unknown(0.0, 1.0, 0.2) == PriorCommand(0.5, 0.5, 0.1, pytest.approx(0.01))


@pytest.mark.slow
def test_prior_bounds_a_random_command_history():
    """The truth flies the commands sent, each delayed by its own 0..latency (order kept); the prediction
    with the window's prior bounds it."""
    rng = random.Random(5)
    gain = -G / HOVER
    for _ in range(100):
        latency, age, period = rng.uniform(0.0, 0.1), rng.uniform(0.0, 0.2), rng.uniform(0.01, 0.05)
        w = CommandWindow()
        sends = []
        t, due = 0.0, 0.0
        while t < 1.0:
            value = rng.uniform(0.0, 1.0)
            due = max(due, t + rng.uniform(0.0, latency))
            sends.append((t, value, due))
            w.record(t, value)
            t += period
        now = sends[-1][0]
        prior = w.prior(now, age, latency)
        start, end = now - age, now + latency
        z, vz, dt = 0.0, 0.0, 1e-4
        tau = start
        while tau < end:
            acting = [v for s, v, d in sends if d <= tau]
            u = acting[-1] if acting else sends[0][1]
            a = G + gain * u
            z += vz * dt + 0.5 * a * dt * dt
            vz += a * dt
            tau += dt
        h = end - start
        vz_pred = (G + gain * prior.velocity_level) * h
        z_pred = 0.5 * (G + gain * prior.position_level) * h * h
        assert abs(vz - vz_pred) <= abs(gain) * prior.deviation_s + 0.01
        assert abs(z - z_pred) <= abs(gain) * prior.deviation_s2 + 0.001


# ----------------------------------------------------------------------------------------- the filter

def _random_states(n: int, seed: int = 3):
    rng = random.Random(seed)
    for _ in range(n):
        yield (VerticalState(rng.uniform(-9.8, 0.0), rng.uniform(-6, 6), rng.uniform(-0.4, 0.4),
                             rng.uniform(-0.4, 0.4)), rng.uniform(0.0, 1.0))


def test_defaults_ignore_age_and_prior():
    f = AltitudeFilter(SafetyConfig(), HOVER)
    for vs, nominal in _random_states(200):
        plain = f.filter(vs, nominal)
        late = f.filter(vs, nominal, state_age_s=0.3, prior=PriorCommand(1.0, 1.0, 0.3, 0.05))
        assert late[:7] == plain[:7]
        accel = -3.0 + 6.0 * nominal
        assert f.filter_acceleration(vs, accel, 0.3, PriorCommand.steady(-9.0))[:7] == \
            f.filter_acceleration(vs, accel)[:7]


def test_prediction_with_zero_horizon_and_steady_prior_is_the_plain_filter():
    plain = AltitudeFilter(SafetyConfig(), HOVER)
    aware = AltitudeFilter(SafetyConfig(latency_prediction=True), HOVER)
    for vs, nominal in _random_states(200):
        assert aware.filter(vs, nominal, 0.0, PriorCommand.steady(0.3))[:7] == plain.filter(vs, nominal)[:7]


def test_prediction_judges_the_state_when_the_command_acts():
    """Old state + steady prior: the aware filter decides what the plain one decides at the true state."""
    config = SafetyConfig(latency_prediction=True, command_latency_s=0.05)
    plain = AltitudeFilter(SafetyConfig(), HOVER)
    aware = AltitudeFilter(config, HOVER)
    rng = random.Random(11)
    for _ in range(200):
        z, vz, roll, pitch = rng.uniform(-8.5, -3.0), rng.uniform(-4, 1), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)
        age, prior, nominal = rng.uniform(0.0, 0.2), rng.uniform(0.2, 0.8), rng.uniform(0.0, 1.0)
        a = G - G * math.cos(roll) * math.cos(pitch) * prior / HOVER
        z_then, vz_then = _fly_constant(z, vz, a, age + 0.05)
        got = aware.filter(VerticalState(z, vz, roll, pitch), nominal, age, PriorCommand.steady(prior))
        want = plain.filter(VerticalState(z_then, vz_then, roll, pitch), nominal)
        assert got.value == pytest.approx(want.value, abs=1e-6)


def test_prior_spread_and_sensor_error_make_it_stricter():
    base = SafetyConfig(latency_prediction=True, command_latency_s=0.05)
    vs = VerticalState(-8.0, -1.5)
    tight = AltitudeFilter(base, HOVER).filter(vs, 1.0, 0.1, PriorCommand.steady(HOVER)).value
    spread = AltitudeFilter(base, HOVER).filter(vs, 1.0, 0.1, PriorCommand(HOVER, HOVER, 0.01, 0.001)).value
    noisy = AltitudeFilter(base.replace(height_error_m=0.05, vertical_speed_error_mps=0.2), HOVER).filter(
        vs, 1.0, 0.1, PriorCommand.steady(HOVER)).value
    unknown = AltitudeFilter(base, HOVER).filter(vs, 1.0, 0.1, None).value
    assert 0.0 < spread < tight and 0.0 < noisy < tight and unknown < spread
    # sensor errors widen even without prediction
    plain = AltitudeFilter(SafetyConfig(), HOVER).filter(vs, 1.0).value
    widened = AltitudeFilter(SafetyConfig(height_error_m=0.05), HOVER).filter(vs, 1.0).value
    assert widened < plain


def test_bad_age_or_prior_raise_with_prediction_on():
    f = AltitudeFilter(SafetyConfig(latency_prediction=True), HOVER)
    vs = VerticalState(-5.0, 0.0)
    for age in (math.nan, -0.01, math.inf):
        with pytest.raises(ValueError):
            f.filter(vs, 0.5, age, PriorCommand.steady(0.4))
    with pytest.raises(ValueError):
        f.filter(vs, 0.5, 0.1, PriorCommand(math.nan, 0.0, 1.0))
    with pytest.raises(ValueError):
        f.filter(vs, 0.5, 0.1, PriorCommand(0.4, 0.4, -0.1, 0.0))


def test_floor_is_judged_at_its_own_corner():
    config = SafetyConfig(floor_height_m=1.0, latency_prediction=True, command_latency_s=0.1)
    f = AltitudeFilter(config, HOVER)
    vs = VerticalState(-2.0, 1.5)  # 2 m high, falling at 1.5 m/s toward the 1.5 m floor boundary
    late = f.filter(vs, 0.0, 0.1, PriorCommand.steady(0.2)).value
    fresh = AltitudeFilter(SafetyConfig(floor_height_m=1.0), HOVER).filter(vs, 0.0).value
    assert late > fresh  # the predicted vehicle is lower and faster: more thrust


def _fly_delayed(config: SafetyConfig, delay_s: float, seconds: float = 5.0) -> float:
    """Point-mass vertical loop: full-thrust demand, state delay_s old, command acting delay_s later, filter
    at 50 Hz. Returns the peak height (m)."""
    f = AltitudeFilter(config, HOVER)
    dt, hold = 0.001, 20
    lag = round(delay_s / dt)
    z, vz = -6.0, 0.0
    history = [(z, vz)] * (lag + 1)
    sent = [HOVER] * (lag + 1)
    window = CommandWindow()
    peak = 0.0
    thrust = HOVER
    for k in range(round(seconds / dt)):
        t = k * dt
        if k % hold == 0:
            z_seen, vz_seen = history[-lag - 1]
            thrust = f.filter(VerticalState(z_seen, vz_seen), 1.0, delay_s,
                              window.prior(t, delay_s, config.command_latency_s)).value
            window.record(t, thrust)
        sent.append(thrust)
        acting = sent[-lag - 1]
        a = G - G * acting / HOVER
        z += vz * dt + 0.5 * a * dt * dt
        vz += a * dt
        history.append((z, vz))
        peak = max(peak, -z)
    return peak


def test_prediction_keeps_a_delayed_loop_below_the_boundary():
    plain = _fly_delayed(SafetyConfig(), 0.15)
    aware = _fly_delayed(SafetyConfig(latency_prediction=True, command_latency_s=0.15 + 0.02), 0.15)
    assert plain > 9.05  # 150 ms each way: the paper's filter crosses its 9 m boundary
    assert aware <= 9.0


def _prior_reference(sent: list[tuple[float, float]], start: float, end: float, latency_s: float) -> PriorCommand:
    """`CommandWindow.prior` by brute force, the reference its sweep must equal bit for bit: the horizon cut
    at every send and expiry time inside it, and on each piece the commands that may act there (sent by
    then, the first one from the start; not replaced more than the latency before) found afresh. For a
    horizon [start, end] (s) of positive length and at least one command."""
    horizon = end - start
    sends = [t for t, _ in sent]
    expiry = [t + latency_s for t in sends[1:]] + [math.inf]
    cuts = sorted({x for x in sends[1:] + expiry if start < x < end} | {end})   # the first acts from the start
    acc = [0.0, 0.0, 0.0, 0.0]                   # int m, int (end - t) m, int r, int (end - t) r
    lo = start
    for hi in cuts:
        acting = [v for k, (t, v) in enumerate(sent) if (t <= lo or k == 0) and expiry[k] > lo]
        high, low = max(acting), min(acting)
        piece = hi - lo
        acc[0] += 0.5 * (high + low) * piece
        acc[1] += 0.5 * (high + low) * (piece * (end - lo - 0.5 * piece))
        if 0.5 * (high - low) > 0.0:
            acc[2] += 0.5 * (high - low) * piece
            acc[3] += 0.5 * (high - low) * piece * (end - lo)
        lo = hi
    return PriorCommand(acc[0] / horizon, acc[1] / (0.5 * horizon * horizon), acc[2], acc[3])


def test_the_command_window_sweep_equals_the_reference_bit_for_bit():
    """The prior of random windows (irregular send times, repeated values, horizons shorter and longer
    than the window) equals the reference sweep's exactly (the lockstep digests depend on every bit)."""
    rng = random.Random(21)
    for _ in range(3000):
        w = CommandWindow(keep_s=rng.choice((0.2, 2.0)))
        t = rng.uniform(0.0, 100.0)
        for _ in range(rng.randrange(0, 60)):
            t += rng.choice((0.0, 0.001, 0.01, 0.05, rng.uniform(0.0, 0.2)))
            w.record(t, rng.choice((0.4, 1.0, rng.uniform(0.0, 1.0))))
        now = t + rng.choice((0.0, 0.003, rng.uniform(0.0, 0.5)))
        age, latency = rng.choice((0.0, rng.uniform(0.0, 0.3))), rng.choice((0.0, rng.uniform(0.0, 0.3)))
        got, sent = w.prior(now, age, latency), list(w._sent)
        if not sent:
            assert got is None
            continue
        start, end = now - age, now + latency
        want = (_prior_reference(sent, start, end, latency) if end - start > 0.0
                else PriorCommand.steady(sent[-1][1]))
        assert [float.hex(v) for v in got] == [float.hex(v) for v in want]
