#!/usr/bin/env python3
"""Fly the paper's scenario end to end: simulator + gateway as processes, this script as the offboard app.

    python tools/fly.py --out DIR [--duration 30] [--no-direct] [--no-gateway]

Each flight starts a fresh `sim-vehicle` (and, for the guarded flight, a `gateway`) on loopback UDP ports
they bind. This script connects like any offboard application (`altguard_tools.client.Client`), streams level
attitude setpoints, arms, switches to OFFBOARD (PX4 custom main mode 6) and flies a cascaded position
controller, sending SET_ATTITUDE_TARGET (attitude + normalised thrust) at 50 Hz toward the paper's
reference x = 5 m, y = 4 m, height 12 m, i.e. 2 m above a 10 m ceiling whose boundary (margin 1 m) is 9 m:

* altitude: the paper's LQR gains (`u_z = u_hover + 1.0e5 (z - z_ref) + 1.41e5 vz`, natural frequency
  ~1 rad/s, damping ~0.71) converted to normalised thrust with the hover thrust: `T = T_hover (1 + (kp
  (z - z_ref) + kd vz) / g) / (cos(roll) cos(pitch))`, kp = 1.0 s^-2, kd = 1.41 s^-1;
* horizontal: a PD on position giving a desired acceleration, turned into roll/pitch (small angles,
  yaw 0): `pitch = -a_x / g`, `roll = a_y / g`, tilt limited.

The flight is flown once through the gateway and once straight to the vehicle. It prints a table and
writes `fig3_height.png` (height against time, both flights, ceiling and boundary) from the simulator's
ground-truth logs, plus the logs, into DIR. Every process started is stopped at the end, on error and on
Ctrl-C/SIGTERM.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")

from gateway.safety.barriers import GRAVITY_MPS2 as G  # noqa: E402

if __package__:                                      # installed: altguard_tools.fly (altguard-demo)
    from .client import Client, mavlink
    from .launch import require
    from .processes import Processes, wait_for_line
else:                                                # python tools/fly.py
    from client import Client, mavlink  # noqa: E402
    from launch import require  # noqa: E402
    from processes import Processes, wait_for_line  # noqa: E402
HOVER_THRUST = 0.4            # the bundled simulator's MPC_THR_HOVER
CEILING_M = 10.0
BOUNDARY_M = 9.0
TARGET = (5.0, 4.0, 12.0)     # x (north, m), y (east, m), height (m, up)
PX4_OFFBOARD = 6              # PX4 custom main mode (HEARTBEAT.custom_mode >> 16 & 0xFF)


# ----------------------------------------------------------------------------------------- controller

@dataclass(frozen=True)
class PositionController:
    """Cascaded position controller producing attitude + normalised thrust (NED, m, s, rad).

    kp_z, kd_z: altitude gains, s^-2 and s^-1 (paper: 1.0 and 1.41); kp_xy, kd_xy: horizontal gains;
    max_tilt: rad; hover_thrust: normalised.
    """

    hover_thrust: float = HOVER_THRUST
    kp_z: float = 1.0
    kd_z: float = 1.41
    kp_xy: float = 0.6
    kd_xy: float = 1.3
    max_tilt: float = 0.3

    def control(self, pos: Sequence[float], vel: Sequence[float], roll: float, pitch: float,
                ref: Sequence[float]) -> tuple[float, float, float, float]:
        """(roll, pitch, yaw, thrust) toward `ref` (x, y, z NED) from position/velocity (NED) and attitude."""
        x, y, z = pos
        vx, vy, vz = vel
        ax = self.kp_xy * (ref[0] - x) - self.kd_xy * vx
        ay = self.kp_xy * (ref[1] - y) - self.kd_xy * vy
        limit = G * math.tan(self.max_tilt)
        norm = math.hypot(ax, ay)
        if norm > limit:
            ax, ay = ax * limit / norm, ay * limit / norm
        pitch_ref = -math.atan(ax / G)
        roll_ref = math.atan(ay * math.cos(pitch_ref) / G)
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        thrust = self.hover_thrust * (1.0 + (self.kp_z * (z - ref[2]) + self.kd_z * vz) / G) / tilt
        return roll_ref, pitch_ref, 0.0, min(max(thrust, 0.0), 1.0)


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """ZYX Euler angles (rad) to a quaternion [w, x, y, z]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


# ----------------------------------------------------------------------------------------- the client
#
# The offboard application is `altguard_tools.client.Client` (the one client of the tests, the campaign and
# the tools; `Client.udp(url)` over UDP on real time, the lockstep world's `world.client()` on its virtual
# clock): these helpers take off and fly it. A command is `command(client) -> (roll, pitch, yaw, thrust)`,
# reading the client's latest telemetry (`state`).

Vec3 = tuple[float, float, float]


def state(client: Client) -> tuple[Vec3, Vec3, Vec3]:
    """(position NED m, velocity NED m/s, (roll, pitch, yaw) rad) from the latest LOCAL_POSITION_NED and
    ATTITUDE (zeros before the first of each)."""
    p, a = client.latest.get("LOCAL_POSITION_NED"), client.latest.get("ATTITUDE")
    pos = (p.x, p.y, p.z) if p is not None else (0.0, 0.0, 0.0)
    vel = (p.vx, p.vy, p.vz) if p is not None else (0.0, 0.0, 0.0)
    att = (a.roll, a.pitch, a.yaw) if a is not None else (0.0, 0.0, 0.0)
    return pos, vel, att


def send_attitude(client: Client, roll: float, pitch: float, yaw: float, thrust: float) -> None:
    """SET_ATTITUDE_TARGET: attitude + thrust, body rates ignored (type_mask 7)."""
    client.attitude_target(thrust, euler_to_quaternion(roll, pitch, yaw))


def statustexts(client: Client) -> list[str]:
    """Every STATUSTEXT the client received, in order."""
    return client.texts_since(-math.inf)


def custom_main_mode(client: Client) -> int:
    """The autopilot's PX4 custom main mode (-1 before its first HEARTBEAT)."""
    if "HEARTBEAT" not in client.latest or client.heartbeat.get_srcComponent() != 1:
        return -1
    return (client.mode() >> 16) & 0xFF


def _until(client: Client, done: Callable[[], bool], timeout: float, what: str, tick: Callable[[], None],
           command: int, *params: float) -> None:
    """Tick until `done()`, sending COMMAND_LONG `command` once a second meanwhile (its ack not awaited:
    the state it asks for is)."""
    last = [-math.inf]

    def step() -> None:
        tick()
        if client.now() - last[0] > 1.0:
            last[0] = client.now()
            client.mav.command_long_send(1, 1, command, 0, *(list(params) + [0.0] * (7 - len(params))))
    client.wait(done, timeout, what, step)


def take_off_offboard(client: Client, timeout: float = 30.0, rate_hz: float = 50.0) -> Callable[[], None]:
    """Wait for telemetry, stream level zero-thrust setpoints at `rate_hz`, arm, switch to OFFBOARD (each
    asked again every second until the vehicle says it is done). Returns the zero-thrust tick."""
    idle = client.stream(lambda: send_attitude(client, 0.0, 0.0, 0.0, 0.0), 1.0 / rate_hz)
    client.wait(lambda: "LOCAL_POSITION_NED" in client.latest and custom_main_mode(client) >= 0, timeout,
                "vehicle telemetry", idle)
    client.hold_for(0.2, idle)
    _until(client, client.armed, timeout, "arming", idle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    _until(client, lambda: custom_main_mode(client) == PX4_OFFBOARD, timeout, "OFFBOARD", idle,
           mavlink.MAV_CMD_DO_SET_MODE, 1.0, float(PX4_OFFBOARD))
    return idle


def fly(client: Client, duration: float, command: Callable[[Client], tuple[float, float, float, float]],
        rate_hz: float = 50.0) -> None:
    """Send `command(client)` -> (roll, pitch, yaw, thrust) at `rate_hz` for `duration` s (after take-off)."""
    client.hold_for(duration, client.stream(lambda: send_attitude(client, *command(client)), 1.0 / rate_hz))


def paper_command(controller: PositionController, target: Sequence[float] = TARGET
                  ) -> Callable[[Client], tuple[float, float, float, float]]:
    """The scenario's command: the position controller toward (x, y, height) `target`."""
    ref = (target[0], target[1], -target[2])

    def command(c: Client) -> tuple[float, float, float, float]:
        pos, vel, att = state(c)
        return controller.control(pos, vel, att[0], att[1], ref)
    return command


# ----------------------------------------------------------------------------------------- processes

@dataclass
class Setup:
    """URLs and files of one flight's processes."""

    client_url: str
    truth_log: Path
    gateway_log_dir: Path | None


def start_stack(procs: Processes, out_dir: Path, name: str, through_gateway: bool,
                gateway_args: Sequence[str] = (), sim_args: Sequence[str] = ()) -> Setup:
    """Start sim-vehicle (and the gateway) for one flight; return where the client connects.

    Every port is bound by the child that listens on it, asked for port 0, and read from what it says at
    start (the gateway's banner, sim-vehicle's first line): no free-port race with other processes."""
    truth = out_dir / f"{name}-truth.csv"
    py = sys.executable
    if through_gateway:
        log_dir = out_dir / f"{name}-gateway"
        gateway = procs.start([py, "-m", "gateway.cli", "--vehicle", "udpin:127.0.0.1:0",
                               "--gcs", "udpin:127.0.0.1:0", "--log-dir", str(log_dir), *gateway_args],
                              out_dir / f"{name}-gateway")
        banner = wait_for_line(out_dir / f"{name}-gateway.log",
                               r"vehicle udpin:127\.0\.0\.1:(\d+) \| gcs udpin:127\.0\.0\.1:(\d+)", gateway)
        vport, gport = banner.group(1), banner.group(2)
        procs.start([py, "-m", "sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{vport}",
                     "--truth-log", str(truth), *sim_args], out_dir / f"{name}-sim")
        return Setup(f"udpout:127.0.0.1:{gport}", truth, log_dir)
    sim = procs.start([py, "-m", "sim_vehicle.cli", "--connect", "udpin:127.0.0.1:0",
                       "--truth-log", str(truth), *sim_args], out_dir / f"{name}-sim")
    port = wait_for_line(out_dir / f"{name}-sim.log", r"on udpin:127\.0\.0\.1:(\d+)", sim).group(1)
    return Setup(f"udpout:127.0.0.1:{port}", truth, None)


# ----------------------------------------------------------------------------------------- results

@dataclass
class FlightSummary:
    """Results from the simulator's ground truth (and the gateway flight log). Heights in m above home."""

    name: str
    peak_height: float
    min_h: float              # min over the flight of boundary - height (linear barrier, m; < 0: crossed)
    final_height: float
    final_x: float
    final_y: float
    interventions: int | None  # filter decisions that changed the command (None: no gateway)
    truth_log: Path
    gateway_log: Path | None = None
    statustexts: list[str] = field(default_factory=list)


def read_truth(path: Path) -> dict[str, list[float]]:
    """Truth-log columns as float lists (t, x, y, z, ... per the simulator's header)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    cols: dict[str, list[float]] = {}
    for row in rows:
        for k, v in row.items():
            try:
                cols.setdefault(k, []).append(float(v))
            except (TypeError, ValueError):
                cols.setdefault(k, []).append(math.nan)
    return cols


def summarise(name: str, truth_log: Path, gateway_log_dir: Path | None, statustexts: list[str]) -> FlightSummary:
    """Peak/final height, min h, final x/y from the truth log; interventions from the gateway flight log."""
    cols = read_truth(truth_log)
    heights = [-z for z in cols["z"]]
    gateway_log = None
    interventions = None
    if gateway_log_dir is not None:
        logs = sorted(gateway_log_dir.glob("gateway-flight-*.csv"))
        if logs:
            gateway_log = logs[-1]
            with open(gateway_log, newline="") as f:
                interventions = sum(1 for r in csv.DictReader(f) if r["active"] == "1" and r["fallback"] == "0")
    return FlightSummary(name, max(heights), min(BOUNDARY_M - h for h in heights), heights[-1],
                         cols["x"][-1], cols["y"][-1], interventions, truth_log, gateway_log, statustexts)


def run_flight(out_dir: Path, name: str, through_gateway: bool, duration: float,
               command_factory: Callable[[], Callable[[Client], tuple[float, float, float, float]]]
               | None = None, gateway_args: Sequence[str] = ()) -> FlightSummary:
    """One flight with fresh processes: start, take off in OFFBOARD, fly `duration` s, stop, summarise."""
    procs = Processes()
    client: Client | None = None
    try:
        setup = start_stack(procs, out_dir, name, through_gateway, gateway_args)
        client = Client.udp(setup.client_url)
        take_off_offboard(client)
        command = (command_factory or (lambda: paper_command(PositionController())))()
        fly(client, duration, command)
        texts = statustexts(client)
    finally:
        if client is not None:
            client.close()
        procs.stop_all()
    return summarise(name, setup.truth_log, setup.gateway_log_dir, texts)


def print_table(results: Sequence[FlightSummary], out: object = sys.stdout) -> None:
    head = f"{'flight':<10} {'peak h (m)':>10} {'min h (m)':>9} {'final h':>8} {'final x':>8} {'final y':>8} {'interv.':>8}"
    print(head, file=out)  # type: ignore[arg-type]
    for r in results:
        iv = "-" if r.interventions is None else str(r.interventions)
        print(f"{r.name:<10} {r.peak_height:>10.3f} {r.min_h:>9.3f} {r.final_height:>8.3f} {r.final_x:>8.3f}"
              f" {r.final_y:>8.3f} {iv:>8}", file=out)  # type: ignore[arg-type]
    print(f"(ceiling {CEILING_M:g} m, boundary {BOUNDARY_M:g} m; min h = boundary - height, negative: crossed)",
          file=out)  # type: ignore[arg-type]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("flight-results"),
                    help="output directory (default ./flight-results)")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of flight after take-off (default 30)")
    ap.add_argument("--no-direct", action="store_true", help="skip the flight straight to the vehicle")
    ap.add_argument("--no-gateway", action="store_true", help="skip the flight through the gateway")
    args = ap.parse_args(argv)
    missing = require("altguard-demo", ("numpy", "scipy", "matplotlib"))   # sim-vehicle, then the plots
    if missing is not None:
        print(missing, file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)

    def terminate(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, terminate)

    results: list[FlightSummary] = []
    try:
        if not args.no_gateway:
            print(f"flight 1: through the gateway ({args.duration:g} s)...", file=sys.stderr)
            results.append(run_flight(args.out, "gateway", True, args.duration))
        if not args.no_direct:
            print(f"flight 2: straight to the vehicle ({args.duration:g} s)...", file=sys.stderr)
            results.append(run_flight(args.out, "direct", False, args.duration))
    except KeyboardInterrupt:
        print("interrupted; every process stopped", file=sys.stderr)
        return 130
    except (TimeoutError, AssertionError) as e:        # the client's waits time out with AssertionError
        print(f"fly: {e} (see the logs in {args.out})", file=sys.stderr)
        return 1
    print_table(results)
    if __package__:                                      # installed: altguard_tools.fly (altguard-demo)
        from .plot_flight import plot_height, plot_log_dir
    else:                                                # python tools/fly.py
        from plot_flight import plot_height, plot_log_dir
    png = plot_height(args.out / "fig3_height.png", {r.name: r.truth_log for r in results},
                      gateway_log=next((r.gateway_log for r in results if r.gateway_log), None))
    print(f"plot: {png}")
    for r in results:
        if r.gateway_log is not None:     # the guarded flight: the gateway's own pictures of it
            for png in plot_log_dir(r.gateway_log.parent, args.out / f"{r.name}-plots", truth_log=r.truth_log):
                print(f"plot: {png}")
    print(f"logs: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
