"""The held setpoint: the one vertical command the vehicle executes, re-judged and kept flowing.

An autopilot under external control (PX4 OFFBOARD, ArduPilot GUIDED) keeps executing the last setpoint it
received until a newer one arrives or its own loss timer fires (COM_OF_LOSS_T, GUID_TIMEOUT: up to a
minute), and a frame that says nothing vertical may leave that setpoint running
(gateway.vehicle.vertical_channel). The gateway therefore keeps exactly ONE held setpoint, of whichever kind
arrived last (attitude + thrust, position, velocity, acceleration): a setpoint guard's verdict replaces it
(`Verdict.hold`: the command the vehicle now executes, with its nominal, unfiltered, vertical value), and
the guards read it back (`latched`) to give frames that leave the vertical part unspecified the vertical
command the vehicle would keep.

Every `1 / filter_rate_hz` s `tick` has the holding guard judge it again against fresh state, and, while
the vehicle is under external control, sends the judged payload as the gateway's own frame (vehicle
sysid, component 191, own sequence) unless the client's own frame arrived since the last tick with the
same vertical values: a judged vertical command reaches the vehicle at least at the filter rate, so the
vehicle's own loss timer never decides anything. When the client has been silent for `command_timeout`,
the held setpoint becomes the guard's `silent` version (neutral vertical command: hover thrust, zero
climb rate or zero velocity, still re-judged), and the vehicle is asked for its hold mode (`request_hold`,
rate-limited by its receiver) on every tick until it leaves external control.

It stops when the vehicle is not (or no longer) under external control and the client has been silent for
`command_timeout`, or when a setpoint guard's verdict holds nothing, or when the gateway stops (`hand_over`: the
silent version sent once, then the hold mode asked for); nothing is held in monitor-only mode
or with the filter disabled. While nothing is held `tick` has nothing to do: the caller parks its timer
(`on_holding`). Autopilots accept setpoints from any sender that targets them (PX4 and
ArduPilot check target_system and target_component, not the source), so the gateway's own identity works.
Times are monotonic seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from gateway.guards.base import Inbound, SetpointGuard, Verdict
from gateway.vehicle.state import VehicleState

SEND_TOLERANCE = 1e-4      # normalised thrust, m/s, m/s^2: a client frame this close to the judged one is enough


@dataclass(slots=True)
class _Held:
    guard: SetpointGuard
    frame: Inbound
    received_t: float               # the client's last frame for it
    vertical: tuple[float, ...]     # the vertical values the vehicle last got for this setpoint
    fresh: bool = True              # the client's frame arrived since the last tick
    silenced: bool = False          # replaced by the guard's silent version


class HeldSetpoint:
    """The held setpoint service (see the module docstring).

    send_own(msgid, payload): to the vehicle as the gateway's own component. report(verdict): counts, logs,
    announces and asks what a re-judged verdict says (the runner's). command_timeout(): s. active(): False in
    monitor-only mode or with the filter disabled. request_hold(now): ask the vehicle for its hold mode.
    `on_holding(holding)`: called when a setpoint starts (True) or stops (False) being held, so that the
    caller's `tick` timer runs only while one is (gateway.app parks it otherwise: `tick` has nothing to do).
    """

    def __init__(self, state: VehicleState, send_own: Callable[[int, bytes], None],
                 report: Callable[[Verdict], None], command_timeout: Callable[[], float],
                 active: Callable[[], bool], request_hold: Callable[[float], None] = lambda now: None) -> None:
        self.state = state
        self.send_own = send_own
        self.report = report
        self.command_timeout = command_timeout
        self.active = active
        self.request_hold = request_hold
        self._held: _Held | None = None
        self.on_holding: Callable[[bool], None] = lambda holding: None
        self.kind_changed_t = -math.inf     # when the held setpoint last changed kind (s; see `hold`)
        self.sent = 0
        self.silenced = 0

    @property
    def kind(self) -> str:
        """The guard whose setpoint is held ('' when none)."""
        return self._held.guard.name if self._held is not None else ""

    def latched(self, guard: object) -> Inbound | None:
        """The held setpoint if `guard` holds it (what the vehicle executes of that kind), else None."""
        held = self._held
        return held.frame if held is not None and held.guard is guard else None

    def hold(self, guard: SetpointGuard, verdict: Verdict, now: float) -> None:
        """The vehicle now executes what `verdict` let through: hold it (or nothing, when it holds nothing)."""
        if verdict.hold is None:
            self._set(None, now)
            return
        self._set(_Held(guard, verdict.hold, now, verdict.vertical), now)

    def _set(self, held: _Held | None, now: float) -> None:
        """Hold `held`; `kind_changed_t` marks a change of kind (e.g. two clients' thrust and position
        targets alternating: the vehicle's thrust is then not the thrust sent)."""
        before = self._held.guard if self._held is not None else None
        if (held.guard if held is not None else None) is not before:
            self.kind_changed_t = now
        self._put(held)

    def _put(self, held: _Held | None) -> None:
        """The one place the held setpoint changes: `on_holding` hears when holding starts or stops."""
        was = self._held is not None
        self._held = held
        if (held is not None) is not was:
            self.on_holding(not was)

    def clear(self) -> None:
        self._put(None)

    def neutralize(self, now: float) -> None:
        """The held setpoint's vertical value lost its meaning (e.g. the vehicle now reads the thrust field
        differently): hold the guard's silent version instead, as if the client had gone silent."""
        held = self._held
        if held is not None and not held.silenced:
            self._silence(held, now)

    def _silence(self, held: _Held, now: float) -> None:
        """Hold the guard's `silent(frame, now)` version."""
        held.frame = held.guard.silent(held.frame, now)
        held.silenced = True
        self.silenced += 1

    def hand_over(self, now: float) -> bool:
        """The gateway is stopping: while the vehicle is under external control with a setpoint held, send the
        held setpoint's silent version (the neutral vertical command, judged now) once, and hold nothing more.
        Without it the vehicle would go on executing the client's last command, as judged for one filter
        period, until its own loss timer fires (COM_OF_LOSS_T: 0.5 s and more), judged by nobody. True when the
        vehicle was under external control with a setpoint held (the caller then asks for its hold mode)."""
        held = self._held
        self._put(None)
        if held is None or not self.active() or not self.state.external_control:
            return False
        if not held.silenced:
            self._silence(held, now)
        verdict = held.guard.judge(held.frame.again(now))
        self.report(verdict)
        if verdict.forwards:
            self.send_own(held.frame.msgid, verdict.sent_payload(held.frame.payload))
            self.sent += 1
        return True

    def tick(self, now: float) -> None:
        """Re-judge the held setpoint and keep it flowing (see the module docstring). Call at
        `filter_rate_hz`."""
        held = self._held
        if held is None:
            return
        if not self.active():
            self._put(None)
            return
        silent = now - held.received_t > self.command_timeout()
        if not self.state.external_control:
            if silent:
                self._put(None)
            return
        if silent and not held.silenced:
            self._silence(held, now)
        if held.silenced:
            self.request_hold(now)
        verdict = held.guard.judge(held.frame.again(now))
        self.report(verdict)
        fresh, held.fresh = held.fresh, False
        if not verdict.forwards or (fresh and _same(verdict.vertical, held.vertical)):
            return
        self.send_own(held.frame.msgid, verdict.sent_payload(held.frame.payload))
        held.vertical = verdict.vertical
        self.sent += 1


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if math.isnan(x) or math.isnan(y):
            if not (math.isnan(x) and math.isnan(y)):
                return False
        elif abs(x - y) > SEND_TOLERANCE:
            return False
    return True
