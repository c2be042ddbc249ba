"""Gateway benchmark on the real message mix: one-way latency, router CPU per frame, saturation and guard
verdicts on loopback UDP, beside a Python socket copy and mavlink-router in the same runs.

    python tools/bench_router.py [--repeats 5] [--duration 1.5] [--json FILE] [--quick]
                                 [--only direct,copy,mavlink-router,gateway,gateway-python,gateway-compiled,mavproxy,router,
                                         gateway-compiled-nolook,gateway-compiled@base (with --base-root DIR)]
                                 [--mavlink-routerd PATH]

What is measured is what the gateway actually works on, not a message it ignores:

* vehicle -> GCS, the telemetry mix: ATTITUDE and LOCAL_POSITION_NED alternating, plus a HEARTBEAT (in
  the latency runs once a second, in the saturation runs one frame in 100). All three are observed by the
  gateway for its vehicle state. The fake vehicle is a PX4 autopilot (sysid 1, compid 1, MAV_AUTOPILOT_PX4,
  base_mode custom-mode-enabled | armed, custom_mode OFFBOARD = 6 << 16) hovering at 5 m (LOCAL_POSITION_NED
  z = -5 m +- 0.2 m, vz +- 0.1 m/s), below the 9 m boundary: the filter evaluates every command and
  (normally) lets it pass. It follows mode changes as PX4 does (`FakeVehicleMode`): asked for its hold
  (AUTO.LOITER, custom_mode (4 << 16) | (3 << 24): what the gateway asks for once a guarded run's client
  went silent) it acks ACCEPTED and heartbeats AUTO.LOITER, until the next guarded run's first setpoint
  (then OFFBOARD again, as a client re-enters it after streaming setpoints); so the gateway stops holding
  and re-judging the setpoint between runs, as it would with a real vehicle.
* GCS -> vehicle, the guarded command: SET_ATTITUDE_TARGET from sysid 255 to (1, 1), type_mask 7 (body
  rates ignored), unit quaternion, thrust 0.5, while the vehicle side keeps sending its telemetry (ATTITUDE
  and LOCAL_POSITION_NED at 50 Hz each, HEARTBEAT at 1 Hz, from 0.3 s before the first command to 0.6 s
  after the last, while the gateway still holds and re-judges it) so that the gateway's state is always fresh (state_timeout 0.2 s) and every command is judged. The receiver
  decodes the thrust of every command: 0.5 = judged and passed unchanged, anything else = rewritten (for
  instance the stale-state fallback), missing = dropped. The gateway's status line (its stderr) gives the
  number of filter decisions, reported as well.

The telemetry's time_boot_ms is the fake vehicle's boot clock, as a real vehicle stamps it: ms since the
bench vehicle started (one clock per forwarder, `SeqCounter.boot_ms`), so several frames share a ms at
1 kHz and 2 kHz. A run's frames are prepared before it starts, so each is stamped with the clock's reading
at its scheduled send time: the run is scheduled to start at a whole ms far enough ahead to prepare its
frames (`SeqCounter.start_ms`) and waits for it. The stamps thus never run ahead of real time (a stamp
ahead of it would make every position the fastest-arriving yet, new clock evidence to the gateway, which
then leaves the flight guard's quiet box: no real vehicle does that), never go back (no "reboot"), and
fall behind only by a late send (a frame more than 5 periods behind its schedule is dropped from it, not
sent late) or when preparing overran the start (the run then starts at once, its stamps older by the
overrun, as a vehicle's telemetry delayed on board). The unpaced saturation step is stamped for
UNPACED_POOL_PER_S frames a second, its nominal rate.

The frame's identity for the latency matching and the loss count is (time_boot_ms, the MAVLink header's
seq byte), `frame_key`: the seq byte is the low byte of the vehicle's frame counter (`SeqCounter.take`,
one number per frame, as a real component numbers the frames it sends), and fewer than 256 frames share a
ms (at most 200 at the unpaced step's nominal rate), so no two frames of a run share a key, whatever is
lost, reordered or late. Neither field is judged for it: no guard or observer reads the seq byte (the
gateway and mavlink-router forward it untouched, the gateway re-encodes a frame keeping it), and the stamp
is the true boot clock. (A payload float would not do: the gateway reads every field of
LOCAL_POSITION_NED and ATTITUDE's roll, pitch and yaw.) The SET_ATTITUDE_TARGET probes carry their
number in their own time_boot_ms (the GCS's stamp, not the vehicle's clock), as before. The sender keeps the
send time (time.perf_counter_ns) of each key in a dict, the receiver (the same single-threaded selector
loop) looks it up: latency = receive time - send time, one way, per frame. The gateway's own frames
(its HEARTBEAT, STATUSTEXT, parameter and interval requests, re-emitted setpoints as component 191) are
filtered out at the receiver by msgid and source ids.

Forwarders, each between a "vehicle" socket and a "GCS" socket of this tool:

* direct:    no hop, the two sockets talk to each other (the floor);
* copy:      a bare Python socket copy (two udpin sockets, recvfrom -> sendto; run from this file in its
             own process): the baseline of every latency ratio;
* mavlink-router: ``mavlink-routerd -c FILE`` (the C++ router, built by hand: its binary from
             --mavlink-routerd PATH, else $ALTGUARD_BENCH_MAVLINK_ROUTERD, else mavlink-routerd on PATH;
             skipped, with a line saying so, when there is none), a temporary configuration with one UDP
             endpoint toward each side: the vehicle side a server (udpin) on a probed free port (it refuses
             port 0), the GCS side a client (udpout) to this tool's GCS socket (bound to port 0), no TCP
             server;
* gateway:   ``python -m gateway.cli --vehicle udpin:... --gcs udpin:... --no-tlog`` (a private XDG_CONFIG_HOME,
             so no saved parameter overrides apply), its data plane as it selects it (ALTGUARD_DATAPLANE
             unset: auto);
* gateway-python, gateway-compiled: the same gateway with ALTGUARD_DATAPLANE=python / compiled; the
             compiled one only if its extension (gateway.mavlink._dataplane) imports in the gateway's
             tree and ``gateway.cli --version`` runs with that setting, else skipped with a line saying so;
* gateway-compiled-nolook (and -nolook of the other gateway forwarders; only with --only): the same gateway
             with `safety.flight_guard: false` (`VARIANTS`): not a configuration to ship, a measurement of
             what the flight guard's look at `filter_rate_hz` costs while the vehicle flies itself (the fake
             vehicle is in OFFBOARD with no setpoint held, so the gateway watches it), beside the gateway as
             shipped;
* mavproxy:  ``mavproxy.py --master udpin:... --out udpout:... --daemon`` (only if installed; parses every
             message with pymavlink, so it is expected to saturate early);
* router:    (only with --only) a minimal runner around gateway.mavlink.router.Router, no hooks.

Reported per direction and rate (100 Hz, 1 kHz and, vehicle -> GCS only, 2 kHz): p50 and p99 of the one-way latency, the ratio of
p50 to the socket copy's and the difference (the medians over the repeats of the per-repeat ratios and
differences; every forwarder is measured in each slot one after the other, in an order rotated each repeat,
so load drift on the shared machine cancels in the ratios), the loss.

Router CPU per frame: the forwarder's CPU time (user + system, every thread of every process of its session:
the process CPU clock, the precise form of /proc/PID/stat's utime + stime) over each latency run, divided by
the frames of the fake vehicle and GCS it delivered in that run; reported for the telemetry runs
(vehicle -> GCS) at 1 kHz and 2 kHz as us/frame and as % of one core (CPU time / wall time of the run), with
the ratios to mavlink-router's and to the copy's (medians of the per-repeat ratios). Beside them, each
forwarder's idle share of a core (1 s per repeat with no traffic but the keepalive: for the gateway that
is the vehicle's 20 Hz telemetry and the heartbeats), its fixed cost (timers, its own frames).

Saturation: a sender process offers the telemetry mix vehicle -> GCS at fixed rates (paced by busy-wait,
one frame at a time when due: it keeps one of the cores busy) and unpaced, a receiver process counts
distinct sequence numbers (a forwarder that lost more than 10 % at one paced rate skips the higher ones in
that repeat, not the unpaced step); "max ok" is the highest delivered rate with < 0.1 % loss. Every figure
is the median over the repeats.

Targets (issue 19; printed next to the numbers, for every gateway forwarder): router CPU per telemetry frame
at 1 kHz and 2 kHz <= 1.5 x mavlink-router's and <= the copy's; telemetry p50 at 1 kHz <= 1.1 x the copy; a
judged SET_ATTITUDE_TARGET at 1 kHz <= the copy's p50 + 30 us; p99 <= 1 ms both ways at every rate;
40k msg/s of the telemetry mix with < 0.1 % loss.

With a gateway benched, its CPU costs too (fresh child processes, CPU time so other load does not count):
`import gateway.cli` (best of 5; target <= 250 ms) and one tlog record (median of 5 x 100k; target <= 20 us).

`--duration S`: length of each 1 kHz and 2 kHz latency run and of each saturation step (the 100 Hz runs
last 2 S). `--quick`: a smoke configuration (1 repeat, 0.3 s runs, saturation at 40k only, no MAVProxy).

The tool needs only pymavlink's dialect (CRC_EXTRA, ids, enums, and the payload layouts through
`sim_vehicle.payloads`) and the gateway's command line; it does
not import the gateway (except for the opt-in `router` forwarder).
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import json
import math
import multiprocessing as mp
import os
import re
import selectors
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from binascii import crc_hqx
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterator

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as _mav  # noqa: E402  (after MAVLINK20)

from sim_vehicle import payloads  # noqa: E402  (payload fields from pymavlink's definitions, no gateway code)

REPO = Path(__file__).resolve().parent.parent

MSG_HEARTBEAT = _mav.MAVLINK_MSG_ID_HEARTBEAT
MSG_ATTITUDE = _mav.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = _mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_SET_ATTITUDE_TARGET = _mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
MSG_COMMAND_LONG = _mav.MAVLINK_MSG_ID_COMMAND_LONG
MSG_COMMAND_INT = _mav.MAVLINK_MSG_ID_COMMAND_INT
MSG_COMMAND_ACK = _mav.MAVLINK_MSG_ID_COMMAND_ACK
MSG_SET_MODE = _mav.MAVLINK_MSG_ID_SET_MODE
MSG_TIMESYNC = _mav.MAVLINK_MSG_ID_TIMESYNC
CRC_EXTRA = {MSG_HEARTBEAT: _mav.MAVLink_heartbeat_message.crc_extra,
             MSG_ATTITUDE: _mav.MAVLink_attitude_message.crc_extra,
             MSG_LOCAL_POSITION_NED: _mav.MAVLink_local_position_ned_message.crc_extra,
             MSG_SET_ATTITUDE_TARGET: _mav.MAVLink_set_attitude_target_message.crc_extra,
             MSG_COMMAND_ACK: _mav.MAVLink_command_ack_message.crc_extra,
             MSG_TIMESYNC: _mav.MAVLink_timesync_message.crc_extra}

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
GCS_SYSID, GCS_COMPID = 255, 190
MAV_TYPE_QUADROTOR, MAV_TYPE_GCS = _mav.MAV_TYPE_QUADROTOR, _mav.MAV_TYPE_GCS
MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_INVALID = _mav.MAV_AUTOPILOT_PX4, _mav.MAV_AUTOPILOT_INVALID
BASE_MODE = _mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _mav.MAV_MODE_FLAG_SAFETY_ARMED
PX4_OFFBOARD = 6 << 16                  # PX4 custom_mode: main mode OFFBOARD
PX4_AUTO_LOITER = (4 << 16) | (3 << 24)  # PX4 custom_mode: main mode AUTO, sub mode LOITER (its hold)
MAV_CMD_DO_SET_MODE = _mav.MAV_CMD_DO_SET_MODE
MAV_RESULT_ACCEPTED = _mav.MAV_RESULT_ACCEPTED
MAV_STATE_ACTIVE = _mav.MAV_STATE_ACTIVE
MAVLINK_VERSION = 3                     # HEARTBEAT.mavlink_version as MAVLink 1.0+ senders fill it
THRUST = 0.5
TYPE_MASK = (_mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | _mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
             | _mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)   # body rates ignored: attitude + thrust

BUF = 4 << 20
RATES = (100, 1000, 2000)               # latency probe rates, Hz
CPU_RATES = (1000, 2000)                # router CPU per telemetry frame reported at these rates
GUARDED_RATES = (100, 1000)             # the guarded direction (g->v) is not run at 2 kHz: judged commands at
                                        # 2 kHz are no use case (setpoint streams run at 250 Hz at most) and
                                        # a gateway behind on them would still be busy in the next runs
TELEMETRY_HZ = 100                      # vehicle side during the guarded runs: ATTITUDE + LPN 50 Hz each
TELEMETRY_LEAD_S = 0.3                  # ... started this long before the first command
TELEMETRY_TAIL_S = 0.6                  # ... and going on this long after the last (the gateway holds a
                                        # command for command_timeout 0.5 s: state stays fresh meanwhile)
WARMUP_S = 0.1                          # latency samples of the first 0.1 s (at most 5 %) are dropped
SATURATION_RATES = (10_000, 20_000, 40_000, 60_000, 80_000, 0)   # 0 = unpaced
UNPACED_POOL_PER_S = 200_000            # frames prepared for an unpaced step, per second of duration
HEARTBEAT_EVERY = 100                   # saturation mix: one HEARTBEAT every 100 frames
LOSS_OK = 0.001                         # < 0.1 %
SKIP_LOSS = 0.10                        # a forwarder losing more at a paced rate skips the higher ones
TARGET_RATIO = 1.1                      # telemetry p50 at 1 kHz <= 1.1 x the copy
TARGET_JUDGED_US = 30.0                 # judged SET_ATTITUDE_TARGET p50 at 1 kHz <= the copy's + 30 us
TARGET_CPU_X_ROUTER = 1.5               # router CPU per telemetry frame <= 1.5 x mavlink-router's
TARGET_CPU_X_COPY = 1.0                 # ... and <= the copy's
TARGET_P99_US = 1000.0
TARGET_RATE = 40_000
MAVLINK_ROUTERD_ENV = "ALTGUARD_BENCH_MAVLINK_ROUTERD"
GATEWAYS = {"gateway": None, "gateway-python": "python", "gateway-compiled": "compiled"}   # ALTGUARD_DATAPLANE
BASE_SUFFIX = "@base"        # a gateway forwarder run from --base-root
#: Gateway variants for attributing its cost (opt-in with --only, e.g. gateway-compiled-nolook): the suffix and
#: the configuration file given to it (the packaged defaults but these keys). Not a configuration to ship.
VARIANTS = {"-nolook": "safety:\n  flight_guard: false\n"}
DIRECTIONS = ("v->g", "g->v")


# ------------------------------------------------------------------------------------------ frames
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_HEARTBEAT = _mav.MAVLink_heartbeat_message
_ATTITUDE = _mav.MAVLink_attitude_message
_LPN = _mav.MAVLink_local_position_ned_message
_SAT = _mav.MAVLink_set_attitude_target_message
_SEQ_AT, _SEQ = payloads.field(_ATTITUDE, "time_boot_ms")          # the stamp of every frame (probe number of a SAT)
assert payloads.field(_LPN, "time_boot_ms")[0] == payloads.field(_SAT, "time_boot_ms")[0] == _SEQ_AT
_THRUST_AT, _THRUST = payloads.field(_SAT, "thrust")
_HEADER_V2 = 10                                                 # MAVLink 2 header bytes before the payload


def x25(data: bytes, crc_extra: int) -> int:
    """MAVLink's CRC-16/MCRF4XX over data then CRC_EXTRA (via the C crc_hqx on bit-reflected bytes)."""
    c = crc_hqx(_REV8[crc_extra:crc_extra + 1], crc_hqx(data.translate(_REV8), 0xFFFF))
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def frame(msgid: int, payload: bytes, sysid: int, compid: int, seq: int) -> bytes:
    """A MAVLink 2 frame (unsigned, trailing payload zeros truncated)."""
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    body = bytes((n, 0, 0, seq & 0xFF, sysid, compid, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)) + payload[:n]
    return b"\xfd" + body + struct.pack("<H", x25(body, CRC_EXTRA[msgid]))


def vehicle_heartbeat(seq: int = 0, custom_mode: int = PX4_OFFBOARD) -> bytes:
    return frame(MSG_HEARTBEAT, payloads.pack(_HEARTBEAT, custom_mode=custom_mode, type=MAV_TYPE_QUADROTOR,
                                          autopilot=MAV_AUTOPILOT_PX4, base_mode=BASE_MODE,
                                          system_status=MAV_STATE_ACTIVE, mavlink_version=MAVLINK_VERSION),
                 VEHICLE_SYSID, VEHICLE_COMPID, seq)


def gcs_heartbeat(seq: int = 0) -> bytes:
    return frame(MSG_HEARTBEAT, payloads.pack(_HEARTBEAT, custom_mode=0, type=MAV_TYPE_GCS, autopilot=MAV_AUTOPILOT_INVALID,
                                          base_mode=0, system_status=MAV_STATE_ACTIVE, mavlink_version=MAVLINK_VERSION),
                 GCS_SYSID, GCS_COMPID, seq)


_COMMAND_LONG = _mav.MAVLink_command_long_message
_COMMAND_INT = _mav.MAVLink_command_int_message
_SET_MODE = _mav.MAVLink_set_mode_message
_COMMAND_ACK = _mav.MAVLink_command_ack_message
_TIMESYNC = _mav.MAVLink_timesync_message
_PAYLOAD_LEN = {MSG_COMMAND_LONG: 33, MSG_COMMAND_INT: 35, MSG_SET_MODE: 6,   # MAVLink 1 lengths (extensions unused)
                MSG_TIMESYNC: 16}


def _fields(msg_class, payload: bytes, *names: str) -> tuple:
    out = []
    for name in names:
        at, st = payloads.field(msg_class, name)
        out.append(st.unpack_from(payload, at)[0])
    return tuple(out)


class FakeVehicleMode:
    """The fake vehicle's flight mode, followed as PX4 follows mode changes (one per Endpoints).

    It starts in OFFBOARD (armed). A mode change to PX4's hold, AUTO.LOITER, addressed to the vehicle
    (1, 1) or to its system's component 0 (COMMAND_LONG / COMMAND_INT MAV_CMD_DO_SET_MODE with param2 4, param3
    3, or SET_MODE with custom_mode PX4_AUTO_LOITER; what the gateway's held setpoint and fallback send,
    gateway.guards.thrust_report.request_hold) is answered COMMAND_ACK ACCEPTED (the commands; SET_MODE has no
    ack) and the vehicle heartbeats AUTO.LOITER from then on. Any other frame is ignored, as before.
    `offboard()` switches it back: a guarded run calls it once its first setpoint is sent (a PX4 client
    streams setpoints before it asks for OFFBOARD), so that every guarded run starts under external control
    and, once the run's client went silent and the gateway asked for HOLD, the gateway stops holding and
    re-judging the setpoint (which otherwise would go on at filter_rate_hz and be counted in the next runs
    and in the idle figure).

    It answers the gateway's TIMESYNC requests (tc1 0) as PX4 does: tc1 its boot clock in ns, ts1 echoed. Its
    boot clock is the stamp of the newest telemetry frame it sent (`sent`) plus the time since. Without the
    answers the gateway bounds the telemetry's age by state_timeout (0.2 s) more than it measures, and judged
    the first setpoint of every guarded run (an empty command window: the vehicle had just re-entered
    OFFBOARD) with any thrust possibly acting over that horizon: infeasible, thrust 0.0, and the next 0.26 s
    of setpoints limited."""

    def __init__(self) -> None:
        self.custom_mode = PX4_OFFBOARD
        self.acks = 0
        self._clock: tuple[int, float] | None = None     # (newest stamp sent, ms; time.perf_counter() then)
        self.timesyncs = 0

    def sent(self, stamp_ms: int) -> None:
        """The vehicle sent a telemetry frame stamped `stamp_ms` now (its boot clock reads that now)."""
        self._clock = (stamp_ms, time.perf_counter())

    def offboard(self) -> None:
        self.custom_mode = PX4_OFFBOARD

    def heartbeat(self, seq: int = 0) -> bytes:
        return vehicle_heartbeat(seq, self.custom_mode)

    def handle(self, d: bytes) -> bytes | None:
        """Follow frame `d` (received on the vehicle socket); the answer to send back (COMMAND_ACK,
        TIMESYNC), else None."""
        if len(d) < 12 or d[0] != 0xFD or d[8] or d[9] or d[7] not in _PAYLOAD_LEN:
            return None
        msgid = d[7]
        p = d[10:10 + d[1]].ljust(_PAYLOAD_LEN[msgid], b"\0")
        if msgid == MSG_TIMESYNC:
            tc1, ts1 = _fields(_TIMESYNC, p, "tc1", "ts1")
            if tc1 != 0 or self._clock is None:
                return None
            stamp_ms, at = self._clock
            self.timesyncs += 1
            return frame(MSG_TIMESYNC, payloads.pack(_TIMESYNC, tc1=int((stamp_ms + (time.perf_counter() - at) * 1e3) * 1e6),
                                                     ts1=ts1), VEHICLE_SYSID, VEHICLE_COMPID, self.timesyncs)
        if msgid == MSG_SET_MODE:
            custom_mode, tsys = _fields(_SET_MODE, p, "custom_mode", "target_system")
            if tsys == VEHICLE_SYSID and custom_mode == PX4_AUTO_LOITER:
                self.custom_mode = PX4_AUTO_LOITER
            return None
        cls = _COMMAND_LONG if msgid == MSG_COMMAND_LONG else _COMMAND_INT
        cmd, tsys, tcomp, p2, p3 = _fields(cls, p, "command", "target_system", "target_component", "param2", "param3")
        if cmd != MAV_CMD_DO_SET_MODE or tsys != VEHICLE_SYSID or tcomp not in (0, VEHICLE_COMPID) \
                or (p2, p3) != (4.0, 3.0):
            return None
        self.custom_mode = PX4_AUTO_LOITER
        self.acks += 1
        ack = payloads.pack(_COMMAND_ACK, command=cmd, result=MAV_RESULT_ACCEPTED, progress=0, result_param2=0,
                            target_system=d[5], target_component=d[6])
        return frame(MSG_COMMAND_ACK, ack, VEHICLE_SYSID, VEHICLE_COMPID, self.acks)


def telemetry(n: int, i: int | None = None, num: int | None = None) -> bytes:
    """Telemetry frame with time_boot_ms n, number i of its stream (default n): ATTITUDE for even i,
    LOCAL_POSITION_NED for odd i; `num` the vehicle's frame number (default i), its low byte the header's
    seq (`frame_key`)."""
    s = n & 0xFFFFFFFF
    if i is not None:
        n = i
    seq = n if num is None else num
    if n & 1 == 0:
        p = payloads.pack(_ATTITUDE, time_boot_ms=s, roll=0.01, pitch=-0.02, yaw=0.5, rollspeed=0.001,
                      pitchspeed=-0.001, yawspeed=0.002)
        return frame(MSG_ATTITUDE, p, VEHICLE_SYSID, VEHICLE_COMPID, seq)
    a = n * 0.002
    p = payloads.pack(_LPN, time_boot_ms=s, x=1.0, y=2.0, z=-5.0 + 0.2 * math.sin(a), vx=0.01, vy=-0.01,
                  vz=0.1 * math.cos(a))
    return frame(MSG_LOCAL_POSITION_NED, p, VEHICLE_SYSID, VEHICLE_COMPID, seq)


def frame_key(stamp_ms: int, num: int) -> int:
    """The identity of a telemetry frame: its time_boot_ms and the low byte of its frame number (header seq)."""
    return ((stamp_ms & 0xFFFFFFFF) << 8) | (num & 0xFF)


def attitude_target(n: int) -> bytes:
    """SET_ATTITUDE_TARGET number n (time_boot_ms = n) to (1, 1): level unit quaternion, thrust 0.5."""
    p = payloads.pack(_SAT, time_boot_ms=n & 0xFFFFFFFF, q=(1.0, 0.0, 0.0, 0.0), body_roll_rate=0.0, body_pitch_rate=0.0,
                  body_yaw_rate=0.0, thrust=THRUST, target_system=VEHICLE_SYSID, target_component=VEHICLE_COMPID,
                  type_mask=TYPE_MASK)
    return frame(MSG_SET_ATTITUDE_TARGET, p, GCS_SYSID, GCS_COMPID, n)


def parse_telemetry(d: bytes) -> int | None:
    """`frame_key` of an ATTITUDE/LOCAL_POSITION_NED frame of the fake vehicle, else None."""
    if len(d) >= 14 and d[0] == 0xFD and d[7] in (MSG_ATTITUDE, MSG_LOCAL_POSITION_NED) and not d[8] \
            and not d[9] and d[5] == VEHICLE_SYSID and d[6] == VEHICLE_COMPID:
        return (_SEQ.unpack_from(d, _HEADER_V2 + _SEQ_AT)[0] << 8) | d[4]
    return None


def is_vehicle_heartbeat(d: bytes) -> bool:
    return len(d) >= 12 and d[0] == 0xFD and d[7] == MSG_HEARTBEAT and not d[8] and not d[9] \
        and d[5] == VEHICLE_SYSID and d[6] == VEHICLE_COMPID


def parse_attitude_target(d: bytes) -> tuple[int, float] | None:
    """(sequence number, thrust) of the tool's SET_ATTITUDE_TARGET as it arrived, else None.

    Only frames with the GCS's source ids count: the gateway's own re-emitted setpoints (component 191 of
    the vehicle's system) are not the measured frames.
    """
    if len(d) >= 14 and d[0] == 0xFD and d[7] == MSG_SET_ATTITUDE_TARGET and not d[8] and not d[9] \
            and d[5] == GCS_SYSID and d[6] == GCS_COMPID:
        p = d[10:10 + d[1]]
        if len(p) < _THRUST_AT + _THRUST.size:
            p = p.ljust(_THRUST_AT + _THRUST.size, b"\0")
        return _SEQ.unpack_from(p, _SEQ_AT)[0], _THRUST.unpack_from(p, _THRUST_AT)[0]
    return None


def stamp_step(rate_hz: int) -> int:
    """Number step per SET_ATTITUDE_TARGET probe at rate_hz (its time_boot_ms): 1000 / rate, never 0."""
    return max(1, 1000 // rate_hz)


PREPARE_MS = 30             # a run starts this much + PREPARE_US_PER_FRAME per frame after it was scheduled
PREPARE_US_PER_FRAME = 10   # (a telemetry frame takes ~7 us to prepare on this machine)


class SeqCounter:
    """The fake vehicle's numbers (one per forwarder): frame numbers, strictly increasing over the whole run
    (the header seq byte of its telemetry, the SET_ATTITUDE_TARGET probes' number), and its boot clock
    (`boot_ms`: ms since it started, `start` ms at its creation; the telemetry's time_boot_ms)."""

    def __init__(self, start: int = 1_000) -> None:
        self.next = start
        self._lock = threading.Lock()          # the keepalive thread takes numbers too
        self.t0_ns = time.perf_counter_ns() - start * 1_000_000    # CLOCK_MONOTONIC: the same in forked children

    def boot_ms(self, t_ns: int | None = None) -> int:
        """The boot clock at perf_counter_ns `t_ns` (default now)."""
        return ((time.perf_counter_ns() if t_ns is None else t_ns) - self.t0_ns) // 1_000_000

    def start_ms(self, n: int) -> int:
        """The boot ms (a whole ms ahead) at which a run of n frames, to be prepared first, is to start."""
        return self.boot_ms() + 1 + PREPARE_MS + n * PREPARE_US_PER_FRAME // 1000

    def wait_for(self, ms: int) -> int:
        """Sleep until the boot clock reads `ms`; the perf_counter_ns the run starts at (now if past)."""
        at = self.t0_ns + ms * 1_000_000
        t = time.perf_counter_ns()
        if t >= at:                 # preparing overran: start now, the stamps older by the overrun
            return t
        while (left := at - time.perf_counter_ns()) > 0:
            time.sleep(left / 1e9)
        return at

    def take(self, n: int, gap: int = 1_000) -> int:
        """The first of n numbers, `gap` more left unused after them."""
        with self._lock:
            base = self.next
            self.next += n + gap
            if self.next >= 1 << 32:
                raise RuntimeError("sequence numbers exhausted")
            return base


# ----------------------------------------------------------------------------------------- sockets
def udp_socket(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        s.setsockopt(socket.SOL_SOCKET, opt, BUF)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


def probed_free_port() -> int:
    """A port free right now, released for a child to bind: only for a forwarder that must be given the
    port it listens on and cannot say which one it bound (MAVProxy's --master udpin; a gateway from another
    checkout, which may predate the banner naming bound ports). Another process may take it in between."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_ports(path: Path, pattern: str, proc: subprocess.Popen, timeout: float = 60.0) -> tuple[int, int]:
    """The two ports (groups 1 and 2 of `pattern`) a forwarder asked for port 0 says it bound, from its log."""
    deadline = time.monotonic() + timeout
    regex = re.compile(pattern)
    while True:
        m = regex.search(path.read_text(errors="replace") if path.exists() else "")
        if m is not None:
            return int(m.group(1)), int(m.group(2))
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{path.name}: no line matching {pattern!r}")
        time.sleep(0.02)


def drain(s: socket.socket, on_frame: Callable[[bytes], None] | None = None) -> int:
    """Read what is queued on `s` (each datagram to `on_frame`, if given); the number read."""
    n = 0
    while True:
        try:
            d = s.recv(65536)
            n += 1
            if on_frame is not None:
                on_frame(d)
        except BlockingIOError:
            return n
        except OSError:
            continue


# ------------------------------------------------------------------------------------ router CPU
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def parse_stat(text: str) -> tuple[int, float]:
    """(session id, utime + stime in s) from the text of /proc/PID/stat (the command name, in parentheses,
    may hold spaces and parentheses: the fields are read after the last ')')."""
    f = text[text.rindex(")") + 2:].split()
    return int(f[3]), (int(f[11]) + int(f[12])) / _CLK_TCK


def process_cpu_s(pid: int) -> float | None:
    """CPU time of process pid so far (user + system, all its threads), s: its process CPU clock
    (clock_gettime on MAKE_PROCESS_CPUCLOCK(pid, CPUCLOCK_SCHED), ns resolution), else /proc/PID/stat's
    utime + stime (clock ticks, 10 ms); None when the process is gone."""
    with contextlib.suppress(OSError, OverflowError, ValueError, AttributeError):
        return time.clock_gettime((~pid << 3) | 2)
    try:
        return parse_stat(Path(f"/proc/{pid}/stat").read_text())[1]
    except (OSError, ValueError, IndexError):
        return None


def session_cpu_s(sid: int) -> float | None:
    """CPU time of every live process of session sid (a forwarder started in its own session, with its
    children if it has any), s; None when the session leader is gone or /proc is not there."""
    lead = process_cpu_s(sid)
    if lead is None:
        return None
    total = lead
    with contextlib.suppress(OSError):
        for d in os.listdir("/proc"):
            if not d.isdigit() or int(d) == sid:
                continue
            try:
                if parse_stat(Path(f"/proc/{d}/stat").read_text())[0] != sid:
                    continue
            except (OSError, ValueError, IndexError):
                continue
            total += process_cpu_s(int(d)) or 0.0
    return total


def is_peer_frame(d: bytes, to_gcs: bool) -> bool:
    """A frame of the fake vehicle arriving at the GCS socket (to_gcs) or of the fake GCS arriving at the
    vehicle socket: what a forwarder delivered (its own frames, e.g. the gateway's, are not counted)."""
    if len(d) < 12 or d[0] != 0xFD:
        return False
    return (d[5] == VEHICLE_SYSID and d[6] == VEHICLE_COMPID) if to_gcs else (d[5] == GCS_SYSID and d[6] == GCS_COMPID)


# ------------------------------------------------------------------------------- the socket copy
def run_relay(port_a: int, port_b: int) -> None:
    """The baseline: two udpin sockets; whatever arrives on one goes to the last peer of the other."""
    a, b = udp_socket(port_a), udp_socket(port_b)
    print(f"relay listening on {a.getsockname()[1]} {b.getsockname()[1]}", flush=True)   # ports asked as 0
    peer = {a: None, b: None}
    other = {a: b, b: a}
    sel = selectors.DefaultSelector()
    sel.register(a, selectors.EVENT_READ)
    sel.register(b, selectors.EVENT_READ)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    while True:
        for key, _ in sel.select():
            s = key.fileobj
            o = other[s]
            while True:
                try:
                    data, addr = s.recvfrom(65536)
                except BlockingIOError:
                    break
                except OSError:
                    continue
                peer[s] = addr
                dest = peer[o]
                if dest is not None:
                    try:
                        o.sendto(data, dest)
                    except OSError:
                        pass


def run_router(port_a: int, port_b: int) -> None:
    """The bare Router between udpin:A (vehicle) and udpin:B (GCS) (opt-in forwarder `router`)."""
    sys.path.insert(0, str(REPO))
    from gateway.mavlink.links import open_link
    from gateway.mavlink.router import Router
    vehicle, gcs = open_link(f"udpin:127.0.0.1:{port_a}", "vehicle"), open_link(f"udpin:127.0.0.1:{port_b}", "gcs")
    print(f"router listening on {vehicle.local_address[1]} {gcs.local_address[1]}", flush=True)
    router = Router(vehicle, [gcs])
    signal.signal(signal.SIGTERM, lambda *_: router.stop())
    signal.signal(signal.SIGINT, lambda *_: router.stop())
    router.run()


# ------------------------------------------------------------------------------------ forwarders
@dataclass
class Endpoints:
    """The tool's two sockets and where each sends (None: learned from the first datagram)."""

    vehicle: socket.socket
    gcs: socket.socket
    vehicle_dest: tuple | None
    gcs_dest: tuple | None
    log: Path | None = None
    proc: subprocess.Popen | None = None
    mode: FakeVehicleMode = field(default_factory=FakeVehicleMode)

    def serve_vehicle(self, d: bytes) -> None:
        """The fake vehicle's answer to frame `d` received on its socket (`FakeVehicleMode`)."""
        ack = self.mode.handle(d)
        if ack is not None:
            with contextlib.suppress(OSError):
                self.vehicle.sendto(ack, self.vehicle_dest)

    def drain_vehicle(self) -> int:
        return drain(self.vehicle, self.serve_vehicle)

    def cpu_s(self) -> float | None:
        """The forwarder's CPU time so far (its session's), s; None without a process (direct)."""
        return session_cpu_s(self.proc.pid) if self.proc is not None else None

    def check_alive(self) -> None:
        """Raise, with the end of its log, if the forwarder process has exited."""
        if self.proc is not None and self.proc.poll() is not None:
            tail = self.log.read_text(errors="replace")[-2000:] if self.log and self.log.exists() else ""
            raise RuntimeError(f"forwarder exited with code {self.proc.returncode}:\n{tail}")


class Forwarder:
    def __init__(self, name: str, note: str) -> None:
        self.name = name
        self.note = note

    @contextlib.contextmanager
    def started(self, workdir: Path) -> Iterator[Endpoints]:
        raise NotImplementedError


class Direct(Forwarder):
    @contextlib.contextmanager
    def started(self, workdir: Path) -> Iterator[Endpoints]:
        v, g = udp_socket(), udp_socket()
        try:
            yield Endpoints(v, g, g.getsockname(), v.getsockname())
        finally:
            v.close()
            g.close()


class Process(Forwarder):
    """A forwarder process listening on udpin A (vehicle side); GCS side udpin B, or (gcs_out) sending to
    our GCS socket bound at B. With `ports` (a regular expression whose groups 1 and 2 are A and B) it is
    asked for port 0 on both and says in its log which ports it bound; without, A is probed free (see
    `probed_free_port`) and, gcs_out, B is our socket's port (bound to port 0 first)."""

    def __init__(self, name: str, argv_fn, note: str, gcs_out: bool = False, root: Path = REPO,
                 ports: str | None = None, env: dict[str, str | None] | None = None) -> None:
        super().__init__(name, note)
        self.argv_fn = argv_fn
        self.gcs_out = gcs_out
        self.root = root
        self.ports = ports
        self.env = env or {}          # set in the child's environment; None: removed from it

    def argv(self, a: int, b: int, workdir: Path) -> list[str]:
        return self.argv_fn(a, b)

    @contextlib.contextmanager
    def started(self, workdir: Path) -> Iterator[Endpoints]:
        g = udp_socket()
        if self.ports is not None:
            a, b = 0, 0
        else:
            a, b = probed_free_port(), (g.getsockname()[1] if self.gcs_out else probed_free_port())
        v = udp_socket()
        log_path = workdir / f"{self.name}.log"
        log = open(log_path, "wb")
        env = {**os.environ,
               "PYTHONPATH": os.pathsep.join(filter(None, [str(self.root), os.environ.get("PYTHONPATH")])),
               "XDG_CONFIG_HOME": str(workdir / "xdg")}
        for key, value in self.env.items():
            if value is None:
                env.pop(key, None)
            else:
                env[key] = value
        proc = None
        try:
            proc = subprocess.Popen(self.argv(a, b, workdir), stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                    cwd=workdir, env=env, start_new_session=True)
            if self.ports is not None:
                a, b = wait_for_ports(log_path, self.ports, proc)
            yield Endpoints(v, g, ("127.0.0.1", a), None if self.gcs_out else ("127.0.0.1", b), log_path, proc)
        finally:
            if proc is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(10)
            log.close()
            v.close()
            g.close()


class GatewayProcess(Process):
    """A gateway forwarder; `config` (YAML text, None: the packaged defaults) is written beside its log and
    given as --config (a VARIANTS entry)."""

    def __init__(self, *args, config: str | None = None, **kw) -> None:
        super().__init__(*args, **kw)
        self.config = config

    def argv(self, a: int, b: int, workdir: Path) -> list[str]:
        if self.config is None:
            return self.argv_fn(a, b)
        path = workdir / f"{self.name}.yaml"
        path.write_text(self.config)
        return [*self.argv_fn(a, b), "--config", str(path)]


def mavlink_router_conf(vehicle_port: int, gcs_port: int) -> str:
    """mavlink-routerd's configuration: no TCP server, no statistics, the vehicle side a UDP server (udpin)
    on vehicle_port, the GCS side a UDP client (udpout) to this tool's GCS socket on gcs_port."""
    return (f"[General]\nTcpServerPort=0\nReportStats=false\n\n"
            f"[UdpEndpoint vehicle]\nMode=Server\nAddress=127.0.0.1\nPort={vehicle_port}\n\n"
            f"[UdpEndpoint gcs]\nMode=Normal\nAddress=127.0.0.1\nPort={gcs_port}\n")


class MavlinkRouter(Process):
    """mavlink-routerd between udpin A (vehicle; A probed free: it refuses port 0) and udpout to our GCS
    socket (bound to port 0), configured by a temporary file (and an empty configuration directory, so
    that nothing of /etc/mavlink-router applies)."""

    def __init__(self, binary: str) -> None:
        super().__init__("mavlink-router", None, f"mavlink-routerd ({binary}), one UDP endpoint toward each side",
                         gcs_out=True)
        self.binary = binary

    def argv(self, a: int, b: int, workdir: Path) -> list[str]:
        conf, confd = workdir / "mavlink-router.conf", workdir / "mavlink-router.d"
        confd.mkdir(exist_ok=True)
        conf.write_text(mavlink_router_conf(a, b))
        return [self.binary, "-c", str(conf), "-d", str(confd)]


def find_mavlink_routerd(option: str | None) -> str | None:
    """The mavlink-routerd to bench: --mavlink-routerd, else $ALTGUARD_BENCH_MAVLINK_ROUTERD, else on PATH;
    None if that is not an executable file."""
    path = option or os.environ.get(MAVLINK_ROUTERD_ENV) or shutil.which("mavlink-routerd")
    return path if path and os.path.isfile(path) and os.access(path, os.X_OK) else None


def handshake(ep: Endpoints, timeout: float = 60.0) -> None:
    """Announce both sides until each receives the other's heartbeat through the forwarder (then every
    peer is learned and the gateway knows its vehicle). Polls at 10 Hz; no fixed sleep."""
    deadline = time.monotonic() + timeout
    got_v = got_g = False
    sel = selectors.DefaultSelector()
    sel.register(ep.vehicle, selectors.EVENT_READ)
    sel.register(ep.gcs, selectors.EVENT_READ)
    hv, hg = ep.mode.heartbeat(), gcs_heartbeat()
    try:
        while not (got_v and got_g):
            ep.check_alive()
            if time.monotonic() > deadline:
                tail = ep.log.read_text(errors="replace")[-2000:] if ep.log and ep.log.exists() else ""
                raise RuntimeError(f"forwarder did not pass heartbeats both ways in {timeout:.0f} s:\n{tail}")
            ep.vehicle.sendto(hv, ep.vehicle_dest)
            if ep.gcs_dest is not None:
                ep.gcs.sendto(hg, ep.gcs_dest)
            for key, _ in sel.select(0.1):
                s = key.fileobj
                while True:
                    try:
                        data, addr = s.recvfrom(65536)
                    except BlockingIOError:
                        break
                    except OSError:
                        continue
                    if s is ep.gcs and is_vehicle_heartbeat(data):
                        got_g = True
                        if ep.gcs_dest is None:
                            ep.gcs_dest = addr
                    elif s is ep.vehicle and len(data) > 7 and data[0] == 0xFD and data[7] == MSG_HEARTBEAT \
                            and data[5] == GCS_SYSID:
                        got_v = True
    finally:
        sel.close()
    ep.drain_vehicle()
    drain(ep.gcs)


KEEPALIVE_TELEMETRY_HZ = 20            # between runs: ATTITUDE and LOCAL_POSITION_NED at 10 Hz each


class Keepalive:
    """What a real vehicle and GCS send anyway to the gateway and the bare router while they are not measured
    (other forwarders are): every 0.5 s a vehicle HEARTBEAT, so that the gateway never sees its vehicle
    vanish (3 s of silence) and reappear (a burst of interval and parameter requests), and a GCS HEARTBEAT,
    so that the GCS peer is not forgotten as idle (`peer_idle_s`) during the vehicle -> GCS runs; and the
    vehicle's telemetry at KEEPALIVE_TELEMETRY_HZ (stamped with the endpoint's boot clock as it is sent),
    so that the gateway's state stays fresh: a vehicle heartbeating OFFBOARD and armed with no telemetry is
    stale to it, and it would spend the time between runs in its fallback, commanding HOLD (some % of a core,
    counted in the next run). The telemetry pauses for an endpoint while it is measured (`measuring`): the
    run's own frames, stamped on its schedule, must be the only stamped ones it sees. While an
    endpoint is not measured its vehicle socket is read here too (every tick): the fake vehicle answers the
    gateway's mode requests (`FakeVehicleMode`), and its heartbeat says its mode."""

    def __init__(self, eps: list[Endpoints], seqs: Callable[[Endpoints], SeqCounter] | None = None) -> None:
        self.eps = eps
        self.seqs = seqs                        # each endpoint's own counter: its stamps at real-time pace
        self._busy: set[int] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="keepalive", daemon=True)

    @contextlib.contextmanager
    def measuring(self, ep: Endpoints) -> Iterator[None]:
        with self._lock:
            self._busy.add(id(ep))
        try:
            yield
        finally:
            with self._lock:
                self._busy.discard(id(ep))

    def _run(self) -> None:
        gcs_hb = gcs_heartbeat()
        period = 1.0 / KEEPALIVE_TELEMETRY_HZ
        ticks_per_hb = max(1, round(0.5 / period))
        tick = 0
        while not self._stop.wait(period):
            tick += 1
            with self._lock:                # the vehicle follows the gateway's mode requests (FakeVehicleMode)
                for ep in self.eps:
                    if id(ep) not in self._busy:
                        ep.drain_vehicle()
            if tick % ticks_per_hb == 0:
                for ep in self.eps:
                    with contextlib.suppress(OSError):
                        ep.vehicle.sendto(ep.mode.heartbeat(), ep.vehicle_dest)
                        ep.gcs.sendto(gcs_hb, ep.gcs_dest)
            if self.seqs is None:
                continue
            with self._lock:
                for ep in self.eps:
                    if id(ep) not in self._busy:
                        seqs = self.seqs(ep)
                        num = seqs.take(1, gap=0)
                        stamp = seqs.boot_ms()
                        with contextlib.suppress(OSError):
                            ep.vehicle.sendto(telemetry(stamp, tick, num), ep.vehicle_dest)
                        ep.mode.sent(stamp)

    def __enter__(self) -> "Keepalive":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2)


# -------------------------------------------------------------------------------------- latency
@dataclass
class Latency:
    p50_us: float
    p99_us: float
    sent: int
    received: int
    loss: float
    unchanged: int = 0          # guarded direction: thrust arrived as sent
    rewritten: int = 0          # guarded direction: thrust arrived changed
    rewritten_thrust: list[float] = field(default_factory=list)   # a few of the changed values
    forwarded: int = 0          # frames of the fake vehicle and GCS delivered during the run (both sides)
    cpu_s: float = float("nan")  # the forwarder's CPU time over the run (nan: no process)
    wall_s: float = float("nan")  # the run's wall time

    @property
    def cpu_us_per_frame(self) -> float:
        return self.cpu_s * 1e6 / self.forwarded if self.forwarded else float("nan")

    @property
    def cpu_pct(self) -> float:
        """% of one core: CPU time / wall time of the run."""
        return 100.0 * self.cpu_s / self.wall_s if self.wall_s > 0 else float("nan")


def percentile(sorted_vals: list[int], q: float) -> float:
    return sorted_vals[min(len(sorted_vals) - 1, int(len(sorted_vals) * q))] / 1000.0


def measure_latency(ep: Endpoints, direction: str, rate_hz: int, duration_s: float,
                    seqs: SeqCounter) -> Latency:
    """Probes at rate_hz for duration_s in `direction`; receive both sockets in the same loop.

    v->g: the probes are the telemetry mix (ATTITUDE / LOCAL_POSITION_NED alternating), plus a HEARTBEAT
    at 1 Hz (not timed). g->v: the probes are SET_ATTITUDE_TARGET; the vehicle side sends its telemetry at
    TELEMETRY_HZ (+ HEARTBEAT 1 Hz) from TELEMETRY_LEAD_S before the first probe until the last reply.
    Sends that fall behind by more than 5 periods (the process was descheduled) are skipped, not burst.
    """
    guarded = direction == "g->v"
    n = max(1, int(rate_hz * duration_s))
    period = int(1e9 / rate_hz)
    tel_period = int(1e9 / TELEMETRY_HZ)
    n_tel = int((duration_s + TELEMETRY_LEAD_S + TELEMETRY_TAIL_S + 1.0) * TELEMETRY_HZ) if guarded else 0
    start = seqs.start_ms(n + n_tel)          # the boot ms of t0: the stamps follow the schedule from there
    if guarded:
        step = stamp_step(rate_hz)
        base = seqs.take(n * step)
        keys = [base + i * step for i in range(n)]      # the probes' numbers (their time_boot_ms)
        probes = [attitude_target(k) for k in keys]
        tx, dest, rx = ep.gcs, ep.gcs_dest, ep.vehicle
        tel_num = seqs.take(n_tel)
        tel_stamps = [start + i * tel_period // 1_000_000 for i in range(n_tel)]
        tel = [telemetry(st, i, tel_num + i) for i, st in enumerate(tel_stamps)]
    else:
        num = seqs.take(n)
        stamps = [start + i * period // 1_000_000 for i in range(n)]
        keys = [frame_key(st, num + i) for i, st in enumerate(stamps)]
        probes = [telemetry(st, i, num + i) for i, st in enumerate(stamps)]
        tx, dest, rx = ep.vehicle, ep.vehicle_dest, ep.gcs
        tel, tel_stamps = [], []
    ep.drain_vehicle()
    drain(ep.gcs)
    sel = selectors.DefaultSelector()
    sel.register(ep.vehicle, selectors.EVENT_READ)
    sel.register(ep.gcs, selectors.EVENT_READ)
    sent_at: dict[int, int] = {}
    lat: dict[int, int] = {}
    thrust_of: dict[int, float] = {}
    now = time.perf_counter_ns
    forwarded = 0
    t0 = seqs.wait_for(start)
    cpu0 = ep.cpu_s()
    t_probe = t0 + (int(TELEMETRY_LEAD_S * 1e9) if guarded else 0)
    t_tel = t0
    t_hb = t0
    i_probe = i_tel = 0
    end = tel_end = 1 << 62        # replies awaited until `end`; vehicle side sends until `tel_end`
    try:
        while True:
            t = now()
            if i_probe < n and t >= t_probe:
                late = (t - t_probe) // period
                if late > 5:                    # descheduled: drop the frames missed, keep the schedule
                    i_probe = min(n, i_probe + late)
                    t_probe += late * period
                if i_probe < n:
                    sent_at[keys[i_probe]] = now()
                    try:
                        tx.sendto(probes[i_probe], dest)
                    except OSError:
                        pass
                    i_probe += 1
                    t_probe += period
                    if guarded and ep.mode.custom_mode != PX4_OFFBOARD:   # setpoints streaming: the client
                        ep.mode.offboard()                                  # enters OFFBOARD
                        t_hb = t                    # ... and the vehicle says so now
                if i_probe == n:
                    end = t + 500_000_000
                    tel_end = t + int(TELEMETRY_TAIL_S * 1e9) if guarded else t
                continue
            if i_tel < len(tel) and t >= t_tel and t < tel_end:
                late = (t - t_tel) // tel_period
                if late > 5:
                    i_tel = min(len(tel), i_tel + late)
                    t_tel += late * tel_period
                if i_tel < len(tel):
                    with contextlib.suppress(OSError):
                        ep.vehicle.sendto(tel[i_tel], ep.vehicle_dest)
                    ep.mode.sent(tel_stamps[i_tel])
                    i_tel += 1
                    t_tel += tel_period
                continue
            if t >= t_hb and t < tel_end:
                with contextlib.suppress(OSError):
                    ep.vehicle.sendto(ep.mode.heartbeat(), ep.vehicle_dest)
                t_hb += 1_000_000_000
                continue
            if i_probe == n and (t >= end or len(lat) == len(sent_at)) and (t >= tel_end or i_tel >= len(tel)):
                break
            due = t_probe if i_probe < n else (tel_end if len(lat) == len(sent_at) else min(end, tel_end))
            if t < tel_end:
                due = min(due, t_hb, t_tel if i_tel < len(tel) else due)
            for key, _ in sel.select(max(0.0, (due - t) / 1e9)):
                s = key.fileobj
                while True:
                    try:
                        data = s.recv(65536)
                    except BlockingIOError:
                        break
                    except OSError:
                        continue
                    t_rx = now()
                    if is_peer_frame(data, s is ep.gcs):
                        forwarded += 1
                    if s is ep.vehicle:
                        ep.serve_vehicle(data)
                    if s is not rx:
                        continue
                    if guarded:
                        parsed = parse_attitude_target(data)
                        if parsed is None:
                            continue
                        seq, thrust = parsed
                    else:
                        seq = parse_telemetry(data)
                        thrust = THRUST
                    ts = sent_at.get(seq)
                    if ts is not None and seq not in lat:
                        lat[seq] = t_rx - ts
                        thrust_of[seq] = thrust
    finally:
        sel.close()
    wall_s = (now() - t0) / 1e9
    cpu1 = ep.cpu_s()
    cpu_s = cpu1 - cpu0 if cpu0 is not None and cpu1 is not None else float("nan")
    skip = min(n // 20, int(rate_hz * WARMUP_S))
    warm = set(keys[skip:])
    vals = sorted(v for k, v in lat.items() if k in warm)
    sent = len(sent_at)
    changed = [x for x in thrust_of.values() if x != THRUST]
    out = Latency(float("nan"), float("nan"), sent, len(lat), 1 - len(lat) / sent if sent else 1.0,
                  len(thrust_of) - len(changed), len(changed), sorted(set(round(x, 4) for x in changed))[:5],
                  forwarded, cpu_s, wall_s)
    if vals:
        out.p50_us, out.p99_us = percentile(vals, 0.5), percentile(vals, 0.99)
    return out


# ----------------------------------------------------------------------------------- saturation
@dataclass
class Throughput:
    offered: int       # msg/s, 0 = unpaced
    sent_rate: float   # msg/s actually sent
    delivered: float   # msg/s received (first to last reception)
    loss: float
    received: int = 0
    cpu_s: float = float("nan")   # the forwarder's CPU time over the step (sender ready to receiver done)

    @property
    def cpu_us_per_frame(self) -> float:
        return self.cpu_s * 1e6 / self.received if self.received else float("nan")


def saturation_stamp(start_ms: int, i: int, rate: int) -> int:
    """time_boot_ms of frame i of a saturation step starting at boot ms start_ms, on the schedule of `rate`
    msg/s (0, unpaced: UNPACED_POOL_PER_S, its nominal rate)."""
    return start_ms + i * 1000 // (rate or UNPACED_POOL_PER_S)


def saturation_frames(start_ms: int, num: int, n: int, rate: int = 0) -> list[bytes]:
    """The telemetry mix: ATTITUDE / LOCAL_POSITION_NED alternating, a HEARTBEAT every HEARTBEAT_EVERY;
    telemetry frame i numbered num + i, stamped on the step's schedule (`saturation_stamp`)."""
    assert (rate or UNPACED_POOL_PER_S) < 256_000            # < 256 frames a ms: `frame_key` unique
    hbs = [vehicle_heartbeat(1 + k) for k in range(255)]      # header seq 1..255 (the keepalive's is 0)
    return [hbs[(i // HEARTBEAT_EVERY) % 255] if i % HEARTBEAT_EVERY == HEARTBEAT_EVERY - 1
            else telemetry(saturation_stamp(start_ms, i, rate), i, num + i) for i in range(n)]


def _sender(sock: socket.socket, dest: tuple, seqs: SeqCounter, start_ms: int, num: int, n: int, rate: int,
            duration_s: float, ready, go, result) -> None:
    """Send the n prepared frames at `rate` msg/s (0: as fast as possible, at most duration_s), from boot
    ms start_ms (or at once if preparing them took longer)."""
    frames = saturation_frames(start_ms, num, n, rate)
    sendto = sock.sendto
    ready.send(True)
    go.wait()
    t0 = seqs.wait_for(start_ms) / 1e9
    sent = 0
    if rate:
        # busy-wait pacing: frame i is due at t0 + i / rate; the loop spins (no sleep: a sleep of the shortest
        # period the kernel grants would send bursts) and sends each frame when due, catching up at once if late
        period = 1.0 / rate
        clock = time.perf_counter
        while sent < n:
            due = t0 + sent * period
            while clock() < due:
                pass
            try:
                sendto(frames[sent], dest)
            except OSError:
                pass
            sent += 1
    else:
        deadline = t0 + duration_s
        while sent < n:
            for f in frames[sent:sent + 1024]:
                try:
                    sendto(f, dest)
                except OSError:
                    pass
            sent = min(n, sent + 1024)
            if time.perf_counter() > deadline:
                break
    result.send((sent, time.perf_counter() - t0))


def _receiver(sock: socket.socket, start_ms: int, end_ms: int, go, stop, result) -> None:
    """Count the fake vehicle's frames of this step: distinct telemetry `frame_key`s stamped in
    [start_ms, end_ms] and the step's heartbeats (header seq != 0; the keepalive's have seq 0)."""
    seen: set[int] = set()
    add = seen.add
    heartbeats = 0
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    go.wait()
    recv = sock.recv
    now = time.perf_counter
    first = last = stop_seen = 0.0
    u32 = _SEQ.unpack_from
    seq_at = _HEADER_V2 + _SEQ_AT
    while True:
        if not sel.select(0.05):
            if stop.is_set():
                if not stop_seen:
                    stop_seen = now()
                if now() - max(last, stop_seen) > 0.3:
                    break
            continue
        got = False
        while True:
            try:
                d = recv(65536)
            except BlockingIOError:
                break
            except OSError:
                continue
            if len(d) >= 14 and d[5] == VEHICLE_SYSID and d[6] == VEHICLE_COMPID:
                m = d[7]
                if m == MSG_ATTITUDE or m == MSG_LOCAL_POSITION_NED:
                    s = u32(d, seq_at)[0]
                    if start_ms <= s <= end_ms:
                        add((s << 8) | d[4])
                        got = True
                elif m == MSG_HEARTBEAT and d[4]:
                    heartbeats += 1
                    got = True
        if got:
            last = now()
            if not first:
                first = last
    result.send((len(seen) + heartbeats, last - first))


def measure_throughput(ep: Endpoints, rate: int, duration_s: float, seqs: SeqCounter) -> Throughput:
    """Offer the telemetry mix vehicle -> GCS at `rate` (0: unpaced) from one process, count it in another.

    delivered = frames received / time from first to last reception; loss = 1 - received / sent.
    """
    n = int(rate * duration_s) if rate else int(UNPACED_POOL_PER_S * duration_s)
    num = seqs.take(n)
    start_ms = seqs.start_ms(n)
    ctx = mp.get_context("fork")
    go, stop = ctx.Event(), ctx.Event()
    ready_out, ready_in = ctx.Pipe(False)
    s_out, s_in = ctx.Pipe(False)
    r_out, r_in = ctx.Pipe(False)
    drain(ep.gcs)
    rx = ctx.Process(target=_receiver, args=(ep.gcs, start_ms, saturation_stamp(start_ms, n - 1, rate), go, stop,
                                             r_in), daemon=True)
    tx = ctx.Process(target=_sender, args=(ep.vehicle, ep.vehicle_dest, seqs, start_ms, num, n, rate, duration_s,
                                           ready_in, go, s_in), daemon=True)
    rx.start()
    tx.start()
    try:
        if not ready_out.poll(60):
            raise RuntimeError("saturation sender did not get ready")
        ready_out.recv()
        cpu0 = ep.cpu_s()
        go.set()
        if not s_out.poll(duration_s * 3 + 60):
            raise RuntimeError("saturation sender did not finish")
        sent, elapsed = s_out.recv()
        stop.set()
        if not r_out.poll(60):
            raise RuntimeError("saturation receiver did not finish")
        received, span = r_out.recv()
        cpu1 = ep.cpu_s()
    finally:
        for p in (tx, rx):
            p.join(5)
            if p.is_alive():
                p.kill()
                p.join(5)
    ep.drain_vehicle()
    return Throughput(rate, sent / elapsed if elapsed > 0 else 0.0, received / span if span > 0 else 0.0,
                      max(0.0, 1 - received / sent) if sent else 1.0, received,
                      cpu1 - cpu0 if cpu0 is not None and cpu1 is not None else float("nan"))


# ------------------------------------------------------------------------------------- gateway log
_STATUS = re.compile(r"(\d+) decisions, (\d+) limited, (\d+) fallbacks")   # the full line (the stop summary)


def gateway_counters(log: Path | None) -> dict[str, int] | None:
    """The filter counters of the gateway's last status line (decisions, interventions, fallbacks)."""
    if log is None or not log.exists():
        return None
    found = _STATUS.findall(log.read_text(errors="replace"))
    if not found:
        return None
    dec, inter, fb = map(int, found[-1])
    return {"decisions": dec, "interventions": inter, "fallbacks": fb}


# ------------------------------------------------------------------------------------ gateway costs
IMPORT_TARGET_S = 0.25          # CPU time of `import gateway.cli` (the start-up a service restart pays)
TLOG_RECORD_TARGET_US = 20.0    # CPU time of one TlogWriter.record on the routing thread
COST_RUNS = 5
_COST_PROBE = """
import json, sys, tempfile, time
from pathlib import Path
t = time.process_time(); import gateway.cli; imported = time.process_time() - t
from gateway.mavlink.frames import build_frame
from gateway.mavlink.tlog import TlogWriter
frame, n = build_frame(30, bytes(28), 1, 1, 0), 100_000
with tempfile.TemporaryDirectory() as d:
    w = TlogWriter(Path(d) / "x.tlog", flush_interval=10.0)
    t = time.process_time()
    for _ in range(n):
        w.record(frame)
    record = (time.process_time() - t) / n
    w.close()
print(json.dumps({"import_cli_cpu_s": imported, "tlog_record_cpu_us": record * 1e6}))
"""


def gateway_costs(root: Path) -> dict[str, float]:
    """CPU cost, in fresh child processes of `root`'s gateway, of `import gateway.cli` (s, best of
    COST_RUNS) and of one tlog record (us, median over the runs of 100k records each)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))}
    with tempfile.TemporaryDirectory(prefix="bench_router_costs_") as tmp:
        runs = [json.loads(subprocess.run([sys.executable, "-c", _COST_PROBE], capture_output=True, text=True,
                                          timeout=120, cwd=tmp, env=env, check=True).stdout)
                for _ in range(COST_RUNS)]
    return {"import_cli_cpu_s": min(r["import_cli_cpu_s"] for r in runs),
            "tlog_record_cpu_us": statistics.median(r["tlog_record_cpu_us"] for r in runs)}


# ------------------------------------------------------------------------------------------- main
@dataclass
class Result:
    latency: dict[str, list[Latency]] = field(default_factory=dict)        # "v->g 1000" -> per repeat
    throughput: dict[str, list[Throughput]] = field(default_factory=dict)  # "40000" / "0"
    idle_pct: list[float] = field(default_factory=list)                    # per repeat, % of one core


IDLE_S = 1.0                            # each repeat: each forwarder's CPU with no traffic (keepalive only)


def measure_idle(ep: Endpoints, seconds: float = IDLE_S) -> float:
    """% of one core the forwarder uses with no traffic but the keepalive (its timers, its own frames)."""
    c0, t0 = ep.cpu_s(), time.monotonic()
    time.sleep(seconds)
    c1, t1 = ep.cpu_s(), time.monotonic()
    return 100.0 * (c1 - c0) / (t1 - t0) if c0 is not None and c1 is not None else float("nan")


_VERSION_PROBE = """
import importlib, os, subprocess, sys
import gateway
try:
    importlib.import_module("gateway.mavlink._dataplane")
    ext = "importable"
except ImportError as e:
    ext = f"not importable ({e})"
v = subprocess.run([sys.executable, "-m", "gateway.cli", "--version"], capture_output=True, text=True, timeout=60)
print(repr((os.path.dirname(gateway.__file__), ext, v.returncode, (v.stdout + v.stderr).strip())))
"""


def gateway_env(root: Path, dataplane: str | None) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))}
    env.pop("ALTGUARD_DATAPLANE", None)
    if dataplane is not None:
        env["ALTGUARD_DATAPLANE"] = dataplane
    return env


def probe_gateway(root: Path, dataplane: str | None) -> tuple[str, str, int, str]:
    """(the gateway package's directory, whether gateway.mavlink._dataplane imports, the exit code and the
    output of `gateway.cli --version`) as the gateway of `root` runs with ALTGUARD_DATAPLANE=dataplane."""
    with tempfile.TemporaryDirectory(prefix="bench_router_probe_") as tmp:
        p = subprocess.run([sys.executable, "-c", _VERSION_PROBE], capture_output=True, text=True, timeout=120,
                           cwd=tmp, env=gateway_env(root, dataplane))
    if p.returncode != 0:
        return "?", "?", p.returncode, (p.stdout + p.stderr).strip()[-500:]
    return ast.literal_eval(p.stdout.strip().splitlines()[-1])


def compiled_unavailable(probe: tuple[str, str, int, str]) -> str | None:
    """Why the compiled data plane cannot be benched (None: it can): its extension must import and
    `gateway.cli --version` must run with ALTGUARD_DATAPLANE=compiled."""
    _, ext, rc, out = probe
    if ext != "importable":
        return f"gateway.mavlink._dataplane {ext}"
    if rc != 0:
        return f"gateway --version exits {rc} with ALTGUARD_DATAPLANE=compiled: {out[-200:]}"
    said = " ".join(out.split())
    if "data plane" in said and "data plane compiled" not in said:     # a gateway that names its data plane
        return f"gateway --version with ALTGUARD_DATAPLANE=compiled says: {said[-200:]}"
    return None


def gateway_kind(name: str) -> str | None:
    """The GATEWAYS entry a forwarder name is (``gateway-compiled@base``: gateway-compiled from --base-root),
    or None for a forwarder that is not a gateway."""
    kind = name.removesuffix(BASE_SUFFIX)
    for suffix in VARIANTS:
        kind = kind.removesuffix(suffix)
    return kind if kind in GATEWAYS else None


def gateway_variant(name: str) -> str | None:
    """The VARIANTS suffix of a gateway forwarder's name (None: the gateway as shipped)."""
    kind = name.removesuffix(BASE_SUFFIX)
    return next((suffix for suffix in VARIANTS if kind.endswith(suffix)), None)


def make_forwarders(names: list[str], gateway_root: Path = REPO, mavlink_routerd: str | None = None,
                    probe=probe_gateway, skipped: list[str] | None = None,
                    base_root: Path | None = None) -> list[Forwarder]:
    """The forwarders named, in that order; one not available here (mavproxy, mavlink-router,
    gateway-compiled) is left out with a line on stderr saying why (also appended to `skipped`). A gateway
    name with the suffix ``@base`` runs the gateway of `base_root` (--base-root: the same run's before)."""
    me = [sys.executable, str(Path(__file__).resolve())]

    def skip(line: str) -> None:
        print(f"bench: {line}", file=sys.stderr)
        if skipped is not None:
            skipped.append(line)

    def gateway(name: str, dataplane: str | None, root: Path) -> Process:
        what = "auto (ALTGUARD_DATAPLANE unset)" if dataplane is None else f"ALTGUARD_DATAPLANE={dataplane}"
        own = root == REPO
        variant = gateway_variant(name)
        return GatewayProcess(name, lambda a, b: [sys.executable, "-m", "gateway.cli",
                                                  "--vehicle", f"udpin:127.0.0.1:{a}",
                                                  "--gcs", f"udpin:127.0.0.1:{b}",
                                                  "--no-tlog"],
                       "python -m gateway.cli (full gateway, "
                       + ("default config" if variant is None else f"config {VARIANTS[variant]!r}")
                       + f"), data plane {what}" + ("" if own else f", from {root}"), root=root,
                       ports=r"vehicle udpin:127\.0\.0\.1:(\d+) \| gcs udpin:127\.0\.0\.1:(\d+)" if own else None,
                       env={"ALTGUARD_DATAPLANE": dataplane},
                       config=None if variant is None else VARIANTS[variant])

    known: dict[str, Forwarder] = {
        "direct": Direct("direct", "no hop (floor)"),
        "copy": Process("copy", lambda a, b: me + ["--relay", str(a), str(b)], "bare Python socket copy (baseline)",
                        ports=r"relay listening on (\d+) (\d+)"),
        "router": Process("router", lambda a, b: me + ["--router", str(a), str(b)],
                          "gateway.mavlink.router.Router alone, no hooks", ports=r"router listening on (\d+) (\d+)"),
    }
    for name, dataplane in GATEWAYS.items():
        for variant in ("", *VARIANTS):
            known[name + variant] = gateway(name + variant, dataplane, gateway_root)
            if base_root is not None:
                known[name + variant + BASE_SUFFIX] = gateway(name + variant + BASE_SUFFIX, dataplane, base_root)
    mavproxy = shutil.which("mavproxy.py") or shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
    if mavproxy:
        known["mavproxy"] = Process("mavproxy", lambda a, b: [sys.executable, mavproxy,
                                                               f"--master=udpin:127.0.0.1:{a}",
                                                               f"--out=udpout:127.0.0.1:{b}", "--daemon",
                                                               "--state-basedir=.", "--nowait"],
                                    "MAVProxy --daemon", gcs_out=True)
    if mavlink_routerd:
        known["mavlink-router"] = MavlinkRouter(mavlink_routerd)
    out: list[Forwarder] = []
    for name in names:
        if name == "mavproxy" and name not in known:
            skip("mavproxy skipped: mavproxy.py not installed")
            continue
        if name == "mavlink-router" and name not in known:
            skip(f"mavlink-router skipped: no mavlink-routerd (give --mavlink-routerd PATH or "
                 f"{MAVLINK_ROUTERD_ENV}, or put it on PATH)")
            continue
        if name not in known:
            raise SystemExit(f"bench: unknown forwarder {name!r} (known: {', '.join([*known, 'mavproxy', 'mavlink-router'])})")
        fw = known[name]
        kind = gateway_kind(name)
        if kind is not None:
            info = probe(base_root if name.endswith(BASE_SUFFIX) else gateway_root, GATEWAYS[kind])
            if kind == "gateway-compiled":
                why = compiled_unavailable(info)
                if why is not None:
                    skip(f"gateway-compiled skipped: the compiled data plane is not available ({why})")
                    continue
            fw.note += f"; `--version`: {' / '.join(info[3].splitlines()) or '?'}; package {info[0]}"
        out.append(fw)
    return out


def med(xs) -> float:
    xs = [x for x in xs if x == x]
    return statistics.median(xs) if xs else float("nan")


def ratios(xs, bs, f) -> float:
    """Median over the repeats of f(x, b) for each repeat's pair (x, b) (nan where either is missing)."""
    return med(f(x, b) for x, b in zip(xs, bs))


def _target(measured, limit: float, unit: str, le: bool = True) -> dict:
    """A target's entry: met is None when nothing was measured (no baseline in this run)."""
    ok = None if measured is None or measured != measured else (measured <= limit if le else measured < limit)
    return {"measured": measured, "limit": limit, "unit": unit, "met": ok}


def gateway_targets(g: dict, rates: tuple[int, ...]) -> dict:
    """Issue 19's targets for one gateway forwarder's summary entry."""
    t: dict = {}
    for r in CPU_RATES:
        x = g["latency"].get(f"v->g {r}")
        if x:
            t[f"telemetry CPU/frame at {r // 1000} kHz <= {TARGET_CPU_X_ROUTER} x mavlink-router"] = _target(
                x["cpu_x_mavlink_router"], TARGET_CPU_X_ROUTER, "x")
            t[f"telemetry CPU/frame at {r // 1000} kHz <= copy"] = _target(x["cpu_x_copy"], TARGET_CPU_X_COPY, "x")
    x = g["latency"].get("v->g 1000")
    if x:
        t[f"telemetry p50 at 1 kHz <= {TARGET_RATIO} x copy"] = _target(x["p50_x_copy"], TARGET_RATIO, "x")
    x = g["latency"].get("g->v 1000")
    if x:
        t[f"judged SET_ATTITUDE_TARGET p50 at 1 kHz <= copy + {TARGET_JUDGED_US:.0f} us"] = _target(
            x["p50_minus_copy_us"], TARGET_JUDGED_US, "+us")
    for d in DIRECTIONS:
        for rate in rates:
            x = g["latency"].get(f"{d} {rate}")
            if x:
                t[f"{d} p99 at {rate} Hz <= 1 ms"] = _target(x["p99_us"], TARGET_P99_US, "us")
    s40 = g["saturation"].get(str(TARGET_RATE))
    if s40:
        t[f"{TARGET_RATE // 1000}k msg/s telemetry mix, loss < 0.1 %"] = _target(s40["loss"], LOSS_OK, "loss", le=False)
    x = g["latency"].get("g->v 1000") or g["latency"].get("g->v 100")
    if x:
        t["guarded frames judged and passed unchanged (thrust 0.5)"] = {
            "measured": f"{x['unchanged']} unchanged, {x['rewritten']} rewritten, "
                        f"{x['sent'] - x['received']} lost of {x['sent']}",
            "unit": "text", "met": x["unchanged"] > 0 and x["rewritten"] == 0}
    return t


def summarize(fws: list[Forwarder], results: dict[str, Result], rates: tuple[int, ...],
              sat_rates: tuple[int, ...], counters: dict[str, dict | None]) -> dict:
    """Medians, ratios, verdicts: the JSON document (the Markdown report is printed from it)."""
    copy = results.get("copy")
    mr = results.get("mavlink-router")
    nan = float("nan")
    summary: dict = {"forwarders": {}, "targets": {}}
    for fw in fws:
        r = results[fw.name]
        lat = {}
        for d in DIRECTIONS:
            for rate in rates:
                key = f"{d} {rate}"
                vals = r.latency.get(key, [])
                if not vals:
                    continue
                cb = copy.latency.get(key, []) if copy else []
                mb = mr.latency.get(key, []) if mr else []
                lat[key] = {"p50_us": med(v.p50_us for v in vals), "p99_us": med(v.p99_us for v in vals),
                            "p50_x_copy": ratios(vals, cb, lambda x, b: x.p50_us / b.p50_us) if cb else nan,
                            "p50_minus_copy_us": ratios(vals, cb, lambda x, b: x.p50_us - b.p50_us) if cb else nan,
                            "loss": med(v.loss for v in vals),
                            "sent": sum(v.sent for v in vals), "received": sum(v.received for v in vals),
                            "unchanged": sum(v.unchanged for v in vals),
                            "rewritten": sum(v.rewritten for v in vals),
                            "rewritten_thrust": sorted({t for v in vals for t in v.rewritten_thrust})[:5],
                            "forwarded": sum(v.forwarded for v in vals),
                            "cpu_us_per_frame": med(v.cpu_us_per_frame for v in vals),
                            "cpu_pct": med(v.cpu_pct for v in vals),
                            "cpu_x_copy": ratios(vals, cb, lambda x, b: x.cpu_us_per_frame / b.cpu_us_per_frame)
                            if cb else nan,
                            "cpu_x_mavlink_router": ratios(vals, mb,
                                                           lambda x, b: x.cpu_us_per_frame / b.cpu_us_per_frame)
                            if mb else nan}
        sat = {}
        max_ok = 0.0
        for rate in sat_rates:
            ts = r.throughput.get(str(rate), [])
            if not ts:
                continue
            delivered, loss = med(t.delivered for t in ts), med(t.loss for t in ts)
            sat[str(rate)] = {"offered": rate, "sent_rate": med(t.sent_rate for t in ts),
                              "delivered": delivered, "loss": loss,
                              "cpu_us_per_frame": med(t.cpu_us_per_frame for t in ts)}
            if loss < LOSS_OK:
                max_ok = max(max_ok, delivered)
        summary["forwarders"][fw.name] = {"note": fw.note, "latency": lat, "saturation": sat,
                                          "idle_pct": med(r.idle_pct),
                                          "max_ok_msg_s": max_ok if sat else nan,
                                          "gateway_counters": counters.get(fw.name)}
    for name, f in summary["forwarders"].items():
        if gateway_kind(name) is not None:
            summary["targets"][name] = gateway_targets(f, rates)
    return summary


def fmt(x: float, digits: int = 0) -> str:
    return "-" if x is None or x != x else f"{x:,.{digits}f}"


def fmt_target(v: dict) -> str:
    m, unit = v["measured"], v.get("unit")
    if unit == "text":
        text = str(m)
    elif m is None or m != m:
        text = "-"
    elif unit == "loss":
        text = f"{m:.2%}"
    elif unit == "x":
        text = f"{m:.2f} x"
    elif unit == "+us":
        text = f"{m:+,.0f} us"
    else:
        text = f"{m:,.0f} us"
    met = v["met"]
    return f"{text} ({'n/a' if met is None else 'yes' if met else '**NO**'})"


def report(summary: dict, rates: tuple[int, ...], sat_rates: tuple[int, ...], meta: dict) -> str:
    lines = [f"### One-way latency, us (median over {meta['repeats']} repeats; x copy (+us) = median of the "
             "per-repeat ratios p50 / socket-copy p50 (and differences p50 - copy p50))", ""]
    head = "| forwarder | direction |" + "".join(f" p50 {r} Hz | p99 {r} Hz | x copy (+us) {r} Hz |" for r in rates) \
        + " loss | guarded: unchanged / rewritten / lost |"
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for name, f in summary["forwarders"].items():
        for d in DIRECTIONS:
            cells = []
            loss = 0.0
            guard = ""
            for r in rates:
                x = f["latency"].get(f"{d} {r}")
                if x is None:
                    cells += ["", "", ""]
                    continue
                diff = x["p50_minus_copy_us"]
                cells += [fmt(x["p50_us"]), fmt(x["p99_us"]),
                          fmt(x["p50_x_copy"], 2) + ("" if diff != diff or diff is None else f" ({diff:+.0f})")]
                loss = max(loss, x["loss"])
                if d == "g->v":
                    u, w, lost = x["unchanged"], x["rewritten"], x["sent"] - x["received"]
                    guard = (guard + "; " if guard else "") + f"{r} Hz: {u} / {w} / {lost}"
                    if x["rewritten_thrust"]:
                        guard += f" (thrust {', '.join(map(str, x['rewritten_thrust']))})"
            if d == "g->v" and f.get("gateway_counters"):
                c = f["gateway_counters"]
                guard += f"; gateway: {c['decisions']} decisions, {c['interventions']} int, {c['fallbacks']} fb"
            lines.append(f"| {name} | {d} | " + " | ".join(cells) + f" | {loss:.2%} | {guard} |")
    cpu_rates = [r for r in CPU_RATES if r in rates]
    lines += ["", "### Router CPU per telemetry frame (vehicle -> GCS latency runs): the forwarder's user + system "
              "CPU time / frames it delivered, us; % of one core; medians over the repeats, ratios = medians of "
              "the per-repeat ratios (guarded run: SET_ATTITUDE_TARGET at 1 kHz with telemetry at 100 Hz, CPU over "
              "the run from the telemetry's lead to its tail / every frame delivered both ways; idle: "
              f"CPU over {IDLE_S:.0f} s with no traffic but the keepalive, in each repeat)", ""]
    with_sat = str(TARGET_RATE) in next(iter(summary["forwarders"].values()), {}).get("saturation", {})
    head = "| forwarder |" + "".join(f" {r // 1000} kHz us/frame | {r // 1000} kHz % core | x mavlink-router |"
                                     f" x copy |" for r in cpu_rates) \
        + (f" {TARGET_RATE // 1000}k saturation us/frame |" if with_sat else "") \
        + " guarded run 1 kHz: us/frame, % core | idle % core |"
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for name, f in summary["forwarders"].items():
        cells = []
        for r in cpu_rates:
            x = f["latency"].get(f"v->g {r}")
            if x is None:
                cells += ["", "", "", ""]
                continue
            cells += [fmt(x["cpu_us_per_frame"], 1), fmt(x["cpu_pct"], 1), fmt(x["cpu_x_mavlink_router"], 2),
                      fmt(x["cpu_x_copy"], 2)]
        if with_sat:
            x = f["saturation"].get(str(TARGET_RATE))
            cells.append(fmt(x["cpu_us_per_frame"], 1) if x else "")
        x = f["latency"].get("g->v 1000")
        cells.append(f"{fmt(x['cpu_us_per_frame'])}, {fmt(x['cpu_pct'], 1)}" if x else "")
        cells.append(fmt(f.get("idle_pct", float("nan")), 1))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if sat_rates:
        lines += ["", "### Saturation, vehicle -> GCS telemetry mix (paced by busy-wait): delivered msg/s (loss) "
                  "per offered rate; max ok = highest delivered rate with < 0.1 % loss", ""]
        head = "| forwarder |" + "".join(f" {'unpaced' if r == 0 else f'{r // 1000}k'} |" for r in sat_rates) \
            + " max ok | x copy |"
        lines += [head, "|" + "---|" * (head.count("|") - 1)]
        copy_ok = summary["forwarders"].get("copy", {}).get("max_ok_msg_s", float("nan"))
        for name, f in summary["forwarders"].items():
            cells = []
            for r in sat_rates:
                x = f["saturation"].get(str(r))
                if x is None:
                    cells.append("")
                    continue
                cell = f"{fmt(x['delivered'])} ({x['loss']:.2%})"
                if r == 0:
                    cell = f"{fmt(x['sent_rate'] / 1000)}k sent -> " + cell
                elif x["sent_rate"] < 0.95 * r:          # the sender itself fell short (a loaded machine)
                    cell += f", {fmt(x['sent_rate'] / 1000, 1)}k sent"
                cells.append(cell)
            ok = f["max_ok_msg_s"]
            ratio = ok / copy_ok if copy_ok and copy_ok == copy_ok else float("nan")
            lines.append(f"| {name} | " + " | ".join(cells) + f" | {fmt(ok)} | {fmt(ratio, 2)} |")
    if summary["targets"]:
        names = list(summary["targets"])
        lines += ["", "### Targets (issue 19): measured (met)", "", "| target | " + " | ".join(names) + " |",
                  "|---|" + "---|" * len(names)]
        keys = list(dict.fromkeys(k for n in names for k in summary["targets"][n]))
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(fmt_target(summary["targets"][n][k]) if k in summary["targets"][n]
                                                  else "" for n in names) + " |")
    costs = meta.get("gateway_costs")
    if costs:
        lines += ["", f"Gateway CPU costs: `import gateway.cli` {costs['import_cli_cpu_s'] * 1000:.0f} ms "
                  f"(target <= {IMPORT_TARGET_S * 1000:.0f} ms), one tlog record "
                  f"{costs['tlog_record_cpu_us']:.2f} us (target <= {TLOG_RECORD_TARGET_US:.0f} us)."]
    lines += ["", f"Run: {meta['started']}, {meta['cpus']} CPUs, load average at start {meta['load_start']}, "
              f"at end {meta['load_end']}"
              + (f", after each repeat {' '.join(f'{x:.2f}' for x in meta['load_per_repeat'])}"
                 if meta.get("load_per_repeat") else "")
              + f"; {meta['repeats']} repeats, {meta['duration_s']} s per run, "
              f"{meta['elapsed_s']:.0f} s in all.", ""]
    for name, f in summary["forwarders"].items():
        lines.append(f"- {name}: {f['note']}")
    for line in meta.get("skipped", []):
        lines.append(f"- skipped: {line}")
    return "\n".join(lines)


def jsonable(x):
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [jsonable(v) for v in x]
    return x


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=None, help="repeats (default 5, --quick 1)")
    ap.add_argument("--duration", type=float, default=None,
                    help="s per 1 kHz latency run and per saturation step; 100 Hz runs last twice as long "
                         "(default 1.5, --quick 0.3)")
    ap.add_argument("--quick", action="store_true", help="smoke configuration: 1 repeat, 0.3 s, saturation at 40k only")
    ap.add_argument("--only", help="comma-separated forwarders (default direct,copy,mavlink-router,gateway,mavproxy; "
                                   "also: gateway-python, gateway-compiled, router)")
    ap.add_argument("--mavlink-routerd", metavar="PATH",
                    help=f"the mavlink-routerd binary to bench (default ${MAVLINK_ROUTERD_ENV}, else on PATH; "
                         "without one the mavlink-router column is skipped)")
    ap.add_argument("--no-saturation", action="store_true")
    ap.add_argument("--gateway-root", type=Path, default=REPO, metavar="DIR",
                    help="run the gateway package found in DIR (e.g. an exported commit; default: this repository)")
    ap.add_argument("--base-root", type=Path, metavar="DIR",
                    help="the gateway forwarders with the suffix @base (gateway-compiled@base, ...) run the gateway "
                         "package found in DIR: a before measured in the same run as the after")
    ap.add_argument("--json", type=Path, metavar="FILE", help="write the results (summary and per repeat) here")
    ap.add_argument("--relay", nargs=2, type=int, metavar=("PORT_A", "PORT_B"), help=argparse.SUPPRESS)
    ap.add_argument("--router", nargs=2, type=int, metavar=("PORT_A", "PORT_B"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.relay:
        run_relay(*args.relay)
        return 0
    if args.router:
        run_router(*args.router)
        return 0
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 5)
    duration = args.duration if args.duration is not None else (0.3 if args.quick else 1.5)
    names = args.only.split(",") if args.only else (["direct", "copy", "gateway"] if args.quick
                                                    else ["direct", "copy", "mavlink-router", "gateway", "mavproxy"])
    sat_rates: tuple[int, ...] = () if args.no_saturation else ((TARGET_RATE,) if args.quick else SATURATION_RATES)
    lat_s = {r: (2 * duration if r < 1000 else duration) for r in RATES}
    skipped: list[str] = []
    mavlink_routerd = find_mavlink_routerd(args.mavlink_routerd)
    if args.mavlink_routerd and mavlink_routerd is None:
        print(f"bench: --mavlink-routerd {args.mavlink_routerd}: not an executable file", file=sys.stderr)
    fws = make_forwarders(names, args.gateway_root.resolve(), mavlink_routerd, skipped=skipped,
                          base_root=args.base_root.resolve() if args.base_root else None)
    results = {fw.name: Result() for fw in fws}
    counters_by_ep: dict[int, SeqCounter] = {}         # one per endpoint: its vehicle's frame numbers and clock

    def seqs_of(ep: Endpoints) -> SeqCounter:
        return counters_by_ep.setdefault(id(ep), SeqCounter())
    meta = {"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "cpus": os.cpu_count(),
            "load_start": " ".join(f"{x:.2f}" for x in os.getloadavg()), "repeats": repeats,
            "duration_s": duration, "rates_hz": list(RATES), "saturation_rates": list(sat_rates),
            "forwarders": [fw.name for fw in fws], "argv": sys.argv,
            "gateway_root": str(args.gateway_root.resolve()), "mavlink_routerd": mavlink_routerd,
            "skipped": skipped}
    t_start = time.monotonic()
    counters: dict[str, dict | None] = {}
    with tempfile.TemporaryDirectory(prefix="bench_router_") as tmp:
        eps: dict[str, Endpoints] = {}
        with contextlib.ExitStack() as stack:
            for fw in fws:                                  # all up at once; idle ones cost nothing
                eps[fw.name] = stack.enter_context(fw.started(Path(tmp)))
            for fw in fws:
                handshake(eps[fw.name])
            kept = [ep for name, ep in eps.items() if gateway_kind(name) is not None or name == "router"]
            keepalive = stack.enter_context(Keepalive(kept, seqs_of))
            for rep in range(repeats):
                t0 = time.monotonic()
                order = fws[rep % len(fws):] + fws[:rep % len(fws)]
                for fw in order:
                    results[fw.name].idle_pct.append(measure_idle(eps[fw.name]))
                for r in RATES:                             # every forwarder measured in each slot, one after
                    for d in DIRECTIONS:                    # the other (load drift cancels in the ratios)
                        if d == "g->v" and r not in GUARDED_RATES:
                            continue
                        for fw in order:
                            with keepalive.measuring(eps[fw.name]):
                                m = measure_latency(eps[fw.name], d, r, lat_s[r], seqs_of(eps[fw.name]))
                            results[fw.name].latency.setdefault(f"{d} {r}", []).append(m)
                failed: set[str] = set()        # lost > 10 % at a lower paced rate in this repeat
                for r in sat_rates:
                    for fw in order:
                        if r and fw.name in failed:
                            continue
                        with keepalive.measuring(eps[fw.name]):
                            t = measure_throughput(eps[fw.name], r, duration, seqs_of(eps[fw.name]))
                        results[fw.name].throughput.setdefault(str(r), []).append(t)
                        if t.loss > SKIP_LOSS:
                            failed.add(fw.name)
                meta.setdefault("load_per_repeat", []).append(os.getloadavg()[0])
                print(f"repeat {rep + 1}/{repeats} done in {time.monotonic() - t0:.1f} s, "
                      f"load average {os.getloadavg()[0]:.2f}", file=sys.stderr, flush=True)
        # the forwarders are stopped: the gateway has written its final status line
        for fw in fws:
            counters[fw.name] = gateway_counters(eps[fw.name].log) if gateway_kind(fw.name) else None
    if any(gateway_kind(fw.name) for fw in fws):
        meta["gateway_costs"] = gateway_costs(args.gateway_root.resolve())
    meta["load_end"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    meta["elapsed_s"] = time.monotonic() - t_start
    summary = summarize(fws, results, RATES, sat_rates, counters)
    print(report(summary, RATES, sat_rates, meta))
    if args.json:
        doc = {"meta": meta, "summary": summary,
               "per_repeat": {name: {"latency": {k: [{**asdict(x), "cpu_us_per_frame": x.cpu_us_per_frame,
                                                      "cpu_pct": x.cpu_pct} for x in v]
                                                 for k, v in r.latency.items()},
                                     "throughput": {k: [{**asdict(x), "cpu_us_per_frame": x.cpu_us_per_frame}
                                                        for x in v] for k, v in r.throughput.items()},
                                     "idle_pct": r.idle_pct}
                              for name, r in results.items()}}
        args.json.write_text(json.dumps(jsonable(doc), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
