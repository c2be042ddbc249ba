"""The gateway's settings as a MAVLink PARAM server (protocol logic only: payloads in, payloads out).

The gateway's component (sysid of the vehicle, compid 191) answers PARAM_REQUEST_LIST,
PARAM_REQUEST_READ and PARAM_SET for the parameters in `PARAMS`. Each parameter is one field of
`GatewayConfig` (`safety.*` or `gateway.*`); a set builds the new config with the same validation as the
config file, so a value the file would refuse is refused here too: the answer is a PARAM_VALUE with the
old value and a STATUSTEXT saying why. An accepted value is applied live (`config_setter(new_config)`)
and persisted to a YAML overrides file (`persist_path`) that `load_overrides` applies at the next start.

Encoding. Every parameter is sent as MAV_PARAM_TYPE_REAL32 (9), including enumerations and booleans,
whose values are the integers 0.0, 1.0, ... as floats. The reason: GCSs choose how to decode integer
parameter types per *vehicle*, not per component. MAVProxy (1.8.75, `handle_px4_param_value`) decodes
INT32/UINT8 bytewise when the system's autopilot is PX4 and as a C cast otherwise, and QGC likewise
follows the autopilot's encoding; an integer-typed parameter of the gateway would therefore read wrong
under one of the two autopilots. REAL32 is decoded identically by every GCS and pymavlink. A PARAM_SET
that arrives with an integer type anyway is accepted in either encoding: an integral float value is taken
as a C cast (ArduPilot style), any other value is read bytewise (PX4 style).

Special values (MAVLink parameters are floats, so these are numbers):
* `AG_FLOOR_H` < 0 (or NaN): no floor (`safety.floor_height_m: null`); read back as -1.
* `AG_HOVER_THR` = 0: automatic hover thrust (`gateway.hover_thrust: auto`: read MPC_THR_HOVER /
  MOT_THST_HOVER from the vehicle); it is accepted only if the config accepts "auto".

Dependent values. Some checks involve two parameters, and each set is validated against the values in
force, so the order matters:
* `AG_ALPHA` / `AG_BETA` (beta^2 >= 4 alpha): to raise alpha, raise beta first; to lower beta, lower
  alpha first. Example, 30/11 -> 60/16: set AG_BETA 16, then AG_ALPHA 60.
* `AG_MARGIN` < `AG_CEIL_H`: raise the ceiling before the margin, lower the margin before the ceiling.
* `AG_THR_MIN` < `AG_THR_MAX`; floor + floor margin below ceiling - margin (with room for twice the
  position margin): move the limit that makes room first.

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
import math
import os
import struct
import tempfile
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

from gateway.mavlink import messages
from gateway.config import GatewayConfig
from gateway.safety.config import ConfigError

MAV_COMP_ID_ONBOARD_COMPUTER = messages.MAV_COMP_ID_ONBOARD_COMPUTER

MSG_PARAM_REQUEST_READ = messages.PARAM_REQUEST_READ
MSG_PARAM_REQUEST_LIST = messages.PARAM_REQUEST_LIST
MSG_PARAM_VALUE = messages.PARAM_VALUE
MSG_PARAM_SET = messages.PARAM_SET
HANDLED_MSGIDS = (MSG_PARAM_REQUEST_READ, MSG_PARAM_REQUEST_LIST, MSG_PARAM_SET)

MAV_PARAM_TYPE_UINT8 = 1
MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_UINT16 = 3
MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_UINT32 = 5
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = messages.MAV_PARAM_TYPE_REAL32

SEVERITY_WARNING = messages.SEVERITY_WARNING
SEVERITY_INFO = messages.SEVERITY_INFO

_PARAM_VALUE = struct.Struct("<fHH16sB")         # param_value, param_count, param_index, param_id, param_type
_PARAM_SET = struct.Struct("<fBB16sB")           # param_value, target_system, target_component, param_id, param_type
_PARAM_REQUEST_READ = struct.Struct("<hBB16s")   # param_index, target_system, target_component, param_id
_PARAM_REQUEST_LIST = struct.Struct("<BB")       # target_system, target_component
_F32 = struct.Struct("<f")

AUTO = "auto"


# ------------------------------------------------------------------------------------ the table

@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAVLink name, the config field it stands for, and how values convert.

    kind: "real" (the float itself), "bool" (0/1), "enum" (index into `choices`), "floor" (< 0 or NaN:
    None), "hover" (0: "auto"). `range_doc` states the values the config accepts, for people.
    """

    name: str
    key: str                       # "safety.<field>" or "gateway.<field>"
    kind: str
    units: str
    range_doc: str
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
        """The config value for PARAM_SET value `value` (a float32 already made decimal-short).

        Raises ConfigError(self.key, reason) for a value outside the parameter's domain; the range of a
        plain number is left to the config's own validation."""
        if self.kind in ("bool", "enum"):
            names = ("false", "true") if self.kind == "bool" else self.choices
            if not math.isfinite(value) or value != int(value) or not 0 <= int(value) < len(names):
                options = " or ".join(f"{i} ({n})" for i, n in enumerate(names))
                raise ConfigError(self.key, f"must be {options}, not {value:g}")
            return bool(value) if self.kind == "bool" else names[int(value)]
        if self.kind == "floor" and (math.isnan(value) or value < 0.0):
            return None
        if self.kind == "hover" and value == 0.0:
            return AUTO
        return value


def _real(name: str, key: str, units: str, range_doc: str) -> ParamSpec:
    return ParamSpec(name, key, "real", units, range_doc)


#: Every parameter, in index order (the index is the position here; names are at most 16 characters).
PARAMS: tuple[ParamSpec, ...] = (
    _real("AG_CEIL_H", "safety.ceiling_height_m", "m", "> 0, > AG_MARGIN"),
    _real("AG_MARGIN", "safety.margin_m", "m", "> 0, < AG_CEIL_H"),
    ParamSpec("AG_FLOOR_H", "safety.floor_height_m", "floor", "m", "< 0: no floor; else < AG_CEIL_H"),
    _real("AG_FLOOR_MARGIN", "safety.floor_margin_m", "m", "> 0"),
    ParamSpec("AG_BARRIER", "safety.barrier", "enum", "", "0 quadratic, 1 linear",
              choices=("quadratic", "linear")),
    _real("AG_ALPHA", "safety.alpha", "1/s^2", "> 0, <= AG_BETA^2 / 4"),
    _real("AG_BETA", "safety.beta", "1/s", "> 0, >= 2 sqrt(AG_ALPHA)"),
    ParamSpec("AG_ENABLE", "safety.enabled", "bool", "", "0, 1"),
    ParamSpec("AG_MONITOR", "gateway.monitor_only", "bool", "", "0, 1"),
    _real("AG_FILT_RATE", "gateway.filter_rate_hz", "Hz", "1 .. 1000"),
    _real("AG_STATE_TOUT", "gateway.state_timeout", "s", "(0, 10]"),
    _real("AG_CMD_TOUT", "gateway.command_timeout", "s", "(0, 10]"),
    ParamSpec("AG_HOVER_THR", "gateway.hover_thrust", "hover", "", "0: auto; else (0, 1)"),
    _real("AG_THR_MIN", "safety.thrust_min", "", "[0, 1), < AG_THR_MAX"),
    _real("AG_THR_MAX", "safety.thrust_max", "", "(0, 1]"),
    _real("AG_POS_MARGIN", "safety.position_margin_m", "m", ">= 0"),
    _real("AG_VEL_GAMMA", "safety.velocity_gamma", "1/s", "> 0"),
    _real("AG_ROBUST_DELTA", "safety.robust_delta_mps2", "m/s^2", ">= 0"),
    ParamSpec("AG_BRAKE_AWARE", "safety.braking_aware", "bool", "", "0, 1"),
    _real("AG_BRAKE_ACCEL", "safety.brake_accel_mps2", "m/s^2", "> 0"),
    ParamSpec("AG_FALLBACK", "gateway.fallback", "enum", "", "0 hover, 1 hold", choices=("hover", "hold")),
)

_BY_NAME: Mapping[str, int] = {p.name: i for i, p in enumerate(PARAMS)}


def config_value(config: GatewayConfig, key: str) -> Any:
    """The value of `key` ("safety.alpha") in `config`."""
    section, name = key.split(".", 1)
    return getattr(getattr(config, section), name)


def apply_changes(config: GatewayConfig, changes: Mapping[str, Any], source: str | None = None) -> GatewayConfig:
    """A copy of `config` with `changes` ({"safety.alpha": 40.0, ...}) applied, each section validated as a
    whole (so a consistent alpha/beta pair passes together). Raises ConfigError naming the key."""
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
           "# Applied over the config file at start; delete this file to return to the config file's values.\n")


def read_overrides(path: Path) -> dict[str, Any]:
    """{"safety.alpha": 40.0, ...} from an overrides file; {} if it does not exist. Raises ConfigError."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    except OSError as e:
        raise ConfigError(str(path), f"cannot read the overrides file: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(str(path), f"overrides file is not valid YAML: {e}") from None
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
    """`config` with the overrides saved at `path` applied (unchanged if the file does not exist).

    A bad file raises ConfigError naming the key (e.g. `safety.beta`) and, in the reason, the file."""
    p = Path(path)
    changes = read_overrides(p)
    if not changes:
        return config
    try:
        return apply_changes(config, changes, source=f"{config.source} + {p}")
    except ConfigError as e:
        raise ConfigError(e.key, f"{e.reason} (in overrides file {p})") from None


def write_overrides(path: str | Path, config: GatewayConfig, keys: set[str] | frozenset[str]) -> None:
    """Write the values of `keys` in `config` to `path` atomically (temporary file in the same
    directory, fsync, rename). Raises OSError."""
    p = Path(path)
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
    statustexts: (severity, text) to send as STATUSTEXT, each text at most `text_width` characters.
    """

    messages: list[tuple[int, bytes]] = field(default_factory=list)
    statustexts: list[tuple[int, str]] = field(default_factory=list)


class ParamServer:
    """PARAM protocol for the gateway's settings.

    config_getter: returns the GatewayConfig in force. config_setter: called with the new GatewayConfig
    after an accepted set (it must apply it live and not raise). persist_path: YAML overrides file
    rewritten after each accepted set (None: not persisted). Keys already in that file stay in it.
    compid: the gateway's component id. text_width: longest STATUSTEXT text returned (Component adds
    "altguard: " to its 50-character field, leaving 40); longer texts are split over several.
    """

    def __init__(self, config_getter: Callable[[], GatewayConfig],
                 config_setter: Callable[[GatewayConfig], None],
                 persist_path: str | Path | None,
                 compid: int = MAV_COMP_ID_ONBOARD_COMPUTER, text_width: int = 40) -> None:
        self.get_config = config_getter
        self.set_config = config_setter
        self.persist_path = Path(persist_path) if persist_path is not None else None
        self.compid = compid
        self.text_width = text_width
        self.sets_accepted = 0
        self.sets_rejected = 0
        self._persisted_keys: set[str] = set()
        if self.persist_path is not None:
            try:
                self._persisted_keys = set(read_overrides(self.persist_path))
            except ConfigError:
                self._persisted_keys = set()     # load_overrides reports a bad file at start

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

    def handle(self, msgid: int, payload: bytes, own_sysid: int | None) -> ParamReply:
        """Answer one PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET payload (wire bytes; v2 zero
        truncation may be undone or not). `own_sysid`: the gateway's system id (None: not known yet,
        accept any target). Anything else, or a request not addressed to this component: empty reply."""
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
                self._set(i, value, ptype, reply)
        return reply

    # -------------------------------------------------------------------- internals

    def _ours(self, tsys: int, tcomp: int, own_sysid: int | None) -> bool:
        return (own_sysid is None or tsys in (0, own_sysid)) and tcomp in (0, self.compid)

    def _set(self, index: int, raw_value: float, ptype: int, reply: ParamReply) -> None:
        spec = PARAMS[index]
        old = self.get_config()
        value = decimal_short(decode_set_value(raw_value, ptype))
        try:
            new = apply_changes(old, {spec.key: spec.to_config(value)})
        except ConfigError as e:
            self.sets_rejected += 1
            key = "" if e.key == spec.key else f"{e.key}: "
            self._text(reply, SEVERITY_WARNING, f"{spec.name} {value:g} rejected: {key}{e.reason}")
            reply.messages.append((MSG_PARAM_VALUE, self.value_payload(index, old)))
            return
        self.sets_accepted += 1
        changed = config_value(new, spec.key) != config_value(old, spec.key)
        self.set_config(new)
        if self.persist_path is not None:
            self._persisted_keys.add(spec.key)
            try:
                write_overrides(self.persist_path, new, self._persisted_keys)
            except OSError as e:
                self._text(reply, SEVERITY_WARNING, f"{spec.name} applied but not saved: {e.strerror or e}")
        if changed:
            self._text(reply, SEVERITY_INFO, f"{spec.name} = {spec.to_param(config_value(new, spec.key)):g}")
        reply.messages.append((MSG_PARAM_VALUE, self.value_payload(index, new)))

    def _text(self, reply: ParamReply, severity: int, text: str, max_parts: int = 4) -> None:
        parts = textwrap.wrap(text, self.text_width) or [""]
        if len(parts) > max_parts:
            parts = parts[:max_parts]
            parts[-1] = parts[-1][:self.text_width - 3] + "..."
        reply.statustexts.extend((severity, p) for p in parts)


_TARGET_OFFSETS = {MSG_PARAM_REQUEST_READ: 2, MSG_PARAM_REQUEST_LIST: 0, MSG_PARAM_SET: 4}


def request_target(msgid: int, payload: bytes) -> tuple[int, int]:
    """(target_system, target_component) of a PARAM_REQUEST_READ / _LIST / PARAM_SET payload (wire bytes)."""
    ofs = _TARGET_OFFSETS[msgid]
    tsys, tcomp = _pad(payload[ofs:ofs + 2], 2)
    return tsys, tcomp


def _pad(payload: bytes, size: int) -> bytes:
    """`payload` zero-extended (or cut) to `size` bytes: undoes MAVLink 2 trailing-zero truncation."""
    return bytes(payload[:size]).ljust(size, b"\0")
