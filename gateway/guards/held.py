"""The held setpoint: the one vertical command the vehicle executes, re-judged against fresh state.

An autopilot under external control (PX4 OFFBOARD, ArduPilot GUIDED) keeps executing the last setpoint it
received, while a GCS may send at 10 Hz and the vehicle climbs toward the ceiling between two messages. The
gateway therefore keeps exactly ONE held setpoint, of whichever kind arrived last (attitude + thrust,
position, velocity, acceleration): a setpoint guard's verdict replaces it (`hold`), and every
`1 / filter_rate_hz` s `tick` has the same guard judge it again at the current time. When the vertical
values it would send (`Verdict.vertical`) differ from those the vehicle last got for it (the filter
tightening near the ceiling, the fail-safe taking over on stale state), the re-judged payload is sent as the
gateway's own frame (vehicle sysid, component 191, own sequence). A value equal to the last one sent is not
repeated: streaming is the client's job, and not repeating keeps the gateway transparent while the filter is
inactive.

It stops when the setpoint is older than `command_timeout`, or is replaced by another kind, or while the
vehicle is not under external control; nothing is held in monitor-only mode or with the filter disabled.
Autopilots accept setpoints from any sender that targets them (PX4 and ArduPilot check target_system and
target_component, not the source), so the gateway's own identity works.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

from gateway.guards.base import Inbound, Verdict
from gateway.vehicle.state import VehicleState

if TYPE_CHECKING:
    from gateway.guards.base import Guard

SEND_TOLERANCE = 1e-4      # normalised thrust, m/s, m/s^2: smaller changes of a held setpoint are not re-sent


@dataclass(slots=True)
class _Held:
    guard: "Guard"
    frame: Inbound
    received_t: float
    vertical: tuple[float, ...]     # the vertical values the vehicle last got for this setpoint


class HeldSetpoint:
    """The held setpoint service (see the module docstring).

    send_own(msgid, payload): to the vehicle as the gateway's own component. report(verdict): counts, logs
    and announces a re-judged verdict (the runner's reporter). command_timeout(): s. active(): False in
    monitor-only mode or with the filter disabled.
    """

    def __init__(self, state: VehicleState, send_own: Callable[[int, bytes], None],
                 report: Callable[[Verdict], None], command_timeout: Callable[[], float],
                 active: Callable[[], bool]) -> None:
        self.state = state
        self.send_own = send_own
        self.report = report
        self.command_timeout = command_timeout
        self.active = active
        self._held: _Held | None = None
        self.sent = 0

    @property
    def kind(self) -> str:
        """The guard whose setpoint is held ('' when none)."""
        return self._held.guard.name if self._held is not None else ""

    def hold(self, guard: "Guard", verdict: Verdict, now: float) -> None:
        """The vehicle now executes what `verdict` let through: hold it (or nothing, when it holds nothing)."""
        if verdict.hold is None:
            self._held = None
            return
        self._held = _Held(guard, verdict.hold, now, verdict.vertical)

    def clear(self) -> None:
        self._held = None

    def tick(self, now: float) -> None:
        """Re-judge the held setpoint; send it if its vertical values changed. Call at `filter_rate_hz`."""
        held = self._held
        if held is None:
            return
        if not self.active() or now - held.received_t > self.command_timeout():
            self._held = None
            return
        if not self.state.external_control:
            return
        verdict = held.guard.judge(held.frame.again(now))
        self.report(verdict)
        if not verdict.forwards or _same(verdict.vertical, held.vertical):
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
