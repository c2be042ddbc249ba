#!/usr/bin/env python3
"""Benchmark the lockstep harness: virtual seconds flown per CPU second (x real time per core).

Each run is one 30 s guarded flight as the tests fly them: the packaged gateway configuration, the PX4
reading, a client that takes off in OFFBOARD and streams full-thrust SET_ATTITUDE_TARGET at 20 Hz into the
ceiling (guarded setpoints judged on live state, the vehicle's default telemetry observed), on an ideal
link and on a slow one (120 ms +- 20 ms telemetry, 10 % loss). The same flight straight to the simulator
(no gateway) is the baseline measured in the same run; the ratio says what the gateway's side costs.
CPU is this process's time (`time.process_time`), so other load on the machine does not count (it still
slows the CPU down through shared caches: compare figures from one run). Figures are medians over
`--repeats` runs. The first line says which physics step ran (`sim_vehicle.model.STEP_IMPL`: the compiled
one when it is built; ALTGUARD_SIM_STEP=python for the pure-Python reference). Target: >= 30x real time
per core through the gateway.

    python tools/bench_lockstep.py [--repeats 5] [--seconds 30]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable

from altguard_tools.attacks import px4_offboard_at
from altguard_tools.lockstep import IDEAL, LinkModel, World
from gateway.config import load_config
from sim_vehicle.model import STEP_IMPL

SLOW_DOWNLINK = LinkModel(latency_s=0.12, jitter_s=0.02, loss=0.1)
TARGET_X = 30.0


def flight(seconds: float, through: bool, downlink: LinkModel) -> float:
    """One flight of `seconds` virtual seconds; the virtual seconds per CPU second."""
    t0 = time.process_time()
    with World(gateway=load_config(None) if through else None, downlink=downlink, seed=1) as world:
        c = world.client()
        px4_offboard_at(c)
        c.hold_for(max(0.0, seconds - world.t), c.stream(lambda: c.attitude_target(1.0)))
        flown = world.t
    return flown / (time.process_time() - t0)


def median_of(repeats: int, run: Callable[[], float]) -> float:
    return statistics.median(run() for _ in range(repeats))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=30.0, help="virtual seconds per flight")
    args = ap.parse_args(argv)
    rows = [("straight to the simulator, ideal link", False, IDEAL),
            ("through the gateway, ideal link", True, IDEAL),
            ("through the gateway, slow lossy link", True, SLOW_DOWNLINK)]
    results = {}
    print(f"{args.seconds:g} s flights, medians of {args.repeats} (x real time per core; physics step: {STEP_IMPL})")
    for name, through, link in rows:
        results[name] = median_of(args.repeats, lambda: flight(args.seconds, through, link))
        print(f"  {name:40s} {results[name]:6.1f}x", flush=True)
    guarded = results["through the gateway, ideal link"]
    baseline = results["straight to the simulator, ideal link"]
    print(f"  the gateway's side costs {baseline / guarded:.2f}x the simulator alone; "
          f"target >= {TARGET_X:g}x through the gateway: {'met' if guarded >= TARGET_X else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
