"""Re-emitter: holds the last attitude/thrust command and re-filters it against fresh state at a fixed rate.

A GCS may send thrust at 10 Hz while the vehicle climbs toward the ceiling between two messages. The
re-emitter therefore re-judges the held command every `1 / filter_rate_hz` s and sends the result when it
differs from what the vehicle last got for that command (the filter tightening as the vehicle nears the
ceiling, or the fail-safe taking over when the state goes stale). It stops when the command is older than
`command_timeout`, is replaced, or the vehicle is not in OFFBOARD (PX4) / GUIDED (ArduPilot). A value
identical to the last one sent is not repeated: streaming is the client's job, and not repeating keeps
the gateway transparent while the filter is inactive.

Identity and sequence numbers of re-emitted frames: they are the gateway's own frames, sent as its
component (the vehicle's system id, MAV_COMP_ID_ONBOARD_COMPUTER 191) with the component's own sequence
counter, exactly like a companion computer's setpoints. Autopilots accept setpoints from any sender that
targets them (PX4 and ArduPilot check target_system/target_component, not the source) and use the
sequence number only to count lost frames per sender, so borrowing the client's sysid/compid would
corrupt the client's loss statistics (two interleaved counters) for no gain. The rewritten command frames
themselves keep the client's header and sequence number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from gateway.guards.attitude import MSG_SET_ATTITUDE_TARGET, AttitudeTarget, Decision, ThrustGuard
from gateway.vehicle.state import VehicleState

SEND_TOLERANCE = 1e-6     # normalised thrust; smaller changes are not re-sent


@dataclass(slots=True)
class _Held:
    setpoint: AttitudeTarget
    received_t: float
    last_sent: float           # thrust the vehicle last got for this command (nan: unchanged/unknown)
    last_sent_t: float


class Reemitter:
    """Holds the latest SET_ATTITUDE_TARGET (from any GCS) and re-judges it at `filter_rate_hz`.

    send_frame(msgid, payload) sends a payload to the vehicle as the gateway's own component.
    on_decision(decision) receives every re-emitter decision (flight log, counters, notices).
    """

    def __init__(self, guard: ThrustGuard, state: VehicleState, command_timeout: float, filter_rate_hz: float,
                 send_frame: Callable[[int, bytes], None], on_decision: Callable[[Decision], None]) -> None:
        self.guard = guard
        self.state = state
        self.command_timeout = command_timeout
        self.period = 1.0 / filter_rate_hz
        self.send_frame = send_frame
        self.on_decision = on_decision
        self.enabled = True
        self._held: _Held | None = None
        self.sent = 0

    def hold(self, setpoint: AttitudeTarget, sent_thrust: float, now: float) -> None:
        """Remember a command that just went to the vehicle with thrust `sent_thrust` (nan if unchanged)."""
        if setpoint.thrust_ignored and not setpoint.problem():
            self._held = None        # nothing vertical to hold; the vehicle keeps its last thrust
            return
        self._held = _Held(setpoint, now, sent_thrust, now)

    def clear(self) -> None:
        self._held = None

    def tick(self, now: float) -> None:
        """Re-judge the held command; send it if its thrust changed. Call at `filter_rate_hz`."""
        held = self._held
        if held is None or not self.enabled:
            return
        if now - held.received_t > self.command_timeout:
            self._held = None
            return
        if not self.state.external_control or now - held.last_sent_t < 0.5 * self.period:
            return
        payload, decision = self.guard.judge(held.setpoint, now, reemitted=True)
        if decision is None:
            return
        self.on_decision(decision)
        value = decision.filtered
        previous = held.last_sent if not math.isnan(held.last_sent) else held.setpoint.thrust
        if abs(value - previous) <= SEND_TOLERANCE:
            return
        self.send_frame(MSG_SET_ATTITUDE_TARGET, payload if payload is not None else held.setpoint.payload)
        held.last_sent = value
        held.last_sent_t = now
        self.sent += 1
