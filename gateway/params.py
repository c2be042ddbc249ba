"""The gateway's settings as a MAVLink PARAM server, and the one table of its AG_* parameters.

The table (`PARAMS`). Every AG_* parameter is one field of `GatewayConfig` (`safety.*` or `gateway.*`)
with a unit, a sane range, the direction that relaxes safety and a meaning. The range is checked by the
config's own validation (`check_ranges`, called by `gateway.config`), so the YAML file, the persisted
overrides and a PARAM_SET are held to the same numbers. `tools/param_table.py` renders the table into
docs/parameters.md.

Authority. A PARAM_SET that relaxes safety (the parameter's `relax` direction: disabling the filter,
monitor-only, a higher ceiling, smaller margins, ...) is refused unless it came over an authenticated link
(MAVLink 2 signing) or the config allows it: `params.relax: signed` (default: authenticated links only),
`any`, or `never`. Tightening is always allowed. A refused set is answered with a PARAM_VALUE carrying
the unchanged value (so MAVProxy and MAVSDK see it did not take) and a STATUSTEXT saying why.

The config file is the floor. Persisted overrides (the param file) that would relax the config file's
value, or that are not AG_* parameters, are ignored at load with a warning (`load_overrides`: a log
line; `ParamServer.start_reply`: STATUSTEXT); an accepted relaxing set is applied live but not
persisted. Any relaxation in force (a value more permissive than the config file's) is the "relaxed
state": `ParamServer.relaxed` names the parameters, `ParamServer.relaxed_status` is the status-line
text, and `ParamServer.announcement` is the STATUSTEXT WARNING to repeat every
`RELAXED_ANNOUNCE_PERIOD_S`.

The PARAM protocol. The gateway's component (sysid of the vehicle, compid 191) answers
PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET for the parameters in `PARAMS`. A set builds the new
config with the same validation as the config file, so a value the file would refuse is refused here too:
the answer is a PARAM_VALUE with the old value and a STATUSTEXT saying why. An accepted value is applied
live (`config_setter(new_config)`) and persisted to a YAML overrides file (`persist_path`) that
`load_overrides` applies at the next start.

Encoding. Every parameter is sent as MAV_PARAM_TYPE_REAL32 (9), including enumerations and booleans,
whose values are the integers 0.0, 1.0, ... as floats. The reason: GCSs choose how to decode integer
parameter types per *vehicle*, not per component. MAVProxy (1.8.75, `handle_px4_param_value`) decodes
INT32/UINT8 bytewise when the system's autopilot is PX4 and as a C cast otherwise, and QGC likewise
follows the autopilot's encoding; an integer-typed parameter of the gateway would therefore read wrong
under one of the two autopilots. REAL32 is decoded identically by every GCS and pymavlink. A PARAM_SET
that arrives with an integer type anyway is accepted in either encoding: an integral float value is taken
as a C cast (ArduPilot style), any other value is read bytewise (PX4 style). Whatever the type, a value
whose four bytes read as a float are not finite (NaN, inf: also an INT32 whose bytes are a NaN, which
bytewise would read as about 2.1e9) is refused.

Special values (MAVLink parameters are floats, so these are numbers):
* `AG_FLOOR_H` < 0: no floor (`safety.floor_height_m: null`); read back as -1.
* `AG_HOVER_THR` = 0: automatic hover thrust (`gateway.hover_thrust: auto`: read MPC_THR_HOVER /
  MOT_THST_HOVER from the vehicle).

Dependent values. Some checks involve two parameters, and each set is validated against the values in
force, so the order matters:
* `AG_ALPHA` / `AG_BETA` (beta^2 >= 4 alpha): to raise alpha, raise beta first; to lower beta, lower
  alpha first. Example, 30/11 -> 60/16: set AG_BETA 16, then AG_ALPHA 60 (raising alpha relaxes).
* `AG_MARGIN` < `AG_CEIL_H`: raise the ceiling before the margin, lower the margin before the ceiling.
* `AG_THR_MIN` < `AG_THR_MAX`; floor + floor margin below ceiling - margin (with room for twice the
  position margin): move the limit that makes room first.
* The faster HOCBF root (from `AG_ALPHA`, `AG_BETA`) at most `AG_FILT_RATE`.

From MAVProxy (1.8.75): parameters are kept per (system, component), and `param set` goes to the
current target, so address component 191 first: `vehicle 1:191` (sets target_system/target_component on
every link), `param fetch` (needed once: `param set` refuses a name it has not fetched; MAVLink-FTP is
NAKed by the gateway, so the PARAM protocol is used at once), `param set AG_CEIL_H 8`, `param show AG_*`;
`vehicle 1:1` goes back to the autopilot. A refused value is echoed with the old value, which MAVProxy
retries twice and then reports as "Failed to set ... (invalid returned value ...)", after the reason in
STATUSTEXT ("AP: altguard: AG_ALPHA 40 rejected: ..."). `set target_component 191` works too but takes
effect on the next message from that component.

Messages (MAVLink common): PARAM_REQUEST_READ 20, PARAM_REQUEST_LIST 21, PARAM_VALUE 22, PARAM_SET 23.
A request is ours when its target_system is the gateway's system (or 0, or the system is not known yet)
and its target_component is 191 or 0 (broadcast). Unknown names and out-of-range indices get no answer,
as PX4 does; with target_component 0 the autopilot answers those itself.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import errno
import os
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

import yaml

from gateway.mavlink import messages
from gateway.safety.barriers import GRAVITY_MPS2
from gateway.safety.config import ConfigError
from gateway.textfile import parse_yaml, read_text_file

if TYPE_CHECKING:
    from gateway.config import GatewayConfig

log = logging.getLogger(__name__)

MAV_COMP_ID_ONBOARD_COMPUTER = messages.MAV_COMP_ID_ONBOARD_COMPUTER

MSG_PARAM_REQUEST_READ = messages.PARAM_REQUEST_READ
MSG_PARAM_REQUEST_LIST = messages.PARAM_REQUEST_LIST
MSG_PARAM_VALUE = messages.PARAM_VALUE
MSG_PARAM_SET = messages.PARAM_SET
HANDLED_MSGIDS = (MSG_PARAM_REQUEST_READ, MSG_PARAM_REQUEST_LIST, MSG_PARAM_SET)

MAV_PARAM_TYPE_UINT8 = messages.dialect.MAV_PARAM_TYPE_UINT8
MAV_PARAM_TYPE_INT8 = messages.dialect.MAV_PARAM_TYPE_INT8
MAV_PARAM_TYPE_UINT16 = messages.dialect.MAV_PARAM_TYPE_UINT16
MAV_PARAM_TYPE_INT16 = messages.dialect.MAV_PARAM_TYPE_INT16
MAV_PARAM_TYPE_UINT32 = messages.dialect.MAV_PARAM_TYPE_UINT32
MAV_PARAM_TYPE_INT32 = messages.dialect.MAV_PARAM_TYPE_INT32
MAV_PARAM_TYPE_REAL32 = messages.MAV_PARAM_TYPE_REAL32

SEVERITY_WARNING = messages.SEVERITY_WARNING
SEVERITY_INFO = messages.SEVERITY_INFO

_PARAM_VALUE = struct.Struct("<fHH16sB")         # param_value, param_count, param_index, param_id, param_type
_PARAM_SET = struct.Struct("<fBB16sB")           # param_value, target_system, target_component, param_id, param_type
_PARAM_REQUEST_READ = struct.Struct("<hBB16s")   # param_index, target_system, target_component, param_id
_PARAM_REQUEST_LIST = struct.Struct("<BB")       # target_system, target_component
_F32 = struct.Struct("<f")

AUTO = "auto"

#: `params.relax`: who may relax a limit by PARAM_SET: authenticated (signed) links, anyone, or nobody.
RELAX_MODES = ("signed", "any", "never")
#: s, how often the relaxed state is announced (STATUSTEXT WARNING) while it lasts.
RELAXED_ANNOUNCE_PERIOD_S = 60.0
MAX_TEXT = 480                     # characters of one reply STATUSTEXT (sent in chunks clients reassemble)
#: The config key that bounds AG_CEIL_H (and AG_FLOOR_H).
MAX_CEILING_KEY = "params.max_ceiling_m"

UP, DOWN, CHANGE = "up", "down", "change"


# ------------------------------------------------------------------------------------ the table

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
    _enum("AG_BARRIER", "safety.barrier", ("quadratic", "linear"), UP,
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
    _enum("AG_FALLBACK", "gateway.fallback", ("hover", "hold", "brake"), DOWN,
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


# ------------------------------------------------------------------------------------ ranges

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
    p2 = config.safety.hocbf_roots[1]
    rate = config.gateway.filter_rate_hz
    if p2 > rate:
        raise ConfigError("safety.beta", f"the faster HOCBF root p2 = {p2:g} 1/s must not exceed "
                                         f"gateway.filter_rate_hz = {rate:g} Hz (p2 / rate <= 1 between re-judgements)")


# ------------------------------------------------------------------------------------ relaxing

def relaxations(floor: GatewayConfig, config: GatewayConfig) -> list[ParamSpec]:
    """The parameters whose value in `config` relaxes safety compared with `floor` (the config file)."""
    return [p for p in PARAMS if p.relaxes(config_value(floor, p.key), config_value(config, p.key))]


def relaxed_text(floor: GatewayConfig, config: GatewayConfig) -> str:
    """'AG_CEIL_H 20 (file 10), AG_ENABLE 0 (file 1)' for the relaxations of `config` ('' if none)."""
    return ", ".join(f"{p.name} {p.to_param(config_value(config, p.key)):g} "
                     f"(file {p.to_param(config_value(floor, p.key)):g})" for p in relaxations(floor, config))


def split_overrides(floor: GatewayConfig, overrides: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    """(kept, ignored) of overrides {"safety.alpha": 40.0, ...} read from a param file: kept are AG_*
    parameter values that do not relax `floor` (the config file); ignored maps every other key to why."""
    kept: dict[str, Any] = {}
    ignored: dict[str, str] = {}
    for key, value in overrides.items():
        spec = _BY_KEY.get(key)
        if spec is None:
            ignored[key] = "not an AG_* parameter"
            continue
        base = config_value(floor, key)
        try:
            relaxes = spec.relaxes(base, value)
        except (TypeError, ValueError):
            relaxes = False                    # a value of the wrong type: refused by the validation
        if relaxes:
            ignored[key] = f"{spec.name} {value!r} relaxes the config file's {base!r}"
        else:
            kept[key] = value
    return kept, ignored


def apply_changes(config: GatewayConfig, changes: Mapping[str, Any], source: str | None = None) -> GatewayConfig:
    """A copy of `config` with `changes` ({"safety.alpha": 40.0, ...}) applied, each section validated as a
    whole (so a consistent alpha/beta pair passes together), then the whole config. Raises ConfigError
    naming the key."""
    by_section: dict[str, dict[str, Any]] = {"safety": {}, "gateway": {}}
    for key, value in changes.items():
        section, _, name = key.partition(".")
        if section not in by_section or not name:
            raise ConfigError(key, "unknown key (expected safety.<field> or gateway.<field>)")
        known = {f.name for f in dataclasses.fields(getattr(config, section))}
        if name not in known:
            raise ConfigError(key, f"unknown key (known: {', '.join(sorted(known))})")
        by_section[section][name] = value
    safety, gateway = config.safety, config.gateway
    if by_section["safety"]:
        safety = safety.replace(**by_section["safety"])
    if by_section["gateway"]:
        gateway = gateway.replace(**by_section["gateway"])
    return dataclasses.replace(config, safety=safety, gateway=gateway,
                               source=config.source if source is None else source)


# ------------------------------------------------------------------------------------ persistence

_HEADER = ("# altguard parameter overrides, written by the gateway when a GCS sets a parameter (PARAM_SET).\n"
           "# Applied over the config file at start (values that would relax it are ignored); delete this file\n"
           "# to return to the config file's values.\n")


def read_overrides(path: Path) -> dict[str, Any]:
    """{"safety.alpha": 40.0, ...} from an overrides file; {} if it does not exist. Raises ConfigError (also
    for a file that is not a regular one, larger than 1 MB, not UTF-8, not valid YAML or giving a key twice:
    gateway.textfile)."""
    try:
        text = read_text_file(path)
    except FileNotFoundError:
        return {}
    except OSError as e:
        raise ConfigError(str(path), f"cannot read the overrides file: {e.strerror or e}") from None
    data = parse_yaml(text, str(path))
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(str(path), "overrides file must be a mapping of sections (safety, gateway)")
    flat: dict[str, Any] = {}
    for section, values in data.items():
        if section not in ("safety", "gateway"):
            raise ConfigError(str(section), f"unknown section in overrides file {path} (known: gateway, safety)")
        if values is None:
            continue
        if not isinstance(values, Mapping):
            raise ConfigError(str(section), f"must be a mapping in overrides file {path}")
        for name, value in values.items():
            flat[f"{section}.{name}"] = value
    return flat


def load_overrides(path: str | Path, config: GatewayConfig) -> GatewayConfig:
    """`config` (the config file: the floor) with the overrides saved at `path` applied, except those that
    would relax it or are not AG_* parameters: each of those is ignored with a warning logged. The result
    carries `config` as its `floor`. Unchanged if the file does not exist or nothing is kept.

    A bad file, or kept values that are invalid together, raise ConfigError naming the key (e.g.
    `safety.beta`) and, in the reason, the file."""
    p = Path(path)
    floor = config.floor or config
    kept, ignored = split_overrides(floor, read_overrides(p))
    for key, why in ignored.items():
        log.warning("%s: ignored %s: %s", p, key, why)
    if not kept:
        return config
    try:
        merged = apply_changes(config, kept, source=f"{config.source} + {p}")
    except ConfigError as e:
        raise ConfigError(e.key, f"{e.reason} (in overrides file {p})") from None
    return dataclasses.replace(merged, floor=floor)


def write_overrides(path: str | Path, config: GatewayConfig, keys: set[str] | frozenset[str]) -> None:
    """Write the values of `keys` in `config` to `path` atomically (temporary file in the same
    directory, fsync, rename). Raises OSError, also when `path` exists and is not a regular file (a device
    or FIFO is never replaced by one)."""
    p = Path(path)
    if os.path.lexists(p) and not p.is_file():
        raise OSError(errno.EINVAL, f"{p} is not a regular file")
    p.parent.mkdir(parents=True, exist_ok=True)
    doc: dict[str, dict[str, Any]] = {}
    for key in sorted(keys):
        section, name = key.split(".", 1)
        doc.setdefault(section, {})[name] = config_value(config, key)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(_HEADER)
            yaml.safe_dump(doc, f, default_flow_style=False, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


# ------------------------------------------------------------------------------------ value encoding

def float32(value: float) -> float:
    """`value` rounded to float32 (what a PARAM_VALUE carries); +-inf beyond the float32 range."""
    try:
        return _F32.unpack(_F32.pack(value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


def decimal_short(value: float) -> float:
    """The shortest decimal (6 to 9 significant digits) with the same float32 as `value`: 0.4 for the
    float32 0.4000000059604645, so a value set from a GCS is stored as the number the user typed."""
    f = float32(value)
    if not math.isfinite(f):
        return f
    packed = _F32.pack(f)
    for digits in range(6, 10):
        candidate = float(f"{f:.{digits}g}")
        if _F32.pack(candidate) == packed:
            return candidate
    return f


def decode_set_value(value: float, param_type: int) -> float:
    """The number a PARAM_SET means: REAL32 as is; an integer type as a C cast if the float is integral
    (ArduPilot style), else bytewise (PX4 style: the integer's bytes in the float's place)."""
    if param_type == MAV_PARAM_TYPE_REAL32 or (math.isfinite(value) and value == int(value)):
        return value
    raw = _F32.pack(value)
    fmt = {MAV_PARAM_TYPE_UINT8: "<B3x", MAV_PARAM_TYPE_INT8: "<b3x", MAV_PARAM_TYPE_UINT16: "<H2x",
           MAV_PARAM_TYPE_INT16: "<h2x", MAV_PARAM_TYPE_UINT32: "<I", MAV_PARAM_TYPE_INT32: "<i"}.get(param_type)
    if fmt is None:
        return value
    return float(struct.unpack(fmt, raw)[0])


def _param_id(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("ascii", "replace")


# ------------------------------------------------------------------------------------ the server

@dataclass
class ParamReply:
    """What the integrator sends after `ParamServer.handle`.

    messages: (msgid, payload) to wrap in a frame from the gateway's component and send to every GCS.
    statustexts: (severity, text) to send as STATUSTEXT, each text at most MAX_TEXT characters (the
    component sends a longer text in chunks that clients reassemble).
    """

    messages: list[tuple[int, bytes]] = field(default_factory=list)
    statustexts: list[tuple[int, str]] = field(default_factory=list)


class ParamServer:
    """PARAM protocol for the gateway's settings, with the parameter authority (module docstring).

    config_getter: returns the GatewayConfig in force; its `floor` (or, without one, that config itself
    at construction) is the config file the relaxations are judged against. config_setter: called with
    the new GatewayConfig after an accepted set (it must apply it live and not raise). persist_path: YAML
    overrides file rewritten after each accepted set (None: not persisted); keys already in that file stay
    in it, except those `load_overrides` ignored and those whose value now relaxes the config file.
    compid: the gateway's component id.

    Counters: sets_accepted, sets_rejected (invalid values), sets_refused (relaxing sets the config's
    `params.relax` does not allow from that link).
    """

    def __init__(self, config_getter: Callable[[], GatewayConfig],
                 config_setter: Callable[[GatewayConfig], None],
                 persist_path: str | Path | None,
                 compid: int = MAV_COMP_ID_ONBOARD_COMPUTER) -> None:
        self.get_config = config_getter
        self.set_config = config_setter
        self.persist_path = Path(persist_path) if persist_path is not None else None
        self.compid = compid
        self.sets_accepted = 0
        self.sets_rejected = 0
        self.sets_refused = 0
        config = config_getter()
        self.floor: GatewayConfig = config.floor or config
        self._persisted_keys: set[str] = set()
        self._ignored: dict[str, str] = {}
        if self.persist_path is not None:
            try:
                kept, self._ignored = split_overrides(self.floor, read_overrides(self.persist_path))
                self._persisted_keys = set(kept)
            except ConfigError:
                self._persisted_keys = set()     # load_overrides reports a bad file at start

    # -------------------------------------------------------------------- relaxed state

    @property
    def relaxed(self) -> tuple[str, ...]:
        """Names of the parameters whose value in force relaxes the config file's (empty: none)."""
        return tuple(p.name for p in relaxations(self.floor, self.get_config()))

    @property
    def relaxed_status(self) -> str:
        """For the status line: 'RELAXED AG_CEIL_H 20 (file 10), ...', or '' while nothing is relaxed."""
        text = relaxed_text(self.floor, self.get_config())
        return f"RELAXED {text}" if text else ""

    def status(self) -> str:
        """The status-line part: 'params set 2 bad 1 refused 3', then `relaxed_status` when relaxed."""
        relaxed = self.relaxed_status
        return (f"params set {self.sets_accepted} bad {self.sets_rejected} refused {self.sets_refused}"
                + (f" {relaxed}" if relaxed else ""))

    def announcement(self) -> ParamReply:
        """The relaxed state as a STATUSTEXT WARNING (nothing while no limit is relaxed): to send at start
        and every RELAXED_ANNOUNCE_PERIOD_S."""
        reply = ParamReply()
        text = relaxed_text(self.floor, self.get_config())
        if text:
            self._text(reply, SEVERITY_WARNING, f"limits relaxed: {text}")
        return reply

    def start_reply(self) -> ParamReply:
        """What to say at start: each persisted override that was ignored (WARNING), then `announcement`."""
        reply = ParamReply()
        for key, why in self._ignored.items():
            self._text(reply, SEVERITY_WARNING, f"param file: ignored {key}: {why}")
        later = self.announcement()
        reply.statustexts.extend(later.statustexts)
        return reply

    # -------------------------------------------------------------------- PARAM protocol

    def value_payload(self, index: int, config: GatewayConfig | None = None) -> bytes:
        """PARAM_VALUE payload of parameter `index` (from `config`, default the one in force)."""
        spec = PARAMS[index]
        cfg = self.get_config() if config is None else config
        v = float32(spec.to_param(config_value(cfg, spec.key)))
        return _PARAM_VALUE.pack(v, len(PARAMS), index, spec.name.encode("ascii"), MAV_PARAM_TYPE_REAL32)

    def all_values(self) -> list[tuple[int, bytes]]:
        """PARAM_VALUE (msgid, payload) of every parameter in index order (the answer to a list request)."""
        cfg = self.get_config()
        return [(MSG_PARAM_VALUE, self.value_payload(i, cfg)) for i in range(len(PARAMS))]

    def handle(self, msgid: int, payload: bytes, own_sysid: int | None, authenticated: bool = False) -> ParamReply:
        """Answer one PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET payload (wire bytes; v2 zero
        truncation may be undone or not). `own_sysid`: the gateway's system id (None: not known yet,
        accept any target). `authenticated`: the frame came signed over an authenticated link (it may
        relax a limit under `params.relax: signed`). Anything else, or a request not addressed to this
        component: empty reply."""
        reply = ParamReply()
        if msgid == MSG_PARAM_REQUEST_LIST:
            tsys, tcomp = _PARAM_REQUEST_LIST.unpack(_pad(payload, _PARAM_REQUEST_LIST.size))
            if self._ours(tsys, tcomp, own_sysid):
                reply.messages = self.all_values()
        elif msgid == MSG_PARAM_REQUEST_READ:
            index, tsys, tcomp, raw_id = _PARAM_REQUEST_READ.unpack(_pad(payload, _PARAM_REQUEST_READ.size))
            if self._ours(tsys, tcomp, own_sysid):
                i = _BY_NAME.get(_param_id(raw_id)) if index == -1 else index
                if i is not None and 0 <= i < len(PARAMS):
                    reply.messages.append((MSG_PARAM_VALUE, self.value_payload(i)))
        elif msgid == MSG_PARAM_SET:
            value, tsys, tcomp, raw_id, ptype = _PARAM_SET.unpack(_pad(payload, _PARAM_SET.size))
            i = _BY_NAME.get(_param_id(raw_id))
            if i is not None and self._ours(tsys, tcomp, own_sysid):
                self._set(i, value, ptype, authenticated, reply)
        return reply

    # -------------------------------------------------------------------- internals

    def _ours(self, tsys: int, tcomp: int, own_sysid: int | None) -> bool:
        return (own_sysid is None or tsys in (0, own_sysid)) and tcomp in (0, self.compid)

    def _set(self, index: int, raw_value: float, ptype: int, authenticated: bool, reply: ParamReply) -> None:
        spec = PARAMS[index]
        old = self.get_config()
        if not math.isfinite(raw_value):
            self._reject(reply, index, old, f"{spec.name} rejected: not finite ({raw_value!r} as REAL32)")
            return
        value = decimal_short(decode_set_value(raw_value, ptype))
        try:
            new = apply_changes(old, {spec.key: spec.to_config(value)})
        except ConfigError as e:
            key = "" if e.key == spec.key else f"{e.key}: "
            self._reject(reply, index, old, f"{spec.name} {value:g} rejected: {key}{e.reason}")
            return
        before, after = config_value(old, spec.key), config_value(new, spec.key)
        if spec.relaxes(before, after):
            relax = old.params.relax
            if relax == "never" or (relax == "signed" and not authenticated):
                self.sets_refused += 1
                needs = "params.relax is never" if relax == "never" else "needs a signed link"
                self._text(reply, SEVERITY_WARNING, f"{spec.name} {value:g} refused: {spec.to_param(before):g} -> "
                                                    f"{value:g} relaxes safety; {needs}")
                reply.messages.append((MSG_PARAM_VALUE, self.value_payload(index, old)))
                return
        self.sets_accepted += 1
        self.set_config(new)
        relaxes_file = spec.relaxes(config_value(self.floor, spec.key), after)
        if self.persist_path is not None:
            if relaxes_file:
                self._persisted_keys.discard(spec.key)
            else:
                self._persisted_keys.add(spec.key)
            try:
                write_overrides(self.persist_path, new, self._persisted_keys)
            except OSError as e:
                self._text(reply, SEVERITY_WARNING, f"{spec.name} applied but not saved: {e.strerror or e}")
        if before != after:
            shown = f"{spec.name} = {spec.to_param(after):g}"
            if relaxes_file:
                file_value = spec.to_param(config_value(self.floor, spec.key))
                self._text(reply, SEVERITY_WARNING, f"{shown}: RELAXED (file {file_value:g}), not saved")
            else:
                self._text(reply, SEVERITY_INFO, shown)
        reply.messages.append((MSG_PARAM_VALUE, self.value_payload(index, new)))

    def _reject(self, reply: ParamReply, index: int, old: GatewayConfig, text: str) -> None:
        self.sets_rejected += 1
        self._text(reply, SEVERITY_WARNING, text)
        reply.messages.append((MSG_PARAM_VALUE, self.value_payload(index, old)))

    def _text(self, reply: ParamReply, severity: int, text: str) -> None:
        reply.statustexts.append((severity, text if len(text) <= MAX_TEXT else text[:MAX_TEXT - 3] + "..."))


_TARGET_OFFSETS = {MSG_PARAM_REQUEST_READ: 2, MSG_PARAM_REQUEST_LIST: 0, MSG_PARAM_SET: 4}


def request_target(msgid: int, payload: bytes) -> tuple[int, int]:
    """(target_system, target_component) of a PARAM_REQUEST_READ / _LIST / PARAM_SET payload (wire bytes)."""
    ofs = _TARGET_OFFSETS[msgid]
    tsys, tcomp = _pad(payload[ofs:ofs + 2], 2)
    return tsys, tcomp


def _pad(payload: bytes, size: int) -> bytes:
    """`payload` zero-extended (or cut) to `size` bytes: undoes MAVLink 2 trailing-zero truncation."""
    return bytes(payload[:size]).ljust(size, b"\0")
