"""Braking-aware fallback for stale state: bound where the vehicle can be, command what stops its climb.

Frames and units: heights in metres above home, positive up (height = -z NED); climb rates in m/s,
positive up (climb = -vz NED); accelerations in m/s^2, positive up; times in seconds on any monotonic
clock (passed in: no clock is read here); thrust normalised 0..1 (upward); climb-rate demands in m/s,
positive up. Up-positive because everything here is about climbing toward the ceiling. Pure
computation: no I/O, no MAVLink. Non-finite input raises `ValueError` (the caller cannot bound the
vehicle and must fall back further).

When the state goes stale the filter cannot evaluate its barrier, but the last known height `h0` and
climb rate `v0` (received at `t0`) still bound where the vehicle can be. `BrakingFallback.command`
carries that bound forward and returns the command that stops the worst-case climb below the boundary
(ceiling - margin), or the most braking command (thrust_min; the fastest descent demand) when no command
can (flagged `infeasible`).

Assumptions (the bound holds only while they hold):
A1 From `t0` until the gateway's first braking command acts, the vehicle may do the most it can toward
   the ceiling: full thrust (`thrust_max`) for a thrust vehicle, its climb rate rising toward its fastest
   climb demand (or staying, if already faster) for a climb-rate vehicle. Nothing is assumed of what it
   was sent before.
A2 A command sent at time t acts from t + `latency_s` at the latest (the link, the autopilot's setpoint
   handling); until then the previous one acts.
A3 The vehicle executes the last command the gateway sent (the gateway is the only source of its vertical
   commands) and the caller sends what `command` returned, or a command that climbs less (lower thrust,
   lower climb demand). In monitor-only mode it does not, and the bound is not the vehicle's.
A4 Thrust vehicle (`ThrustBraking`): thrust T gives an upward acceleration of at most
   g (k T / T_hover - 1) + delta. Level is the worst attitude (tilt only lowers the vertical thrust, and
   ArduPilot's angle boost at most restores it), drag only slows a climb (ignored), `gain_factor` k >= 1
   bounds how much more the thrust accelerates the vehicle than modelled (lighter, stronger rotors: the
   declared mass and thrust errors) and `delta_mps2` what else the model misses (an updraft: the air part
   of the robust margin, plus `robust_delta_mps2`).
   This is the vertical model of DESIGN.md section 3, z'' = g - g cos(roll) cos(pitch) T / T_hover.
A5 Climb-rate vehicle (`ClimbRateBraking`, ArduPilot GUIDED without GUID_OPTIONS bit 3): its climb rate
   moves toward the demanded one at exactly `accel_mps2` (WPNAV_ACCEL_Z; the model of
   gateway.vehicle.climb_rate) and then holds it.
A6 The last state was exact when received, and `t0` is when it was received.

Bound (A1-A5): over an interval where the upward acceleration is at most `a`,
`v(t) <= v + a t` and `h(t) <= h + v t + a t^2 / 2`; piecewise over the commands that acted. The
worst-case stop height from (h, v) under a deceleration of at least `b > 0` is `h + max(v, 0)^2 / (2 b)`.

Command (`ThrustBraking`): with the bound (h_b, v_b) at the time the new command acts and d = boundary -
h_b > 0, the deceleration needed is b = v_b^2 / (2 d) (0 when v_b <= 0), and the thrust
T = T_hover (1 - (b + delta) / g) gives at least that; it is at most the thrust of zero worst-case
acceleration, T_hover (1 - delta / g), and at least `thrust_min`. Below `thrust_min` (or d <= 0 while
the worst case climbs) the answer is `thrust_min`, infeasible. Once the worst-case climb has stopped,
the command holds the worst-case height (flagged infeasible while that is above the boundary): the real
vehicle, slower than the bound by what A1 and A2 over-estimate, then descends at that speed rather than
falling (nothing is assumed of the floor: the gateway also asks the vehicle for its hold mode).

Command (`ClimbRateBraking`): a demand of 0 (hold altitude) when the worst case stops below the boundary
at `accel_mps2`, else the fastest descent demand, infeasible (no demand brakes harder than the vehicle's
acceleration limit).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from gateway.safety.barriers import GRAVITY_MPS2

#: Default A2 allowance (s): a MAVLink frame over a telemetry radio plus the autopilot's handling.
DEFAULT_LATENCY_S = 0.05


@dataclass(frozen=True, slots=True)
class Bound:
    """The worst case toward the ceiling at one time: the highest height (m above home, up) and the
    fastest climb (m/s, up) the vehicle can have."""

    height_m: float
    climb_mps: float


@dataclass(frozen=True, slots=True)
class BrakeCommand:
    """One fallback command.

    value: the command, thrust 0..1 (`ThrustBraking`) or a climb-rate demand in m/s, up (`ClimbRateBraking`).
    infeasible: no command stops the worst case below the boundary; `value` brakes the most.
    bound: the worst case when `value` acts (now + latency); stop_height_m: m above home, where the worst
    case stops under `value` (inf when it does not stop, e.g. thrust_min with no braking authority);
    horizon_s: s from the last state to when `value` acts.
    """

    value: float
    infeasible: bool
    bound: Bound
    stop_height_m: float
    horizon_s: float


class BrakingModel(Protocol):
    """What `BrakingFallback` needs of a vehicle model (units of the module docstring)."""

    def advance(self, bound: Bound, command: float | None, dt_s: float) -> Bound:
        """The bound `dt_s` (>= 0) later while `command` acts (None: unknown, assumption A1)."""

    def command(self, bound: Bound) -> tuple[float, bool, float]:
        """(command, infeasible, worst-case stop height m) for the worst case `bound`."""


def _finite(**values: float) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, not {value!r}")


def _climbs_no_more(command: float | None, than: float | None) -> bool:
    """Whether `command` climbs no more than `than` (None, the unknown command of A1, climbs most)."""
    return than is None or (command is not None and command <= than)


def stop_height(bound: Bound, decel_mps2: float) -> float:
    """Height (m above home) where the worst case `bound` stops climbing under a deceleration of at least
    `decel_mps2` (m/s^2, > 0); inf if `decel_mps2 <= 0` while it climbs."""
    if bound.climb_mps <= 0.0:
        return bound.height_m
    if decel_mps2 <= 0.0:
        return math.inf
    return bound.height_m + bound.climb_mps * bound.climb_mps / (2.0 * decel_mps2)


@dataclass(frozen=True, slots=True)
class ThrustBraking:
    """A vehicle commanded in normalised thrust (assumption A4).

    boundary_height_m: m above home, the height to stay under (ceiling - margin); hover_thrust: T_hover
    in (0, 1]; thrust_min < thrust_max in [0, 1]; delta_mps2 >= 0: bound on unmodelled upward
    acceleration; gravity_mps2 > 0; gain_factor >= 1: bound on the true / modelled thrust acceleration (a
    vehicle lighter or with stronger rotors than modelled: `robust_margin.thrust_effectiveness_ratio`), which
    scales the thrust's part, so a low thrust brakes as hard as it does whatever the vehicle's mass.
    """

    boundary_height_m: float
    hover_thrust: float
    thrust_min: float = 0.0
    thrust_max: float = 1.0
    delta_mps2: float = 0.0
    gravity_mps2: float = GRAVITY_MPS2
    gain_factor: float = 1.0

    def __post_init__(self) -> None:
        _finite(boundary_height_m=self.boundary_height_m, hover_thrust=self.hover_thrust,
                thrust_min=self.thrust_min, thrust_max=self.thrust_max, delta_mps2=self.delta_mps2,
                gravity_mps2=self.gravity_mps2, gain_factor=self.gain_factor)
        if not (0.0 < self.hover_thrust <= 1.0 and 0.0 <= self.thrust_min < self.thrust_max <= 1.0
                and self.delta_mps2 >= 0.0 and self.gravity_mps2 > 0.0 and self.gain_factor >= 1.0):
            raise ValueError(f"inconsistent thrust braking model: {self!r}")

    def accel_mps2(self, thrust: float | None) -> float:
        """Upward acceleration bound (m/s^2) while `thrust` acts (None: thrust_max, assumption A1)."""
        t = self.thrust_max if thrust is None else thrust
        return self.gravity_mps2 * (self.gain_factor * t / self.hover_thrust - 1.0) + self.delta_mps2

    def advance(self, bound: Bound, command: float | None, dt_s: float) -> Bound:
        a = self.accel_mps2(command)
        return Bound(bound.height_m + bound.climb_mps * dt_s + 0.5 * a * dt_s * dt_s, bound.climb_mps + a * dt_s)

    def command(self, bound: Bound) -> tuple[float, bool, float]:
        g, hover = self.gravity_mps2, self.hover_thrust / self.gain_factor      # the strongest vehicle's hover
        neutral = hover * (1.0 - self.delta_mps2 / g)            # zero worst-case acceleration
        distance = self.boundary_height_m - bound.height_m
        if bound.climb_mps <= 0.0:
            needed = 0.0
        elif distance <= 0.0:
            needed = math.inf
        else:
            needed = bound.climb_mps * bound.climb_mps / (2.0 * distance)
        thrust = min(neutral, hover * (1.0 - (needed + self.delta_mps2) / g))
        infeasible = thrust < self.thrust_min or distance < 0.0
        thrust = max(thrust, self.thrust_min)
        return thrust, infeasible, stop_height(bound, -self.accel_mps2(thrust))


@dataclass(frozen=True, slots=True)
class ClimbRateBraking:
    """A vehicle commanded in climb rate (assumption A5).

    boundary_height_m: m above home; up_mps, down_mps > 0: its fastest climb and descent demands (m/s);
    accel_mps2 > 0: how fast its climb rate follows the demand (m/s^2).
    """

    boundary_height_m: float
    up_mps: float
    down_mps: float
    accel_mps2: float

    def __post_init__(self) -> None:
        _finite(boundary_height_m=self.boundary_height_m, up_mps=self.up_mps, down_mps=self.down_mps,
                accel_mps2=self.accel_mps2)
        if not (self.up_mps > 0.0 and self.down_mps > 0.0 and self.accel_mps2 > 0.0):
            raise ValueError(f"inconsistent climb-rate braking model: {self!r}")

    def advance(self, bound: Bound, command: float | None, dt_s: float) -> Bound:
        v = bound.climb_mps
        target = max(self.up_mps, v) if command is None else command
        a = self.accel_mps2 if target > v else -self.accel_mps2
        ramp = min(dt_s, abs(target - v) / self.accel_mps2)
        v_ramped = v + a * ramp
        height = bound.height_m + v * ramp + 0.5 * a * ramp * ramp + v_ramped * (dt_s - ramp)
        return Bound(height, v_ramped)

    def command(self, bound: Bound) -> tuple[float, bool, float]:
        stop = stop_height(bound, self.accel_mps2)
        if bound.height_m < self.boundary_height_m and stop <= self.boundary_height_m:
            return 0.0, False, stop
        return -self.down_mps, True, stop


def carry_bound(model: BrakingModel, bound: Bound, t_from: float, t_to: float,
                sent: list[tuple[float, float | None]], latency_s: float) -> Bound:
    """`bound` (at `t_from`) carried to `t_to` (s), at each instant under the command that climbs most
    among those that may act then by A2; `sent` is (send time s, command or None: the unknown command of
    A1, which climbs most), oldest first, the first sent no later than `t_from`.

    The command sent at s_i may act from s_i until s_(i+1) + `latency_s` (the last one: from s_i on).
    Both ends increase with i, so one sweep keeps the largest candidate (a sliding maximum), and each
    stretch under one command is advanced in one step: O(len(sent))."""
    n = len(sent)
    inf = math.inf
    high: deque[int] = deque()             # candidate indices, climbing most first
    i = 0                                  # the next command to become a candidate
    t = t_from
    acting: float | None = None
    stretch = 0.0                          # s under `acting`, not yet applied
    while t < t_to:
        while i < n and sent[i][0] <= t:
            value = sent[i][1]
            while high and _climbs_no_more(sent[high[-1]][1], value):
                high.pop()
            high.append(i)
            i += 1
        while high and high[0] + 1 < n and sent[high[0] + 1][0] + latency_s <= t:
            high.popleft()
        worst = sent[high[0]][1] if high else None
        end = sent[high[0] + 1][0] + latency_s if high and high[0] + 1 < n else inf
        nxt = min(sent[i][0] if i < n else inf, end, t_to)
        if stretch > 0.0 and worst != acting:
            bound = model.advance(bound, acting, stretch)
            stretch = 0.0
        acting = worst
        stretch += nxt - t
        t = nxt
    return model.advance(bound, acting, stretch) if stretch > 0.0 else bound


class BrakingFallback:
    """The fallback of one stale-state episode (see the module docstring): fed the last state and the
    time, it keeps the worst-case bound across calls and the commands it returned.

    latency_s >= 0: assumption A2, read as: at time t the vehicle acts on one of the commands returned in
    [t - latency_s, t], or on the last one returned before (before the first: the unknown command of A1);
    the bound takes the one that climbs most. A new last state (another `state_t_s`) or a model of another
    kind starts a new episode.
    """

    def __init__(self, latency_s: float = DEFAULT_LATENCY_S) -> None:
        _finite(latency_s=latency_s)
        if latency_s < 0.0:
            raise ValueError(f"latency_s must be >= 0, not {latency_s!r}")
        self.latency_s = latency_s
        self._origin: tuple[float, float, float] | None = None     # (t0, h0, v0)
        self._kind: type | None = None
        self._bound = Bound(0.0, 0.0)
        self._bound_t = -math.inf
        self._sent: list[tuple[float, float | None]] = []         # (time returned, command), oldest first

    def reset(self) -> None:
        """Forget the episode (the next `command` starts from its state)."""
        self._origin = None

    def command(self, model: BrakingModel, height_m: float, climb_mps: float, state_t_s: float,
                now_s: float) -> BrakeCommand:
        """The command to send now, from the last state (height m above home, climb m/s up, received at
        `state_t_s`) and the time `now_s` (s, same clock). The caller sends it (or less, A3).
        ValueError on non-finite input or `now_s < state_t_s`."""
        _finite(height_m=height_m, climb_mps=climb_mps, state_t_s=state_t_s, now_s=now_s)
        if now_s < state_t_s:
            raise ValueError(f"now ({now_s}) is before the state's time ({state_t_s})")
        origin = (state_t_s, height_m, climb_mps)
        if origin != self._origin or type(model) is not self._kind or now_s < self._bound_t:
            self._origin, self._kind = origin, type(model)
            self._bound, self._bound_t = Bound(height_m, climb_mps), state_t_s
            self._sent = [(-math.inf, None)]
        self._bound = carry_bound(model, self._bound, self._bound_t, now_s, self._sent, self.latency_s)
        self._bound_t = now_s
        self._forget_before(now_s - self.latency_s)
        acts_t = now_s + self.latency_s
        # The new command may act at once: judge it on the bound that lets it act from now on. A lower
        # bound never asks for a command that climbs more, so one refinement is safe.
        first, _, _ = model.command(carry_bound(model, self._bound, now_s, acts_t, self._sent, self.latency_s))
        bound = carry_bound(model, self._bound, now_s, acts_t, self._sent + [(now_s, first)],
                            self.latency_s)
        value, infeasible, stop = model.command(bound)
        self._sent.append((now_s, value))
        return BrakeCommand(value, infeasible, bound, stop, acts_t - state_t_s)

    def _forget_before(self, t: float) -> None:
        """Drop the commands that can no longer act after `t` (all but the last one returned before it)."""
        sent = self._sent
        while len(sent) > 1 and sent[1][0] < t:
            sent.pop(0)
