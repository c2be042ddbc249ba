"""The gateway's own state streams: watch the arrival of the telemetry it asked for, say when to ask again.

The gateway asks the vehicle for its state streams at `gateway.message_rates_hz` when it appears
(`gateway.component.IntervalRequester`, MAV_CMD_SET_MESSAGE_INTERVAL). They can slow or stop later: a GCS
on another link of the vehicle, a reboot, a lost or refused request, the vehicle's own stream settings.
`StreamWatch` is fed the arrival time of every frame of a watched message (`arrived`) and tells which
messages to request again (`due`); it sends nothing itself and reads no clock (times are passed in).

A stream is *slow* when the mean period over its last `window` arrivals, counting the current gap since
the last one, is more than `slow_factor` times the requested period: with the defaults (5 arrivals,
factor 2) a 50 Hz stream that stops is noticed 120 ms after its last frame, one slowed to 4 Hz at its
first 120 ms gap. A slow stream is due for a new request at once unless it was requested less than its
retry interval ago: `retry_s`, doubled after each request while it stays slow up to `max_retry_s`, and
back to `retry_s` once it flows again (a vehicle that cannot or will not deliver, or a link that is down,
is not flooded with requests); after `start` (the first request) it has `start_grace_s`.

A stream that has not arrived once since `start` is *waiting* (`waiting`), not slowed: an ArduPilot
vehicle accepts the rate of LOCAL_POSITION_NED and sends none until its EKF has an origin, and
HOME_POSITION none until home is set. It is requested again like a slow one (the request may have been
lost), but the caller tells it apart: a stream that flowed and then slowed is a fault, one that never
came is the vehicle's state.

What the state needs: the vehicle state is fresh only while position and attitude are younger than
`state_timeout` (s), so their streams must bring `SAMPLES_PER_STATE_TIMEOUT` samples per state_timeout at
least (`needed_rate_hz`): one lost sample then does not make the state stale. The config refuses a lower
requested rate for those messages, and so the intervals guard (gateway.guards.intervals), which keeps GCS
requests at the configured rates, refuses or rewrites a GCS rate below that too.

Units: times in seconds (monotonic), rates in Hz.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Mapping

#: Samples of position and attitude per state_timeout the requested rates must give at least.
SAMPLES_PER_STATE_TIMEOUT = 2.0


def needed_rate_hz(state_timeout_s: float) -> float:
    """The lowest rate (Hz) of a stream the state's freshness depends on, for `state_timeout_s` (s, > 0)."""
    if not (math.isfinite(state_timeout_s) and state_timeout_s > 0.0):
        raise ValueError(f"state_timeout must be finite and > 0, not {state_timeout_s!r}")
    return SAMPLES_PER_STATE_TIMEOUT / state_timeout_s


class StreamWatch:
    """Arrival times of the watched messages and when to re-request them (see the module docstring).

    window: arrivals the mean period is taken over (>= 1); slow_factor: > 1; retry_s <= max_retry_s: s
    between requests for a message that stays slow (doubling); start_grace_s (<= retry_s): s after `start`
    before a slow stream is due. `re_requests` counts the requests `due` asked for, per msgid.
    """

    def __init__(self, window: int = 5, slow_factor: float = 2.0, retry_s: float = 2.0,
                 start_grace_s: float = 1.0, max_retry_s: float = 60.0) -> None:
        if (window < 1 or not slow_factor > 1.0 or not 0.0 < retry_s <= max_retry_s
                or not 0.0 <= start_grace_s <= retry_s):
            raise ValueError(f"window >= 1, slow_factor > 1, 0 < retry_s <= max_retry_s and 0 <= start_grace_s "
                             f"<= retry_s needed, not {window}, {slow_factor}, {retry_s}, {max_retry_s}, "
                             f"{start_grace_s}")
        self.window = window
        self.slow_factor = slow_factor
        self.retry_s = retry_s
        self.max_retry_s = max_retry_s
        self.start_grace_s = start_grace_s
        self._rates: dict[int, float] = {}
        self._arrivals: dict[int, deque[float]] = {}
        self._requested_t: dict[int, float] = {}
        self._retry: dict[int, float] = {}
        self._flowing: set[int] = set()
        self.re_requests: dict[int, int] = {}

    def status(self) -> str:
        """For the status line: how often streams had to be requested again."""
        return f"streams re-requested {sum(self.re_requests.values())}"

    def start(self, rates_hz: Mapping[int, float], now: float) -> None:
        """(Re)start watching `rates_hz` (msgid -> the requested Hz; 0 Hz is not watched), as requested at
        `now` (s): each stream gets `start_grace_s` to show it flows."""
        self._rates = {msgid: float(hz) for msgid, hz in rates_hz.items() if hz > 0.0}
        self._arrivals = {msgid: deque([now], maxlen=self.window) for msgid in self._rates}
        self._requested_t = {msgid: now - self.retry_s + self.start_grace_s for msgid in self._rates}
        self._retry = dict.fromkeys(self._rates, self.retry_s)
        self._flowing = set()

    @property
    def watched(self) -> frozenset[int]:
        return frozenset(self._rates)

    @property
    def waiting(self) -> frozenset[int]:
        """The watched messages that have not arrived once since `start`."""
        return frozenset(self._rates.keys() - self._flowing)

    def arrived(self, msgid: int, t: float, count: int = 1) -> None:
        """`count` frames of `msgid` from the vehicle arrived, the last at `t` (s); messages not watched are
        ignored. With count > 1 (a reader that polls a latest-frame slot and its frame count) the earlier
        ones are taken as arriving at `t` too: the rate then reads high for up to one poll period, and a
        stop is noticed up to one poll period later."""
        arrivals = self._arrivals.get(msgid)
        if arrivals is not None and count > 0:
            arrivals.extend((t,) * min(count, self.window))
            self._flowing.add(msgid)

    def rate_hz(self, msgid: int, now: float) -> float:
        """The observed rate (Hz) of a watched message: arrivals over the last `window` periods, the gap
        since the last one counted as a period; inf at a burst (all at `now`)."""
        arrivals = self._arrivals[msgid]
        span = now - arrivals[0]
        return math.inf if span <= 0.0 else len(arrivals) / span

    def slow(self, now: float) -> dict[int, float]:
        """msgid -> observed Hz of every watched message below its requested rate / slow_factor."""
        return {msgid: observed for msgid, hz in self._rates.items()
                if (observed := self.rate_hz(msgid, now)) * self.slow_factor < hz}

    def due(self, now: float) -> dict[int, float]:
        """msgid -> requested Hz of the slow messages not requested within their retry interval; the caller
        requests them now (they are counted in `re_requests`, and their interval doubles)."""
        slow = self.slow(now)
        for msgid in self._rates.keys() - slow.keys():
            self._retry[msgid] = self.retry_s                    # flows again: the next slow-down is news
        due = {msgid: self._rates[msgid] for msgid in slow
               if now - self._requested_t[msgid] >= self._retry[msgid] or self._requested_t[msgid] > now}
        for msgid in due:
            self._retry[msgid] = min(2.0 * self._retry[msgid], self.max_retry_s)
            self._requested_t[msgid] = now
            self.re_requests[msgid] = self.re_requests.get(msgid, 0) + 1
        return due
