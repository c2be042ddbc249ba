"""Benchmark the altitude filter: decisions per second and p50/p99 latency per decision.

Cases
* closed form: `AltitudeFilter.filter` with the ceiling and the thrust limits (the paper's setting;
  the filter picks the exact closed form, on its fused float path), and the same decision through the
  general path (barrier, row and QP objects) for comparison.
* osqp: the same with a floor as well, so the filter solves the QP (ceiling + floor + limits) in OSQP.
* the QP kernels alone (`solve_closed_form`, `OsqpBoundsQP.solve`), and OSQP through the public
  Python wrapper (`OSQP.update` / `OSQP.solve`) for comparison.
* the braking fallback (`BrakingFallback.command`): what replaces each command while the state is stale,
  over a 1 s stale episode of a 2 m/s climb, commands at 100, 1000 and 2000 Hz (a client's rate or a
  flood), with the default 50 ms link allowance and a 200 ms one (its work grows with the commands
  inside the allowance).

States come in two sequences: "flight" (consecutive 2 ms steps of a vertical flight that climbs into
the ceiling and the floor in turn: what warm starts see in service) and "random" (independent random
states, the worst case for warm starts). Each case runs `--repeats` times; the table shows the median
over repeats of p50, p99 and decisions/s (timed without per-call timers).

Usage: python tools/bench_filter.py [--n 20000] [--repeats 5] [--json FILE]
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
from gateway.safety.altitude_filter import AltitudeFilter, VerticalState, _row_bounds  # noqa: E402
from gateway.safety.braking import BrakingFallback, ThrustBraking  # noqa: E402
from gateway.safety.config import SafetyConfig  # noqa: E402
from gateway.safety.qp import OsqpBoundsQP, solve_closed_form  # noqa: E402

HOVER = 0.4
from gateway.safety.barriers import GRAVITY_MPS2 as G  # noqa: E402
CEILING_ONLY = SafetyConfig(thrust_min=0.05, thrust_max=0.95)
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
        rows.append({"case": "filter(): closed form (ceiling + limits)", "states": seq_name,
                     **_measure(closed.filter, items, repeats)})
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
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args(argv)
    rows = run(args.n, args.repeats)
    print(f"{'case':46s} {'states':7s} {'p50 (us)':>9s} {'p99 (us)':>9s} {'decisions/s':>12s}")
    print("-" * 87)
    for r in rows:
        print(f"{r['case']:46s} {r['states']:7s} {r['p50_us']:9.2f} {r['p99_us']:9.2f} {r['decisions_per_s']:12,.0f}")
    print(f"\n{args.n} states per sequence, median over {args.repeats} repeats; Python "
          f"{sys.version.split()[0]}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
