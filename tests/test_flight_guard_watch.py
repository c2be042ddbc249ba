"""The flight guard's watch while nothing can fire (gateway.app `_plan_filter`, `FlightGuard.quiet_box`): the
filter timer is parked while every position in a box around the newest one is predicted to stop below the
boundary, and the LOCAL_POSITION_NED slot trips (`LatestFrame.trip`, `gateway.mavlink.router.trip_out`) on
a position outside it.

* `prediction`, the one stop-height formula of the look and of the box, is nondecreasing in height, in climb
  rate and (climbing) in the horizon: what the box's corner bound relies on (a new formula must keep it).
* Randomised states, clock evidence (TIMESYNC answered or not), home positions and latencies: no position
  inside a quiet box, at any tick while it is fresh, makes the look's stop height pass the boundary, so a
  tick the parked timer skips is one where the 100 Hz look would not have fired; the newest position is
  inside its box; a position outside it trips.
* In the lockstep world, a PX4 hovering in AUTO.LOITER (watched: it flies itself) wakes the filter timer a
  few times a second, not at 100 Hz; the same flight climbing into the boundary in an updraft is taken over
  at the same instant, with the same peak and the same guard events, as with the quiet box off (the look at
  every tick, as before).
"""

from __future__ import annotations

import dataclasses
import math
import os
import random

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.config import load_config  # noqa: E402
from gateway.guards.flight_guard import FlightGuard, prediction  # noqa: E402
from gateway.mavlink import frames, messages  # noqa: E402
from gateway.mavlink.router import trip_out  # noqa: E402
from gateway.safety.altitude_filter import AltitudeFilter  # noqa: E402
from gateway.vehicle.model import VehicleModel  # noqa: E402
from gateway.vehicle.state import VehicleState  # noqa: E402

CFG = load_config().safety
MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
PX4_LOITER = (4 << 16) | (3 << 24)


def frame(msg: mavlink.MAVLink_message) -> bytes:
    return bytes(msg.pack(MAV))


def observe(state: VehicleState, msg: mavlink.MAVLink_message, t: float) -> bytes:
    raw = frame(msg)
    state.observe(msg.get_msgId(), 1, 1, frames.frame_payload(raw), t)
    return raw


def position(boot_s: float, z: float, vz: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_local_position_ned_message(int(round(boot_s * 1000.0)), 0.0, 0.0, z, 0.0, 0.0, vz)


def test_the_stop_height_is_monotone_where_the_quiet_box_needs_it() -> None:
    """Without the vehicle's own planning bound, and with it unbraked (the box's form: it bounds the braked
    one, which is not monotone in h where the plan's braking curve binds)."""
    rng = random.Random(19)
    for _ in range(20000):
        h, v, horizon = rng.uniform(-5, 15), rng.uniform(-6, 6), rng.uniform(0.0, 2.0)
        own = rng.choice((0.0, rng.uniform(0.0, 10.0)))
        stop = prediction(CFG, h, v, horizon, own, braked=False)[2]
        assert stop >= prediction(CFG, h, v, horizon, own)[2]
        if own <= CFG.flight_guard_accel_mps2:
            assert stop == prediction(CFG, h, v, horizon)[2]
        dh, dv, dt, da = rng.uniform(0, 3), rng.uniform(0, 3), rng.uniform(0, 1), rng.uniform(0, 3)
        assert prediction(CFG, h + dh, v, horizon, own, braked=False)[2] >= stop
        assert prediction(CFG, h, v + dv, horizon, own, braked=False)[2] >= stop
        assert prediction(CFG, h, v, horizon, own + da, braked=False)[2] >= stop
        if v >= 0.0:
            assert prediction(CFG, h, v, horizon + dt, own, braked=False)[2] >= stop


def make_guard(rng: random.Random) -> tuple[FlightGuard, VehicleState, VehicleModel, float]:
    state = VehicleState(state_timeout=rng.choice((0.1, 0.2, 0.5)))
    model = VehicleModel("thrust", 0.5)
    model.filter_period_s = 0.01
    guard = FlightGuard(AltitudeFilter(CFG, 0.5), state, model, None, None, lambda *a: None,  # type: ignore[arg-type]
                        lambda *a: None, lambda e: None, lambda: False, lambda: 0.01)
    t = 100.0
    observe(state, mavlink.MAVLink_heartbeat_message(2, 12, 0x81 | 0x08, PX4_LOITER, 4, 3), t)
    model.appeared(messages.MAV_AUTOPILOT_PX4)
    accel_up = rng.choice((None, 1.0, 4.0, 8.0))          # MPC_ACC_UP_MAX: the vehicle's own planning bound
    if accel_up is not None:
        model.on_param_value("MPC_ACC_UP_MAX", accel_up)
    if rng.random() < 0.7:
        observe(state, mavlink.MAVLink_home_position_message(0, 0, 0, 0.0, 0.0, rng.uniform(-3, 3), [1, 0, 0, 0],
                                                             0.0, 0.0, 0.0), t)
    return guard, state, model, t


def test_no_position_inside_a_quiet_box_makes_the_look_fire_while_it_is_fresh() -> None:
    rng = random.Random(1919)
    quiet = fired_outside = 0
    boundary = -CFG.z_boundary_ned
    for trial in range(1500):
        guard, state, model, t = make_guard(rng)
        offset = rng.uniform(-50.0, 50.0)                 # gateway clock - vehicle clock
        base_lat = rng.uniform(0.0, 0.15)
        for i in range(rng.randint(1, 30)):               # clock evidence: stamped samples
            stamp = t - offset - 1.0 + i * 0.02
            model.age.observe_sample(stamp, stamp + offset + base_lat + rng.uniform(0, 0.05))
        if rng.random() < 0.5:                            # TIMESYNC answered
            ts1 = t - 0.5
            rtt = rng.uniform(0.001, 0.2)
            model.age.observe_timesync(ts1 + rtt / 2 - offset, ts1, ts1 + rtt)
        home = state.home_z or 0.0
        h0 = rng.uniform(-1.0, boundary + 0.5)
        v0 = rng.uniform(-4.0, 4.0)
        a0 = t + rng.uniform(0.0, 0.05)
        s0 = a0 - offset - base_lat - rng.uniform(0, 0.05)
        raw0 = observe(state, position(s0, home - h0, -v0), a0)
        s0 = state.position_boot_s                        # as the frame carries it (ms)
        model.age.observe_sample(s0, a0)                  # the tick's update samples the newest position
        observe(state, mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), a0)
        box = guard.quiet_box()
        if box is None:
            continue
        quiet += 1
        z_min, vz_min, lag_min, lag_max = box
        assert not trip_out(box, raw0, a0)                # the newest position is inside its box
        st = state.state_timeout
        a1 = a0
        for _ in range(10):                               # positions inside it, looked at while fresh
            a1 += rng.uniform(0.0, 0.3)                   # (arrivals in time order: the vehicle's clock going
            lag = rng.uniform(lag_min, lag_max)           # back by more than a second, a reboot, leaves the box)
            z = z_min + rng.choice((0.0, rng.uniform(0.0, 10.0)))
            vz = vz_min + rng.choice((0.0, rng.uniform(0.0, 8.0)))
            raw = observe(state, position(a1 - lag, z, vz), a1)
            if trip_out(box, raw, a1):                    # the time stamp's ms rounding left the box: trips
                continue
            model.age.observe_sample(state.position_boot_s, a1)
            for tick in (a1, a1 + rng.uniform(0.0, st), math.nextafter(a1 + st, a1)):
                h, v = -(state.position.z - home), -state.position.vz
                stop = guard.predict(tick, h, v)[2]
                assert stop <= boundary, (trial, box, h, v, tick - a1)
        # outside the box: it trips (higher, climbing faster, older or faster than any frame seen)
        for out in (position(s0, z_min - 0.01, vz_min), position(s0, z_min, vz_min - 0.01),
                    position(a0 - lag_max - 0.01, z_min, vz_min), position(s0, math.nan, vz_min)):
            assert trip_out(box, frame(out), a0)
            fired_outside += 1
    assert quiet > 250 and fired_outside                     # the draws reach both sides


def test_the_quiet_box_needs_the_newest_position_as_clock_evidence() -> None:
    rng = random.Random(7)
    guard, state, model, t = make_guard(rng)
    observe(state, position(10.0, -2.0, 0.0), t)
    assert guard.quiet_box() is None                      # no clock evidence: age unknown
    model.age.observe_sample(9.0, t - 0.5)                # an older, faster sample only
    assert guard.quiet_box() is None
    model.age.observe_sample(state.position_boot_s, t)
    assert guard.quiet_box() is not None
    guard.engaged = True
    assert guard.quiet_box() is None


# ---------------------------------------------------------------------------------------------------- lockstep

def _sim(updraft: float, mass_factor: float = 1.18):
    from altguard_tools.campaign import SIM_CONFIG
    from sim_vehicle.world import WorldConfig
    params = SIM_CONFIG.params.replace(mass_kg=SIM_CONFIG.params.mass_kg * mass_factor)
    return dataclasses.replace(SIM_CONFIG, params=params, world=WorldConfig(updraft_mps=updraft))


def _fly(updraft: float, quiet: bool, monkeypatch: pytest.MonkeyPatch):
    """PX4 at 5 m in AUTO.LOITER for 5 s, then DO_CHANGE_ALTITUDE to 20 m (clamped) in an updraft for 8 s:
    (filter ticks while hovering, the peak, the guard events)."""
    from gateway_world import config

    from altguard_tools.campaign import HOME, place_vehicle
    from altguard_tools.lockstep import World
    if not quiet:
        monkeypatch.setattr(FlightGuard, "quiet_box", lambda self: None)
    events = []
    with World(gateway=config(""), sim=_sim(updraft)) as w:
        app = w.app
        report = app.flight_guard.report
        app.flight_guard.report = lambda e: (events.append(repr(e)), report(e))
        ticks = [0]
        timer = app._filter_timer
        fn = timer.fn

        def counted() -> None:
            ticks[0] += 1
            fn()
        timer.fn = counted
        place_vehicle(w.vehicle.ap, 5.0, False)
        c = w.client()
        c.wait_for_vehicle(5.0)
        c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        c.hold_for(1.0)
        n0 = ticks[0]
        c.hold_for(5.0)
        hover_ticks = ticks[0] - n0
        c.command(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, HOME[2] + 20.0, 0)
        c.hold_for(8.0)
        monkeypatch.undo()
        return hover_ticks, w.peak_m, events


@pytest.mark.world
@pytest.mark.parametrize("updraft", [3.0, 1.5])     # taken over / its own control stops it
def test_an_idle_watch_does_not_wake_at_100_hz_and_takes_over_at_the_same_tick(
        updraft: float, monkeypatch: pytest.MonkeyPatch) -> None:
    hover_quiet, peak_quiet, events_quiet = _fly(updraft, True, monkeypatch)
    hover_every, peak_every, events_every = _fly(updraft, False, monkeypatch)
    print(f"updraft {updraft}: hover 5 s, filter ticks {hover_quiet} (quiet box) / {hover_every} (every tick); "
          f"peak {peak_quiet:.4f} m; events {events_quiet}")
    assert hover_every >= 450                             # 100 Hz
    assert hover_quiet <= 50                              # TIMESYNC answers and a position leaving its box
    assert any("takeover" in e for e in events_quiet) == (updraft > 2.0)
    assert events_quiet == events_every
    assert peak_quiet == peak_every
