"""gateway.safety.braking: the worst-case bound, the braking command, and closed loops on vehicles that
obey the module's assumptions (heights m above home and climb rates m/s, both positive up)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.safety.barriers import GRAVITY_MPS2 as G
from gateway.safety.braking import (Bound, BrakingFallback, ClimbRateBraking, ThrustBraking, carry_bound,
                                    stop_height)

BOUNDARY = 9.0
HOVER = 0.4
A_MAX = G * (1.0 / HOVER - 1.0)          # full thrust, level: 14.715 m/s^2 up


def test_at_rest_far_below_the_boundary_the_command_holds_height_and_never_adds_energy() -> None:
    m = ThrustBraking(BOUNDARY, HOVER)
    assert m.command(Bound(2.0, 0.0)) == (HOVER, False, 2.0)
    assert m.command(Bound(2.0, -3.0))[0] == HOVER
    delta = ThrustBraking(BOUNDARY, HOVER, delta_mps2=1.0)
    thrust, infeasible, _ = delta.command(Bound(2.0, 0.0))
    assert thrust == pytest.approx(HOVER * (1.0 - 1.0 / G)) and not infeasible
    assert delta.accel_mps2(thrust) == pytest.approx(0.0, abs=1e-12)


def test_a_climb_with_room_gets_the_thrust_that_stops_it_at_the_boundary() -> None:
    m = ThrustBraking(BOUNDARY, HOVER, delta_mps2=0.5)
    bound = Bound(5.0, 5.0)
    thrust, infeasible, stop = m.command(bound)
    assert not infeasible and 0.0 < thrust < HOVER
    assert -m.accel_mps2(thrust) == pytest.approx(5.0 ** 2 / (2 * 4.0))   # b = v^2 / 2d
    assert stop == pytest.approx(BOUNDARY)
    assert m.command(Bound(5.0, 3.0))[0] > thrust                          # slower: less braking


@pytest.mark.parametrize("bound", [Bound(8.9, 5.0), Bound(9.0, 0.1), Bound(12.0, 1.0)])
def test_when_nothing_stops_the_worst_case_in_time_the_answer_is_thrust_min_flagged(bound: Bound) -> None:
    m = ThrustBraking(BOUNDARY, HOVER, thrust_min=0.1)
    thrust, infeasible, stop = m.command(bound)
    assert (thrust, infeasible) == (0.1, True) and stop > BOUNDARY


def test_above_the_boundary_and_no_longer_climbing_the_worst_case_is_held_and_flagged() -> None:
    assert ThrustBraking(BOUNDARY, HOVER).command(Bound(9.5, -0.1)) == (HOVER, True, 9.5)


def test_stop_height() -> None:
    assert stop_height(Bound(3.0, 4.0), 2.0) == pytest.approx(7.0)
    assert stop_height(Bound(3.0, -4.0), 2.0) == 3.0
    assert stop_height(Bound(3.0, 4.0), 0.0) == math.inf


def test_the_first_command_assumes_full_thrust_from_the_last_state_until_it_surely_acts() -> None:
    m = ThrustBraking(BOUNDARY, HOVER)
    f = BrakingFallback(latency_s=0.05)
    c = f.command(m, 2.0, 7.0, 10.0, 10.2)
    tau = 0.25
    assert c.horizon_s == pytest.approx(tau)
    assert c.bound.climb_mps == pytest.approx(7.0 + A_MAX * tau)
    assert c.bound.height_m == pytest.approx(2.0 + 7.0 * tau + 0.5 * A_MAX * tau * tau)
    assert c.value == 0.0 and c.infeasible          # 10.7 m/s at 4.2 m: 5.8 m to stop at g, 4.8 m left


def test_later_commands_carry_the_bound_with_what_was_sent() -> None:
    m = ThrustBraking(BOUNDARY, HOVER)
    f = BrakingFallback(latency_s=0.0)
    first = f.command(m, 0.0, 4.0, 0.0, 0.2)
    second = f.command(m, 0.0, 4.0, 0.0, 0.3)
    a = m.accel_mps2(first.value)
    assert second.bound.climb_mps == pytest.approx(first.bound.climb_mps + a * 0.1)
    assert second.bound.height_m == pytest.approx(first.bound.height_m + first.bound.climb_mps * 0.1
                                                  + 0.5 * a * 0.01)


def test_a_new_state_starts_a_new_episode() -> None:
    m = ThrustBraking(BOUNDARY, HOVER)
    f = BrakingFallback(latency_s=0.0)
    f.command(m, 2.0, 7.0, 0.0, 0.5)
    c = f.command(m, 3.0, 0.0, 0.6, 0.6)
    assert c.bound == Bound(3.0, 0.0) and c.value == HOVER and c.horizon_s == 0.0


def test_a_command_that_may_act_early_is_judged_as_if_it_did() -> None:
    """A2: a braking command followed by a higher one; the higher one may act up to latency early."""
    m = ThrustBraking(BOUNDARY, HOVER)
    f = BrakingFallback(latency_s=0.1)
    f.command(m, 5.0, 2.0, 0.0, 0.0)                      # the worst case climbs: brake
    later = f.command(m, 5.0, 2.0, 0.0, 0.5)
    assert later.bound.climb_mps <= 0.0 or later.value < HOVER


def reference_bound(model: ThrustBraking | ClimbRateBraking, bound: Bound, t_from: float, t_to: float,
                    sent: list[tuple[float, float | None]], latency_s: float) -> Bound:
    """A2 read literally: cut the time at every send and every send + latency; in each piece, the command
    that climbs most among those sent before it that were recent or still the last one sent before."""
    cuts = sorted({t for ts, _ in sent for t in (ts, ts + latency_s) if t_from < t < t_to} | {t_to})
    t = t_from
    for end in cuts:
        mid = 0.5 * (t + end)
        acting = [value for k, (ts, value) in enumerate(sent) if ts <= mid and (
            ts >= mid - latency_s or (sent[k + 1][0] if k + 1 < len(sent) else math.inf) > mid - latency_s)]
        worst = None if None in acting else max(acting)  # type: ignore[type-var]
        bound = model.advance(bound, worst, end - t)
        t = end
    return bound


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(gaps=st.lists(st.floats(0.0, 0.08), min_size=1, max_size=60),
       values=st.lists(st.floats(0.0, 1.0), min_size=60, max_size=60),
       latency=st.sampled_from([0.0, 0.01, 0.05, 0.2]), unknown_first=st.booleans(),
       climb_rate=st.booleans(), span=st.floats(0.0, 1.0))
def test_the_carried_bound_is_a2_read_literally(gaps: list[float], values: list[float], latency: float,
                                                 unknown_first: bool, climb_rate: bool, span: float) -> None:
    """The one-sweep bound equals A2 evaluated piece by piece, for bursts, repeats and long gaps."""
    model: ThrustBraking | ClimbRateBraking = (ClimbRateBraking(BOUNDARY, 2.5, 1.5, 2.0) if climb_rate
                                               else ThrustBraking(BOUNDARY, HOVER))
    scale = 2.5 if climb_rate else 1.0
    sent: list[tuple[float, float | None]] = [(-math.inf, None)] if unknown_first else []
    t = 0.0
    for gap, value in zip(gaps, values):
        sent.append((t, round(value * 4) / 4 * scale))      # quarters: equal commands side by side too
        t += gap
    start = sent[0][0] if not unknown_first else 0.0
    t_from, t_to = start, t + span
    got = carry_bound(model, Bound(2.0, 1.0), t_from, t_to, sent, latency)
    want = reference_bound(model, Bound(2.0, 1.0), t_from, t_to, sent, latency)
    assert got.height_m == pytest.approx(want.height_m, rel=1e-9, abs=1e-9)
    assert got.climb_mps == pytest.approx(want.climb_mps, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("kwargs", [dict(hover_thrust=0.0), dict(hover_thrust=math.nan), dict(thrust_min=0.6,
                                    thrust_max=0.5), dict(delta_mps2=-1.0), dict(boundary_height_m=math.inf)])
def test_inconsistent_thrust_models_are_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        ThrustBraking(**{"boundary_height_m": BOUNDARY, "hover_thrust": HOVER, **kwargs})


@pytest.mark.parametrize("args", [(math.nan, 0.0, 0.0, 1.0), (1.0, math.inf, 0.0, 1.0), (1.0, 0.0, math.nan, 1.0),
                                  (1.0, 0.0, 0.0, -math.inf), (1.0, 0.0, 2.0, 1.0)])
def test_non_finite_input_or_a_state_from_the_future_raises(args: tuple) -> None:
    with pytest.raises(ValueError):
        BrakingFallback().command(ThrustBraking(BOUNDARY, HOVER), *args)
    with pytest.raises(ValueError):
        BrakingFallback(latency_s=-0.1)


# ---------------------------------------------------------------------------------------------- closed loop

def fly_thrust(h0: float, v0: float, first_thrust: float, stale_s: float, latency_s: float, delay_s: float,
               cos_tilt: float, slack_mps2: float, duration_s: float = 3.0, period_s: float = 0.01,
               delta_mps2: float = 0.5, thrust_min: float = 0.0):
    """A vehicle inside the assumptions: it flies `first_thrust` (<= thrust_max) until the first command
    acts, then each command `delay_s` (<= latency) after it was returned, with an upward acceleration of
    g (T cos_tilt / T_hover - 1) + delta - slack (slack >= 0: drag, a heavier vehicle). The fallback is
    called every `period_s` from `stale_s` after the last state. Returns (peak height, commands with the
    real height at the time each bound is for, first command)."""
    m = ThrustBraking(BOUNDARY, HOVER, thrust_min=thrust_min, delta_mps2=delta_mps2)
    f = BrakingFallback(latency_s)
    dt = 0.0005
    h, v, t, thrust = h0, v0, 0.0, first_thrust
    pending: list[tuple[float, float]] = []
    checks: list[tuple[float, float]] = []           # (time the bound is for, bound height)
    heights: list[tuple[float, float]] = []
    next_call, first, peak = stale_s, None, h0
    while t < duration_s:
        if t >= next_call - 1e-9:
            c = f.command(m, h0, v0, 0.0, t)
            first = first or c
            pending.append((t + delay_s, c.value))
            checks.append((t + latency_s, c.bound.height_m))
            next_call += period_s
        while pending and pending[0][0] <= t + 1e-12:
            thrust = pending.pop(0)[1]
        a = G * (thrust * cos_tilt / HOVER - 1.0) + delta_mps2 - slack_mps2
        h, v, t = h + v * dt + 0.5 * a * dt * dt, v + a * dt, t + dt
        heights.append((t, h))
        peak = max(peak, h)
    return peak, checks, heights, first


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(h0=st.floats(0.0, 8.5), v0=st.floats(-3.0, 9.0), first=st.floats(0.3, 1.0), stale=st.floats(0.05, 0.3),
       latency=st.sampled_from([0.0, 0.02, 0.05]), delay_fraction=st.floats(0.0, 1.0),
       cos_tilt=st.floats(0.8, 1.0), slack=st.floats(0.0, 2.0))
def test_a_vehicle_inside_the_assumptions_stays_under_its_bound_and_under_the_boundary_when_feasible(
        h0, v0, first, stale, latency, delay_fraction, cos_tilt, slack) -> None:
    peak, checks, heights, first_cmd = fly_thrust(h0, v0, first, stale, latency, delay_fraction * latency,
                                                  cos_tilt, slack)
    real = dict((round(t, 4), h) for t, h in heights)
    for t, bound_h in checks:
        key = round(round(t / 0.0005) * 0.0005, 4)
        if key in real:
            assert real[key] <= bound_h + 1e-6
    if not first_cmd.infeasible:
        assert peak <= BOUNDARY + 1e-6


def test_a_seven_metre_per_second_climb_lost_at_two_metres_stops_below_the_boundary_and_does_not_fall() -> None:
    """The blackout case: full thrust until the fallback acts 0.2 s after the last state."""
    peak, _checks, heights, first_cmd = fly_thrust(2.0, 7.0, 1.0, 0.2, 0.05, 0.001, 1.0, 0.0, delta_mps2=0.0)
    speed_at_end = (heights[-1][1] - heights[-21][1]) / (heights[-1][0] - heights[-21][0])
    print(f"peak {peak:.2f} m, first command {first_cmd.value:.2f} (infeasible {first_cmd.infeasible}), "
          f"3 s later at {heights[-1][1]:.2f} m, {speed_at_end:.2f} m/s")
    assert peak <= BOUNDARY
    assert speed_at_end > -1.5 and heights[-1][1] > 5.0   # descends at the latency over-estimate, no fall


# ---------------------------------------------------------------------------------------------- climb rate

def test_climb_rate_bound_ramps_toward_the_demand_at_the_acceleration_limit() -> None:
    m = ClimbRateBraking(BOUNDARY, up_mps=2.5, down_mps=1.5, accel_mps2=1.0)
    b = m.advance(Bound(0.0, 0.0), None, 4.0)                 # unknown: toward 2.5 m/s, reached at 2.5 s
    assert b.climb_mps == pytest.approx(2.5) and b.height_m == pytest.approx(0.5 * 2.5 * 2.5 + 2.5 * 1.5)
    b = m.advance(Bound(0.0, 3.0), None, 1.0)                 # already faster than any demand: kept
    assert b == Bound(3.0, 3.0)
    b = m.advance(Bound(0.0, 2.0), 0.0, 1.0)                  # demand 0: decelerates at 1 m/s^2
    assert b.climb_mps == pytest.approx(1.0) and b.height_m == pytest.approx(1.5)


def test_climb_rate_command_holds_altitude_when_it_stops_in_time_else_the_fastest_descent() -> None:
    m = ClimbRateBraking(BOUNDARY, up_mps=2.5, down_mps=1.5, accel_mps2=1.0)
    assert m.command(Bound(5.0, 2.0)) == (0.0, False, pytest.approx(7.0))
    assert m.command(Bound(7.5, 2.0)) == (-1.5, True, pytest.approx(9.5))
    assert m.command(Bound(9.5, -0.5))[:2] == (-1.5, True)
    with pytest.raises(ValueError):
        ClimbRateBraking(BOUNDARY, up_mps=0.0, down_mps=1.5, accel_mps2=1.0)


def test_climb_rate_vehicle_following_the_commands_stays_under_the_boundary() -> None:
    """A vehicle whose climb rate follows each demand at exactly its limit (A5), climbing at 2.5 m/s
    toward the boundary when the state goes stale."""
    m = ClimbRateBraking(BOUNDARY, up_mps=2.5, down_mps=1.5, accel_mps2=1.0)
    f = BrakingFallback(0.05)
    dt, h, v, t, demand, peak = 0.001, 5.0, 2.5, 0.0, 2.5, 5.0
    first = None
    while t < 5.0:
        if t >= 0.2 and round(t * 1000) % 10 == 0:
            c = f.command(m, 5.0, 2.5, 0.0, t)
            first = first or c
            demand = c.value
        a = max(-1.0, min(1.0, (demand - v) / dt))
        h, v, t = h + v * dt + 0.5 * a * dt * dt, v + a * dt, round(t + dt, 6)
        peak = max(peak, h)
    assert first is not None and not first.infeasible and first.value == 0.0
    assert peak <= BOUNDARY and v == pytest.approx(0.0, abs=1e-9)


# ---------------------------------------------------------------------------------------------- the guard hook

def guard_with_state(z: float, vz: float, semantics: str = "thrust", mode: str = "brake"):
    """A ThrustGuard whose vehicle (PX4, OFFBOARD) reported height -z, vz (NED) at t = 0."""
    from test_gateway_guard import fresh_state, make_guard
    from gateway.guards.context import GuardSettings
    guard = make_guard(fresh_state(z=z, vz=vz, now=0.0))
    guard.model.semantics = semantics
    guard.ctx.settings = GuardSettings(fallback=mode)
    return guard


def judged(guard, thrust: float, now: float):
    from test_gateway_guard import sat_payload
    from gateway.guards.attitude import decode_attitude_target
    _payload, decision = guard.decide(decode_attitude_target(sat_payload(thrust, mask=7)), now)
    return decision


def test_the_guard_brakes_a_stale_fast_climb_and_flags_it_where_hover_would_keep_climbing() -> None:
    braking = judged(guard_with_state(-2.0, -7.0), 1.0, 0.25)
    hover = judged(guard_with_state(-2.0, -7.0, mode="hover"), 1.0, 0.25)
    assert braking.fallback and "stale" in braking.reason
    assert braking.filtered == 0.0 and braking.infeasible and braking.active
    assert hover.fallback and hover.filtered == pytest.approx(HOVER) and not hover.infeasible


def test_the_guard_at_rest_with_stale_state_sends_less_than_hover_and_never_more_than_the_nominal() -> None:
    guard = guard_with_state(-2.0, 0.0)
    d = judged(guard, 1.0, 0.3)
    assert 0.0 < d.filtered < HOVER and not d.infeasible
    assert judged(guard, 0.1, 0.31).filtered == pytest.approx(0.1)


def test_the_guard_fresh_state_is_filtered_not_braked() -> None:
    d = judged(guard_with_state(-2.0, -7.0), 1.0, 0.05)
    assert not d.fallback


def test_the_guard_under_climb_rate_semantics_sends_a_hold_or_descent_demand() -> None:
    slow = judged(guard_with_state(-5.0, -1.0, semantics="climb_rate"), 1.0, 0.25)
    fast = judged(guard_with_state(-7.0, -2.5, semantics="climb_rate"), 1.0, 0.25)
    assert slow.fallback and slow.filtered == pytest.approx(0.5) and not slow.infeasible
    assert fast.fallback and fast.filtered == 0.0 and fast.infeasible
    both = judged(guard_with_state(-5.0, -1.0, semantics="both"), 1.0, 0.25)
    assert both.filtered <= min(slow.filtered, judged(guard_with_state(-5.0, -1.0), 1.0, 0.25).filtered)


# ---------------------------------------------------------------------------------------------- the app

def test_the_app_by_default_brakes_a_stale_climb_and_asks_for_hold_once_the_worst_case_stopped() -> None:
    """PX4 brakes its own hold (AUTO.LOITER) at MPC_ACC_DOWN_MAX (3 m/s^2): asked during the climb it would
    take over from thrust_min (about g). So the hold request waits for the worst case to stop."""
    from test_gateway_app import decode, make, mavlink, sat, telemetry
    gw, router, clock = make()
    assert gw.config.gateway.fallback == "brake"
    telemetry(router, z=-3.0, vz=-6.0)

    def holds() -> list:
        return [m for m in map(decode, router.to_vehicle) if m.get_type() == "COMMAND_LONG"
                and m.command == mavlink.MAV_CMD_DO_SET_MODE]
    t_state = clock.t
    clock.t += 0.25
    sent = [decode(router.gcs_frame(sat(0.9))).thrust for _ in range(3)]
    assert sent == [0.0, 0.0, 0.0] and gw.counters.fallbacks == 3 and gw.counters.infeasible == 3
    assert holds() == []                                    # still stopping the worst-case climb
    while clock.t < t_state + 2.0 and not holds():
        clock.t += 0.01
        decode(router.gcs_frame(sat(0.9)))
    assert len(holds()) == 1 and (holds()[0].param2, holds()[0].param3) == (4, 3)     # AUTO.LOITER
    assert 1.0 < clock.t - t_state < 1.6        # 6 m/s + 0.3 s of full thrust, stopped at g: about 1.3 s
    hover, router_h, clock_h = make(fallback="hover")
    telemetry(router_h, z=-3.0, vz=-6.0)
    clock_h.t += 0.25
    assert decode(router_h.gcs_frame(sat(0.9))).thrust == pytest.approx(0.4)


def test_under_a_climb_rate_reading_the_hold_is_asked_for_at_once() -> None:
    """ArduPilot's BRAKE mode brakes at up to 7.5 m/s^2 (mode_brake.cpp BRAKE_MODE_DECEL_RATE), far harder
    than a GUIDED climb-rate demand (WPNAV_ACCEL_Z, 1 m/s^2)."""
    d = judged(guard_with_state(-7.0, -2.5, semantics="climb_rate"), 1.0, 0.25)
    assert d.fallback and not d.braking
    assert judged(guard_with_state(-2.0, -7.0), 1.0, 0.25).braking


def test_the_guard_brakes_for_the_measured_command_latency_when_it_is_the_slowest() -> None:
    """A2 must hold on the real link: a TIMESYNC-measured latency above the configured one widens the
    braking bound (lower thrust for the same stale climb)."""
    configured = guard_with_state(-4.0, -2.0)
    slow_link = guard_with_state(-4.0, -2.0)
    slow_link.model.age.observe_timesync(5.0, 0.0, 0.58)           # TIMESYNC: round trip 0.58 s, so the
    assert slow_link.model.command_latency_s() == pytest.approx(0.3)  # one-way bound + one filter period 0.3 s
    a, b = judged(configured, 1.0, 0.3), judged(slow_link, 1.0, 0.3)
    assert a.fallback and b.fallback and not a.infeasible
    assert b.filtered < a.filtered
