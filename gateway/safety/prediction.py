"""Latency-aware prediction of the vertical state: where the vehicle will be when a command takes effect.

Frames and units: NED (z down, metres relative to home; height = -z), velocities m/s, accelerations
m/s^2 (NED, positive down), times in seconds. Pure computation: no I/O, no clock (times are passed in).

The gateway judges a command against telemetry that is `state_age_s` old, and the command reaches the
motors up to `command_latency_s` later. Over that horizon `H = state_age_s + command_latency_s` the
vehicle flies the commands already sent. `predict` carries the measured height and vertical speed
forward with the last commanded acceleration `a`:

    z(H) = z + vz H + a H^2 / 2,        vz(H) = vz + a H,

which is exact when the acceleration is constant over the horizon. When the real acceleration differs
from `a` by at most `accel_error_mps2` (unmodelled disturbance, and the spread of the commands that may
still be acting) and the measured state is off by at most `z_error_m` / `vz_error_mps` (sensor noise),
the prediction is off by at most

    |dz| <= z_error + vz_error H + accel_error H^2 / 2,        |dvz| <= vz_error + accel_error H.

`Prediction.toward_ceiling` / `toward_floor` are the corners of that box closest to each obstacle: the
filter judges the ceiling at the first and the floor at the second, which widens its margin by the
error bound.

`CommandWindow` remembers the commands the gateway sent (time, value in the filter's input units) and
gives the `PriorCommand` for a horizon: the last one and the range of those that may still be acting.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple


class PriorCommand(NamedTuple):
    """The commands the vehicle may be acting on, in the filter's input units (normalised thrust 0..1 or
    NED acceleration m/s^2): `last`, the one sent most recently; `low` <= `last` <= `high`, the range of
    every command sent within the prediction horizon (which one acts depends on the path delay)."""

    last: float
    low: float
    high: float

    @classmethod
    def steady(cls, value: float) -> PriorCommand:
        """One command held over the whole horizon."""
        return cls(value, value, value)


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
    values = (z_m, vz_mps, accel_down_mps2, horizon_s, accel_error_mps2, z_error_m, vz_error_mps)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"non-finite prediction input: {values!r}")
    if horizon_s < 0.0 or accel_error_mps2 < 0.0 or z_error_m < 0.0 or vz_error_mps < 0.0:
        raise ValueError(f"horizon and error bounds must be >= 0: {values[3:]!r}")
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

    def __init__(self, keep_s: float = 2.0) -> None:
        if not (math.isfinite(keep_s) and keep_s > 0.0):
            raise ValueError(f"keep_s must be finite and > 0, not {keep_s!r}")
        self.keep_s = keep_s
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

    def prior(self, now_s: float, horizon_s: float) -> PriorCommand | None:
        """The last command and the range of those that may act within `horizon_s` before `now_s`."""
        if not self._sent:
            return None
        start = now_s - horizon_s
        last = self._sent[-1][1]
        low = high = last
        for t, value in reversed(self._sent):
            if value < low:
                low = value
            elif value > high:
                high = value
            if t <= start:  # this one was acting when the horizon began: older ones no longer do
                break
        return PriorCommand(last, low, high)
