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
carry a notice); `decision` the thrust filter's decision record (counters, flight log, its notices:
`gateway.guards.thrust_report`); `requests` what the gateway should ask of the vehicle because of it
(`Request`: its hold mode, telemetry rates again). The runner reports, records, sends and asks; a guard only
says. A setpoint guard (`SetpointGuard`, `holds_setpoints`) also says what the vehicle now executes on the
vertical channel: `hold` is the setpoint to keep re-judging (None: nothing vertical to hold) and `vertical`
the vertical values sent (normalised thrust, or NED vz m/s and az m/s^2), so the held-setpoint service
(`gateway.guards.held`) re-sends only when the filtered value changes.

What a guard judges is declared on its class (`Guard`): `msgids`, the message ids whose policy row names it;
`commands`, the MAV_CMD names (COMMAND_LONG / COMMAND_INT) whose row names it, which the runner decodes
once and hands to `judge_command`; `vehicle_params`, the vehicle parameters it reads (the vehicle-parameter
reader asks for their union). `gateway.guards.registry` builds the set and a test checks every declaration
against the policy table (`gateway.guards.policy`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, ClassVar, Mapping, Protocol

from gateway.guards.events import GuardEvent
from gateway.mavlink.frames import FrameHeader

if TYPE_CHECKING:
    from gateway.guards.commands import Command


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
        return Inbound(self.header, self.payload, now, True)


@dataclass(frozen=True, slots=True)
class Reply:
    """An answer to the client, sent to every GCS in the name of (sysid, compid): the component the frame was
    addressed to (clients such as MAVSDK accept a COMMAND_ACK only from the command's target)."""

    msgid: int
    payload: bytes
    sysid: int
    compid: int


class DecisionRecord(Protocol):
    """A guard's decision record (the thrust filter's `gateway.guards.attitude.Decision`): made at `t`."""

    @property
    def t(self) -> float:
        ...


class RequestKind(enum.Enum):
    HOLD = "hold"              # ask the vehicle for its hold mode (PX4 AUTO.LOITER, ArduPilot BRAKE)
    RATES = "rates"            # ask the vehicle for these telemetry rates again, once the frame went on


@dataclass(frozen=True, slots=True)
class Request:
    """Something the gateway asks of the vehicle because of a verdict (not sent in monitor-only mode).
    rates_hz: for RATES, message id -> Hz."""

    kind: RequestKind
    rates_hz: Mapping[int, float] = field(default_factory=dict)


HOLD = Request(RequestKind.HOLD)


@dataclass(frozen=True, slots=True)
class Verdict:
    """A guard's decision about one frame; see the module docstring. decision: the thrust filter's decision
    record (`gateway.guards.attitude.Decision`), None for other guards."""

    action: Action
    payload: bytes | None = None
    reason: str = ""
    reply: Reply | None = None
    events: tuple[GuardEvent, ...] = ()
    replacement: tuple[int, bytes] | None = None
    hold: Inbound | None = None
    vertical: tuple[float, ...] = field(default=())
    decision: DecisionRecord | None = None
    requests: tuple[Request, ...] = ()

    def with_(self, decision: DecisionRecord | None = None, requests: tuple[Request, ...] = ()) -> "Verdict":
        """This verdict carrying a decision record and requests as well."""
        return replace(self, decision=decision, requests=self.requests + requests)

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


class Guard:
    """One kind of message (and/or MAV_CMD) toward the vehicle; the declarations are checked against the
    policy table (tests/test_guard_registry.py). name: the guard's name in the policy table (`Rule.guard`);
    msgids: the messages it judges (`judge`); commands: the MAV_CMD names it judges (`judge_command`);
    vehicle_params: the vehicle parameters it reads; holds_setpoints: a `SetpointGuard`."""

    name: ClassVar[str] = ""
    msgids: ClassVar[tuple[int, ...]] = ()
    commands: ClassVar[tuple[str, ...]] = ()
    vehicle_params: ClassVar[tuple[str, ...]] = ()
    holds_setpoints: ClassVar[bool] = False

    def judge(self, frame: Inbound) -> Verdict:
        """Decide about one frame addressed to the vehicle's system (or broadcast)."""
        raise NotImplementedError(f"the {self.name} guard judges no message")

    def judge_command(self, cmd: "Command", frame: Inbound) -> Verdict:
        """Decide about one COMMAND_LONG / COMMAND_INT whose MAV_CMD is one of `commands`."""
        raise NotImplementedError(f"the {self.name} guard judges no command")


class HeldView(Protocol):
    """What a setpoint guard reads of the held setpoint (`gateway.guards.held.HeldSetpoint`)."""

    def latched(self, guard: object) -> Inbound | None:
        """The held setpoint if `guard` holds it, else None."""
        ...


class SetpointGuard(Protocol):
    """A guard whose verdicts say what the vehicle executes on the vertical channel (`Verdict.hold`): the
    held-setpoint service re-judges its setpoint and, once the client went silent, holds its `silent`
    version; `bind` hands it the held setpoint to read back (`latched`)."""

    name: ClassVar[str]
    holds_setpoints: ClassVar[bool]

    def judge(self, frame: Inbound) -> Verdict:
        ...

    def bind(self, held: HeldView) -> None:
        ...

    def silent(self, frame: Inbound, now: float) -> Inbound:
        """The neutral version of `frame` to keep sending once the client went silent."""
        ...
