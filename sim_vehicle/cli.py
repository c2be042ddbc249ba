"""`sim-vehicle`: run the simulated bicopter in real time, speaking MAVLink 2 over UDP like PX4 or ArduCopter.

    sim-vehicle --connect udpout:127.0.0.1:14540 [--config FILE] [--sysid N] [--truth-log FILE]
    sim-vehicle --connect udpin:0.0.0.0:14550 --autopilot ardupilot [--param GUID_OPTIONS=8 ...]

`--autopilot px4` (default) is `sim_vehicle.autopilot`, `--autopilot ardupilot` is `sim_vehicle.ardupilot`.
`--param NAME=VALUE` sets a parameter at start, as if it had been saved (validated like a PARAM_SET).
The config's `world:` section adds link latency, jitter and loss, sensor noise and gusts (`sim_vehicle.world`).

One thread: 1 ms physics steps (`sim_vehicle.loop.VehicleLoop`) kept in step with the wall clock (several steps per wake-up when late),
sleeping in `select` on the socket until the next step is due. A status line goes to stderr every second.
SIGINT or SIGTERM stops it cleanly (exit 0) after flushing the truth log. A bad --connect URL or config
prints one line and exits with code 2.
"""

from __future__ import annotations

import argparse
import gc
import select
import signal
import sys
import time
from pathlib import Path

from .autopilot import SETPOINT_LATCHES, Autopilot
from .loop import AUTOPILOTS, VehicleLoop, build_vehicle
from .mavlink_io import MavlinkVehicle, UdpEndpoint, parse_connect_url, read_signing_key
from .model import load_sim_config

MAX_STEPS_PER_WAKE = 50        # service the socket at least every 50 ms of simulated time when late
MAX_LAG_S = 0.5                # further behind than this: give up catching up, re-anchor the clock


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-vehicle", description=__doc__.split("\n\n")[0])
    p.add_argument("--connect", required=True, metavar="URL",
                   help="udpout:HOST:PORT (send to a GCS/gateway) or udpin:HOST:PORT (listen, answer every peer)")
    p.add_argument("--config", metavar="FILE", help="bicopter YAML (default: the packaged bicopter.yaml)")
    p.add_argument("--sysid", type=int, default=1, metavar="N", help="MAVLink system id, 1..250 (default 1)")
    p.add_argument("--truth-log", metavar="FILE", help="write ground truth as CSV to FILE")
    p.add_argument("--truth-rate", type=float, default=50.0, metavar="HZ",
                   help="truth log rate, Hz (default 50; at most 1000)")
    p.add_argument("--autopilot", choices=sorted(AUTOPILOTS), default="px4",
                   help="autopilot flavour the vehicle shows (default px4)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start (repeatable)")
    p.add_argument("--setpoint-latch", choices=SETPOINT_LATCHES, default="autopilot",
                   help="what a setpoint frame leaves unspecified: as the autopilot flavour does (default), or "
                        "keep-last: keep the last vertical setpoint for ever (no loss timer)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="enforce MAVLink 2 signing with this key (32 bytes or 64 hex digits): sign every frame, "
                        "refuse unsigned or badly signed ones (RADIO_STATUS/RADIO excepted, as ArduPilot)")
    return p


def _fail(message: str) -> int:
    print(f"sim-vehicle: {message}", file=sys.stderr, flush=True)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `sim-vehicle` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    if not 1 <= args.sysid <= 250:
        return _fail(f"--sysid {args.sysid}: must be 1..250")
    if not 0.0 < args.truth_rate <= 1000.0:
        return _fail(f"--truth-rate {args.truth_rate}: must be in (0, 1000] Hz")
    try:
        spec = parse_connect_url(args.connect)
    except ValueError as exc:
        return _fail(str(exc))
    try:
        config = load_sim_config(args.config)
    except (OSError, ValueError, TypeError, KeyError) as exc:
        return _fail(f"--config {args.config or 'default'}: {exc}")
    try:
        signing_key = read_signing_key(args.signing_key) if args.signing_key else None
    except (OSError, ValueError) as exc:
        return _fail(str(exc))
    try:
        endpoint = UdpEndpoint(spec)
    except OSError as exc:
        print(f"sim-vehicle: cannot open {args.connect}: {exc}", file=sys.stderr, flush=True)
        return 1
    try:
        loop = build_vehicle(config, endpoint, args.autopilot, args.sysid, args.setpoint_latch, args.param,
                             signing_key, Path(args.truth_log) if args.truth_log else None, args.truth_rate)
    except (OSError, ValueError) as exc:
        endpoint.close()
        return _fail(str(exc))
    try:
        run(loop)
    finally:
        loop.close()
    return 0


def run(loop: VehicleLoop) -> None:
    """The real-time loop; returns on SIGINT/SIGTERM."""
    ap, vehicle, truth = loop.ap, loop.vehicle, loop.truth
    stop = False

    def on_signal(signum: int, _frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    fd = vehicle.endpoint.fileno()
    dt = ap.dt
    origin = time.monotonic() - ap.time_s       # wall time of sim time 0
    next_status = time.monotonic() + 1.0
    lag_resets = 0
    reported_reject = ""
    spec = vehicle.endpoint.spec
    port = vehicle.endpoint.sock.getsockname()[1] if spec.mode == "udpin" else spec.port   # port 0: bound
    print(f"sim-vehicle: {ap.flavour} sysid {vehicle.sysid} on {spec.mode}:{spec.host}:{port} "
          f"(physics step: {'compiled' if ap.model.compiled else 'python'})", file=sys.stderr, flush=True)
    # What is alive now (modules, tables, the model) goes to the permanent generation, as the gateway's router
    # does: a full collection walking all of it took 80-200 ms on a loaded machine (about one a flight), and a
    # paused loop steps its physics on a stale command afterwards (a stalled vehicle:
    # tests/test_gateway_world_stalls.py).
    gc.freeze()
    while not stop:
        wall = time.monotonic()
        behind = wall - origin - ap.time_s
        if behind > MAX_LAG_S:
            origin += behind - dt
            lag_resets += 1
        steps = 0
        while ap.time_s + dt <= time.monotonic() - origin and steps < MAX_STEPS_PER_WAKE:
            loop.step()
            steps += 1
        loop.send()
        if wall >= next_status:
            next_status += 1.0
            if next_status < wall:
                next_status = wall + 1.0
            print(status_line(ap, vehicle, lag_resets), file=sys.stderr, flush=True)
            if ap.last_reject_reason != reported_reject:
                reported_reject = ap.last_reject_reason
                print(f"sim-vehicle: last ignored setpoint: {reported_reject}", file=sys.stderr, flush=True)
            if truth is not None:
                truth.flush()
        timeout = ap.time_s + dt - (time.monotonic() - origin)
        readable, _, _ = select.select([fd], [], [], max(0.0, timeout))
        if readable or loop.input_pending:
            loop.receive()


def status_line(ap: Autopilot, vehicle: MavlinkVehicle, lag_resets: int) -> str:
    """One line: sim time, mode, armed, height, input/output counters."""
    c = vehicle.counters
    return (f"sim-vehicle t={ap.time_s:.1f} mode={ap.mode_name} armed={int(ap.armed)} h={ap.height_m:.2f} "
            f"rx={c.rx_frames} garbage={c.rx_garbage} badcrc={c.rx_bad_crc} badsig={c.rx_bad_signature} "
            f"unknown={c.rx_unknown} "
            f"sp_ok={ap.setpoints_accepted} sp_bad={ap.setpoints_rejected} cmds={c.commands} "
            f"errors={c.handler_errors} tx={c.tx_frames} peers={len(vehicle.endpoint.peers)} lag_resets={lag_resets}")


if __name__ == "__main__":
    sys.exit(main())
