"""Telemetry blackout end to end: the vehicle keeps flying while its telemetry to the gateway is cut.

`sim-vehicle` talks to the gateway through a UDP relay (tools/bench_fallback.BlackoutRelay) that drops
every vehicle -> gateway datagram for the cut; the gateway's commands still reach the vehicle. A client
streams full thrust from the ground (PX4 flavour, OFFBOARD); the relay starts the cut on the vehicle's own
LOCAL_POSITION_NED once it climbs at 7 m/s or more above 3.5 m (the filter, on that frozen state, still
allows full thrust: the stale state is what the fallback must make up for). Judged by the simulator's
ground truth:

* default configuration (`fallback: brake`), cuts of 1 s and 3 s: the height stays <= 9.05 m. The gateway
  brakes (thrust_min until the worst-case climb has stopped) and only then asks for the hold mode (PX4's
  own hold brakes at MPC_ACC_DOWN_MAX, 3 m/s^2): not at all in the 1 s cut, about 1.3 s into the 3 s one,
  which is flown with the vehicle taking the hold and with the request lost (the relay takes the
  gateway's DO_SET_MODE out: the braking thrust alone holds);
* the old `fallback: hover` (hover thrust keeps the climb's speed), and `fallback: hold` with its hold
  request lost: above 9.05 m, so the test can fail;
* the gateway keeps its own streams: LOCAL_POSITION_NED stopped by a SET_MESSAGE_INTERVAL -1 sent straight to
  the vehicle (another link, past the gateway) is requested again and flows at 50 Hz within a second;
* the fallback latency after a cut (last telemetry datagram the gateway got -> first fallback command at
  the vehicle, tools/bench_fallback.py) over 3 trials is state_timeout - 30 ms .. + 100 ms (generous: a
  loaded 2-core machine; measured 188-209 ms over 20 trials).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pytest

from support import REPO_ROOT

from altguard_tools import bench_fallback  # noqa: E402
from altguard_tools import fly  # noqa: E402

pytestmark = pytest.mark.e2e

LIMIT_M = 9.05
CLIMB_MPS = 7.0
CUT_HEIGHT_M = 3.5
STATE_TIMEOUT_S = 0.2
SETTLE_S = 1.0              # flown after the cut: the filter is back on fresh state


def fly_blackout(tmp_path: Path, name: str, cut_s: float, gateway_args: tuple[str, ...] = (),
                 hold_lost: bool = False) -> dict:
    """One flight (see the module docstring); peak height (truth), where the cut started, the gateway's
    fallback decisions, the hold requests the relay took out (`hold_lost`) and whether the vehicle left
    OFFBOARD."""
    blocked = (bench_fallback.mavlink.MAV_CMD_DO_SET_MODE,) if hold_lost else ()
    with bench_fallback.relayed_flight(tmp_path, name, gateway_args, blocked_commands=blocked) as (stack, client):
        relay = stack.relay
        relay.cut_when(lambda height, climb: climb >= CLIMB_MPS and height >= CUT_HEIGHT_M, cut_s)
        bench_fallback.stream_until(client, 1.0, lambda: bool(relay.snapshot().cuts), 10.0, "a 7 m/s climb")
        cut = relay.snapshot().cuts[0]
        bench_fallback.stream_until(client, 1.0, lambda: time.monotonic() > cut.end_t + SETTLE_S,
                                    cut_s + SETTLE_S + 5.0, "the end of the cut")
        blocked_holds = relay.snapshot().blocked
        holds = [t - cut.start_t for t, command in relay.snapshot().own_commands
                 if command == bench_fallback.mavlink.MAV_CMD_DO_SET_MODE]
    truth = fly.read_truth(stack.truth_log)
    heights = [-z for z in truth["z"]]
    with open(stack.truth_log, newline="") as f:
        left_offboard = any(row["mode"] != "OFFBOARD" for row in csv.DictReader(f) if float(row["t"]) > 1.0
                            and -float(row["z"]) > 1.0)
    flight_log, = stack.gateway_log_dir.glob("gateway-flight-*.csv")
    with open(flight_log, newline="") as f:
        rows = list(csv.DictReader(f))
    result = {"peak": max(heights), "cut_height": cut.height_m, "cut_climb": cut.climb_mps,
              "fallbacks": sum(r["fallback"] == "1" for r in rows),
              "braked": sum(r["fallback"] == "1" and float(r["filtered"]) < 0.4 - 1e-6 for r in rows),
              "blocked_holds": blocked_holds, "left_offboard": left_offboard, "holds": holds}
    print(f"{name}: cut {cut_s:g} s at {cut.height_m:.2f} m climbing {cut.climb_mps:.2f} m/s -> peak "
          f"{result['peak']:.3f} m (truth); {result['fallbacks']} fallback decisions, {result['braked']} below "
          f"hover; hold requests {', '.join(f'{t:.2f}' for t in holds) or 'none'} s into the cut ({blocked_holds} "
          f"taken out); vehicle left OFFBOARD: {left_offboard}")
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
    config = tmp_path / f"{fallback}.yaml"
    config.write_text(f"safety:\n  profile: paper\ngateway:\n  fallback: {fallback}\n")   # the paper's filter:
    # the default profile's prediction and margins keep this climb lower, the fallback's effect is shown here
    r = fly_blackout(tmp_path, f"{fallback}-1s", 1.0, ("--config", str(config)), hold_lost=True)
    assert r["fallbacks"] > 0 and not r["left_offboard"]
    assert r["peak"] > LIMIT_M


def test_the_fallback_latency_after_a_telemetry_cut_is_state_timeout_plus_a_little(tmp_path: Path) -> None:
    latencies = bench_fallback.run_trials(3, 0.5, tmp_path)
    s = bench_fallback.summary(latencies)
    print(f"fallback latency over 3 trials: p50 {s['p50_ms']:.1f} ms, max {s['max_ms']:.1f} ms")
    assert s["missing"] == 0
    # the fallback within state_timeout + a little; the default profile's prediction (the telemetry's age
    # grows after the cut) already limits the thrust before it (about 30 ms after the last datagram)
    assert all(x <= STATE_TIMEOUT_S + 0.1 for x in latencies), latencies


def test_a_position_stream_stopped_past_the_gateway_is_requested_again_and_the_climb_stays_under(
        tmp_path: Path) -> None:
    """Another link of the vehicle (injected at the relay, past the gateway) stops LOCAL_POSITION_NED with
    SET_MESSAGE_INTERVAL -1 during a thrust-0.9 climb; the gateway notices the stream stopped, asks for it
    again and says so; the stream is back within 0.6 s and the truth stays under the boundary."""
    other_gcs = bench_fallback.mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    stop = other_gcs.command_long_encode(1, 1, bench_fallback.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         bench_fallback.LPN, -1, 0, 0, 0, 0, 0).pack(other_gcs)
    with bench_fallback.relayed_flight(tmp_path, "streams") as (stack, client):
        relay = stack.relay
        bench_fallback.stream_until(client, 0.9, lambda: relay.snapshot().height_m > 4.0, 10.0, "4 m")
        t_stop = time.monotonic()
        relay.inject_to_vehicle(stop)
        bench_fallback.stream_until(client, 0.9, lambda: time.monotonic() > t_stop + 4.0, 10.0, "4 s more")
        texts = list(client.statustexts)
    times = [t for t in relay.snapshot().position_times if t >= t_stop - 0.05]   # the last one before, too
    gaps = [b - a for a, b in zip(times, times[1:])]
    late = [t for t in times if t > t_stop + 3.0]
    rate = (len(late) - 1) / (late[-1] - late[0])
    peak = max(-z for z in fly.read_truth(stack.truth_log)["z"])
    print(f"LOCAL_POSITION_NED stopped past the gateway: longest gap {max(gaps) * 1000:.0f} ms, then {rate:.1f} Hz; "
          f"peak {peak:.3f} m (truth); notices {[t for t in texts if 'slow' in t]}")
    assert max(gaps) > 0.06                           # the stream did stop (3 periods) ...
    assert max(gaps) < 0.6 and rate > 45.0            # ... and the gateway had it back at 50 Hz
    assert any("slow telemetry" in t and "LOCAL_POSITION_NED" in t for t in texts)
    assert peak <= LIMIT_M
