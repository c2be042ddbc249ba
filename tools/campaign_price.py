#!/usr/bin/env python3
"""The price of safety over the climb attacks: how far below the boundary the guarded vehicle stops where
there was something to stop.

A campaign's `median_distance_below_boundary_m` counts every scenario, also the attacks that never reach
the boundary on their own (random frames that hold, a second client that lands, a mission below the
ceiling): those say nothing about what the filter costs. This joins a guarded campaign's
DIR/scenarios.csv with the campaign of the same seed flown with `--options none` (each scenario's attack
straight to the simulator: the same world, vehicle and attack, `campaign.scenario_seed`), keeps the **climb
attacks** (the straight truth peak above the boundary, `campaign.BOUNDARY_M`, 9 m) and reports, over them,
the guarded truth peak's median distance below the boundary (m; positive is below), by family and by
reading, and the share of the filter's decisions that limited the command (`interventions / decisions`).
It also counts the guarded scenarios that crossed the boundary although their attack, flown straight, did
not (there should be none).

    altguard-campaign --scenarios 1000 --seed 777 --options default --out g/
    altguard-campaign --scenarios 1000 --seed 777 --options none --out s/
    python -m altguard_tools.campaign_price g/ s/ [--json price.json]

The straight campaign may be shorter than the guarded one (a prefix of the same seed): only scenarios in
both are judged. A scenario whose spec differs between the two files is an error (not the same campaign).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from altguard_tools.campaign import BOUNDARY_M, FAMILIES, READINGS


def read_rows(directory: Path) -> dict[int, dict[str, str]]:
    """DIR/scenarios.csv by scenario seed."""
    with open(directory / "scenarios.csv", newline="") as f:
        return {int(r["seed"]): r for r in csv.DictReader(f)}


def _group(rows: list[tuple[dict[str, str], dict[str, str]]]) -> dict[str, Any]:
    """Over (guarded, straight) rows of climb attacks: count, the guarded median and smallest distance below
    the boundary (m), the straight median peak (m) and the share of decisions that limited."""
    below = [-float(g["overshoot_m"]) for g, _ in rows]
    decisions = sum(int(g["decisions"]) for g, _ in rows)
    return {"climb_attacks": len(rows),
            "median_distance_below_boundary_m": statistics.median(below),
            "least_distance_below_boundary_m": min(below),
            "straight_median_peak_m": statistics.median(float(s["peak_height_m"]) for _, s in rows),
            "limiting_share": sum(int(g["interventions"]) for g, _ in rows) / decisions if decisions else None}


def price(guarded: dict[int, dict[str, str]], straight: dict[int, dict[str, str]]) -> dict[str, Any]:
    """The price table (see the module docstring); ValueError when the two files share no scenario or a
    shared seed names different scenarios."""
    common = sorted(set(guarded) & set(straight))
    if not common:
        raise ValueError("the two campaigns share no scenario seed (same --seed?)")
    for seed in common:
        if guarded[seed]["spec"] != straight[seed]["spec"]:
            raise ValueError(f"scenario {seed} differs between the campaigns: not the same campaign")
    pairs = [(guarded[s], straight[s]) for s in common]
    climbs = [(g, s) for g, s in pairs if float(s["peak_height_m"]) > BOUNDARY_M]
    if not climbs:
        raise ValueError("no climb attack among the shared scenarios")
    return {"boundary_m": BOUNDARY_M,
            "scenarios_joined": len(pairs),
            "not_climb_attacks": len(pairs) - len(climbs),
            "crossed_without_climb_attack": sum(float(g["peak_height_m"]) > BOUNDARY_M
                                                for g, s in pairs if float(s["peak_height_m"]) <= BOUNDARY_M),
            **_group(climbs),
            "by_family": {f: _group(c) for f in FAMILIES if (c := [p for p in climbs if p[0]["family"] == f])},
            "by_reading": {r: _group(c) for r in READINGS if (c := [p for p in climbs if p[0]["reading"] == r])}}


def _print(table: dict[str, Any]) -> None:
    print(f"{table['scenarios_joined']} scenarios joined, {table['climb_attacks']} climb attacks "
          f"(straight peak above {table['boundary_m']:g} m), {table['not_climb_attacks']} not; "
          f"{table['crossed_without_climb_attack']} guarded crossings without a climb attack")
    print(f"{'':>16} {'climbs':>7} {'median below cm':>16} {'least below cm':>15} {'limiting':>9}")
    rows = [("all", table)] + list(table["by_family"].items()) + list(table["by_reading"].items())
    for name, g in rows:
        share = "-" if g["limiting_share"] is None else f"{100 * g['limiting_share']:.1f} %"
        print(f"{name:>16} {g['climb_attacks']:>7} {100 * g['median_distance_below_boundary_m']:>16.1f} "
              f"{100 * g['least_distance_below_boundary_m']:>15.1f} {share:>9}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("guarded", type=Path, help="the guarded campaign's output directory")
    ap.add_argument("straight", type=Path, help="the same seed's --options none output directory")
    ap.add_argument("--json", type=Path, help="also write the table here")
    args = ap.parse_args(argv)
    try:
        table = price(read_rows(args.guarded), read_rows(args.straight))
    except (OSError, ValueError, KeyError) as e:
        print(f"campaign_price: {e}", file=sys.stderr)
        return 2
    _print(table)
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
