"""A pymavlink ground-station client for the simulator tests, and the simulator they fly.

`Client` talks to the PX4 flavour (tests/test_sim_e2e.py); `ArduPilotClient` to the ArduCopter flavour
(`--autopilot ardupilot`: tests/test_sim_ardupilot.py straight to the simulator,
tests/test_gateway_e2e_ardupilot.py through the gateway). A client keeps the latest message of each type
and every message received, and waits on conditions, never on fixed sleeps.
"""

from __future__ import annotations

import math
import os
import struct
import time
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from support import ManagedProcess, python_module, wait_until  # noqa: E402

from altguard_tools.processes import wait_for_line  # noqa: E402

# ArduCopter custom modes (HEARTBEAT.custom_mode)
STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 2, 3, 4, 5, 6, 9, 17
ATTITUDE_MASK = 7                  # body rates ignored: attitude + thrust
POSITION_MASK = 2552               # position + yaw (MAVSDK set_position_ned)
SETPOINT_PERIOD_S = 0.05           # 20 Hz, as MAVSDK streams


class Client:
    """A GCS (sysid 245, compid 190) on `url` (pymavlink connection string) talking to system 1 (PX4)."""

    autopilot_heartbeats_only = False   # keep HEARTBEATs from every component

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=245, source_component=190,
                                               dialect="ardupilotmega")
        self.mav = self.conn.mav
        self.latest: dict[str, object] = {}
        self.received: list[tuple[float, object]] = []   # (monotonic time, message), every message kept
        self._last_heartbeat = 0.0
        self._last_setpoint = -math.inf

    def close(self) -> None:
        self.conn.close()

    def pump(self) -> None:
        """Read everything waiting; send our HEARTBEAT once a second (peers are learnt from input)."""
        now = time.monotonic()
        if now - self._last_heartbeat > 1.0:
            self._last_heartbeat = now
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            mtype = msg.get_type()
            if mtype == "BAD_DATA" or (self.autopilot_heartbeats_only and mtype == "HEARTBEAT"
                                       and msg.get_srcComponent() != 1):
                continue
            self.latest[mtype] = msg
            self.received.append((time.monotonic(), msg))
            if len(self.received) > 20000:
                del self.received[:10000]

    def wait(self, predicate, timeout: float, what: str, tick=None):
        """Pump until `predicate()` is truthy, calling `tick()` (e.g. a setpoint stream) each round."""
        def check():
            if tick is not None:
                tick()
            self.pump()
            return predicate()
        return wait_until(check, timeout, interval=0.01, what=what)

    def wait_for_vehicle(self, timeout: float) -> None:
        self.wait(lambda: "HEARTBEAT" in self.latest and "LOCAL_POSITION_NED" in self.latest, timeout,
                  "the vehicle's first HEARTBEAT and LOCAL_POSITION_NED")

    def hold_for(self, seconds: float, tick=None) -> float:
        """Pump (and tick) for `seconds`; returns the start time (for `messages_since`)."""
        t0 = time.monotonic()
        self.wait(lambda: time.monotonic() - t0 >= seconds, seconds + 30.0, f"{seconds:g} s", tick)
        return t0

    def messages_since(self, t0: float, mtype: str) -> list:
        return [m for t, m in self.received if t >= t0 and m.get_type() == mtype]

    def texts_since(self, t0: float) -> list[str]:
        return [m.text for m in self.messages_since(t0, "STATUSTEXT")]

    def command_ack(self, command: int, *params: float, timeout: float = 10.0, tick=None):
        """COMMAND_LONG to (1, 1), resent once a second (like GCSs) until its COMMAND_ACK addressed to this
        client (not one of a gateway's own requests) is returned; `tick` runs meanwhile (a setpoint stream)."""
        p = list(params) + [0.0] * (7 - len(params))
        t0 = time.monotonic()
        last = -math.inf

        def acked():
            nonlocal last
            if time.monotonic() - last > 1.0:
                last = time.monotonic()
                self.mav.command_long_send(1, 1, command, 0, *p)
            return next((m for m in self.messages_since(t0, "COMMAND_ACK") if m.command == command
                         and (m.target_system, m.target_component) == (245, 190)), None)
        return self.wait(acked, timeout, f"COMMAND_ACK for {command}", tick)

    def command(self, command: int, *params: float, timeout: float = 10.0, tick=None) -> int:
        """`command_ack`'s result."""
        return self.command_ack(command, *params, timeout=timeout, tick=tick).result

    # ---- views
    @property
    def heartbeat(self):
        return self.latest["HEARTBEAT"]

    def mode(self) -> int:
        return self.heartbeat.custom_mode

    def armed(self) -> bool:
        return bool(self.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def height(self) -> float:
        return -self.latest["LOCAL_POSITION_NED"].z

    def vz(self) -> float:
        return self.latest["LOCAL_POSITION_NED"].vz

    # ---- params
    def _param_value(self, t0: float, name: str, timeout: float, what: str):
        return self.wait(lambda: next((m for m in self.messages_since(t0, "PARAM_VALUE") if m.param_id == name),
                                      None), timeout, what)

    def param(self, name: str, timeout: float = 5.0):
        t0 = time.monotonic()
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self._param_value(t0, name, timeout, f"PARAM_VALUE {name}")

    def set_param(self, name: str, value: float, ptype: int, timeout: float = 5.0):
        """PARAM_SET with the value as a float (ArduPilot's C cast); the PARAM_VALUE answer."""
        t0 = time.monotonic()
        self.mav.param_set_send(1, 1, name.encode(), value, ptype)
        return self._param_value(t0, name, timeout, f"PARAM_VALUE {name} after set")

    def set_param_raw(self, name: str, raw4: bytes, ptype: int, timeout: float = 5.0):
        """PARAM_SET with the 4 value bytes given exactly (PX4's INT32 params: bytewise)."""
        t0 = time.monotonic()
        msg = self.mav.param_set_encode(1, 1, name.encode(), 0.0, ptype)
        payload = raw4 + struct.pack("<BB16sB", 1, 1, name.encode(), ptype)
        self.conn.write(msg._pack(self.mav, msg.crc_extra, payload))
        return self._param_value(t0, name, timeout, f"PARAM_VALUE {name} after set")

    # ---- setpoints
    def attitude_target(self, thrust: float, q=(1.0, 0.0, 0.0, 0.0), type_mask: int = ATTITUDE_MASK,
                        thrust_body_z: float | None = None) -> None:
        """SET_ATTITUDE_TARGET; with `thrust_body_z` the thrust_body extension is packed by hand."""
        msg = self.mav.set_attitude_target_encode(0, 1, 1, type_mask, list(q), 0.0, 0.0, 0.0, thrust)
        if thrust_body_z is None:
            self.mav.send(msg)
            return
        payload = struct.pack("<I4f4fBBB3f", 0, *q, 0.0, 0.0, 0.0, thrust, 1, 1, type_mask, 0.0, 0.0, thrust_body_z)
        self.conn.write(msg._pack(self.mav, msg.crc_extra, payload))

    def position_target(self, x: float, y: float, z: float, vx=0.0, vy=0.0, vz=0.0,
                        type_mask: int = POSITION_MASK, frame: int = 1) -> None:
        self.mav.set_position_target_local_ned_send(0, 1, 1, frame, type_mask, x, y, z, vx, vy, vz,
                                                    0.0, 0.0, 0.0, 0.0, 0.0)

    def stream(self, send):
        """A tick that calls `send()` every SETPOINT_PERIOD_S (one period for all of this client's streams)."""
        def tick() -> None:
            if time.monotonic() - self._last_setpoint >= SETPOINT_PERIOD_S:
                self._last_setpoint = time.monotonic()
                send()
        return tick


class ArduPilotClient(Client):
    """The client for the ArduCopter flavour: HEARTBEATs only from the autopilot (component 1) are kept,
    `command` returns the whole COMMAND_ACK, and modes are ArduCopter custom modes."""

    autopilot_heartbeats_only = True

    def command(self, command: int, *params: float, timeout: float = 5.0):
        return self.command_ack(command, *params, timeout=timeout)

    def set_mode(self, mode: int) -> int:
        """DO_SET_MODE with an ArduCopter custom mode; the ack result."""
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode).result


@contextmanager
def simulator(tmp: Path, client_class: type[Client], *sim_args: str):
    """`sim-vehicle` (with `sim_args`) on a loopback port it binds (port 0, read from its first line), its
    ground truth logged to tmp/truth.csv, and a `client_class` client connected: yields (process, client,
    truth path)."""
    truth = tmp / "truth.csv"
    proc = ManagedProcess(python_module("sim_vehicle.cli", "--connect", "udpin:127.0.0.1:0", *sim_args,
                                        "--truth-log", str(truth)), tmp / "sim")
    with proc:
        assert proc.proc is not None
        port = wait_for_line(proc.stderr_path, r"on udpin:127\.0\.0\.1:(\d+)", proc.proc).group(1)
        client = client_class(f"udpout:127.0.0.1:{port}")
        try:
            client.wait_for_vehicle(20.0)
            yield proc, client, truth
        finally:
            client.close()


def c_cast_int(value: float) -> int:
    """An integer parameter's value from its C-cast PARAM_VALUE float (exact for |v| < 2**24)."""
    assert value == int(value), value
    return int(value)


def raw_int32(value: float) -> int:
    """The INT32 in a float's bytes (a bytewise-encoded value), for contrast with the C cast."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


# ---- attack helpers (tests/test_sim_manual.py, test_sim_modes.py, test_sim_mission_flight.py; gateway tests)
def manual_control(client: Client, z: int, target: int = 1) -> None:
    """MANUAL_CONTROL with throttle axis `z` (0..1000), other axes centred."""
    client.mav.manual_control_send(target, 0, 0, z, 0, 0)


def rc_override_throttle(client: Client, pwm: int, channel: int = 3) -> None:
    """RC_CHANNELS_OVERRIDE to (1, 1) with `pwm` (us) on `channel`, every other channel 'ignore'."""
    chans = [0xFFFF] * 8 + [0] * 10
    chans[channel - 1] = pwm
    client.mav.rc_channels_override_send(1, 1, *chans)


def set_mode_message(client: Client, custom_mode: int) -> None:
    """SET_MODE (11) to system 1 with the custom-mode flag."""
    client.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)


def upload_mission(client: Client, items: list[tuple[int, float, float, float]], timeout: float = 10.0) -> int:
    """Upload (command, lat deg, lon deg, relative alt m) items as MISSION_ITEM_INT (frame 6) to (1, 1);
    the MISSION_ACK type."""
    t0 = time.monotonic()
    client.mav.mission_count_send(1, 1, len(items), 0)
    sent: set[int] = set()

    def step():
        for m in client.messages_since(t0, "MISSION_REQUEST_INT"):
            if m.seq not in sent and m.seq < len(items):
                sent.add(m.seq)
                cmd, lat, lon, alt = items[m.seq]
                client.mav.mission_item_int_send(1, 1, m.seq, 6, cmd, 0, 1, 0, 0, 0, 0, int(lat * 1e7),
                                                 int(lon * 1e7), alt, 0)
        acks = client.messages_since(t0, "MISSION_ACK")
        return acks[0] if acks else None
    return client.wait(step, timeout, "MISSION_ACK").type


def max_height_in_truth(truth: Path) -> float:
    """Highest height above home (m, -z) in a truth log so far."""
    import csv
    with open(truth, encoding="ascii") as f:
        return max((-float(row["z"]) for row in csv.DictReader(f)), default=0.0)
