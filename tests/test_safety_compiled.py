"""The safety filter's compiled kernels (gateway/safety/_ckernel.c) are their Python references to the bit:
`CommandWindow.prior` compiled against `CommandWindow.prior_python` on random windows, horizons and latencies,
and `AltitudeFilter.filter` compiled (`ThrustKernel`) against `AltitudeFilter.filter_python` on random
configurations, states, nominals, ages and priors, NaN, inf, signed zeros and extremes included (the same
value, bit for bit, or the same exception), and what runs where the module is missing (no C compiler at
install, ALTGUARD_PURE=1): the Python code, said by `prediction.PRIOR_IMPL` (`altitude_filter.FILTER_IMPL`).

The compiled tests are skipped only where the module cannot be built; with a compiler and no module they
fail: the install (`make install`, `pip install -e .`) builds it."""

from __future__ import annotations

import math
import os
import random
import shutil
import subprocess
import sys
import sysconfig
from collections import deque

import pytest

from gateway.safety import prediction
from gateway.safety.prediction import CommandWindow, PriorCommand

SPECIAL = (math.nan, math.inf, -math.inf, 0.0, -0.0, 5e-324, 1e-300, 1e300, -1e300)


def _buildable() -> bool:
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return os.environ.get("ALTGUARD_PURE") != "1" and shutil.which(cc) is not None


@pytest.fixture
def kernel():
    if prediction._c_prior is None:
        if _buildable():
            pytest.fail("a C compiler is here but gateway/safety/_ckernel.c is not built: run the install again")
        pytest.skip("the compiled safety kernels cannot be built here")
    return prediction._c_prior


def _outcome(fn) -> tuple:
    """('value', the result's bits) or ('raises', the exception's type)."""
    try:
        r = fn()
    except Exception as e:                       # noqa: BLE001 - the type is what is compared
        return ("raises", type(e))
    if r is None:
        return ("value", None)
    assert type(r) is PriorCommand
    return ("value", tuple(float.hex(v) for v in r))


def _random_window(rng: random.Random) -> CommandWindow:
    w = CommandWindow(keep_s=rng.choice((0.2, 2.0, 1e6)))
    t = rng.choice((0.0, rng.uniform(0.0, 1e4), 1e9))
    for _ in range(rng.choice((0, 1, 2, 3, 8, 40, 40, 300, 300, 1500))):
        t += rng.choice((0.0, 0.001, 0.01, rng.expovariate(500.0), rng.uniform(0.0, 0.2), 5e-324))
        w.record(t, rng.choice((0.5, 0.5, 0.0, -0.0, 1.0, rng.random(), rng.uniform(-30.0, 30.0), 1e300, -1e300)))
    return w


def _random_times(rng: random.Random, last: float) -> tuple[float, float, float]:
    now = last + rng.choice((0.0, 0.001, rng.uniform(-0.1, 0.5)))
    age = rng.choice((0.0, 0.02, rng.uniform(0.0, 0.3), rng.uniform(-0.3, 0.0)))
    latency = rng.choice((0.05, 0.0605, 0.0, rng.uniform(0.0, 0.3), rng.uniform(-0.1, 0.0)))
    r = rng.random()
    if r < 0.04:
        now = rng.choice(SPECIAL)
    elif r < 0.08:
        age = rng.choice(SPECIAL)
    elif r < 0.12:
        latency = rng.choice(SPECIAL)
    return now, age, latency


def test_the_compiled_sweep_gives_the_python_sweeps_bits(kernel):
    """6000 random windows (a flood's thousand commands inside the horizon included) and times: the same
    PriorCommand to the bit, or the same exception."""
    rng = random.Random(19)
    compared = raised = 0
    for _ in range(6000):
        w = _random_window(rng)
        assert w.compiled
        last = w._sent[-1][0] if w._sent else 0.0
        now, age, latency = _random_times(rng, last)
        got = _outcome(lambda: w.prior(now, age, latency))
        want = _outcome(lambda: w.prior_python(now, age, latency))
        assert got == want, (list(w._sent)[-5:], now, age, latency)
        compared += 1
        raised += got[0] == "raises"
    assert compared == 6000 and 0 < raised < compared // 10


def test_the_python_sweep_is_the_brute_force_search():
    """`prior_python` (two monotonic queues of the extreme candidates) gives the bits of the search it replaced:
    the largest and smallest candidate found afresh on every piece of the horizon."""
    rng = random.Random(23)
    for _ in range(3000):
        w = _random_window(rng)
        if len(w._sent) > 300:
            continue
        now, age, latency = _random_times(rng, w._sent[-1][0] if w._sent else 0.0)
        got = _outcome(lambda: w.prior_python(now, age, latency))
        want = _outcome(lambda: _prior_by_search(w._sent, now, age, latency))
        assert got == want


def _prior_by_search(sent: deque, now_s: float, state_age_s: float, latency_s: float) -> PriorCommand | None:
    """The sweep as it was before the queues: max() and min() over the candidates of every piece."""
    if not sent:
        return None
    start, end = now_s - state_age_s, now_s + latency_s
    horizon = end - start
    if horizon <= 0.0:
        return PriorCommand.steady(sent[-1][1])
    cut = start - latency_s
    recent = []
    for entry in reversed(sent):
        recent.append(entry)
        if entry[0] <= cut:
            break
    recent.reverse()
    sends = [t for t, _ in recent] + [math.inf]
    values = [v for _, v in recent]
    expiries = [t + latency_s for t in sends[1:-1]] + [math.inf]
    mean1 = mean2 = dev1 = dev2 = 0.0
    i, j, t = 1, 0, start
    while t < end:
        while sends[i] <= t:
            i += 1
        while expiries[j] <= t:
            j += 1
        window = values[j:i]
        top, bottom = max(window), min(window)
        nxt = sends[i]
        if expiries[j] < nxt:
            nxt = expiries[j]
        if end < nxt:
            nxt = end
        span = nxt - t
        mid, half = 0.5 * (top + bottom), 0.5 * (top - bottom)
        mean1 += mid * span
        mean2 += mid * (span * (end - t - 0.5 * span))
        if half > 0.0:
            dev1 += half * span
            dev2 += half * span * (end - t)
        t = nxt
    return PriorCommand(mean1 / horizon, mean2 / (0.5 * horizon * horizon), dev1, dev2)


def test_what_the_compiled_sweep_does_not_take_goes_to_python(kernel):
    """Times or values that are not floats (ints, a float subclass) are handed back to the Python sweep."""
    class F(float):
        pass

    for entries, times in ((((1, 0.5), (2.0, 0.4)), (2.0, 0.1, 0.05)), (((1.0, 0.5), (2.0, 0.4)), (2, 0.1, 0.05)),
                           (((1.0, F(0.5)), (2.0, 0.4)), (2.0, 0.1, 0.05))):
        w = CommandWindow()
        w._sent.extend(entries)
        assert kernel(w._sent, *times) is NotImplemented
        assert w.prior(*times) == w.prior_python(*times)


def test_without_the_module_the_python_sweep_runs(monkeypatch):
    monkeypatch.setattr(prediction, "_c_prior", None)
    w = CommandWindow(compiled=False)
    w.record(1.0, 0.5)
    w.record(1.01, 0.6)
    assert not w.compiled and w.prior(1.02, 0.02, 0.05) == w.prior_python(1.02, 0.02, 0.05)
    with pytest.raises(ValueError, match="not built"):
        CommandWindow(compiled=True)


@pytest.mark.io
def test_the_environment_forces_the_python_sweep():
    env = {**os.environ, "ALTGUARD_SAFETY_KERNEL": "python"}
    out = subprocess.run([sys.executable, "-c", "from gateway.safety import prediction as p; "
                          "from gateway.safety import altitude_filter as a; from gateway.safety.config import "
                          "SafetyConfig; f = a.AltitudeFilter(SafetyConfig(), 0.4); "
                          "print(p.PRIOR_IMPL, p.CommandWindow().compiled, a.FILTER_IMPL, f.compiled, f._kernel)"],
                         capture_output=True, text=True, env=env, timeout=60, check=True).stdout.split()
    assert out == ["python", "False", "python", "False", "None"]
    version = subprocess.run([sys.executable, "-m", "gateway.cli", "--version"], capture_output=True, text=True,
                             env=env, timeout=60, check=True).stdout
    assert "safety kernel python)" in version                        # the gateway says which sweep runs


def _judged_by_predict(f, state, nominal, age, prior, model, limits):
    """`AltitudeFilter._judged_states` through `predict` twice (what it inlines)."""
    from gateway.safety.altitude_filter import VerticalState
    from gateway.safety.prediction import predict
    c = f.config
    horizon = age + c.command_latency_s if c.latency_prediction else 0.0
    if not (math.isfinite(age) and age >= 0.0):
        raise ValueError("age")
    if prior is None:
        prior = PriorCommand.unknown(*limits, horizon)
    elif not all(math.isfinite(v) for v in prior) or prior.deviation_s < 0.0 or prior.deviation_s2 < 0.0:
        raise ValueError("prior")
    if not c.latency_prediction:
        prior = PriorCommand.steady(0.0)
    gain, delta = abs(model.g_u), f._gains.robust_delta_mps2
    p = predict(state.z_m, state.vz_mps, model.f + model.g_u * prior.velocity_level, horizon, delta,
                c.height_error_m, c.vertical_speed_error_mps)
    z_m = predict(state.z_m, state.vz_mps, model.f + model.g_u * prior.position_level, horizon).z_m
    ze, ve = p.z_error_m + gain * prior.deviation_s2, p.vz_error_mps + gain * prior.deviation_s
    rest = (state.roll_rad, state.pitch_rad, state.airborne, state.landing, state.accel_extra_mps2)
    return (VerticalState(z_m - ze, p.vz_mps - ve, *rest), VerticalState(z_m + ze, p.vz_mps + ve, *rest))


def test_the_judged_states_inline_the_predictions_to_the_bit():
    """The filter's judged states (two predictions inlined) equal the two `predict` calls' on random states,
    ages, priors and configurations, NaN, inf and extremes included: the same bits, or the same exception."""
    from gateway.safety import barriers
    from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
    from gateway.safety.config import SafetyConfig
    rng = random.Random(29)
    configs = [SafetyConfig(), SafetyConfig(latency_prediction=True, command_latency_s=0.06),
               SafetyConfig(latency_prediction=True, command_latency_s=0.2, height_error_m=0.3,
                            vertical_speed_error_mps=0.2)]
    pick = lambda: rng.choice((rng.uniform(-20, 20), rng.uniform(-1, 1), 0.0) + (SPECIAL if rng.random() < 0.1 else ()))  # noqa: E731
    for _ in range(6000):
        f = AltitudeFilter(rng.choice(configs), rng.choice((0.4, 0.7)))
        state = VerticalState(pick(), pick(), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        model = barriers.thrust_model(state.roll_rad, state.pitch_rad, f.hover_thrust)
        age = rng.choice((0.0, 0.02, rng.uniform(0.0, 0.5)))
        prior = rng.choice((None, PriorCommand(pick(), pick(), abs(pick()), abs(pick())),
                            PriorCommand.steady(rng.random())))
        limits = (f.config.thrust_min, f.config.thrust_max)
        got = _states_outcome(lambda: f._judged_states(state, 0.5, age, prior, model, limits))
        want = _states_outcome(lambda: _judged_by_predict(f, state, 0.5, age, prior, model, limits))
        assert got == want, (state, age, prior)


def _states_outcome(fn) -> tuple:
    try:
        states = fn()
    except Exception as e:                       # noqa: BLE001
        return ("raises", type(e))
    return ("value", tuple(float.hex(v) for s in states for v in (s.z_m, s.vz_mps)))


# ----- AltitudeFilter.filter compiled (ThrustKernel) against filter_python -----

@pytest.fixture
def thrust_kernel():
    from gateway.safety import altitude_filter
    if altitude_filter._c_thrust_kernel is None:
        if _buildable():
            pytest.fail("a C compiler is here but gateway/safety/_ckernel.c is not built (or is older than the "
                        "filter's kernel): run the install again")
        pytest.skip("the compiled safety kernels cannot be built here")
    return altitude_filter._c_thrust_kernel


def _filter_outcome(fn) -> tuple:
    """('value', every field of the FilterResult but solve_time_s, floats as their bits) or ('raises', the
    exception's type and message); solve_time_s must be a finite float >= 0."""
    from gateway.safety.altitude_filter import FilterResult
    try:
        r = fn()
    except Exception as e:                       # noqa: BLE001 - the type and message are what is compared
        return ("raises", type(e), str(e))
    assert type(r) is FilterResult and len(r) == 9
    assert type(r.solve_time_s) is float and math.isfinite(r.solve_time_s) and r.solve_time_s >= 0.0
    return ("value",) + tuple((type(v), float.hex(v) if type(v) is float else v)
                              for name, v in zip(FilterResult._fields, r) if name != "solve_time_s")


def _random_config(rng: random.Random):
    from gateway.config import load_config
    from gateway.safety.config import SafetyConfig
    if rng.random() < 0.25:
        shipped = load_config(None).safety            # the default profile, as the gateway runs it
        return shipped.adapted() if rng.random() < 0.5 else shipped
    ceiling = rng.choice((10.0, rng.uniform(3.0, 120.0)))
    alpha = rng.choice((30.0, rng.uniform(0.5, 60.0)))
    beta = rng.choice((11.0, math.sqrt(4.0 * alpha) * rng.uniform(1.0, 2.5))) if alpha == 30.0 else \
        math.sqrt(4.0 * alpha) * rng.uniform(1.0, 2.5)
    t_min, t_max = rng.choice(((0.0, 1.0), (0.05, 0.95), (rng.uniform(0.0, 0.3), rng.uniform(0.6, 1.0))))
    margin = rng.choice((1.0, rng.uniform(0.05, 0.9 * ceiling)))
    return SafetyConfig(
        barrier=rng.choice(("quadratic", "linear")), ceiling_height_m=ceiling, margin_m=margin,
        alpha=alpha, beta=beta, thrust_min=t_min, thrust_max=t_max,
        braking_aware=rng.random() < 0.6, brake_accel_mps2=rng.choice((5.0, rng.uniform(0.3, 12.0))),
        robust_delta_mps2=rng.choice((0.0, rng.uniform(0.0, 4.0))),
        latency_prediction=rng.random() < 0.6, command_latency_s=rng.choice((0.0, 0.05, rng.uniform(0.0, 0.4))),
        height_error_m=rng.choice((0.0, 0.0, rng.uniform(0.0, 0.5))),
        vertical_speed_error_mps=rng.choice((0.0, 0.0, rng.uniform(0.0, 0.5))),
        floor_height_m=rng.choice((None, None, None, 0.5)) if ceiling - margin > 3.0 else None)


def _random_filter(rng: random.Random):
    from gateway.safety.altitude_filter import AltitudeFilter
    config = _random_config(rng)
    solver = "closed_form" if config.floor_height_m is not None else rng.choice(("auto", "auto", "closed_form"))
    f = AltitudeFilter(config, rng.choice((0.4, 0.5, rng.uniform(0.05, 1.0), 1.0)), solver=solver,
                       gravity_mps2=rng.choice((9.81, 9.81, rng.uniform(1.0, 30.0))))
    assert f.compiled and f._kernel is not None
    return f


def _pick(rng: random.Random, usual: float, special: float = 0.015) -> float:
    return rng.choice(SPECIAL + (1e154, -1e154, 1e200)) if rng.random() < special else usual


def _random_call(rng: random.Random, f) -> tuple:
    """(state, nominal, age, prior) around the filter's ceiling, special values, other types now and then."""
    from gateway.safety.altitude_filter import VerticalState
    c = f.config
    height = rng.choice((rng.uniform(-2.0, c.ceiling_height_m + 4.0), c.ceiling_height_m - c.margin_m,
                         c.ceiling_height_m, rng.uniform(c.ceiling_height_m - 1.5, c.ceiling_height_m + 0.5),
                         c.ceiling_height_m - c.margin_m + 1e-12))
    angle = lambda: rng.choice((rng.uniform(-0.5, 0.5), 0.0, rng.uniform(-math.pi, math.pi),  # noqa: E731
                                math.pi / 2, -math.pi / 2, math.pi))
    state = VerticalState(_pick(rng, -height), _pick(rng, rng.choice((rng.uniform(-12.0, 12.0), 0.0))),
                          _pick(rng, angle(), 0.01), _pick(rng, angle(), 0.01),
                          rng.random() < 0.8, rng.random() < 0.1,
                          _pick(rng, rng.choice((0.0, 0.0, rng.uniform(-4.0, 4.0))), 0.01))
    nominal = _pick(rng, rng.choice((rng.uniform(-0.5, 1.5), rng.random(), 0.0, 1.0, c.thrust_min, c.thrust_max)))
    age = _pick(rng, rng.choice((0.0, 0.02, 0.03, rng.uniform(0.0, 0.5))) if rng.random() < 0.97
                else rng.uniform(-0.1, 0.0), 0.03)
    r = rng.random()
    if r < 0.3:
        prior = None
    elif r < 0.5:
        prior = PriorCommand.steady(_pick(rng, rng.random(), 0.03))
    else:
        prior = PriorCommand(_pick(rng, rng.uniform(-0.2, 1.2), 0.03), _pick(rng, rng.uniform(-0.2, 1.2), 0.03),
                             _pick(rng, rng.choice((0.0, rng.uniform(0.0, 0.1))) if rng.random() < 0.95
                                   else rng.uniform(-0.01, 0.0), 0.03),
                             _pick(rng, rng.choice((0.0, rng.uniform(0.0, 0.01))), 0.03))
    r = rng.random()                               # inputs the kernel hands back: other types
    if r < 0.01:
        state = VerticalState(int(height), 0, 0, 0)
    elif r < 0.02:
        nominal = int(nominal) if math.isfinite(nominal) else 0
    elif r < 0.03:
        age = 0
    elif r < 0.04 and prior is not None:
        prior = tuple(prior)
    elif r < 0.05:
        state = VerticalState(state.z_m, state.vz_mps, state.roll_rad, state.pitch_rad, 1, 0, state.accel_extra_mps2)
    return state, nominal, age, prior


def _accel_call(rng: random.Random, f, call: tuple) -> tuple:
    """`call` for `filter_acceleration`: the nominal and the prior in NED acceleration (m/s^2)."""
    state, nominal, age, prior = call
    low, high = f._accel_qp.limits
    scale = lambda v: v if not isinstance(v, float) or not math.isfinite(v) else high - v * (high - low)  # noqa: E731
    if prior is not None and type(prior) is PriorCommand and rng.random() < 0.9:
        prior = PriorCommand(scale(prior[0]), scale(prior[1]), prior[2] * (high - low), prior[3] * (high - low))
    return state, scale(nominal), age, prior


def _compare(f, kernel, python, call: tuple, counts: dict) -> None:
    """One call through the kernel and through Python (the differential test's step)."""
    state, nominal, age, prior = call
    want = _filter_outcome(lambda: python(*call))
    direct = kernel(*call)
    if direct is NotImplemented:
        counts["handed back"] += 1
        exact = (all(type(v) is float for v in (state.z_m, state.vz_mps, state.roll_rad, state.pitch_rad,
                                                state.accel_extra_mps2, nominal, age))
                 and type(state.airborne) is bool and type(state.landing) is bool
                 and (prior is None or type(prior) is PriorCommand and all(type(v) is float for v in prior)))
        floor_row = f.config.floor_height_m is not None and state.airborne and not state.landing
        assert want[0] == "raises" or floor_row or not exact, (f.config, call, want)
    else:
        counts["handled"] += 1
        assert _filter_outcome(lambda: direct) == want, (f.config, f.hover_thrust, call)
    counts["raised"] += want[0] == "raises"


def test_the_compiled_filter_gives_the_python_filters_bits(thrust_kernel):
    """20,000 random calls of `filter` and as many of `filter_acceleration` on 400 random filters (every barrier
    option, the shipped profile, floors, limits, hover and gravity; states across the ceiling, NaN, inf, signed
    zeros, extremes, bad ages and priors, other types): the kernel's FilterResult has the bits of the Python
    reference's in every field but solve_time_s, and it hands back (NotImplemented) only where Python raises,
    the floor row counts or an input is not of the exact type it takes; the public call then gives what Python
    gives, exception and message included."""
    rng = random.Random(31)
    counts = {kind: {"handled": 0, "handed back": 0, "raised": 0} for kind in ("thrust", "accel")}
    for _ in range(400):
        f = _random_filter(rng)
        for _ in range(50):
            call = _random_call(rng, f)
            _compare(f, f._kernel, f.filter_python, call, counts["thrust"])
            assert _filter_outcome(lambda: f.filter(*call)) == _filter_outcome(lambda: f.filter_python(*call))
            call = _accel_call(rng, f, call)
            _compare(f, f._accel_kernel, f.filter_acceleration_python, call, counts["accel"])
            assert (_filter_outcome(lambda: f.filter_acceleration(*call))
                    == _filter_outcome(lambda: f.filter_acceleration_python(*call)))
    for c in counts.values():
        assert c["handled"] > 13_000 and c["handed back"] > 2_000 and 1_000 < c["raised"] < 5_000, counts


def test_the_compiled_filter_follows_the_hover_thrust(thrust_kernel):
    """A new hover thrust (the online estimate) rebuilds the kernel on the new constant."""
    from gateway.config import load_config
    from gateway.safety.altitude_filter import AltitudeFilter
    rng = random.Random(37)
    f = AltitudeFilter(load_config(None).safety, 0.4)
    for hover in (0.4, 0.55, 0.3, 1.0):
        f.hover_thrust = hover
        for _ in range(300):
            call = _random_call(rng, f)
            counts = {"handled": 0, "handed back": 0, "raised": 0}
            _compare(f, f._kernel, f.filter_python, call, counts)
            _compare(f, f._accel_kernel, f.filter_acceleration_python, _accel_call(rng, f, call), counts)


def test_the_filter_stays_in_python_where_the_kernel_does_not_apply(thrust_kernel, monkeypatch):
    """OSQP forced, a constant that is not a float (an int gravity), `compiled=False`: no kernel, the same
    answers; without the module `compiled=True` is refused."""
    from gateway.safety import altitude_filter
    from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
    from gateway.safety.config import SafetyConfig
    config = SafetyConfig(latency_prediction=True, command_latency_s=0.05)
    for make in (lambda: AltitudeFilter(config, 0.4, gravity_mps2=10),
                 lambda: AltitudeFilter(config, 0.4, compiled=False),
                 lambda: AltitudeFilter(config.replace(floor_height_m=2.0), 0.4, solver="osqp")):
        f, g = make(), make()                       # two: OSQP warm-starts from its last solve
        assert f._kernel is None and f._accel_kernel is None
        state = VerticalState(-8.5, -1.0)
        assert (_filter_outcome(lambda: f.filter(state, 0.9, 0.02, None))
                == _filter_outcome(lambda: g.filter_python(state, 0.9, 0.02, None)))
        assert (_filter_outcome(lambda: f.filter_acceleration(state, -3.0, 0.02, None))
                == _filter_outcome(lambda: g.filter_acceleration_python(state, -3.0, 0.02, None)))
    assert AltitudeFilter(config, 0.4, compiled=True)._kernel is not None
    monkeypatch.setattr(altitude_filter, "_c_thrust_kernel", None)
    with pytest.raises(ValueError, match="not built"):
        AltitudeFilter(config, 0.4, compiled=True)
    assert AltitudeFilter(config, 0.4, compiled=False)._kernel is None
