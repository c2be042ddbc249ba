"""A bound on the vertical acceleration the vehicle really has, observed from telemetry and the thrust sent.

Frames and units: NED (z down, accelerations m/s^2 positive down), vertical speeds m/s, times s, thrust
normalised 0..1. Pure computation: no I/O, no clock (times are passed in).

Why. The default profile's robust margin (`gateway.safety.robust_margin`) bounds the unmodelled upward
acceleration by what the declared envelope allows (a vehicle 20 % lighter with rotors 20 % stronger in a
4 m/s updraft: 8.3 m/s^2). The barrier keeps that much in reserve, so a nominal vehicle is held 1.3-1.8 m
below the boundary until the hover-thrust estimate converges. The telemetry says how the vehicle really
accelerates under the thrust it was sent; this module turns one stretch of it into a bound the filter can
use instead.

The physics (the thrust model of `gateway.safety.barriers`, with what it does not know): the true vertical
acceleration under a vertical thrust `y = T cos(roll) cos(pitch)` is

    a(y) = a0 - s y,        a0 = g + (air, NED),        0 < s <= s_max = k_max g / T_hover,

linear in y, with `k_max = (1 + thrust_factor_error) / (1 - mass_error)` the declared bound on the thrust
effectiveness (`robust_margin.thrust_effectiveness_ratio`) and the intercept `a0 >= g - air_max` (at zero
thrust only the air pushes up: `robust_margin.air_delta`).

The observation (`observe_window`). Over a window of `duration_s` of the vehicle's own clock the telemetry
says the mean acceleration was `(vz_end - vz_start) / duration_s`, within `2 vz_error / duration_s` (each
end's vertical-speed error bound), and the caller says the mean vertical thrust acting in the window was at
least `thrust_low` (the smallest command that may have acted at each instant, through any path delay up
to the latency bound, averaged).
The mean of `a(y(t))` over the window is at least `A1 = mean - error`; `a` is linear in `y`, so that mean
is `a` at the mean thrust, and since `a` decreases with `y`, `a(thrust_low) >= A1` (the air's change within
and after the window is the residual's, below).

The lower envelope (`ObservedAcceleration.models`). With `a(0) >= A0 = g - air_max`, `a(y_lo) >= A1`
(y_lo = thrust_low) and the slope at most `s_max`, the most upward acceleration any such line allows is,
for y <= y_lo, the line through (0, A0) and (y_lo, A1) and, for y >= y_lo, the line through (y_lo, A1) with
slope `s_max` (a small linear program; `_slope_below` clips the first line's slope to [0, s_max]). The
envelope is concave, so it is the minimum of the two lines everywhere: the filter imposes its barrier row
under each line (two thrust models), the exact robust condition for one input.

Measured (docs/safety-case.md 3.6): the observation pays little. Its anchor is the mean of the smallest
command that may act at each instant through the unknown per-packet delay, and the filter's thrust varies
with the sensor noise, so the anchor sits 0.05-0.1 below the thrust that really acted; above the anchor the
declared effectiveness (1.5 times the model's) makes that worth 2-4 m/s^2, most of what it saves. The
default profile leaves it off (`SafetyConfig.observed_acceleration`).

What may change after the window (the filter's robust margin while it uses the observation,
`ObservedAcceleration.residual_for`): the air. A gust on top of the wind changes the drag by at most the
declared gust's `k (2 w + g) g / (1 - e_m)` (w the steady updraft, g the gust on top of it), and the
vehicle's own vertical speed changes the relative wind: a vehicle climbing slower than in the window feels
more of the updraft (`residual_for`). A window whose speeds exceed `MAX_SPEED_MPS` is not used.

Non-finite input raises `ValueError`; so does a duration <= 0 or a negative bound.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from gateway.safety.barriers import GRAVITY_MPS2, VerticalModel
from gateway.safety.robust_margin import DeclaredBounds, air_delta, thrust_effectiveness_ratio

MIN_WINDOW_S = 0.4        # windows shorter than this are not used (the speed error over the duration grows)
MAX_WINDOW_S = 1.0        # the observer keeps at most this much telemetry (older samples are dropped)
MAX_SPEED_MPS = 1.0       # a window whose |vz| exceeded this is not used (the drag change grows with speed)
SPEED_ALLOWANCE_MPS = 0.5  # what the margin may add to the judged box's speed in `residual_for`'s drag bound


class ObservedAcceleration(NamedTuple):
    """What one window says (module docstring), NED m/s^2 and normalised vertical thrust.

    thrust_low: the least vertical thrust (T cos(roll) cos(pitch)) that may have acted in the window.
    accel_mps2: A1, the most upward acceleration the window allows at `thrust_low`.
    intercept_mps2: A0, the most upward acceleration at zero thrust (g - the declared air's push).
    slope_max: s_max, the steepest decrease of the acceleration per unit vertical thrust, m/s^2.
    residual_mps2: the gust's share of what may change after the window (`residual_for` adds the drag's).
    climb_max_mps: the fastest climb (upward speed, m/s; negative: it descended throughout) in the window.
    speed_max_mps: the largest |vz| in the window (m/s).
    """

    thrust_low: float
    accel_mps2: float
    intercept_mps2: float
    slope_max: float
    residual_mps2: float
    climb_max_mps: float = 0.0
    speed_max_mps: float = 0.0

    def models(self, tilt_cos: float, extra_mps2: float = 0.0) -> tuple[VerticalModel, VerticalModel]:
        """The two thrust models z'' = f + g_u T (T the normalised thrust command, `tilt_cos` = cos(roll)
        cos(pitch) of the judged state, `extra_mps2` a known NED acceleration on top) whose minimum is the
        envelope: (above thrust_low: slope s_max through the anchor; below it: through the intercept)."""
        _finite(tilt_cos=tilt_cos, extra_mps2=extra_mps2)
        y0, a1, s_max = self.thrust_low, self.accel_mps2, self.slope_max
        s_below = _slope_below(self.intercept_mps2, a1, y0, s_max)
        above = VerticalModel(f=a1 + s_max * y0 + extra_mps2, g_u=-s_max * tilt_cos)
        below = VerticalModel(f=a1 + s_below * y0 + extra_mps2, g_u=-s_below * tilt_cos)
        return above, below

    def residual_for(self, vz_mps: float, vz_error_mps: float, horizon_s: float, bounds: DeclaredBounds) -> float:
        """The robust margin r (m/s^2) for a judged state predicted (without r) at NED vertical speed `vz_mps`
        within `vz_error_mps` (m/s) over `horizon_s` (s): the gust's change plus the drag's.

        The air pushes up with k (w - v)|w - v| (v the climb rate, w the vertical wind, k the drag per mass):
        a vehicle climbing slower than in the window feels more of it, one climbing faster less. The slowest
        climb the judged box holds is c = -vz - error - r H (the margin widens the box by r H); the push grows
        by at most 2 k (W + S) max(0, climb_max - c), W = updraft + gust and S a bound on |speed| between the
        two (the window's largest, or the box's, plus SPEED_ALLOWANCE_MPS for r H; checked). So
        r = R0 + q max(0, d0 + r H) with q = 2 k (W + S), d0 = climb_max + vz + error: r = R0 when
        d0 + R0 H <= 0, else (R0 + q d0) / (1 - q H). inf when that has no solution or the speed bound does
        not hold, or with a declared horizontal airspeed (not modelled here): the observation is not used."""
        _finite(vz_mps=vz_mps, vz_error_mps=vz_error_mps, horizon_s=horizon_s)
        if vz_error_mps < 0.0 or horizon_s < 0.0:
            raise ValueError(f"error and horizon must be >= 0, not {vz_error_mps!r}, {horizon_s!r}")
        if bounds.horizontal_speed_mps > 0.0:
            return math.inf
        r0 = self.residual_mps2
        d0 = self.climb_max_mps + vz_mps + vz_error_mps
        if d0 + r0 * horizon_s <= 0.0:
            return r0
        k = bounds.drag_per_mass_per_m / (1.0 - bounds.mass_error)
        box = abs(vz_mps) + vz_error_mps
        speed = max(self.speed_max_mps, box) + SPEED_ALLOWANCE_MPS
        q = 2.0 * k * (bounds.updraft_mps + bounds.gust_mps + speed)
        if q * horizon_s >= 1.0:
            return math.inf
        r = (r0 + q * d0) / (1.0 - q * horizon_s)
        if box + r * horizon_s > speed:
            return math.inf                       # the speed bound q assumed does not hold
        return r


def _slope_below(a0: float, a1: float, y0: float, s_max: float) -> float:
    """The slope of the most upward line through (0, >= a0) and (y0, >= a1), at most s_max: (a0 - a1) / y0
    clipped to [0, s_max] (0: the anchor is already less upward than the intercept, the line is flat at a1;
    s_max: the window says the vehicle is stronger than declared, the declared slope is kept)."""
    if y0 <= 0.0:
        return s_max
    return min(max((a0 - a1) / y0, 0.0), s_max)


def gust_drag_change(bounds: DeclaredBounds) -> float:
    """Largest change of the air's vertical push a gust may bring after the window, m/s^2:
    k ((w + g)^2 - w^2) / (1 - e_m) = k (2 w + g) g / (1 - e_m), w the steady updraft, g the gust on top of
    it (the reading `SafetyConfig.adapted` takes of the declared gust)."""
    w = bounds.updraft_mps
    g = bounds.gust_mps
    return bounds.drag_per_mass_per_m * (2.0 * w + g) * g / (1.0 - bounds.mass_error)


def speed_drag_change(dv_mps: float, bounds: DeclaredBounds) -> float:
    """Largest change of the drag when the vehicle's vertical speed changes by `dv_mps` (m/s, >= 0) in a
    vertical wind up to updraft + gust: k (2 w dv + dv^2) / (1 - e_m), m/s^2."""
    if not (math.isfinite(dv_mps) and dv_mps >= 0.0):
        raise ValueError(f"speed change must be finite and >= 0, not {dv_mps!r}")
    w = bounds.updraft_mps + bounds.gust_mps
    return bounds.drag_per_mass_per_m * (2.0 * w * dv_mps + dv_mps * dv_mps) / (1.0 - bounds.mass_error)


def observe_window(duration_s: float, vz_start_mps: float, vz_end_mps: float, thrust_low: float,
                   climb_max_mps: float, speed_max_mps: float, hover_thrust: float, bounds: DeclaredBounds,
                   vz_error_mps: float, gravity_mps2: float = GRAVITY_MPS2) -> ObservedAcceleration:
    """The observation of one window (module docstring): `duration_s` (s, > 0) of the vehicle's clock,
    its NED vertical speed at both ends (m/s), a lower bound on the mean vertical thrust that acted in it
    (`thrust_low`, normalised, >= 0), its fastest climb (upward m/s) and largest |vz| (m/s), the modelled
    hover thrust (normalised, in (0, 1]), the declared bounds and the vertical-speed error bound (m/s,
    >= 0).

    With the mean thrust: the acceleration is linear in the thrust, so its mean over the window is the
    acceleration at the mean thrust (the air's variation aside), and `a(thrust_low) >= a(mean thrust) >= A1`.
    The window's climb rates are bounded by the reported ones plus `vz_error_mps`."""
    _finite(duration_s=duration_s, vz_start_mps=vz_start_mps, vz_end_mps=vz_end_mps, thrust_low=thrust_low,
            climb_max_mps=climb_max_mps, speed_max_mps=speed_max_mps, hover_thrust=hover_thrust,
            vz_error_mps=vz_error_mps, gravity_mps2=gravity_mps2)
    if duration_s <= 0.0:
        raise ValueError(f"window duration must be > 0, not {duration_s!r}")
    if (thrust_low < 0.0 or speed_max_mps < abs(climb_max_mps) - 1e-12 and climb_max_mps > 0.0
            or speed_max_mps < 0.0 or vz_error_mps < 0.0 or not 0.0 < hover_thrust <= 1.0):
        raise ValueError(f"thrust_low, speed (>= the climb) and error must be >= 0 and hover in (0, 1]: "
                         f"{thrust_low!r}, {climb_max_mps!r}, {speed_max_mps!r}, {vz_error_mps!r}, "
                         f"{hover_thrust!r}")
    mean = (vz_end_mps - vz_start_mps) / duration_s
    a1 = mean - 2.0 * vz_error_mps / duration_s
    k_max = thrust_effectiveness_ratio(bounds.mass_error, bounds.thrust_factor_error)
    return ObservedAcceleration(
        thrust_low=thrust_low, accel_mps2=a1, intercept_mps2=gravity_mps2 - air_delta(bounds),
        slope_max=k_max * gravity_mps2 / hover_thrust, residual_mps2=gust_drag_change(bounds),
        climb_max_mps=climb_max_mps + vz_error_mps, speed_max_mps=speed_max_mps + vz_error_mps)


def _finite(**values: float) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, not {value!r}")


class AccelerationWindow:
    """The telemetry of the last `span_s` seconds (vehicle clock) the observation is taken over: samples of
    (stamp s, NED vz m/s, cos(roll) cos(pitch)); `window()` gives the oldest and newest once they are at least
    `min_span_s` apart and every |vz| stayed within `max_speed_mps`. The caller clears it whenever the
    vehicle stops flying the thrust it is sent (another setpoint kind, outside external control, landed)."""

    def __init__(self, span_s: float = 0.6, min_span_s: float = MIN_WINDOW_S,
                 max_speed_mps: float = MAX_SPEED_MPS) -> None:
        _finite(span_s=span_s, min_span_s=min_span_s, max_speed_mps=max_speed_mps)
        if not 0.0 < min_span_s <= span_s <= MAX_WINDOW_S:
            raise ValueError(f"need 0 < min_span_s <= span_s <= {MAX_WINDOW_S}, not {min_span_s!r}, {span_s!r}")
        self.span_s, self.min_span_s, self.max_speed_mps = span_s, min_span_s, max_speed_mps
        self._samples: list[tuple[float, float, float]] = []

    def clear(self) -> None:
        self._samples.clear()

    def add(self, stamp_s: float, vz_mps: float, tilt_cos: float) -> None:
        """A sample; one not newer than the last is ignored (the same frame again), one older by more than a
        second starts afresh (a new boot clock). ValueError on non-finite input."""
        _finite(stamp_s=stamp_s, vz_mps=vz_mps, tilt_cos=tilt_cos)
        samples = self._samples
        if samples and stamp_s <= samples[-1][0]:
            if stamp_s < samples[-1][0] - 1.0:
                samples.clear()
            else:
                return
        samples.append((stamp_s, vz_mps, tilt_cos))
        while len(samples) > 2 and samples[1][0] <= stamp_s - self.span_s:
            samples.pop(0)

    def window(self) -> tuple[float, float, float, float, float, float, float] | None:
        """(first stamp s, last stamp s, vz first, vz last (m/s NED), fastest climb (m/s upward), largest
        |vz| (m/s), smallest tilt cosine), or None while the span is short or a speed was too large."""
        samples = self._samples
        if len(samples) < 2 or samples[-1][0] - samples[0][0] < self.min_span_s:
            return None
        speed = max(abs(v) for _, v, _ in samples)
        if speed > self.max_speed_mps:
            return None
        return (samples[0][0], samples[-1][0], samples[0][1], samples[-1][1], -min(v for _, v, _ in samples),
                speed, min(c for _, _, c in samples))
