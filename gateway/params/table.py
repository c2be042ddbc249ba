"""The one table of the gateway's AG_* parameters (`PARAMS`), as data: each is one field of the gateway's
config with a unit, a range, the direction that relaxes safety and a meaning; the range checks the config's
validation calls (`check_ranges`, `check_config`) and the relaxations of one config against another.

Works on any object shaped like `gateway.config.GatewayConfig` (sections as attributes): the config module
imports this one, never the other way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping

from gateway.safety.barriers import GRAVITY_MPS2
from gateway.safety.checks import ConfigError
from gateway.safety.config import BARRIER_FORMS

if TYPE_CHECKING:
    from gateway.config import GatewayConfig

AUTO = "auto"
#: `gateway.fallback`: what replaces a command that cannot be judged (the order is AG_FALLBACK's values).
FALLBACKS = ("hover", "hold", "brake")

#: `params.relax`: who may relax a limit by PARAM_SET: authenticated (signed) links, anyone, or nobody.
RELAX_MODES = ("signed", "any", "never")
#: s, how often the relaxed state is announced (STATUSTEXT WARNING) while it lasts.
#: The config key that bounds AG_CEIL_H (and AG_FLOOR_H).
MAX_CEILING_KEY = "params.max_ceiling_m"

UP, DOWN, CHANGE = "up", "down", "change"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAVLink name, the config field it stands for, how values convert, its range, the
    direction that relaxes safety, and its meaning.

    kind: "real" (the float itself), "bool" (0/1), "enum" (index into `choices`), "floor" (< 0: None),
    "hover" (0: "auto"). lo, hi: inclusive range of a number (real, floor unless None, hover unless auto);
    `hi` may name a config key (MAX_CEILING_KEY) whose value is the bound. relax: UP (a larger PARAM_VALUE
    relaxes: for bools 0 -> 1, for enums a later choice), DOWN (a smaller one relaxes), CHANGE (any change
    relaxes). why: which way relaxes, and why, for people. rule: constraints involving other parameters.
    """

    name: str
    key: str                       # "safety.<field>" or "gateway.<field>"
    kind: str
    unit: str
    lo: float
    hi: float | str
    relax: str
    meaning: str
    why: str
    rule: str = ""
    choices: tuple[str, ...] = ()

    def to_param(self, value: Any) -> float:
        """The float sent in PARAM_VALUE for config value `value`."""
        if self.kind == "bool":
            return 1.0 if value else 0.0
        if self.kind == "enum":
            return float(self.choices.index(value))
        if self.kind == "floor" and value is None:
            return -1.0
        if self.kind == "hover" and not isinstance(value, (int, float)):
            return 0.0
        return float(value)

    def to_config(self, value: float) -> Any:
        """The config value for PARAM_SET value `value` (a finite float32 already made decimal-short).

        Raises ConfigError(self.key, reason) for a value outside the parameter's domain; the range of a
        number is checked by the config's validation (`check_ranges`)."""
        if self.kind in ("bool", "enum"):
            names = ("false", "true") if self.kind == "bool" else self.choices
            if not math.isfinite(value) or value != int(value) or not 0 <= int(value) < len(names):
                options = " or ".join(f"{i} ({n})" for i, n in enumerate(names))
                raise ConfigError(self.key, f"must be {options}, not {value:g}")
            return bool(value) if self.kind == "bool" else names[int(value)]
        if self.kind == "floor" and value < 0.0:
            return None
        if self.kind == "hover" and value == 0.0:
            return AUTO
        return value

    def bound_hi(self, bounds: Mapping[str, float]) -> float | None:
        """The upper bound as a number (None: it names a config key not in `bounds`)."""
        return bounds.get(self.hi) if isinstance(self.hi, str) else self.hi

    def check(self, value: Any, bounds: Mapping[str, float]) -> None:
        """Raise ConfigError(self.key, ...) if config value `value` is outside the range. bools and
        enumerations, None floors and "auto" hover are in range (their domain is the section's check)."""
        if self.kind in ("bool", "enum") or value is None or isinstance(value, str):
            return
        hi = self.bound_hi(bounds)
        if not math.isfinite(value) or value < self.lo or (hi is not None and value > hi):
            top = f"{hi:g}" if hi is not None else "inf"
            where = f" ({self.hi})" if isinstance(self.hi, str) else ""
            unit = f" {self.unit}" if self.unit else ""
            raise ConfigError(self.key, f"must be in [{self.lo:g}, {top}]{unit}{where} ({self.name}), got {value:g}")

    def relaxes(self, old: Any, new: Any) -> bool:
        """True if config value `new` relaxes safety compared with `old`."""
        if self.relax == CHANGE:
            return new != old
        a, b = self.to_param(old), self.to_param(new)
        return b > a if self.relax == UP else b < a

    # ---- for people (the table in docs/parameters.md)
    def range_doc(self) -> str:
        if self.kind == "bool":
            return "0, 1"
        if self.kind == "enum":
            return ", ".join(f"{i} {c}" for i, c in enumerate(self.choices))
        hi = f"`{self.hi}`" if isinstance(self.hi, str) else f"{self.hi:g}"
        text = f"{self.lo:g} .. {hi}"
        if self.kind == "floor":
            text = f"< 0: none; {text}"
        elif self.kind == "hover":
            text = f"0: auto; {text}"
        return text + (f"; {self.rule}" if self.rule else "")

    def relax_doc(self) -> str:
        if self.relax == CHANGE:
            return "any change"
        if self.kind == "bool":
            return "0 → 1" if self.relax == UP else "1 → 0"
        if self.kind == "enum":
            order = self.choices if self.relax == UP else tuple(reversed(self.choices))
            return " → ".join(order)
        if self.kind == "floor":
            return "lower, or none"
        return "raise" if self.relax == UP else "lower"


def _real(name: str, key: str, unit: str, lo: float, hi: float | str, relax: str, meaning: str, why: str,
          rule: str = "") -> ParamSpec:
    return ParamSpec(name, key, "real", unit, lo, hi, relax, meaning, why, rule)


def _switch(name: str, key: str, relax: str, meaning: str, why: str) -> ParamSpec:
    return ParamSpec(name, key, "bool", "", 0.0, 1.0, relax, meaning, why)


def _enum(name: str, key: str, choices: tuple[str, ...], relax: str, meaning: str, why: str) -> ParamSpec:
    return ParamSpec(name, key, "enum", "", 0.0, float(len(choices) - 1), relax, meaning, why, choices=choices)


#: Every parameter, in index order (the index is the position here; names are at most 16 characters).
PARAMS: tuple[ParamSpec, ...] = (
    _real("AG_CEIL_H", "safety.ceiling_height_m", "m", 1.0, MAX_CEILING_KEY, UP,
          "ceiling, height above home the vehicle must stay below",
          "a higher ceiling lets the vehicle climb higher", "> AG_MARGIN"),
    _real("AG_MARGIN", "safety.margin_m", "m", 0.2, 50.0, DOWN,
          "D: the vehicle stays this far below the ceiling (boundary = ceiling - margin)",
          "a smaller margin moves the boundary up, with less room for overshoot", "< AG_CEIL_H"),
    ParamSpec("AG_FLOOR_H", "safety.floor_height_m", "floor", "m", 0.0, MAX_CEILING_KEY, DOWN,
              "floor, height above home the vehicle stays above when airborne and not landing",
              "a lower floor, or none, lets the vehicle sink lower",
              "< AG_CEIL_H; band wider than 2 AG_POS_MARGIN"),
    _real("AG_FLOOR_MARGIN", "safety.floor_margin_m", "m", 0.2, 50.0, DOWN,
          "the vehicle stays this far above the floor", "a smaller margin moves the floor boundary down"),
    _enum("AG_BARRIER", "safety.barrier", BARRIER_FORMS, UP,
          "barrier form: the paper's quadratic (eq. 23) or linear",
          "the linear barrier allows approach speeds up to p1 x, the quadratic p1 x (x + 2D) / (2 (x + D)) "
          "<= p1 x at a distance x from the boundary"),
    _real("AG_ALPHA", "safety.alpha", "1/s^2", 0.01, 2500.0, UP,
          "HOCBF gain alpha (eq. 24; alpha = p1 p2, the roots' product)",
          "a larger alpha loosens the condition (alpha h >= 0 in the safe set): later braking",
          "<= AG_BETA^2 / 4 (eq. 25)"),
    _real("AG_BETA", "safety.beta", "1/s", 0.2, 100.0, DOWN,
          "HOCBF gain beta (eq. 24; beta = p1 + p2, the roots' sum)",
          "a smaller beta loosens the condition while approaching (beta Lf h < 0): later braking",
          ">= 2 sqrt(AG_ALPHA) (eq. 25); root p2 <= AG_FILT_RATE"),
    _switch("AG_ENABLE", "safety.enabled", DOWN, "the altitude filter and every guard judge commands",
            "0 forwards every command unjudged"),
    _switch("AG_MONITOR", "gateway.monitor_only", UP, "monitor only: log what the filter would do, change nothing",
            "1 forwards every command unchanged"),
    _real("AG_FILT_RATE", "gateway.filter_rate_hz", "Hz", 20.0, 1000.0, DOWN,
          "rate at which the held command is re-judged against fresh state and re-sent",
          "a lower rate leaves the vehicle longer on a stale judgement", ">= HOCBF root p2"),
    _real("AG_STATE_TOUT", "gateway.state_timeout", "s", 0.05, 1.0, UP,
          "the vehicle state is fresh only while every value the filter needs is younger",
          "a longer timeout judges commands on older state"),
    _real("AG_CMD_TOUT", "gateway.command_timeout", "s", 0.1, 5.0, UP,
          "client silent this long: the held command turns neutral (still judged, sent) and hold is asked",
          "a longer timeout keeps flying a command its sender stopped sending"),
    ParamSpec("AG_HOVER_THR", "gateway.hover_thrust", "hover", "", 0.05, 0.95, CHANGE,
              "normalised thrust that holds a level vehicle (the filter's thrust model)",
              "either way: higher lets more thrust through near the ceiling, lower starves the fallback "
              "and the floor barrier; auto trusts the vehicle's value"),
    _real("AG_THR_MIN", "safety.thrust_min", "", 0.0, 0.3, UP,
          "lowest normalised thrust the filter may command",
          "a higher minimum takes braking authority away (near hover it cannot stop a climb)", "< AG_THR_MAX"),
    _real("AG_THR_MAX", "safety.thrust_max", "", 0.5, 1.0, UP,
          "highest normalised thrust the filter may command",
          "a higher maximum lets faster climbs reach the barrier"),
    _real("AG_POS_MARGIN", "safety.position_margin_m", "m", 0.0, 10.0, DOWN,
          "position and altitude targets are clamped this far inside the safe band",
          "a smaller margin leaves less room for the vehicle's own overshoot"),
    _real("AG_VEL_GAMMA", "safety.velocity_gamma", "1/s", 0.05, 10.0, UP,
          "first-order barrier gain: vertical speed toward a boundary at most gamma times the distance",
          "a larger gain allows faster approaches"),
    _real("AG_ROBUST_DELTA", "safety.robust_delta_mps2", "m/s^2", 0.0, 5.0, DOWN,
          "bound on unmodelled vertical acceleration (wind, mass error) the barrier is tightened by",
          "a smaller bound covers less disturbance"),
    _switch("AG_BRAKE_AWARE", "safety.braking_aware", DOWN,
            "braking-aware barrier: approach speed at most the speed the vehicle can brake from",
            "0 allows approaches the thrust limits cannot brake"),
    _real("AG_BRAKE_ACCEL", "safety.brake_accel_mps2", "m/s^2", 0.5, GRAVITY_MPS2, UP,
          "deceleration the braking-aware barrier counts on",
          "a larger value assumes harder braking than the vehicle may have (a climb brakes at most at g)"),
    _enum("AG_FALLBACK", "gateway.fallback", FALLBACKS, DOWN,
          "what replaces a command without fresh state or that cannot be judged: hover thrust, also the "
          "vehicle's hold mode, or the thrust that stops the worst-case climb and the hold mode",
          "hover drops the vehicle's own hold mode; hover and hold keep a stale climb's speed"),
    _switch("AG_LAT_PRED", "safety.latency_prediction", CHANGE,
            "latency-aware filter: judge the state predicted to when the command acts (telemetry age + "
            "AG_CMD_LAT)", "either way: 0 judges old telemetry as if it were the vehicle now; 1 predicts from "
            "the commands the gateway sent, which another command source would make optimistic"),
    _real("AG_CMD_LAT", "safety.command_latency_s", "s", 0.0, 1.0, DOWN,
          "bound on the delay from the decision to the thrust acting (link, autopilot, motors); the "
          "measured one is used when larger", "a smaller bound predicts less far ahead"),
)

_BY_NAME: Mapping[str, int] = {p.name: i for i, p in enumerate(PARAMS)}
_BY_KEY: Mapping[str, ParamSpec] = {p.key: p for p in PARAMS}


def spec_for(name: str) -> ParamSpec:
    """The parameter named `name` (KeyError if none)."""
    return PARAMS[_BY_NAME[name]]


def config_value(config: GatewayConfig, key: str) -> Any:
    """The value of `key` ("safety.alpha") in `config`."""
    section, name = key.split(".", 1)
    return getattr(getattr(config, section), name)


def markdown_table(defaults: GatewayConfig) -> str:
    """The table as Markdown (name, config key, unit, range, default in `defaults`, the direction that
    relaxes, meaning), for docs/parameters.md (tools/param_table.py)."""
    rows = ["| parameter | config key | unit | range | default | relaxes | meaning |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for p in PARAMS:
        default = f"{p.to_param(config_value(defaults, p.key)):g}"
        rows.append(f"| `{p.name}` | `{p.key}` | {p.unit or '-'} | {p.range_doc()} | {default} | "
                    f"{p.relax_doc()}: {p.why} | {p.meaning} |")
    return "\n".join(rows) + "\n"



def check_ranges(section: str, values: Any, bounds: Mapping[str, float] | None = None) -> None:
    """Raise ConfigError (naming `section.field`) for the first parameter of `section` ("safety" |
    "gateway") whose value in `values` (that section's dataclass, already type-checked) is out of range.
    `bounds`: values of the config keys a range names (MAX_CEILING_KEY); a bound not given is not checked."""
    b = {} if bounds is None else bounds
    prefix = section + "."
    for spec in PARAMS:
        if spec.key.startswith(prefix):
            spec.check(getattr(values, spec.key[len(prefix):]), b)


def check_config(config: GatewayConfig) -> None:
    """The ranges of every parameter, with the bounds the config sets, and the rules between sections.
    Raises ConfigError naming the key. Called by GatewayConfig's validation."""
    bounds = {MAX_CEILING_KEY: config.params.max_ceiling_m}
    check_ranges("safety", config.safety, bounds)
    check_ranges("gateway", config.gateway, bounds)
    rate = config.gateway.filter_rate_hz
    gains = [("safety.beta", config.safety, "")]
    if config.safety.adaptive:
        gains.append(("safety.adaptive_beta", config.safety.adapted(), " once adapted"))
    for key, safety, when in gains:
        p2 = safety.hocbf_roots[1]
        if p2 > rate:
            raise ConfigError(key, f"the faster HOCBF root p2 = {p2:g} 1/s{when} must not exceed "
                                   f"gateway.filter_rate_hz = {rate:g} Hz (p2 / rate <= 1 between re-judgements)")


# ------------------------------------------------------------------------------------ relaxing

def relaxations(floor: GatewayConfig, config: GatewayConfig) -> list[ParamSpec]:
    """The parameters whose value in `config` relaxes safety compared with `floor` (the config file)."""
    return [p for p in PARAMS if p.relaxes(config_value(floor, p.key), config_value(config, p.key))]


def relaxed_text(floor: GatewayConfig, config: GatewayConfig) -> str:
    """'AG_CEIL_H 20 (file 10), AG_ENABLE 0 (file 1)' for the relaxations of `config` ('' if none)."""
    return ", ".join(f"{p.name} {p.to_param(config_value(config, p.key)):g} "
                     f"(file {p.to_param(config_value(floor, p.key)):g})" for p in relaxations(floor, config))
