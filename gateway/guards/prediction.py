"""The latency-aware prediction the thrust-judging guards share (the attitude guard, the manual guard).

With `safety.latency_prediction` the barrier judges a command against where the vehicle can be when the
command acts, not where old telemetry says it was: over the horizon `state age + command latency`
(gateway.safety.prediction) the vehicle flies the commands already sent, which `CommandWindow` remembers.
`LatencyPrediction` is that one fact for every guard that holds one:

* `horizon(now)`: (the age to hand the filter, the `PriorCommand` acting over the horizon), or (0, None)
  with prediction off; `AgeUnknown` while the telemetry's age is not known.
* `record(t, value, acting)`: a command sent, remembered only while the vehicle acts on it (`acting`:
  the attitude guard's setpoints under external control, the manual guard's sticks in a mode that reads
  the throttle as thrust); the window is forgotten otherwise, since the vehicle then flies none of it.
* `seed(t, value)`: what the vehicle executes before the first command the window holds (the guard says
  what that is, and why; without a seed the filter assumes any command within the limits may be acting).
* `climb_rate_judged(vs, now, climb_map)`: the state a climb-rate barrier judges: the highest the vehicle
  can be when the demand acts.

Units: NED metres and m/s (z down, relative to home), seconds on the gateway's monotonic clock, commands in
the filter's input units (normalised thrust 0..1).
"""

from __future__ import annotations

import math

from gateway.guards.context import GuardContext
from gateway.safety.altitude_filter import VerticalState
from gateway.safety.prediction import CommandWindow, PriorCommand
from gateway.vehicle.climb_rate import ClimbRateMap


class AgeUnknown(ValueError):
    """The latency-aware filter needs the telemetry's age and it is not known yet (no evidence)."""


class LatencyPrediction:
    """The state age, command latency and command window of one guard's thrust path (module docstring).
    The filter's configuration is read live (`latency_prediction` may be switched at run time)."""

    __slots__ = ("filter", "model", "state", "window")

    def __init__(self, ctx: GuardContext) -> None:
        self.filter = ctx.filter
        self.model = ctx.model
        self.state = ctx.state
        self.window = CommandWindow()                   # thrust sent: what may still act

    @property
    def empty(self) -> bool:
        """No command remembered (none sent yet, or forgotten when the vehicle stopped acting on them)."""
        return self.window.empty

    def record(self, t: float, value: float, acting: bool) -> None:
        """The command `value` sent at `t`: remembered while `acting`, else the window is forgotten.
        Non-finite values are not remembered."""
        if not acting:
            self.window.clear()
        elif math.isfinite(value):
            self.window.record(t, value)

    def seed(self, t: float, value: float) -> None:
        """Take `value` as what the vehicle executes until the next command recorded acts (a window's first
        command is assumed acting over the whole horizon before it). Only into an empty window."""
        if self.empty and math.isfinite(t) and math.isfinite(value):
            self.window.record(t, value)

    def clear(self) -> None:
        self.window.clear()

    def horizon(self, now: float) -> tuple[float, PriorCommand | None]:
        """(state age s, the thrust commands that may act over the horizon) for the filter: (0, None) unless
        `latency_prediction`; `AgeUnknown` while the telemetry's age is not known yet.

        The command path's latency bound is the configured `command_latency_s` or, when larger, the measured
        one (`VehicleModel.command_latency_s`: half the best TIMESYNC round trip and one filter period) plus
        `actuator_lag_s` (the motors', which no round trip measures); the filter
        predicts over `state_age + command_latency_s`, so the excess is handed to it as age."""
        c = self.filter.config
        if not c.latency_prediction:
            return 0.0, None
        age, latency = self._age_latency(now)
        return age + latency - c.command_latency_s, self.window.prior(now, age, latency)

    def _age_latency(self, now: float) -> tuple[float, float]:
        """(the telemetry's age, the command path's latency bound) in s (`horizon`)."""
        c = self.filter.config
        age = self.model.position_age(self.state, now)
        if age is None or not math.isfinite(age):
            raise AgeUnknown("telemetry age unknown")
        return age, max(c.command_latency_s, self.model.command_latency_s() + c.actuator_lag_s)

    def climb_rate_judged(self, vs: VerticalState, now: float, m: ClimbRateMap) -> VerticalState:
        """The state a climb-rate limit judges (NED, m, m/s): with `latency_prediction`, the highest the
        vehicle can be when the demand acts, over the horizon state age + command latency (`horizon`):
        its reported climb rate plus `vertical_speed_error_mps` rising toward its fastest climb `m.up_mps`
        at its acceleration limit `m.accel_mps2`, from the reported height plus `height_error_m`. `vs` as
        it is otherwise. `AgeUnknown` while the telemetry's age is unknown."""
        c = self.filter.config
        if not c.latency_prediction:
            return vs
        age, latency = self._age_latency(now)
        horizon = (age + latency - c.command_latency_s) + c.command_latency_s   # as the filter's horizon
        up = -vs.vz_mps + c.vertical_speed_error_mps
        ramp = min(horizon, max(0.0, (m.up_mps - up) / m.accel_mps2))
        v_end = up + m.accel_mps2 * ramp
        travel = up * ramp + 0.5 * m.accel_mps2 * ramp * ramp + v_end * (horizon - ramp)
        return VerticalState(vs.z_m - c.height_error_m - travel, -v_end, vs.roll_rad, vs.pitch_rad, vs.airborne,
                             vs.landing, vs.accel_extra_mps2)
