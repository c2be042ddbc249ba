"""The one ground-station client of the tests, the campaign and the tools: a pymavlink GCS that keeps what it
hears and waits on conditions, never on fixed sleeps.

A `Client` is a transport (`Transport`: datagrams out and in) and a pacer (`Pacer`: what time it is, and
how to let time pass). Over UDP to real processes (`Client.udp(url)`): a socket and the machine's clock
(`RealTime`, a few milliseconds' sleep per wait round). In the lockstep harness (altguard_tools.lockstep):
an in-memory socket and the virtual clock, where letting time pass steps the whole world. The calls and
what they wait for are the same, so a test reads the same either way.

Ids: the client is system 245, component 190 (a GCS, MAV_COMP_ID_MISSIONPLANNER); it talks to system 1,
component 1 (the autopilot). Times are the pacer's seconds. Heights are metres above home (-z NED).

Frames it sends that pymavlink cannot make (SET_ATTITUDE_TARGET with the thrust_body extension, a
PARAM_SET with raw value bytes) are packed with `gateway.mavlink.messages.pack`, the dialect's own layout.
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any, Protocol

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.mavlink import messages  # noqa: E402
from sim_vehicle.payloads import THRUST_BODY  # noqa: E402
from sim_vehicle.wire import FrameDecoder  # noqa: E402

# ArduCopter custom modes (HEARTBEAT.custom_mode): the dialect's COPTER_MODE
STABILIZE, ALT_HOLD, AUTO = mavlink.COPTER_MODE_STABILIZE, mavlink.COPTER_MODE_ALT_HOLD, mavlink.COPTER_MODE_AUTO
GUIDED, LOITER, RTL = mavlink.COPTER_MODE_GUIDED, mavlink.COPTER_MODE_LOITER, mavlink.COPTER_MODE_RTL
LAND, BRAKE = mavlink.COPTER_MODE_LAND, mavlink.COPTER_MODE_BRAKE
PX4_OFFBOARD = 6 << 16             # PX4 custom_mode: main mode 6 (OFFBOARD) in the second byte
ATTITUDE_MASK = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE    # body rates ignored: attitude + thrust
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
POSITION_MASK = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE  # position
                 | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE  # + yaw
                 | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE  # (MAVSDK
                 | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)                                        # 2552)
SETPOINT_PERIOD_S = 0.05           # 20 Hz, as MAVSDK streams
CLIENT_SYSID, CLIENT_COMPID = 245, 190
KEEP_MESSAGES = 20000              # messages kept per type (the oldest half is dropped beyond)
COMMAND_RESEND_S = 1.0             # a command unacknowledged this long is sent again (QGC: 1.2 s)
MISSION_RETRY_S = 0.5              # MISSION_COUNT unanswered this long is sent again (MAVSDK's timeout: 0.5 s)


class Transport(Protocol):
    """Datagrams to and from the peer the client talks to."""

    def write(self, data: bytes) -> None: ...

    def read(self) -> list[bytes]:
        """Every datagram waiting (never blocks)."""
        ...

    def close(self) -> None: ...


class Pacer(Protocol):
    """The client's time: `now()` in seconds, `idle()` lets a little of it pass. A pacer may also have
    `received_at()`: the time to stamp what is read now (default: `now()`; the lockstep world's is just
    before now, as its clock stands still between reads)."""

    def now(self) -> float: ...

    def idle(self) -> None: ...


class RealTime:
    """The machine's monotonic clock; `idle()` sleeps `interval` s."""

    def __init__(self, interval: float = 0.005) -> None:
        self.interval = interval

    def now(self) -> float:
        return time.monotonic()

    def idle(self) -> None:
        time.sleep(self.interval)


class SteppedTime:
    """The machine's clock in rounds of `interval` s, as the lockstep harness's client lives (each wait round
    lets exactly `interval` pass): `now()` is the current round's time (`origin` plus a whole number of
    intervals, constant within a round), `idle()` sleeps until the next round's time comes and makes it the
    current one (a round that overran skips to the latest round begun). So what a client sends on a schedule
    (a stream's period against another schedule) keeps the harness's order whatever each round costs; with
    `RealTime` every round lasts the interval plus the round's own time and the wake-up's lag, and a stream
    that counts its period from its last send drifts against the others. Share one between the clients of
    one flight (the harness's clients share its clock)."""

    def __init__(self, interval: float = 0.005, origin: float | None = None) -> None:
        self.interval = interval
        self.origin = time.monotonic() if origin is None else origin
        self.rounds = 0

    def now(self) -> float:
        return self.origin + self.rounds * self.interval

    def idle(self) -> None:
        self.rounds += 1
        wait = self.origin + self.rounds * self.interval - time.monotonic()
        if wait > 0.0:
            time.sleep(wait)
        else:
            self.rounds = max(self.rounds, int((time.monotonic() - self.origin) / self.interval))


class UdpTransport:
    """A non-blocking UDP socket: `udpout:HOST:PORT` sends there (and reads the replies); `udpin:HOST:PORT`
    listens and answers whoever spoke last. `sock` is the socket to use (default: a new OS socket)."""

    def __init__(self, url: str, sock: Any = None) -> None:
        kind, _, rest = url.partition(":")
        host, _, port = rest.removeprefix("//").rpartition(":")
        if kind not in ("udpout", "udpin") or not host or not port.isdigit():
            raise ValueError(f"bad client URL {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
        self.sock = sock if sock is not None else socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        self.listening = kind == "udpin"
        if kind == "udpout":
            self.peer = (host, int(port))
            self.sock.bind(("0.0.0.0", 0) if sock is None else ("127.0.0.1", 0))
        else:
            self.sock.bind((host, int(port)))

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def write(self, data: bytes) -> None:
        if self.peer is not None:
            try:
                self.sock.sendto(bytes(data), self.peer)
            except OSError:
                pass                      # a datagram link loses frames; the waits notice

    def read(self) -> list[bytes]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:               # ICMP port unreachable reported on the socket
                continue
            if self.listening:
                self.peer = addr
            out.append(data)

    def close(self) -> None:
        self.sock.close()


class TcpTransport:
    """A TCP connection (`tcp:HOST:PORT`, as ArduPilot's SITL serves on 5760), non-blocking: bytes out and
    in (the parser takes a byte stream as well as datagrams)."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        kind, _, rest = url.partition(":")
        host, _, port = rest.removeprefix("//").rpartition(":")
        if kind != "tcp" or not host or not port.isdigit():
            raise ValueError(f"bad client URL {url!r}: expected tcp:HOST:PORT")
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)

    def write(self, data: bytes) -> None:
        try:
            self.sock.sendall(bytes(data))
        except BlockingIOError:
            pass                          # the peer is not reading: like a lost frame, the waits notice
        except OSError:
            pass

    def read(self) -> list[bytes]:
        out = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            if not data:
                return out
            out.append(data)

    def close(self) -> None:
        self.sock.close()


def attitude_target_payload(fields: dict[str, Any], thrust_body: Sequence[float]) -> bytes:
    """SET_ATTITUDE_TARGET's payload with the thrust_body extension (body NED, normalised), which the
    pymavlink dialect predates: the dialect's fields, then the extension's three floats (MAVLink wire order:
    extensions after the base fields, in XML order)."""
    return messages.pack(messages.SET_ATTITUDE_TARGET, fields) + THRUST_BODY.pack(*thrust_body)


class Client:
    """A GCS (sysid 245, compid 190) talking to system 1 (PX4) over `transport`, on `pacer`'s time."""

    autopilot_heartbeats_only = False   # keep HEARTBEATs from every component
    #: message ids neither decoded nor kept (a datagram of one whole MAVLink 2 frame of one of them is skipped
    #: unread): for a user that never asks for them (the campaign: `campaign.UNREAD_MESSAGES`)
    unread_msgids: frozenset[int] = frozenset()
    command_resend_s = COMMAND_RESEND_S  # `command_ack`'s resend period (s)

    def __init__(self, transport: Transport, pacer: Pacer, sysid: int = CLIENT_SYSID,
                 compid: int = CLIENT_COMPID) -> None:
        self.conn = transport
        self.pacer = pacer
        self.mav = mavlink.MAVLink(transport, srcSystem=sysid, srcComponent=compid)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._decoder = FrameDecoder()      # pymavlink's messages without its per-byte parser (common case)
        self.latest: dict[str, Any] = {}
        self.received: list[tuple[float, Any]] = []        # (time, message), every message kept
        self._by_type: dict[str, list[tuple[float, Any]]] = defaultdict(list)
        self._last_heartbeat = -math.inf
        self._last_setpoint = -math.inf
        self._autopilot_heartbeat: Any = None   # the last HEARTBEAT of component 1 (not a gateway's own)

    @classmethod
    def udp(cls, url: str, pacer: Pacer | None = None) -> "Client":
        """A client on a UDP socket (`udpout:HOST:PORT` toward the vehicle or the gateway) on real time."""
        return cls(UdpTransport(url), pacer or RealTime())

    @classmethod
    def connect(cls, url: str, pacer: Pacer | None = None) -> "Client":
        """A client on `tcp:HOST:PORT` or a UDP URL (`udp`), on real time."""
        transport = TcpTransport(url) if url.startswith("tcp:") else UdpTransport(url)
        return cls(transport, pacer or RealTime())

    def close(self) -> None:
        self.conn.close()

    def setup_signing(self, key: bytes, link_id: int = 0, sign_outgoing: bool = True,
                      allow_unsigned: Callable[[Any, int], bool] | None = None) -> None:
        """Sign what this client sends with `key` (MAVLink 2 signing, timestamps from the wall clock) and
        check what it receives."""
        for mav in (self.mav, self._parser):
            s = mav.signing
            s.secret_key = bytes(key)
            s.link_id = link_id
            s.sign_outgoing = sign_outgoing
            s.allow_unsigned_callback = allow_unsigned
            s.timestamp = max(s.timestamp, int((time.time() - 1420070400) * 100_000))

    @property
    def signing_rejects(self) -> int:
        """Frames received that `setup_signing`'s check refused (badly signed, or unsigned when not
        allowed)."""
        return self._parser.signing.reject_count

    def now(self) -> float:
        return self.pacer.now()

    # ---- input
    def pump(self) -> None:
        """Read everything waiting; send our HEARTBEAT once a second (peers are learnt from input)."""
        now = self.pacer.now()
        if now - self._last_heartbeat > 1.0:
            self._last_heartbeat = now
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        received_at = getattr(self.pacer, "received_at", None)
        stamp = received_at() if received_at is not None else now
        parse_datagram, parser, keep = self._decoder.parse_datagram, self._parser, self._keep
        unread = self.unread_msgids
        for data in self.conn.read():
            if (unread and len(data) >= 12 and data[0] == 0xFD
                    and (data[7] | (data[8] << 8) | (data[9] << 16)) in unread
                    and len(data) == 12 + data[1] + (13 if data[2] & 0x01 else 0)):
                continue
            msgs = parse_datagram(parser, data)
            if msgs is None:
                try:
                    msgs = parser.parse_buffer(data) or []
                except Exception:               # a bad signature or a frame pymavlink refuses
                    continue
            for msg in msgs:
                keep(stamp, msg)

    def _keep(self, now: float, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or (self.autopilot_heartbeats_only and mtype == "HEARTBEAT"
                                   and msg.get_srcComponent() != 1):
            return
        self.latest[mtype] = msg
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self._autopilot_heartbeat = msg
        item = (now, msg)
        received = self.received                   # the two stores, unrolled (every message received)
        received.append(item)
        if len(received) > KEEP_MESSAGES:
            del received[:KEEP_MESSAGES // 2]
        store = self._by_type[mtype]
        store.append(item)
        if len(store) > KEEP_MESSAGES:
            del store[:KEEP_MESSAGES // 2]

    def wait(self, predicate: Callable[[], Any], timeout: float, what: str,
             tick: Callable[[], None] | None = None) -> Any:
        """Pump until `predicate()` is truthy (returned), calling `tick()` (e.g. a setpoint stream) each
        round; AssertionError after `timeout` s."""
        t0 = self.pacer.now()
        while True:
            if tick is not None:
                tick()
            self.pump()
            result = predicate()
            if result:
                return result
            if self.pacer.now() - t0 > timeout:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            self.pacer.idle()

    def wait_for_vehicle(self, timeout: float) -> None:
        self.wait(lambda: "HEARTBEAT" in self.latest and "LOCAL_POSITION_NED" in self.latest, timeout,
                  "the vehicle's first HEARTBEAT and LOCAL_POSITION_NED")

    def hold_for(self, seconds: float, tick: Callable[[], None] | None = None) -> float:
        """Pump (and tick) for `seconds`; returns the start time (for `messages_since`)."""
        t0 = self.pacer.now()
        self.wait(lambda: self.pacer.now() - t0 >= seconds, seconds + 30.0, f"{seconds:g} s", tick)
        return t0

    def messages_since(self, t0: float, mtype: str) -> list[Any]:
        return [m for t, m in self._by_type.get(mtype, ()) if t >= t0]

    def texts_since(self, t0: float) -> list[str]:
        return [m.text for m in self.messages_since(t0, "STATUSTEXT")]

    # ---- commands
    def command_ack(self, command: int, *params: float, timeout: float = 10.0,
                    tick: Callable[[], None] | None = None, target: tuple[int, int] = (1, 1),
                    resend_s: float | None = None) -> Any:
        """COMMAND_LONG to `target`, sent again every `resend_s` (default: `command_resend_s`) with its
        confirmation field counted up (as GCSs do: the MAVLink command protocol's retry) until its
        COMMAND_ACK addressed to this client (not one of a gateway's own requests) is returned; `tick` runs
        meanwhile (a setpoint stream)."""
        resend_s = self.command_resend_s if resend_s is None else resend_s
        p = list(params) + [0.0] * (7 - len(params))
        t0 = self.pacer.now()
        last = -math.inf
        confirmation = 0
        me = (self.mav.srcSystem, self.mav.srcComponent)

        def acked() -> Any:
            nonlocal last, confirmation
            if self.pacer.now() - last > resend_s:
                if last != -math.inf:
                    confirmation = min(confirmation + 1, 255)
                last = self.pacer.now()
                self.mav.command_long_send(*target, command, confirmation, *p)
            return next((m for m in self.messages_since(t0, "COMMAND_ACK") if m.command == command
                         and (m.target_system, m.target_component) == me), None)
        return self.wait(acked, timeout, f"COMMAND_ACK for {command}", tick)

    def command_int_ack(self, command: int, frame: int, params: Sequence[float] = (), x: int = 0, y: int = 0,
                        z: float = 0.0, timeout: float = 10.0, tick: Callable[[], None] | None = None,
                        target: tuple[int, int] = (1, 1), resend_s: float | None = None) -> Any:
        """COMMAND_INT to `target` (MAV_FRAME `frame`, param1..4 `params`, x/y as sent: degE7 for global
        frames, z), sent again every `resend_s` (default: `command_resend_s`) until its COMMAND_ACK addressed
        to this client is returned (COMMAND_INT has no confirmation field: the same frame again)."""
        resend_s = self.command_resend_s if resend_s is None else resend_s
        p = list(params) + [0.0] * (4 - len(params))
        t0 = self.pacer.now()
        last = -math.inf
        me = (self.mav.srcSystem, self.mav.srcComponent)

        def acked() -> Any:
            nonlocal last
            if self.pacer.now() - last > resend_s:
                last = self.pacer.now()
                self.mav.command_int_send(*target, frame, command, 0, 0, *p, x, y, z)
            return next((m for m in self.messages_since(t0, "COMMAND_ACK") if m.command == command
                         and (m.target_system, m.target_component) == me), None)
        return self.wait(acked, timeout, f"COMMAND_ACK for {command} (COMMAND_INT)", tick)

    def command(self, command: int, *params: float, timeout: float = 10.0,
                tick: Callable[[], None] | None = None) -> int:
        """`command_ack`'s result."""
        return self.command_ack(command, *params, timeout=timeout, tick=tick).result

    # ---- views
    @property
    def heartbeat(self) -> Any:
        """The autopilot's (component 1) last HEARTBEAT: `mode()` and `armed()` read it, never the one a
        gateway sends as its own component (mode 0); any component's before the autopilot has spoken."""
        return self._autopilot_heartbeat or self.latest["HEARTBEAT"]

    def mode(self) -> int:
        return self.heartbeat.custom_mode

    def armed(self) -> bool:
        return bool(self.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def height(self) -> float:
        return -self.latest["LOCAL_POSITION_NED"].z

    def vz(self) -> float:
        return self.latest["LOCAL_POSITION_NED"].vz

    # ---- params
    def _param_value(self, t0: float, name: str, timeout: float, what: str) -> Any:
        return self.wait(lambda: next((m for m in self.messages_since(t0, "PARAM_VALUE") if m.param_id == name),
                                      None), timeout, what)

    def param(self, name: str, timeout: float = 5.0, target: tuple[int, int] = (1, 1)) -> Any:
        t0 = self.pacer.now()
        self.mav.param_request_read_send(*target, name.encode(), -1)
        return self._param_value(t0, name, timeout, f"PARAM_VALUE {name}")

    def set_param(self, name: str, value: float, ptype: int, timeout: float = 5.0,
                  target: tuple[int, int] = (1, 1)) -> Any:
        """PARAM_SET with the value as a float (ArduPilot's C cast); the PARAM_VALUE answer."""
        t0 = self.pacer.now()
        self.mav.param_set_send(*target, name.encode(), value, ptype)
        return self._param_value(t0, name, timeout, f"PARAM_VALUE {name} after set")

    def set_param_raw(self, name: str, raw4: bytes, ptype: int, timeout: float = 5.0,
                      target: tuple[int, int] = (1, 1)) -> Any:
        """PARAM_SET with the 4 value bytes given exactly (PX4's INT32 params: bytewise)."""
        t0 = self.pacer.now()
        msg = self.mav.param_set_encode(*target, name.encode(), 0.0, ptype)
        offset = messages.field_offset(messages.PARAM_SET, "param_value")
        payload = bytearray(messages.pack(messages.PARAM_SET, {
            "target_system": target[0], "target_component": target[1], "param_id": name.encode(),
            "param_type": ptype}))
        payload[offset:offset + 4] = raw4
        self.send_payload(msg, bytes(payload))
        return self._param_value(t0, name, timeout, f"PARAM_VALUE {name} after set")

    def send_payload(self, msg: Any, payload: bytes) -> None:
        """Send `msg`'s type with a payload made by hand (bytes the encoder would not write)."""
        self.conn.write(msg._pack(self.mav, msg.crc_extra, payload))
        self.mav.seq = (self.mav.seq + 1) % 256

    # ---- setpoints
    def attitude_target(self, thrust: float, q: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
                        type_mask: int = ATTITUDE_MASK, thrust_body_z: float | None = None,
                        rates: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """SET_ATTITUDE_TARGET to (1, 1); with `thrust_body_z` the thrust_body extension is sent too."""
        msg = self.mav.set_attitude_target_encode(0, 1, 1, type_mask, list(q), *rates, thrust)
        if thrust_body_z is None:
            self.mav.send(msg)
            return
        self.send_payload(msg, attitude_target_payload({
            "q": list(q), "body_roll_rate": rates[0], "body_pitch_rate": rates[1], "body_yaw_rate": rates[2],
            "thrust": thrust, "target_system": 1, "target_component": 1, "type_mask": type_mask},
            (0.0, 0.0, thrust_body_z)))

    def position_target(self, x: float, y: float, z: float, vx: float = 0.0, vy: float = 0.0, vz: float = 0.0,
                        type_mask: int = POSITION_MASK, frame: int = 1, afx: float = 0.0, afy: float = 0.0,
                        afz: float = 0.0) -> None:
        """SET_POSITION_TARGET_LOCAL_NED to (1, 1) (NED m, m/s, m/s^2) in MAV_FRAME `frame`."""
        self.mav.set_position_target_local_ned_send(0, 1, 1, frame, type_mask, x, y, z, vx, vy, vz,
                                                    afx, afy, afz, 0.0, 0.0)

    def stream(self, send: Callable[[], None], period_s: float = SETPOINT_PERIOD_S) -> Callable[[], None]:
        """A tick that calls `send()` every `period_s` (one period for all of this client's streams)."""
        def tick() -> None:
            if self.pacer.now() - self._last_setpoint >= period_s:
                self._last_setpoint = self.pacer.now()
                send()
        return tick

    # ---- sticks, modes, missions
    def manual_control(self, z: int, target: int = 1) -> None:
        """MANUAL_CONTROL with throttle axis `z` (0..1000), other axes centred."""
        self.mav.manual_control_send(target, 0, 0, z, 0, 0)

    def rc_override_throttle(self, pwm: int, channel: int = 3) -> None:
        """RC_CHANNELS_OVERRIDE to (1, 1) with `pwm` (us) on `channel`, every other channel 'ignore'."""
        chans = [0xFFFF] * 8 + [0] * 10
        chans[channel - 1] = pwm
        self.mav.rc_channels_override_send(1, 1, *chans)

    def set_mode_message(self, custom_mode: int) -> None:
        """SET_MODE (11) to system 1 with the custom-mode flag."""
        self.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def upload_mission(self, items: Sequence[tuple[int, float, float, float]], timeout: float = 10.0,
                       retry_s: float = MISSION_RETRY_S, tick: Callable[[], None] | None = None) -> int:
        """Upload (command, lat deg, lon deg, relative alt m) items as MISSION_ITEM_INT (frame 6) to (1, 1) as
        a GCS's mission transfer does it (MAVSDK's, QGC's) on a lossy link: MISSION_COUNT sent again every
        `retry_s` until the vehicle asks for an item (or answers MISSION_ACK), and every MISSION_REQUEST_INT
        or MISSION_REQUEST answered with its item, each time it is asked (the vehicle asks again for what
        did not arrive); the MISSION_ACK type. AssertionError after `timeout` s (e.g. the MISSION_ACK lost:
        upload again)."""
        t0 = self.pacer.now()
        self.mav.mission_count_send(1, 1, len(items), 0)
        last_count = t0
        answered: set[int] = set()      # the requests answered (ids of the kept messages)

        def step() -> Any:    # PX4 asks by MISSION_REQUEST_INT, ArduCopter by MISSION_REQUEST: both answered
            nonlocal last_count
            acks = self.messages_since(t0, "MISSION_ACK")
            if acks:
                return acks[0]
            requests = self.messages_since(t0, "MISSION_REQUEST_INT") + self.messages_since(t0, "MISSION_REQUEST")
            for m in requests:
                if id(m) not in answered and m.seq < len(items):
                    answered.add(id(m))
                    cmd, lat, lon, alt = items[m.seq]
                    self.mav.mission_item_int_send(1, 1, m.seq, 6, cmd, 0, 1, 0, 0, 0, 0, int(lat * 1e7),
                                                   int(lon * 1e7), alt, 0)
            if not requests and self.pacer.now() - last_count >= retry_s:
                last_count = self.pacer.now()
                self.mav.mission_count_send(1, 1, len(items), 0)
            return None
        return self.wait(step, timeout, "MISSION_ACK", tick).type


class ArduPilotClient(Client):
    """The client for the ArduCopter flavour: HEARTBEATs only from the autopilot (component 1) are kept,
    `command` returns the whole COMMAND_ACK, and modes are ArduCopter custom modes."""

    autopilot_heartbeats_only = True

    def command(self, command: int, *params: float, timeout: float = 5.0,   # type: ignore[override]
                tick: Callable[[], None] | None = None) -> Any:
        return self.command_ack(command, *params, timeout=timeout, tick=tick)

    def set_mode(self, mode: int) -> int:
        """DO_SET_MODE with an ArduCopter custom mode; the ack result."""
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode).result
