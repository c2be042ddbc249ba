#!/usr/bin/env python3
"""Digests of what the lockstep harness flies: a change that is meant to leave behaviour alone (a speed-up, a
refactoring) must leave every digest equal.

Each flight is flown through the shipped gateway with its logs on, and recorded as the sha256 of every file it
wrote (the truth CSV, the tlog, the flight and guards CSVs: the run's time stamp left out of the names) and,
for the campaign's scenarios, of the outcome's figures (peak, counters, error, simulated seconds; not the
CPU time). The flights:

* every scripted attack (`altguard_tools.attacks.ATTACKS`), the packaged configuration, on a slow lossy link
  (seeded as tests/test_lockstep.py's determinism test);
* the first `--scenarios` seeded scenarios of campaign `--seed` (`altguard_tools.campaign`), options `default`.

    python tools/behaviour_digest.py --out digests.json               # record
    python tools/behaviour_digest.py --check digests.json             # fly again, compare (exit 1: differ)

To compare two checkouts, record with one's interpreter and check with the other's (the tool flies whatever
`altguard_tools` and `gateway` the interpreter imports), e.g. `/work/main/.venv/bin/python
tools/behaviour_digest.py --out /tmp/main.json` then `.venv/bin/python tools/behaviour_digest.py --check
/tmp/main.json`. When behaviour is meant to change, record again.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import re
import sys
import tempfile
import time
from pathlib import Path

from altguard_tools import campaign
from altguard_tools.attacks import ATTACKS
from altguard_tools.compare_lockstep import client_kind
from altguard_tools.lockstep import LinkModel, World
from gateway.config import load_config

SLOW_DOWNLINK = LinkModel(latency_s=0.12, jitter_s=0.02, loss=0.1)
SLOW_UPLINK = LinkModel(latency_s=0.03, jitter_s=0.01, loss=0.05)


def file_digests(directory: Path) -> dict[str, str]:
    """sha256 of every file in `directory`, by its name with the run's time stamp left out."""
    return {re.sub(r"-\d{8}-\d{6}", "", p.name): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.iterdir()) if p.is_file()}


def attack_digests(directory: Path, seed: int = 3) -> dict[str, dict[str, str]]:
    out = {}
    for i, attack in enumerate(ATTACKS):
        d = directory / f"attack{i}"
        d.mkdir()
        with World(gateway=load_config(None), autopilot=attack.autopilot, log_dir=d, truth_path=d / "truth.csv",
                   seed=seed, downlink=SLOW_DOWNLINK, uplink=SLOW_UPLINK) as world:
            attack.fly(world.client(client_kind(attack)))
            peak = world.peak_m
        digests = file_digests(d)
        digests["peak_m"] = repr(peak)
        out[attack.name] = digests
    return out


def scenario_digests(directory: Path, n: int, seed: int, options: str = "default") -> dict[str, dict[str, str]]:
    out = {}
    log = logging.getLogger("gateway")
    level = log.level
    log.setLevel(logging.CRITICAL + 1)
    try:
        for i in range(n):
            sc = campaign.draw_scenario(campaign.scenario_seed(seed, i))
            d = directory / f"scenario{i}"
            d.mkdir()
            autopilot, latch, params = campaign.READINGS[sc.reading]
            world = campaign.CampaignWorld(gateway=campaign.gateway_config(sc, options), sim=sc.sim_config(),
                                           autopilot=autopilot, setpoint_latch=latch, params=params,
                                           uplink=sc.uplink(), downlink=sc.downlink(),
                                           n_gcs=campaign.gcs_links(sc), seed=sc.seed, log_dir=d,
                                           truth_path=d / "truth.csv")
            flight = campaign.Flight(sc, options, world=world)
            outcome = dataclasses.asdict(flight.fly())
            outcome.pop("cpu_s")
            digests = file_digests(d)
            digests["outcome"] = hashlib.sha256(repr(sorted(outcome.items())).encode()).hexdigest()
            out[sc.spec] = digests
    finally:
        log.setLevel(level)
    return out


def collect(n_scenarios: int, seed: int) -> dict[str, dict[str, str]]:
    with tempfile.TemporaryDirectory(prefix="altguard-digest-") as tmp:
        root = Path(tmp)
        return {**attack_digests(root), **scenario_digests(root, n_scenarios, seed)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=20)
    ap.add_argument("--seed", type=int, default=777)
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--out", type=Path, help="record the digests here (JSON)")
    group.add_argument("--check", type=Path, help="compare with the digests recorded here")
    args = ap.parse_args(argv)
    t0 = time.process_time()
    got = collect(args.scenarios, args.seed)
    cpu = time.process_time() - t0
    if args.out is not None:
        args.out.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        print(f"{len(got)} flights recorded in {args.out} ({cpu:.1f} s CPU)")
        return 0
    want = json.loads(args.check.read_text())
    differ = [name for name in sorted(set(want) | set(got)) if want.get(name) != got.get(name)]
    for name in differ:
        w, g = want.get(name, {}), got.get(name, {})
        files = sorted(k for k in set(w) | set(g) if w.get(k) != g.get(k))
        print(f"DIFFERS: {name}: {', '.join(files)}")
    print(f"{len(got)} flights, {len(got) - len(differ)} equal, {len(differ)} differ ({cpu:.1f} s CPU)")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
