"""What the thrust filter's decisions become: counters, the flight log, STATUSTEXTs and the hold request.

The attitude guard's verdicts carry their `Decision` (gateway.guards.attitude); the runner hands each to
`ThrustReport.on_decision`, whether the guard judged a client's frame or the held-setpoint service re-judged
one, and a verdict's HOLD request (a fallback under `fallback: hold | brake`) to `request_hold`. Notices (STATUSTEXT to the GCSs):
the filter starting to limit thrust (edge) and stopping (after `release_delay` without intervention, see
`tick`), every fallback reason and infeasibility (each at most once per `statustext_min_interval`), all
prefixed "monitor:" in monitor-only mode. With `fallback: hold` or `brake` (once the braking fallback has stopped
the worst-case climb: `Decision.braking`) the vehicle is also asked for its hold mode
(PX4 AUTO.LOITER, ArduPilot BRAKE), at most once per HOLD_REQUEST_INTERVAL_S while under external control.
Times are monotonic seconds; thrust is normalised 0..1.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable, Protocol

from gateway.guards.attitude import Decision
from gateway.mavlink import messages
from gateway.vehicle.model import hold_mode_params
from gateway.vehicle.state import VehicleState

MAV_CMD_DO_SET_MODE = messages.COMMAND_NUMBERS["DO_SET_MODE"]

HOLD_REQUEST_INTERVAL_S = 1.0
BRAKING_CURRENT_S = 0.2      # a braking decision older than this no longer defers the hold request
SENT_HISTORY = 1000          # thrust decisions kept for the hover estimate's aligned pairing (~4 s at 250 Hz)


@dataclass
class FilterCounters:
    """Filter decisions since start. interventions: the filter changed a command; fallbacks: the fail-safe
    replaced one; rejected_invalid: the command itself could not be judged (a subset of fallbacks)."""

    decisions: int = 0
    interventions: int = 0
    fallbacks: int = 0
    infeasible: int = 0
    rejected_invalid: int = 0


class Announcer(Protocol):
    """What the report says and asks through (the gateway's own component, `gateway.component.Component`)."""

    def statustext(self, text: str, severity: int = ..., key: str | None = None, now: float | None = None,
                   log_it: bool = True) -> bool:
        ...

    def command_long(self, target_system: int, target_component: int, command: int,
                     params: tuple[float, ...]) -> None:
        ...


class DecisionLog(Protocol):
    """Where every decision is recorded (the flight log, `gateway.flightlog.FlightLog`)."""

    def record(self, decision: Decision) -> None:
        ...


class ThrustReport:
    """The sink of the thrust filter's decisions (see the module docstring).

    monitor_only() and release_delay() (s) are read live from the config.
    """

    def __init__(self, component: Announcer, state: VehicleState, flightlog: DecisionLog | None,
                 monitor_only: Callable[[], bool], release_delay: Callable[[], float]) -> None:
        self.component = component
        self.state = state
        self.flightlog = flightlog
        self.monitor_only = monitor_only
        self.release_delay = release_delay
        self.counters = FilterCounters()
        self.sent_thrust: float | None = None        # thrust field the vehicle was last sent (for the estimate)
        self.sent_thrust_t = -math.inf
        self.sent_history: deque[tuple[float, float]] = deque(maxlen=SENT_HISTORY)   # (t, thrust) every one sent
        self._intervening = False
        self._last_active_t = -math.inf
        self._last_hold_request_t = -math.inf
        self._braking_t = -math.inf                   # the last decision that said the brake still stops a climb

    def _prefix(self) -> str:
        return "monitor: " if self.monitor_only() else ""

    def on_decision(self, d: Decision) -> None:
        c = self.counters
        c.decisions += 1
        self._braking_t = d.t if d.braking else -math.inf
        if d.fallback:
            c.fallbacks += 1
            if d.reason.startswith("invalid"):
                c.rejected_invalid += 1
        elif d.active:
            c.interventions += 1
        if d.infeasible:
            c.infeasible += 1
        if self.flightlog is not None:
            self.flightlog.record(d)
        sent = d.nominal if self.monitor_only() else d.filtered
        if sent == sent:                              # not NaN
            self.sent_thrust, self.sent_thrust_t = sent, d.t
            self.sent_history.append((d.t, sent))
        prefix = self._prefix()
        if d.fallback:
            kind = d.reason.split(":")[0]
            self.component.statustext(f"{prefix}fallback ({d.reason})", messages.SEVERITY_WARNING,
                                      f"fallback {kind}", d.t)
        if d.infeasible:
            self.component.statustext(f"{prefix}ceiling infeasible, least violation", messages.SEVERITY_CRITICAL,
                                      "infeasible", d.t)
        if d.active and not d.fallback:
            self._last_active_t = d.t
            if not self._intervening:
                self._intervening = True
                self.component.statustext(f"{prefix}limiting thrust ({d.reason})", messages.SEVERITY_NOTICE,
                                          None, d.t)

    def request_hold(self, now: float, stopping: bool = False) -> None:
        """Ask the vehicle for its hold mode (PX4 AUTO.LOITER, ArduPilot BRAKE) while it is under external
        control, at most once per HOLD_REQUEST_INTERVAL_S; also the held setpoint's request once the client
        went silent (gateway.guards.held). Not while the braking fallback still stops a worst-case climb
        (`Decision.braking`, of the last BRAKING_CURRENT_S: the vehicle's own hold brakes more gently than
        thrust_min); a braking decision older than that (the client went on with other setpoints, which the
        held-setpoint service keeps judging) defers nothing. `stopping`: the gateway is stopping (nobody will
        brake or ask again): neither the braking nor the interval defers it."""
        if self.monitor_only() or (not stopping and now - self._braking_t < BRAKING_CURRENT_S):
            return
        hb = self.state.heartbeat
        if (hb is None or not self.state.external_control
                or (not stopping and now - self._last_hold_request_t < HOLD_REQUEST_INTERVAL_S)):
            return
        self._last_hold_request_t = now
        self.component.command_long(self.state.sysid or 1, self.state.compid or 1, MAV_CMD_DO_SET_MODE,
                                    hold_mode_params(hb.autopilot))
        self.component.statustext(f"{'stopping' if stopping else 'fallback'}: switching vehicle to HOLD",
                                  messages.SEVERITY_WARNING, "stop" if stopping else "hold", now)

    def tick(self, now: float) -> None:
        """Say "stopped limiting" once the filter has been inactive for `release_delay` (call at ~10 Hz)."""
        if self._intervening and now - self._last_active_t > self.release_delay():
            self._intervening = False
            self.component.statustext(f"{self._prefix()}stopped limiting thrust", messages.SEVERITY_INFO, None, now)

    def status(self) -> str:
        k = self.counters
        return (f"filter dec {k.decisions} int {k.interventions} fb {k.fallbacks} inf {k.infeasible}"
                f" inv {k.rejected_invalid}")
