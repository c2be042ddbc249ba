"""MAVLink 2 over UDP for the simulated vehicle: what a PX4 (or ArduCopter) autopilot shows a GCS or an SDK.

One `MavlinkVehicle` owns a UDP socket (`udpin:HOST:PORT`: bound, answers every peer it hears from;
`udpout:HOST:PORT`: sends to that address and reads the replies) and speaks for component 1 of system
`sysid`: HEARTBEAT, COMMAND_LONG/COMMAND_INT with a COMMAND_ACK for each, SET_MODE, the PARAM protocol,
AUTOPILOT_VERSION, REQUEST_MESSAGE, SET/GET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM (ArduPilot), TIMESYNC, a MAVLink-FTP NAK, the mission
upload/download handshake (the uploaded mission is flown in AUTO.MISSION / AUTO), MISSION_SET_CURRENT,
MISSION_CURRENT (stream) and MISSION_ITEM_REACHED, offboard/guided setpoints, pilot sticks (MANUAL_CONTROL,
RC_CHANNELS_OVERRIDE: `sim_vehicle.manual`), and the telemetry streams. Frames go out as MAVLink 2;
MAVLink 1 frames are still read.

Who a message must be addressed to, as the autopilots check it (own = this sysid / component 1):

| message | PX4 (mavlink_receiver.cpp, mavlink_mission.cpp, mavlink_parameters.cpp, commander) | ArduPilot (MAVLink_routing + handler) |
| --- | --- | --- |
| COMMAND_LONG / COMMAND_INT | system own (not 0), component own or 0 (evaluate_target_ok); else COMMAND_ACK FAILED. REQUEST_AUTOPILOT_CAPABILITIES: system 0 or own, any component | system 0 or own, component 0 or own; else ignored |
| SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT | system 0 or own, component 0 or own | system 0 or own, component 0 or own |
| MANUAL_CONTROL | `target` 0 or own (no component field) | sender sysid == SYSID_MYGCS and `target` == own (not 0) |
| RC_CHANNELS_OVERRIDE | target_system 0 or own; component not checked | system 0 or own, component 0 or own; sender sysid == SYSID_MYGCS |
| SET_MODE | target_system own (commander drops others silently); answered COMMAND_ACK 176 | target_system 0 or own; answered COMMAND_ACK with command 11 |
| PARAM_SET / PARAM_REQUEST_* | system own, component own or 0 | system 0 or own, component 0 or own |
| MISSION_* | system own, component own, 0 or 190 (MAV_COMP_ID_MISSIONPLANNER) | system 0 or own, component 0 or own |
| SET_ACTUATOR_CONTROL_TARGET | not handled (removed with actuator_controls in 1.14): ignored | not handled: ignored |

Actuator commands in flight: MAV_CMD_DO_MOTOR_TEST is DENIED while armed (PX4 commander
handle_command_motor_test) / FAILED unless landed (ArduCopter mavlink_motor_test_check "vehicle not
landed"); on the ground the test spin itself is not simulated (UNSUPPORTED). MAV_CMD_DO_SET_SERVO: PX4
UNSUPPORTED; ArduPilot FAILED on a motor output (channels 1-4: AP_ServoRelayEvents "Channel already in
use"), accepted without effect elsewhere. MAV_CMD_DO_SET_ACTUATOR: accepted without vertical effect (it
drives outputs assigned to the actuator-set functions, which are never the motors by default; not
verified against either source).

The flavour is the autopilot's (`Autopilot` for PX4, `sim_vehicle.ardupilot.ArduPilotAutopilot`): it
gives the HEARTBEAT fields, the parameter table and its encoding (PX4: INT32 bytewise; ArduPilot: every
type as a C cast to float), what NAV_TAKEOFF param7 means (PX4: AMSL; ArduPilot: above home), whether
DO_REPOSITION is taken in COMMAND_LONG (ArduPilot: COMMAND_INT only; MAV_CMD_GUIDED_CHANGE_ALTITUDE, which
only the ArduPilot flavour flies, is COMMAND_INT only, its z -1 and 0 DENIED, frames other than global
and relative DENIED), and whether mission item 0 is the
home position (ArduPilot: it is served as home on download, whatever was uploaded there).

Streams: every message streams at its `telemetry_rates_hz` from the start, for either flavour (ArduCopter
ships its SRn_ stream rates at 0 and sends only HEARTBEAT until a GCS asks; a GCS such as MAVProxy or
Mission Planner asks at once, and tests flown straight to the simulator expect telemetry). ArduPilot's
REQUEST_DATA_STREAM sets its stream groups (`ARDUPILOT_STREAM_GROUPS`, `_on_request_data_stream`) as
ArduPilot does: every message of the group at the group's rate, over an earlier SET_MESSAGE_INTERVAL;
SET_MESSAGE_INTERVAL 0 ("default") then gives a grouped message its group's rate. PX4 ignores it.

Incoming datagrams are split into frames here (each datagram is independent), so garbage, truncated
frames, bad CRCs and unknown message ids are counted per kind, and no peer input can raise out of
`poll_input()`: every handler runs under a guard that counts its exceptions.

MAVLink 2 signing (`signing_key`, `sim-vehicle --signing-key FILE`), as ArduPilot enforces it once a key is
set (GCS_Signing.cpp): every frame sent is signed (link id `SIGNING_LINK_ID`, timestamps kept at least at
the wall clock); a frame received unsigned, badly signed, replayed or from a new stream more than a minute
old is refused (counted in `rx_bad_signature`), except RADIO_STATUS and RADIO, which ArduPilot accepts
unsigned (its channel 0, USB, accepts everything: not emulated). pymavlink does the checks; its receive and
send state is one, so accepted timestamps advance the vehicle's own, as the spec says.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import sys
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from .mission import MissionItem  # noqa: E402
from . import payloads  # noqa: E402
from .wire import FrameDecoder, FramePacker  # noqa: E402
from .autopilot import Autopilot  # noqa: E402
from .base import (  # noqa: E402
    AT_THRUST_BODY, FORCE_ARM_MAGIC, FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT,
    FRAME_GLOBAL_RELATIVE_ALT_INT, CommandResult, SetpointRejected, quaternion_from_euler, wrap_pi,
)

SIGNING_EPOCH_UNIX_S = 1420070400          # 2015-01-01 UTC: MAVLink signing timestamps count from here
SIGNING_LINK_ID = 1                        # the link id of the vehicle's signed frames
ACCEPT_UNSIGNED = frozenset((mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO))

MAX_PEERS = 16
MAX_DATAGRAMS_PER_POLL = 256
MIN_INTERVAL_S = 1.0 / 250.0            # SET_MESSAGE_INTERVAL honoured up to 250 Hz
SOCKET_BUFFER_BYTES = 1 << 20
INT32_MAX = 2**31 - 1

MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
PARAM_VALUE_AT = payloads.field(mavlink.MAVLink_param_value_message, "param_value")[0]
MAV_RESULT_DENIED = mavlink.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

# MAVLink FTP's header inside FILE_TRANSFER_PROTOCOL.payload (the FTP protocol's own layout, not the dialect's):
# seq_number u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8, offset u32
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_OP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
ARDUPILOT_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                          | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                          | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                          | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                          | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                          | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                          | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 0xFF     # 1.14.0 release: the PX4 behaviour emulated
ARDUCOPTER_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 0xFF   # ArduCopter 4.5.7 official: the one emulated
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)

# Telemetry streams: name -> default rate (Hz). config/bicopter.yaml telemetry_rates_hz overrides.
_ATTITUDE = mavlink.MAVLink_attitude_message
_ATTITUDE_Q = mavlink.MAVLink_attitude_quaternion_message
_LOCAL_POSITION = mavlink.MAVLink_local_position_ned_message
_ATTITUDE_TARGET = mavlink.MAVLink_attitude_target_message
_VFR_HUD = mavlink.MAVLink_vfr_hud_message
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "ATTITUDE": 50.0, "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 50.0,
    "GLOBAL_POSITION_INT": 10.0, "HOME_POSITION": 0.5, "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 1.0,
    "GPS_RAW_INT": 5.0, "MISSION_CURRENT": 1.0,
    # what the vehicle reports of its own thrust, at PX4's companion-link (MAVLINK_MODE_ONBOARD) defaults
    # (mavlink_main.cpp configure_streams_to_default): `_attitude_target`, `_vfr_hud`
    "ATTITUDE_TARGET": 10.0, "VFR_HUD": 10.0,
}
STREAM_IDS: dict[str, int] = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
# ArduPilot's stream groups (SRn_ parameters; GCS_MAVLink_Parameters.cpp STREAM_*_msgs), as far as the simulator
# sends their messages: MAV_DATA_STREAM id -> messages. MISSION_CURRENT is MSG_CURRENT_WAYPOINT. HEARTBEAT,
# HOME_POSITION, EXTENDED_SYS_STATE, ATTITUDE_QUATERNION and ATTITUDE_TARGET are in no group (SET_MESSAGE_INTERVAL
# only); VFR_HUD is EXTRA2's.
ARDUPILOT_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "MISSION_CURRENT", "GPS_RAW_INT"),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (),
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink.MAV_DATA_STREAM_EXTRA3: (),
}
ONE_SHOT_IDS: dict[int, str] = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}


# ------------------------------------------------------------------------------------------- endpoints

@dataclass(frozen=True)
class ConnectSpec:
    """A parsed --connect URL."""

    mode: str          # "udpin" (bind, answer peers) | "udpout" (send to host:port)
    host: str
    port: int
    address: tuple[str, int]   # resolved IPv4 address


def parse_connect_url(url: str) -> ConnectSpec:
    """Parse `udpin:HOST:PORT` or `udpout:HOST:PORT` (also with `://`; udpin may ask for port 0, any free
    one, which `sim-vehicle` names in its first line). Raises ValueError saying why."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in ("udpin", "udpout"):
        raise ValueError(f"bad --connect URL {url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
    rest = rest[2:] if rest.startswith("//") else rest
    host, sep, port_text = rest.rpartition(":")
    lowest = 0 if scheme == "udpin" else 1
    if not sep or not host or not port_text.isdigit() or not lowest <= int(port_text) < 65536:
        raise ValueError(f"bad --connect URL {url!r}: expected {scheme}:HOST:PORT with PORT {lowest}..65535")
    try:
        info = socket.getaddrinfo(host, int(port_text), socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"bad --connect URL {url!r}: cannot resolve host {host!r} ({exc})") from None
    address = info[0][4]
    return ConnectSpec(scheme, host, int(port_text), (address[0], address[1]))


@dataclass(frozen=True)
class Machine:
    """What the simulator takes from the machine it runs on: datagram sockets (`socket(family, type)`, the
    methods of socket.socket that UdpEndpoint uses) and clocks (s): monotonic, wall (Unix) and the process's
    CPU time (SYS_STATUS load). `REAL` is the operating system's; the lockstep harness
    (altguard_tools.lockstep) gives in-memory sockets and its virtual clock, the only difference."""

    socket: Callable[[int, int], Any] = socket.socket
    monotonic: Callable[[], float] = time.monotonic
    wall: Callable[[], float] = time.time
    cpu: Callable[[], float] = time.process_time


REAL = Machine()


class UdpEndpoint:
    """A non-blocking UDP socket. udpin: bound to the address, replies go to every peer heard from
    (at most MAX_PEERS, the least recently heard is dropped). udpout: sends to the address."""

    def __init__(self, spec: ConnectSpec, machine: Machine = REAL) -> None:
        self.spec = spec
        self.machine = machine
        self.sock = machine.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            self.sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
        if spec.mode == "udpin":
            self.sock.bind(spec.address)
            self.peers: dict[tuple[str, int], float] = {}
        else:
            self.sock.bind(("0.0.0.0", 0))
            self.peers = {spec.address: math.inf}
        self.sock.setblocking(False)
        self.tx_errors = 0
        self.tx_datagrams = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self) -> list[tuple[bytes, tuple[str, int]]]:
        """All datagrams waiting (up to MAX_DATAGRAMS_PER_POLL), with their sender."""
        out: list[tuple[bytes, tuple[str, int]]] = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:            # e.g. ICMP port unreachable reported on a later call
                continue
            if self.spec.mode == "udpin":
                self._note_peer(addr)
            out.append((data, addr))
        return out

    def _note_peer(self, addr: tuple[str, int]) -> None:
        if addr not in self.peers and len(self.peers) >= MAX_PEERS:
            del self.peers[min(self.peers, key=self.peers.__getitem__)]
        self.peers[addr] = self.machine.monotonic()

    def send(self, frame: bytes) -> None:
        """Send one frame to every peer; errors are counted, never raised."""
        for addr in self.peers:
            try:
                self.sock.sendto(frame, addr)
                self.tx_datagrams += 1
            except OSError:
                self.tx_errors += 1

    def close(self) -> None:
        self.sock.close()


# --------------------------------------------------------------------------------------------- helpers

@dataclass
class Counters:
    """Input and output counters shown in the status line."""

    rx_frames: int = 0        # frames decoded
    rx_garbage: int = 0       # runs of bytes that were not a frame, truncated frames
    rx_bad_crc: int = 0       # frames whose CRC (or length/header) did not check
    rx_bad_signature: int = 0  # frames refused by signing: unsigned, bad signature, replayed, old stream
    rx_unknown: int = 0       # frames with a message id the dialect does not know
    handler_errors: int = 0   # exceptions inside a message handler (logged, then ignored)
    commands: int = 0
    tx_frames: int = 0


@dataclass
class Stream:
    """A periodic message: interval (s, 0 = off) and next due time (sim clock)."""

    default_interval_s: float
    interval_s: float
    next_due_s: float = 0.0


@dataclass
class MissionUpload:
    """An upload in progress: who sends it, how many items, the items received so far, when the uploader
    was last heard and when the next item was last asked for (sim clock s: `MavlinkVehicle._service_uploads`
    asks again as the autopilots do)."""

    count: int
    items: list[tuple] = field(default_factory=list)
    heard_s: float = -math.inf
    requested_s: float = -math.inf


#: an upload's item asked for again after this long without it, and the upload dropped after this long
#: without a word from the uploader (s): PX4 (MavlinkMissionManager: MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT,
#: MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT), ArduPilot (MissionItemProtocol: 1 s plus the stream slowdown,
#: upload_timeout_ms)
MISSION_RETRY_S = {"px4": (0.25, 5.0), "ardupilot": (1.0, 8.0)}


def _payload(frame: bytes, size: int) -> bytes:
    """The payload of a frame, zero-extended to `size` bytes (MAVLink 2 truncates trailing zeros)."""
    if frame[0] == 0xFD:
        raw = frame[10:10 + frame[1]]
    else:
        raw = frame[6:6 + frame[1]]
    return raw + bytes(max(0, size - len(raw)))


def _text(value: str | bytes) -> str:
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    return value.split("\x00", 1)[0]


def _clamp_int(value: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, int(round(value))))


def signing_timestamp(wall: Callable[[], float] = time.time) -> int:
    """Now (`wall()`, Unix s) as a MAVLink signing timestamp: 10 us units since 2015-01-01 UTC."""
    return int((wall() - SIGNING_EPOCH_UNIX_S) * 100_000)


def read_signing_key(path: str) -> bytes:
    """The 32-byte secret of a key file: 32 raw bytes, or 64 hex digits. Raises ValueError saying why."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) == 32:
        return data
    try:
        key = bytes.fromhex(data.strip().decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise ValueError(f"--signing-key {path}: expected 32 bytes or 64 hex digits, found {len(data)} bytes")
    return key


def _mav_result(result: CommandResult) -> int:
    """MAV_RESULT of a command outcome."""
    if result.accepted:
        return MAV_RESULT_ACCEPTED
    if result.unsupported:
        return MAV_RESULT_UNSUPPORTED
    return mavlink.MAV_RESULT_FAILED if result.failed else MAV_RESULT_DENIED


# --------------------------------------------------------------------------------------------- vehicle

class MavlinkVehicle:
    """The autopilot's MAVLink face. Call `poll_input()` when the socket is readable and `service()` after
    every batch of physics steps (it sends what is due on the simulation clock)."""

    def __init__(self, autopilot: Autopilot, endpoint: UdpEndpoint, sysid: int,
                 rates_hz: dict[str, float] | None = None, log: Callable[[str], None] | None = None,
                 signing_key: bytes | None = None) -> None:
        self.ap = autopilot
        self.endpoint = endpoint
        self.machine = endpoint.machine
        self.sysid = sysid
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self._packer = FramePacker()
        self._decoder = FrameDecoder()
        self.parser = mavlink.MAVLink(None)
        if signing_key is not None:
            signing = self.mav.signing
            signing.secret_key = bytes(signing_key)
            signing.link_id = SIGNING_LINK_ID
            signing.sign_outgoing = True
            signing.allow_unsigned_callback = lambda _mav, msgid: msgid in ACCEPT_UNSIGNED
            signing.timestamp = signing_timestamp(self.machine.wall)
            self.parser.signing = signing
        self.counters = Counters()
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.streams = self._make_streams(rates_hz or {})
        self._streams_changed()
        self.missions: dict[int, list[tuple]] = {}
        self.uploads: dict[tuple[int, int, int], MissionUpload] = {}
        self._last_announced = (None, None)
        # PX4's custom_mode is its mode's (an enum member's constant): an unchanged (armed, mode) needs no
        # custom_mode, which is dear to compute every step; other flavours ask custom_mode every time
        self._mode_keyed = type(autopilot).custom_mode is Autopilot.custom_mode
        self._last_mode_key: tuple = (None, None)
        # what the vehicle reports of its state (sim_vehicle.world.SensorNoise adds its errors): 12 floats
        self.reported_state: Callable[[], tuple[float, ...]] = lambda: self.ap.state
        self._cpu_mark = (self.machine.cpu(), self.machine.monotonic())
        self._load_permille = 0
        self._handlers: dict[str, Callable[[object, bytes], None]] = {
            "COMMAND_LONG": self._on_command_long, "COMMAND_INT": self._on_command_int,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target_global_int,
            "PARAM_REQUEST_LIST": self._on_param_request_list, "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set, "TIMESYNC": self._on_timesync,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp, "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request, "MISSION_REQUEST": self._on_mission_request,
            "MISSION_COUNT": self._on_mission_count, "MISSION_ITEM_INT": self._on_mission_item_int,
            "MISSION_ITEM": self._on_mission_item, "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "SET_MODE": self._on_set_mode, "MANUAL_CONTROL": self._on_manual_control,
            "RC_CHANNELS_OVERRIDE": self._on_rc_channels_override, "MISSION_SET_CURRENT": self._on_mission_set_current,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
        }
        # handlers of a message's payload values (poll_input's common case), by message id
        self._fast_handlers: dict[int, Callable[[tuple, bytes], None]] = {
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._set_attitude_target_values,
        }
        self._fast_names = {h: mavlink.mavlink_map[i].msgname for i, h in self._fast_handlers.items()}
        self._group_interval_s: dict[int, float] = {}     # ArduPilot: the groups set by REQUEST_DATA_STREAM
        self._builders: dict[str, Callable[[], object]] = {
            "HEARTBEAT": self._heartbeat, "ATTITUDE": self._attitude, "ATTITUDE_QUATERNION": self._attitude_q,
            "LOCAL_POSITION_NED": self._local_position, "GLOBAL_POSITION_INT": self._global_position,
            "HOME_POSITION": self._home_position, "EXTENDED_SYS_STATE": self._extended_sys_state,
            "SYS_STATUS": self._sys_status, "GPS_RAW_INT": self._gps_raw_int,
            "MISSION_CURRENT": self._mission_current, "ATTITUDE_TARGET": self._attitude_target,
            "VFR_HUD": self._vfr_hud,
            "AUTOPILOT_VERSION": self._autopilot_version,
        }
        self._id_to_name = {**{v: k for k, v in STREAM_IDS.items()}, **ONE_SHOT_IDS}
        self._attitude_sp_sent = (0, 0.0)               # ATTITUDE_TARGET's last attitude setpoint (stamp ms, thrust)

    @staticmethod
    def _make_streams(rates_hz: dict[str, float]) -> dict[str, Stream]:
        rates = dict(DEFAULT_RATES_HZ)
        for key, value in rates_hz.items():
            name = key.upper().removesuffix("_HZ")
            if name not in rates:
                raise ValueError(f"telemetry_rates_hz: unknown message {key!r} (known: {', '.join(rates)})")
            if not (math.isfinite(value) and 0.0 <= value <= 250.0):
                raise ValueError(f"telemetry_rates_hz.{key}: {value} is not within 0..250 Hz")
            rates[name] = float(value)
        streams = {}
        for name, hz in rates.items():
            interval = 1.0 / hz if hz > 0 else 0.0
            streams[name] = Stream(interval, interval)
        return streams

    # ------------------------------------------------------------------ output
    def _send(self, msg: object) -> None:
        """Send `msg`: a pymavlink message, or (class, constructor arguments) (the streams' builders: packed
        without making the message object, the same bytes; made when signing)."""
        mav = self.mav
        if type(msg) is tuple:
            cls, args = msg
            if not mav.signing.sign_outgoing:
                self.endpoint.send(self._packer.pack_args(cls, args, mav.seq, mav.srcSystem, mav.srcComponent))
                self._sent()
                return
            msg = cls(*args)
        if mav.signing.sign_outgoing:
            self.endpoint.send(msg.pack(mav))   # type: ignore[attr-defined]
        else:
            self.endpoint.send(self._packer.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent))
        self._sent()

    def _send_raw_payload(self, msg: object, payload: bytes) -> None:
        self.endpoint.send(msg._pack(self.mav, msg.crc_extra, payload))  # type: ignore[attr-defined]
        self._sent()

    def _sent(self) -> None:
        """Count a frame sent and advance the sequence number (pack() reads it, only MAVLink.send() would
        advance it): consecutive frames carry consecutive seq, so clients' link-loss figures are true."""
        self.mav.seq = (self.mav.seq + 1) % 256
        self.counters.tx_frames += 1

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (text cut to 50 characters)."""
        self._send(self.mav.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    def service(self) -> None:
        """Send everything due now: queued STATUSTEXTs, a HEARTBEAT on arm/mode change, the streams."""
        ap = self.ap
        now = ap.model.time_s                 # (`ap.time_s`, without the property: every physics step)
        signing = self.mav.signing
        if signing.sign_outgoing:   # pymavlink adds 1 per frame: keep up with the wall clock
            signing.timestamp = max(signing.timestamp, signing_timestamp(self.machine.wall))
        if not self.endpoint.peers:       # nobody to talk to yet (udpin before the first datagram)
            ap.statustexts.clear()
            return
        if ap.statustexts:
            self.service_statustexts()
        # service_announce() has nothing to do while the (armed, mode) key stays (every step: compared here,
        # element by element as the tuples would be, without making one)
        key = self._last_mode_key
        if not self._mode_keyed or ap.armed != key[0] or ap.mode != key[1]:
            self.service_announce()
        while ap.mission_reached:
            self._send(self.mav.mission_item_reached_encode(ap.mission_reached.pop(0)))
            self._send(self._mission_current())
        if self.uploads:
            self._service_uploads(now)
        if now < self._streams_due_s:
            return
        due = math.inf                                # the next due time, as `_streams_changed` finds it
        for name, stream in self.streams.items():
            if stream.interval_s > 0.0:
                if now >= stream.next_due_s:
                    self._send(self._builders[name]())
                    stream.next_due_s += stream.interval_s
                    if stream.next_due_s <= now:      # fell behind (or was just enabled): re-phase
                        stream.next_due_s = now + stream.interval_s
                if stream.next_due_s < due:
                    due = stream.next_due_s
        self._streams_due_s = due

    def _streams_changed(self) -> None:
        """Note when the first stream is due (sim clock s; inf: none on): call after changing `streams`."""
        self._streams_due_s = min((st.next_due_s for st in self.streams.values() if st.interval_s > 0.0),
                                  default=math.inf)

    # ------------------------------------------------------------------ input
    def poll_input(self) -> None:
        """Read every waiting datagram and handle its frames. Never raises because of peer input."""
        fast = self._fast_handlers if self.parser.signing.secret_key is None else None
        fields = self._decoder.fields
        for data, _addr in self.endpoint.receive():
            # the common case (a setpoint stream): one whole unsigned frame of a message with a handler of its
            # values (`_fast_handlers`), handled without the message object: the same values, counters and
            # errors as `_frames` and `_dispatch` give it; anything else (or a bad CRC) goes their way
            if fast is not None and len(data) >= 12 and data[0] == 0xFD:
                handler = fast.get(data[7] | (data[8] << 8) | (data[9] << 16))
                if handler is not None:
                    values = fields(data)
                    if values is not None:
                        self.counters.rx_frames += 1
                        try:
                            handler(values, data)
                        except Exception:
                            self._handler_failed(handler)
                        continue
            for msg, frame in self._frames(data):
                self._dispatch(msg, frame)

    def _handler_failed(self, handler: Callable) -> None:
        self.counters.handler_errors += 1
        if self.counters.handler_errors <= 5:
            self.log("sim-vehicle: error handling %s (ignored):\n%s"
                     % (self._fast_names[handler], traceback.format_exc()))

    def _frames(self, data: bytes):
        """Yield (decoded message, frame bytes) for each valid frame in one datagram; count the rest."""
        n = len(data)
        i = 0
        c = self.counters
        while i < n:
            magic = data[i]
            if magic == 0xFD and n - i >= 12:
                total = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
            elif magic == 0xFE and n - i >= 8:
                total = 8 + data[i + 1]
            else:
                c.rx_garbage += 1
                i = self._next_magic(data, i + 1)
                continue
            if i + total > n:
                c.rx_garbage += 1
                i = self._next_magic(data, i + 1)
                continue
            frame = data[i:i + total]
            refused = self.parser.signing.reject_count
            try:
                # the common case without pymavlink's parser (same message); anything else through it
                msg = None if self.parser.signing.secret_key is not None else self._decoder.decode(frame)
                if msg is None:
                    msg = self.parser.decode(bytearray(frame))
            except Exception:          # MAVError (CRC, length, header, signature) or struct errors
                if self.parser.signing.reject_count != refused:
                    c.rx_bad_signature += 1
                    i += total
                    continue
                c.rx_bad_crc += 1
                i = self._next_magic(data, i + 1)
                continue
            i += total
            if isinstance(msg, mavlink.MAVLink_unknown):
                c.rx_unknown += 1
                continue
            c.rx_frames += 1
            yield msg, frame

    @staticmethod
    def _next_magic(data: bytes, start: int) -> int:
        hits = [j for j in (data.find(b"\xfd", start), data.find(b"\xfe", start)) if j >= 0]
        return min(hits) if hits else len(data)

    def _dispatch(self, msg: object, frame: bytes) -> None:
        handler = self._handlers.get(msg.get_type())   # type: ignore[attr-defined]
        if handler is None:
            return
        try:
            handler(msg, frame)
        except Exception:
            self.counters.handler_errors += 1
            if self.counters.handler_errors <= 5:
                self.log("sim-vehicle: error handling %s (ignored):\n%s"
                         % (msg.get_type(), traceback.format_exc()))   # type: ignore[attr-defined]

    @property
    def _px4(self) -> bool:
        return self.ap.mav_autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        """System 0 or own, component (if given) 0 or own: ArduPilot's routing, PX4's setpoint checks."""
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)

    def _for_me_strict(self, target_system: int, target_component: int, *extra_components: int) -> bool:
        """PX4's commands, parameters and missions: system own (not 0), component own, 0 or `extra`;
        ArduPilot: `_for_me`."""
        if not self._px4:
            return self._for_me(target_system, target_component)
        return target_system == self.sysid and target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1,
                                                                    *extra_components)

    def _for_my_missions(self, msg) -> bool:
        return self._for_me_strict(msg.target_system, msg.target_component, mavlink.MAV_COMP_ID_MISSIONPLANNER)

    # ------------------------------------------------------------------ commands
    def _ack(self, msg: object, command: int, result: int) -> None:
        self._send(self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),  # type: ignore
                                               msg.get_srcComponent()))   # type: ignore[attr-defined]

    def _command_for_me(self, msg) -> bool:
        """PX4 evaluate_target_ok (a command for another target is answered FAILED); ArduPilot routing."""
        if self._px4 and msg.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._for_me(msg.target_system)
        if self._for_me_strict(msg.target_system, msg.target_component):
            return True
        if self._px4 and self._for_me(msg.target_system, msg.target_component):
            self.counters.commands += 1
            self._ack(msg, msg.command, mavlink.MAV_RESULT_FAILED)
        return False

    def _on_command_long(self, msg, frame: bytes) -> None:
        if not self._command_for_me(msg):
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        if msg.command == mavlink.MAV_CMD_NAV_TAKEOFF and self.ap.takeoff_param7_relative:
            p[6] += self.ap.home.alt_amsl_m          # above home (ArduPilot) -> AMSL, NaN stays NaN
        elif ((msg.command == mavlink.MAV_CMD_DO_REPOSITION and not self.ap.reposition_in_command_long)
              or msg.command == mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE):     # COMMAND_INT only
            self.counters.commands += 1
            self._ack(msg, msg.command, MAV_RESULT_UNSUPPORTED)
            return
        self._command(msg, msg.command, p)

    def _on_command_int(self, msg, frame: bytes) -> None:
        if not self._command_for_me(msg):
            return
        frame_id = msg.frame
        lat = float("nan") if msg.x == INT32_MAX else msg.x * 1e-7
        lon = float("nan") if msg.y == INT32_MAX else msg.y * 1e-7
        alt = msg.z
        if msg.command == mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE and not self._px4 and msg.z in (-1.0, 0.0):
            self.counters.commands += 1        # ArduPilot: "disallow default value of -1 and dangerous value of zero"
            self.statustext(4, f"Change altitude denied: altitude {msg.z:g}")
            self._ack(msg, msg.command, MAV_RESULT_DENIED)
            return
        if frame_id in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt = alt + self.ap.home.alt_amsl_m
        elif frame_id not in (FRAME_GLOBAL, FRAME_GLOBAL_INT) and msg.command in (
                mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE):
            self.counters.commands += 1
            self.statustext(4, f"Command {msg.command} denied: frame {frame_id} not supported")
            self._ack(msg, msg.command, MAV_RESULT_DENIED)
            return
        self._command(msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, alt])

    def _command(self, msg, command: int, p: list[float]) -> None:
        """Run a command and answer it with COMMAND_ACK, also if it failed inside (MAV_RESULT_FAILED)."""
        self.counters.commands += 1
        try:
            self._run_command(msg, command, p)
        except Exception:
            self.counters.handler_errors += 1
            if self.counters.handler_errors <= 5:
                self.log(f"sim-vehicle: error in command {command} (answered FAILED):\n{traceback.format_exc()}")
            self._ack(msg, command, mavlink.MAV_RESULT_FAILED)

    def _run_command(self, msg, command: int, p: list[float]) -> None:
        """Dispatch a command; p[4:7] are lat deg, lon deg, altitude AMSL m for position commands.
        NaN means "unset" in any parameter, as MAVSDK sends them to PX4."""
        ap = self.ap
        result: CommandResult | int
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_ARM_MAGIC
            if p[0] == 1.0:
                result = ap.arm(force)
            elif p[0] == 0.0:
                result = ap.disarm(force)
            else:
                result = MAV_RESULT_DENIED
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self.statustext(4, "Mode change denied: only custom modes are supported")
                result = MAV_RESULT_DENIED
            elif not (math.isfinite(p[1]) and math.isfinite(p[2])):
                result = MAV_RESULT_DENIED
            else:
                result = ap.set_mode(int(p[1]), int(p[2]))
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = ap.takeoff(p[6])
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = ap.land()
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = ap.return_to_launch()
        elif command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            result = ap.hold()
        elif command == mavlink.MAV_CMD_DO_REPOSITION:
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else p[3]
            flags = int(p[1]) if math.isfinite(p[1]) else 0
            result = ap.reposition(p[4], p[5], p[6], yaw, flags)
        elif command == mavlink.MAV_CMD_DO_CHANGE_ALTITUDE:
            result = ap.change_altitude(p[0], int(p[1]) if math.isfinite(p[1]) else -1)
        elif command == mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            result = ap.guided_change_altitude(p[6], p[2])
        elif command == mavlink.MAV_CMD_MISSION_START:
            result = ap.mission_start(p[0], p[1])
        elif command in (mavlink.MAV_CMD_DO_MOTOR_TEST, mavlink.MAV_CMD_DO_SET_SERVO,
                         mavlink.MAV_CMD_DO_SET_ACTUATOR):
            result = self._actuator_command(command, p)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(p[0], p[1])
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._get_message_interval(p[0])
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            name = self._id_to_name.get(int(p[0])) if math.isfinite(p[0]) else None
            self._ack(msg, command, MAV_RESULT_ACCEPTED if name else MAV_RESULT_DENIED)
            if name:
                self._send(self._builders[name]())
            return
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, command, MAV_RESULT_ACCEPTED)
            self._send(self._autopilot_version())
            return
        else:
            result = MAV_RESULT_UNSUPPORTED
        if isinstance(result, CommandResult):
            result = _mav_result(result)
        self.service_statustexts()
        self._ack(msg, command, result)
        self.service_announce()

    def _actuator_command(self, command: int, p: list[float]) -> int:
        """DO_MOTOR_TEST, DO_SET_SERVO, DO_SET_ACTUATOR as the module docstring says."""
        ap = self.ap
        if command == mavlink.MAV_CMD_DO_MOTOR_TEST:
            if self._px4 and ap.armed:
                self.statustext(4, "Motor test denied: armed")
                return MAV_RESULT_DENIED
            if not self._px4 and not ap.landed:
                self.statustext(4, "Motor Test: vehicle not landed")
                return mavlink.MAV_RESULT_FAILED
            return MAV_RESULT_UNSUPPORTED
        if command == mavlink.MAV_CMD_DO_SET_SERVO:
            if self._px4:
                return MAV_RESULT_UNSUPPORTED
            channel = int(p[0]) if math.isfinite(p[0]) else 0
            if 1 <= channel <= 4:
                self.statustext(6, f"ServoRelayEvent: Channel {channel} is already in use")
                return mavlink.MAV_RESULT_FAILED
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_ACCEPTED

    def _on_manual_control(self, msg, frame: bytes) -> None:
        """MANUAL_CONTROL: the throttle axis z to the autopilot (target checks in the module docstring)."""
        if self._px4:
            if msg.target in (0, self.sysid):
                self.ap.manual_control(msg.z)
        elif msg.target == self.sysid:
            self.ap.manual_control(msg.z, msg.get_srcSystem())

    def _on_rc_channels_override(self, msg, frame: bytes) -> None:
        if not self._for_me(msg.target_system, None if self._px4 else msg.target_component):
            return
        channels = [getattr(msg, f"chan{i}_raw") for i in range(1, 19)]
        self.ap.rc_override(channels, msg.get_srcSystem())

    def _on_set_mode(self, msg, frame: bytes) -> None:
        """SET_MODE (11): like DO_SET_MODE with the custom mode; answered with a COMMAND_ACK for command 11
        (ArduPilot GCS_MAVLINK::handle_set_mode does; PX4's mavlink_receiver handle_message_set_mode turns it
        into a DO_SET_MODE vehicle command, and commander answers that: 176)."""
        if not (msg.target_system == self.sysid if self._px4 else self._for_me(msg.target_system)):
            return
        self.counters.commands += 1
        ack_command = (mavlink.MAVLINK_MSG_ID_SET_MODE if self.ap.mav_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
                       else mavlink.MAV_CMD_DO_SET_MODE)
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.statustext(4, "Mode change denied: only custom modes are supported")
            self._ack(msg, ack_command, MAV_RESULT_DENIED)
            return
        main, sub = self.ap.decode_custom_mode(msg.custom_mode)
        result = self.ap.set_mode(main, sub)
        self.service_statustexts()
        self._ack(msg, ack_command, _mav_result(result))
        self.service_announce()

    def service_statustexts(self) -> None:
        """Send queued STATUSTEXTs now (a refusal's reason goes out before its DENIED ack)."""
        while self.ap.statustexts:
            severity, text = self.ap.statustexts.pop(0)
            self.statustext(severity, text)

    def service_announce(self) -> None:
        """Send a HEARTBEAT at once if armed state or mode changed (clients wait for it after an ack)."""
        ap = self.ap
        if self._mode_keyed:
            key = (ap.armed, ap.mode)
            if key == self._last_mode_key:
                return
            self._last_mode_key = key
        announced = (ap.armed, ap.custom_mode)
        if announced != self._last_announced:
            self._last_announced = announced
            self._send(self._heartbeat())

    def _set_message_interval(self, msg_id: float, interval_us: float) -> int:
        name = self._id_to_name.get(int(msg_id)) if math.isfinite(msg_id) else None
        if name not in self.streams or not math.isfinite(interval_us):
            return MAV_RESULT_DENIED
        stream = self.streams[name]
        if interval_us < 0:
            stream.interval_s = 0.0
        elif interval_us == 0:                        # ArduPilot: the rate of its group, once one was set
            group = next((g for g, names in ARDUPILOT_STREAM_GROUPS.items() if name in names), None)
            stream.interval_s = (self._group_interval_s[group] if not self._px4 and group in self._group_interval_s
                                 else stream.default_interval_s)
        else:
            stream.interval_s = max(MIN_INTERVAL_S, interval_us * 1e-6)
        stream.next_due_s = self.ap.time_s
        self._streams_changed()
        return MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg, frame: bytes) -> None:
        """ArduPilot (GCS_Param.cpp handle_request_data_stream, GCS_Common.cpp get_interval_for_stream,
        initialise_message_intervals_for_stream): start_stop 0 stops the group, 1 sets it to req_message_rate
        read as an int16, other values are ignored; MAV_DATA_STREAM_ALL sets every group (not PARAMS), an
        unknown stream id nothing. Every message of the group gets the interval 1000 / rate ms (C integer
        division; 0 stops it, a negative one is 60 s), over an earlier SET_MESSAGE_INTERVAL. PX4 ignores the
        message (deprecated for SET_MESSAGE_INTERVAL)."""
        if self._px4 or not self._for_me(msg.target_system, msg.target_component):
            return
        if msg.start_stop not in (0, 1):
            return
        rate = msg.req_message_rate if msg.start_stop == 1 else 0
        freq = rate - 65536 if rate >= 32768 else rate
        interval_ms = 0 if freq == 0 else int(1000 / freq)          # C division truncates toward zero
        if interval_ms < 0 or interval_ms > 60000:
            interval_ms = 60000                                      # uint32 of a negative: above 60000
        if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            groups = list(ARDUPILOT_STREAM_GROUPS)
        elif msg.req_stream_id in ARDUPILOT_STREAM_GROUPS:
            groups = [msg.req_stream_id]
        else:
            return
        now = self.ap.time_s
        for group in groups:
            self._group_interval_s[group] = interval_ms / 1000.0
            for name in ARDUPILOT_STREAM_GROUPS[group]:
                stream = self.streams[name]
                stream.interval_s = interval_ms / 1000.0
                stream.next_due_s = now
        self._streams_changed()

    def _get_message_interval(self, msg_id: float) -> int:
        name = self._id_to_name.get(int(msg_id)) if math.isfinite(msg_id) else None
        if name not in self.streams:
            return MAV_RESULT_DENIED
        interval = self.streams[name].interval_s
        self._send(self.mav.message_interval_encode(int(msg_id), int(round(interval * 1e6)) if interval else -1))
        return MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ setpoints
    def _set_attitude_target_values(self, values: tuple, frame: bytes) -> None:
        """SET_ATTITUDE_TARGET from its payload's values (`FrameDecoder.fields`: wire order): as
        `_on_set_attitude_target`."""
        _t, q0, q1, q2, q3, roll_rate, pitch_rate, yaw_rate, thrust, target_system, target_component, type_mask \
            = values
        if not self._for_me(target_system, target_component):
            return
        thrust_body_z = None
        if type_mask & AT_THRUST_BODY:
            thrust_body_z = payloads.THRUST_BODY.unpack_from(
                _payload(frame, payloads.THRUST_BODY_OFFSET + payloads.THRUST_BODY.size), payloads.THRUST_BODY_OFFSET)[2]
        try:
            self.ap.set_attitude_target(type_mask, (q0, q1, q2, q3), (roll_rate, pitch_rate, yaw_rate), thrust,
                                        thrust_body_z)
        except SetpointRejected:
            pass

    def _on_set_attitude_target(self, msg, frame: bytes) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        thrust_body_z = None
        if msg.type_mask & AT_THRUST_BODY:      # thrust_body extension: pymavlink 2.4.50 does not decode it
            thrust_body_z = payloads.THRUST_BODY.unpack_from(
                _payload(frame, payloads.THRUST_BODY_OFFSET + payloads.THRUST_BODY.size), payloads.THRUST_BODY_OFFSET)[2]
        q = msg.q
        try:
            self.ap.set_attitude_target(msg.type_mask, (q[0], q[1], q[2], q[3]),
                                        (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                                        msg.thrust, thrust_body_z)
        except SetpointRejected:
            pass                    # counted by the autopilot

    def _on_set_position_target_local_ned(self, msg, frame: bytes) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        try:
            self.ap.set_position_target_local(msg.coordinate_frame, msg.type_mask, (msg.x, msg.y, msg.z),
                                              (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz),
                                              msg.yaw, msg.yaw_rate)
        except SetpointRejected:
            pass

    def _on_set_position_target_global_int(self, msg, frame: bytes) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        try:
            self.ap.set_position_target_global(msg.coordinate_frame, msg.type_mask, msg.lat_int, msg.lon_int,
                                               msg.alt, (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz),
                                               msg.yaw, msg.yaw_rate)
        except SetpointRejected:
            pass

    # ------------------------------------------------------------------ params
    def _send_param(self, index: int) -> None:
        store = self.ap.params
        p = store.by_index(index)
        ptype = p.mav_type
        name = p.name.encode("ascii")
        msg = mavlink.MAVLink_param_value_message(name, 0.0, ptype, len(store), index)
        payload = bytearray(payloads.pack(mavlink.MAVLink_param_value_message, param_value=0.0, param_count=len(store),
                                      param_index=index, param_id=name, param_type=ptype))
        payload[PARAM_VALUE_AT:PARAM_VALUE_AT + 4] = store.wire_bytes(p)    # the encoding's 4 bytes, as they are
        self._send_raw_payload(msg, bytes(payload))

    def _on_param_request_list(self, msg, frame: bytes) -> None:
        if self._for_me_strict(msg.target_system, msg.target_component):
            for index in range(len(self.ap.params)):
                self._send_param(index)

    def _on_param_request_read(self, msg, frame: bytes) -> None:
        if not self._for_me_strict(msg.target_system, msg.target_component):
            return
        store = self.ap.params
        if msg.param_index >= 0:
            if msg.param_index < len(store):
                self._send_param(msg.param_index)
        else:
            name = _text(msg.param_id)
            if store.get(name) is not None:
                self._send_param(store.index_of(name))

    def _on_param_set(self, msg, frame: bytes) -> None:
        if not self._for_me_strict(msg.target_system, msg.target_component):
            return
        name = _text(msg.param_id)
        raw = _payload(frame, 23)[0:4]
        param, error = self.ap.params.set_from_wire(name, raw)
        if error:
            self.statustext(4, f"Param set failed: {error}")
        if param is not None:
            self._send_param(self.ap.params.index_of(name))

    # ------------------------------------------------------------------ misc protocol
    def _on_timesync(self, msg, frame: bytes) -> None:
        if msg.tc1 == 0:
            self._send(self.mav.timesync_encode(int(self.ap.time_s * 1e9), msg.ts1))

    def _on_ftp(self, msg, frame: bytes) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        size = FTP_HEADER.size
        req = bytes(msg.payload[:size]) if len(msg.payload) >= size else bytes(size)
        seq, session, opcode = FTP_HEADER.unpack_from(req, 0)[:3]
        reply = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
        reply += bytes([FTP_ERR_UNKNOWN_COMMAND])
        data = list(reply) + [0] * (251 - len(reply))
        self._send(self.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), data))

    # ------------------------------------------------------------------ missions (stored, not flown)
    def _mission_ack(self, msg, mission_type: int, result: int) -> None:
        self._send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type))

    def _mission_items(self, mission_type: int) -> list[tuple]:
        """The stored items of `mission_type` as served on download. ArduPilot: item 0 of the mission is
        always the home position (frame GLOBAL, altitude AMSL), also when nothing was uploaded."""
        items = self.missions.get(mission_type, [])
        if not (self.ap.mission_item0_is_home and mission_type == mavlink.MAV_MISSION_TYPE_MISSION):
            return items
        h = self.ap.home
        home = (0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)), float(h.alt_amsl_m), mission_type)
        return [home, *items[1:]]

    def _on_mission_request_list(self, msg, frame: bytes) -> None:
        if self._for_my_missions(msg):
            items = self._mission_items(msg.mission_type)
            self._send(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), len(items),
                                                     msg.mission_type))

    def _on_mission_request(self, msg, frame: bytes) -> None:
        if not self._for_my_missions(msg):
            return
        items = self._mission_items(msg.mission_type)
        if 0 <= msg.seq < len(items):
            self._send(self.mav.mission_item_int_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                        *items[msg.seq]))
        else:
            self._mission_ack(msg, msg.mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)

    def _on_mission_count(self, msg, frame: bytes) -> None:
        if not self._for_my_missions(msg):
            return
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type)
        if msg.count == 0:
            self.missions[msg.mission_type] = []
            if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
                self.ap.set_mission([])
            self.uploads.pop(key, None)
            self._mission_ack(msg, msg.mission_type, mavlink.MAV_MISSION_ACCEPTED)
            return
        self.uploads[key] = MissionUpload(msg.count, heard_s=self.ap.time_s)
        self._request_item(msg, 0)

    def _store_item(self, msg, item: tuple) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type)
        upload = self.uploads.get(key)
        if upload is None:
            return
        upload.heard_s = self.ap.time_s
        if msg.seq == len(upload.items):
            upload.items.append(item)
        if len(upload.items) == upload.count:
            self.missions[msg.mission_type] = upload.items
            if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
                self.ap.set_mission([MissionItem.from_wire(item) for item in upload.items])
            del self.uploads[key]
            self._mission_ack(msg, msg.mission_type, mavlink.MAV_MISSION_ACCEPTED)
        else:
            self._request_item(msg, len(upload.items))

    def _request_item(self, msg, seq: int) -> None:
        """Ask the uploader for item `seq`: PX4 by MISSION_REQUEST_INT; ArduCopter by the older MISSION_REQUEST
        (MissionItemProtocol::queued_request_send), to which it expects a MISSION_ITEM_INT or MISSION_ITEM
        (an uploader that answers only MISSION_REQUEST_INT gets its upload cancelled, as at SITL)."""
        self._send_request((msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type), seq)

    def _send_request(self, key: tuple[int, int, int], seq: int) -> None:
        encode = (self.mav.mission_request_encode if self.ap.mav_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
                  else self.mav.mission_request_int_encode)
        upload = self.uploads.get(key)
        if upload is not None:
            upload.requested_s = self.ap.time_s
        self._send(encode(key[0], key[1], seq, key[2]))

    def _service_uploads(self, now: float) -> None:
        """Ask again for the next item of an upload that has not come within the autopilot's retry time,
        and drop an upload whose uploader has been silent past its protocol timeout (`MISSION_RETRY_S`)."""
        retry_s, timeout_s = MISSION_RETRY_S[
            "ardupilot" if self.ap.mav_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else "px4"]
        for key, upload in list(self.uploads.items()):
            if now - upload.heard_s > timeout_s:
                del self.uploads[key]
            elif now - upload.requested_s > retry_s:
                self._send_request(key, len(upload.items))

    def _on_mission_item_int(self, msg, frame: bytes) -> None:
        if self._for_my_missions(msg):
            self._store_item(msg, (msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                   msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, msg.mission_type))

    def _on_mission_item(self, msg, frame: bytes) -> None:
        if not self._for_my_missions(msg):
            return
        scale = 1e7 if msg.frame in (0, 3, 5, 6, 10, 11) else 1e4
        x = _clamp_int(msg.x * scale, -INT32_MAX, INT32_MAX) if math.isfinite(msg.x) else 0
        y = _clamp_int(msg.y * scale, -INT32_MAX, INT32_MAX) if math.isfinite(msg.y) else 0
        self._store_item(msg, (msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                               msg.param2, msg.param3, msg.param4, x, y, msg.z, msg.mission_type))

    def _on_mission_clear_all(self, msg, frame: bytes) -> None:
        if not self._for_my_missions(msg):
            return
        if msg.mission_type == mavlink.MAV_MISSION_TYPE_ALL:
            self.missions.clear()
        else:
            self.missions.pop(msg.mission_type, None)
        if msg.mission_type in (mavlink.MAV_MISSION_TYPE_ALL, mavlink.MAV_MISSION_TYPE_MISSION):
            self.ap.set_mission([])
        self._mission_ack(msg, msg.mission_type, mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_set_current(self, msg, frame: bytes) -> None:
        """MISSION_SET_CURRENT: the item flown next (at once in mission mode), confirmed by MISSION_CURRENT;
        an item out of range is answered MISSION_ACK INVALID_SEQUENCE."""
        if not self._for_my_missions(msg):
            return
        if self.ap.set_mission_current(msg.seq):
            self.service_statustexts()
            self._send(self._mission_current())
        else:
            self._mission_ack(msg, mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_INVALID_SEQUENCE)

    # ------------------------------------------------------------------ message builders
    def _mission_current(self):
        return self.mav.mission_current_encode(self.ap.mission_current, len(self.ap.mission_items))

    def _time_boot_ms(self) -> int:
        return int(self.ap.time_s * 1000.0) & 0xFFFFFFFF

    def _heartbeat(self):
        ap = self.ap
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, ap.mav_autopilot, ap.base_mode,
                                         ap.custom_mode, ap.system_status, 3)

    # the 50 Hz streams' builders give (class, constructor arguments), packed as the message would be (`_send`)
    def _attitude(self):
        s = self.reported_state()
        return _ATTITUDE, (self._time_boot_ms(), float(s[6]), float(s[7]), wrap_pi(float(s[8])),
                           float(s[9]), float(s[10]), float(s[11]))

    def _attitude_q(self):
        s = self.reported_state()
        w, x, y, z = quaternion_from_euler(float(s[6]), float(s[7]), float(s[8]))
        return _ATTITUDE_Q, (self._time_boot_ms(), w, x, y, z, float(s[9]), float(s[10]), float(s[11]),
                             [0.0, 0.0, 0.0, 0.0])

    def _local_position(self):
        s = self.reported_state()
        return _LOCAL_POSITION, (self._time_boot_ms(), float(s[0]), float(s[1]), float(s[2]),
                                 float(s[3]), float(s[4]), float(s[5]))

    def _attitude_target(self):
        """ATTITUDE_TARGET: the collective thrust the autopilot commands (`Autopilot.thrust_setpoint`, before
        the motors' lag; PX4 ATTITUDE_TARGET.hpp: |vehicle_attitude_setpoint.thrust_body|, time stamped with
        the setpoint; ArduCopter send_attitude_target: attitude_control->get_throttle_in(), stamped with the
        send time), the attitude as the target (the simulated attitude loop tracks it), rates 0, type_mask 0.
        PX4 flying body rates (ACRO, OFFBOARD rates: `Autopilot.flies_rates`) publishes no attitude setpoint:
        its stream re-sends the last one, its old stamp and thrust (none yet: stamp 0, thrust 0)."""
        s = self.reported_state()
        w, x, y, z = quaternion_from_euler(float(s[6]), float(s[7]), float(s[8]))
        if self._px4 and self.ap.flies_rates:
            stamp, thrust = self._attitude_sp_sent
        else:
            stamp, thrust = self._time_boot_ms(), self.ap.thrust_setpoint
            self._attitude_sp_sent = (stamp, thrust)
        return _ATTITUDE_TARGET, (stamp, 0, [w, x, y, z], 0.0, 0.0, 0.0, thrust)

    def _vfr_hud(self):
        """VFR_HUD: ground speed as air speed, AMSL altitude, climb rate, heading, and the throttle in integer
        percent, truncated as ArduCopter's vfr_hud_throttle ((int16_t)(motors->get_throttle() * 100))."""
        s = self.reported_state()
        _lat, _lon, alt = self.ap.home.to_global(float(s[0]), float(s[1]), float(s[2]))
        speed = math.hypot(float(s[3]), float(s[4]))
        hdg = int(math.degrees(float(s[8]))) % 360
        return _VFR_HUD, (speed, speed, hdg, int(self.ap.thrust_setpoint * 100.0), alt, -float(s[5]))

    def _global_position(self):
        s = self.reported_state()
        lat, lon, alt = self.ap.home.to_global(float(s[0]), float(s[1]), float(s[2]))
        hdg = int(round(math.degrees(float(s[8])) * 100.0)) % 36000
        return self.mav.global_position_int_encode(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round(-float(s[2]) * 1000.0)), _clamp_int(s[3] * 100.0, -32767, 32767),
            _clamp_int(s[4] * 100.0, -32767, 32767), _clamp_int(s[5] * 100.0, -32767, 32767), hdg)

    def _home_position(self):
        h = self.ap.home
        return self.mav.home_position_encode(int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)),
                                             int(round(h.alt_amsl_m * 1000.0)), 0.0, 0.0, 0.0,
                                             [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.ap.time_s * 1e6))

    def _extended_sys_state(self):
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, self.ap.landed_state)

    def _sys_status(self):
        cpu, wall = self.machine.cpu(), self.machine.monotonic()
        if wall > self._cpu_mark[1]:
            self._load_permille = _clamp_int(1000.0 * (cpu - self._cpu_mark[0]) / (wall - self._cpu_mark[1]),
                                             0, 1000)
        self._cpu_mark = (cpu, wall)
        return self.mav.sys_status_encode(SENSORS, SENSORS, SENSORS, self._load_permille, 0xFFFF, -1, -1,
                                          0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _gps_raw_int(self):
        s = self.reported_state()
        lat, lon, alt = self.ap.home.to_global(float(s[0]), float(s[1]), float(s[2]))
        speed = math.hypot(float(s[3]), float(s[4]))
        cog = int(round(math.degrees(math.atan2(float(s[4]), float(s[3]))) * 100.0)) % 36000 \
            if speed > 0.2 else 0xFFFF
        return self.mav.gps_raw_int_encode(int(self.ap.time_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX,
                                           int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
                                           80, 120, _clamp_int(speed * 100.0, 0, 65534), cog, 12,
                                           int(round(alt * 1000.0)), 300, 500, 100, 0, 0)

    def _autopilot_version(self):
        uid = (0x414C544755415244 ^ self.sysid) & 0xFFFFFFFFFFFFFFFF
        if self.ap.mav_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            capabilities, version = ARDUPILOT_CAPABILITIES, ARDUCOPTER_VERSION
        else:
            capabilities, version = CAPABILITIES, PX4_VERSION
        return self.mav.autopilot_version_encode(capabilities, version, 0, 0, 0, list(b"altguard"),
                                                 [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)
