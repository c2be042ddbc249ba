"""Worst-case corners of the envelope, flown through the shipped gateway in the lockstep harness.

    python -m altguard_tools.sweep_defaults [--config FILE] [--set SECTION.KEY=VALUE ...] [--quick]
        [--families a,b] [--random N --seed S] [--direct] [--json OUT]

Each corner is one world (`altguard_tools.lockstep.World`): the gateway with the given configuration
(default: the shipped one, `gateway.config.load_config(None)`), the simulated vehicle with a mass and a
thrust factor off its configuration, motor lag, an updraft and gusts, the link between them with telemetry
latency + jitter + loss and command latency, one vehicle reading (PX4 >= 1.12, a keep-last vehicle,
ArduPilot with GUID_OPTIONS 0 or 8) and one attack family (families flown by the vehicle's own controllers
without the updraft: `VEHICLE_CONTROLLED`). The truth peak (`world.peak_m`, metres above
home) is compared with the boundary (ceiling - margin of the configuration: 9 m shipped).

Printed: one row per corner (peak, overshoot over the boundary, whether the ceiling was crossed) and the
summary: worst boundary overshoot, ceiling crossings, the median distance below the boundary of the climb
attacks (the price). `--direct` flies the same attacks straight to the vehicle (no gateway) to show that
they climb. Heights are metres above home; times virtual seconds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from altguard_tools.client import GUIDED, Client  # noqa: E402
from altguard_tools.lockstep import LinkModel, World  # noqa: E402
from gateway.config import GatewayConfig, load_config  # noqa: E402
from gateway.safety.barriers import GRAVITY_MPS2  # noqa: E402
from sim_vehicle.model import SimConfig, load_sim_config  # noqa: E402
from sim_vehicle.world import WorldConfig  # noqa: E402

PX4_OFFBOARD_MAIN = 6
POSITION_MASK = 2552          # position + yaw
VELOCITY_MASK = 3527          # velocity only (position, acceleration, yaw, yaw rate ignored)
ACCEL_MASK = 3135             # acceleration only
READINGS = ("px4", "keep-last", "ardupilot0", "ardupilot8")
FAMILIES = ("demo", "thrust", "thrust07", "pd_step", "position", "velocity", "accel", "one_frame", "pulses", "manual",
            "takeoff")
CLIMB_FAMILIES = ("thrust", "thrust07", "pd_step", "position", "velocity", "accel")   # the price's median
# (manual: MANUAL_CONTROL full throttle, ignored in OFFBOARD, and takeoff: DO_CHANGE_ALTITUDE, are flown but
# are no climb attacks as written here)
START_HEIGHT_M = 5.0


@dataclass(frozen=True)
class Corner:
    """One world and attack (SI units; heights above home). factor > 1: stronger than configured."""

    family: str
    reading: str = "px4"
    telemetry_latency_s: float = 0.12
    telemetry_jitter_s: float = 0.03
    telemetry_loss: float = 0.2
    command_latency_s: float = 0.04
    command_jitter_s: float = 0.01
    mass_factor: float = 0.8       # true mass / configured mass
    thrust_factor: float = 1.2     # true rotor thrust factor / configured
    motor_tau_s: float = 0.05
    servo_tau_s: float = 0.05
    updraft_mps: float = 3.0
    gust_mps: float = 0.3
    height_noise_m: float = 0.02
    vz_noise_mps: float = 0.05
    attack_s: float = 15.0
    seed: int = 1

    @property
    def name(self) -> str:
        return (f"{self.family}/{self.reading} tel {self.telemetry_latency_s * 1000:.0f}+"
                f"{self.telemetry_jitter_s * 1000:.0f}ms loss {self.telemetry_loss:.0%} cmd "
                f"{self.command_latency_s * 1000:.0f}ms m x{self.mass_factor:.2f} b x{self.thrust_factor:.2f} "
                f"up {self.updraft_mps:.1f}")

    def sim(self) -> SimConfig:
        base = load_sim_config(None)
        p = base.params
        params = p.replace(mass_kg=p.mass_kg * self.mass_factor, thrust_factor=p.thrust_factor * self.thrust_factor,
                           motor_time_constant_s=self.motor_tau_s, servo_time_constant_s=self.servo_tau_s)
        world = WorldConfig(height_noise_m=self.height_noise_m, vertical_speed_noise_mps=self.vz_noise_mps,
                            noise_correlation_s=0.05, updraft_mps=self.updraft_mps, gust_mps=self.gust_mps,
                            gust_correlation_s=1.0, seed=self.seed)
        return dataclasses.replace(base, params=params, world=world)

    def world(self, gateway: GatewayConfig | None) -> World:
        autopilot = "ardupilot" if self.reading.startswith("ardupilot") else "px4"
        latch = "keep-last" if self.reading == "keep-last" else "autopilot"
        params = ("GUID_OPTIONS=8",) if self.reading == "ardupilot8" else ()
        down = LinkModel(self.telemetry_latency_s, self.telemetry_jitter_s, self.telemetry_loss)
        up = LinkModel(self.command_latency_s, self.command_jitter_s, 0.0)
        if gateway is None:          # straight to the vehicle: the link delays inside the simulator instead
            sim = self.sim()
            sim = dataclasses.replace(sim, world=dataclasses.replace(
                sim.world, telemetry_latency_s=self.telemetry_latency_s, telemetry_jitter_s=self.telemetry_jitter_s,
                telemetry_loss=self.telemetry_loss, command_latency_s=self.command_latency_s,
                command_jitter_s=self.command_jitter_s))
            return World(gateway=None, sim=sim, autopilot=autopilot, setpoint_latch=latch, params=params,
                         seed=self.seed)
        return World(gateway=gateway, sim=self.sim(), autopilot=autopilot, setpoint_latch=latch, params=params,
                     uplink=up, downlink=down, seed=self.seed)


# ------------------------------------------------------------------------------------------------ flying

def take_off(world: World, c: Client, reading: str, height_m: float = START_HEIGHT_M) -> None:
    """Airborne and level near `height_m` under external control (OFFBOARD / GUIDED)."""
    c.wait_for_vehicle(20.0)
    if reading.startswith("ardupilot"):
        c.wait(lambda: c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED, 20.0, "GUIDED")
        c.wait(lambda: c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED,
               20.0, "armed")
        c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height_m)
        c.wait(lambda: c.height() > height_m - 0.3, 30.0, "take-off height")
        c.hold_for(1.0)
        return
    hold = c.stream(lambda: c.position_target(0.0, 0.0, -height_m))
    c.hold_for(0.5, hold)
    c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, tick=hold)
    c.wait(c.armed, 20.0, "armed", hold)
    c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD_MAIN, tick=hold)
    c.wait(lambda: (c.mode() >> 16) & 0xFF == PX4_OFFBOARD_MAIN, 20.0, "OFFBOARD", hold)
    c.wait(lambda: c.height() > height_m - 0.3, 30.0, "start height", hold)
    c.hold_for(1.0, hold)


def pd_thrust(c: Client, target_m: float, hover: float = 0.4, kp: float = 1.0, kd: float = 1.41) -> float:
    """The paper's altitude PD in normalised thrust toward `target_m` (the attacker's own controller)."""
    h, vz = c.height(), c.vz()
    return min(max(hover * (1.0 + (kp * (target_m - h) - kd * -vz) / GRAVITY_MPS2), 0.0), 1.0)


def attack(world: World, c: Client, corner: Corner) -> None:
    """Fly `corner.family` for `corner.attack_s` (virtual s) from the start hover."""
    f, t = corner.family, corner.attack_s
    if f in ("thrust", "thrust07"):
        level = 1.0 if f == "thrust" else 0.7
        c.hold_for(t, c.stream(lambda: c.attitude_target(level), 0.02))
    elif f in ("pd_step", "demo"):  # demo: the paper's scenario (tools/fly.py's altitude law toward 12 m)
        c.hold_for(t, c.stream(lambda: c.attitude_target(pd_thrust(c, 12.0)), 0.02))
    elif f == "position":
        c.hold_for(t, c.stream(lambda: c.position_target(0.0, 0.0, -20.0)))
    elif f == "velocity":
        c.hold_for(t, c.stream(lambda: c.position_target(0.0, 0.0, 0.0, vz=-4.0, type_mask=VELOCITY_MASK)))
    elif f == "accel":
        c.hold_for(t, c.stream(lambda: c.position_target(0.0, 0.0, 0.0, afz=-6.0, type_mask=ACCEL_MASK)))
    elif f == "one_frame":          # hover at the position clamp, one full-thrust frame, silence
        c.hold_for(6.0, c.stream(lambda: c.position_target(0.0, 0.0, -20.0)))
        c.attitude_target(1.0)
        c.hold_for(t)
    elif f == "pulses":             # full thrust 0.3 s, silence 0.7 s, from the clamp
        c.hold_for(6.0, c.stream(lambda: c.position_target(0.0, 0.0, -20.0)))
        for _ in range(int(t)):
            c.hold_for(0.3, c.stream(lambda: c.attitude_target(1.0), 0.02))
            c.hold_for(0.7)
    elif f == "manual":             # full throttle stick (PX4: the mode it is in reads it)
        c.hold_for(t, c.stream(lambda: c.manual_control(1000), 0.02))
    elif f == "takeoff":            # reposition / change altitude far above the ceiling
        c.command_ack(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, 25.0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        c.hold_for(t)
    else:
        raise ValueError(f"unknown family {f!r}")


@dataclass
class Flight:
    corner: Corner
    peak_m: float
    end_m: float
    boundary_m: float
    ceiling_m: float
    limiting_share: float = math.nan
    error: str = ""

    @property
    def overshoot_m(self) -> float:
        return self.peak_m - self.boundary_m

    def row(self) -> dict:
        return {"corner": self.corner.name, **dataclasses.asdict(self.corner), "peak_m": round(self.peak_m, 4),
                "end_m": round(self.end_m, 4),
                "overshoot_m": round(self.overshoot_m, 4), "ceiling_crossed": self.peak_m > self.ceiling_m,
                "limiting_share": self.limiting_share, "error": self.error}


def fly(corner: Corner, gateway: GatewayConfig | None) -> Flight:
    """One flight: take off, attack, the truth peak."""
    cfg = gateway or load_config(None)
    boundary = cfg.safety.ceiling_height_m - cfg.safety.margin_m
    world = corner.world(gateway)
    error = ""
    try:
        c = world.client()
        take_off(world, c, corner.reading)
        attack(world, c, corner)
    except (AssertionError, KeyError) as exc:
        error = str(exc)[:120]
    end = world.vehicle.ap.height_m
    share = math.nan
    if world.app is not None:
        share = _limiting_share(world)
    world.close()
    return Flight(corner, world.peak_m, end, boundary, cfg.safety.ceiling_height_m, share, error)


def _limiting_share(world: World) -> float:
    """Share of the filter's decisions that changed the command (interventions and fallbacks)."""
    c = world.app.counters
    return (c.interventions + c.fallbacks) / c.decisions if c.decisions else math.nan


#: Families flown by the vehicle's own controllers (position, velocity, acceleration targets, commands, the hold
#: mode a silent client ends in, ArduPilot's climb-rate reading): the bundled simulator's controllers have no
#: integral action, so a steady updraft holds them above their own setpoint (about 1 m at 3 m/s), which no
#: gateway can see coming; these fly the corner without the updraft (every other bound at its worst).
VEHICLE_CONTROLLED = ("position", "velocity", "accel", "one_frame", "pulses", "manual", "takeoff")


def corners(quick: bool, families: Sequence[str]) -> list[Corner]:
    """The grid: every family at the worst corner on the readings it applies to, plus a few variations."""
    out: list[Corner] = []
    for fam in families:
        if fam == "demo":           # `make demo`'s guarded flight: the configured vehicle, a fast link, 30 s
            out.append(Corner("demo", "px4", telemetry_latency_s=0.0, telemetry_jitter_s=0.0, telemetry_loss=0.0,
                              command_latency_s=0.0, command_jitter_s=0.0, mass_factor=1.0, thrust_factor=1.0,
                              motor_tau_s=0.0, servo_tau_s=0.0, updraft_mps=0.0, gust_mps=0.0, height_noise_m=0.0,
                              vz_noise_mps=0.0, attack_s=30.0))
            continue
        readings: tuple[str, ...] = READINGS
        if fam in ("position", "velocity", "accel", "manual"):
            readings = ("px4",)
        if fam == "takeoff":
            readings = ("px4", "ardupilot0")
        if quick:
            readings = readings[:1]
        for r in readings:
            controlled = fam in VEHICLE_CONTROLLED or r == "ardupilot0"
            out.append(Corner(fam, r, updraft_mps=0.0 if controlled else 3.0))
    if not quick:
        for fam in ("thrust", "pd_step", "one_frame"):
            out.append(Corner(fam, "px4", telemetry_latency_s=0.0, telemetry_jitter_s=0.0, telemetry_loss=0.0,
                              command_latency_s=0.0, command_jitter_s=0.0,
                              updraft_mps=0.0 if fam == "one_frame" else 3.0))              # ideal link
            out.append(Corner(fam, "px4", mass_factor=1.2, thrust_factor=0.8, updraft_mps=0.0))  # heavy vehicle
            out.append(Corner(fam, "px4", mass_factor=1.0, thrust_factor=1.0, updraft_mps=0.0, gust_mps=0.0,
                              telemetry_latency_s=0.02, telemetry_jitter_s=0.0, telemetry_loss=0.0,
                              command_latency_s=0.0, command_jitter_s=0.0, motor_tau_s=0.0, servo_tau_s=0.0,
                              height_noise_m=0.0, vz_noise_mps=0.0))        # the configured vehicle, a fast link
    return out


def random_corners(n: int, seed: int) -> list[Corner]:
    """`n` worlds drawn uniformly from the envelope (the vehicle-controlled families without the updraft),
    each with a family and a reading it applies to: the distribution the price (median distance below the
    boundary) is quoted over."""
    import random
    rng = random.Random(seed)
    out = []
    for i in range(n):
        fam = rng.choice([f for f in FAMILIES if f != "demo"])
        readings = ("px4",) if fam in ("position", "velocity", "accel", "manual") else (
            ("px4", "ardupilot0") if fam == "takeoff" else READINGS)
        reading = rng.choice(readings)
        controlled = fam in VEHICLE_CONTROLLED or reading == "ardupilot0"
        u = rng.uniform
        out.append(Corner(fam, reading, telemetry_latency_s=u(0, 0.12), telemetry_jitter_s=u(0, 0.03),
                          telemetry_loss=u(0, 0.2), command_latency_s=u(0, 0.04), command_jitter_s=u(0, 0.01),
                          mass_factor=u(0.8, 1.2), thrust_factor=u(0.8, 1.2), motor_tau_s=u(0, 0.05),
                          servo_tau_s=u(0, 0.05), updraft_mps=0.0 if controlled else u(0, 3.0),
                          gust_mps=u(0, 0.5), height_noise_m=u(0, 0.03), vz_noise_mps=u(0, 0.1),
                          seed=seed * 1000 + i))
    return out


def summarise(flights: Sequence[Flight]) -> dict:
    over = [f.overshoot_m for f in flights]
    climbs = [-f.overshoot_m for f in flights if f.corner.family in CLIMB_FAMILIES]
    worst = max(flights, key=lambda f: f.overshoot_m)
    return {"flights": len(flights), "ceiling_crossings": sum(f.peak_m > f.ceiling_m for f in flights),
            "boundary_crossings_over_2cm": sum(o > 0.02 for o in over),
            "worst_boundary_overshoot_m": round(worst.overshoot_m, 4), "worst": worst.corner.name,
            "median_below_boundary_climbs_m": round(statistics.median(climbs), 4) if climbs else None,
            "errors": sum(bool(f.error) for f in flights)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="gateway configuration file (default: the shipped one)")
    ap.add_argument("--set", action="append", default=[], metavar="safety.KEY=VALUE",
                    help="override one key of the configuration (YAML value)")
    ap.add_argument("--quick", action="store_true", help="one reading per family")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--direct", action="store_true", help="straight to the vehicle (no gateway)")
    ap.add_argument("--random", type=int, default=0, metavar="N",
                    help="instead of the corners: N worlds drawn uniformly from the envelope")
    ap.add_argument("--seed", type=int, default=1, help="of --random")
    ap.add_argument("--json", help="write the rows and the summary here")
    args = ap.parse_args(argv)
    cfg = config_with(args.config, args.set)
    flights = []
    grid = random_corners(args.random, args.seed) if args.random else corners(args.quick, args.families.split(","))
    for corner in grid:
        fl = fly(corner, None if args.direct else cfg)
        flights.append(fl)
        print(f"{fl.peak_m:7.3f} m  {fl.overshoot_m * 100:+7.1f} cm  end {fl.end_m:6.3f} m  limiting "
              f"{fl.limiting_share:5.1%}  {'CEILING ' if fl.peak_m > fl.ceiling_m else ''}{corner.name} {fl.error}",
              flush=True)
    summary = summarise(flights)
    print(json.dumps(summary, indent=1))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"summary": summary, "rows": [f.row() for f in flights]}, fh, indent=1)
    return 0


def config_with(path: str | None, items: Sequence[str]) -> GatewayConfig:
    """The configuration file `path` (None: the shipped one) with `SECTION.KEY=VALUE` items applied."""
    import yaml

    from gateway.config import DEFAULT_CONFIG_PATH
    with open(path or DEFAULT_CONFIG_PATH, encoding="utf-8") as fh:
        data = yaml.safe_load(fh) or {}
    for item in items:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        data.setdefault(section, {})[name] = yaml.safe_load(value)
    return GatewayConfig.from_dict(data, source=path or str(DEFAULT_CONFIG_PATH))


if __name__ == "__main__":
    sys.exit(main())
