"""Benchmark the altitude filter: decisions per second and p50/p99 latency per decision.

Cases
* closed form: `AltitudeFilter.filter` with the ceiling and the thrust limits (the paper's setting;
  the filter picks the exact closed form, on its fused float path), and the same decision through the
  general path (barrier, row and QP objects) for comparison.
* osqp: the same with a floor as well, so the filter solves the QP (ceiling + floor + limits) in OSQP.
* the shipped profile (latency prediction with a prior command, braking-aware, robust margin), as the attitude
  guard calls `filter` for every judged thrust; the `compiled` rows run gateway/safety/_ckernel.c's
  `ThrustKernel`, the `Python` rows `filter_python` (the reference).
* the QP kernels alone (`solve_closed_form`, `OsqpBoundsQP.solve`), and OSQP through the public
  Python wrapper (`OSQP.update` / `OSQP.solve`) for comparison.
* the braking fallback (`BrakingFallback.command`): what replaces each command while the state is stale,
  over a 1 s stale episode of a 2 m/s climb, commands at 100, 1000 and 2000 Hz (a client's rate or a
  flood), with the default 50 ms link allowance and a 200 ms one (its work grows with the commands
  inside the allowance).
* the command window (`CommandWindow.prior`, the latency-aware prediction's prior commands) with commands
  at 1 kHz, compiled (gateway/safety/_ckernel.c) and in Python, over the horizons the gateway judges with:
  80 ms (TIMESYNC answered) and 280 ms (a vehicle that answers none: state_timeout added to the age).
* one judgement of SET_ATTITUDE_TARGET in the shipped gateway (`judge` rows; `--judge N` commands, 0: none):
  the lockstep world's gateway (`altguard_tools.lockstep.World`, default configuration) with a fake PX4
  vehicle hovering at 5 m in OFFBOARD (ATTITUDE + LOCAL_POSITION_NED at 100 Hz, answering TIMESYNC or
  not), commands at 1 kHz of virtual time; timed from the frame's bytes into the router's hooks to the bytes
  out (`Router._run_hooks`: decode, the guard ladder, the filter, the report, the repack): p50 and p99 of
  the wall time, and the median of the CPU time per judgement (`cpu_us`, time.process_time).

States come in two sequences: "flight" (consecutive 2 ms steps of a vertical flight that climbs into
the ceiling and the floor in turn: what warm starts see in service) and "random" (independent random
states, the worst case for warm starts). Each case runs `--repeats` times; the table shows the median
over repeats of p50, p99 and decisions/s (timed without per-call timers).

Usage: python tools/bench_filter.py [--n 20000] [--repeats 5] [--judge 3000] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gateway.safety import barriers  # noqa: E402
from gateway.config import load_config  # noqa: E402
from gateway.safety.altitude_filter import FILTER_IMPL, AltitudeFilter, VerticalState, _row_bounds  # noqa: E402
from gateway.safety.braking import BrakingFallback, ThrustBraking  # noqa: E402
from gateway.safety.prediction import PRIOR_IMPL, CommandWindow  # noqa: E402
from gateway.safety.config import SafetyConfig  # noqa: E402
from gateway.safety.qp import OsqpBoundsQP, solve_closed_form  # noqa: E402

HOVER = 0.4
from gateway.safety.barriers import GRAVITY_MPS2 as G  # noqa: E402
CEILING_ONLY = SafetyConfig(thrust_min=0.05, thrust_max=0.95)
SHIPPED = load_config(None).safety      # the default profile: latency prediction, braking, robust margin
_KERNEL_TAG = ", compiled" if FILTER_IMPL == "compiled" else ""
WITH_FLOOR = CEILING_ONLY.replace(floor_height_m=2.0)


def flight_states(n: int, seed: int = 1) -> list[tuple[VerticalState, float]]:
    """(state, nominal thrust) along a vertical flight filtered by the ceiling+floor filter: nominal
    thrust alternates between climbing and sinking hard every 3 s, with noise."""
    rng = np.random.default_rng(seed)
    f = AltitudeFilter(WITH_FLOOR, HOVER)
    z, vz, dt = -5.0, 0.0, 0.002
    out = []
    for k in range(n):
        base = 0.9 if (k * dt) % 6.0 < 3.0 else 0.05
        nominal = float(np.clip(base + rng.normal(0.0, 0.05), 0.0, 1.0))
        state = VerticalState(z, vz, float(rng.normal(0.0, 0.05)), float(rng.normal(0.0, 0.05)))
        out.append((state, nominal))
        thrust = f.filter(state, nominal).value
        accel = G * (1.0 - thrust / HOVER)
        z += vz * dt + 0.5 * accel * dt * dt
        vz += accel * dt
    return out


def random_states(n: int, seed: int = 2) -> list[tuple[VerticalState, float]]:
    """Independent states: height -1..13 m, vz +-8 m/s, roll/pitch +-0.5 rad, nominal 0..1."""
    rng = np.random.default_rng(seed)
    return [(VerticalState(float(-h), float(v), float(r), float(p)), float(t))
            for h, v, r, p, t in zip(rng.uniform(-1, 13, n), rng.uniform(-8, 8, n), rng.uniform(-0.5, 0.5, n),
                                     rng.uniform(-0.5, 0.5, n), rng.uniform(0, 1, n))]


def _with_priors(items: list[tuple[VerticalState, float]]) -> list[tuple]:
    """(state, nominal, state age, prior) as the attitude guard judges them: telemetry 20-40 ms old, the
    prior of thrust commands sent every 10 ms around the nominal."""
    rng = np.random.default_rng(4)
    out = []
    for state, nominal in items:
        w = CommandWindow(compiled=False)
        for k in range(12):
            w.record(k * 0.01, float(np.clip(nominal + rng.normal(0.0, 0.05), 0.0, 1.0)))
        age = float(rng.uniform(0.02, 0.04))
        out.append((state, nominal, age, w.prior(0.11, age, 0.06)))
    return out


def _measure(call: Callable[..., object], items: list[tuple], repeats: int) -> dict[str, float]:
    """Latency of call(*item) per item (p50, p99) and decisions/s of a tight loop; medians over repeats."""
    p50s, p99s, rates = [], [], []
    for _ in range(repeats):
        lat = np.empty(len(items))
        perf = time.perf_counter
        for i, item in enumerate(items):
            t0 = perf()
            call(*item)
            lat[i] = perf() - t0
        t0 = perf()
        for item in items:
            call(*item)
        rates.append(len(items) / (perf() - t0))
        p50s.append(float(np.percentile(lat, 50)) * 1e6)
        p99s.append(float(np.percentile(lat, 99)) * 1e6)
    return {"p50_us": statistics.median(p50s), "p99_us": statistics.median(p99s),
            "decisions_per_s": statistics.median(rates)}


def _kernel_inputs(items: list[tuple[VerticalState, float]], config: SafetyConfig) -> list[tuple[float, float, float]]:
    """(nominal, lower, upper): the bounds the filter hands its QP for each state (as in `_decide`)."""
    f = AltitudeFilter(config, HOVER)
    return [(nominal, *_bounds(f, state)) for state, nominal in items]


def _bounds(f: AltitudeFilter, state: VerticalState) -> tuple[float, float]:
    c = f.config
    model = barriers.thrust_model(state.roll_rad, state.pitch_rad, HOVER)
    lower, upper = -math.inf, math.inf
    sides = [(barriers.CEILING, c.z_ceiling_ned, c.margin_m)]
    if c.z_floor_ned is not None:
        sides.append((barriers.FLOOR, c.z_floor_ned, c.floor_margin_m))
    for side, z_obs, margin in sides:
        terms = barriers.evaluate(c.barrier, side, z_obs, margin, state.z_m, state.vz_mps, model)
        lo, up, *_ = _row_bounds(terms, f._gains, c.thrust_min, c.thrust_max)
        lower, upper = max(lower, lo), min(upper, up)
    span = 10.0 * (c.thrust_max - c.thrust_min) + 1.0
    clip = lambda v: min(max(v, c.thrust_min - span), c.thrust_max + span)  # noqa: E731
    return clip(lower), clip(upper)


def run(n: int, repeats: int) -> list[dict]:
    rows = []
    for seq_name, items in (("flight", flight_states(n)), ("random", random_states(n))):
        closed = AltitudeFilter(CEILING_ONLY, HOVER)
        osqp_filter = AltitudeFilter(WITH_FLOOR, HOVER)
        assert closed.filter(*items[0]).solver == "closed_form"
        assert osqp_filter.filter(*items[0]).solver == "osqp"
        rows.append({"case": f"filter(): closed form (ceiling + limits){_KERNEL_TAG}", "states": seq_name,
                     **_measure(closed.filter, items, repeats)})
        if closed._kernel is not None:
            rows.append({"case": "filter(): closed form, Python (filter_python)", "states": seq_name,
                         **_measure(closed.filter_python, items, repeats)})
        shipped = AltitudeFilter(SHIPPED, HOVER)
        judged = _with_priors(items)
        rows.append({"case": f"filter(): shipped profile, with prior{_KERNEL_TAG}", "states": seq_name,
                     **_measure(shipped.filter, judged, repeats)})
        if shipped._kernel is not None:
            rows.append({"case": "filter(): shipped profile, with prior, Python", "states": seq_name,
                         **_measure(shipped.filter_python, judged, repeats)})
        rows.append({"case": "filter(): closed form, general path", "states": seq_name,
                     **_measure(closed._filter_general, items, repeats)})
        rows.append({"case": "filter(): OSQP (ceiling + floor + limits)", "states": seq_name,
                     **_measure(osqp_filter.filter, items, repeats)})
        kernel = _kernel_inputs(items, WITH_FLOOR)
        lo, hi = WITH_FLOOR.thrust_min, WITH_FLOOR.thrust_max
        rows.append({"case": "kernel: solve_closed_form", "states": seq_name,
                     **_measure(lambda nom, low, up: solve_closed_form(nom, low, up, lo, hi), kernel, repeats)})
        qp = OsqpBoundsQP(lo, hi)
        rows.append({"case": "kernel: OsqpBoundsQP.solve", "states": seq_name,
                     **_measure(qp.solve, kernel, repeats)})
        public = OsqpBoundsQP(lo, hi)
        public.prepare()                                 # set up now: OSQP is imported lazily
        public._fast._ext = public._robust._ext = None  # force the public wrapper's update()/solve()
        rows.append({"case": "kernel: OSQP via the public update()/solve()", "states": seq_name,
                     **_measure(public.solve, kernel, repeats)})
    rows.extend(braking_rows(repeats))
    rows.extend(window_rows(repeats))
    return rows


def window_rows(repeats: int) -> list[dict]:
    """`CommandWindow.prior` with 2 s of commands at 1 kHz (thrust 0.5 with noise), judged 1 ms apart."""
    rows = []
    rng = np.random.default_rng(3)
    sent = [(1000.0 + k * 0.001, float(np.clip(0.5 + rng.normal(0.0, 0.05), 0.0, 1.0))) for k in range(2000)]
    for age in (0.02, 0.22):
        for compiled in ((True, False) if PRIOR_IMPL == "compiled" else (False,)):
            w = CommandWindow(compiled=compiled)
            for t, v in sent:
                w.record(t, v)
            items = [(1002.0 - k * 0.001, age, 0.06) for k in range(500)]
            rows.append({"case": f"window: prior, {'compiled' if compiled else 'Python'}, horizon "
                                 f"{(age + 0.06) * 1e3:.0f} ms", "states": "1 kHz",
                         **_measure(w.prior, items, repeats)})
    return rows


def judge_rows(n: int) -> list[dict]:
    """One judgement of SET_ATTITUDE_TARGET in the shipped gateway (module docstring), TIMESYNC answered and not."""
    from altguard_tools import bench_router as br
    from altguard_tools.lockstep import World
    from gateway.config import load_config

    rows = []
    for timesync in (True, False):
        with World(gateway=load_config(None), fake_vehicle=True, tlog=False) as w:
            vehicle, gcs = w.endpoint(w.vehicle_address(), 1, 1), w.endpoint(w.gcs_address(), 255, 190)
            mode = br.FakeVehicleMode()
            clock = [10_000, 0]                              # the vehicle's boot clock (ms), telemetry sent

            def step(k: int) -> None:
                if k % 10 == 0:                              # 100 Hz telemetry, 1 Hz heartbeats
                    if k % 1000 == 0:
                        vehicle.send_raw(mode.heartbeat())
                        gcs.send_raw(br.gcs_heartbeat())
                    vehicle.send_raw(br.telemetry(clock[0], clock[1]))
                    mode.sent(clock[0])
                    clock[0] += 10
                    clock[1] += 1
                w.step()
                frames = vehicle.frames()
                for _, d in frames[step.seen:]:
                    if timesync and len(d) > 9 and d[7] == br.MSG_TIMESYNC:
                        answer = mode.handle(d)
                        if answer is not None:
                            vehicle.send_raw(answer)
                step.seen = len(frames)
            step.seen = 0
            for k in range(3000):                            # 3 s: linked, state fresh, clock tracked
                step(k)
            router, link = w.router, w.links[1]
            hooks = router._hooks_down[br.MSG_SET_ATTITUDE_TARGET]
            wall, cpu, changed = [], [], 0
            perf, proc = time.perf_counter, time.process_time
            for k in range(n):
                frame = br.attitude_target(100_000 + k)
                c0, t0 = proc(), perf()
                out = router._run_hooks(link, frame, hooks)
                t1, c1 = perf(), proc()
                wall.append(t1 - t0)
                cpu.append(c1 - c0)
                changed += out is None or br.parse_attitude_target(out)[1] != br.THRUST
                step(3000 + k)
            wall.sort()
            rows.append({"case": f"judge: SET_ATTITUDE_TARGET, TIMESYNC {'answered' if timesync else 'unanswered'}"
                                 f"{'' if not changed else f' ({changed} changed)'}", "states": "1 kHz",
                         "p50_us": wall[n // 2] * 1e6, "p99_us": wall[min(n - 1, int(n * 0.99))] * 1e6,
                         "decisions_per_s": n / sum(wall), "cpu_us": statistics.median(cpu) * 1e6})
    return rows


def braking_rows(repeats: int) -> list[dict]:
    """The braking fallback over one stale episode: the last state (5 m, climbing 2 m/s) at t = 0, commands
    from the state timeout (0.2 s) for 1 s at each rate."""
    model = ThrustBraking(boundary_height_m=9.0, hover_thrust=HOVER, thrust_min=0.05, thrust_max=0.95)
    rows = []
    for latency in (0.05, 0.2):
        for rate in (100, 1000, 2000):
            fallback = BrakingFallback(latency)
            items = [(model, 5.0, 2.0, 0.0, 0.2 + k / rate) for k in range(rate)]
            rows.append({"case": f"fallback: braking, {rate} Hz, allowance {latency * 1e3:.0f} ms", "states": "stale",
                         **_measure(fallback.command, items, repeats)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="benchmark the HOCBF altitude filter")
    ap.add_argument("--n", type=int, default=20000, help="states per sequence")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--judge", type=int, default=3000, help="judgements in the gateway (0: none)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args(argv)
    rows = run(args.n, args.repeats)
    if args.judge > 0:
        rows.extend(judge_rows(args.judge))
    print(f"{'case':58s} {'states':7s} {'p50 (us)':>9s} {'p99 (us)':>9s} {'decisions/s':>12s} {'cpu (us)':>9s}")
    print("-" * 109)
    for r in rows:
        cpu = f"{r['cpu_us']:9.1f}" if "cpu_us" in r else ""
        print(f"{r['case']:58s} {r['states']:7s} {r['p50_us']:9.2f} {r['p99_us']:9.2f} {r['decisions_per_s']:12,.0f} {cpu}")
    print(f"\n{args.n} states per sequence, median over {args.repeats} repeats; safety kernel {PRIOR_IMPL}; "
          f"Python {sys.version.split()[0]}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
