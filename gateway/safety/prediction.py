"""Latency-aware prediction of the vertical state: where the vehicle will be when a command takes effect.

Frames and units: NED (z down, metres relative to home; height = -z), velocities m/s, accelerations
m/s^2 (NED, positive down), times in seconds. Pure computation: no I/O, no clock (times are passed in).

The gateway judges a command against telemetry that is `state_age_s` old, and the command reaches the
motors up to `command_latency_s` later. Over that horizon `H = state_age_s + command_latency_s` the
vehicle flies the commands already sent. `predict` carries the measured height and vertical speed
forward with the last commanded acceleration `a`:

    z(H) = z + vz H + a H^2 / 2,        vz(H) = vz + a H,

which is exact when the acceleration is constant over the horizon. When the real acceleration differs
from `a` by at most `accel_error_mps2` (an unmodelled disturbance) and the measured state is off by at
most `z_error_m` / `vz_error_mps` (sensor noise), the prediction is off by at most

    |dz| <= z_error + vz_error H + accel_error H^2 / 2,        |dvz| <= vz_error + accel_error H.

The commands acting over the horizon are not all the last one: which command acts at an instant
depends on the path delay. `PriorCommand` gives, for the commands that may act at each instant t of
the horizon [t_s, t_e], the middle m(t) and half-width r(t) of their range: the acceleration is then
predicted with the average levels `velocity_level = int m dt / H` (for vz) and `position_level =
int (t_e - t) m dt / (H^2 / 2)` (for z), and the error gains `|g_u| deviation_s` (`int r dt`) on vz and
`|g_u| deviation_s2` (`int (t_e - t) r dt`) on z. For a command held over the whole horizon both levels
are that command and the deviations 0: the prediction with the last commanded acceleration, exact for
a constant acceleration.

`CommandWindow` remembers the commands the gateway sent (time, value in the filter's input units) and
gives the `PriorCommand` for a horizon. A command sent at s_i and replaced at s_(i+1) may act during
[s_i, s_(i+1) + latency] (any path delay between 0 and the latency bound).
"""

from __future__ import annotations

import importlib
import math
import os
from collections import deque
from typing import Any, Callable, NamedTuple

_ckernel: Any
try:
    _ckernel = importlib.import_module("gateway.safety._ckernel")
except ImportError:                       # installed without a C compiler: the Python code
    _ckernel = None
if _ckernel is not None and not hasattr(_ckernel, "ThrustKernel"):   # built before the filter's kernel: the
    _ckernel = None                                                  # Python code until the install runs again
_c_prior: Callable[..., Any] | None = None if _ckernel is None else _ckernel.prior

_new_tuple: Callable[..., Any] = tuple.__new__   # PriorCommand from the kernel's tuple, without its __new__
#: Which safety kernels run by default, `CommandWindow.prior`'s sweep and `AltitudeFilter.filter`'s closed form
#: (`altitude_filter.FILTER_IMPL`, the same): "compiled" (gateway/safety/_ckernel.c) or "python"
#: (ALTGUARD_SAFETY_KERNEL=python forces it; `CommandWindow(compiled=False)`, `AltitudeFilter(compiled=False)`
#: for one object). `gateway --version` and the status line say it ("safety kernel compiled|python").
PRIOR_IMPL = "compiled" if _c_prior is not None and os.environ.get("ALTGUARD_SAFETY_KERNEL") != "python" else "python"


class PriorCommand(NamedTuple):
    """The commands the vehicle may act on over the prediction horizon, in the filter's input units
    (normalised thrust 0..1 or NED acceleration m/s^2; module docstring): `velocity_level` and
    `position_level`, the average command for the vertical speed and the height; `deviation_s` (units x
    s) and `deviation_s2` (units x s^2), bounds on how far the acting command's integrals can be from
    those levels."""

    velocity_level: float
    position_level: float
    deviation_s: float = 0.0
    deviation_s2: float = 0.0

    @classmethod
    def steady(cls, value: float) -> PriorCommand:
        """One command held over the whole horizon."""
        return cls(value, value, 0.0, 0.0)

    @classmethod
    def unknown(cls, low: float, high: float, horizon_s: float) -> PriorCommand:
        """Nothing known but that every command lies in [low, high]."""
        mid, half = 0.5 * (low + high), 0.5 * (high - low)
        return cls(mid, mid, half * horizon_s, 0.5 * half * horizon_s * horizon_s)


class Prediction(NamedTuple):
    """A predicted vertical state (NED) and the bound on its error.

    z_m, vz_mps: the prediction; z_error_m, vz_error_mps: bounds on |true - predicted| (>= 0);
    horizon_s: how far ahead it was predicted.
    """

    z_m: float
    vz_mps: float
    z_error_m: float
    vz_error_mps: float
    horizon_s: float

    @property
    def toward_ceiling(self) -> tuple[float, float]:
        """(z, vz) at the corner of the error box nearest a ceiling: highest and fastest upward (NED)."""
        return self.z_m - self.z_error_m, self.vz_mps - self.vz_error_mps

    @property
    def toward_floor(self) -> tuple[float, float]:
        """(z, vz) at the corner of the error box nearest a floor: lowest and fastest downward (NED)."""
        return self.z_m + self.z_error_m, self.vz_mps + self.vz_error_mps


def predict(z_m: float, vz_mps: float, accel_down_mps2: float, horizon_s: float,
            accel_error_mps2: float = 0.0, z_error_m: float = 0.0, vz_error_mps: float = 0.0) -> Prediction:
    """Carry (z, vz) (NED, m and m/s) forward by `horizon_s` (s, >= 0) at constant NED acceleration
    `accel_down_mps2`, with the error bound of the module docstring. ValueError on non-finite input or a
    negative horizon or error bound."""
    # the sum of finite values is finite unless huge: only then (or with a non-finite one) look at each
    if not math.isfinite(z_m + vz_mps + accel_down_mps2 + horizon_s + accel_error_mps2 + z_error_m + vz_error_mps):
        values = (z_m, vz_mps, accel_down_mps2, horizon_s, accel_error_mps2, z_error_m, vz_error_mps)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"non-finite prediction input: {values!r}")
    if horizon_s < 0.0 or accel_error_mps2 < 0.0 or z_error_m < 0.0 or vz_error_mps < 0.0:
        raise ValueError("horizon and error bounds must be >= 0: "
                         f"{(horizon_s, accel_error_mps2, z_error_m, vz_error_mps)!r}")
    h = horizon_s
    return Prediction(
        z_m=z_m + vz_mps * h + 0.5 * accel_down_mps2 * h * h,
        vz_mps=vz_mps + accel_down_mps2 * h,
        z_error_m=z_error_m + vz_error_mps * h + 0.5 * accel_error_mps2 * h * h,
        vz_error_mps=vz_error_mps + accel_error_mps2 * h,
        horizon_s=h,
    )


class CommandWindow:
    """The commands sent toward the vehicle, by send time (s, any monotonic clock), in input units.

    `record(t, value)` after each send; `prior(now, horizon_s)` is the `PriorCommand` over the commands
    sent in `[now - horizon_s, now]` plus the one acting at the start of that interval (sent before it),
    or None before the first command. Entries older than `keep_s` (s) are forgotten, except the newest.
    """

    def __init__(self, keep_s: float = 2.0, compiled: bool | None = None) -> None:
        if not (math.isfinite(keep_s) and keep_s > 0.0):
            raise ValueError(f"keep_s must be finite and > 0, not {keep_s!r}")
        if compiled and _c_prior is None:
            raise ValueError("the compiled sweep (gateway/safety/_ckernel.c) is not built")
        self.keep_s = keep_s
        self.compiled = PRIOR_IMPL == "compiled" if compiled is None else compiled
        self._sent: deque[tuple[float, float]] = deque()

    def record(self, t_s: float, value: float) -> None:
        """A command with `value` sent at `t_s`. Non-finite values are refused (ValueError)."""
        if not (math.isfinite(t_s) and math.isfinite(value)):
            raise ValueError(f"non-finite command record: t={t_s!r}, value={value!r}")
        sent = self._sent
        sent.append((t_s, value))
        while len(sent) > 1 and sent[1][0] < t_s - self.keep_s:  # the one acting at t - keep stays
            sent.popleft()

    def clear(self) -> None:
        """Forget every command (e.g. when the vehicle leaves external control)."""
        self._sent.clear()

    @property
    def empty(self) -> bool:
        """No command remembered (none recorded yet, or cleared)."""
        return not self._sent

    def prior(self, now_s: float, state_age_s: float, latency_s: float) -> PriorCommand | None:
        """The `PriorCommand` over the horizon from the state's time `now_s - state_age_s` to the new
        command's effect at `now_s + latency_s` (s), a command taking 0..`latency_s` to act (pass the
        filter the same age and `command_latency_s`); None before the first command.

        At each instant the candidates are the commands sent at or before it and replaced no earlier than
        `latency_s` before it: a sweep over the send and expiry times (both increasing) takes their
        largest and smallest values. Before the first command only the first is assumed.

        The sweep runs compiled (gateway/safety/_ckernel.c, `PRIOR_IMPL`) where it was built, with the same
        bits as `prior_python`, the reference.
        """
        if self.compiled:
            r = _c_prior(self._sent, now_s, state_age_s, latency_s)  # type: ignore[misc]
            if r is not NotImplemented:
                return None if r is None else _new_tuple(PriorCommand, r)
        return self.prior_python(now_s, state_age_s, latency_s)

    def prior_python(self, now_s: float, state_age_s: float, latency_s: float) -> PriorCommand | None:
        """`prior` in Python: the reference of the compiled sweep. The largest and smallest candidate are
        kept in two monotonic queues of indices (each command enters and leaves each once), not searched."""
        sent = self._sent
        if not sent:
            return None
        start, end = now_s - state_age_s, now_s + latency_s
        horizon = end - start
        if horizon <= 0.0:
            return PriorCommand.steady(sent[-1][1])
        cut = start - latency_s  # a command sent at or before this acts before the horizon began
        recent: list[tuple[float, float]] = []  # newest first, then reversed
        for entry in reversed(sent):
            recent.append(entry)
            if entry[0] <= cut:  # older ones cannot act in the horizon
                break
        recent.reverse()
        inf = math.inf
        sends = [t for t, _ in recent]
        values = [v for _, v in recent]
        expiries = [t + latency_s for t in sends[1:]]  # replaced at the next send, acting up to latency later
        expiries.append(inf)                           # the newest is never replaced: j stays below len
        sends.append(inf)                              # a sentinel: no next send
        mean1 = mean2 = dev1 = dev2 = 0.0
        # the candidates are [j, i): sent by t (the first one from the start) and not yet expired;
        # tops / bottoms: their indices with decreasing / increasing values, the front the extreme
        tops, bottoms = deque((0,)), deque((0,))
        i, j = 1, 0
        t = start
        while t < end:
            while sends[i] <= t:
                v = values[i]
                while tops and values[tops[-1]] <= v:
                    tops.pop()
                tops.append(i)
                while bottoms and values[bottoms[-1]] >= v:
                    bottoms.pop()
                bottoms.append(i)
                i += 1
            while expiries[j] <= t:
                j += 1
            if i <= j:                                 # no candidate: only with a negative latency
                raise ValueError("max() iterable argument is empty")
            while tops[0] < j:
                tops.popleft()
            while bottoms[0] < j:
                bottoms.popleft()
            top, bottom = values[tops[0]], values[bottoms[0]]
            nxt = sends[i]
            if expiries[j] < nxt:
                nxt = expiries[j]
            if end < nxt:
                nxt = end
            span = nxt - t
            mid, half = 0.5 * (top + bottom), 0.5 * (top - bottom)
            weight = span * (end - t - 0.5 * span)  # int (end - tau) dtau over the piece
            mean1 += mid * span
            mean2 += mid * weight
            if half > 0.0:
                dev1 += half * span
                dev2 += half * span * (end - t)
            t = nxt
        return PriorCommand(mean1 / horizon, mean2 / (0.5 * horizon * horizon), dev1, dev2)
