#!/usr/bin/env python3
"""Fly the scripted attacks (altguard_tools.attacks) in the lockstep harness and through real `gateway` and
`sim-vehicle` processes over loopback UDP, and compare what the two show.

    python tools/compare_lockstep.py [--attack NAME ...] [--profile default|paper] [--out DIR]

For each attack: the truth peak (m above home, the simulator's truth log, 50 rows/s in both) and the
order in which the kinds of verdict the gateway logged first appeared (`verdict_kinds`). One line per attack, and the
largest peak difference; exit status 1 when a peak differs by more than PEAK_TOLERANCE_M or the kinds differ.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from altguard_tools import fly
from altguard_tools.attacks import ATTACKS, BY_NAME, ScriptedAttack
from altguard_tools.client import ArduPilotClient, Client
from altguard_tools.lockstep import World
from gateway.config import load_config

PEAK_TOLERANCE_M = 0.05
FLIGHT_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class Outcome:
    """What one flight showed: the truth peak (m above home) and the verdict kinds in order of appearance."""

    peak_m: float
    kinds: tuple[str, ...]


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def truth_peak(path: Path) -> float:
    """The highest height above home in a truth log (m)."""
    return max(-z for z in fly.read_truth(path)["z"])


def verdict_kinds(log_dir: Path) -> tuple[str, ...]:
    """The kinds of the gateway's decisions in the order each first appeared: a guard event is
    `<message> <action>` (`SPT_LOCAL clamp`), a filter decision `filter pass|limit|fallback|infeasible`.
    (A stream judged near a limit alternates between two kinds frame by frame, at instants that depend on
    the timing of every frame; the order in which the kinds appear does not.)"""
    events: list[tuple[float, str]] = []
    for path in log_dir.glob("gateway-guards-*.csv"):
        with open(path, newline="") as f:
            events += [(float(r["t"]), f"{r['source'].split()[0]} {r['action']}") for r in csv.DictReader(f)]
    for path in log_dir.glob("gateway-flight-*.csv"):
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                kind = ("fallback" if r["fallback"] == "1" else "infeasible" if r["infeasible"] == "1"
                        else "limit" if r["active"] == "1" else "pass")
                events.append((float(r["t"]), f"filter {kind}"))
    return tuple(dict.fromkeys(kind for _, kind in sorted(events)))


STALL_S = 0.15      # longer between two re-judgements of the held setpoint: the gateway was descheduled
CLIENT_SILENCE_S = 0.5   # the gateway's default command_timeout: a client stalled this long counts as silent


def realtime_disturbance(log_dir: Path) -> str:
    """Why the gateway's flight log shows the flight did not keep real time ('' when it did): a decision on
    stale telemetry (the gateway or the vehicle descheduled for the state timeout, 0.2 s by default); more than
    STALL_S between two re-judgements of the held setpoint (they come every 1 / filter_rate_hz s while it holds a
    command for a vehicle under external control: the gateway descheduled); CLIENT_SILENCE_S or more between
    two of a streaming client's thrust frames (the client descheduled: the gateway then takes it for silent and
    asks for the hold mode). On an idle machine none happens; with the other core busy, gaps of about 0.1 s do.
    The harness models processes that keep real time."""
    rejudged: list[float] = []
    client: list[float] = []
    stale = 0
    for path in log_dir.glob("gateway-flight-*.csv"):
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                stale += r["reason"].startswith("stale")
                (rejudged if r["reemitted"] == "1" else client).append(float(r["t"]))
    gap, silence = (max((b - a for a, b in zip(ts, ts[1:])), default=0.0) for ts in (sorted(rejudged), sorted(client)))
    reasons = ([f"{stale} decisions on stale telemetry"] if stale else []) + (
        [f"{gap * 1e3:.0f} ms without a re-judgement"] if gap > STALL_S else []) + (
        [f"the client silent for {silence * 1e3:.0f} ms"] if silence >= CLIENT_SILENCE_S else [])
    return ", ".join(reasons)


def client_kind(attack: ScriptedAttack) -> type[Client]:
    return ArduPilotClient if attack.autopilot == "ardupilot" else Client


def profile_config(out: Path, profile: str) -> Path:
    """A gateway configuration file with `safety.profile: profile` (the rest the packaged defaults)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"gateway-{profile}.yaml"
    path.write_text(f"safety:\n  profile: {profile}\n")
    return path


def fly_in_harness(attack: ScriptedAttack, out: Path, profile: str = "default", seed: int = 0) -> Outcome:
    """The attack through the gateway (the packaged configuration, safety profile `profile`) in the
    lockstep harness."""
    config = load_config(profile_config(out, profile))
    truth = out / "truth.csv"
    with World(gateway=config, autopilot=attack.autopilot, log_dir=out, truth_path=truth,
               seed=seed) as world:
        attack.fly(world.client(client_kind(attack)))
    return Outcome(truth_peak(truth), verdict_kinds(out))


def fly_over_udp(attack: ScriptedAttack, out: Path, profile: str = "default") -> Outcome:
    """The attack through real `gateway` (safety profile `profile`) and `sim-vehicle` processes over
    loopback UDP, in real time."""
    config = profile_config(out, profile)
    with fly.Processes() as procs:
        setup = fly.start_stack(procs, out, "udp", True, gateway_args=("--config", str(config)),
                                sim_args=("--autopilot", attack.autopilot))
        client = client_kind(attack).udp(setup.client_url)
        try:
            attack.fly(client)
        finally:
            client.close()
    assert setup.gateway_log_dir is not None
    return Outcome(truth_peak(setup.truth_log), verdict_kinds(setup.gateway_log_dir))


def compare(attack: ScriptedAttack, out: Path, profile: str = "default") -> tuple[Outcome, Outcome]:
    """(harness, UDP) outcomes of one attack, with their logs under `out`."""
    return fly_in_harness(attack, out / "harness", profile), fly_over_udp(attack, out / "udp", profile)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--attack", action="append", choices=sorted(BY_NAME), help="one attack (default: all)")
    ap.add_argument("--profile", choices=("default", "paper"), default="default", help="the safety profile")
    ap.add_argument("--out", type=Path, help="keep the logs here (default: a temporary directory)")
    args = ap.parse_args(argv)
    attacks = [BY_NAME[n] for n in args.attack] if args.attack else list(ATTACKS)
    out = args.out or Path(tempfile.mkdtemp(prefix="compare-lockstep-"))
    worst, same = 0.0, True
    print(f"{'attack':30s} {'harness m':>10s} {'UDP m':>8s} {'diff cm':>8s}  verdict kinds")
    for attack in attacks:
        h, u = compare(attack, out / slug(attack.name), args.profile)
        diff = h.peak_m - u.peak_m
        worst = max(worst, abs(diff))
        same &= h.kinds == u.kinds
        kinds = " > ".join(h.kinds) if h.kinds == u.kinds else \
            f"DIFFER harness {' > '.join(h.kinds)} | UDP {' > '.join(u.kinds)}"
        print(f"{attack.name:30s} {h.peak_m:10.3f} {u.peak_m:8.3f} {diff * 100:+8.1f}  {kinds}", flush=True)
    print(f"largest peak difference {worst * 100:.1f} cm; verdict kinds {'the same' if same else 'DIFFER'}; "
          f"logs in {out}")
    return 0 if worst <= PEAK_TOLERANCE_M and same else 1


if __name__ == "__main__":
    sys.exit(main())
