"""The guard interface: what a guard is handed (`Inbound`), what it answers (`Verdict`), what it is (`Guard`).

A guard judges one kind of message on its way from a GCS to the vehicle. It never touches sockets, the
tlog, the monitor-only or enable switches, or the frame bytes: the runner (`gateway.guards.runner`) does
those once for every guard. A guard decodes the payload it is handed, decides, and returns one `Verdict`:

=========  =====================================================================================
PASS       forward the frame as it arrived
REWRITE    forward the frame with `payload` instead (same message; the runner repacks: CRC, length)
REPLACE    do not forward it; send `replacement` (msgid, payload) to the vehicle as the gateway's own
DENY       do not forward it; count it, log `reason`, and send `reply` to the client if the protocol has
           an answer (COMMAND_ACK, MISSION_ACK)
=========  =====================================================================================

`events` are what the decision reports (counted, logged to the event CSV, announced by STATUSTEXT when they
carry a notice). A setpoint guard (`holds_setpoints`) also says what the vehicle now executes on the vertical
channel: `hold` is the setpoint to keep re-judging (None: nothing vertical to hold) and `vertical` the
vertical values sent (normalised thrust, or NED vz m/s and az m/s^2), so the held-setpoint service
(`gateway.guards.held`) re-sends only when the filtered value changes.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from typing import Protocol

from gateway.guards.events import GuardEvent
from gateway.mavlink.frames import FrameHeader


class Action(enum.Enum):
    PASS = "pass"
    REWRITE = "rewrite"
    REPLACE = "replace"
    DENY = "deny"


@dataclass(frozen=True, slots=True)
class Inbound:
    """One frame from a GCS as a guard sees it. payload: zero-extended to the dialect's full length (longer
    payloads kept whole); now: monotonic s; reemitted: the held-setpoint service is re-judging it."""

    header: FrameHeader
    payload: bytes
    now: float
    reemitted: bool = False

    @property
    def msgid(self) -> int:
        return self.header.msgid

    def again(self, now: float) -> "Inbound":
        """The same frame judged again at `now` by the held-setpoint service."""
        return replace(self, now=now, reemitted=True)


@dataclass(frozen=True, slots=True)
class Reply:
    """An answer to the client, sent to every GCS in the name of (sysid, compid): the component the frame was
    addressed to (clients such as MAVSDK accept a COMMAND_ACK only from the command's target)."""

    msgid: int
    payload: bytes
    sysid: int
    compid: int


@dataclass(frozen=True, slots=True)
class Verdict:
    """A guard's decision about one frame; see the module docstring."""

    action: Action
    payload: bytes | None = None
    reason: str = ""
    reply: Reply | None = None
    events: tuple[GuardEvent, ...] = ()
    replacement: tuple[int, bytes] | None = None
    hold: Inbound | None = None
    vertical: tuple[float, ...] = field(default=())

    @staticmethod
    def pass_(*events: GuardEvent, hold: Inbound | None = None, vertical: tuple[float, ...] = ()) -> "Verdict":
        return Verdict(Action.PASS, events=events, hold=hold, vertical=vertical)

    @staticmethod
    def rewrite(payload: bytes, *events: GuardEvent, hold: Inbound | None = None,
                vertical: tuple[float, ...] = ()) -> "Verdict":
        return Verdict(Action.REWRITE, payload=payload, events=events, hold=hold, vertical=vertical)

    @staticmethod
    def deny(reason: str, *events: GuardEvent, reply: Reply | None = None) -> "Verdict":
        return Verdict(Action.DENY, reason=reason, reply=reply, events=events)

    @staticmethod
    def replace_with(msgid: int, payload: bytes, reason: str, *events: GuardEvent) -> "Verdict":
        return Verdict(Action.REPLACE, reason=reason, events=events, replacement=(msgid, payload))

    @property
    def forwards(self) -> bool:
        """The client's frame (maybe rewritten) goes on to the vehicle."""
        return self.action in (Action.PASS, Action.REWRITE)

    def sent_payload(self, original: bytes) -> bytes:
        """The payload the vehicle gets for the client's message (`original` unless rewritten)."""
        return self.payload if self.action is Action.REWRITE and self.payload is not None else original


class Guard(Protocol):
    """One kind of message toward the vehicle. `name` is the guard's name in the policy table
    (`gateway.guards.policy.GUARD_NAMES`); `msgids` the messages it judges; `holds_setpoints`: its verdicts
    say what the vehicle executes on the vertical channel (`Verdict.hold`)."""

    name: str
    msgids: tuple[int, ...]
    holds_setpoints: bool

    def judge(self, frame: Inbound) -> Verdict:
        """Decide about one frame addressed to the vehicle's system (or broadcast)."""
        ...
