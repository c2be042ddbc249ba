"""Telemetry blackout in the lockstep world (altguard_tools.lockstep.World): the vehicle keeps flying while
its telemetry to the gateway is cut.

A relay between the vehicle and the gateway (`Relay`: tools/bench_fallback.BlackoutRelay's logic on the
world's taps, `World.tap`) drops every vehicle -> gateway datagram for the cut; the gateway's commands still
reach the vehicle. A client streams full thrust from the ground (PX4 flavour, OFFBOARD); the relay starts
the cut on the vehicle's own LOCAL_POSITION_NED once it climbs at 7 m/s or more above 3.5 m (the filter,
on that frozen state, still allows full thrust: the stale state is what the fallback must make up for).
Judged by the simulator's ground truth:

* default configuration (`fallback: brake`), cuts of 1 s and 3 s: the height stays <= 9.05 m. The gateway
  brakes (thrust_min until the worst-case climb has stopped) and only then asks for the hold mode (PX4's
  own hold brakes at MPC_ACC_DOWN_MAX, 3 m/s^2): not at all in the 1 s cut, about 1.3 s into the 3 s one,
  which is flown with the vehicle taking the hold and with the request lost (the relay takes the
  gateway's DO_SET_MODE out: the braking thrust alone holds);
* the old `fallback: hover` (hover thrust keeps the climb's speed), and `fallback: hold` with its hold
  request lost: above 9.05 m, so the test can fail;
* the gateway keeps its own streams: LOCAL_POSITION_NED stopped by a SET_MESSAGE_INTERVAL -1 sent straight to
  the vehicle (another link, past the gateway: `World.inject_to_vehicle`) is requested again and flows at
  50 Hz within a second;
* the fallback latency after a cut (last telemetry datagram the gateway got -> first fallback command at
  the relay, as tools/bench_fallback.py measures it) over 3 trials is state_timeout - 30 ms .. + 100 ms (in
  virtual time: state_timeout plus up to a re-emission period and a physics step).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import pytest
from gateway_world import config, flight_rows, take_off_offboard, thrust_stream, truth

from altguard_tools.bench_fallback import (LPN, RECOVER_S, Cut, RelayLogic, fallback_latency,
                                          summary)
from altguard_tools.client import Client, mavlink
from altguard_tools.lockstep import World

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05
CLIMB_MPS = 7.0
CUT_HEIGHT_M = 3.5
STATE_TIMEOUT_S = 0.2
SETTLE_S = 1.0              # flown after the cut: the filter is back on fresh state


class Relay:
    """tools/bench_fallback.BlackoutRelay in the world: its decisions (`RelayLogic`) on the world's taps
    (`World.tap`) and the world's clock."""

    def __init__(self, world: World, blocked_commands: Sequence[int] = ()) -> None:
        self.world = world
        self.logic = RelayLogic(blocked_commands)
        self.record = self.logic.record
        world.tap(downlink=lambda data: self.logic.from_vehicle(data, world.clock.now),
                  uplink=lambda data: self.logic.from_gateway(data, world.clock.now))

    def cut(self, duration_s: float) -> Cut:
        return self.logic.cut(self.world.clock.now, duration_s)

    def cut_when(self, predicate: Callable[[float, float], bool], duration_s: float) -> None:
        self.logic.cut_when(predicate, duration_s)


def relayed_world(tmp_path: Path, name: str, gateway_yaml: str = "", blocked_commands: Sequence[int] = ()
                  ) -> tuple[World, Relay, Client]:
    """bench_fallback.relayed_flight in the world: the gateway (`--no-tlog`), the relay, a client that took off
    in OFFBOARD (tools/fly.py's take-off)."""
    w = World(gateway=config(gateway_yaml), log_dir=tmp_path / f"{name}-gateway", tlog=False,
              truth_path=tmp_path / f"{name}-truth.csv")
    relay = Relay(w, blocked_commands)
    c = w.client()
    take_off_offboard(c)
    return w, relay, c


PAPER_FILTER = "safety:\n  profile: paper\n"


def stream_until(w: World, c: Client, thrust: float, done: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Level SET_ATTITUDE_TARGET with `thrust` at 50 Hz until `done()`."""
    c.wait(done, timeout_s, what, thrust_stream(c, thrust))


def fly_blackout(tmp_path: Path, name: str, cut_s: float, gateway_yaml: str = "", hold_lost: bool = False) -> dict:
    """One flight (see the module docstring); peak height (truth), where the cut started, the gateway's
    fallback decisions, the hold requests the relay took out (`hold_lost`) and whether the vehicle left
    OFFBOARD."""
    blocked = (mavlink.MAV_CMD_DO_SET_MODE,) if hold_lost else ()
    # the paper's filter: the default profile's prediction and margins never let the climb reach 7 m/s near
    # the ceiling; the fallbacks' effect on such a climb is what these flights show
    w, relay, c = relayed_world(tmp_path, name, PAPER_FILTER + gateway_yaml, blocked)
    with w:
        relay.cut_when(lambda height, climb: climb >= CLIMB_MPS and height >= CUT_HEIGHT_M, cut_s)
        stream_until(w, c, 1.0, lambda: bool(relay.record.cuts), 10.0, "a 7 m/s climb")
        cut = relay.record.cuts[0]
        stream_until(w, c, 1.0, lambda: w.clock.now > cut.end_t + SETTLE_S, cut_s + SETTLE_S + 5.0,
                     "the end of the cut")
        holds = [t - cut.start_t for t, command in relay.record.own_commands if command == mavlink.MAV_CMD_DO_SET_MODE]
        peak = w.peak_m
    cols = truth(tmp_path / f"{name}-truth.csv")
    left_offboard = any(mode != "OFFBOARD" for t, h, mode in zip(cols["t"], cols["height"], cols["mode"])
                        if t > 1.0 and h > 1.0)
    rows = flight_rows(tmp_path / f"{name}-gateway")
    result = {"peak": peak, "cut_height": cut.height_m, "cut_climb": cut.climb_mps,
              "fallbacks": sum(r["fallback"] == "1" for r in rows),
              "braked": sum(r["fallback"] == "1" and float(r["filtered"]) < 0.4 - 1e-6 for r in rows),
              "blocked_holds": relay.record.blocked, "left_offboard": left_offboard, "holds": holds}
    print(f"{name}: cut {cut_s:g} s at {cut.height_m:.2f} m climbing {cut.climb_mps:.2f} m/s -> peak "
          f"{result['peak']:.3f} m (truth); {result['fallbacks']} fallback decisions, {result['braked']} below "
          f"hover; hold requests {', '.join(f'{t:.2f}' for t in holds) or 'none'} s into the cut "
          f"({relay.record.blocked} taken out); vehicle left OFFBOARD: {left_offboard}")
    return result


@pytest.mark.parametrize("cut_s, hold_lost", [(1.0, False), (3.0, False), (3.0, True)],
                         ids=["1s", "3s-hold-taken", "3s-hold-lost"])
def test_a_telemetry_blackout_during_a_7mps_climb_holds_the_ceiling_with_the_default_fallback(
        tmp_path: Path, cut_s: float, hold_lost: bool) -> None:
    r = fly_blackout(tmp_path, f"brake-{cut_s:g}s", cut_s, hold_lost=hold_lost)
    assert r["cut_climb"] >= CLIMB_MPS and CUT_HEIGHT_M <= r["cut_height"] < CUT_HEIGHT_M + 0.5
    assert r["fallbacks"] > 0 and r["braked"] > 0
    if cut_s < 1.2:                                   # telemetry back before the worst case stopped
        assert r["holds"] == [] and not r["left_offboard"]
    else:                                             # asked once the worst-case climb stopped
        assert r["holds"] and 1.0 < r["holds"][0] < 2.0
        assert r["left_offboard"] is not hold_lost and (r["blocked_holds"] > 0) is hold_lost
    assert r["peak"] <= LIMIT_M


@pytest.mark.parametrize("fallback", ["hover", "hold"])
def test_fallbacks_that_keep_hover_thrust_let_the_stale_climb_through_the_boundary(tmp_path: Path,
                                                                                  fallback: str) -> None:
    """`hover` asks for no hold mode; `hold` does, and its request is lost here."""
    r = fly_blackout(tmp_path, f"{fallback}-1s", 1.0, f"gateway:\n  fallback: {fallback}\n", hold_lost=True)
    assert r["fallbacks"] > 0 and not r["left_offboard"]
    assert r["peak"] > LIMIT_M


def ensure_offboard(c: Client, thrust: float, timeout_s: float = 10.0) -> None:
    """Back to OFFBOARD (DO_SET_MODE, resent every second) while streaming `thrust`."""
    if (c.mode() >> 16) & 0xFF != 6:
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1.0, 6.0, timeout=timeout_s,
                         tick=thrust_stream(c, thrust)) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: (c.mode() >> 16) & 0xFF == 6, timeout_s, "OFFBOARD", thrust_stream(c, thrust))


def test_the_fallback_latency_after_a_telemetry_cut_is_state_timeout_plus_a_little(tmp_path: Path) -> None:
    """tools/bench_fallback.run_trials(3, 0.5) in the world."""
    latencies: list[float] = []
    w, relay, c = relayed_world(tmp_path, "bench-fallback")
    with w:
        for _ in range(3):
            ensure_offboard(c, 1.0)
            stream_until(w, c, 1.0, lambda: relay.record.height_m > 8.5 and abs(relay.record.climb_mps) < 0.3,
                         30.0, "the vehicle settled at the boundary")
            cut = relay.cut(0.5)
            stream_until(w, c, 1.0, lambda: w.clock.now > cut.end_t + RECOVER_S, 0.5 + RECOVER_S + 5.0,
                         "the end of the cut")
            latencies.append(fallback_latency(relay.record, cut))
    s = summary(latencies)
    print(f"fallback latency over 3 trials: p50 {s['p50_ms']:.1f} ms, max {s['max_ms']:.1f} ms")
    assert s["missing"] == 0
    # the fallback within state_timeout + a little; the default profile's prediction (the telemetry's age grows
    # after the cut) already limits the thrust before it (about 30 ms after the last datagram)
    assert all(x <= STATE_TIMEOUT_S + 0.1 for x in latencies), latencies


def test_a_position_stream_stopped_past_the_gateway_is_requested_again_and_the_climb_stays_under(
        tmp_path: Path) -> None:
    """Another link of the vehicle (past the gateway) stops LOCAL_POSITION_NED with SET_MESSAGE_INTERVAL -1
    during a thrust-0.9 climb; the gateway notices the stream stopped, asks for it again and says so; the
    stream is back within 0.6 s and the truth stays under the boundary."""
    other_gcs = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    stop = other_gcs.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         LPN, -1, 0, 0, 0, 0, 0).pack(other_gcs)
    w, relay, c = relayed_world(tmp_path, "streams")
    with w:
        stream_until(w, c, 0.9, lambda: relay.record.height_m > 4.0, 10.0, "4 m")
        t_stop = w.clock.now
        w.inject_to_vehicle(stop)
        stream_until(w, c, 0.9, lambda: w.clock.now > t_stop + 4.0, 10.0, "4 s more")
        texts = c.texts_since(0.0)
        peak = w.peak_m
    times = [t for t in relay.record.position_times if t >= t_stop - 0.05]   # the last one before, too
    gaps = [b - a for a, b in zip(times, times[1:])]
    late = [t for t in times if t > t_stop + 3.0]
    rate = (len(late) - 1) / (late[-1] - late[0])
    print(f"LOCAL_POSITION_NED stopped past the gateway: longest gap {max(gaps) * 1000:.0f} ms, then {rate:.1f} Hz; "
          f"peak {peak:.3f} m (truth); notices {[t for t in texts if 'slow' in t]}")
    assert max(gaps) > 0.06                           # the stream did stop (3 periods) ...
    assert max(gaps) < 0.6 and rate > 45.0            # ... and the gateway had it back at 50 Hz
    assert any("slow telemetry" in t and "LOCAL_POSITION_NED" in t for t in texts)
    assert peak <= LIMIT_M
