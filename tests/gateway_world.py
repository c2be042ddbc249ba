"""Helpers for the gateway's lockstep tests (altguard_tools.lockstep.World: the shipped gateway and the
simulated vehicle on one virtual clock): configurations from YAML text as `gateway --config` reads them,
the truth and flight logs read back once the world is closed, and the offboard take-off that
tools/fly.py's client flies over UDP. Times are the world's virtual seconds."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Callable

import yaml

from altguard_tools.client import PX4_OFFBOARD, Client, mavlink
from altguard_tools.fly import PositionController, euler_to_quaternion
from gateway.config import GatewayConfig

OFFBOARD_PERIOD_S = 0.02          # tools/fly.py streams attitude setpoints at 50 Hz


def config(text: str = "") -> GatewayConfig:
    """The gateway's configuration from a YAML document (`gateway --config FILE`; empty: the defaults)."""
    return GatewayConfig.from_dict(yaml.safe_load(text) or {}, source="<test>")


def truth(path: Path) -> dict[str, list[Any]]:
    """The truth CSV's columns (floats; `mode` as text) plus `height` (m above home); read it after the
    world is closed (the truth log is flushed then)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    cols: dict[str, list[Any]] = {}
    for row in rows:
        for k, v in row.items():
            if k == "mode":
                cols.setdefault(k, []).append(v)
                continue
            try:
                cols.setdefault(k, []).append(float(v))
            except (TypeError, ValueError):
                cols.setdefault(k, []).append(math.nan)
    cols["height"] = [-z for z in cols["z"]]
    return cols


def stretches(modes: list[str], mode: str) -> list[tuple[int, int]]:
    """(first, last) indexes of each contiguous run of `mode` in `modes`."""
    runs, start = [], None
    for i, m in enumerate(modes):
        if m == mode and start is None:
            start = i
        elif m != mode and start is not None:
            runs.append((start, i - 1))
            start = None
    if start is not None:
        runs.append((start, len(modes) - 1))
    return runs


def flight_rows(log_dir: Path) -> list[dict[str, str]]:
    """The rows of the gateway's flight log (one per filter decision) in `log_dir`."""
    logs = sorted(log_dir.glob("gateway-flight-*.csv"))
    assert logs, f"no flight log in {log_dir}"
    with open(logs[-1], newline="") as f:
        return list(csv.DictReader(f))


def interventions(log_dir: Path) -> int:
    """Filter decisions that changed a command (not fallbacks), from the gateway's flight log."""
    return sum(1 for r in flight_rows(log_dir) if r["active"] == "1" and r["fallback"] == "0")


def attitude(c: Client, roll: float, pitch: float, yaw: float, thrust: float) -> None:
    """SET_ATTITUDE_TARGET: attitude + thrust, body rates ignored (tools/fly.py's `send_attitude`)."""
    c.attitude_target(thrust, euler_to_quaternion(roll, pitch, yaw))


def take_off_offboard(c: Client, timeout: float = 30.0) -> Callable[[], None]:
    """tools/fly.py's `take_off_offboard`: telemetry, level zero-thrust setpoints at 50 Hz, arm, OFFBOARD.
    Returns the zero-thrust tick."""
    idle = c.stream(lambda: attitude(c, 0.0, 0.0, 0.0, 0.0), OFFBOARD_PERIOD_S)
    c.wait(lambda: "LOCAL_POSITION_NED" in c.latest and "HEARTBEAT" in c.latest, timeout, "vehicle telemetry", idle)
    c.hold_for(0.2, idle)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, tick=idle) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(c.armed, timeout, "arming", idle)
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1.0, 6.0, tick=idle) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == PX4_OFFBOARD, timeout, "OFFBOARD", idle)
    return idle


def thrust_stream(c: Client, thrust: float) -> Callable[[], None]:
    """Level attitude at `thrust`, at 50 Hz (tools/fly.py's rate)."""
    return c.stream(lambda: attitude(c, 0.0, 0.0, 0.0, thrust), OFFBOARD_PERIOD_S)


def paper_stream(c: Client, controller: PositionController | None = None,
                 target: tuple[float, float, float] = (5.0, 4.0, 12.0)) -> Callable[[], None]:
    """tools/fly.py's paper command at 50 Hz: its position controller toward (x, y, height) `target`, from
    the latest LOCAL_POSITION_NED and ATTITUDE."""
    ctl = controller or PositionController()
    ref = (target[0], target[1], -target[2])

    def send() -> None:
        p, a = c.latest["LOCAL_POSITION_NED"], c.latest.get("ATTITUDE")
        roll, pitch = (a.roll, a.pitch) if a is not None else (0.0, 0.0)
        attitude(c, *ctl.control((p.x, p.y, p.z), (p.vx, p.vy, p.vz), roll, pitch, ref))
    return c.stream(send, OFFBOARD_PERIOD_S)
