"""The world around the simulated vehicle: link latency, jitter and loss, sensor noise, vertical gusts.

Configured by the `world:` section of config/bicopter.yaml (every effect defaults to zero: the ideal
loop). Frames and units: NED (z down; an updraft is a negative NED wind z), metres, seconds, radians.
Every random draw comes from the `random.Random` passed in (seeded by `world.seed` in the simulator), so a
run is reproducible.

* `DelayLine`: a link direction. Each item is lost with probability `loss`, else delivered after
  `latency_s` plus a jitter uniform in [0, `jitter_s`], in the order sent (a radio link does not reorder),
  so no item is ever later than `latency_s + jitter_s` after the one before it was due. Two effects for
  other networks, off by default: `duplicate` (probability that a delivered item is delivered twice, the
  copy with a jitter of its own) and `reorder` (each item keeps its own delay, so jitter reorders).
* `ImpairedEndpoint`: wraps the simulator's UDP endpoint with one `DelayLine` per direction: frames the
  vehicle sends (telemetry, acks) and datagrams it receives (commands).
* `SensorNoise`: what the vehicle reports of its height, vertical speed and attitude carries a
  first-order Gauss-Markov error (white when `correlation_s` is 0) of the given standard deviation,
  clipped at 3 sigma (an estimator's error is bounded, and a declared bound must be able to hold).
* `VerticalGust`: a steady updraft plus a first-order Gauss-Markov (coloured-noise) vertical gust of
  standard deviation `gust_mps` and correlation time `gust_correlation_s`, clipped at 3 sigma.
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

CLIP_SIGMA = 3.0  # Gauss-Markov processes are clipped at this many standard deviations


@dataclass(frozen=True)
class WorldConfig:
    """The `world:` section (seconds, metres, m/s, radians; probabilities 0..1). Validated on construction."""

    telemetry_latency_s: float = 0.0  # fixed delay of every frame the vehicle sends
    telemetry_jitter_s: float = 0.0  # extra delay, uniform in [0, this]
    telemetry_loss: float = 0.0  # probability that a frame the vehicle sends is lost
    command_latency_s: float = 0.0  # the same for every datagram the vehicle receives
    command_jitter_s: float = 0.0
    command_loss: float = 0.0
    height_noise_m: float = 0.0  # standard deviation of the reported height's error
    vertical_speed_noise_mps: float = 0.0  # ... of the reported vertical speed's error
    attitude_noise_rad: float = 0.0  # ... of the reported roll, pitch and yaw errors
    noise_correlation_s: float = 0.0  # correlation time of the sensor errors (0: white)
    updraft_mps: float = 0.0  # steady upward wind
    gust_mps: float = 0.0  # standard deviation of the vertical gust
    gust_correlation_s: float = 1.0  # its correlation time, > 0
    seed: int = 0  # of the world's random draws

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "seed":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ValueError(f"world.seed: must be an integer, not {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0.0:
                raise ValueError(f"world.{f.name}: must be a finite number >= 0, not {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("telemetry_loss", "command_loss"):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"world.{name}: must be below 1, not {getattr(self, name)}")
        if self.gust_correlation_s <= 0.0:
            raise ValueError(f"world.gust_correlation_s: must be > 0, not {self.gust_correlation_s}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> WorldConfig:
        """From the parsed YAML section (None: defaults); unknown keys are refused."""
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ValueError("world: must be a mapping")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"world: unknown keys {sorted(unknown)} (known: {', '.join(sorted(known))})")
        return cls(**dict(data))

    @property
    def impairs_link(self) -> bool:
        """True when either link direction delays or loses anything."""
        return any((self.telemetry_latency_s, self.telemetry_jitter_s, self.telemetry_loss,
                    self.command_latency_s, self.command_jitter_s, self.command_loss))

    @property
    def noisy(self) -> bool:
        """True when the reported state carries an error."""
        return any((self.height_noise_m, self.vertical_speed_noise_mps, self.attitude_noise_rad))

    @property
    def windy(self) -> bool:
        """True when there is an updraft or a gust."""
        return self.updraft_mps > 0.0 or self.gust_mps > 0.0


class DelayLine:
    """One link direction (module docstring). Times in seconds on any clock, passed in."""

    def __init__(self, latency_s: float, jitter_s: float, loss: float, rng: random.Random,
                 duplicate: float = 0.0, reorder: bool = False) -> None:
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.loss = loss
        self.duplicate = duplicate
        self.reorder = reorder
        self._rng = rng
        self._queue: deque[tuple[float, Any]] = deque()
        self._last_due = -math.inf
        self.sent = 0
        self.lost = 0
        self.duplicated = 0

    def push(self, t: float, item: Any) -> bool:
        """Send `item` at `t`; False when the link lost it."""
        self.sent += 1
        if self.loss > 0.0 and self._rng.random() < self.loss:
            self.lost += 1
            return False
        self._enqueue(t, item)
        if self.duplicate > 0.0 and self._rng.random() < self.duplicate:
            self.duplicated += 1
            self._enqueue(t, item)
        return True

    def _enqueue(self, t: float, item: Any) -> None:
        due = t + self.latency_s + (self._rng.random() * self.jitter_s if self.jitter_s > 0.0 else 0.0)
        if not self.reorder:
            if due < self._last_due:
                due = self._last_due
            self._last_due = due
            self._queue.append((due, item))
            return
        queue = self._queue                       # kept sorted by due time (stable for equal times)
        i = len(queue)
        while i > 0 and queue[i - 1][0] > due:
            i -= 1
        queue.insert(i, (due, item))

    def pop_due(self, t: float) -> list[Any]:
        """Every item due at or before `t`, in the order due (the order sent, unless `reorder`)."""
        queue = self._queue
        out = []
        while queue and queue[0][0] <= t:
            out.append(queue.popleft()[1])
        return out

    @property
    def next_due(self) -> float:
        """When the first item in flight is due (inf: none)."""
        return self._queue[0][0] if self._queue else math.inf

    @property
    def pending(self) -> int:
        """Items in flight."""
        return len(self._queue)


class _Endpoint(Protocol):
    spec: Any
    peers: dict

    def fileno(self) -> int: ...
    def receive(self) -> list[tuple[bytes, tuple[str, int]]]: ...
    def send(self, frame: bytes) -> None: ...
    def close(self) -> None: ...


class ImpairedEndpoint:
    """`sim_vehicle.mavlink_io.UdpEndpoint` seen through the world's link: frames sent go out when their
    downlink delay is over (call `service()` often: the simulator does every loop), datagrams received
    are handed over when their uplink delay is over. `clock` gives seconds (default: time.monotonic)."""

    def __init__(self, endpoint: _Endpoint, world: WorldConfig, rng: random.Random,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.endpoint = endpoint
        self.down = DelayLine(world.telemetry_latency_s, world.telemetry_jitter_s, world.telemetry_loss, rng)
        self.up = DelayLine(world.command_latency_s, world.command_jitter_s, world.command_loss, rng)
        self._clock = clock

    @property
    def spec(self) -> Any:
        return self.endpoint.spec

    @property
    def peers(self) -> dict:
        return self.endpoint.peers

    @property
    def tx_errors(self) -> int:
        return self.endpoint.tx_errors  # type: ignore[attr-defined]

    def fileno(self) -> int:
        return self.endpoint.fileno()

    def send(self, frame: bytes) -> None:
        self.down.push(self._clock(), frame)
        self.service()

    def receive(self) -> list[tuple[bytes, tuple[str, int]]]:
        now = self._clock()
        for item in self.endpoint.receive():
            self.up.push(now, item)
        return self.up.pop_due(now)

    @property
    def input_pending(self) -> bool:
        """True while received datagrams are still in flight (poll again even if the socket is quiet)."""
        return self.up.pending > 0

    def service(self) -> None:
        """Send every frame whose delay is over."""
        for frame in self.down.pop_due(self._clock()):
            self.endpoint.send(frame)

    def close(self) -> None:
        self.endpoint.close()


_TWOPI = random.TWOPI
_sqrt, _log, _cos, _sin = math.sqrt, math.log, math.cos, math.sin


def _gauss_written_out(rng: random.Random) -> float:
    """`rng.gauss(0.0, 1.0)` as `_GaussMarkov.advance` writes it out (CPython's algorithm)."""
    z = rng.gauss_next
    rng.gauss_next = None
    if z is None:
        x2pi = rng.random() * _TWOPI
        g2rad = _sqrt(-2.0 * _log(1.0 - rng.random()))
        z = _cos(x2pi) * g2rad
        rng.gauss_next = _sin(x2pi) * g2rad
    return 0.0 + z * 1.0


def _same_gauss() -> bool:
    a, b = random.Random(20261224), random.Random(20261224)
    return all(a.gauss(0.0, 1.0) == _gauss_written_out(b) for _ in range(9)) and a.random() == b.random()


_GAUSS_INLINE = _same_gauss()                  # this Python's gauss is the one written out

try:                                           # the step compiled (sim_vehicle/_cstep.c), bit-equal
    from sim_vehicle._cstep import gauss_markov as _gauss_markov
except ImportError:                            # not built (or an older build without it)
    _gauss_markov = None
#: which Gauss-Markov step `_GaussMarkov.advance` runs on a plain Random: "compiled" or "python" (as the
#: physics step: ALTGUARD_SIM_STEP=python runs all in Python)
GAUSS_MARKOV_IMPL = ("compiled" if _gauss_markov is not None and _GAUSS_INLINE
                     and os.environ.get("ALTGUARD_SIM_STEP") != "python" else "python")


class _GaussMarkov:
    """x' = -x / tau + white noise, stationary standard deviation sigma, exact steps, clipped at 3 sigma;
    tau = 0: independent draws."""

    def __init__(self, sigma: float, tau_s: float, rng: random.Random) -> None:
        self.sigma = sigma
        self.tau_s = tau_s
        self._rng = rng
        self.value = 0.0 if sigma == 0.0 else self._clip(rng.gauss(0.0, sigma))
        self._dt = -1.0
        self._keep = 0.0
        self._kick = sigma
        # a plain Random (not a subclass that draws otherwise) whose gauss is CPython's (inlined in `advance`)
        self._plain_rng = _GAUSS_INLINE and type(rng) is random.Random
        self._compiled = self._plain_rng and GAUSS_MARKOV_IMPL == "compiled"

    def _clip(self, x: float) -> float:
        limit = CLIP_SIGMA * self.sigma
        return limit if x > limit else (-limit if x < -limit else x)

    def advance(self, dt: float) -> float:
        """The value `dt` seconds (>= 0) later."""
        if self.sigma == 0.0:
            return 0.0
        if self.tau_s == 0.0:
            self.value = self._clip(self._rng.gauss(0.0, self.sigma))
            return self.value
        if dt != self._dt:
            self._dt = dt
            self._keep = math.exp(-dt / self.tau_s)
            self._kick = self.sigma * math.sqrt(max(0.0, 1.0 - self._keep * self._keep))
        rng = self._rng
        if self._compiled:           # the step compiled (sim_vehicle/_cstep.c: the same draws and arithmetic)
            self.value = _gauss_markov(rng, self.value, self._keep, self._kick, CLIP_SIGMA * self.sigma)
            return self.value
        if self._plain_rng:          # `rng.gauss(0.0, 1.0)`, inline (CPython's, the same draws and arithmetic)
            z = rng.gauss_next
            rng.gauss_next = None
            if z is None:
                random_ = rng.random
                x2pi = random_() * _TWOPI
                g2rad = _sqrt(-2.0 * _log(1.0 - random_()))
                z = _cos(x2pi) * g2rad
                rng.gauss_next = _sin(x2pi) * g2rad
            x = self._keep * self.value + self._kick * (0.0 + z * 1.0)
        else:
            x = self._keep * self.value + self._kick * rng.gauss(0.0, 1.0)
        limit = CLIP_SIGMA * self.sigma                   # `_clip(x)`, inline (the gust: every physics step)
        self.value = limit if x > limit else (-limit if x < -limit else x)
        return self.value


class SensorNoise:
    """The error on the reported height, vertical speed and attitude (module docstring)."""

    def __init__(self, world: WorldConfig, rng: random.Random) -> None:
        tau = world.noise_correlation_s
        self._z = _GaussMarkov(world.height_noise_m, tau, rng)
        self._vz = _GaussMarkov(world.vertical_speed_noise_mps, tau, rng)
        self._att = [_GaussMarkov(world.attitude_noise_rad, tau, rng) for _ in range(3)]
        self._t = -math.inf

    def reported(self, state: tuple[float, ...], t: float) -> tuple[float, ...]:
        """The 12-element state (sim_vehicle.model order) as reported at time `t` (s): z (height), vz,
        roll, pitch and yaw with their errors; the rest as it is."""
        dt = 0.0 if self._t == -math.inf else max(0.0, t - self._t)
        self._t = t
        s = list(state)
        s[2] += self._z.advance(dt)
        s[5] += self._vz.advance(dt)
        roll, pitch, yaw = self._att
        s[6] += roll.advance(dt)
        s[7] += pitch.advance(dt)
        s[8] += yaw.advance(dt)
        return tuple(s)


class VerticalGust:
    """Steady updraft plus a coloured-noise vertical gust (module docstring)."""

    def __init__(self, world: WorldConfig, rng: random.Random) -> None:
        self.updraft_mps = world.updraft_mps
        self._gust = _GaussMarkov(world.gust_mps, world.gust_correlation_s, rng)

    def wind_ned(self, dt: float) -> tuple[float, float, float]:
        """The wind (NED, m/s) after advancing the gust by `dt` seconds: (0, 0, -(updraft + gust))."""
        return 0.0, 0.0, -(self.updraft_mps + self._gust.advance(dt))


class SimWorld:
    """The world around a running `sim-vehicle`: the link (the vehicle's endpoint is wrapped in an
    `ImpairedEndpoint`), the noise on what it reports (`vehicle.reported_state`), the gust (the model's
    `wind_ned`, set before every step). `autopilot` is a `sim_vehicle.autopilot.Autopilot`, `vehicle` its
    `sim_vehicle.mavlink_io.MavlinkVehicle`; draws come from `random.Random(config.seed)`."""

    def __init__(self, config: WorldConfig, autopilot: Any, vehicle: Any) -> None:
        rng = random.Random(config.seed)
        self.link: ImpairedEndpoint | None = None
        if config.impairs_link:
            self.link = ImpairedEndpoint(vehicle.endpoint, config, rng, clock=vehicle.machine.monotonic)
            vehicle.endpoint = self.link
        if config.noisy:
            noise = SensorNoise(config, rng)
            vehicle.reported_state = lambda: noise.reported(autopilot.state, autopilot.time_s)
        self._gust = VerticalGust(config, rng) if config.windy else None
        self.windy = self._gust is not None      # False: `before_step` has nothing to do
        self._model = autopilot.model
        self._dt = autopilot.dt

    def before_step(self) -> None:
        """Blow the gust for the next physics step."""
        if self._gust is not None:
            self._model.wind_ned = self._gust.wind_ned(self._dt)

    def service(self) -> None:
        """Send the frames whose link delay is over."""
        if self.link is not None:
            self.link.service()

    @property
    def input_pending(self) -> bool:
        """True while received datagrams are still in flight."""
        return self.link is not None and self.link.input_pending
