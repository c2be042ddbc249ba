"""Fly the same ArduCopter frames at a vehicle and print what it did (heights, modes, acks) as a markdown table.

    python -m altguard_tools.ardupilot_compare --url tcp:127.0.0.1:5760      # an ArduCopter SITL already running
    python -m altguard_tools.ardupilot_compare --lockstep                    # the simulator (sim_vehicle), lockstep
    python -m altguard_tools.ardupilot_compare --lockstep --gateway          # the simulator behind the gateway

It builds nothing and starts nothing at a URL: the vehicle must be running (ArduCopter SITL binds every
interface: run it and this script in one private network namespace). Straight to the vehicle by default.

Each case starts hovering in GUIDED at `HOVER_M` above home (a position target), sends its frames, and
reports the height (m above home, LOCAL_POSITION_NED) when it ends, the peak, the mode and the ack. Cases:
SET_ATTITUDE_TARGET thrust as a climb rate (GUID_OPTIONS 0) and as thrust (GUID_OPTIONS 8), one frame then
silence (GUID_TIMEOUT), frames with ignore bits, position / velocity / acceleration targets in each frame,
NAV_TAKEOFF while flying, DO_CHANGE_ALTITUDE as COMMAND_LONG and COMMAND_INT, DO_REPOSITION (COMMAND_INT
and COMMAND_LONG), RTL with RTL_ALT, a mission in AUTO, and the stream groups (REQUEST_DATA_STREAM).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from collections.abc import Callable
from typing import Any

from altguard_tools.client import AUTO, GUIDED, RTL, ArduPilotClient, mavlink

HOVER_M = 10.0
MODE_NAMES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 17: "BRAKE"}
RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED", 5: "IN_PROGRESS"}
POS_MASK = 0b110111111000          # position only (+ yaw ignored)
VEL_MASK = 0b110111000111          # velocity only
ACC_MASK = 0b110000111111          # acceleration only
INT32, REAL32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32
FRAMES = {"LOCAL_NED": 1, "LOCAL_OFFSET_NED": 7, "BODY_NED": 8, "BODY_OFFSET_NED": 9}


def mode_name(c: ArduPilotClient) -> str:
    return MODE_NAMES.get(c.mode(), str(c.mode()))


def command_int(c: ArduPilotClient, command: int, frame: int, *p: float, x: int = 0, y: int = 0, z: float = 0.0,
                timeout: float = 5.0) -> Any:
    t0 = c.now()
    p4 = (list(p) + [0.0] * 4)[:4]
    c.mav.command_int_send(1, 1, frame, command, 0, 0, *p4, x, y, z)
    return c.wait(lambda: next((m for m in c.messages_since(t0, "COMMAND_ACK") if m.command == command), None),
                  timeout, f"COMMAND_ACK {command}")


def watch(c: ArduPilotClient, seconds: float, tick: Callable[[], None] | None = None) -> tuple[float, float]:
    """Pump for `seconds`; (height at the end, peak height)."""
    peak = [c.height()]

    def step() -> None:
        if tick is not None:
            tick()
        if "LOCAL_POSITION_NED" in c.latest:
            peak[0] = max(peak[0], c.height())
    c.hold_for(seconds, step)
    return c.height(), peak[0]


def hover(c: ArduPilotClient, height: float | None = None, timeout: float = 60.0) -> None:
    """GUIDED, armed, flying, steady at `height` (default HOVER_M) above home (taking off if on the ground)."""
    height = HOVER_M if height is None else height
    if c.mode() != GUIDED:
        c.set_mode(GUIDED)
    if not c.armed() or c.height() < 0.5:
        for _ in range(30):                                     # SITL: arming waits for the EKF and GPS
            ack = c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if ack.result == 0:
                break
            c.hold_for(2.0)
        c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
        c.wait(lambda: c.height() > height - 0.5, timeout, f"takeoff to {height} m")
    send = c.stream(lambda: c.position_target(0.0, 0.0, -height, type_mask=POS_MASK))
    c.wait(lambda: abs(c.height() - height) < 0.3 and abs(c.vz()) < 0.2, timeout, f"steady at {height} m", send)
    c.hold_for(1.0, send)


def row(case: str, sent: str, c: ArduPilotClient, end: float, peak: float, ack: str = "-") -> dict[str, str]:
    return {"case": case, "sent": sent, "end_m": f"{end:.2f}", "peak_m": f"{peak:.2f}", "mode": mode_name(c),
            "ack": ack}


# ------------------------------------------------------------------ the cases

def case_attitude(c: ArduPilotClient, options: int) -> list[dict[str, str]]:
    c.set_param("GUID_OPTIONS", options, INT32)
    out = []
    for thrust in (0.5, 0.75):
        hover(c)
        end, peak = watch(c, 4.0, c.stream(lambda: c.attitude_target(thrust)))
        out.append(row(f"SET_ATTITUDE_TARGET, GUID_OPTIONS {options}", f"thrust {thrust} at 20 Hz for 4 s", c,
                       end, peak))
    c.set_param("GUID_OPTIONS", 0, INT32)
    return out


def case_one_frame(c: ArduPilotClient) -> list[dict[str, str]]:
    timeout = c.param("GUID_TIMEOUT").param_value
    hover(c)
    c.attitude_target(0.8)
    h1, _ = watch(c, 1.0)
    end, peak = watch(c, 6.0)
    return [row("one frame, then silence", f"thrust 0.8 once (GUID_TIMEOUT {timeout:g} s); after 1 s {h1:.2f} m",
                c, end, peak)]


def case_ignore_bits(c: ArduPilotClient) -> list[dict[str, str]]:
    out = []
    for mask, what in ((0b01000111, "thrust ignored (mask 0x47)"), (0b00000001, "roll rate ignored (mask 0x01)"),
                       (0b00000000, "nothing ignored (mask 0)"), (0b10000111, "attitude+rates ignored (0x87)")):
        hover(c)
        end, peak = watch(c, 4.0, c.stream(lambda: c.attitude_target(0.8, type_mask=mask)))
        out.append(row("SET_ATTITUDE_TARGET ignore bits", f"thrust 0.8, {what}", c, end, peak))
    return out


def case_targets(c: ArduPilotClient) -> list[dict[str, str]]:
    out = []
    for fname, frame in FRAMES.items():
        offset = fname != "LOCAL_NED"
        for kind, mask, args in (("position", POS_MASK, dict(x=0.0, y=0.0, z=-3.0 if offset else -(HOVER_M + 3))),
                                 ("velocity", VEL_MASK, dict(x=0.0, y=0.0, z=0.0, vz=-1.0)),
                                 ("accel", ACC_MASK, dict(x=0.0, y=0.0, z=0.0, afz=-1.0))):
            hover(c)
            kw = dict(args)
            x, y, z = kw.pop("x"), kw.pop("y"), kw.pop("z")
            if kind == "position":                      # a position target once (GUIDED holds it)
                c.position_target(x, y, z, type_mask=mask, frame=frame)
                end, peak = watch(c, 8.0)
            else:
                end, peak = watch(c, 3.0, c.stream(lambda: c.position_target(x, y, z, type_mask=mask, frame=frame,
                                                                             **kw)))
            sent = {"position": f"z {z:g} once, 8 s", "velocity": "vz -1 m/s at 20 Hz, 3 s",
                    "accel": "az -1 m/s^2 at 20 Hz, 3 s"}[kind]
            out.append(row(f"SET_POSITION_TARGET_LOCAL_NED {fname} {kind}", sent, c, end, peak))
    return out


def case_position_high(c: ArduPilotClient) -> list[dict[str, str]]:
    hover(c)
    send = c.stream(lambda: c.position_target(0.0, 0.0, -20.0, type_mask=POS_MASK))
    end, peak = watch(c, 20.0, send)
    return [row("SET_POSITION_TARGET_LOCAL_NED LOCAL_NED position", "z -20 at 20 Hz for 20 s", c, end, peak)]


def case_commands(c: ArduPilotClient) -> list[dict[str, str]]:
    out = []
    hover(c)
    ack = c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0)
    end, peak = watch(c, 5.0)
    out.append(row("NAV_TAKEOFF while flying", "COMMAND_LONG param7 30", c, end, peak, RESULTS[ack.result]))
    hover(c)
    ack = c.command(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, 30.0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    end, peak = watch(c, 5.0)
    out.append(row("DO_CHANGE_ALTITUDE", "COMMAND_LONG 30 m, relative frame", c, end, peak, RESULTS[ack.result]))
    hover(c)
    ack = command_int(c, mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 30.0,
                      mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    end, peak = watch(c, 5.0)
    out.append(row("DO_CHANGE_ALTITUDE", "COMMAND_INT 30 m, relative frame", c, end, peak, RESULTS[ack.result]))
    hover(c)
    gpi = c.latest["GLOBAL_POSITION_INT"]
    ack = command_int(c, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 0, 0,
                      math.nan, x=gpi.lat, y=gpi.lon, z=HOVER_M + 5.0)
    end, peak = watch(c, 12.0)
    out.append(row("DO_REPOSITION", f"COMMAND_INT here, {HOVER_M + 5:g} m relative", c, end, peak,
                   RESULTS[ack.result]))
    hover(c)
    ack = c.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, gpi.lat * 1e-7, gpi.lon * 1e-7,
                    HOVER_M + 5.0)
    end, peak = watch(c, 8.0)
    out.append(row("DO_REPOSITION", f"COMMAND_LONG here, {HOVER_M + 5:g} m", c, end, peak, RESULTS[ack.result]))
    return out


def case_rtl(c: ArduPilotClient) -> list[dict[str, str]]:
    c.set_param("RTL_ALT", 2000, INT32)
    hover(c)
    send = c.stream(lambda: c.position_target(20.0, 0.0, -HOVER_M, type_mask=POS_MASK))
    c.wait(lambda: abs(c.latest["LOCAL_POSITION_NED"].x - 20.0) < 0.5 and abs(c.height() - HOVER_M) < 0.3, 60.0,
           "20 m north", send)
    ack = c.set_mode(RTL)
    end, peak = watch(c, 40.0)
    return [row("RTL, RTL_ALT 2000 cm", f"from {HOVER_M:g} m, 20 m from home; 40 s", c, end, peak,
                RESULTS.get(ack, str(ack)))]


def case_mission(c: ArduPilotClient) -> list[dict[str, str]]:
    hover(c)
    gpi = c.latest["GLOBAL_POSITION_INT"]
    lat, lon = gpi.lat * 1e-7, gpi.lon * 1e-7
    items = [(16, lat, lon, 0.0), (22, lat, lon, HOVER_M), (16, lat + 0.0001, lon, 15.0), (16, lat, lon, 12.0)]
    ack = c.upload_mission(items)
    mode = c.set_mode(AUTO)
    end, peak = watch(c, 30.0)
    out = [row("mission in AUTO", "takeoff 10, wp 15 m (11 m north), wp 12 m; 30 s", c, end, peak,
               f"MISSION_ACK {ack}, mode {RESULTS.get(mode, mode)}")]
    c.set_mode(GUIDED)
    return out


def case_streams(c: ArduPilotClient) -> list[dict[str, str]]:
    out = []
    for stream, rate, what in ((mavlink.MAV_DATA_STREAM_ALL, 4, "ALL 4 Hz"),
                               (mavlink.MAV_DATA_STREAM_POSITION, 2, "POSITION 2 Hz"),
                               (mavlink.MAV_DATA_STREAM_EXTRA1, 0, "EXTRA1 stop")):
        c.mav.request_data_stream_send(1, 1, stream, rate, 0 if rate == 0 else 1)
        c.hold_for(1.0)
        t0 = c.hold_for(4.0)
        counts = Counter(m.get_type() for t, m in c.received if t >= t0)
        hz = {k: counts.get(k, 0) / 4.0 for k in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE",
                                                   "SYS_STATUS", "GPS_RAW_INT", "VFR_HUD")}
        out.append({"case": "REQUEST_DATA_STREAM", "sent": what, "end_m": "-", "peak_m": "-", "mode": mode_name(c),
                    "ack": ", ".join(f"{k} {v:g} Hz" for k, v in hz.items())})
    c.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_ALL, 10, 1)
    c.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 20, 1)
    c.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 20, 1)
    return out


CASES: dict[str, Callable[[ArduPilotClient], list[dict[str, str]]]] = {
    "attitude0": lambda c: case_attitude(c, 0), "attitude8": lambda c: case_attitude(c, 8),
    "one_frame": case_one_frame, "ignore_bits": case_ignore_bits, "targets": case_targets,
    "position_high": case_position_high,
    "commands": case_commands, "rtl": case_rtl, "mission": case_mission, "streams": case_streams,
}


def start(c: ArduPilotClient) -> None:
    """Ask for the streams (ArduCopter ships SRn_ at 0: only HEARTBEAT until asked) and wait for them."""
    c.wait(lambda: "HEARTBEAT" in c.latest, 60.0, "HEARTBEAT")
    for stream, rate in ((mavlink.MAV_DATA_STREAM_ALL, 10), (mavlink.MAV_DATA_STREAM_POSITION, 20),
                         (mavlink.MAV_DATA_STREAM_EXTRA1, 20)):
        c.mav.request_data_stream_send(1, 1, stream, rate, 1)
    c.wait(lambda: "LOCAL_POSITION_NED" in c.latest and "GLOBAL_POSITION_INT" in c.latest, 120.0,
           "LOCAL_POSITION_NED (the EKF's origin)")


def run(c: ArduPilotClient, names: list[str]) -> list[dict[str, str]]:
    start(c)
    rows: list[dict[str, str]] = []
    for name in names:
        try:
            rows += CASES[name](c)
        except AssertionError as e:                    # a wait that timed out: say so in the table
            rows.append({"case": name, "sent": "-", "end_m": "-", "peak_m": "-",
                         "mode": mode_name(c) if "HEARTBEAT" in c.latest else "-", "ack": f"timed out: {e}"})
    return rows


def table(rows: list[dict[str, str]]) -> str:
    keys = ["case", "sent", "end_m", "peak_m", "mode", "ack"]
    lines = ["| " + " | ".join(keys) + " |", "|" + " --- |" * len(keys)]
    lines += ["| " + " | ".join(r[k] for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    global HOVER_M
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", help="tcp:HOST:PORT or udpout:/udpin:HOST:PORT of a running vehicle")
    ap.add_argument("--lockstep", action="store_true", help="fly the simulator in the lockstep harness")
    ap.add_argument("--gateway", action="store_true", help="with --lockstep: through the gateway (defaults)")
    ap.add_argument("--hover", type=float, default=HOVER_M, help="the height each case starts at (m above home)")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of: {', '.join(CASES)}")
    args = ap.parse_args(argv)
    HOVER_M = args.hover
    names = [n for n in args.cases.split(",") if n]
    unknown = [n for n in names if n not in CASES]
    if unknown or bool(args.url) == bool(args.lockstep):
        ap.error(f"unknown cases {unknown}" if unknown else "give --url or --lockstep")
    if args.lockstep:
        from altguard_tools.lockstep import World
        from gateway.config import load_config
        with World(gateway=load_config(None) if args.gateway else None, autopilot="ardupilot") as w:
            rows = run(w.client(ArduPilotClient), names)        # type: ignore[arg-type]
    else:
        c = ArduPilotClient.connect(args.url)
        try:
            rows = run(c, names)                                # type: ignore[arg-type]
        finally:
            c.close()
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
