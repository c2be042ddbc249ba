"""The guard runner: every GCS frame toward the vehicle, classified by the policy table and judged once.

For each message id of the dialect the policy table (`gateway.guards.policy`) says `pass`, `guard`,
`deny` or `deny_armed`; the runner installs one router hook per id that is not `pass` (a `pass` id costs
the router nothing), and one for ids the dialect does not know (`unknown_messages: drop | pass`). Every
hooked frame goes down one ladder, the same for every guard (mavlink-router's `accept_msg` shape):

1. addressed to another system (target_system neither 0 nor the vehicle's)? forward: not ours to judge.
   Any component of the vehicle's system is judged, not only the autopilot; before the vehicle is known,
   every frame is judged.
2. filter disabled (`safety.enabled: false`, AG_ENABLE 0)? forward.
3. `deny` / `deny_armed` (while armed, or always with `actuators: deny`) row? deny, unless the frame is
   from a trusted source configured for that message (`gateway.guards.trusted`): forwarded and counted.
   `guard` row? the vehicle's state and model are brought up to date (`before_judging`: the explicit update
   step, `VehicleState.update`), then the guard that declares the message judges it: `judge(Inbound) ->
   Verdict`. COMMAND_LONG / COMMAND_INT are decoded once (`gateway.guards.commands.decode_command`) and
   their MAV_CMD's row decides the same way: `pass`, `deny` (COMMAND_ACK DENIED), or the guard that
   declares the command (`Guard.commands`): `judge_command(Command, Inbound) -> Verdict`.
4. report the verdict: its decision record (`on_decision`: the thrust filter's counters, flight log and
   notices), its events (count, event CSV, STATUSTEXT), its requests (`ask`: the vehicle's hold mode, its
   telemetry rates again); count the verdict.
5. monitor-only? forward the frame as it arrived.
6. apply: PASS forwards, REWRITE repacks the payload (CRC and length: `frames.repack`), REPLACE sends the
   replacement as the gateway's own, DENY sends the verdict's reply (COMMAND_ACK / MISSION_ACK) in the
   name of the component addressed; frames not forwarded still go in the tlog (`record_consumed`).
7. a setpoint guard's verdict updates the one held setpoint (`gateway.guards.held`). While the flight guard
   holds the vertical channel (`channel_taken`, gateway.guards.flight_guard) a setpoint guard's frame is
   dropped instead, with a STATUSTEXT.

A guard that raises drops the frame (the router counts it as a guard error): what cannot be judged is not
forwarded. Toward a vehicle that signs its frames (`gateway.mavlink.signing.VehicleSigning`), rewritten frames
are signed with the vehicle key; without a key the vehicle accepts, every frame the gateway would change
(REWRITE, REPLACE) or would have to keep re-judging (a setpoint guard's PASS) is dropped instead, with a
STATUSTEXT saying a key is needed: never the original in its place. A frame the policy denies gets a STATUSTEXT naming the message and the policy's reason.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from gateway.guards import policy, registry
from gateway.guards.base import HOLD, Action, Guard, Inbound, Reply, Request, SetpointGuard, Verdict
from gateway.guards.commands import decode_command, deny_command
from gateway.guards.events import EventSink, GuardEvent
from gateway.guards.held import HeldSetpoint
from gateway.guards.trusted import TrustedSources
from gateway.mavlink import frames
from gateway.mavlink.frames import MESSAGES, FrameHeader
from gateway.mavlink.signing import VehicleSigning
from gateway.mavlink.router import Router
from gateway.vehicle.state import VehicleState

_ACTION_KEYS = {action: action.value for action in Action}    # `verdicts` keys (Enum.value is a slow property)


@dataclass(frozen=True, slots=True)
class RunnerSettings:
    """What the runner reads from the configuration, live. enabled: `safety.enabled`; monitor_only;
    unknown_messages: "drop" | "pass"; actuators: "deny_while_armed" | "deny"."""

    enabled: bool
    monitor_only: bool
    unknown_messages: str
    actuators: str


class ReplyIdentity:
    """Frames sent in the name of another component (a COMMAND_ACK or MISSION_ACK answering for the vehicle
    component a command was addressed to), with a sequence counter of their own."""

    def __init__(self) -> None:
        self._seq = 0

    def frame(self, reply: Reply) -> bytes:
        f = frames.build_frame(reply.msgid, reply.payload, reply.sysid, reply.compid, self._seq)
        self._seq = (self._seq + 1) & 0xFF
        return f


class GuardRunner:
    """Installs the policy table on `router` and runs the ladder of the module docstring.

    settings(): the live `RunnerSettings`; send_gcs(frame): to every GCS; send_own(msgid, payload): to the
    vehicle as the gateway's component; record_consumed(frame): a GCS frame not forwarded, for the tlog;
    clock(): monotonic s; ask(request, now): what a verdict asks of the vehicle (`Request`: its hold mode,
    also the held setpoint's once the client went silent; telemetry rates); on_decision(decision): a
    verdict's decision record; before_judging(): the explicit update step of the vehicle's state and model
    (default `state.update`); vehicle_signing: signs rewritten frames, says when they cannot be (None: the
    vehicle is not known to sign and there is no key); trusted: the trusted local sources (None: none).
    """

    def __init__(self, router: Router, state: VehicleState, reporter: EventSink,
                 settings: Callable[[], RunnerSettings], send_gcs: Callable[[bytes], None],
                 send_own: Callable[[int, bytes], None], record_consumed: Callable[[bytes], None],
                 command_timeout: Callable[[], float], clock: Callable[[], float],
                 ask: Callable[[Request, float], None] = lambda request, now: None,
                 on_decision: Callable[[Any], None] = lambda decision: None,
                 before_judging: Callable[[], object] | None = None,
                 vehicle_signing: VehicleSigning | None = None, trusted: TrustedSources | None = None) -> None:
        self.router = router
        self.state = state
        self.reporter = reporter
        self.settings = settings
        self.send_gcs = send_gcs
        self.send_own = send_own
        self.record_consumed = record_consumed
        self.clock = clock
        self.ask = ask
        self.on_decision = on_decision
        self.before_judging: Callable[[], object] = before_judging if before_judging is not None else state.update
        self.vehicle_signing = vehicle_signing if vehicle_signing is not None else VehicleSigning(None)
        self.replies = ReplyIdentity()
        self.trusted = trusted if trusted is not None else TrustedSources(())
        self.held = HeldSetpoint(state, send_own, self._report, command_timeout, self._holding,
                                 lambda now: self.ask(HOLD, now))
        self.verdicts: Counter[str] = Counter()       # "<action>" -> count
        self.denied: Counter[str] = Counter()         # message (or command) name -> frames denied
        self.unknown_dropped = 0
        self._by_msgid: dict[int, Guard] = {}
        self._by_command: dict[int, Guard] = {}
        self._setpoint_guards: dict[str, SetpointGuard] = {}
        self.channel_taken: Callable[[], str] = lambda: ""   # why setpoints are dropped (the flight guard's)

    # ------------------------------------------------------------------ installation

    def install(self, guards: Iterable[Guard], setpoint_guards: Iterable[SetpointGuard] = ()) -> None:
        """Hook every message id the policy does not pass. Each guard's declarations must agree with the
        policy table (`gateway.guards.registry.check`; ValueError otherwise); a `guard` row whose guard is not
        among `guards` is denied (fail closed); `own` rows are left to the gateway's own component, which
        answers what is addressed to it. `setpoint_guards` are given the held setpoint (what the vehicle
        executes). The app installs `gateway.guards.registry.build_guards`'s set."""
        guards, setpoint_guards = tuple(guards), tuple(setpoint_guards)
        problems = registry.check(guards)
        holding = {g.name for g in guards if g.holds_setpoints}
        if holding != {sg.name for sg in setpoint_guards}:
            problems.append(f"setpoint guards {sorted(holding)} are not the ones given the held setpoint")
        if problems:
            raise ValueError("guards disagree with the policy table: " + "; ".join(problems))
        for g in guards:
            for msgid in g.msgids:
                self._by_msgid[msgid] = g
            for name in g.commands:
                self._by_command[policy.DIALECT_COMMANDS[name]] = g
        for sg in setpoint_guards:
            sg.bind(self.held)
            self._setpoint_guards[sg.name] = sg
        for msgid, info in MESSAGES.items():
            rule = policy.message_rule(msgid)
            if rule is None or rule.policy is policy.Policy.PASS:
                continue
            if rule.policy is policy.Policy.GUARD:
                if rule.guard == policy.OWN:
                    continue                              # the own component answers these (gateway.app)
                if msgid in policy.COMMAND_MSGIDS:
                    self.router.add_guard(msgid, self._command_hook())
                    continue
                guard = self._by_msgid.get(msgid)
                if guard is None:                         # fail closed: a guarded message without its guard
                    missing = policy.Rule(policy.Policy.DENY, f"{rule.guard} guard not installed")
                    self.router.add_guard(msgid, self._deny_hook(info.name, missing))
                else:
                    self.router.add_guard(msgid, self._guard_hook(guard))
            else:
                self.router.add_guard(msgid, self._deny_hook(info.name, rule, msgid in self.trusted.by_msgid))
        self.router.set_unknown_guard(self._unknown_hook)

    # ------------------------------------------------------------------ the ladder

    def _addressed_to_vehicle(self, header: FrameHeader, frame: bytes) -> bool:
        target = frames.target_system(header, frame)
        sysid = self.state.sysid
        return target is None or target == 0 or sysid is None or target == sysid

    def _judging_hook(self, judge: Callable[[Inbound], tuple[Guard | None, Verdict]]
                      ) -> Callable[[object, FrameHeader, bytes], bytes | None]:
        """Steps 1-7 of the ladder for a `guard` row; `judge(inbound)` -> (the guard that judged, its verdict)."""
        def hook(link: object, header: FrameHeader, frame: bytes) -> bytes | None:
            if not self._addressed_to_vehicle(header, frame):
                return frame
            s = self.settings()
            if not s.enabled:
                self.held.clear()
                return frame
            self.before_judging()
            inbound = Inbound(header, frames.full_payload(frame, header), self.clock())
            guard, verdict = judge(inbound)
            return self._apply(guard, verdict, inbound, frame, s)
        return hook

    def _guard_hook(self, guard: Guard) -> Callable[[object, FrameHeader, bytes], bytes | None]:
        return self._judging_hook(lambda inbound: (guard, guard.judge(inbound)))

    def _command_hook(self) -> Callable[[object, FrameHeader, bytes], bytes | None]:
        """COMMAND_LONG / COMMAND_INT: decoded once, judged by the MAV_CMD's row (see the module docstring)."""
        return self._judging_hook(self._judge_command)

    def _judge_command(self, inbound: Inbound) -> tuple[Guard | None, Verdict]:
        header = inbound.header
        cmd = decode_command(header.msgid, inbound.payload, (header.sysid, header.compid))
        rule = policy.command_rule(cmd.command)
        if rule.policy is policy.Policy.GUARD:
            guard = self._by_command.get(cmd.command)
            if guard is None:
                return None, deny_command(cmd, inbound.now, "command", math.nan, f"{rule.guard} guard not installed",
                                          self.state)
            return guard, guard.judge_command(cmd, inbound)
        if rule.policy is not policy.Policy.PASS and self.denies(rule):
            return None, deny_command(cmd, inbound.now, "command", math.nan, rule.why, self.state)
        return None, Verdict.pass_()

    def _deny_hook(self, name: str, rule: policy.Rule,
                   trustable: bool = False) -> Callable[[object, FrameHeader, bytes], bytes | None]:
        def hook(link: object, header: FrameHeader, frame: bytes) -> bytes | None:
            if not self._addressed_to_vehicle(header, frame):
                return frame
            if trustable and self._trusted(link, header):
                return frame
            s = self.settings()
            if not s.enabled or not self.denies(rule, s):
                return frame
            now = self.clock()
            verdict = Verdict.deny(rule.why, GuardEvent(now, name, "message", "deny", math.nan, math.nan, rule.why,
                                                        f"{name} denied: {rule.why}"))
            return self._apply(None, verdict, Inbound(header, b"", now), frame, s)
        return hook

    def _trusted(self, link: object, header: FrameHeader) -> bool:
        peer = getattr(link, "current_peer", None)
        return self.trusted.admits(header.msgid, getattr(link, "name", ""), getattr(peer, "address", None),
                                   header.sysid, header.compid)

    def _unknown_hook(self, link: object, header: FrameHeader, frame: bytes) -> bytes | None:
        s = self.settings()
        if s.unknown_messages == "pass" or not s.enabled:
            return frame
        self.unknown_dropped += 1
        self.record_consumed(frame)
        self.reporter.report(GuardEvent(self.clock(), f"msgid {header.msgid}", "message", "drop", math.nan,
                                        math.nan, "unknown message id", "unknown message id dropped"))
        return None

    def denies(self, rule: policy.Rule, s: RunnerSettings | None = None) -> bool:
        """A `deny` row always; a `deny_armed` row while the vehicle is armed (or not known to be disarmed),
        or always with `actuators: deny`."""
        if rule.policy is policy.Policy.DENY:
            return True
        if rule.policy is policy.Policy.DENY_ARMED:
            s = s or self.settings()
            return s.actuators == "deny" or self.state.heartbeat is None or self.state.armed
        return False

    def _apply(self, guard: Guard | None, verdict: Verdict, inbound: Inbound, frame: bytes,
               s: RunnerSettings) -> bytes | None:
        setpoint = self._setpoint_guards.get(guard.name) if guard is not None else None
        taken = self.channel_taken() if setpoint is not None and verdict.action is not Action.DENY else ""
        if taken:                                         # the flight guard holds the vertical channel
            info = MESSAGES.get(inbound.msgid)
            verdict = Verdict.deny(taken, GuardEvent(inbound.now, info.name if info else "setpoint", "setpoint",
                                                     "drop", math.nan, math.nan, taken, f"dropped: {taken}"))
        self._report(verdict)
        if verdict.action is Action.DENY:
            self.denied[self._source(verdict)] += 1
        if s.monitor_only:
            return frame
        if not self.vehicle_signing.can_rewrite() and (
                verdict.action in (Action.REWRITE, Action.REPLACE)
                or (verdict.action is Action.PASS and setpoint is not None)):
            return self._refuse_unsignable(frame, inbound)
        if verdict.action is Action.PASS:
            out: bytes | None = frame
        elif verdict.action is Action.REWRITE:
            self.record_consumed(frame)                   # the client's command too, so a replay shows both
            out = self.vehicle_signing.sign(frames.repack(frame, inbound.header, verdict.payload or b""))
        else:
            self.record_consumed(frame)
            if verdict.replacement is not None:
                self.send_own(*verdict.replacement)
            if verdict.reply is not None:
                reply = self.replies.frame(verdict.reply)
                self.send_gcs(reply)
                self.record_consumed(reply)
            out = None
        if setpoint is not None and verdict.action is not Action.DENY:
            self.held.hold(setpoint, verdict, inbound.now)
        return out

    def _refuse_unsignable(self, frame: bytes, inbound: Inbound) -> None:
        """Drop a frame the vehicle would refuse changed (it signs; no key it accepts): fail closed."""
        vs = self.vehicle_signing
        vs.refused += 1
        self.record_consumed(frame)
        info = MESSAGES.get(inbound.msgid)
        name = info.name if info is not None else f"msgid {inbound.msgid}"
        reason = vs.reason()
        self.reporter.report(GuardEvent(inbound.now, name, "signature", "drop", math.nan, math.nan, reason,
                                        f"{name} dropped: {reason}"))
        return None

    def _report(self, verdict: Verdict) -> None:
        """Count the verdict; report its decision record and events; ask what it asks (at its time)."""
        self.verdicts[_ACTION_KEYS[verdict.action]] += 1
        decision = verdict.decision
        if decision is not None:
            self.on_decision(decision)
        if verdict.events:
            for e in verdict.events:
                self.reporter.report(e)
        if verdict.requests:
            for request in verdict.requests:
                self.ask(request, decision.t if decision is not None else self.clock())

    @staticmethod
    def _source(verdict: Verdict) -> str:
        return verdict.events[0].source.split(" ")[0] if verdict.events else "?"

    def _holding(self) -> bool:
        s = self.settings()
        return s.enabled and not s.monitor_only

    def tick(self, now: float) -> None:
        """Re-judge the held setpoint (call at `filter_rate_hz`)."""
        if self.held.kind:
            self.before_judging()
        self.held.tick(now)

    def hand_over(self, now: float) -> bool:
        """The gateway is stopping: the held setpoint's last, neutral, judged version (`HeldSetpoint.hand_over`);
        True when the vehicle, under external control, should now be asked for its hold mode."""
        if self.held.kind:
            self.before_judging()
        return self.held.hand_over(now)

    def status(self) -> str:
        """Counts for the status line."""
        v = self.verdicts
        return (f"verdicts pass {v['pass']} rewrite {v['rewrite']} replace {v['replace']} deny {v['deny']}"
                f" unknown {self.unknown_dropped} held {self.held.kind or '-'} silent {self.held.silenced}")
