"""How old the vehicle's telemetry is when it arrives: the vehicle's clock tracked against the gateway's.

Times: the gateway's clock is any monotonic clock in seconds (the router's arrival stamps); the
vehicle's is its boot clock (`time_boot_ms` of LOCAL_POSITION_NED / ATTITUDE, TIMESYNC `tc1` in ns),
passed in here converted to seconds. Pure bookkeeping: no I/O, no clock of its own.

The offset `c = gateway time - vehicle time` is bracketed by two kinds of evidence:

* every stamped sample that arrives at `arrival` gives `c <= arrival - stamp` (it cannot arrive before it
  was taken): the smallest value is `c` plus the *smallest* one-way latency seen;
* every TIMESYNC answer (the gateway sent `ts1` on its clock, the vehicle stamped `tc1` on its own before
  the answer arrived at `arrival`) gives `ts1 - tc1 <= c <= arrival - tc1`.

The age of a sample is `now - stamp - c`. `age_s` uses the lower end of the bracket, so the age it gives
is never smaller than the truth: with TIMESYNC answered, it is the true age plus at most the best
round-trip time; without (vehicles that do not answer it), only the upper end exists and the age is the
part above the smallest latency seen: the fixed part of the link latency is then not observable and
belongs in the configured latency bound (`safety.command_latency_s`). `measured` says which.

Evidence older than `window_s` is dropped (sliding minimum / maximum), so clock drift is followed; a
stamp going backwards (a reboot, or the 49-day wrap of time_boot_ms) starts afresh.
"""

from __future__ import annotations

import math
from collections import deque


class _SlidingExtreme:
    """Minimum (sign +1) or maximum (sign -1) of values over a sliding time window (monotonic deque)."""

    def __init__(self, sign: float) -> None:
        self._sign = sign
        self._items: deque[tuple[float, float]] = deque()  # (time, sign * value), increasing in value

    def add(self, t: float, value: float, window_s: float) -> None:
        v = self._sign * value
        items = self._items
        while items and items[-1][1] >= v:
            items.pop()
        items.append((t, v))
        while items[0][0] < t - window_s:
            items.popleft()

    def value(self) -> float | None:
        return self._sign * self._items[0][1] if self._items else None

    def clear(self) -> None:
        self._items.clear()


class TelemetryAge:
    """Tracks the vehicle's clock offset and gives the age of its stamped telemetry (module docstring).

    window_s: s, how long evidence is kept.
    """

    def __init__(self, window_s: float = 10.0) -> None:
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise ValueError(f"window_s must be finite and > 0, not {window_s!r}")
        self.window_s = window_s
        self._upper = _SlidingExtreme(+1.0)  # min of arrival - stamp
        self._lower = _SlidingExtreme(-1.0)  # max of ts1 - tc1
        self._last_stamp = -math.inf
        self.best_rtt_s: float | None = None  # smallest TIMESYNC round trip in the window, s
        self._rtt = _SlidingExtreme(+1.0)
        self.resets = 0

    def observe_sample(self, stamp_s: float, arrival_s: float) -> None:
        """A telemetry sample stamped `stamp_s` (vehicle boot clock, s) arrived at `arrival_s` (s).
        Non-finite values are ignored."""
        if not (math.isfinite(stamp_s) and math.isfinite(arrival_s)):
            return
        self._check_order(stamp_s)
        self._upper.add(arrival_s, arrival_s - stamp_s, self.window_s)

    def observe_timesync(self, tc1_s: float, ts1_s: float, arrival_s: float) -> None:
        """A TIMESYNC answer: the gateway sent `ts1_s` (its clock, s), the vehicle stamped `tc1_s` (its boot
        clock, s), the answer arrived at `arrival_s`. Answers that are not finite or arrive before they
        were sent are ignored."""
        if not (math.isfinite(tc1_s) and math.isfinite(ts1_s) and math.isfinite(arrival_s)) or arrival_s < ts1_s:
            return
        self._check_order(tc1_s)
        self._lower.add(arrival_s, ts1_s - tc1_s, self.window_s)
        self._upper.add(arrival_s, arrival_s - tc1_s, self.window_s)
        self._rtt.add(arrival_s, arrival_s - ts1_s, self.window_s)
        self.best_rtt_s = self._rtt.value()

    @property
    def measured(self) -> bool:
        """True when TIMESYNC bounds the offset from below: `age_s` then includes the fixed latency."""
        return self._lower.value() is not None

    def offset_bounds(self) -> tuple[float | None, float | None]:
        """(lower, upper) bounds on gateway time - vehicle time, s (None: no evidence for that side)."""
        return self._lower.value(), self._upper.value()

    def age_s(self, stamp_s: float, now_s: float) -> float | None:
        """Age at `now_s` of a sample stamped `stamp_s`, s, >= 0 (see the module docstring for what it
        covers), or None before any evidence or for non-finite input."""
        if not (math.isfinite(stamp_s) and math.isfinite(now_s)):
            return None
        lower, upper = self.offset_bounds()
        offset = lower if lower is not None else upper
        if offset is None:
            return None
        return max(0.0, now_s - stamp_s - offset)

    def age_bound_s(self, stamp_s: float, now_s: float, unmeasured_latency_s: float) -> float | None:
        """`age_s`, plus `unmeasured_latency_s` (s: a bound on the one-way link latency, jitter included)
        while TIMESYNC has not bounded the offset (`measured` False): a bound on the true age either way
        (without TIMESYNC `age_s` is the true age less the smallest latency seen)."""
        if not (math.isfinite(stamp_s) and math.isfinite(now_s)):       # `age_s`, each bound read once
            return None
        lower = self._lower.value()
        if lower is not None:                                            # measured
            return max(0.0, now_s - stamp_s - lower)
        upper = self._upper.value()
        if upper is None:
            return None
        return max(0.0, now_s - stamp_s - upper) + unmeasured_latency_s

    def _check_order(self, stamp_s: float) -> None:
        if stamp_s < self._last_stamp - 1.0:  # went back by more than a second: a new boot clock
            self._upper.clear()
            self._lower.clear()
            self._rtt.clear()
            self.best_rtt_s = None
            self.resets += 1
            self._last_stamp = stamp_s
        else:
            self._last_stamp = max(stamp_s, self._last_stamp)
