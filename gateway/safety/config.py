"""The `safety:` section of the gateway configuration, validated into a frozen dataclass.

Heights in the file are metres above home, positive up, because people think that way. The derived
properties convert them once to NED (z down, metres, relative to home), which is what the filter uses.

Profiles (`safety.profile`). A key the file leaves out takes its profile's value:

* `default` (what a file without `profile` gets): safe over the envelope the gateway is shipped for with
  nothing declared by the user (`DEFAULT_PROFILE`: telemetry 0-150 ms old with loss, command path and
  motors up to 100 ms (the measured TIMESYNC link latency plus 50 ms of motor lag), sensor noise, a vehicle
  up to 20 % lighter with rotors up to 20 % stronger than configured, 3 m/s updraft plus 1 m/s gusts):
  latency-aware prediction over the telemetry's measured age, a braking-aware barrier, a robust margin
  sized for those bounds and the sensor error bounds, adapted once the online hover-thrust estimate has
  converged (`adaptive`, `adapted`: then with faster HOCBF gains, `adaptive_alpha`, `adaptive_beta`). A
  user who knows a tighter envelope (a known vehicle, a fast link) declares it and gets a less conservative
  filter.
* `paper`: the paper's filter exactly (every option off: the dataclass's own defaults), as
  `altguard-paper` and the paper's tests use it.

Constructed directly (`SafetyConfig(...)`), the dataclass's defaults apply: the `paper` profile, the
filter's plain mathematics.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gateway.safety.checks import ConfigError, section_fields
from gateway.safety.robust_margin import DeclaredBounds, robust_delta

BARRIER_FORMS = ("quadratic", "linear")
PROFILES = ("default", "paper")
#: The `default` profile's values for the keys a file leaves out (module docstring); chosen with
#: `altguard-sweep-defaults` (tools/sweep_defaults.py) over the envelope's worst corners. The 0.25 m position
#: clamp (paper: 0.5) holds since the flight guard flies a vehicle it caught to at least 0.5 m below the
#: boundary before it gives the channel back (session 7; session 5's 0.25 m clamp, without that, let scenario
#: 777002707 peak 9.039 m: docs/campaign/README.md).
DEFAULT_PROFILE: dict[str, Any] = {
    "braking_aware": True,
    "brake_accel_mps2": 5.0,
    "latency_prediction": True,
    "command_latency_s": 0.05,
    "actuator_lag_s": 0.05,
    "height_error_m": 0.05,
    "vertical_speed_error_mps": 0.1,
    "declared_mass_error": 0.2,
    "declared_thrust_factor_error": 0.2,
    "declared_updraft_mps": 3.0,
    "declared_gust_mps": 1.0,
    "declared_drag_per_mass_per_m": 0.1714,
    "adaptive": True,
    "adaptive_hover_error": 0.05,
    "adaptive_alpha": 100.0,
    "adaptive_beta": 20.0,
    "flight_guard": True,
    "position_margin_m": 0.25,
}
PROFILE_VALUES: dict[str, dict[str, Any]] = {"default": DEFAULT_PROFILE, "paper": {}}
_BOOLEAN_FIELDS = ("enabled", "braking_aware", "latency_prediction", "adaptive", "flight_guard")
_DECLARED_FIELDS = ("declared_mass_error", "declared_thrust_factor_error", "declared_updraft_mps",
                    "declared_gust_mps", "declared_horizontal_speed_mps", "declared_drag_per_mass_per_m")


@dataclass(frozen=True)
class SafetyConfig:
    """Altitude safety settings (heights positive up, metres above home; accelerations m/s^2).

    Construction validates every value (raising `ConfigError` naming `safety.<field>`), so an instance
    is always usable. Integers are accepted for float fields and stored as floats.
    """

    profile: str = "paper"  # whose values the keys a file leaves out take (module docstring)
    enabled: bool = True
    ceiling_height_m: float = 10.0
    margin_m: float = 1.0  # D: the vehicle stays at least this far below the ceiling
    floor_height_m: float | None = None  # optional floor (active only airborne and not landing)
    floor_margin_m: float = 0.5  # the vehicle stays at least this far above the floor
    barrier: str = "quadratic"  # "quadratic" (paper eq. 23) | "linear"
    alpha: float = 30.0  # HOCBF gains (eq. 24): beta^2 >= 4 alpha (eq. 25)
    beta: float = 11.0
    thrust_min: float = 0.0  # normalised thrust limits, 0..1
    thrust_max: float = 1.0
    braking_aware: bool = False  # limit the approach speed to the braking speed under brake_accel
    brake_accel_mps2: float = 5.0
    robust_delta_mps2: float = 0.0  # bound on unmodelled vertical acceleration
    position_margin_m: float = 0.5  # position targets are clamped this far inside the safe band
    velocity_gamma: float = 1.0  # first-order barrier gain for velocity setpoints, 1/s
    # latency awareness (gateway.safety.prediction): judge the state predicted to when the command acts
    latency_prediction: bool = False  # predict by the state's age + command_latency_s
    command_latency_s: float = 0.0  # bound on the delay from the decision to the thrust acting, s
    actuator_lag_s: float = 0.0  # added to the measured link latency (TIMESYNC): motors and servos, s
    height_error_m: float = 0.0  # bound on the reported height's error (noise), m
    vertical_speed_error_mps: float = 0.0  # bound on the reported vertical speed's error, m/s
    # declared physical bounds (gateway.safety.robust_margin): add their robust_delta to robust_delta_mps2
    declared_mass_error: float = 0.0  # vehicle at most this fraction lighter than modelled, < 1
    declared_thrust_factor_error: float = 0.0  # rotors at most this fraction stronger than modelled
    declared_updraft_mps: float = 0.0  # steady upward wind, m/s
    declared_gust_mps: float = 0.0  # upward vertical gust on top of it, m/s
    declared_horizontal_speed_mps: float = 0.0  # horizontal airspeed near the ceiling, m/s
    declared_drag_per_mass_per_m: float = 0.0  # 0.5 rho S C_D / m of the vehicle, 1/m
    # adaptation (`adapted`): once the vehicle's hover thrust is estimated online, judge with the estimate
    adaptive: bool = False
    adaptive_hover_error: float = 0.1  # bound on the converged estimate's relative error (fraction)
    adaptive_alpha: float = 0.0  # the HOCBF gains once adapted (0: alpha, beta as they are)
    adaptive_beta: float = 0.0
    # the flight guard (gateway.guards.flight_guard): the vehicle flying itself (AUTO, hold modes, GUIDED /
    # OFFBOARD toward a position target) predicted past the boundary: the gateway takes the vertical channel
    flight_guard: bool = False
    flight_guard_decel_mps2: float = 5.0  # the deceleration assumed of the vehicle's own control, m/s^2
    flight_guard_accel_mps2: float = 2.0  # upward acceleration assumed over the prediction horizon, m/s^2
    flight_guard_velocity_gain: float = 1.4  # the vehicle's vertical velocity-loop gain assumed, 1/s

    def __post_init__(self) -> None:
        self._validate()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, prefix: str = "safety") -> SafetyConfig:
        """Build from the parsed YAML section; missing keys take their profile's values (`profile`, default
        "default": module docstring), unknown keys fail.

        `None` (an empty `safety:` section) gives the default profile. Errors name `f"{prefix}.{key}"`.
        """
        kwargs = section_fields(cls, prefix, data)
        profile = kwargs.get("profile", "default")
        if not isinstance(profile, str) or profile not in PROFILES:
            raise ConfigError(f"{prefix}.profile", f"must be one of {', '.join(PROFILES)}, not {profile!r}")
        kwargs = {**PROFILE_VALUES[profile], **kwargs, "profile": profile}
        try:
            return cls(**kwargs)
        except ConfigError as exc:
            raise _with_prefix(exc, prefix) from None

    def replace(self, **changes: Any) -> SafetyConfig:
        """A copy with `changes` applied, validated like `from_dict`."""
        return SafetyConfig.from_dict({**dataclasses.asdict(self), **changes})

    def adapted(self) -> SafetyConfig:
        """The configuration once the vehicle's effective hover thrust is estimated online (the gateway then
        judges with the estimate; `gateway.vehicle.hover`), when `adaptive`: the estimate measures the
        vehicle's thrust effectiveness (mass and thrust factor) and the steady updraft at hover, so the
        declared mass and thrust errors become the estimate's error `adaptive_hover_error`, and the declared
        wind only its variation about the steady updraft the estimate absorbed: a gust of
        sqrt((w + g)^2 - w^2) m/s gives the drag change of a gust g on an updraft w; the HOCBF gains become
        `adaptive_alpha` / `adaptive_beta` when set (the default profile's 100 / 20, p1 = p2 = 10 1/s: with the
        margin that small the barrier may hold the vehicle closer and let it approach faster; before, with
        8.3 m/s^2 of margin, faster gains ask for more braking than the worst vehicle has). It is for the
        thrust the gateway models: the gateway judges acceleration setpoints with the configuration as
        declared (the vehicle flies them on its own hover thrust, and an updraft acts on top of them;
        `AltitudeFilter.reconfigure`'s accel_config). Without `adaptive`: self."""
        if not self.adaptive:
            return self
        w, g = self.declared_updraft_mps, self.declared_gust_mps
        return self.replace(declared_mass_error=self.adaptive_hover_error, declared_thrust_factor_error=0.0,
                            declared_updraft_mps=0.0, declared_gust_mps=math.sqrt((w + g) ** 2 - w * w),
                            alpha=self.adaptive_alpha or self.alpha, beta=self.adaptive_beta or self.beta)

    # ----- derived values, NED (z down, metres relative to home) -----
    @property
    def z_ceiling_ned(self) -> float:
        """NED z of the ceiling (the paper's z_min)."""
        return -self.ceiling_height_m

    @property
    def z_boundary_ned(self) -> float:
        """NED z of the ceiling-side edge of the safe set: height ceiling - margin."""
        return -(self.ceiling_height_m - self.margin_m)

    @property
    def z_floor_ned(self) -> float | None:
        """NED z of the floor, or None without a floor."""
        return None if self.floor_height_m is None else -self.floor_height_m

    @property
    def z_floor_boundary_ned(self) -> float | None:
        """NED z of the floor-side edge of the safe set: height floor + floor_margin, or None."""
        return None if self.floor_height_m is None else -(self.floor_height_m + self.floor_margin_m)

    @property
    def declared_bounds(self) -> DeclaredBounds:
        """The declared physical bounds (the `declared_*` fields)."""
        return DeclaredBounds(self.declared_mass_error, self.declared_thrust_factor_error,
                              self.declared_updraft_mps, self.declared_gust_mps,
                              self.declared_horizontal_speed_mps, self.declared_drag_per_mass_per_m)

    @property
    def effective_robust_delta_mps2(self) -> float:
        """The filter's bound on unmodelled vertical acceleration, m/s^2: robust_delta_mps2 plus the
        robust delta of the declared bounds (0 when none are declared)."""
        return self.robust_delta_mps2 + robust_delta(self.declared_bounds)

    @property
    def hocbf_roots(self) -> tuple[float, float]:
        """(p1, p2), p1 <= p2: the negated roots of s^2 + beta s + alpha (beta = p1 + p2, alpha = p1 p2)."""
        disc = math.sqrt(max(self.beta * self.beta - 4.0 * self.alpha, 0.0))
        return (self.beta - disc) / 2.0, (self.beta + disc) / 2.0

    # ----- validation -----
    def _validate(self) -> None:
        for name in _BOOLEAN_FIELDS:
            if not isinstance(getattr(self, name), bool):
                _fail(name, f"must be true or false, not {getattr(self, name)!r}")
        for f in dataclasses.fields(self):
            if f.name in _BOOLEAN_FIELDS or f.name in ("barrier", "profile"):
                continue
            value = getattr(self, f.name)
            if value is None and f.name == "floor_height_m":
                continue
            object.__setattr__(self, f.name, _finite_float(f.name, value))
        if not isinstance(self.profile, str) or self.profile not in PROFILES:
            _fail("profile", f"must be one of {', '.join(PROFILES)}, not {self.profile!r}")
        if not isinstance(self.barrier, str) or self.barrier not in BARRIER_FORMS:
            _fail("barrier", f"must be one of {', '.join(BARRIER_FORMS)}, not {self.barrier!r}")

        for name in ("ceiling_height_m", "margin_m", "floor_margin_m", "alpha", "beta",
                     "brake_accel_mps2", "velocity_gamma", "flight_guard_decel_mps2", "flight_guard_velocity_gain"):
            if getattr(self, name) <= 0.0:
                _fail(name, f"must be > 0, not {getattr(self, name)}")
        if not 0.0 <= self.adaptive_hover_error < 1.0:
            _fail("adaptive_hover_error", f"must be in [0, 1), not {self.adaptive_hover_error}")
        for name in ("robust_delta_mps2", "position_margin_m", "command_latency_s", "actuator_lag_s", "height_error_m",
                     "flight_guard_accel_mps2", "adaptive_alpha", "adaptive_beta",
                     "vertical_speed_error_mps", *_DECLARED_FIELDS):
            if getattr(self, name) < 0.0:
                _fail(name, f"must be >= 0, not {getattr(self, name)}")
        if self.declared_mass_error >= 1.0:
            _fail("declared_mass_error", f"must be below 1, not {self.declared_mass_error}")
        if self.beta * self.beta < 4.0 * self.alpha:
            _fail("beta", f"beta^2 = {self.beta ** 2:g} < 4 alpha = {4 * self.alpha:g}: "
                          "s^2 + beta s + alpha must have real negative roots (paper eq. 25)")
        a_alpha, a_beta = self.adaptive_alpha or self.alpha, self.adaptive_beta or self.beta
        if a_beta * a_beta < 4.0 * a_alpha:
            _fail("adaptive_beta", f"beta^2 = {a_beta ** 2:g} < 4 alpha = {4 * a_alpha:g} once adapted "
                                   "(adaptive_alpha, adaptive_beta; 0 takes alpha, beta)")
        if self.margin_m >= self.ceiling_height_m:
            _fail("margin_m", f"must be below ceiling_height_m ({self.ceiling_height_m:g}): "
                              "home would be outside the safe set")
        if not 0.0 <= self.thrust_min < 1.0:
            _fail("thrust_min", f"must be in [0, 1), not {self.thrust_min}")
        if not 0.0 < self.thrust_max <= 1.0:
            _fail("thrust_max", f"must be in (0, 1], not {self.thrust_max}")
        if self.thrust_min >= self.thrust_max:
            _fail("thrust_min", f"must be below thrust_max ({self.thrust_max:g}), not {self.thrust_min:g}")
        if self.floor_height_m is not None:
            top = self.ceiling_height_m - self.margin_m
            bottom = self.floor_height_m + self.floor_margin_m
            if self.floor_height_m >= self.ceiling_height_m:
                _fail("floor_height_m", f"must be below ceiling_height_m ({self.ceiling_height_m:g})")
            if bottom >= top:
                _fail("floor_height_m", f"safe band is empty: floor + floor_margin = {bottom:g} m is not "
                                        f"below ceiling - margin = {top:g} m")
            if top - bottom <= 2.0 * self.position_margin_m:
                _fail("floor_height_m", f"safe band ({top - bottom:g} m) must be wider than "
                                        f"2 * position_margin_m ({2 * self.position_margin_m:g} m)")


def _fail(name: str, reason: str) -> None:
    raise ConfigError(f"safety.{name}", reason)


def _finite_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(name, f"must be a number, not {value!r}")
    result = float(value)
    if not math.isfinite(result):
        _fail(name, f"must be finite, not {value!r}")
    return result


def _with_prefix(exc: ConfigError, prefix: str) -> ConfigError:
    if prefix == "safety":
        return exc
    return ConfigError(prefix + exc.key[len("safety"):], exc.reason)
