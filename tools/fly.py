#!/usr/bin/env python3
"""Fly the paper's scenario end to end: simulator + gateway as processes, this script as the offboard app.

    python tools/fly.py --out DIR [--duration 30] [--no-direct] [--no-gateway]

Each flight starts a fresh `sim-vehicle` (and, for the guarded flight, a `gateway`) on free loopback UDP
ports. This script connects with pymavlink like any offboard application, streams level attitude setpoints,
arms, switches to OFFBOARD (PX4 custom main mode 6) and flies a cascaded position controller, sending
SET_ATTITUDE_TARGET (attitude + normalised thrust) at 50 Hz toward the paper's reference x = 5 m,
y = 4 m, height 12 m, i.e. 2 m above a 10 m ceiling whose boundary (margin 1 m) is 9 m:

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
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gateway.safety.barriers import GRAVITY_MPS2 as G  # noqa: E402

if __package__:                                      # installed: altguard_tools.fly (altguard-demo)
    from .launch import require
    from .processes import Processes, wait_for_line
else:                                                # python tools/fly.py
    from launch import require  # noqa: E402
    from processes import Processes, wait_for_line  # noqa: E402
HOVER_THRUST = 0.4            # the bundled simulator's MPC_THR_HOVER
CEILING_M = 10.0
BOUNDARY_M = 9.0
TARGET = (5.0, 4.0, 12.0)     # x (north, m), y (east, m), height (m, up)
PX4_OFFBOARD = 6
CLIENT_SYSID, CLIENT_COMPID = 245, 190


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

class OffboardClient:
    """A minimal pymavlink offboard application (sysid 245, compid 190, like a GCS SDK)."""

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=CLIENT_SYSID, source_component=CLIENT_COMPID,
                                               autoreconnect=True)
        self.mav = self.conn.mav
        self.target = (1, 1)
        self.pos = (0.0, 0.0, 0.0)
        self.vel = (0.0, 0.0, 0.0)
        self.att = (0.0, 0.0, 0.0)
        self.telemetry_t = 0.0
        self.custom_main_mode = -1
        self.armed = False
        self.statustexts: list[str] = []
        self.acks: dict[int, int] = {}
        self._last_hb = 0.0

    def close(self) -> None:
        self.conn.close()

    def poll(self) -> None:
        """Read everything waiting; update position, attitude, mode, STATUSTEXTs, COMMAND_ACKs."""
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            t = msg.get_type()
            if t == "LOCAL_POSITION_NED":
                self.pos, self.vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
                self.telemetry_t = time.monotonic()
            elif t == "ATTITUDE":
                self.att = (msg.roll, msg.pitch, msg.yaw)
            elif t == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.autopilot != 8:
                self.target = (msg.get_srcSystem(), 1)
                self.custom_main_mode = (msg.custom_mode >> 16) & 0xFF
                self.armed = bool(msg.base_mode & 128)
            elif t == "STATUSTEXT":
                self.statustexts.append(msg.text)
            elif t == "COMMAND_ACK":
                self.acks[msg.command] = msg.result

    def heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def send_attitude(self, roll: float, pitch: float, yaw: float, thrust: float) -> None:
        """SET_ATTITUDE_TARGET: attitude + thrust, body rates ignored (type_mask 7)."""
        self.mav.set_attitude_target_send(int(time.monotonic() * 1000) & 0xFFFFFFFF, self.target[0],
                                          self.target[1], 7, euler_to_quaternion(roll, pitch, yaw),
                                          0.0, 0.0, 0.0, thrust)

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target[0], self.target[1], command, 0, *p)


def wait_for(pred: Callable[[], bool], timeout: float, tick: Callable[[], None], what: str) -> None:
    """Call `tick` every 20 ms until `pred()`; raise TimeoutError after `timeout` s."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        tick()
        time.sleep(0.02)


def take_off_offboard(client: OffboardClient, timeout: float = 30.0) -> None:
    """Wait for telemetry, stream level zero-thrust setpoints, arm, switch to OFFBOARD."""
    def idle() -> None:
        client.poll()
        client.heartbeat()
        client.send_attitude(0.0, 0.0, 0.0, 0.0)

    wait_for(lambda: client.telemetry_t > 0 and client.custom_main_mode >= 0, timeout, idle, "vehicle telemetry")
    for _ in range(10):
        idle()
        time.sleep(0.02)
    retry = [0.0]

    def arm() -> None:
        idle()
        if time.monotonic() - retry[0] > 1.0:
            retry[0] = time.monotonic()
            client.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    wait_for(lambda: client.armed, timeout, arm, "arming")
    retry[0] = 0.0

    def offboard() -> None:
        idle()
        if time.monotonic() - retry[0] > 1.0:
            retry[0] = time.monotonic()
            client.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1.0, float(PX4_OFFBOARD))

    wait_for(lambda: client.custom_main_mode == PX4_OFFBOARD, timeout, offboard, "OFFBOARD")


def fly(client: OffboardClient, duration: float, command: Callable[[OffboardClient], tuple[float, float, float, float]],
        rate_hz: float = 50.0) -> None:
    """Send `command(client)` -> (roll, pitch, yaw, thrust) at `rate_hz` for `duration` s (after take-off)."""
    period = 1.0 / rate_hz
    start = next_t = time.monotonic()
    while time.monotonic() - start < duration:
        client.poll()
        client.heartbeat()
        client.send_attitude(*command(client))
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()


def paper_command(controller: PositionController, target: Sequence[float] = TARGET
                  ) -> Callable[[OffboardClient], tuple[float, float, float, float]]:
    """The scenario's command: the position controller toward (x, y, height) `target`."""
    ref = (target[0], target[1], -target[2])
    return lambda c: controller.control(c.pos, c.vel, c.att[0], c.att[1], ref)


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
               command_factory: Callable[[], Callable[[OffboardClient], tuple[float, float, float, float]]]
               | None = None, gateway_args: Sequence[str] = ()) -> FlightSummary:
    """One flight with fresh processes: start, take off in OFFBOARD, fly `duration` s, stop, summarise."""
    procs = Processes()
    client: OffboardClient | None = None
    try:
        setup = start_stack(procs, out_dir, name, through_gateway, gateway_args)
        client = OffboardClient(setup.client_url)
        take_off_offboard(client)
        command = (command_factory or (lambda: paper_command(PositionController())))()
        fly(client, duration, command)
        texts = list(client.statustexts)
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
    except TimeoutError as e:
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
