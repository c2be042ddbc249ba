"""The gateway's own MAVLink component: identity, HEARTBEAT, STATUSTEXT, commands to the vehicle.

Identity: the vehicle's system id (once its HEARTBEAT was seen; 1 before) and MAV_COMP_ID_ONBOARD_COMPUTER
(191), MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID: to a GCS it is a companion computer of the
vehicle. Frames it makes carry its own sequence counter. Payloads are packed with the dialect's layouts
(`gateway.mavlink.messages.layout`, MAVLink wire order); frames are built by
`gateway.mavlink.frames.build_frame` (MAVLink 2).

Also here: `IntervalRequester`, which asks the vehicle for the telemetry rates the gateway needs with
MAV_CMD_SET_MESSAGE_INTERVAL (one request in flight at a time, since COMMAND_ACK does not say which
message it answers); `ParamReader`, which reads named parameters of the vehicle (PARAM_REQUEST_READ,
answered by PARAM_VALUE); the MAVLink-FTP NAK the component answers FTP requests with (it has no files:
MAVProxy then falls back to the PARAM protocol at once instead of waiting ~9 s). (The PX4/ArduPilot hold
mode the `hold` fallback asks for: `gateway.vehicle.model.hold_mode_params`.)

STATUSTEXT severities (what a GCS shows as an alarm must be one): CRITICAL (and above) is for a
safety-relevant change of state (the filter disabled, the ceiling cannot be held, the thrust field read
differently than configured) and goes out at that severity once per kind, then at most once every
CRITICAL_REPEAT_S: repeats in between are sent as WARNING. WARNING: a command refused or replaced;
NOTICE: a command changed (clamped, limited) or a mode switched; INFO: values read or applied. Every
STATUSTEXT sent is also logged, at the matching priority, to the operator's logger (`gateway.journal`), and
the last RECENT_TEXTS are kept in `Component.recent` for the status file and page.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Callable, Mapping, NamedTuple

from gateway import journal
from gateway.mavlink import frames, ftp, messages

MAV_COMP_ID_ONBOARD_COMPUTER = messages.MAV_COMP_ID_ONBOARD_COMPUTER
MAV_TYPE_ONBOARD_CONTROLLER = messages.MAV_TYPE_ONBOARD_CONTROLLER
MAV_AUTOPILOT_INVALID = messages.MAV_AUTOPILOT_INVALID
MAV_STATE_ACTIVE = messages.MAV_STATE_ACTIVE

MSG_HEARTBEAT = messages.HEARTBEAT
MSG_PARAM_REQUEST_READ = messages.PARAM_REQUEST_READ
MSG_PARAM_VALUE = messages.PARAM_VALUE
MSG_COMMAND_LONG = messages.COMMAND_LONG
MSG_COMMAND_ACK = messages.COMMAND_ACK
MSG_STATUSTEXT = messages.STATUSTEXT
MSG_FILE_TRANSFER_PROTOCOL = messages.FILE_TRANSFER_PROTOCOL

MAV_PARAM_TYPE_REAL32 = messages.MAV_PARAM_TYPE_REAL32

MAV_CMD_DO_SET_MODE = messages.COMMAND_NUMBERS["DO_SET_MODE"]
MAV_CMD_SET_MESSAGE_INTERVAL = messages.COMMAND_NUMBERS["SET_MESSAGE_INTERVAL"]
MAV_RESULT_ACCEPTED = messages.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED = messages.MAV_RESULT_DENIED
MAV_RESULT_IN_PROGRESS = messages.MAV_RESULT_IN_PROGRESS
MAV_RESULT_UNSUPPORTED = messages.MAV_RESULT_UNSUPPORTED

SEVERITY_CRITICAL = messages.SEVERITY_CRITICAL
SEVERITY_WARNING = messages.SEVERITY_WARNING
SEVERITY_NOTICE = messages.SEVERITY_NOTICE
SEVERITY_INFO = messages.SEVERITY_INFO

STATUSTEXT_PREFIX = "altguard: "
STATUSTEXT_LEN = messages.field_struct(messages.STATUSTEXT, "text").size
CRITICAL_REPEAT_S = 60.0     # a CRITICAL STATUSTEXT of one kind at most this often; WARNING in between
RECENT_TEXTS = 20            # STATUSTEXTs kept in Component.recent
SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
log = logging.getLogger(f"{journal.OPERATOR}.statustext")

_HEARTBEAT = messages.layout(MSG_HEARTBEAT)       # custom_mode, type, autopilot, base_mode, system_status, version
_STATUSTEXT = messages.layout(MSG_STATUSTEXT)     # severity, text, id, chunk_seq
_COMMAND_LONG = messages.layout(MSG_COMMAND_LONG)  # param1..7, command, target_system, target_component, confirmation
_COMMAND_ACK = messages.layout(MSG_COMMAND_ACK)   # command, result, progress, result_param2, target sys/comp
_PARAM_REQUEST_READ = messages.layout(MSG_PARAM_REQUEST_READ)  # param_index, target sys/comp, param_id
_PARAM_VALUE = messages.layout(MSG_PARAM_VALUE)   # param_value, param_count, param_index, param_id, param_type


class SentText(NamedTuple):
    """A STATUSTEXT the component sent: when (Unix s), MAV_SEVERITY as sent, the text without the prefix."""

    t_unix: float
    severity: int
    text: str


class Component:
    """Makes the gateway's own frames. `send_gcs(frame)` goes to every GCS, `send_vehicle(frame)` to the vehicle.

    statustext_min_interval: s, at most one STATUSTEXT text per `key` per interval (others are counted as
    suppressed). clock: monotonic seconds, for the CRITICAL repeat limit when a caller gives no `now`.
    """

    def __init__(self, send_gcs: Callable[[bytes], None], send_vehicle: Callable[[bytes], None],
                 statustext_min_interval: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.send_gcs = send_gcs
        self.send_vehicle = send_vehicle
        self.statustext_min_interval = statustext_min_interval
        self.sysid: int | None = None
        self.compid = MAV_COMP_ID_ONBOARD_COMPUTER
        self._seq = 0
        self._last_text: dict[str, float] = {}
        self._text_id = 0                      # id of the last chunked STATUSTEXT (1..65535, then 1 again)
        self.clock = clock
        self._last_critical: dict[str, float] = {}    # kind (key, else text) -> when last sent as CRITICAL
        self.criticals_demoted = 0
        self.statustexts_sent = 0
        self.statustexts_suppressed = 0
        self.recent: deque[SentText] = deque(maxlen=RECENT_TEXTS)

    def frame(self, msgid: int, payload: bytes) -> bytes:
        """A MAVLink 2 frame from this component with the next sequence number."""
        f = frames.build_frame(msgid, payload, self.sysid or 1, self.compid, self._seq)
        self._seq = (self._seq + 1) & 0xFF
        return f

    def heartbeat(self) -> None:
        """Send a HEARTBEAT to the GCSs and the vehicle (call at 1 Hz); nothing before the vehicle is known."""
        if self.sysid is None:
            return
        f = self.frame(MSG_HEARTBEAT, _HEARTBEAT.pack(0, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                                                       0, MAV_STATE_ACTIVE, 3))
        self.send_gcs(f)
        self.send_vehicle(f)

    def to_gcs(self, msgid: int, payload: bytes) -> None:
        """Send a message of this component to every GCS."""
        self.send_gcs(self.frame(msgid, payload))

    def statustext(self, text: str, severity: int = SEVERITY_WARNING, key: str | None = None,
                   now: float | None = None, log_it: bool = True) -> bool:
        """Send `altguard: text` to the GCSs, unless one with the same `key` went out less than
        `statustext_min_interval` ago (`now`, s, monotonic; None disables the limit). Return True if sent.

        Up to 50 characters: one STATUSTEXT with id 0. Longer: 50-character chunks (see
        `statustext_chunks`) sharing one non-zero id, chunk_seq 0, 1, ..., which MAVProxy, QGC and MAVSDK
        join again. CRITICAL or more severe: see the module docstring (WARNING when the same kind, `key`
        or else the text, went out as CRITICAL less than CRITICAL_REPEAT_S ago). Every text sent is logged
        at its severity (the journal), unless `log_it` is False: a caller that logs it itself."""
        if key is not None and now is not None:
            last = self._last_text.get(key)
            if last is not None and now - last < self.statustext_min_interval:
                self.statustexts_suppressed += 1
                return False
            self._last_text[key] = now
        if severity <= SEVERITY_CRITICAL:
            severity = self._critical_severity(key or text, self.clock() if now is None else now, severity)
        chunks = statustext_chunks((STATUSTEXT_PREFIX + text).encode("ascii", "replace"))
        text_id = 0 if len(chunks) == 1 else self._next_text_id()
        for seq, chunk in enumerate(chunks):
            self.to_gcs(MSG_STATUSTEXT, _STATUSTEXT.pack(severity, chunk, text_id, seq))
        self.statustexts_sent += 1
        self.recent.append(SentText(time.time(), severity, text))
        if log_it:
            log.log(journal.level_of(severity), "%s: %s", severity_name(severity), text)
        return True

    def _critical_severity(self, kind: str, now: float, severity: int) -> int:
        """`severity` (CRITICAL or above) for `kind` once per CRITICAL_REPEAT_S (s, monotonic `now`), WARNING
        in between."""
        last = self._last_critical.get(kind)
        if last is not None and now - last < CRITICAL_REPEAT_S:
            self.criticals_demoted += 1
            return SEVERITY_WARNING
        self._last_critical[kind] = now
        return severity

    def _next_text_id(self) -> int:
        self._text_id = self._text_id % 0xFFFF + 1
        return self._text_id

    def command_long(self, target_system: int, target_component: int, command: int,
                     params: tuple[float, ...] = ()) -> None:
        """Send a COMMAND_LONG to the vehicle (params padded with zeros to seven)."""
        p = tuple(params) + (0.0,) * (7 - len(params))
        self.send_vehicle(self.frame(MSG_COMMAND_LONG,
                                     _COMMAND_LONG.pack(*p, command, target_system, target_component, 0)))


    def command_ack(self, command: int, result: int, requester: tuple[int, int]) -> None:
        """Answer a command addressed to this component: COMMAND_ACK (MAV_RESULT `result`) to the GCSs,
        addressed to `requester` (the (sysid, compid) that sent the command)."""
        self.to_gcs(MSG_COMMAND_ACK, _COMMAND_ACK.pack(command, result, 0, 0, *requester))

    def param_request_read(self, target_system: int, target_component: int, name: str) -> None:
        """Ask the vehicle for one parameter by name (PARAM_REQUEST_READ, index -1)."""
        self.send_vehicle(self.frame(MSG_PARAM_REQUEST_READ, _PARAM_REQUEST_READ.pack(
            -1, target_system, target_component, name.encode("ascii"))))

    def ftp_nak(self, payload: bytes, requester: tuple[int, int]) -> bool:
        """Answer a FILE_TRANSFER_PROTOCOL request (zero-extended payload) addressed to this component with a
        NAK (error: unknown command) to the GCSs. `requester`: (sysid, compid) of the sender. Return
        False (nothing sent) if the request is not for this component or is itself a reply."""
        tsys, tcomp, seq, session, opcode = ftp.request(payload)
        if tcomp != self.compid or tsys not in (0, self.sysid or 1):
            return False
        if opcode in (ftp.OP_ACK, ftp.OP_NAK):   # a reply, never answered
            return False
        self.to_gcs(MSG_FILE_TRANSFER_PROTOCOL, ftp.nak(requester, seq, session, opcode, ftp.ERR_UNKNOWN_COMMAND))
        return True


def severity_name(severity: int) -> str:
    """MAV_SEVERITY's name (`NOTICE`), or the number when out of range."""
    return SEVERITY_NAMES[severity] if 0 <= severity < len(SEVERITY_NAMES) else str(severity)


def statustext_chunks(raw: bytes, size: int = STATUSTEXT_LEN) -> list[bytes]:
    """`raw` as STATUSTEXT text fields (at most `size` bytes each) that join back to `raw`.

    One field if it fits (exactly `size` bytes too: sent with id 0 it needs no NUL). Longer: chunks of
    exactly `size` bytes, then the rest, an empty chunk when nothing is left: receivers (MAVProxy, QGC,
    MAVSDK) take a chunk holding a NUL, i.e. shorter than `size`, for the last one. So no chunk but the
    last can end early at a word boundary: reassembled, the text reads whole; a receiver that does not
    reassemble shows the first chunk as the old 50-character cut.
    """
    if len(raw) <= size:
        return [raw]
    return [raw[i:i + size] for i in range(0, len(raw) + 1, size)]


def decode_param_value(payload: bytes) -> tuple[str, float, int]:
    """(param_id, value, param_type) of a zero-extended PARAM_VALUE payload (value as the float sent)."""
    value, _count, _index, raw, ptype = _PARAM_VALUE.unpack_from(payload)
    return raw.split(b"\0", 1)[0].decode("ascii", "replace"), value, ptype


def decode_command_ack(payload: bytes) -> tuple[int, int, int, int]:
    """(command, result, target_system, target_component) of a zero-extended COMMAND_ACK payload."""
    command, result, _progress, _param2, tsys, tcomp = _COMMAND_ACK.unpack_from(payload)
    return command, result, tsys, tcomp


class IntervalRequester:
    """Asks the vehicle for message rates with MAV_CMD_SET_MESSAGE_INTERVAL, one request at a time.

    Each request is retried every `retry_s` up to `attempts` times until a COMMAND_ACK for 511 addressed
    to this component arrives (accepted or not). `results` maps msgid -> MAV_RESULT (None: no answer).
    """

    def __init__(self, component: Component, retry_s: float = 0.5, attempts: int = 4) -> None:
        self.component = component
        self.retry_s = retry_s
        self.attempts = attempts
        self._queue: list[tuple[int, float]] = []
        self._target: tuple[int, int] = (1, 1)
        self._sent_t = -1e9
        self._tries = 0
        self.results: dict[int, int | None] = {}

    def start(self, target_system: int, target_component: int, rates_hz: Mapping[int, float]) -> None:
        """(Re)start requesting `rates_hz` (msgid -> Hz; 0 Hz asks the vehicle to stop the message)."""
        self._target = (target_system, target_component)
        self._queue = list(rates_hz.items())
        self._tries = 0
        self._sent_t = -1e9
        self.results = {}

    def request(self, rates_hz: Mapping[int, float]) -> None:
        """Ask for `rates_hz` (msgid -> Hz) again, after what is queued, from the target of the last `start`:
        the request in flight stays (the vehicle may have applied it before whatever made these due),
        queued requests for the same messages give way to the new ones."""
        if not self._queue:
            self._tries = 0
            self._sent_t = -1e9
        rest = [(m, hz) for m, hz in self._queue[1:] if m not in rates_hz]
        self._queue = self._queue[:1] + rest + list(rates_hz.items())

    @property
    def done(self) -> bool:
        return not self._queue

    def tick(self, now: float) -> None:
        """Send or retry the current request (call every ~0.1 s)."""
        if not self._queue or now - self._sent_t < self.retry_s:
            return
        msgid, rate = self._queue[0]
        if self._tries >= self.attempts:
            self.results[msgid] = None
            self._advance()
            if not self._queue:
                return
            msgid, rate = self._queue[0]
        interval_us = 1e6 / rate if rate > 0 else -1.0
        self.component.command_long(*self._target, MAV_CMD_SET_MESSAGE_INTERVAL, (float(msgid), interval_us))
        self._sent_t = now
        self._tries += 1

    def on_ack(self, command: int, result: int, target_system: int, target_component: int, now: float) -> None:
        """Feed every COMMAND_ACK from the vehicle."""
        if (command != MAV_CMD_SET_MESSAGE_INTERVAL or not self._queue or result == MAV_RESULT_IN_PROGRESS
                or target_component != self.component.compid):
            return
        self.results[self._queue[0][0]] = result
        self._advance()
        self._sent_t = -1e9
        self.tick(now)

    def _advance(self) -> None:
        self._queue.pop(0)
        self._tries = 0



class ParamReader:
    """Reads named parameters of the vehicle: every pending name is requested (PARAM_REQUEST_READ) every
    `retry_s`, up to `attempts` times, until a PARAM_VALUE of that name arrives from the vehicle (any
    PARAM_VALUE counts, also one answering a GCS). `values` maps name -> the float received (REAL32 as
    is; the names read here are all REAL32 on PX4 and ArduPilot)."""

    def __init__(self, component: Component, retry_s: float = 1.0, attempts: int = 5) -> None:
        self.component = component
        self.retry_s = retry_s
        self.attempts = attempts
        self._target: tuple[int, int] = (1, 1)
        self._pending: dict[str, int] = {}        # name -> requests sent
        self._sent_t = -1e9
        self.values: dict[str, float] = {}

    def start(self, target_system: int, target_component: int, names: tuple[str, ...] | list[str]) -> None:
        """(Re)start reading `names` from (target_system, target_component)."""
        self._target = (target_system, target_component)
        self._pending = {n: 0 for n in names}
        self._sent_t = -1e9

    @property
    def pending(self) -> list[str]:
        return list(self._pending)

    def tick(self, now: float) -> None:
        """Send or retry the pending requests (call every ~0.1 s); give up on a name after `attempts`."""
        if not self._pending or now - self._sent_t < self.retry_s:
            return
        self._sent_t = now
        for name, tries in list(self._pending.items()):
            if tries >= self.attempts:
                del self._pending[name]
                continue
            self.component.param_request_read(*self._target, name)
            self._pending[name] = tries + 1

    def on_value(self, name: str, value: float) -> None:
        """Feed every PARAM_VALUE from the vehicle's autopilot."""
        self._pending.pop(name, None)
        self.values[name] = value
