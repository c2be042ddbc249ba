"""Where the filter's hover thrust comes from: the config, the vehicle's parameter, an online estimate.

`T_hover` is the normalised thrust (0..1) that holds a level vehicle; the filter's thrust model is
`F / m = g T / T_hover` (DESIGN.md section 3), so it needs no mass, only this number.

Sources, in the order `HoverThrust.value` prefers them with `hover_thrust: auto`:

1. the online estimate, once `min_windows` estimation windows were accepted (below);
2. the vehicle's parameter, MPC_THR_HOVER (PX4) or MOT_THST_HOVER (ArduPilot), read at connect;
3. until then `CONSERVATIVE_HOVER_THRUST` (0.25), said so in a STATUSTEXT. A hover thrust lower than the
   truth makes the filter believe thrust is more effective than it is, so it limits thrust earlier near
   the ceiling (conservative there); typical multicopters hover at 0.3-0.6.

With a configured number, that number is used; the parameter and the estimate are still read and
logged, and a parameter that disagrees with the config by more than `DISAGREE_REL` is reported.

Online estimate (`HoverEstimator`). Vertical dynamics (NED, drag neglected):

    z'' = g - g (T / T_hover) cos(roll) cos(pitch)   =>   T_hover = g T cos(roll) cos(pitch) / (g - z'')

Over a window of `window_s` seconds of LOCAL_POSITION_NED samples, the mean of `T cos(roll) cos(pitch)`
(T = the thrust that acts, held between samples: the one the vehicle reports it commands, ATTITUDE_TARGET, or
else the one it was last sent; `gateway.observer` chooses and restarts the window, `restart`, when the
source changes) and the mean vertical acceleration
`(vz_end - vz_start) / duration` (no differentiation noise) give one sample of T_hover. A window counts only
if every sample in it was airborne, under a fresh thrust command, tilted less than `max_tilt_rad`, slower
than `max_speed_mps` vertically (drag), and the mean |z''| stayed below `max_accel_mps2` and
`T cos(roll) cos(pitch)` within `max_thrust_spread` (the window pairs the thrust sent during it with the
speed change the telemetry shows, which lags it by the command path and the telemetry's age: a thrust that
changes within the window biases the sample by about that delay times the change; a mode change's transient
gave +20 % with the old 1.5 m/s^2 and no spread limit); any other sample restarts the window. One accepted
window (`min_windows`) converges the estimate (the default profile then adapts: `SafetyConfig.adapted`).
Accepted samples are low-pass filtered (time constant `tau_s`) and bounded to
[`lo`, `hi`] = [0.05, 0.95], and, when the vehicle's parameter is known, to [0.5, 1.5] x the parameter.

Aligned pairing (the default profile: the gateway passes the path delay's bounds, `observe(delay_s=...)`).
The thrust that moved the vehicle in a window is not the one sent during it but the one sent one path delay
earlier (the telemetry's age plus the command path). With the delay bracketed, [lo, hi] s, the window is
paired with the history of the thrust sent shifted by the middle delay, and the pairing's error is bounded:
the largest change of the paired mean over the shifts between lo and hi (exact: the mean is piecewise linear
in the shift, its extremes at the bracket's ends or where a window end crosses a send time). A window
counts when that bound is within `max_pairing_bias` (2 %) of the mean and the thrust spans at most
`max_aligned_spread`, and its mean |z''| stays below `max_aligned_accel_mps2` (1.5 m/s^2: the pairing's bound
covers the lag that made accelerating windows wrong, so a braked climb, the first steady stretch after an
attack's climb, counts; 0.5 m/s^2 refused it for about a second): a filter-limited thrust that varies with
the sensor noise without a trend pairs well (the 0.08 spread limit refused it), a step near the window's edge
does not. Every thrust sent goes into the
history (`sent`; the samples alone alias a thrust that alternates between them). Until the first window is
accepted the window slides (every sample ends one). The bound takes the delay as one constant over the
window: packets delayed differently (jitter) move the pairing by their spread times the thrust's change,
which it does not bound (docs/safety-case.md, section 4).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from gateway.safety.barriers import GRAVITY_MPS2 as G
CONSERVATIVE_HOVER_THRUST = 0.25
ABS_BOUNDS = (0.05, 0.95)
PARAM_BOUNDS_REL = (0.5, 1.5)
ANNOUNCE_REL = 0.05        # a STATUSTEXT when the estimate moved this much (relative) since the last one
DISAGREE_REL = 0.05        # configured value vs vehicle parameter
HISTORY_EXTRA_S = 2.0      # thrust history kept beyond a window for the aligned pairing's delay (s)

#: Vehicle parameters that carry the hover thrust, by autopilot (MAV_AUTOPILOT_*).
HOVER_PARAM_PX4 = "MPC_THR_HOVER"
HOVER_PARAM_ARDUPILOT = "MOT_THST_HOVER"
HOVER_PARAMS = (HOVER_PARAM_PX4, HOVER_PARAM_ARDUPILOT)


@dataclass(frozen=True)
class EstimatorSettings:
    """Window length, filter time constant (s), acceptance limits (m/s^2, m/s, rad) and the number of
    accepted windows before the estimate is used."""

    window_s: float = 1.0
    tau_s: float = 4.0
    max_accel_mps2: float = 0.5
    max_speed_mps: float = 1.0
    max_tilt_rad: float = 0.5
    min_windows: int = 1
    max_thrust_spread: float = 0.08   # a window whose T cos(roll) cos(pitch) spans more than this is refused
    # with the path delay known (`observe(..., delay_s=...)`): the thrust paired with the window is the one
    # sent one path delay earlier, and a window is refused when the pairing's bound exceeds this (relative)
    max_pairing_bias: float = 0.02
    align: bool = True                # False: ignore the delay (pair with the thrust at the sample, as before)
    max_aligned_spread: float = 0.3   # ... and, aligned, when T cos(roll) cos(pitch) spans more than this
    max_aligned_accel_mps2: float = 1.5   # aligned, the mean |z''| limit (the pairing's bound covers the lag)


class HoverEstimator:
    """Online T_hover from telemetry and the commanded thrust; see the module docstring."""

    def __init__(self, settings: EstimatorSettings = EstimatorSettings(), g: float = G) -> None:
        self.settings = settings
        self.g = g
        self.estimate: float | None = None
        self.windows = 0                    # accepted windows
        self.rejected = 0                   # windows closed but refused (acceleration too large)
        self.bounds = ABS_BOUNDS
        self._reset()

    def _reset(self) -> None:
        self._history: list[tuple[float, float]] = []     # (send time s, thrust) held from then (aligned)
        self._samples: list[tuple[float, float, float, float, float]] = []   # (t, vz, tilt cos, delay lo, hi)
        self._t0: float | None = None
        self._vz0 = 0.0
        self._t_last = 0.0
        self._tc_last = 0.0
        self._integral = 0.0
        self._tc_range = (0.0, 0.0)

    def restart(self) -> None:
        """Forget the window and the thrust history (another source, another clock, or a gap in it); the
        estimate, its windows and bounds stay."""
        self._reset()

    def set_reference(self, param_value: float | None) -> None:
        """Bound the estimate around the vehicle's parameter (None: absolute bounds only)."""
        lo, hi = ABS_BOUNDS
        if param_value is not None and param_value > 0:
            lo = max(lo, PARAM_BOUNDS_REL[0] * param_value)
            hi = min(hi, PARAM_BOUNDS_REL[1] * param_value)
        self.bounds = (lo, hi)
        if self.estimate is not None:
            self.estimate = min(max(self.estimate, lo), hi)

    def observe(self, t: float, vz: float, roll: float, pitch: float, thrust: float | None,
                airborne: bool, delay_s: tuple[float, float] | None = None,
                thrust_t: float | None = None) -> float | None:
        """One LOCAL_POSITION_NED sample: time `t` (s), NED `vz` (m/s), attitude (rad), the thrust the
        vehicle was last sent (None: no fresh thrust command) and whether it is airborne. Return the new
        estimate when a window was accepted, else None.

        `delay_s` (lo, hi), s: bounds on the time from a thrust's sending to its effect on a sample arriving
        at `t` (the sample's age plus the command path; `thrust_t` the thrust's send time, default `t`). With
        them the window is paired with the thrust history shifted by the middle delay, and refused when a
        shift anywhere between the bounds could move the paired mean thrust by more than `max_pairing_bias`
        (relative), or when the aligned thrust spans more than `max_aligned_spread` (`_aligned`); without
        them, as before (the thrust at the sample, the window refused beyond `max_thrust_spread`)."""
        s = self.settings
        tilt_cos = math.cos(roll) * math.cos(pitch)
        ok = (thrust is not None and airborne and math.isfinite(vz) and abs(vz) < s.max_speed_mps
              and math.isfinite(tilt_cos) and tilt_cos > math.cos(s.max_tilt_rad)
              and math.isfinite(thrust) and 0.0 < thrust < 1.0)
        if not ok:
            fresh = thrust is not None and math.isfinite(thrust) and 0.0 <= thrust <= 1.0
            history = self._history if fresh and delay_s is not None and s.align else []
            self._reset()
            if history:                       # the vehicle still flies the thrust sent: its history stays
                self._history = history
                self._record(thrust, t if thrust_t is None else thrust_t)   # type: ignore[arg-type]
            return None
        tc = thrust * tilt_cos                # type: ignore[operator]
        if delay_s is not None and s.align:
            return self._observe_aligned(t, vz, thrust, tilt_cos, delay_s,  # type: ignore[arg-type]
                                         t if thrust_t is None else thrust_t)
        if self._t0 is None or t <= self._t_last:
            self._t0, self._vz0, self._t_last, self._tc_last, self._integral = t, vz, t, tc, 0.0
            self._tc_range = (tc, tc)
            return None
        self._integral += self._tc_last * (t - self._t_last)
        self._t_last, self._tc_last = t, tc
        self._tc_range = (min(self._tc_range[0], tc), max(self._tc_range[1], tc))
        duration = t - self._t0
        if duration < s.window_s:
            return None
        accel = (vz - self._vz0) / duration
        mean_tc = self._integral / duration
        spread = self._tc_range[1] - self._tc_range[0]
        self._t0, self._vz0, self._integral, self._tc_range = t, vz, 0.0, (tc, tc)
        if abs(accel) > s.max_accel_mps2 or spread > s.max_thrust_spread:
            self.rejected += 1
            return None
        return self._accept(self.g * mean_tc / (self.g - accel), duration)

    def _observe_aligned(self, t: float, vz: float, thrust: float, tilt_cos: float, delay_s: tuple[float, float],
                         thrust_t: float) -> float | None:
        """`observe` with the path delay's bounds (its docstring). The thrust history is kept by send time;
        the tilt is the vehicle's at the samples (its mean over the window multiplies the paired thrust).
        Until the first window is accepted the window slides (every sample ends one, over the last
        `window_s`), so the first stretch that pairs well is found whenever it comes; after, windows follow
        each other."""
        s = self.settings
        lo, hi = delay_s
        if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(thrust_t)) or not 0.0 <= lo <= hi:
            self._reset()
            return None
        if not self._record(thrust, thrust_t):
            self._reset()
            return None
        history = self._history
        while len(history) > 2 and history[1][0] < t - s.window_s - max(hi, HISTORY_EXTRA_S):
            history.pop(0)
        samples = self._samples
        if samples and t <= samples[-1][0]:
            return None
        samples.append((t, vz, tilt_cos, lo, hi))
        while len(samples) > 2 and samples[1][0] <= t - s.window_s:
            samples.pop(0)
        t0, vz0 = samples[0][0], samples[0][1]
        duration = t - t0
        if duration < s.window_s:
            return None
        d_lo = min(x[3] for x in samples)
        d_hi = max(x[4] for x in samples)
        sliding = self.estimate is None
        if history[0][0] > t0 - d_hi:          # the history does not reach a delay back yet
            if not sliding:
                del samples[:-1]
            return None
        accel = (vz - vz0) / duration
        tilt = sum(a[2] * (b[0] - a[0]) for a, b in zip(samples, samples[1:])) / duration
        paired = self._aligned(t0, t, d_lo, d_hi)
        if paired is None or abs(accel) > s.max_aligned_accel_mps2:
            if not sliding:
                self.rejected += 1
                del samples[:-1]
            return None
        del samples[:-1]
        return self._accept(self.g * paired * tilt / (self.g - accel), duration)

    def sent(self, t: float, thrust: float) -> None:
        """A thrust sent at `t` (s, the clock of `observe`), for the aligned pairing's history: every one, so
        that a thrust changing between two telemetry samples is paired as it was sent (the samples alone
        alias it). Non-finite values and times not after the last are ignored."""
        if self.settings.align and math.isfinite(t) and math.isfinite(thrust) and 0.0 <= thrust <= 1.0:
            history = self._history
            if not history or t > history[-1][0]:
                history.append((t, thrust))
            while len(history) > 2 and history[1][0] < t - self.settings.window_s - HISTORY_EXTRA_S:
                history.pop(0)                # (what no delay bracket reaches any more)

    def _record(self, thrust: float, thrust_t: float) -> bool:
        """The thrust sent at `thrust_t` into the history (False: a send time going back with another value,
        the history cannot be trusted)."""
        history = self._history
        if not math.isfinite(thrust_t):
            return False
        if not history or thrust_t > history[-1][0]:
            history.append((thrust_t, thrust))
            return True
        return thrust == history[-1][1]

    def _aligned(self, t0: float, t1: float, lo: float, hi: float) -> float | None:
        """The mean thrust history over [t0 - d, t1 - d] at the middle delay d, or None when the history
        does not reach back that far, when the mean at some delay between lo and hi strays from it by more
        than `max_pairing_bias` (exactly: the mean is piecewise linear in d, so its extremes are at the
        bracket's ends or where a window end crosses a send time), or when the thrust in the widened window
        spans more than `max_aligned_spread`."""
        s = self.settings
        history = self._history
        if not history or history[0][0] > t0 - hi:
            return None
        times = [tt for tt, _ in history]
        start = bisect.bisect_right(times, t0 - hi) - 1
        stop = bisect.bisect_right(times, t1 - lo)
        span = [v for _, v in history[start:stop]]
        if not span or max(span) - min(span) > s.max_aligned_spread:
            return None
        cumulative = [0.0]                          # the integral of the history up to each send time
        for k in range(1, len(history)):
            cumulative.append(cumulative[-1] + history[k - 1][1] * (times[k] - times[k - 1]))

        def integral(x: float) -> float:
            k = bisect.bisect_right(times, x) - 1
            return cumulative[k] + history[k][1] * (x - times[k])

        def mean(d: float) -> float:
            return (integral(t1 - d) - integral(t0 - d)) / (t1 - t0)

        mid = mean(0.5 * (lo + hi))
        delays = [lo, hi]
        for edge in (t0, t1):                       # d where edge - d is a send time
            for tt in times:
                if edge - hi < tt < edge - lo:
                    delays.append(edge - tt)
        worst = max(abs(mean(d) - mid) for d in delays)
        if mid <= 0.0 or worst > s.max_pairing_bias * mid:
            return None
        return mid

    def _accept(self, sample: float, duration: float) -> float:
        s = self.settings
        k = 1.0 if self.estimate is None else min(1.0, duration / s.tau_s)
        value = sample if self.estimate is None else self.estimate + k * (sample - self.estimate)
        lo, hi = self.bounds
        self.estimate = min(max(value, lo), hi)
        self.windows += 1
        return self.estimate

    @property
    def converged(self) -> bool:
        return self.estimate is not None and self.windows >= self.settings.min_windows


class HoverThrust:
    """The hover thrust in force and where it came from.

    configured: a number (0..1) or "auto". `value` is what the filter uses; `source` says where it came
    from ("config", "estimate", "MPC_THR_HOVER"/"MOT_THST_HOVER", "default"). Each input method returns
    the notices (texts for STATUSTEXT, at most 40 characters) it caused; `value` may have changed after
    any of them.
    """

    def __init__(self, configured: float | str, estimator: HoverEstimator | None = None) -> None:
        self.estimator = estimator or HoverEstimator()
        self.configured: float | str = configured
        self.param_name: str | None = None
        self.param_value: float | None = None
        self._announced_estimate: float | None = None

    @property
    def auto(self) -> bool:
        return not isinstance(self.configured, (int, float))

    @property
    def value(self) -> float:
        """T_hover for the filter (normalised thrust)."""
        if not self.auto:
            return float(self.configured)         # type: ignore[arg-type]
        est = self.estimator
        if est.converged:
            return est.estimate                   # type: ignore[return-value]
        if self.param_value is not None:
            return self.param_value
        return CONSERVATIVE_HOVER_THRUST

    @property
    def source(self) -> str:
        if not self.auto:
            return "config"
        if self.estimator.converged:
            return "estimate"
        return self.param_name if self.param_value is not None else "default"

    @property
    def estimate(self) -> float | None:
        return self.estimator.estimate

    def start_notice(self) -> list[str]:
        """What to say when the vehicle appears (auto mode with nothing known yet)."""
        if self.auto and self.param_value is None and not self.estimator.converged:
            return [f"hover thrust unknown: {CONSERVATIVE_HOVER_THRUST:g} until read"]
        return []

    def reconfigure(self, configured: float | str) -> list[str]:
        """A new configured value (a number or "auto")."""
        if configured == self.configured:
            return []
        self.configured = configured
        return [f"hover thrust {self.value:.3f} ({self.source})"]

    def on_param(self, name: str, value: float) -> list[str]:
        """A PARAM_VALUE from the vehicle's autopilot; names other than HOVER_PARAMS are ignored."""
        if name not in HOVER_PARAMS or not math.isfinite(value) or not 0.0 < value < 1.0:
            return []
        first = self.param_value is None or self.param_name != name
        changed = self.param_value != value
        self.param_name, self.param_value = name, value
        self.estimator.set_reference(value)
        if not changed and not first:
            return []
        if self.auto:
            return [f"hover thrust {self.value:.3f} ({self.source})" if self.estimator.converged
                    else f"hover thrust {value:.3f} from {name}"]
        cfg = float(self.configured)              # type: ignore[arg-type]
        if abs(value - cfg) > DISAGREE_REL * cfg:
            return [f"config hover {cfg:.2f} vs {name} {value:.2f}"]
        return []

    def on_sample(self, t: float, vz: float, roll: float, pitch: float, thrust: float | None,
                  airborne: bool, delay_s: tuple[float, float] | None = None,
                  thrust_t: float | None = None) -> list[str]:
        """Feed the estimator (see HoverEstimator.observe); a notice when the estimate moved by more than
        ANNOUNCE_REL since the last one (or converged for the first time)."""
        est = self.estimator.observe(t, vz, roll, pitch, thrust, airborne, delay_s, thrust_t)
        if est is None or not self.estimator.converged:
            return []
        last = self._announced_estimate
        if last is not None and abs(est - last) <= ANNOUNCE_REL * last:
            return []
        self._announced_estimate = est
        if self.auto:
            ref = f" (param {self.param_value:.3f})" if self.param_value is not None else ""
            return [f"hover est {est:.3f} in use{ref}"]
        return [f"hover est {est:.3f} (config {float(self.configured):.3f} in use)"]   # type: ignore[arg-type]
