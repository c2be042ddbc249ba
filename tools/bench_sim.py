#!/usr/bin/env python3
"""Benchmark the simulated bicopter.

1. Offline speed: physics steps per second at dt = 1 ms, as a multiple of real time, for the model alone
   (hovering, airborne) and for the full autopilot step (mode machine + paper's LQR + model).
2. CPU share of the real-time `sim-vehicle` process with its default telemetry, over `--duration` s
   (process CPU time from /proc/PID/stat divided by wall time), in three situations: disarmed on the
   ground; hovering in HOLD after a takeoff; hovering in OFFBOARD fed 100 Hz SET_ATTITUDE_TARGET (what the
   gateway's re-emitter sends). The achieved real-time factor (simulated time from time_boot_ms over wall
   time) is reported too.

Each figure is the median over `--repeats` runs. Targets: offline >= 10x real time; CPU <= 25 % of a core.

    python tools/bench_sim.py [--repeats 3] [--duration 10]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim_vehicle.autopilot import Autopilot, Mode  # noqa: E402
from sim_vehicle.model import BicopterModel, load_sim_config  # noqa: E402

DT = 0.001
HOLD = Mode.HOLD.custom_mode
OFFBOARD = Mode.OFFBOARD.custom_mode


# ---------------------------------------------------------------------------------------------- offline

def offline_model_steps_per_s(steps: int) -> float:
    """Model alone, airborne at hover input: steps per wall-clock second."""
    params = load_sim_config().params
    model = BicopterModel(params, [0, 0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
    u = params.u_hover
    t0 = time.perf_counter()
    for _ in range(steps):
        model.step_floats(u, 0.0, 0.0, 0.0, DT)
    return steps / (time.perf_counter() - t0)


def offline_autopilot_steps_per_s(steps: int) -> float:
    """Full autopilot step (mode machine, LQR, model) hovering in HOLD: steps per wall-clock second."""
    ap = Autopilot(load_sim_config(), dt=DT)
    for _ in range(500):
        ap.step()
    ap.arm()
    ap.takeoff(ap.home.alt_amsl_m + 5.0)
    while ap.mode is not Mode.HOLD:
        ap.step()
    t0 = time.perf_counter()
    for _ in range(steps):
        ap.step()
    return steps / (time.perf_counter() - t0)


# -------------------------------------------------------------------------------------------- real time

def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Session:
    """A `sim-vehicle` child sending to our udpin port, and a pymavlink client draining it."""

    def __init__(self) -> None:
        # our socket is bound first (port 0: the OS picks a free one), then its port is given to the child
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=245, source_component=190)
        port = self.conn.port.getsockname()[1]
        self.proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{port}"],
                                     cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.latest: dict[str, object] = {}
        self.frames = 0

    def pump(self, seconds: float, tick=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if tick is not None:
                tick()
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            while msg is not None:
                self.frames += 1
                self.latest[msg.get_type()] = msg
                msg = self.conn.recv_match(blocking=False)

    def wait(self, predicate, timeout: float, what: str, tick=None) -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise RuntimeError(f"timed out waiting for {what}")
            self.pump(0.05, tick)

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def mode(self) -> int | None:
        hb = self.latest.get("HEARTBEAT")
        return hb.custom_mode if hb is not None else None

    def measure(self, seconds: float, tick=None) -> tuple[float, float]:
        """(CPU share of one core, real-time factor) over `seconds` of wall time."""
        self.pump(0.2, tick)
        c0, w0 = _cpu_seconds(self.proc.pid), time.monotonic()
        s0 = self.latest["LOCAL_POSITION_NED"].time_boot_ms
        self.pump(seconds, tick)
        c1, w1 = _cpu_seconds(self.proc.pid), time.monotonic()
        s1 = self.latest["LOCAL_POSITION_NED"].time_boot_ms
        return (c1 - c0) / (w1 - w0), (s1 - s0) / 1000.0 / (w1 - w0)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)
        self.conn.close()


def realtime_run(scenario: str, seconds: float) -> tuple[float, float]:
    s = Session()
    try:
        s.wait(lambda: "LOCAL_POSITION_NED" in s.latest and "HEARTBEAT" in s.latest, 20.0, "telemetry")
        if scenario == "ground":
            return s.measure(seconds)
        s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        s.wait(lambda: s.latest["HEARTBEAT"].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 10.0, "armed")
        s.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 3.0)
        s.wait(lambda: s.mode() == HOLD and -s.latest["LOCAL_POSITION_NED"].z > 2.5, 30.0, "HOLD after takeoff")
        if scenario == "hold":
            return s.measure(seconds)
        hover = 0.4
        last = [0.0]

        def stream() -> None:                      # 100 Hz SET_ATTITUDE_TARGET at hover thrust
            now = time.monotonic()
            if now - last[0] >= 0.01:
                last[0] = now
                s.conn.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, hover)
        s.pump(0.3, stream)
        s.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        s.wait(lambda: s.mode() == OFFBOARD, 10.0, "OFFBOARD", stream)
        return s.measure(seconds, stream)
    finally:
        s.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0, help="wall seconds per real-time measurement")
    ap.add_argument("--steps", type=int, default=20000, help="offline steps per measurement")
    args = ap.parse_args()

    model = [offline_model_steps_per_s(args.steps) for _ in range(args.repeats)]
    full = [offline_autopilot_steps_per_s(args.steps) for _ in range(args.repeats)]
    rows = [("offline: model step (RK4, 1 ms)", f"{statistics.median(model):,.0f} steps/s",
             f"{statistics.median(model) * DT:.1f}x real time", ">= 10x"),
            ("offline: autopilot step (LQR + model)", f"{statistics.median(full):,.0f} steps/s",
             f"{statistics.median(full) * DT:.1f}x real time", ">= 10x")]
    labels = {"ground": "real time: disarmed on the ground", "hold": "real time: hovering in HOLD",
              "offboard100": "real time: OFFBOARD, 100 Hz attitude input"}
    for scenario, label in labels.items():
        results = [realtime_run(scenario, args.duration) for _ in range(args.repeats)]
        cpu = statistics.median(r[0] for r in results)
        rtf = statistics.median(r[1] for r in results)
        rows.append((label, f"{cpu * 100:.1f} % of a core", f"{rtf:.3f}x real time", "<= 25 %"))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    header = ("measurement", "median", "", "target")
    print(f"bench_sim: medians of {args.repeats} runs ({args.steps} offline steps, {args.duration:g} s real time)")
    for row in [header, tuple("-" * w for w in widths), *rows]:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
