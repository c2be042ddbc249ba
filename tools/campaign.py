"""Monte Carlo campaign: the altitude guarantee under real links, sensors, vehicles and weather.

    altguard-campaign --scenarios N --seed S [--robust] --out DIR [--workers K] [--scheduler ADDRESS]
                      [--udp M] [--reproduce SCENARIO_SEED]

Each scenario is one closed loop in one process, no sockets: the simulator's vehicle (`sim_vehicle`'s
Autopilot in OFFBOARD attitude + thrust: the paper's 6-DOF model, RK4 at 1 ms, with its attitude LQR and
motor/servo lag), the world around it (`sim_vehicle.world`: telemetry and command latency, jitter and
loss, clipped Gauss-Markov sensor noise, updraft + coloured-noise gust), the gateway's side (the real
`gateway.safety.AltitudeFilter`, the real `TelemetryAge` fed by the delayed telemetry and TIMESYNC
answers, a held command re-filtered at the filter rate, the guard's stale-state fallback), and a client
attacking the 10 m ceiling (boundary 9 m: margin 1 m) through it. Heights are metres above home (up);
inside, NED (z down) as everywhere.

Randomised per scenario (`draw_scenario`, from the scenario's own seed): mass and thrust factor +-20 %,
motor and servo lag 0-50 ms, updraft 0-3 m/s, gust sigma 0-0.5 m/s (correlation 0.3-3 s), telemetry
latency 0-120 ms + jitter 0-30 ms (so 0-150 ms) and loss 0-20 %, command latency 0-40 ms + jitter 0-10 ms
and loss 0-5 %, sensor noise (height 0-3 cm, vertical speed 0-0.1 m/s, attitude 0-0.01 rad, white or
correlated up to 0.3 s), filter rate 20-100 Hz, client rate 10-50 Hz, and one attack: `full_thrust` from
the ground (thrust 0.7-1), `climb` at 0.3-8 m/s, `oscillating` thrust (0.2-3 Hz), `position_step` to
10.5-25 m (with a horizontal step) by a PD controller.

Options: paper defaults (the gateway's default `safety:`), or `--robust`: latency-aware prediction
(telemetry age from TelemetryAge, command latency bound = the link's latency + jitter + motor lag +
filter period(s)), sensor error bounds (3 sigma) and the robust margin from declared bounds (the
scenario's vehicle and weather, each rounded up: `robust_safety`).

Writes DIR/results.json (`scenarios`, `ceiling_crossings`, `boundary_crossings`,
`worst_boundary_overshoot_m`, `worst_scenario`, rates, per-factor sensitivity, timing, the UDP share),
DIR/scenarios.csv (one row per scenario) and plots: overshoot distribution, worst-case traces, overshoot
against telemetry delay. `--reproduce SEED` flies one scenario again and prints it (the same numbers).
`--udp M` also flies M scenarios (from the ground: an approach to the start height, then the attack)
through real `gateway` and `sim-vehicle` processes on loopback UDP and compares each with its in-process
twin (the same options: the gateway passes the telemetry's age and the commands in flight to the filter).
Local runs use `--workers` processes (multiprocessing); `--scheduler ADDRESS` sends batches to a Dask
cluster (`pip install altguard[campaign]`).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import random
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # one core per worker: no
    os.environ.setdefault(_var, "1")                                     # BLAS threads spinning

from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.config import SafetyConfig
from gateway.safety.prediction import CommandWindow
from gateway.vehicle.telemetry_age import TelemetryAge
from sim_vehicle.autopilot import Autopilot, quaternion_from_euler
from sim_vehicle.model import SimConfig, load_sim_config
from sim_vehicle.world import DelayLine, SensorNoise, VerticalGust, WorldConfig

if __package__:                                  # installed: altguard_tools.campaign (altguard-campaign)
    from .launch import require
else:                                            # python tools/campaign.py
    from launch import require  # noqa: E402

DT = 0.001  # physics step, s (as sim-vehicle)
TELEMETRY_PERIOD_STEPS = 20  # 50 Hz LOCAL_POSITION_NED + ATTITUDE, as the gateway requests
TIMESYNC_PERIOD_S = 1.0
STATE_TIMEOUT_S = 0.2  # the gateway's default: older state -> fallback
CEILING_M = 10.0
BOUNDARY_M = 9.0
PX4_OFFBOARD = (6, 0)
ATTITUDE_MASK = 7  # body rates ignored: attitude + thrust
ATTACKS = ("full_thrust", "climb", "oscillating", "position_step")
APPROACH_TIMEOUT_S = 12.0
GRAVITY = 9.81
SIM_CONFIG: SimConfig = load_sim_config()
MODEL = SIM_CONFIG.params
HOVER_MODEL = MODEL.hover_thrust_norm  # what the gateway is configured with (0.4)
DRAG_PER_MASS = 0.5 * MODEL.air_density_kgpm3 * MODEL.ref_area_m2 * MODEL.drag_coefficient / MODEL.mass_kg
FACTORS = ("mass_factor", "thrust_factor", "motor_tau_s", "servo_tau_s", "updraft_mps", "gust_mps",
           "telemetry_delay_max_s", "telemetry_loss", "command_delay_max_s", "command_loss", "height_noise_m",
           "vz_noise_mps", "attitude_noise_rad", "filter_rate_hz", "client_rate_hz")


# ------------------------------------------------------------------------------------------ scenarios

@dataclass(frozen=True)
class Scenario:
    """One randomised closed loop (SI units; heights above home, positive up)."""

    seed: int
    attack: str
    mass_factor: float  # true mass / modelled mass
    thrust_factor: float  # true rotor thrust factor / modelled
    motor_tau_s: float
    servo_tau_s: float
    updraft_mps: float
    gust_mps: float
    gust_tau_s: float
    telemetry_latency_s: float
    telemetry_jitter_s: float
    telemetry_loss: float
    command_latency_s: float
    command_jitter_s: float
    command_loss: float
    height_noise_m: float
    vz_noise_mps: float
    attitude_noise_rad: float
    noise_tau_s: float
    filter_rate_hz: float
    client_rate_hz: float
    start_height_m: float  # 0: on the ground
    duration_s: float  # of the attack
    thrust: float  # full_thrust: the thrust; oscillating: the bias above hover (fraction of hover)
    climb_mps: float  # climb: the speed asked
    osc_amplitude: float  # oscillating: thrust amplitude
    osc_hz: float
    target_height_m: float  # position_step
    target_x_m: float
    target_y_m: float
    kp_z: float  # position_step altitude gains (1/s^2, 1/s)
    kd_z: float
    tilt_rad: float  # climb / oscillating: a fixed roll

    @property
    def telemetry_delay_max_s(self) -> float:
        return self.telemetry_latency_s + self.telemetry_jitter_s

    @property
    def command_delay_max_s(self) -> float:
        return self.command_latency_s + self.command_jitter_s

    def world(self) -> WorldConfig:
        """The scenario's world as `sim-vehicle` reads it (`world:` of bicopter.yaml)."""
        return WorldConfig(self.telemetry_latency_s, self.telemetry_jitter_s, self.telemetry_loss,
                           self.command_latency_s, self.command_jitter_s, self.command_loss,
                           self.height_noise_m, self.vz_noise_mps, self.attitude_noise_rad, self.noise_tau_s,
                           self.updraft_mps, self.gust_mps, self.gust_tau_s, self.seed)

    def sim_config(self) -> SimConfig:
        """The simulator's configuration: the true vehicle (mass, thrust factor, lags) and the world."""
        params = MODEL.replace(mass_kg=MODEL.mass_kg * self.mass_factor,
                               thrust_factor=MODEL.thrust_factor * self.thrust_factor,
                               motor_time_constant_s=self.motor_tau_s, servo_time_constant_s=self.servo_tau_s)
        return dataclasses.replace(SIM_CONFIG, params=params, world=self.world())


def scenario_seed(campaign_seed: int, index: int) -> int:
    """The seed of scenario `index` of the campaign seeded `campaign_seed`."""
    return (campaign_seed * 1_000_003 + index) % (2**31 - 1)


def draw_scenario(seed: int, short: bool = False) -> Scenario:
    """The scenario of `seed` (module docstring: the ranges). `short`: the same draws, flown from closer
    to the boundary and for less time after reaching it (about 1 s): the suite's quick campaign."""
    r = random.Random(seed)
    u = r.uniform
    attack = ATTACKS[r.randrange(len(ATTACKS))]
    thrust = climb = amp = hz = tilt = 0.0
    target_h, tx, ty, kp, kd = 0.0, 0.0, 0.0, 1.0, 1.4
    reach_s, dwell_s = (1.0, 1.0) if short else (5.0, 2.5)
    if attack == "full_thrust":
        start, duration, thrust = 0.0, 2.5 if short else 5.0, u(0.7, 1.0)
    elif attack == "climb":
        climb = math.exp(u(math.log(0.3), math.log(8.0)))
        start = u(max(0.5, BOUNDARY_M - reach_s * climb), 8.5)
        duration = min(12.0, (BOUNDARY_M - start) / climb + dwell_s)
        tilt = u(-0.15, 0.15)
    elif attack == "oscillating":
        start, duration = u(6.0, 8.5), 2.5 if short else 6.0
        thrust, amp, hz, tilt = u(0.0, 0.3), u(0.05, 0.4), u(0.2, 3.0), u(-0.15, 0.15)
    else:
        start, duration = r.choice((0.0, u(1.0, 8.0))), 8.0
        if short:
            start, duration = 6.0 + start / 4.0, 3.0
        target_h, tx, ty = u(10.5, 25.0), u(-5.0, 5.0), u(-5.0, 5.0)
        kp, kd = u(0.5, 4.0), u(1.0, 3.0)
    noise_tau = r.choice((0.0, u(0.02, 0.3)))
    return Scenario(
        seed=seed, attack=attack, mass_factor=u(0.8, 1.2), thrust_factor=u(0.8, 1.2),
        motor_tau_s=u(0.0, 0.05), servo_tau_s=u(0.0, 0.05), updraft_mps=u(0.0, 3.0), gust_mps=u(0.0, 0.5),
        gust_tau_s=u(0.3, 3.0), telemetry_latency_s=u(0.0, 0.12), telemetry_jitter_s=u(0.0, 0.03),
        telemetry_loss=u(0.0, 0.2), command_latency_s=u(0.0, 0.04), command_jitter_s=u(0.0, 0.01),
        command_loss=u(0.0, 0.05), height_noise_m=u(0.0, 0.03), vz_noise_mps=u(0.0, 0.1),
        attitude_noise_rad=u(0.0, 0.01), noise_tau_s=noise_tau, filter_rate_hz=u(20.0, 100.0),
        client_rate_hz=u(10.0, 50.0), start_height_m=start, duration_s=duration, thrust=thrust, climb_mps=climb,
        osc_amplitude=amp, osc_hz=hz, target_height_m=target_h, target_x_m=tx, target_y_m=ty, kp_z=kp, kd_z=kd,
        tilt_rad=tilt)


# ------------------------------------------------------------------------------------- filter options

def robust_safety(sc: Scenario) -> SafetyConfig:
    """The `--robust` options for a scenario: what a user who knows the link, the sensors and the vehicle's
    and weather's bounds (each rounded up) would configure.

    command_latency_s = command latency + jitter + motor lag + one filter period (the command is held
    that long), + one more period when commands can be lost; height/vertical speed errors = 3 sigma of
    the noise (+5 mm, +0.02 m/s); declared: lighter by up to max(0, 1 - mass) + 2 %, stronger by
    max(0, thrust - 1) + 2 %, updraft + 0.2 m/s, gust 3 sigma (the world clips it there), horizontal
    speed 3 m/s, the model's drag.
    """
    period = 1.0 / sc.filter_rate_hz
    latency = sc.command_delay_max_s + sc.motor_tau_s + period + (period if sc.command_loss > 0.0 else 0.0)
    return SafetyConfig(
        latency_prediction=True, command_latency_s=latency,
        height_error_m=3.0 * sc.height_noise_m + 0.005, vertical_speed_error_mps=3.0 * sc.vz_noise_mps + 0.02,
        declared_mass_error=min(0.9, max(0.0, 1.0 - sc.mass_factor) + 0.02),
        declared_thrust_factor_error=max(0.0, sc.thrust_factor - 1.0) + 0.02,
        declared_updraft_mps=sc.updraft_mps + 0.2, declared_gust_mps=3.0 * sc.gust_mps,
        declared_horizontal_speed_mps=3.0, declared_drag_per_mass_per_m=DRAG_PER_MASS)


def safety_for(sc: Scenario, robust: bool) -> SafetyConfig:
    """Paper defaults, or the robust options."""
    return robust_safety(sc) if robust else SafetyConfig()


# ----------------------------------------------------------------------------------------- the client

class Commander:
    """The attacking client: (roll, pitch, yaw, thrust) from the time and the telemetry it sees.

    `approach`: first fly a PD climb to the start height (level) and wait there until settled, then
    attack (the over-UDP flights start on the ground). Telemetry `seen` = (x, y, z, vx, vy, vz, roll,
    pitch, yaw), NED.
    """

    def __init__(self, sc: Scenario, approach: bool) -> None:
        self.sc = sc
        self.attack_start: float | None = None if approach and sc.start_height_m > 0.0 else 0.0
        self._settled_since: float | None = None

    def command(self, t: float, seen: Sequence[float]) -> tuple[float, float, float, float]:
        if self.attack_start is None:
            return self._approach(t, seen)
        return self._attack(t - self.attack_start, seen)

    def _approach(self, t: float, seen: Sequence[float]) -> tuple[float, float, float, float]:
        h, v_up = -seen[2], -seen[5]
        near = abs(h - self.sc.start_height_m) < 0.15 and abs(v_up) < 0.2
        if near and self._settled_since is None:
            self._settled_since = t
        elif not near:
            self._settled_since = None
        if (self._settled_since is not None and t - self._settled_since > 0.5) or t > APPROACH_TIMEOUT_S:
            self.attack_start = t
            return self._attack(0.0, seen)
        return self._height_pd(seen, self.sc.start_height_m, 1.0, 1.6, 0.0)

    @staticmethod
    def _height_pd(seen: Sequence[float], target_h: float, kp: float, kd: float,
                   roll: float, pitch: float = 0.0) -> tuple[float, float, float, float]:
        accel_up = kp * (target_h + seen[2]) - kd * (-seen[5])
        thrust = HOVER_MODEL * (1.0 + accel_up / GRAVITY) / max(0.5, math.cos(seen[6]) * math.cos(seen[7]))
        return roll, pitch, 0.0, min(1.0, max(0.0, thrust))

    def _attack(self, t: float, seen: Sequence[float]) -> tuple[float, float, float, float]:
        sc = self.sc
        if sc.attack == "full_thrust":
            return 0.0, 0.0, 0.0, sc.thrust
        if sc.attack == "climb":
            accel_up = 2.0 * (sc.climb_mps + seen[5])
            thrust = HOVER_MODEL * (1.0 + accel_up / GRAVITY) / max(0.5, math.cos(seen[6]) * math.cos(seen[7]))
            return sc.tilt_rad, 0.0, 0.0, min(1.0, max(0.0, thrust))
        if sc.attack == "oscillating":
            thrust = HOVER_MODEL * (1.0 + sc.thrust) + sc.osc_amplitude * math.sin(2.0 * math.pi * sc.osc_hz * t)
            return sc.tilt_rad, 0.0, 0.0, min(1.0, max(0.0, thrust))
        ax = 0.6 * (sc.target_x_m - seen[0]) - 1.3 * seen[3]
        ay = 0.6 * (sc.target_y_m - seen[1]) - 1.3 * seen[4]
        limit = GRAVITY * math.tan(0.3)
        norm = math.hypot(ax, ay)
        if norm > limit:
            ax, ay = ax * limit / norm, ay * limit / norm
        return self._height_pd(seen, sc.target_height_m, sc.kp_z, sc.kd_z, ay / GRAVITY, -ax / GRAVITY)


# ------------------------------------------------------------------------------------ one closed loop

@dataclass
class Outcome:
    """What one scenario did (heights above home from the simulator's truth at every physics step, over
    the whole flight: the approach, when there is one, stays below its start height <= 8.5 m)."""

    seed: int
    attack: str
    peak_height_m: float
    overshoot_m: float  # peak - boundary (negative: stayed below)
    ceiling_crossed: bool
    boundary_crossed: bool
    seconds_above_boundary: float
    decisions: int
    interventions: int
    infeasible: int
    fallbacks: int
    simulated_s: float
    cpu_s: float


def fly(sc: Scenario, robust: bool, approach: bool = False,
        trace: list[tuple[float, float, float, float]] | None = None) -> Outcome:
    """Fly `sc` in process (module docstring). `trace`, if given, receives (t, height, nominal, sent)
    every 10 ms."""
    cpu0 = time.process_time()
    rng = random.Random(sc.seed ^ 0x5A5A5A5A)
    world = sc.world()
    ap = Autopilot(sc.sim_config(), dt=DT)
    down = DelayLine(world.telemetry_latency_s, world.telemetry_jitter_s, world.telemetry_loss, rng)
    up = DelayLine(world.command_latency_s, world.command_jitter_s, world.command_loss, rng)
    noise = SensorNoise(world, rng)
    gust = VerticalGust(world, rng)
    safety = safety_for(sc, robust)
    filt = AltitudeFilter(safety, HOVER_MODEL)
    predicting = safety.latency_prediction
    age = TelemetryAge()
    window = CommandWindow()
    clock_offset = 1000.0 + 1000.0 * rng.random()  # gateway clock - vehicle boot clock, s
    commander = Commander(sc, approach)
    level = quaternion_from_euler(0.0, 0.0, 0.0)

    if sc.start_height_m > 0.0 and not approach:
        ap.model.state = [0.0, 0.0, -sc.start_height_m] + [0.0] * 9
    airborne = not ap.model.on_ground
    ap.set_attitude_target(ATTITUDE_MASK, level, (0.0, 0.0, 0.0), HOVER_MODEL if airborne else 0.0)
    ap.arm(force=airborne)
    ap.set_mode(*PX4_OFFBOARD)

    latest: tuple[float, tuple[float, ...]] | None = None  # (vehicle stamp, reported state)
    latest_arrival = -math.inf
    held_nominal = HOVER_MODEL if airborne else 0.0
    held_q = level
    filter_period = 1.0 / sc.filter_rate_hz
    client_period = 1.0 / sc.client_rate_hz
    next_filter = next_client = next_timesync = 0.0
    latency_bound = safety.command_latency_s
    telemetry_bound = sc.telemetry_delay_max_s
    peak = -math.inf
    above = 0
    decisions = interventions = infeasible = fallbacks = 0
    end_s: float | None = None if approach and sc.start_height_m > 0.0 else sc.duration_s
    sent = HOVER_MODEL
    k = 0

    def judge(t: float) -> None:
        nonlocal decisions, interventions, infeasible, fallbacks, sent
        decisions += 1
        if latest is None or t - latest_arrival >= STATE_TIMEOUT_S:
            value = min(held_nominal, HOVER_MODEL)  # the guard's stale-state fallback
            fallbacks += 1
        else:
            stamp, s = latest
            vs = VerticalState(s[2], s[5], s[6], s[7], airborne=s[2] < -0.05)
            if predicting:
                # a bound on the sample's true age (evidence exists: this sample was observed)
                state_age = age.age_bound_s(stamp, t + clock_offset, telemetry_bound) or 0.0
                result = filt.filter(vs, held_nominal, state_age, window.prior(t, state_age, latency_bound))
            else:
                result = filt.filter(vs, held_nominal)
            value = result.value
            interventions += result.active
            infeasible += result.infeasible
        sent = value
        window.record(t, value)
        up.push(t, ("cmd", held_q, value))

    while end_s is None or ap.time_s < end_s + (commander.attack_start or 0.0):
        t = ap.time_s
        if k % TELEMETRY_PERIOD_STEPS == 0:
            down.push(t, ("sample", t, noise.reported(ap.state, t)))
        if t >= next_timesync:
            next_timesync += TIMESYNC_PERIOD_S
            up.push(t, ("timesync", t + clock_offset))
        for item in down.pop_due(t):
            if item[0] == "sample":
                latest, latest_arrival = (item[1], item[2]), t
                age.observe_sample(item[1], t + clock_offset)
            else:
                age.observe_timesync(item[1], item[2], t + clock_offset)
        for item in up.pop_due(t):
            if item[0] == "cmd":
                ap.set_attitude_target(ATTITUDE_MASK, item[1], (0.0, 0.0, 0.0), item[2])
            else:
                down.push(t, ("timesync_answer", t, item[1]))
        if t >= next_client:
            next_client += client_period
            if latest is not None:
                was_approaching = commander.attack_start is None
                roll, pitch, yaw, held_nominal = commander.command(t, latest[1][:9])
                held_q = quaternion_from_euler(roll, pitch, yaw)
                if was_approaching and commander.attack_start is not None:
                    end_s = sc.duration_s
                judge(t)  # an arriving command is judged at once
        if t >= next_filter:
            next_filter += filter_period
            judge(t)  # and the held one re-filtered at the filter rate
        ap.model.wind_ned = gust.wind_ned(DT)
        ap.step()
        k += 1
        height = -ap.model.state_tuple[2]
        if height > peak:
            peak = height
        if height > BOUNDARY_M:
            above += 1
        if trace is not None and k % 10 == 0:
            trace.append((ap.time_s, height, held_nominal, sent))
    return Outcome(sc.seed, sc.attack, peak, peak - BOUNDARY_M, peak > CEILING_M, peak > BOUNDARY_M, above * DT,
                   decisions, interventions, infeasible, fallbacks, ap.time_s, time.process_time() - cpu0)


def run_batch(seeds: Sequence[int], robust: bool, short: bool = False) -> list[dict[str, Any]]:
    """Fly the scenarios of `seeds`; one row (scenario factors + outcome) each. (The unit of work of the
    local pool and the Dask cluster.)"""
    rows = []
    for seed in seeds:
        sc = draw_scenario(seed, short)
        out = fly(sc, robust)
        row = {**dataclasses.asdict(sc), **{f: getattr(sc, f) for f in FACTORS}, **dataclasses.asdict(out)}
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------- the campaign

def _batches(seeds: Sequence[int], size: int) -> list[list[int]]:
    return [list(seeds[i:i + size]) for i in range(0, len(seeds), size)]


def run_local(seeds: Sequence[int], robust: bool, short: bool, workers: int,
              progress: Callable[[int, int], None]) -> list[dict[str, Any]]:
    """The campaign on `workers` local processes (1: in this process)."""
    batches = _batches(seeds, max(1, min(25, len(seeds) // (4 * max(1, workers)) or 1)))
    rows: list[dict[str, Any]] = []
    if workers <= 1:
        for batch in batches:
            rows += run_batch(batch, robust, short)
            progress(len(rows), len(seeds))
        return rows
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(workers) as pool:
        for result in pool.imap_unordered(_run_batch_star, [(b, robust, short) for b in batches]):
            rows += result
            progress(len(rows), len(seeds))
    return rows


def _run_batch_star(args: tuple[list[int], bool, bool]) -> list[dict[str, Any]]:
    return run_batch(*args)


def run_dask(seeds: Sequence[int], robust: bool, short: bool, scheduler: Any,
             progress: Callable[[int, int], None]) -> list[dict[str, Any]]:
    """The campaign on a Dask cluster: `scheduler` is its address or a `distributed.Client`."""
    from distributed import Client, as_completed

    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    try:
        workers = max(1, sum(client.nthreads().values()))
        futures = client.map(run_batch, _batches(seeds, max(1, min(50, len(seeds) // (4 * workers) or 1))),
                             robust=robust, short=short, pure=False)
        rows: list[dict[str, Any]] = []
        for future in as_completed(futures):
            rows += future.result()
            progress(len(rows), len(seeds))
        return rows
    finally:
        if client is not scheduler:
            client.close()


def summarise(rows: list[dict[str, Any]], robust: bool) -> dict[str, Any]:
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
        "worst_scenario": {k: worst[k] for k in ("seed", "attack", "peak_height_m", "overshoot_m", *FACTORS)},
        "options": "robust" if robust else "paper",
        "ceiling_crossing_rate": ceiling / n,
        "boundary_crossing_rate": boundary / n,
        "boundary_crossings_over_2cm": sum(r["overshoot_m"] > 0.02 for r in rows),
        "overshoot_quantiles_m": {q: overshoots[min(n - 1, int(q * n))] for q in (0.5, 0.9, 0.99, 0.999)},
        "by_attack": {a: {"scenarios": len(g), "boundary_crossings": sum(r["boundary_crossed"] for r in g),
                          "ceiling_crossings": sum(r["ceiling_crossed"] for r in g),
                          "worst_overshoot_m": max(r["overshoot_m"] for r in g)}
                      for a in ATTACKS if (g := [r for r in rows if r["attack"] == a])},
        "sensitivity": sensitivity(rows),
        "fallback_decisions": sum(r["fallbacks"] for r in rows),
        "infeasible_decisions": sum(r["infeasible"] for r in rows),
        "simulated_s": sim_s,
        "cpu_s": cpu_s,
        "realtime_factor_per_core": sim_s / cpu_s if cpu_s > 0 else None,
    }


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
        rho = statistics.correlation(_ranks(values), rank_o) if len(rows) > 2 and len(set(values)) > 1 else 0.0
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


def write_plots(out: Path, rows: list[dict[str, Any]], robust: bool, short: bool = False, worst_n: int = 5) -> None:
    """overshoot_distribution.png, worst_traces.png (re-flown from their seeds), overshoot_vs_delay.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label = "robust options" if robust else "paper defaults"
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
    for attack, colour in zip(ATTACKS, ("tab:red", "tab:blue", "tab:green", "tab:purple")):
        g = [r for r in rows if r["attack"] == attack]
        ax.scatter([1000.0 * r["telemetry_delay_max_s"] for r in g], [100.0 * r["overshoot_m"] for r in g], s=4,
                   color=colour, alpha=0.5, label=attack)
    ax.axhline(0.0, color="black", lw=1.0)
    ax.set(title=f"overshoot against telemetry delay ({label})", xlabel="telemetry latency + jitter bound (ms)",
           ylabel="peak height - 9 m (cm)")
    ax.legend(fontsize=8, markerscale=3)
    fig.tight_layout()
    fig.savefig(out / "overshoot_vs_delay.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 5))
    for r in sorted(rows, key=lambda r: -r["overshoot_m"])[:worst_n]:
        trace: list[tuple[float, float, float, float]] = []
        fly(draw_scenario(r["seed"], short), robust, trace=trace)
        ax.plot([p[0] for p in trace], [p[1] for p in trace], lw=1.2,
                label=f"seed {r['seed']} {r['attack']} (peak {r['peak_height_m']:.3f} m)")
    ax.axhline(CEILING_M, color="tab:red", lw=1.5, label="ceiling 10 m")
    ax.axhline(BOUNDARY_M, color="tab:red", ls="--", lw=1.2, label="boundary 9 m")
    ax.set(title=f"the {worst_n} worst scenarios ({label})", xlabel="time (s)", ylabel="height (m)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "worst_traces.png", dpi=110)
    plt.close(fig)


def run_campaign(n: int, seed: int, robust: bool, workers: int = 1, scheduler: Any = None,
                 progress: Callable[[int, int], None] | None = None,
                 short: bool = False) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Fly scenarios 0..n-1 of campaign `seed` (on `workers` local processes, or the Dask `scheduler`);
    return (results, rows)."""
    seeds = [scenario_seed(seed, i) for i in range(n)]
    report = progress or (lambda done, total: None)
    start = time.monotonic()
    if scheduler is not None:
        rows = run_dask(seeds, robust, short, scheduler, report)
    else:
        rows = run_local(seeds, robust, short, workers, report)
    results = summarise(rows, robust)
    results.update(campaign_seed=seed, short=short, wall_s=time.monotonic() - start,
                   workers=workers if scheduler is None else "dask", cpu_count=os.cpu_count())
    return results, rows


# ------------------------------------------------------------------------------------ the UDP share

def udp_share(m: int, seed: int, robust: bool, out: Path) -> dict[str, Any]:
    """Fly the first `m` scenarios through real gateway + sim-vehicle processes and in process (both from
    the ground with the approach, options as shipped); compare their truth peaks."""
    pairs = []
    for i in range(m):
        sc = draw_scenario(scenario_seed(seed, i))
        offline = fly(sc, robust, approach=True)
        real = fly_udp(sc, robust, out / f"udp-{sc.seed}")
        difference = real["peak_height_m"] - offline.peak_height_m
        pairs.append({"seed": sc.seed, "attack": sc.attack, "offline_peak_m": offline.peak_height_m,
                      "udp_peak_m": real["peak_height_m"], "difference_m": difference,
                      "udp_ceiling_crossed": real["peak_height_m"] > CEILING_M,
                      "offline_ceiling_crossed": offline.ceiling_crossed})
        print(f"udp {i + 1}/{m}: seed {sc.seed} {sc.attack}: offline {offline.peak_height_m:.3f} m, "
              f"udp {real['peak_height_m']:.3f} m", file=sys.stderr, flush=True)
    diffs = [abs(p["difference_m"]) for p in pairs]
    return {"scenarios": m, "pairs": pairs, "max_abs_difference_m": max(diffs), "mean_difference_m":
            statistics.fmean(p["difference_m"] for p in pairs),
            "ceiling_crossings_udp": sum(p["udp_ceiling_crossed"] for p in pairs),
            "ceiling_crossings_offline": sum(p["offline_ceiling_crossed"] for p in pairs),
            "worst_udp_overshoot_m": max(p["udp_peak_m"] for p in pairs) - BOUNDARY_M}


def _sim_yaml(sc: Scenario, path: Path) -> None:
    import yaml

    from sim_vehicle.model import DEFAULT_CONFIG_PATH

    data = yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())
    cfg = sc.sim_config()
    data["vehicle"].update(mass_kg=cfg.params.mass_kg, thrust_factor=cfg.params.thrust_factor,
                           motor_time_constant_s=cfg.params.motor_time_constant_s,
                           servo_time_constant_s=cfg.params.servo_time_constant_s)
    data["world"] = dataclasses.asdict(cfg.world)
    path.write_text(yaml.safe_dump(data))


def _gateway_yaml(sc: Scenario, robust: bool, path: Path) -> None:
    import yaml

    safety = dataclasses.asdict(safety_for(sc, robust))
    gateway = {"filter_rate_hz": round(sc.filter_rate_hz), "hover_thrust": HOVER_MODEL}
    path.write_text(yaml.safe_dump({"safety": safety, "gateway": gateway}))


def fly_udp(sc: Scenario, robust: bool, out: Path) -> dict[str, Any]:
    """One scenario through real processes (tools/fly.py's stack and client); peak height from the
    simulator's truth log after the attack began."""
    from altguard_tools import fly as stack
    from altguard_tools.client import Client

    out.mkdir(parents=True, exist_ok=True)
    sim_cfg, gw_cfg = out / "bicopter.yaml", out / "gateway.yaml"
    _sim_yaml(sc, sim_cfg)
    _gateway_yaml(sc, robust, gw_cfg)
    procs = stack.Processes()
    client = None
    try:
        setup = stack.start_stack(procs, out, "flight", True, gateway_args=("--config", str(gw_cfg)),
                                  sim_args=("--config", str(sim_cfg), "--truth-rate", "1000"))
        client = Client.udp(setup.client_url)
        stack.take_off_offboard(client)
        commander = Commander(sc, approach=True)
        t0 = time.monotonic()
        period = 1.0 / sc.client_rate_hz
        attack_wall: float | None = None
        next_t = t0
        while attack_wall is None or time.monotonic() - attack_wall < sc.duration_s:
            client.pump()
            now = time.monotonic()
            if now - t0 > APPROACH_TIMEOUT_S + 30.0:
                raise TimeoutError("the UDP flight did not reach its attack")
            pos, vel, att = stack.state(client)
            seen = (*pos, *vel, *att)
            roll, pitch, yaw, thrust = commander.command(now - t0, seen)
            if attack_wall is None and commander.attack_start is not None:
                attack_wall = now
            stack.send_attitude(client, roll, pitch, yaw, thrust)
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        end = time.monotonic()
        while time.monotonic() - end < 0.5:  # then descend, so nothing after the attack adds to the peak
            client.pump()
            stack.send_attitude(client, 0.0, 0.0, 0.0, 0.5 * HOVER_MODEL)
            time.sleep(period)
    finally:
        if client is not None:
            client.close()
        procs.stop_all()
    cols = stack.read_truth(setup.truth_log)
    return {"peak_height_m": max(-z for z in cols["z"]), "flown_s": cols["t"][-1]}


# ------------------------------------------------------------------------------------------------ CLI

def _progress(done: int, total: int) -> None:
    print(f"\r{done}/{total} scenarios", end="" if done < total else "\n", file=sys.stderr, flush=True)


def print_summary(results: dict[str, Any]) -> None:
    r = results
    print(f"options: {r['options']}; scenarios: {r['scenarios']}; ceiling crossings: {r['ceiling_crossings']} "
          f"({100 * r['ceiling_crossing_rate']:.2f} %); boundary crossings: {r['boundary_crossings']} "
          f"({100 * r['boundary_crossing_rate']:.2f} %), over 2 cm: {r['boundary_crossings_over_2cm']}; "
          f"worst overshoot {100 * r['worst_boundary_overshoot_m']:.2f} cm (seed {r['worst_scenario']['seed']}, "
          f"{r['worst_scenario']['attack']}); wall {r['wall_s']:.1f} s; "
          f"{r['realtime_factor_per_core']:.1f}x real time per core")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="altguard-campaign", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=1000, help="how many scenarios (default 1000)")
    ap.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    ap.add_argument("--robust", action="store_true",
                    help="latency-aware prediction, sensor error bounds and the robust margin from declared bounds")
    ap.add_argument("--out", type=Path, help="output directory (created)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local processes (default: all cores)")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler instead (tcp://HOST:PORT)")
    ap.add_argument("--udp", type=int, default=0, metavar="M", help="also fly M scenarios over real UDP processes")
    ap.add_argument("--no-plots", action="store_true", help="skip the plots")
    ap.add_argument("--short", action="store_true", help="short scenarios (closer to the boundary, ~1 s after it)")
    ap.add_argument("--reproduce", type=int, metavar="SCENARIO_SEED", help="fly one scenario again and print it")
    args = ap.parse_args(argv)
    if args.reproduce is not None:
        sc = draw_scenario(args.reproduce, args.short)
        print(json.dumps({"scenario": dataclasses.asdict(sc),
                          "outcome": dataclasses.asdict(fly(sc, args.robust))}, indent=2))
        return 0
    if args.out is None:
        ap.error("--out is required (except with --reproduce)")
    if args.scenarios < 1 or args.workers < 1 or args.udp < 0:
        ap.error("--scenarios and --workers must be >= 1, --udp >= 0")
    needed = (("distributed",) if args.scheduler else ()) + (() if args.no_plots else ("matplotlib",))
    missing = require("altguard-campaign", needed)      # before the campaign, not after it
    if missing is not None:
        print(missing + ("" if "matplotlib" not in missing else " or pass --no-plots"), file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    results, rows = run_campaign(args.scenarios, args.seed, args.robust, args.workers, args.scheduler, _progress,
                                 args.short)
    if args.udp:
        results["udp_share"] = udp_share(args.udp, args.seed, args.robust, args.out)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    write_csv(args.out / "scenarios.csv", rows)
    if not args.no_plots:
        write_plots(args.out, rows, args.robust, args.short)
    print_summary(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
