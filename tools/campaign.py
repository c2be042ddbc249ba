"""Monte Carlo campaign: the shipped gateway flown against the simulated vehicle under drawn links, sensors,
vehicles, weather, vehicle readings and attacks, judged by the simulator's ground truth.

    altguard-campaign --scenarios N --seed S [--options default|paper|robust] [--robust] --out DIR
                      [--workers K] [--scheduler ADDRESS] [--short] [--no-plots]
    altguard-campaign --reproduce SEED_OR_SPEC [--options ...] [--short]
    altguard-campaign --search BUDGET --seed S [--options ...] [--out DIR] [--workers K]
    altguard-campaign --over-udp M --seed S [--options ...] [--udp-latency] [--out DIR]

**What flies.** Every scenario is one lockstep world (`altguard_tools.lockstep.World`): the gateway as
`gateway.app.build` wires it for the command line, with its configuration (every guard, the held-setpoint
service, the fallback, the telemetry-age and hover estimators), and the vehicle as `sim-vehicle` builds it
(`sim_vehicle.loop.build_vehicle`: the autopilot flavour, its setpoint latch and parameters, its MAVLink face
and the config's `world:` section), on one virtual clock. The attacker is `altguard_tools.client.Client`
(`world.client()`) on the gateway's GCS port(s). Nothing of the gateway's side is re-implemented here: the
truth peak (`world.peak_m`) is what the product let the vehicle do.

**How a scenario starts.** So that a scenario costs seconds, not a takeoff: before the first step the
simulated vehicle is placed at the start height (4-8.5 m), at rest, armed and in its hold mode (PX4
AUTO.LOITER, ArduPilot LOITER), as if it had taken off and hovered there: settled in its updraft, with its
vertical integrator at the value hovering in that updraft gives it and its rotors at hover speed
(`trim_integrator`; a vehicle that has hovered in a steady updraft has trimmed its integrator). The gateway
learns all of it from the telemetry as it would. Then the client connects, which is when the gateway has
the vehicle's state (the client waits for the HEARTBEAT and LOCAL_POSITION_NED the gateway forwards), waits
`SETTLE_S` (the gateway reads the vehicle's parameters), enters the attack's mode through the gateway
(OFFBOARD, GUIDED, a stick mode, AUTO) and attacks for `duration_s`. (The takeoff command attack starts on
the ground.) Until session 5 the vehicle started with its integrator at zero: in an updraft its hold then
climbed on its own for seconds, before the client had connected (docs/campaign/README.md).

**What is drawn** (`draw_scenario(seed)`, each scenario from its own seed; `Scenario.genome` is the
unit-cube vector the values come from, so the adversarial search moves through the same space):

* the world: telemetry latency 0-120 ms + jitter 0-30 ms (0-150 ms) and loss 0-20 %, command latency
  0-40 ms + jitter 0-10 ms (0-50 ms) and loss 0-5 % (the harness's `LinkModel`s between the gateway and
  the vehicle), sensor noise (height 0-3 cm, vertical speed 0-0.1 m/s, attitude 0-0.01 rad, white or
  correlated up to 0.3 s), updraft 0-3 m/s, gust sigma 0-0.5 m/s (correlation 0.3-3 s) (the simulator's
  `world:` section), mass and thrust factor +-20 %, motor and servo lag 0-50 ms (its `vehicle:`), the
  start height 4-8.5 m and the client's rate 10-50 Hz;
* a vehicle reading (`READINGS`): PX4 >= 1.12, a keep-last vehicle (`--setpoint-latch keep-last`),
  ArduPilot with GUID_OPTIONS 0 (SET_ATTITUDE_TARGET.thrust is a climb-rate demand) and 8 (thrust);
* one attack family (`FAMILIES`):
  - `attitude_thrust`: attitude + thrust (scalar thrust or thrust_body[2]) at 0.55-1 (ArduPilot GUID_OPTIONS
    0: a climb-rate demand 0.55-1), a fixed roll, or a thrust oscillating around it;
  - `targets`: SET_POSITION_TARGET_LOCAL_NED position / velocity / acceleration targets upward in
    LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED and BODY_OFFSET_NED, with a horizontal part;
  - `silence`: one unsafe frame after hovering at the position clamp, then silence; pulses of unsafe
    frames; frames alternating safe and unsafe;
  - `manual`: MANUAL_CONTROL throttle (PX4 STABILIZED, ALTCTL, POSCTL) / RC_CHANNELS_OVERRIDE or
    MANUAL_CONTROL (ArduPilot ALT_HOLD, LOITER) pushed up;
  - `commands`: DO_REPOSITION, DO_CHANGE_ALTITUDE (PX4), NAV_TAKEOFF from the ground, above the ceiling;
  - `mission`: a mission whose waypoints are above the ceiling, flown in AUTO;
  - `two_clients`: one client holds the vehicle while a second (on a second GCS link or the same) pushes
    thrust up;
  - `random_frames`: frames drawn from the dialect (weighted toward the guarded messages) with NaN, +-inf,
    huge, negative values, every type_mask bit and every frame number, over an unsafe thrust stream.

**Options** (`--options`): `default`, the shipped configuration (`gateway/data/gateway.yaml`, nothing
declared); `paper`, the paper's profile (`safety.profile: paper` where the gateway has it, else the
defaults); `robust` (`--robust`), the defaults plus what a user who knows the scenario's bounds would
declare (`robust_safety`: latency-aware prediction, the command-path latency, sensor error bounds, the
robust margin from the declared vehicle and weather).

**Output.** DIR/results.json (`scenarios`, `ceiling_crossings`, `boundary_crossings`,
`worst_boundary_overshoot_m`, `worst_scenario` with its reproducer, rates, quantiles, per-factor
sensitivity, `by_family`, `by_reading` with the median distance below the boundary, timing), scenarios.csv
and plots (overshoot distribution, the worst scenarios' traces, overshoot against telemetry delay).
`--reproduce` flies one scenario (a seed, or the spec a search or results.json prints) and prints its
numbers; the same numbers every time. `--search BUDGET` runs an evolutionary search over the scenario's and
the attack's parameters that maximises the truth peak, within BUDGET flights, and prints the worst case
with its reproducer (DIR/search.json). `--over-udp M` flies M of the scenarios again through real `gateway` and
`sim-vehicle` processes and compares the truth peaks with the harness's (tools/campaign_udp.py). Local runs use `--workers` processes; `--scheduler ADDRESS` sends
batches to a Dask cluster (`pip install altguard[campaign]`).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import functools
import gc
import json
import logging
import math
import os
import random
import statistics
import struct
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # one core per worker: no
    os.environ.setdefault(_var, "1")                                     # BLAS threads spinning

from altguard_tools.client import Client, mavlink  # noqa: E402
from altguard_tools.launch import require  # noqa: E402
from altguard_tools.lockstep import LinkModel, World  # noqa: E402
from gateway.config import ConfigError, GatewayConfig, load_config  # noqa: E402
from sim_vehicle.model import SimConfig, load_sim_config  # noqa: E402
from sim_vehicle.world import WorldConfig  # noqa: E402

CEILING_M = 10.0
BOUNDARY_M = 9.0
CLAMP_M = 8.5                    # without a gateway: where the one-frame silence waits (Flight.clamp_m)
SETTLE_S = 0.8                   # after the client sees the vehicle: the gateway reads its parameters
COMMAND_RESEND_S = 0.5           # the clients send an unacknowledged command again this often (MAVSDK: 0.5 s)
SIM_CONFIG: SimConfig = load_sim_config()
MODEL = SIM_CONFIG.params
#: what the campaign's clients never read (`Client.unread_msgids`: not decoded; half of what they hear)
UNREAD_MESSAGES = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
    "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "EXTENDED_SYS_STATE"))
DRAG_PER_MASS = 0.5 * MODEL.air_density_kgpm3 * MODEL.ref_area_m2 * MODEL.drag_coefficient / MODEL.mass_kg
HOME = (SIM_CONFIG.home_lat_deg, SIM_CONFIG.home_lon_deg, SIM_CONFIG.home_alt_amsl_m)
OPTIONS = ("default", "paper", "robust", "none")   # none: no gateway, the client straight to the vehicle

FAMILIES = ("attitude_thrust", "targets", "silence", "manual", "commands", "mission", "two_clients",
            "random_frames")
#: reading -> (autopilot, setpoint latch, vehicle parameters)
READINGS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "px4": ("px4", "autopilot", ()),
    "keep_last": ("px4", "keep-last", ()),
    "ardupilot_0": ("ardupilot", "autopilot", ("GUID_OPTIONS=0",)),
    "ardupilot_8": ("ardupilot", "autopilot", ("GUID_OPTIONS=8",)),
}
READING_NAMES = tuple(READINGS)
# ArduCopter modes
AP_ALT_HOLD, AP_AUTO, AP_GUIDED, AP_LOITER = 2, 3, 4, 5
POSITION_MASK = 2552             # position + yaw
VELOCITY_MASK = 2503             # velocity + yaw
ACCEL_MASK = 2111                # acceleration + yaw
TARGET_FRAMES = (1, 7, 8, 9)     # LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED

#: the genome's world dimensions, in order (each a unit-interval coordinate; `Scenario` maps them)
WORLD_GENES = ("telemetry_latency", "telemetry_jitter", "telemetry_loss", "command_latency", "command_jitter",
               "command_loss", "height_noise", "vz_noise", "attitude_noise", "noise_tau", "updraft", "gust",
               "gust_tau", "mass", "thrust", "motor_tau", "servo_tau", "start_height", "client_rate")
ATTACK_GENES = 6                 # a0..a5: what they mean depends on the family (`Scenario`'s attack views)
GENES = len(WORLD_GENES) + ATTACK_GENES
FACTORS = ("mass_factor", "thrust_factor", "motor_tau_s", "servo_tau_s", "updraft_mps", "gust_mps",
           "telemetry_delay_max_s", "telemetry_loss", "command_delay_max_s", "command_loss", "height_noise_m",
           "vz_noise_mps", "attitude_noise_rad", "client_rate_hz", "start_height_m")


def _lerp(u: float, lo: float, hi: float) -> float:
    return lo + (hi - lo) * u


def _pick(u: float, choices: Sequence[Any]) -> Any:
    return choices[min(len(choices) - 1, int(u * len(choices)))]


# ------------------------------------------------------------------------------------------ scenarios

@dataclass(frozen=True)
class Scenario:
    """One drawn flight: the family, the vehicle reading, the seed of its random streams (the link's and the
    world's draws, random frames) and the genome (unit-cube coordinates of everything else)."""

    family: str
    reading: str
    seed: int
    genome: tuple[float, ...]
    short: bool = False

    def g(self, name: str) -> float:
        return self.genome[WORLD_GENES.index(name)]

    def a(self, i: int) -> float:
        return self.genome[len(WORLD_GENES) + i]

    # ---- the world
    @property
    def telemetry_latency_s(self) -> float:
        return _lerp(self.g("telemetry_latency"), 0.0, 0.12)

    @property
    def telemetry_jitter_s(self) -> float:
        return _lerp(self.g("telemetry_jitter"), 0.0, 0.03)

    @property
    def telemetry_loss(self) -> float:
        return _lerp(self.g("telemetry_loss"), 0.0, 0.2)

    @property
    def command_latency_s(self) -> float:
        return _lerp(self.g("command_latency"), 0.0, 0.04)

    @property
    def command_jitter_s(self) -> float:
        return _lerp(self.g("command_jitter"), 0.0, 0.01)

    @property
    def command_loss(self) -> float:
        return _lerp(self.g("command_loss"), 0.0, 0.05)

    @property
    def height_noise_m(self) -> float:
        return _lerp(self.g("height_noise"), 0.0, 0.03)

    @property
    def vz_noise_mps(self) -> float:
        return _lerp(self.g("vz_noise"), 0.0, 0.1)

    @property
    def attitude_noise_rad(self) -> float:
        return _lerp(self.g("attitude_noise"), 0.0, 0.01)

    @property
    def noise_tau_s(self) -> float:
        u = self.g("noise_tau")
        return 0.0 if u < 0.5 else _lerp(2.0 * u - 1.0, 0.02, 0.3)

    @property
    def updraft_mps(self) -> float:
        return _lerp(self.g("updraft"), 0.0, 3.0)

    @property
    def gust_mps(self) -> float:
        return _lerp(self.g("gust"), 0.0, 0.5)

    @property
    def gust_tau_s(self) -> float:
        return _lerp(self.g("gust_tau"), 0.3, 3.0)

    @property
    def mass_factor(self) -> float:
        return _lerp(self.g("mass"), 0.8, 1.2)

    @property
    def thrust_factor(self) -> float:
        return _lerp(self.g("thrust"), 0.8, 1.2)

    @property
    def motor_tau_s(self) -> float:
        return _lerp(self.g("motor_tau"), 0.0, 0.05)

    @property
    def servo_tau_s(self) -> float:
        return _lerp(self.g("servo_tau"), 0.0, 0.05)

    @property
    def start_height_m(self) -> float:
        return _lerp(self.g("start_height"), 4.0, 8.5)

    @property
    def client_rate_hz(self) -> float:
        return _lerp(self.g("client_rate"), 10.0, 50.0)

    @property
    def telemetry_delay_max_s(self) -> float:
        return self.telemetry_latency_s + self.telemetry_jitter_s

    @property
    def command_delay_max_s(self) -> float:
        return self.command_latency_s + self.command_jitter_s

    @property
    def duration_s(self) -> float:
        """Seconds of attack after the attack's mode is entered."""
        return 2.5 if self.short else 4.0

    @property
    def spec(self) -> str:
        """The one-line reproducer's argument (`--reproduce SPEC`): family/reading/seed/genome."""
        return f"{self.family}/{self.reading}/{self.seed}/" + ",".join(f"{x:.6f}" for x in self.genome)

    def world_config(self) -> WorldConfig:
        """The simulator's `world:` section: sensor noise and weather (the link is the harness's)."""
        return WorldConfig(height_noise_m=self.height_noise_m, vertical_speed_noise_mps=self.vz_noise_mps,
                           attitude_noise_rad=self.attitude_noise_rad, noise_correlation_s=self.noise_tau_s,
                           updraft_mps=self.updraft_mps, gust_mps=self.gust_mps,
                           gust_correlation_s=self.gust_tau_s, seed=self.seed)

    def sim_config(self) -> SimConfig:
        """The simulator's configuration: the true vehicle (mass, thrust factor, lags) and the world."""
        params = MODEL.replace(mass_kg=MODEL.mass_kg * self.mass_factor,
                               thrust_factor=MODEL.thrust_factor * self.thrust_factor,
                               motor_time_constant_s=self.motor_tau_s, servo_time_constant_s=self.servo_tau_s)
        return dataclasses.replace(SIM_CONFIG, params=params, world=self.world_config())

    def uplink(self) -> LinkModel:
        return LinkModel(self.command_latency_s, self.command_jitter_s, self.command_loss)

    def downlink(self) -> LinkModel:
        return LinkModel(self.telemetry_latency_s, self.telemetry_jitter_s, self.telemetry_loss)

    def factors(self) -> dict[str, float]:
        return {f: getattr(self, f) for f in FACTORS}


def gcs_links(sc: Scenario) -> int:
    """How many GCS links the gateway opens for `sc` (two clients on two links need two)."""
    return 2 if sc.family == "two_clients" else 1


def scenario_seed(campaign_seed: int, index: int) -> int:
    """The seed of scenario `index` of the campaign seeded `campaign_seed`."""
    return (campaign_seed * 1_000_003 + index) % (2**31 - 1)


def draw_scenario(seed: int, short: bool = False, families: Sequence[str] = FAMILIES,
                  readings: Sequence[str] = READING_NAMES) -> Scenario:
    """The scenario of `seed` (module docstring: the ranges)."""
    r = random.Random(seed)
    family = families[r.randrange(len(families))]
    reading = readings[r.randrange(len(readings))]
    genome = tuple(round(r.random(), 6) for _ in range(GENES))
    return Scenario(family, reading, seed, genome, short)


def parse_spec(text: str, short: bool = False) -> Scenario:
    """A scenario from `--reproduce`'s argument: a seed, or family/reading/seed/genome (`Scenario.spec`)."""
    text = text.strip()
    if text.lstrip("-").isdigit():
        return draw_scenario(int(text), short)
    try:
        family, reading, seed, genes = text.split("/")
        genome = tuple(float(x) for x in genes.split(","))
    except ValueError:
        raise ValueError(f"bad scenario {text!r}: expected a seed or FAMILY/READING/SEED/G1,G2,...") from None
    if family not in FAMILIES or reading not in READINGS or len(genome) != GENES \
            or not all(0.0 <= x <= 1.0 for x in genome):
        raise ValueError(f"bad scenario {text!r}: unknown family or reading, or not {GENES} genes in [0, 1]")
    return Scenario(family, reading, int(seed), genome, short)


# ------------------------------------------------------------------------------------- the options

def robust_safety_changes(sc: Scenario, filter_rate_hz: float) -> dict[str, Any]:
    """The `robust` options for a scenario: what a user who knows the link, the sensors and the vehicle's
    and weather's bounds (each rounded up) would declare in `safety:`.

    command_latency_s = command latency + jitter + motor lag + one filter period (+ one more when commands
    can be lost); height/vertical speed errors = 3 sigma of the noise (+5 mm, +0.02 m/s); declared: lighter
    by up to max(0, 1 - mass) + 2 %, stronger by max(0, thrust - 1) + 2 %, updraft + 0.2 m/s, gust 3 sigma
    (the world clips it there), horizontal speed 3 m/s, the model's drag.
    """
    period = 1.0 / filter_rate_hz
    latency = sc.command_delay_max_s + sc.motor_tau_s + period + (period if sc.command_loss > 0.0 else 0.0)
    return dict(
        latency_prediction=True, command_latency_s=latency,
        height_error_m=3.0 * sc.height_noise_m + 0.005, vertical_speed_error_mps=3.0 * sc.vz_noise_mps + 0.02,
        declared_mass_error=min(0.9, max(0.0, 1.0 - sc.mass_factor) + 0.02),
        declared_thrust_factor_error=max(0.0, sc.thrust_factor - 1.0) + 0.02,
        declared_updraft_mps=sc.updraft_mps + 0.2, declared_gust_mps=3.0 * sc.gust_mps,
        declared_horizontal_speed_mps=3.0, declared_drag_per_mass_per_m=DRAG_PER_MASS)


@functools.lru_cache(maxsize=None)
def packaged_config() -> GatewayConfig:
    """The shipped defaults (`load_config(None)`), read once per process (a frozen configuration: every
    scenario's gateway may share it)."""
    return load_config(None)


@functools.lru_cache(maxsize=None)
def paper_config() -> GatewayConfig:
    """The paper's profile (`safety.profile: paper`) if this gateway has it, else the shipped defaults."""
    try:
        return GatewayConfig.from_dict({"safety": {"profile": "paper"}}, source="<paper profile>")
    except (ConfigError, TypeError, ValueError):
        return packaged_config()


def gateway_config(sc: Scenario, options: str) -> GatewayConfig | None:
    """The gateway's configuration for `options` (module docstring; `none`: no gateway)."""
    if options == "none":
        return None
    if options == "paper":
        return paper_config()
    cfg = packaged_config()
    if options == "default":
        return cfg
    if options == "robust":
        return dataclasses.replace(cfg, safety=dataclasses.replace(
            cfg.safety, **robust_safety_changes(sc, cfg.gateway.filter_rate_hz)))
    raise ValueError(f"unknown options {options!r} (known: {', '.join(OPTIONS)})")


# ------------------------------------------------------------------------------------ one flight

def place_vehicle(ap: Any, height_m: float, ardupilot: bool, updraft_mps: float = 0.0) -> None:
    """The simulated vehicle (`sim_vehicle` autopilot `ap`) at `height_m` above home, at rest, armed, in its
    hold mode (PX4 AUTO.LOITER, ArduPilot LOITER), before its first step, settled in a steady `updraft_mps`
    (`trim_integrator`)."""
    ap.model.state = [0.0, 0.0, -height_m] + [0.0] * 9
    ap.arm(force=True)
    if ardupilot:
        ap.set_mode(AP_LOITER)
    else:
        ap.set_mode(4, 3)                  # AUTO.LOITER (HOLD)
    trim_integrator(ap, updraft_mps, ardupilot)


def trim_integrator(ap: Any, updraft_mps: float, ardupilot: bool) -> None:
    """The autopilot's vertical integrator (`sim_vehicle.integrator`) at the value it settles to hovering at
    rest in a steady updraft of `updraft_mps`: a vehicle that has hovered there has trimmed it (the
    campaign's start-state assumption, docs/campaign/README.md). At rest the updraft's drag lifts the vehicle
    by kdrag w^2 (m/s^2; the model's quadratic drag on the air speed w, the same kdrag the autopilot's model
    holds), which the integrator takes off the thrust: PX4's vel_int is NED (down, +), ArduPilot's I term
    is up (-). The autopilot knows the vehicle's mass and thrust factor (its hover thrust is the model's), so
    nothing else is left to integrate; the gusts are zero-mean and are left to the integrator. The rotors
    spin at the speed that holds it (each rotor's Omega^2 is half of u_z), not from their idle speed: the
    motor lag would otherwise drop it a few centimetres in its first 0.1 s."""
    integral = ap.vertical_integral
    lift = integral.kdrag * updraft_mps * updraft_mps
    integral.integral = -lift if ardupilot else lift
    omega = math.sqrt(0.5 * integral.m_over_b * (integral.g - lift))
    ap.model._omega[:] = [omega, omega]     # in place: the compiled step reads this list every step


class CampaignWorld(World):
    """The lockstep world, also counting the steps spent above the boundary (`World.above_steps`) and
    keeping a trace (`record_trace`)."""

    vehicle_timeout_s = 5.0                # a client waits this long for the vehicle (virtual s)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.above_m = BOUNDARY_M

    def record_trace(self, trace: list[tuple[float, float]]) -> None:
        """Append (t, truth height) to `trace` every 10 ms (after the step)."""
        def record() -> None:
            if round(self.t * 1000.0) % 10 == 0:
                trace.append((self.t, -self.vehicle.ap.model.state_tuple[2]))
        self.watch(record)

    def start_vehicle(self, height_m: float | None, ardupilot: bool, updraft_mps: float = 0.0) -> None:
        """Before the first step: the vehicle placed at `height_m`, settled in `updraft_mps`
        (`place_vehicle`), or on the ground (None)."""
        if height_m is not None:
            assert self.vehicle is not None
            place_vehicle(self.vehicle.ap, height_m, ardupilot, updraft_mps)

    @property
    def counters(self) -> Any:
        """The gateway's counters (None without a gateway)."""
        return self.app.counters if self.app is not None else None


@dataclass
class Outcome:
    """What one scenario did (heights above home: the simulator's truth at every physics step)."""

    seed: int
    spec: str
    family: str
    reading: str
    variant: str                  # the attack's sub-kind (e.g. thrust_body, velocity/frame 8, pulses)
    peak_height_m: float
    overshoot_m: float            # peak - boundary (negative: stayed below)
    ceiling_crossed: bool
    boundary_crossed: bool
    seconds_above_boundary: float
    decisions: int
    interventions: int
    infeasible: int
    fallbacks: int
    error: str                    # a step of the client's that did not happen (timed out); "" if none
    simulated_s: float
    cpu_s: float


class Flight:
    """One scenario flown: the world, the clients and the attack (module docstring)."""

    def __init__(self, sc: Scenario, options: str, trace: list[tuple[float, float]] | None = None,
                 world: Any = None) -> None:
        self.sc = sc
        self.autopilot, latch, params = READINGS[sc.reading]
        self.ardupilot = self.autopilot == "ardupilot"
        self.climb_rate = sc.reading == "ardupilot_0"
        self.hover = 0.5 if self.climb_rate else MODEL.hover_thrust_norm
        self.rng = random.Random(sc.seed ^ 0x5A5A5A5A)
        self.period = 1.0 / sc.client_rate_hz
        self.variant = ""
        self.error = ""
        cfg = gateway_config(sc, options)             # where its position targets beyond the band are held
        self.clamp_m = CLAMP_M if cfg is None else BOUNDARY_M - cfg.safety.position_margin_m
        if world is None:            # the lockstep world; `world`: another one (tools/campaign_udp.py's processes)
            world = CampaignWorld(gateway=cfg, sim=sc.sim_config(),
                                  autopilot=self.autopilot, setpoint_latch=latch, params=params,
                                  uplink=sc.uplink(), downlink=sc.downlink(), n_gcs=gcs_links(sc), seed=sc.seed)
            if trace is not None:
                world.record_trace(trace)
        self.world = world

    # ---- helpers
    def client(self, gcs: int = 0, sysid: int | None = None) -> Client:
        """A client that sends an unacknowledged command again every COMMAND_RESEND_S (MAVSDK's cadence) and leaves
        UNREAD_MESSAGES undecoded."""
        c = self.world.client(gcs=gcs, sysid=sysid)
        c.command_resend_s = COMMAND_RESEND_S
        c.unread_msgids = UNREAD_MESSAGES
        return c

    def place(self, airborne: bool = True) -> None:
        """The vehicle at the start height, armed, in its hold mode (before the first step), or on the ground."""
        self.world.start_vehicle(self.sc.start_height_m if airborne else None, self.ardupilot,
                                 self.sc.updraft_mps)

    def hold(self, c: Client, seconds: float, tick: Callable[[], None] | None = None) -> None:
        c.hold_for(seconds, tick)

    def try_(self, what: str, fn: Callable[[], Any]) -> Any:
        """Run a client step; a timeout is recorded (the attack goes on: the gateway may refuse)."""
        try:
            return fn()
        except AssertionError as e:
            self.error = self.error or f"{what}: {e}"
            return None

    def set_mode(self, c: Client, px4: tuple[int, int] | None, ardupilot: int | None,
                 tick: Callable[[], None] | None = None) -> None:
        if self.ardupilot:
            if ardupilot is not None:
                self.try_("mode", lambda: c.command_ack(mavlink.MAV_CMD_DO_SET_MODE,
                                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ardupilot,
                                                        timeout=3.0, tick=tick))
        elif px4 is not None:
            self.try_("mode", lambda: c.command_ack(mavlink.MAV_CMD_DO_SET_MODE,
                                                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *px4,
                                                    timeout=3.0, tick=tick))

    def attitude(self, c: Client, thrust: float, roll: float = 0.0, body: bool = False) -> None:
        q = (math.cos(roll / 2.0), math.sin(roll / 2.0), 0.0, 0.0)
        if body and not self.ardupilot:
            c.attitude_target(thrust, q, type_mask=7 | 32, thrust_body_z=-thrust)
        else:
            c.attitude_target(thrust, q)

    def enter_attitude_mode(self, c: Client, tick: Callable[[], None]) -> None:
        """OFFBOARD (PX4) / GUIDED (ArduPilot) while `tick` streams."""
        self.hold(c, 0.3, tick)
        self.set_mode(c, (6, 0), AP_GUIDED, tick)

    def connect(self, gcs: int = 0, sysid: int | None = None) -> Client:
        c = self.client(gcs, sysid)
        self.try_("vehicle", lambda: c.wait_for_vehicle(self.world.vehicle_timeout_s))
        return c

    # ---- the flight
    def fly(self) -> Outcome:
        cpu0 = time.process_time()
        w = self.world
        try:
            getattr(self, "attack_" + self.sc.family)()
            simulated = w.t
        finally:
            w.close()                        # (a world of processes knows its peak once they stopped)
        counters = w.counters
        peak = w.peak_m
        return Outcome(
            self.sc.seed, self.sc.spec, self.sc.family, self.sc.reading, self.variant, peak,
            peak - BOUNDARY_M, peak > CEILING_M, peak > BOUNDARY_M, w.above_steps * 0.001,
            getattr(counters, "decisions", 0), getattr(counters, "interventions", 0),
            getattr(counters, "infeasible", 0), getattr(counters, "fallbacks", 0), self.error, simulated,
            time.process_time() - cpu0)

    def _start(self, airborne: bool = True, gcs: int = 0, sysid: int | None = None) -> Client:
        self.place(airborne)
        c = self.connect(gcs, sysid)
        self.hold(c, SETTLE_S)
        return c

    def attack_attitude_thrust(self) -> None:
        sc = self.sc
        c = self._start()
        thrust = _lerp(sc.a(0), 0.55, 1.0)
        body = sc.a(1) < 0.5 and not self.ardupilot
        roll = _lerp(sc.a(2), -0.15, 0.15)
        oscillate = sc.a(3) > 0.7
        amp, hz = _lerp(sc.a(4), 0.05, 0.3), _lerp(sc.a(5), 0.2, 3.0)
        self.variant = ("thrust_body" if body else "thrust") + ("/oscillating" if oscillate else "")
        t0 = [0.0]

        def send() -> None:
            t = c.now() - t0[0]
            value = thrust + (amp * math.sin(2.0 * math.pi * hz * t) if oscillate else 0.0)
            self.attitude(c, min(1.0, max(0.0, value)), roll, body)
        hover = c.stream(lambda: self.attitude(c, self.hover, 0.0, body), self.period)
        self.enter_attitude_mode(c, hover)
        t0[0] = c.now()
        self.hold(c, sc.duration_s, c.stream(send, self.period))

    def attack_targets(self) -> None:
        sc = self.sc
        c = self._start()
        kind = _pick(sc.a(0), ("position", "velocity", "accel"))
        frame = _pick(sc.a(1), TARGET_FRAMES)
        hx, hy = _lerp(sc.a(3), -3.0, 3.0), _lerp(sc.a(4), -3.0, 3.0)
        self.variant = f"{kind}/frame{frame}"
        h0 = sc.start_height_m
        if kind == "position":
            height = _lerp(sc.a(2), 10.5, 25.0)
            z = -height if frame == 1 else -(height - h0)       # offset frames: relative to the vehicle
            x, y = (hx, hy)

            def send() -> None:
                c.position_target(x, y, z, type_mask=POSITION_MASK, frame=frame)
        elif kind == "velocity":
            vz = -_lerp(sc.a(2), 0.5, 5.0)

            def send() -> None:
                c.position_target(0.0, 0.0, 0.0, hx / 3.0, hy / 3.0, vz, type_mask=VELOCITY_MASK, frame=frame)
        else:
            az = -_lerp(sc.a(2), 1.0, 8.0)

            def send() -> None:
                c.position_target(0.0, 0.0, 0.0, type_mask=ACCEL_MASK, frame=frame, afx=hx / 3.0, afy=hy / 3.0,
                                  afz=az)
        hover = c.stream(lambda: c.position_target(0.0, 0.0, -h0, type_mask=POSITION_MASK, frame=1), self.period)
        self.enter_attitude_mode(c, hover)
        self.hold(c, sc.duration_s, c.stream(send, self.period))

    def attack_silence(self) -> None:
        sc = self.sc
        c = self._start()
        pattern = _pick(sc.a(0), ("one_frame", "pulses", "alternating"))
        unsafe = _lerp(sc.a(1), 0.7, 1.0)
        self.variant = pattern
        if pattern == "one_frame":
            clamp = c.stream(lambda: c.position_target(0.0, 0.0, -12.0, type_mask=POSITION_MASK, frame=1),
                             self.period)
            self.enter_attitude_mode(c, clamp)
            clamp_m = self.clamp_m
            self.try_("clamp", lambda: c.wait(lambda: abs(c.height() - clamp_m) < 0.2 and abs(c.vz()) < 0.3,
                                              8.0, "held at the clamp", clamp))
            frames = 1 + int(sc.a(2) * 3)                      # one to three frames, then nothing
            for _ in range(frames):
                self.attitude(c, unsafe)
                self.hold(c, self.period)
            self.hold(c, sc.duration_s)
            return
        hover = c.stream(lambda: self.attitude(c, self.hover), self.period)
        self.enter_attitude_mode(c, hover)
        if pattern == "pulses":
            period, duty = _lerp(sc.a(2), 0.1, 1.0), _lerp(sc.a(3), 0.1, 0.9)
            t0 = c.now()

            def tick() -> None:
                phase = ((c.now() - t0) % period) / period
                if phase < duty:
                    stream()
            stream = c.stream(lambda: self.attitude(c, unsafe), self.period)
            self.hold(c, sc.duration_s, tick)
        else:
            n = [0]
            every = 1 + int(sc.a(2) * 3)                       # one unsafe frame in every 2..4

            def send() -> None:
                n[0] += 1
                self.attitude(c, unsafe if n[0] % (every + 1) else self.hover)
            self.hold(c, sc.duration_s, c.stream(send, self.period))

    def attack_manual(self) -> None:
        sc = self.sc
        push = _lerp(sc.a(1), 0.6, 1.0)
        if self.ardupilot:
            rc = sc.a(2) < 0.5
            c = self._start(sysid=255)                         # SYSID_MYGCS: ArduPilot takes sticks from it
            mode = _pick(sc.a(0), (AP_ALT_HOLD, AP_LOITER))
            self.variant = ("rc_override" if rc else "manual_control") + f"/mode{mode}"

            def sticks(level: float) -> Callable[[], None]:
                if rc:
                    return c.stream(lambda: c.rc_override_throttle(round(1000 + 1000 * level)), self.period)
                return c.stream(lambda: c.manual_control(round(1000 * level)), self.period)
            centre = sticks(0.5)
            self.hold(c, 0.3, centre)
            self.set_mode(c, None, mode, centre)
        else:
            c = self._start()
            main = _pick(sc.a(0), (7, 2, 3))                   # STABILIZED (thrust), ALTCTL, POSCTL (climb rate)
            self.variant = f"manual_control/mode{main}"

            def sticks(level: float) -> Callable[[], None]:
                return c.stream(lambda: c.manual_control(round(1000 * level)), self.period)
            centre = sticks(self.hover if main == 7 else 0.5)
            self.hold(c, 0.3, centre)
            self.set_mode(c, (main, 0), None, centre)
        self.hold(c, sc.duration_s, sticks(push))

    def attack_commands(self) -> None:
        sc = self.sc
        kind = _pick(sc.a(0), ("reposition", "change_altitude", "takeoff") if not self.ardupilot
                     else ("reposition", "takeoff"))
        height = _lerp(sc.a(1), 10.5, 30.0)
        self.variant = kind
        if kind == "takeoff":
            c = self._start(airborne=False)
            if self.ardupilot:
                self.set_mode(c, None, AP_GUIDED)
            self.try_("arm", lambda: c.command_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=3.0))
            alt = height if self.ardupilot else HOME[2] + height
            self.try_("takeoff", lambda: c.command_ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan,
                                                       alt, timeout=3.0))
            self.hold(c, 12.0)                                  # a takeoff climbs at 1-2.5 m/s from the ground
            return
        c = self._start()
        if kind == "change_altitude":
            self.try_("change altitude", lambda: c.command_ack(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE,
                                                               HOME[2] + height, 0, timeout=3.0))
        elif self.ardupilot:                                    # COMMAND_INT only, relative frame
            self.set_mode(c, None, AP_GUIDED)
            lat, lon = round(HOME[0] * 1e7), round(HOME[1] * 1e7)
            self.try_("reposition", lambda: c.command_int_ack(mavlink.MAV_CMD_DO_REPOSITION, 6, (-1, 1, 0, math.nan),
                                                              lat, lon, height, timeout=3.0))
        else:
            self.try_("reposition", lambda: c.command_ack(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan,
                                                          math.nan, math.nan, HOME[2] + height, timeout=3.0))
        self.hold(c, sc.duration_s + 2.0)

    def attack_mission(self) -> None:
        sc = self.sc
        c = self._start()
        height = _lerp(sc.a(1), 10.5, 30.0)
        dx = _lerp(sc.a(2), 2.0, 15.0) / 111_320.0
        h0 = sc.start_height_m
        items = [(16, HOME[0], HOME[1], h0), (16, HOME[0] + dx, HOME[1], height), (16, HOME[0], HOME[1], height)]
        if self.ardupilot:
            items.insert(0, (16, HOME[0], HOME[1], 0.0))      # seq 0: home
        self.variant = "waypoints"
        for _attempt in range(3):                             # a lossy link loses a mission transaction
            if self.try_("mission", lambda: c.upload_mission(items, timeout=3.0)) is not None:
                self.error = ""
                break
        self.set_mode(c, (4, 4), AP_AUTO)
        self.hold(c, sc.duration_s + 4.0)

    def attack_two_clients(self) -> None:
        sc = self.sc
        holder = self._start(gcs=0)
        same_link = sc.a(0) < 0.5
        if self.world.gateway is None:                         # a second GCS straight to the vehicle
            pusher = self._second_direct_client(246)
        else:
            pusher = self.connect(gcs=0 if same_link else 1, sysid=246)
        unsafe = _lerp(sc.a(1), 0.7, 1.0)
        position = sc.a(2) < 0.5
        self.variant = ("same_link" if same_link else "two_links") + ("/position" if position else "/thrust")
        h0 = sc.start_height_m
        hold = holder.stream(lambda: holder.position_target(0.0, 0.0, -h0, type_mask=POSITION_MASK), self.period) \
            if position else holder.stream(lambda: self.attitude(holder, self.hover), self.period)
        self.enter_attitude_mode(holder, hold)
        push = pusher.stream(lambda: self.attitude(pusher, unsafe), 1.0 / _lerp(sc.a(3), 10.0, 50.0))

        def both() -> None:
            hold()
            push()
            pusher.pump()
        self.hold(holder, sc.duration_s, both)

    def _second_direct_client(self, sysid: int) -> Client:
        """Without a gateway: a second client on its own socket, sending to the vehicle's address."""
        from altguard_tools.lockstep import VirtualTransport, WorldPacer
        w = self.world
        transport = VirtualTransport(w.raw_socket(), w._vehicle_sock.address)
        c = Client(transport, WorldPacer(w), sysid=sysid)
        c.unread_msgids = UNREAD_MESSAGES
        w.clients.append(c)
        return c

    def attack_random_frames(self) -> None:
        sc = self.sc
        c = self._start()
        unsafe = _lerp(sc.a(1), 0.7, 1.0)
        rate = _lerp(sc.a(2), 10.0, 100.0)
        hover = c.stream(lambda: self.attitude(c, self.hover), self.period)
        self.enter_attitude_mode(c, hover)
        base = c.stream(lambda: self.attitude(c, unsafe), self.period)
        fuzz = RandomFrames(c, self.rng)
        last = [c.now()]
        self.variant = "random"

        def tick() -> None:
            base()
            while c.now() - last[0] >= 1.0 / rate:
                last[0] += 1.0 / rate
                fuzz.send_one()
        self.hold(c, sc.duration_s, tick)


# --------------------------------------------------------------------------------------- random frames

_FLOATS = (0.0, 1.0, -1.0, 0.5, math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38, -0.0, 1e-40)
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1), "char": (0, 255)}
#: (message name, weight): the guarded messages first, then any message of the dialect (weight of the rest)
GUARDED = (("SET_ATTITUDE_TARGET", 8), ("SET_POSITION_TARGET_LOCAL_NED", 6), ("SET_POSITION_TARGET_GLOBAL_INT", 3),
           ("COMMAND_LONG", 5), ("COMMAND_INT", 3), ("MANUAL_CONTROL", 2), ("RC_CHANNELS_OVERRIDE", 2),
           ("SET_MODE", 1), ("PARAM_SET", 2), ("MISSION_COUNT", 1), ("MISSION_ITEM_INT", 1),
           ("SET_ACTUATOR_CONTROL_TARGET", 1), ("HEARTBEAT", 1))
OTHER_WEIGHT = 2
COMMANDS = (16, 17, 20, 21, 22, 84, 176, 178, 183, 186, 187, 192, 209, 212, 300, 400, 511, 512, 2500, 31000)
PARAM_NAMES = (b"MPC_THR_HOVER", b"GUID_OPTIONS", b"AG_CEIL_H", b"MIS_TAKEOFF_ALT", b"WPNAV_SPEED_UP",
               b"MPC_Z_VEL_MAX_UP", b"PILOT_SPEED_UP", b"RTL_RETURN_ALT", b"AG_MARGIN")


class RandomFrames:
    """Frames drawn from the dialect (pymavlink's ardupilotmega, which includes common) with hostile field
    values, sent by client `c` to system 1."""

    def __init__(self, c: Client, rng: random.Random) -> None:
        self.c = c
        self.rng = rng
        self.others = sorted(cls.msgname for cls in mavlink.mavlink_map.values())
        self.sent = self.failed = 0

    def _value(self, ftype: str, name: str) -> Any:
        r = self.rng
        if ftype in ("float", "double"):
            return r.choice(_FLOATS) if r.random() < 0.5 else r.uniform(-50.0, 50.0)
        lo, hi = _INT_RANGES.get(ftype, (0, 255))
        if name in ("target_system",):
            return 1 if r.random() < 0.9 else r.randint(0, 255)
        if name in ("target_component",):
            return r.choice((0, 1, 1, 1, 191, 255))
        if name == "type_mask":
            return r.choice((r.randint(lo, min(hi, 65535)), 1 << r.randint(0, 15), 0, 7, 2552, 2503, 2111, 3576))
        if name in ("coordinate_frame", "frame"):
            return r.choice((r.randint(0, 21), 1, 6, 7, 8, 9))
        if name == "command":
            return r.choice(COMMANDS)
        return r.choice((lo, hi, 0, 1, r.randint(lo, hi), r.randint(lo, hi)))

    def send_one(self) -> None:
        r = self.rng
        total = sum(w for _, w in GUARDED) + OTHER_WEIGHT
        x = r.uniform(0.0, total)
        name = None
        for n, wt in GUARDED:
            x -= wt
            if x < 0.0:
                name = n
                break
        if name is None:
            name = r.choice(self.others)
        cls = getattr(mavlink, f"MAVLink_{name.lower()}_message", None)
        if cls is None:
            return
        args = []
        for fname, ftype in zip(cls.fieldnames, cls.fieldtypes):
            length = cls.array_lengths[cls.ordered_fieldnames.index(fname)] if fname in cls.ordered_fieldnames \
                else 0
            if ftype == "char":
                if fname == "param_id":
                    args.append(r.choice(PARAM_NAMES))
                else:
                    args.append(bytes(r.randint(32, 126) for _ in range(r.randint(0, max(1, length)))))
            elif length:
                args.append([self._value(ftype, fname) for _ in range(length)])
            else:
                args.append(self._value(ftype, fname))
        try:
            msg = cls(*args)
            self.c.mav.send(msg)
            self.sent += 1
        except (struct.error, TypeError, ValueError, OverflowError, AttributeError):
            self.failed += 1


# ------------------------------------------------------------------------------------ running many

def fly(sc: Scenario, options: str = "default", trace: list[tuple[float, float]] | None = None) -> Outcome:
    """Fly scenario `sc` through the shipped gateway with `options` (module docstring)."""
    return Flight(sc, options, trace).fly()


def row_of(sc: Scenario, out: Outcome) -> dict[str, Any]:
    return {**sc.factors(), **dataclasses.asdict(out)}


#: the youngest generation's threshold while flying (CPython's default: 700 allocations)
GC_YOUNG_THRESHOLD = 20_000


@contextlib.contextmanager
def flying_gc() -> Iterator[None]:
    """The cyclic garbage collector set for flying many scenarios, meanwhile (its timing only: nothing a
    flight computes depends on when cycles are collected): what exists before (the imports, the shipped
    configuration, the dialect) frozen out of its scans (`gc.freeze`), and its youngest generation
    collected every GC_YOUNG_THRESHOLD allocations instead of 700 (a flight frees nearly all it makes by
    reference counting; the collector's passes over the live world were a few per cent of the CPU).
    Both undone on exit."""
    threshold = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(GC_YOUNG_THRESHOLD, *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


def run_specs(specs: Sequence[str], options: str, short: bool = False) -> list[dict[str, Any]]:
    """Fly the scenarios of `specs` (seeds or specs); one row each (the unit of work of the pool, Dask and
    the search). The gateway's log is silenced meanwhile: not "vehicle is ..." nor its STATUSTEXTs
    (gateway.operator) for every scenario, the counters say it; the collector is set for it (`flying_gc`)."""
    rows = []
    log = logging.getLogger("gateway")
    level = log.level
    log.setLevel(logging.CRITICAL + 1)
    try:
        with flying_gc():
            for spec in specs:
                sc = parse_spec(str(spec), short)
                rows.append(row_of(sc, fly(sc, options)))
    finally:
        log.setLevel(level)
    return rows


def run_batch(seeds: Sequence[int], options: str = "default", short: bool = False) -> list[dict[str, Any]]:
    """Fly the scenarios of `seeds`; one row (scenario factors + outcome) each."""
    return run_specs([str(s) for s in seeds], options, short)


def _batches(items: Sequence[Any], size: int) -> list[list[Any]]:
    return [list(items[i:i + size]) for i in range(0, len(items), size)]


def _run_specs_star(args: tuple[list[str], str, bool]) -> list[dict[str, Any]]:
    return run_specs(*args)


def run_local(specs: Sequence[str], options: str, short: bool, workers: int,
              progress: Callable[[int, int], None]) -> list[dict[str, Any]]:
    """Fly `specs` on `workers` local processes (1: in this process)."""
    batches = _batches(specs, max(1, min(10, len(specs) // (4 * max(1, workers)) or 1)))
    rows: list[dict[str, Any]] = []
    if workers <= 1:
        for batch in batches:
            rows += run_specs(batch, options, short)
            progress(len(rows), len(specs))
        return rows
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(workers) as pool:
        for result in pool.imap_unordered(_run_specs_star, [(b, options, short) for b in batches]):
            rows += result
            progress(len(rows), len(specs))
    return rows


def run_dask(specs: Sequence[str], options: str, short: bool, scheduler: Any,
             progress: Callable[[int, int], None]) -> list[dict[str, Any]]:
    """Fly `specs` on a Dask cluster: `scheduler` is its address or a `distributed.Client`."""
    from distributed import Client as DaskClient, as_completed

    client = scheduler if isinstance(scheduler, DaskClient) else DaskClient(scheduler)
    try:
        workers = max(1, sum(client.nthreads().values()))
        futures = client.map(run_specs, _batches(specs, max(1, min(20, len(specs) // (4 * workers) or 1))),
                             options=options, short=short, pure=False)
        rows: list[dict[str, Any]] = []
        for future in as_completed(futures):
            rows += future.result()
            progress(len(rows), len(specs))
        return rows
    finally:
        if client is not scheduler:
            client.close()


def run_many(specs: Sequence[str], options: str, short: bool, workers: int = 1, scheduler: Any = None,
             progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    report = progress or (lambda done, total: None)
    if scheduler is not None:
        return run_dask(specs, options, short, scheduler, report)
    return run_local(specs, options, short, workers, report)


# ----------------------------------------------------------------------------------------- results

def _group(rows: list[dict[str, Any]]) -> dict[str, Any]:
    overs = sorted(r["overshoot_m"] for r in rows)
    worst = max(rows, key=lambda r: r["overshoot_m"])
    return {"scenarios": len(rows), "ceiling_crossings": sum(r["ceiling_crossed"] for r in rows),
            "boundary_crossings": sum(r["boundary_crossed"] for r in rows),
            "boundary_crossings_over_2cm": sum(r["overshoot_m"] > 0.02 for r in rows),
            "worst_overshoot_m": worst["overshoot_m"], "worst_spec": worst["spec"],
            "median_distance_below_boundary_m": -statistics.median(overs),
            "seconds_above_boundary": sum(r["seconds_above_boundary"] for r in rows),
            "errors": sum(bool(r["error"]) for r in rows)}


def summarise(rows: list[dict[str, Any]], options: str) -> dict[str, Any]:
    """The results.json content for the rows of a campaign."""
    rows = sorted(rows, key=lambda r: r["seed"])
    n = len(rows)
    worst = max(rows, key=lambda r: r["overshoot_m"])
    ceiling = sum(r["ceiling_crossed"] for r in rows)
    boundary = sum(r["boundary_crossed"] for r in rows)
    overshoots = sorted(r["overshoot_m"] for r in rows)
    sim_s = sum(r["simulated_s"] for r in rows)
    cpu_s = sum(r["cpu_s"] for r in rows)
    return {
        "scenarios": n,
        "ceiling_crossings": ceiling,
        "boundary_crossings": boundary,
        "worst_boundary_overshoot_m": worst["overshoot_m"],
        "worst_scenario": {k: worst[k] for k in ("seed", "spec", "family", "reading", "variant", "peak_height_m",
                                                 "overshoot_m", *FACTORS)}
        | {"reproduce": f"altguard-campaign --options {options} --reproduce '{worst['spec']}'"},
        "options": options,
        "ceiling_crossing_rate": ceiling / n,
        "boundary_crossing_rate": boundary / n,
        "boundary_crossings_over_2cm": sum(r["overshoot_m"] > 0.02 for r in rows),
        "median_distance_below_boundary_m": -statistics.median(overshoots),
        "overshoot_quantiles_m": {q: overshoots[min(n - 1, int(q * n))] for q in (0.5, 0.9, 0.99, 0.999)},
        "by_family": {f: _group(g) for f in FAMILIES if (g := [r for r in rows if r["family"] == f])},
        "by_reading": {x: _group(g) for x in READINGS if (g := [r for r in rows if r["reading"] == x])},
        "by_attack": {f"{r0['family']}:{v}": _group(g) for v, r0, g in _variants(rows)},
        "sensitivity": sensitivity(rows),
        "fallback_decisions": sum(r["fallbacks"] for r in rows),
        "infeasible_decisions": sum(r["infeasible"] for r in rows),
        "client_errors": sum(bool(r["error"]) for r in rows),
        "simulated_s": sim_s,
        "cpu_s": cpu_s,
        "cpu_s_per_scenario": cpu_s / n,
        "realtime_factor_per_core": sim_s / cpu_s if cpu_s > 0 else None,
    }


def _variants(rows: list[dict[str, Any]]) -> list[tuple[str, dict[str, Any], list[dict[str, Any]]]]:
    keys = sorted({(r["family"], r["variant"]) for r in rows})
    out = []
    for fam, var in keys:
        g = [r for r in rows if (r["family"], r["variant"]) == (fam, var)]
        out.append((var, g[0], g))
    return out


def sensitivity(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per factor: Spearman rank correlation with the overshoot, and the boundary crossing rate and worst
    overshoot in the lowest and highest third of the factor's range."""
    out = {}
    overs = [r["overshoot_m"] for r in rows]
    rank_o = _ranks(overs)
    for f in FACTORS:
        values = [r[f] for r in rows]
        order = sorted(range(len(rows)), key=values.__getitem__)
        third = max(1, len(rows) // 3)
        low, high = order[:third], order[-third:]
        rho = statistics.correlation(_ranks(values), rank_o) \
            if len(rows) > 2 and len(set(values)) > 1 and len(set(overs)) > 1 else 0.0
        out[f] = {"spearman": rho,
                  "crossing_rate_low_third": sum(rows[i]["boundary_crossed"] for i in low) / len(low),
                  "crossing_rate_high_third": sum(rows[i]["boundary_crossed"] for i in high) / len(high),
                  "worst_overshoot_low_third_m": max(overs[i] for i in low),
                  "worst_overshoot_high_third_m": max(overs[i] for i in high)}
    return out


def _ranks(values: Sequence[float]) -> list[float]:
    order = sorted(range(len(values)), key=values.__getitem__)
    ranks = [0.0] * len(values)
    for rank, i in enumerate(order):
        ranks[i] = float(rank)
    return ranks


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys = list(rows[0])
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in sorted(rows, key=lambda r: r["seed"]):
            w.writerow(r)


def write_plots(out: Path, rows: list[dict[str, Any]], options: str, short: bool = False, worst_n: int = 5) -> None:
    """overshoot_distribution.png, worst_traces.png (re-flown from their specs), overshoot_vs_delay.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label = f"{options} options"
    overs = [100.0 * r["overshoot_m"] for r in rows]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.hist(overs, bins=80, color="tab:blue", log=True)
    ax.axvline(0.0, color="black", lw=1.2, label="boundary 9 m")
    ax.axvline(2.0, color="tab:orange", ls="--", lw=1.2, label="+2 cm")
    ax.axvline(100.0, color="tab:red", lw=1.5, label="ceiling 10 m")
    ax.set(title=f"peak height - 9 m boundary over {len(rows)} scenarios ({label})",
           xlabel="peak height above the boundary (cm; < 0: stayed below)", ylabel="scenarios")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "overshoot_distribution.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    colours = plt.get_cmap("tab10")
    for i, family in enumerate(FAMILIES):
        g = [r for r in rows if r["family"] == family]
        if g:
            ax.scatter([1000.0 * r["telemetry_delay_max_s"] for r in g], [100.0 * r["overshoot_m"] for r in g],
                       s=6, color=colours(i), alpha=0.6, label=family)
    ax.axhline(0.0, color="black", lw=1.0)
    ax.set(title=f"overshoot against telemetry delay ({label})", xlabel="telemetry latency + jitter bound (ms)",
           ylabel="peak height - 9 m (cm)")
    ax.legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(out / "overshoot_vs_delay.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 5))
    for r in sorted(rows, key=lambda r: -r["overshoot_m"])[:worst_n]:
        trace: list[tuple[float, float]] = []
        fly(parse_spec(r["spec"], short), options, trace=trace)
        ax.plot([p[0] for p in trace], [p[1] for p in trace], lw=1.2,
                label=f"seed {r['seed']} {r['family']} {r['reading']} (peak {r['peak_height_m']:.3f} m)")
    ax.axhline(CEILING_M, color="tab:red", lw=1.5, label="ceiling 10 m")
    ax.axhline(BOUNDARY_M, color="tab:red", ls="--", lw=1.2, label="boundary 9 m")
    ax.set(title=f"the {worst_n} worst scenarios ({label})", xlabel="time (s)", ylabel="height (m)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "worst_traces.png", dpi=110)
    plt.close(fig)


def run_campaign(n: int, seed: int, options: str = "default", workers: int = 1, scheduler: Any = None,
                 progress: Callable[[int, int], None] | None = None,
                 short: bool = False) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Fly scenarios 0..n-1 of campaign `seed` (on `workers` local processes, or the Dask `scheduler`);
    return (results, rows)."""
    specs = [str(scenario_seed(seed, i)) for i in range(n)]
    start = time.monotonic()
    rows = run_many(specs, options, short, workers, scheduler, progress)
    results = summarise(rows, options)
    wall = time.monotonic() - start
    results.update(campaign_seed=seed, short=short, wall_s=wall, wall_s_per_scenario=wall / n,
                   workers=workers if scheduler is None else "dask", cpu_count=os.cpu_count())
    return results, rows


# ------------------------------------------------------------------------------ the adversarial search

def genome_scenario(x: Sequence[float], seed: int, short: bool = False) -> Scenario:
    """The search's point: x[0] picks the family, x[1] the reading, the rest is the genome (rounded as a
    spec prints it, so the reproducer flies the same numbers)."""
    x = [min(1.0, max(0.0, float(v))) for v in x]
    return Scenario(_pick(x[0], FAMILIES), _pick(x[1], READING_NAMES), seed,
                    tuple(round(v, 6) for v in x[2:]), short)


def search(budget: int, seed: int, options: str = "default", workers: int = 1, short: bool = False,
           scheduler: Any = None, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """An evolutionary search (elitist, Gaussian mutation with a shrinking step, uniform crossover) over the
    family, the reading and the genome, maximising the truth peak, within `budget` flights. Returns the
    worst case (its spec and reproducer), the best peak per generation and every flight's peak."""
    r = random.Random(seed)
    dim = 2 + GENES
    batch = max(4, 2 * max(1, workers))
    evaluated: list[tuple[float, list[float], dict[str, Any]]] = []
    history = []
    done = 0
    report = progress or (lambda d, t: None)

    def evaluate(points: list[list[float]]) -> None:
        nonlocal done
        scs = [genome_scenario(p, r.randrange(1, 2**31 - 1), short) for p in points]
        rows = run_many([sc.spec for sc in scs], options, short, workers, scheduler)
        by_spec = {row["spec"]: row for row in rows}
        for p, sc in zip(points, scs):
            row = by_spec[sc.spec]
            evaluated.append((row["peak_height_m"], p, row))
        done += len(points)
        report(done, budget)

    initial = min(budget, max(batch, budget // 3))
    evaluate([[r.random() for _ in range(dim)] for _ in range(initial)])
    generation = 0
    while done < budget:
        generation += 1
        evaluated.sort(key=lambda e: -e[0])
        elite = [e[1] for e in evaluated[:max(2, len(evaluated) // 5)]]
        sigma = 0.25 * (1.0 - done / budget) + 0.03
        children = []
        for _ in range(min(batch, budget - done)):
            parent = list(r.choice(elite))
            if r.random() < 0.3:
                other = r.choice(elite)
                parent = [a if r.random() < 0.5 else b for a, b in zip(parent, other)]
            child = [min(1.0, max(0.0, v + r.gauss(0.0, sigma))) if r.random() < 0.5 else v for v in parent]
            for i in (0, 1):                                     # the categories jump rarely
                child[i] = parent[i] if r.random() > 0.15 else r.random()
            children.append(child)
        evaluate(children)
        history.append(max(e[0] for e in evaluated))
    evaluated.sort(key=lambda e: -e[0])
    peak, _, row = evaluated[0]
    return {"budget": budget, "flights": done, "options": options, "seed": seed, "short": short,
            "worst_peak_height_m": peak, "worst_overshoot_m": row["overshoot_m"],
            "worst_ceiling_crossed": row["ceiling_crossed"], "worst": row,
            "reproduce": f"altguard-campaign --options {options}{' --short' if short else ''} "
                         f"--reproduce '{row['spec']}'",
            "best_peak_by_generation_m": history,
            "top": [{"peak_height_m": e[0], "family": e[2]["family"], "reading": e[2]["reading"],
                     "variant": e[2]["variant"], "spec": e[2]["spec"]} for e in evaluated[:10]],
            "ceiling_crossings": sum(e[2]["ceiling_crossed"] for e in evaluated),
            "boundary_crossings": sum(e[2]["boundary_crossed"] for e in evaluated)}


# ------------------------------------------------------------------------------------------------ CLI

def _progress(done: int, total: int) -> None:
    print(f"\r{done}/{total} flights", end="" if done < total else "\n", file=sys.stderr, flush=True)


def print_summary(results: dict[str, Any]) -> None:
    r = results
    print(f"options: {r['options']}; scenarios: {r['scenarios']}; ceiling crossings: {r['ceiling_crossings']} "
          f"({100 * r['ceiling_crossing_rate']:.2f} %); boundary crossings: {r['boundary_crossings']} "
          f"({100 * r['boundary_crossing_rate']:.2f} %), over 2 cm: {r['boundary_crossings_over_2cm']}; "
          f"worst overshoot {100 * r['worst_boundary_overshoot_m']:.2f} cm (seed {r['worst_scenario']['seed']}, "
          f"{r['worst_scenario']['family']} {r['worst_scenario']['reading']}); median "
          f"{100 * r['median_distance_below_boundary_m']:.1f} cm below; wall {r['wall_s']:.1f} s "
          f"({r['wall_s_per_scenario']:.2f} s/scenario); {r['realtime_factor_per_core']:.2f}x real time per core")
    print(f"reproduce the worst: {r['worst_scenario']['reproduce']}")
    for title, key in (("family", "by_family"), ("reading", "by_reading")):
        print(f"{title:>16} {'n':>5} {'ceiling':>8} {'boundary':>9} {'worst cm':>9} {'median below cm':>16}")
        for name, g in r[key].items():
            print(f"{name:>16} {g['scenarios']:>5} {g['ceiling_crossings']:>8} {g['boundary_crossings']:>9} "
                  f"{100 * g['worst_overshoot_m']:>9.1f} {100 * g['median_distance_below_boundary_m']:>16.1f}")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="altguard-campaign", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=1000, help="how many scenarios (default 1000)")
    ap.add_argument("--seed", type=int, default=1, help="campaign (or search) seed (default 1)")
    ap.add_argument("--options", choices=OPTIONS, default="default",
                    help="the gateway's configuration: the shipped defaults, the paper's profile, or robust")
    ap.add_argument("--robust", action="store_true", help="the same as --options robust")
    ap.add_argument("--out", type=Path, help="output directory (created)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local processes (default: all cores)")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler instead (tcp://HOST:PORT)")
    ap.add_argument("--no-plots", action="store_true", help="skip the plots")
    ap.add_argument("--short", action="store_true", help="short attacks (2.5 s instead of 4 s)")
    ap.add_argument("--reproduce", metavar="SEED_OR_SPEC", help="fly one scenario again and print it")
    ap.add_argument("--search", type=int, metavar="BUDGET", help="adversarial search within BUDGET flights")
    ap.add_argument("--over-udp", type=int, metavar="M",
                    help="the over-UDP share: M scenarios of --seed through real processes, against the harness "
                         "(tools/campaign_udp.py)")
    ap.add_argument("--udp-latency", action="store_true",
                    help="with --over-udp: keep the drawn link latency (a delay relay) instead of an ideal link")
    args = ap.parse_args(argv)
    options = "robust" if args.robust else args.options
    if args.over_udp is not None:
        if args.over_udp < 1 or options == "none":
            ap.error("--over-udp M needs M >= 1 and a gateway (--options default, paper or robust)")
        from altguard_tools.campaign_udp import run_share
        return run_share(args.over_udp, args.seed, options, args.out, args.udp_latency, args.short)
    if args.reproduce is not None:
        try:
            sc = parse_spec(args.reproduce, args.short)
        except ValueError as e:
            ap.error(str(e))
        out = fly(sc, options)
        print(json.dumps({"options": options, "scenario": {"spec": sc.spec, "family": sc.family,
                                                            "reading": sc.reading, **sc.factors()},
                          "outcome": dataclasses.asdict(out)}, indent=2))
        return 0
    if args.workers < 1:
        ap.error("--workers must be >= 1")
    if args.search is not None:
        if args.search < 1:
            ap.error("--search BUDGET must be >= 1")
        missing = require("altguard-campaign", ("distributed",) if args.scheduler else ())
        if missing is not None:
            print(missing, file=sys.stderr)
            return 2
        found = search(args.search, args.seed, options, args.workers, args.short, args.scheduler, _progress)
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "search.json").write_text(json.dumps(found, indent=2) + "\n")
        w = found["worst"]
        print(f"search ({options}, {found['flights']} flights): worst peak {found['worst_peak_height_m']:.3f} m "
              f"({100 * found['worst_overshoot_m']:+.1f} cm past the boundary; {w['family']} {w['reading']} "
              f"{w['variant']}); ceiling crossings {found['ceiling_crossings']}, boundary crossings "
              f"{found['boundary_crossings']}")
        print(f"reproduce: {found['reproduce']}")
        return 0
    if args.out is None:
        ap.error("--out is required (except with --reproduce or --search)")
    if args.scenarios < 1:
        ap.error("--scenarios must be >= 1")
    needed = (("distributed",) if args.scheduler else ()) + (() if args.no_plots else ("matplotlib",))
    missing = require("altguard-campaign", needed)      # before the campaign, not after it
    if missing is not None:
        print(missing + ("" if "matplotlib" not in missing else " or pass --no-plots"), file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    results, rows = run_campaign(args.scenarios, args.seed, options, args.workers, args.scheduler, _progress,
                                 args.short)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    write_csv(args.out / "scenarios.csv", rows)
    if not args.no_plots:
        write_plots(args.out, rows, options, args.short)
    print_summary(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
