"""The latency-aware prediction the thrust-judging guards share (the attitude guard, the manual guard).

With `safety.latency_prediction` the barrier judges a command against where the vehicle can be when the
command acts, not where old telemetry says it was: over the horizon `state age + command latency`
(gateway.safety.prediction) the vehicle flies the commands already sent, which `CommandWindow` remembers.
`LatencyPrediction` is that one fact for every guard that holds one:

* `horizon(now)`: (the age to hand the filter, the `PriorCommand` acting over the horizon), or (0, None)
  with prediction off; `AgeUnknown` while the telemetry's age is not known.
* `record(t, value, acting)`: a command sent. While the vehicle acts on it (`acting`: the attitude guard's
  setpoints under external control, the manual guard's sticks in a mode that reads the throttle as thrust)
  it is what acts once it arrives. Otherwise (the vehicle's last HEARTBEAT says it flies its own control)
  it is remembered all the same, since the vehicle latches it: a PX4 switched to OFFBOARD flies the last
  setpoint it received, a keep-last vehicle too, and the gateway learns the switch only from the next
  HEARTBEAT (1 Hz). What acts after such a command is then either that command or the vehicle's own
  control (`own_control`), and the window keeps both: two windows, the highest (`window`) and the lowest
  (`low`) thrust that may act, the filter's prior the range between them (`horizon`).
* `own_control()`: the thrust range of the vehicle's own control over the horizon, in the filter's units:
  in a mode where it flies itself (hold, AUTO, GUIDED, OFFBOARD: `readings.flies_autonomously`), at most the
  thrust that accelerates a level vehicle up by the own-control bound (`vehicle_params.own_accel_up_mps2`:
  the larger of `flight_guard_accel_mps2` and the vehicle's MPC_ACC_UP_MAX / WPNAV_ACCEL_Z,
  the bound the flight guard assumes of a vehicle flying itself; tilted, that thrust divided by cos(roll)
  cos(pitch)), at least `thrust_min` (a descent of the vehicle's own is not bounded here: the floor side
  stays as conservative as without a window); in a stick mode, or not known, any thrust within the limits
  (the pilot's throttle, a radio's as well, is bounded by nothing the gateway knows).
* `seed(t, value)`: what the vehicle executes before the first command the window holds (the guard says
  what that is, and why; without a seed or a command the filter assumes any command within the limits may
  be acting, unless the vehicle flies its own control (`horizon(now, acting=False)`: then its range)).
* `climb_rate_judged(vs, now, climb_map)`: the state a climb-rate barrier judges: the highest the vehicle
  can be when the demand acts.

Units: NED metres and m/s (z down, relative to home), seconds on the gateway's monotonic clock, commands in
the filter's input units (normalised thrust 0..1).
"""

from __future__ import annotations

import math

from gateway.guards.context import GuardContext
from gateway.guards.readings import flies_autonomously
from gateway.guards.vehicle_params import own_accel_up_mps2
from gateway.safety.altitude_filter import VerticalState
from gateway.safety.barriers import GRAVITY_MPS2
from gateway.safety.prediction import CommandWindow, PriorCommand
from gateway.vehicle.climb_rate import ClimbRateMap


class AgeUnknown(ValueError):
    """The latency-aware filter needs the telemetry's age and it is not known yet (no evidence)."""


class LatencyPrediction:
    """The state age, command latency and command windows of one guard's thrust path (module docstring).
    The filter's configuration is read live (`latency_prediction` may be switched at run time)."""

    __slots__ = ("filter", "model", "state", "window", "low")

    def __init__(self, ctx: GuardContext) -> None:
        self.filter = ctx.filter
        self.model = ctx.model
        self.state = ctx.state
        self.window = CommandWindow()                   # the highest thrust that may act from each send on
        self.low = CommandWindow()                      # the lowest

    @property
    def empty(self) -> bool:
        """No command remembered (none sent yet, or forgotten: the manual guard's `clear`)."""
        return self.window.empty

    def own_control(self) -> tuple[float, float]:
        """(lowest, highest) thrust the vehicle's own control may fly over the horizon (module docstring): any
        thrust within the limits in a stick mode (the pilot's throttle, a radio's too, bounded by nothing the
        gateway knows), without a heartbeat or with another autopilot's."""
        c = self.filter.config
        if not flies_autonomously(self.state):
            return c.thrust_min, c.thrust_max
        att = self.state.attitude
        tilt = 1.0 if att is None else math.cos(att.roll) * math.cos(att.pitch)
        if not (math.isfinite(tilt) and tilt > 0.1):
            return c.thrust_min, c.thrust_max
        accel = own_accel_up_mps2(c, self.model)
        high = self.filter.hover_thrust * (1.0 + accel / GRAVITY_MPS2) / tilt
        return c.thrust_min, min(c.thrust_max, max(c.thrust_min, high))

    def record(self, t: float, value: float, acting: bool) -> None:
        """The command `value` sent at `t`: what acts from then on while `acting`, else that command or the
        vehicle's own control (module docstring). Non-finite values are not remembered."""
        if not (math.isfinite(t) and math.isfinite(value)):
            return
        if acting:
            self.window.record(t, value)
            self.low.record(t, value)
        else:
            low, high = self.own_control()
            self.window.record(t, value if value > high else high)
            self.low.record(t, value if value < low else low)

    def seed(self, t: float, value: float) -> None:
        """Take `value` as what the vehicle executes until the next command recorded acts (a window's first
        command is assumed acting over the whole horizon before it). Only into an empty window."""
        if self.empty and math.isfinite(t) and math.isfinite(value):
            self.window.record(t, value)
            self.low.record(t, value)

    def clear(self) -> None:
        self.window.clear()
        self.low.clear()

    def horizon(self, now: float, acting: bool = True) -> tuple[float, PriorCommand | None]:
        """(state age s, the thrust commands that may act over the horizon) for the filter: (0, None) unless
        `latency_prediction`; `AgeUnknown` while the telemetry's age is not known yet. `acting`: whether the
        vehicle is known to act on the commands sent (before the first one, without it, its own control acts,
        `own_control`; with it, any command within the limits may: None).

        The command path's latency bound is the configured `command_latency_s` or, when larger, the measured
        one (`VehicleModel.command_latency_s`: half the best TIMESYNC round trip and one filter period) plus
        `actuator_lag_s` (the motors', which no round trip measures); the filter
        predicts over `state_age + command_latency_s`, so the excess is handed to it as age.

        The prior is the range between the two windows' (module docstring): its upper integrals those of
        `window`'s highest command at each instant, its lower ones those of `low`'s lowest."""
        c = self.filter.config
        if not c.latency_prediction:
            return 0.0, None
        age, latency = self._age_latency(now)
        high = self.window.prior(now, age, latency)
        if high is None:
            if acting:
                return age + latency - c.command_latency_s, None
            low_t, high_t = self.own_control()
            high = PriorCommand.steady(high_t)
            low = PriorCommand.steady(low_t)
        else:
            low = self.low.prior(now, age, latency)
        return age + latency - c.command_latency_s, span(high, low, age + latency)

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


def span(high: PriorCommand, low: PriorCommand | None, horizon_s: float) -> PriorCommand:
    """The prior whose highest command at each instant is `high`'s and lowest `low`'s, over `horizon_s` (s):
    the levels and deviations of the range between them (`PriorCommand`'s integrals: the upper ones
    `level H + deviation_s`, `level H^2 / 2 + deviation_s2` of `high`, the lower ones of `low`). `high` when
    the two are the same (or `low` is None)."""
    if low is None or low == high:
        return high
    h = horizon_s
    if not h > 0.0:
        return PriorCommand.steady(high.velocity_level)
    half_h2 = 0.5 * h * h
    up1 = high.velocity_level * h + high.deviation_s
    dn1 = low.velocity_level * h - low.deviation_s
    up2 = high.position_level * half_h2 + high.deviation_s2
    dn2 = low.position_level * half_h2 - low.deviation_s2
    return PriorCommand(0.5 * (up1 + dn1) / h, 0.5 * (up2 + dn2) / half_h2,
                        max(0.0, 0.5 * (up1 - dn1)), max(0.0, 0.5 * (up2 - dn2)))
