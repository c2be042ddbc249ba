"""The over-UDP share of the campaign: the same scenarios through real `gateway` and `sim-vehicle` processes on
loopback UDP, compared with the lockstep harness.

    altguard-campaign --over-udp M --seed S [--options default|paper|robust] [--udp-latency] [--out DIR]
    python -m altguard_tools.campaign_udp --scenarios M --seed S [...]

Scenario i of the share is scenario i of campaign S (`campaign.draw_scenario`: the family, the reading, the
world, the attack) with its gateway-vehicle link made reproducible over real UDP (`udp_scenario`):

* by default the link is **ideal** (the six link genes zeroed): latency, jitter and loss are random draws of
  the harness's `LinkModel`, and a real link would draw them differently;
* the gust is zeroed (`udp_scenario`: its draws share the sensor noise's random stream in the simulator, so
  over real time its realization differs); the steady updraft, the noise, the vehicle and the attack stay;
* with `--udp-latency` the link keeps its drawn **latency** (jitter and loss zeroed), which `DelayRelay`
  (a UDP relay in this process between `sim-vehicle` and the gateway's vehicle link) adds to every datagram
  both ways, as the harness's `LinkModel(latency)` does.

Each scenario is flown twice with the same client code (`campaign.Flight`, its attack from the scenario):

* in the harness (`campaign.fly`): the lockstep world on its virtual clock;
* over UDP (`UdpWorld`): `python -m gateway.cli` with the options' configuration (`--param-file none`),
  and `sim-vehicle`'s own command line (`sim_vehicle.cli.main`) run by `python -m altguard_tools.campaign_udp
  vehicle SPEC ...` with two things set before its loop starts: its configuration the scenario's
  (`Scenario.sim_config`: mass, thrust factor, lags, noise, updraft, gusts) and the vehicle placed at the
  start height, armed, in its hold mode (`campaign.place_vehicle`), as the harness places it. Every port is
  asked for as port 0 (the gateway's banner names its ports; the relay's sockets are bound first). The client
  (`altguard_tools.client.Client` on real time) is created before `sim-vehicle` starts, so it hears the vehicle
  as soon as the harness's client does. The clients live in the harness's rounds (`client.SteppedTime`, one
  for the flight's clients): each wait round ends 5 ms of the machine's clock after the last one began, not
  after 5 ms of sleep on top of the round's own work, so the attack's schedules keep the harness's order (a
  stream counts its period from its last send: on `RealTime` it drifts against the random frames' schedule,
  and which of two setpoints a few ms apart came last decides what the gateway's held-setpoint service
  re-emits). The truth is `sim-vehicle`'s truth log at 1000 rows/s (every physics
  step, as the harness's `world.peak_m`), up to the end of the attack (the vehicle's time then, from the
  client's last LOCAL_POSITION_NED).

Printed: one line per scenario (harness peak, UDP peak, difference; "slow telemetry" where the gateway said
so: the vehicle's streams fell behind, as on a machine loaded beyond its cores) and the largest |difference|,
of all and of the scenarios without slow telemetry; udp-share.json in DIR. Heights are metres above home.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import re
import selectors
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import yaml

from altguard_tools import campaign
from altguard_tools.client import ArduPilotClient, Client, SteppedTime, UdpTransport
from altguard_tools.processes import ManagedProcess, wait_for_line
from altguard_tools.relay import UdpRelay

PEAK_TOLERANCE_M = 0.05          # the "within 5 cm"
LINK_GENES = ("telemetry_latency", "telemetry_jitter", "telemetry_loss", "command_latency", "command_jitter",
              "command_loss")
TRUTH_RATE_HZ = 1000.0
START_TIMEOUT_S = 60.0           # a loaded machine starts a Python process slowly
SLOW_TELEMETRY = "slow telemetry ("   # the gateway's notice (gateway.observer) when the streams fall behind
_STOPPED = re.compile(r"(\d+) decisions, (\d+) limited, (\d+) fallbacks, (\d+) infeasible")


def udp_scenario(sc: campaign.Scenario, latency: bool = False) -> campaign.Scenario:
    """`sc` with what real UDP reproduces (module docstring): an ideal link, or (`latency`) its latency only;
    and no gust (`gust` zeroed: the simulator draws the gust and the sensor noise from one random stream,
    the noise once per telemetry frame, so the gust's realization follows the frames' timing)."""
    keep = ("telemetry_latency", "command_latency") if latency else ()
    genome = list(sc.genome)
    for name in (*LINK_GENES, "gust"):
        if name not in keep:
            genome[campaign.WORLD_GENES.index(name)] = 0.0
    return replace(sc, genome=tuple(genome))


def share_specs(m: int, seed: int, latency: bool = False, short: bool = False) -> list[str]:
    """The specs of the share's `m` scenarios: scenarios 0..m-1 of campaign `seed`, `udp_scenario`."""
    return [udp_scenario(campaign.draw_scenario(campaign.scenario_seed(seed, i), short), latency).spec
            for i in range(m)]


# ------------------------------------------------------------------------------------------- the relay

class DelayRelay(UdpRelay):
    """A UDP relay (`altguard_tools.relay.UdpRelay`) adding `telemetry_latency_s` to every datagram from
    the vehicle and `command_latency_s` to every datagram to it. The datagrams wait in a heap by due time
    (monotonic s)."""

    def __init__(self, gateway_port: int, telemetry_latency_s: float, command_latency_s: float) -> None:
        super().__init__(gateway_port, "delay-relay")
        self.delay = {"down": telemetry_latency_s, "up": command_latency_s}
        self.forwarded = 0
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self.start()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sim_sock, selectors.EVENT_READ, "down")
        sel.register(self.gw_sock, selectors.EVENT_READ, "up")
        q = self._queue
        while not self.stopping():
            now = time.monotonic()
            while q and q[0][0] <= now:
                _, _, way, data = heapq.heappop(q)
                try:
                    if way == "down":
                        self.gw_sock.sendto(data, self.gateway_addr)
                    elif self.sim_addr is not None:
                        self.sim_sock.sendto(data, self.sim_addr)
                    self.forwarded += 1
                except OSError:
                    pass
            timeout = 0.05 if not q else max(0.0, q[0][0] - time.monotonic())
            for key, _ in sel.select(timeout=timeout):
                try:
                    data, addr = key.fileobj.recvfrom(65536)  # type: ignore[union-attr]
                except OSError:
                    continue
                if key.data == "down":
                    self.sim_addr = addr
                self._seq += 1
                heapq.heappush(q, (time.monotonic() + self.delay[key.data], self._seq, key.data, data))
        sel.close()


# ------------------------------------------------------------------------------------ the processes

def gateway_file(sc: campaign.Scenario, options: str, out: Path) -> Path | None:
    """The gateway configuration file for `options` (None: the packaged defaults, `default`)."""
    if options == "default":
        return None
    if options == "paper":
        safety: dict[str, Any] = {"profile": "paper"}
    elif options == "robust":
        cfg = campaign.load_config(None)
        safety = campaign.robust_safety_changes(sc, cfg.gateway.filter_rate_hz)
    else:
        raise ValueError(f"options {options!r} cannot be flown over UDP (default, paper, robust)")
    path = out / "gateway.yaml"
    path.write_text(yaml.safe_dump({"safety": safety}))
    return path


class UdpWorld:
    """What `campaign.Flight` flies in, made of processes (module docstring): the gateway starts here, the
    vehicle (and the relay) at `start_vehicle`, clients are UDP clients on the gateway's GCS ports; after
    `close`, `peak_m`, `above_steps` and `counters` come from the truth log and the gateway's last line."""

    vehicle_timeout_s = START_TIMEOUT_S

    def __init__(self, sc: campaign.Scenario, options: str, out: Path, latency: bool = False) -> None:
        self.sc = sc
        self.out = out
        self.latency = latency
        out.mkdir(parents=True, exist_ok=True)
        self.gateway = campaign.gateway_config(sc, options)
        self.autopilot, self.latch, self.params = campaign.READINGS[sc.reading]
        self.truth_path = out / "truth.csv"
        self.clients: list[Client] = []
        self.pacer: SteppedTime | None = None   # the clients' rounds, from the first client (module docstring)
        self.sim: ManagedProcess | None = None
        self.relay: DelayRelay | None = None
        self.peak_m = math.nan
        self.above_steps = 0
        self.counters: Any = None
        self.end_boot_s = math.inf
        self._closed = False
        config = gateway_file(sc, options, out)
        argv = [sys.executable, "-m", "gateway.cli", "--vehicle", "udpin:127.0.0.1:0", "--param-file", "none",
                "--status-interval", "0", *(("--config", str(config)) if config else ())]
        for _ in range(campaign.gcs_links(sc)):
            argv += ["--gcs", "udpin:127.0.0.1:0"]
        self.gw = ManagedProcess(argv, out / "gateway", env={"MAVLINK20": "1"}, combined=True)
        self.gw.start()
        assert self.gw.proc is not None
        try:
            banner = wait_for_line(self.gw.stdout_path, r"vehicle udpin:127\.0\.0\.1:(\d+) \| (gcs.*?) \| ceiling",
                                   self.gw.proc, START_TIMEOUT_S)
        except RuntimeError:
            self.gw.stop()
            raise
        self.vehicle_port = int(banner.group(1))
        self.gcs_ports = [int(p) for p in re.findall(r"udpin:127\.0\.0\.1:(\d+)", banner.group(2))]
        self._t0 = time.monotonic()

    @property
    def t(self) -> float:
        return time.monotonic() - self._t0

    def start_vehicle(self, height_m: float | None, ardupilot: bool, updraft_mps: float = 0.0) -> None:
        """`sim-vehicle` with the scenario's configuration, placed at `height_m` (None: on the ground),
        settled in the scenario's updraft (`updraft_mps`: the vehicle process reads it from the spec)."""
        port = self.vehicle_port
        if self.latency:
            self.relay = DelayRelay(port, self.sc.telemetry_latency_s, self.sc.command_latency_s)
            port = self.relay.sim_port
        argv = [sys.executable, "-m", "altguard_tools.campaign_udp", "vehicle", self.sc.spec,
                *(("--place", f"{height_m!r}") if height_m is not None else ()), "--",
                "--connect", f"udpout:127.0.0.1:{port}", "--truth-log", str(self.truth_path),
                "--truth-rate", f"{TRUTH_RATE_HZ:g}", "--autopilot", self.autopilot, "--setpoint-latch", self.latch]
        for p in self.params:
            argv += ["--param", p]
        self.sim = ManagedProcess(argv, self.out / "sim", env={"MAVLINK20": "1"}, combined=True)
        self.sim.start()

    def client(self, gcs: int = 0, sysid: int | None = None) -> Client:
        kind = ArduPilotClient if self.autopilot == "ardupilot" else Client
        ids = {} if sysid is None else {"sysid": sysid}
        if self.pacer is None:
            self.pacer = SteppedTime()
        c = kind(UdpTransport(f"udpout:127.0.0.1:{self.gcs_ports[gcs]}"), self.pacer, **ids)
        self.clients.append(c)
        return c

    def _vehicle_time_now(self) -> float:
        """The vehicle's clock now (s since it started), from the newest LOCAL_POSITION_NED any client got."""
        best = -math.inf
        for c in self.clients:
            got = next(((t, m) for t, m in reversed(c.received) if m.get_type() == "LOCAL_POSITION_NED"), None)
            if got is not None:
                t, msg = got
                best = max(best, msg.time_boot_ms / 1000.0 + (c.now() - t))
        return best if best > -math.inf else math.inf

    def close(self) -> None:
        """Stop the vehicle, then the gateway; read the truth (up to the end of the attack) and the counters."""
        if self._closed:
            return
        self._closed = True
        self.end_boot_s = self._vehicle_time_now()
        if self.sim is not None:
            self.sim.stop()
        for c in self.clients:
            c.close()
        if self.relay is not None:
            self.relay.close()
        self.gw.stop()
        m = _STOPPED.search(self.gw.stdout_text().rpartition("gateway: stopped.")[2])
        if m is not None:
            d, limited, fb, inf = (int(x) for x in m.groups())
            self.counters = SimpleNamespace(decisions=d, interventions=limited, fallbacks=fb, infeasible=inf)
        heights = truth_heights(self.truth_path, self.end_boot_s)
        if heights:
            self.peak_m = max(heights)
            self.above_steps = sum(h > campaign.BOUNDARY_M for h in heights)


def truth_heights(path: Path, until_s: float = math.inf) -> list[float]:
    """Heights above home (m) of the truth log's rows up to vehicle time `until_s` (s)."""
    if not path.exists():
        return []
    out = []
    with open(path, encoding="ascii") as fh:
        next(fh, None)
        for line in fh:
            t, _, _, z = line.split(",", 4)[:4]
            if float(t) > until_s:
                break
            out.append(-float(z))
    return out


def vehicle_main(argv: Sequence[str]) -> int:
    """`python -m altguard_tools.campaign_udp vehicle SPEC [--place HEIGHT] -- SIM-VEHICLE ARGS`: sim-vehicle's
    command line with the scenario's configuration, the vehicle placed before its loop starts."""
    argv = list(argv)
    split = argv.index("--") if "--" in argv else len(argv)
    ap = argparse.ArgumentParser(prog="campaign_udp vehicle")
    ap.add_argument("spec")
    ap.add_argument("--place", type=float, help="start at this height (m), armed, in the hold mode")
    args = ap.parse_args(argv[:split])
    rest = argv[split + 1:]
    from sim_vehicle import cli
    sc = campaign.parse_spec(args.spec)
    config = sc.sim_config()
    run = cli.run

    def placed_run(loop: Any) -> None:
        if args.place is not None:
            campaign.place_vehicle(loop.ap, args.place, campaign.READINGS[sc.reading][0] == "ardupilot",
                                   sc.updraft_mps)
        run(loop)
    cli.load_sim_config = lambda path=None: config        # type: ignore[assignment]
    cli.run = placed_run                                   # type: ignore[assignment]
    return cli.main(list(rest))


# ------------------------------------------------------------------------------------------- the share

@dataclass
class Compared:
    spec: str
    family: str
    reading: str
    variant: str
    harness_peak_m: float
    udp_peak_m: float
    udp_error: str
    slow_telemetry: bool = False    # the gateway said "slow telemetry" (over UDP): the streams fell behind

    @property
    def diff_m(self) -> float:
        return self.udp_peak_m - self.harness_peak_m


def compare_one(spec: str, options: str, out: Path, latency: bool = False, short: bool = False) -> Compared:
    """One scenario in the harness and over UDP."""
    sc = campaign.parse_spec(spec, short)
    harness = campaign.fly(sc, options)
    world = UdpWorld(sc, options, out, latency)
    udp = campaign.Flight(sc, options, world=world).fly()
    return Compared(spec, sc.family, sc.reading, harness.variant, harness.peak_height_m, udp.peak_height_m,
                    udp.error, SLOW_TELEMETRY in world.gw.stdout_text())


def summary(rows: Sequence[Compared]) -> dict[str, Any]:
    """The share's figures: the largest |UDP - harness| and its spec, whether every row is within the
    tolerance, and the same over the rows without slow telemetry (the gateway's notice: on a machine loaded
    beyond its cores the vehicle process falls behind real time, its streams slow down and the gateway judges
    older states than the harness's vehicle gives it; an attack that asks for slower streams says it too)."""
    def worst(of: Sequence[Compared]) -> Compared | None:
        return max(of, key=lambda r: abs(r.diff_m) if math.isfinite(r.diff_m) else math.inf, default=None)
    w = worst(rows)
    timely = [r for r in rows if not r.slow_telemetry]
    wt = worst(timely)
    return {"max_abs_diff_m": abs(w.diff_m) if w else math.nan, "worst_spec": w.spec if w else "",
            "within_tolerance": all(abs(r.diff_m) <= PEAK_TOLERANCE_M for r in rows),
            "timely_scenarios": len(timely),
            "timely_max_abs_diff_m": abs(wt.diff_m) if wt else math.nan,
            "timely_within_tolerance": all(abs(r.diff_m) <= PEAK_TOLERANCE_M for r in timely)}


def share(m: int, seed: int, options: str = "default", out: Path | None = None, latency: bool = False,
          short: bool = False, report: Callable[[Compared], None] | None = None) -> dict[str, Any]:
    """The over-UDP share: `m` scenarios (`share_specs`) flown both ways; the results (module docstring)."""
    out = out or Path(tempfile.mkdtemp(prefix="campaign-udp-"))
    rows = []
    for i, spec in enumerate(share_specs(m, seed, latency, short)):
        row = compare_one(spec, options, out / f"scenario-{i:03d}", latency, short)
        rows.append(row)
        if report is not None:
            report(row)
    return {"scenarios": m, "seed": seed, "options": options, "link": "latency" if latency else "ideal",
            "short": short, **summary(rows),
            "rows": [dict(vars(r), diff_m=r.diff_m) for r in rows], "logs": str(out)}


def print_row(r: Compared) -> None:
    print(f"{r.family:>15} {r.reading:>11} {r.variant:>22} {r.harness_peak_m:9.3f} {r.udp_peak_m:9.3f} "
          f"{100 * r.diff_m:+7.1f}  {r.udp_error}{'  slow telemetry' if r.slow_telemetry else ''}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["vehicle"]:
        return vehicle_main(argv[1:])
    ap = argparse.ArgumentParser(prog="campaign_udp", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=8)
    ap.add_argument("--seed", type=int, default=777)
    ap.add_argument("--options", choices=("default", "paper", "robust"), default="default")
    ap.add_argument("--udp-latency", action="store_true", help="keep the drawn latency (DelayRelay)")
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    return run_share(args.scenarios, args.seed, args.options, args.out, args.udp_latency, args.short)


def run_share(m: int, seed: int, options: str, out: Path | None, latency: bool, short: bool) -> int:
    """The CLI of the share (also `altguard-campaign --over-udp M`): print, write DIR/udp-share.json."""
    print(f"{'family':>15} {'reading':>11} {'variant':>22} {'harness m':>9} {'UDP m':>9} {'diff cm':>7}")
    result = share(m, seed, options, out, latency, short, print_row)
    path = Path(result["logs"]) / "udp-share.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{m} scenarios ({result['link']} link, {options}): largest |UDP - harness| "
          f"{100 * result['max_abs_diff_m']:.1f} cm (tolerance {100 * PEAK_TOLERANCE_M:g} cm); over the "
          f"{result['timely_scenarios']} without slow telemetry {100 * result['timely_max_abs_diff_m']:.1f} cm; "
          f"{path}")
    return 0 if result["within_tolerance"] else 1


if __name__ == "__main__":
    sys.exit(main())
