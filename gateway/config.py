"""The whole gateway's configuration: a YAML file loaded, validated and made immutable.

The defaults are the package's `gateway/data/gateway.yaml` (`gateway --print-config` shows them; the
repository's `config/gateway.yaml` is a link to it).

Two sections: `safety:` (the altitude filter, validated by `gateway.safety.SafetyConfig.from_dict`) and
`gateway:` (timeouts, rates, fallback, monitor-only, hover thrust; validated here), and `signing:` (MAVLink 2
signing keys and what GCS frames must be: `gateway.mavlink.signing.SigningSettings`), `logs:` (size cap,
runs kept, free space, armed only: `gateway.logfiles.LogSettings`), and `params:` (who may
relax a limit by PARAM_SET, the highest ceiling: `ParamSettings`). Every AG_* parameter's range comes from
the one table in `gateway.params.table`, checked here for the file, the persisted overrides and PARAM_SET alike.
Every error is a
`ConfigError` whose message names the offending key and the reason (`"gateway.fallback: must be one of
hover, hold"`); unknown keys are rejected, so a misspelt key never silently keeps its default.

Units: seconds (`*_timeout`, `statustext_min_interval`, `release_delay`), hertz (`*_hz`), normalised
thrust 0..1 (`hover_thrust`, or "auto"), metres per second (`climb_rate_*_mps`), m/s^2 (`*_mps2`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from gateway.guards import trusted
from gateway.logfiles import LogSettings
from gateway.mavlink import messages
from gateway.mavlink.signing import SigningSettings
from gateway.mavlink.vehicle_peer import LinkSettings
from gateway.params.table import FALLBACKS, RELAX_MODES, check_config, check_ranges
from gateway.safety.checks import ConfigError, section_fields
from gateway.safety.checks import number as _number
from gateway.safety.config import SafetyConfig
from gateway.textfile import parse_yaml, read_text_file
from gateway.vehicle.streams import SAMPLES_PER_STATE_TIMEOUT, needed_rate_hz

DEFAULT_CONFIG_PATH = Path(str(resources.files("gateway") / "data" / "gateway.yaml"))

COMMAND_MODES = ("clamp", "deny")    # altitude commands outside the band: clamp them, or refuse them
MISSION_MODES = ("clamp", "reject")  # mission items outside the band: clamp them, or refuse the upload
UNKNOWN_MESSAGE_MODES = ("drop", "pass")            # GCS frames of a message id the dialect does not know
ACTUATOR_MODES = ("deny_while_armed", "deny")       # policy `deny_armed` rows (motor tests, actuator outputs)
#: Meaning of SET_ATTITUDE_TARGET.thrust: normalised thrust (PX4; ArduPilot with GUID_OPTIONS bit 3), or a
#: climb-rate demand (ArduPilot GUIDED without GUID_OPTIONS bit 3: 0.5 holds altitude).
THRUST_SEMANTICS = ("thrust", "climb_rate")
HOVER_AUTO = "auto"

#: Telemetry the gateway needs, by MAVLink message name, and the rate (Hz) it asks the vehicle for.
DEFAULT_MESSAGE_RATES_HZ: Mapping[str, float] = MappingProxyType({
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE": 50.0,
    "HOME_POSITION": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 10.0,
    "HEARTBEAT": 1.0,            # mode and arming: kept by the intervals guard, watched like the others
    "ATTITUDE_TARGET": 20.0,     # the thrust the vehicle commands: the hover estimate (gateway.observer)
})

#: Message ids of the names accepted in `gateway.message_rates_hz` (gateway.mavlink.messages.TELEMETRY_IDS).
MESSAGE_IDS: Mapping[str, int] = messages.TELEMETRY_IDS


@dataclass(frozen=True)
class GatewaySettings:
    """The `gateway:` section.

    state_timeout: s; the vehicle state is fresh only while every value the filter needs is younger.
    command_timeout: s; the client silent this long, the held command turns neutral (hover thrust, zero climb
        rate or zero velocity), is still re-judged and sent at filter_rate_hz, and the vehicle is asked for
        its hold mode.
    filter_rate_hz: Hz; rate at which the held command is re-filtered and re-sent.
    fallback: what replaces a command without fresh state or that cannot be judged: "brake" (the thrust, or
        climb-rate demand, that stops the worst-case climb from the last known state below the boundary,
        down to thrust_min: gateway.safety.braking; and ask the vehicle for its hold mode), "hover" (hover
        thrust, limited by the barrier when the state allows; a climb keeps its speed) or "hold" (hover, and
        ask the vehicle for its hold mode).
    monitor_only: forward every command unchanged; log and count what the filter would have done.
    statustext_min_interval: s; at most one STATUSTEXT of each kind per interval.
    release_delay: s; the filter must have been inactive this long before "stopped intervening" is said.
    hover_thrust: normalised thrust (0..1) that holds a level vehicle, or "auto": read MPC_THR_HOVER (PX4) /
        MOT_THST_HOVER (ArduPilot) from the vehicle and refine it online from telemetry (gateway.vehicle.hover).
    thrust_semantics: meaning of SET_ATTITUDE_TARGET.thrust: "thrust" (PX4, ArduPilot with GUID_OPTIONS
        bit 3) or "climb_rate" (ArduPilot GUIDED otherwise: 0 = full descent, 0.5 = hold, 1 = full climb).
        An assumption until the vehicle shows its own (PX4: thrust; ArduPilot: GUID_OPTIONS bit 3), which
        then wins, with a STATUSTEXT while they disagree (gateway.app).
    climb_rate_up_mps, climb_rate_down_mps: m/s (both > 0), the climb and descent rates that thrust 1 and
        0 stand for under "climb_rate" (ArduPilot WPNAV_SPEED_UP / WPNAV_SPEED_DN, defaults 2.5 and 1.5);
        climb_rate_accel_mps2: m/s^2, how fast the vehicle changes its climb rate (WPNAV_ACCEL_Z, default
        1.0); all three used until the vehicle's own values are read.
    message_rates_hz: telemetry requested from the vehicle with MAV_CMD_SET_MESSAGE_INTERVAL, name -> Hz;
        LOCAL_POSITION_NED and ATTITUDE (or ATTITUDE_QUATERNION), when given, at least 2 / state_timeout.
    commands: NAV_TAKEOFF / DO_REPOSITION / DO_CHANGE_ALTITUDE and takeoff-height PARAM_SETs outside the
        band: "clamp" them into it, or "deny" them (COMMAND_ACK DENIED; see gateway.guards.commands).
    mission: mission items outside the band: "clamp" them, or "reject" the upload (MISSION_ACK error;
        see gateway.guards.mission).
    unknown_messages: GCS frames toward the vehicle whose message id the dialect does not know (they cannot
        be judged): "drop" them (counted) or "pass" them (gateway.guards.runner).
    actuators: the policy table's `deny_armed` rows (motor tests, actuator and servo outputs, forced
        arming): "deny_while_armed" (allowed on the ground, disarmed) or "deny" (always refused).
    trusted_sources: denied sensor readings and estimates let through from one source each, a list of
        {message, link, address, sysid, compid} (gateway.guards.trusted; config only, no parameter).
    """

    state_timeout: float = 0.2
    command_timeout: float = 0.5
    filter_rate_hz: float = 100.0
    fallback: str = "brake"
    monitor_only: bool = False
    statustext_min_interval: float = 1.0
    release_delay: float = 1.0
    hover_thrust: float | str = 0.4
    thrust_semantics: str = "thrust"
    climb_rate_up_mps: float = 2.5
    climb_rate_down_mps: float = 1.5
    climb_rate_accel_mps2: float = 1.0
    message_rates_hz: Mapping[str, float] = field(default_factory=lambda: DEFAULT_MESSAGE_RATES_HZ)
    commands: str = "clamp"
    mission: str = "clamp"
    unknown_messages: str = "drop"
    actuators: str = "deny_while_armed"
    trusted_sources: tuple[Mapping[str, Any], ...] = ()

    def __post_init__(self) -> None:
        _validate_gateway(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "GatewaySettings":
        """Build from a mapping (the YAML section); unknown keys and bad values raise ConfigError."""
        return cls(**section_fields(cls, "gateway", data))

    def replace(self, **changes: Any) -> "GatewaySettings":
        """A copy with `changes` applied, validated."""
        return replace(self, **changes)


@dataclass(frozen=True)
class ParamSettings:
    """The `params:` section: the parameter authority (gateway.params).

    relax: who may relax a limit by PARAM_SET (`RELAX_MODES`): "signed" (frames authenticated by MAVLink 2
        signing only), "any" (every GCS), "never" (nobody; only the config file). Tightening is always allowed.
    max_ceiling_m: m above home, the highest AG_CEIL_H (and AG_FLOOR_H) the file or a PARAM_SET may give.
    """

    relax: str = "signed"
    max_ceiling_m: float = 120.0

    def __post_init__(self) -> None:
        if self.relax not in RELAX_MODES:
            raise ConfigError("params.relax", f"must be one of {', '.join(RELAX_MODES)}, got {self.relax!r}")
        object.__setattr__(self, "max_ceiling_m", _number(self.max_ceiling_m, "params.max_ceiling_m", positive=True))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ParamSettings":
        """Build from the YAML section; unknown keys and bad values raise ConfigError."""
        return cls(**section_fields(cls, "params", data))


@dataclass(frozen=True)
class GatewayConfig:
    """Everything the gateway process is configured with."""

    safety: SafetyConfig = field(default_factory=lambda: SafetyConfig.from_dict(None))
    gateway: GatewaySettings = field(default_factory=GatewaySettings)
    signing: SigningSettings = field(default_factory=SigningSettings)    # gateway.mavlink.signing
    logs: LogSettings = field(default_factory=LogSettings)              # gateway.logfiles
    links: LinkSettings = field(default_factory=LinkSettings)           # gateway.mavlink.vehicle_peer
    params: ParamSettings = field(default_factory=lambda: ParamSettings())
    source: str = "<defaults>"   # where it was loaded from, for messages
    #: the config file this one was derived from by persisted overrides (gateway.params.load_overrides):
    #: the floor that parameter sets are judged relaxing against; None: this config is its own floor.
    floor: GatewayConfig | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        check_config(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str = "<dict>") -> "GatewayConfig":
        """Build from the whole document (top-level keys `safety`, `gateway`); unknown keys rejected."""
        data = {} if data is None else data
        if not isinstance(data, Mapping):
            raise ConfigError(source, "the document must be a mapping of sections")
        sections = ("safety", "gateway", "signing", "logs", "links", "params")
        for key in data:
            if key not in sections:
                raise ConfigError(str(key), f"unknown section (known: {', '.join(sections)})")
        safety_data = data.get("safety") or {}
        gateway_data = data.get("gateway") or {}
        if not isinstance(safety_data, Mapping):
            raise ConfigError("safety", "must be a mapping")
        return cls(safety=SafetyConfig.from_dict(safety_data, prefix="safety"),
                   gateway=GatewaySettings.from_dict(gateway_data),
                   signing=SigningSettings.from_dict(data.get("signing")),
                   logs=LogSettings.from_dict(data.get("logs")),
                   links=LinkSettings.from_dict(data.get("links")),
                   params=ParamSettings.from_dict(data.get("params") or {}),
                   source=source)

    def with_monitor_only(self, monitor_only: bool) -> "GatewayConfig":
        """A copy with `gateway.monitor_only` set (the CLI's `--monitor-only`); the file stays its floor, so
        monitor-only from the command line is announced as a relaxation (gateway.params)."""
        return replace(self, gateway=self.gateway.replace(monitor_only=monitor_only), floor=self.floor or self)


def load_config(path: str | Path | None = None) -> GatewayConfig:
    """Load and validate a gateway YAML file (default: the packaged `gateway/data/gateway.yaml`).

    Raises ConfigError naming the key (or the file, if it cannot be read or parsed, gives a key twice, is not
    a regular file, is larger than 1 MB or not UTF-8: gateway.textfile) and the reason.
    """
    p = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        text = read_text_file(p)
    except OSError as e:
        raise ConfigError(str(p), f"cannot read the file: {e.strerror or e}") from None
    return GatewayConfig.from_dict(parse_yaml(text, str(p)), source=str(p))


# ----------------------------------------------------------------------------------------------- helpers

def _message_rates(value: Any, key: str) -> Mapping[str, float]:
    if not isinstance(value, Mapping):
        raise ConfigError(key, "must be a mapping of MAVLink message names to rates in Hz")
    rates: dict[str, float] = {}
    for name, rate in value.items():
        if name not in MESSAGE_IDS:
            raise ConfigError(f"{key}.{name}", f"unknown message (known: {', '.join(sorted(MESSAGE_IDS))})")
        rates[name] = _number(rate, f"{key}.{name}", lo=0.0, hi=1000.0)
    return MappingProxyType(rates)


def _validate_gateway(s: GatewaySettings, prefix: str = "gateway") -> None:
    """Check (and normalise: ints to floats, rates to a read-only mapping) every field of `s`."""
    def set_(name: str, v: Any) -> None:
        object.__setattr__(s, name, v)

    set_("state_timeout", _number(s.state_timeout, f"{prefix}.state_timeout", positive=True, hi=10.0))
    set_("command_timeout", _number(s.command_timeout, f"{prefix}.command_timeout", positive=True, hi=10.0))
    set_("filter_rate_hz", _number(s.filter_rate_hz, f"{prefix}.filter_rate_hz", lo=1.0, hi=1000.0))
    set_("statustext_min_interval", _number(s.statustext_min_interval, f"{prefix}.statustext_min_interval",
                                            lo=0.0, hi=60.0))
    set_("release_delay", _number(s.release_delay, f"{prefix}.release_delay", lo=0.0, hi=60.0))
    hover = s.hover_thrust
    if isinstance(hover, str):
        if hover != HOVER_AUTO:
            raise ConfigError(f"{prefix}.hover_thrust", f"must be a number in (0, 1) or auto, got {hover!r}")
    else:
        hover = _number(hover, f"{prefix}.hover_thrust", positive=True)
        if hover >= 1.0:
            raise ConfigError(f"{prefix}.hover_thrust", f"must be < 1 (normalised thrust), got {hover!r}")
    set_("hover_thrust", hover)
    for name in ("climb_rate_up_mps", "climb_rate_down_mps", "climb_rate_accel_mps2"):
        set_(name, _number(getattr(s, name), f"{prefix}.{name}", positive=True, hi=50.0))
    for key, modes in (("commands", COMMAND_MODES), ("mission", MISSION_MODES),
                       ("unknown_messages", UNKNOWN_MESSAGE_MODES), ("actuators", ACTUATOR_MODES)):
        if getattr(s, key) not in modes:
            raise ConfigError(f"{prefix}.{key}", f"must be one of {', '.join(modes)}, got {getattr(s, key)!r}")
    if s.fallback not in FALLBACKS:
        raise ConfigError(f"{prefix}.fallback", f"must be one of {', '.join(FALLBACKS)}, got {s.fallback!r}")
    if s.thrust_semantics not in THRUST_SEMANTICS:
        raise ConfigError(f"{prefix}.thrust_semantics",
                          f"must be one of {', '.join(THRUST_SEMANTICS)}, got {s.thrust_semantics!r}")
    if not isinstance(s.monitor_only, bool):
        raise ConfigError(f"{prefix}.monitor_only", f"must be true or false, got {s.monitor_only!r}")
    set_("message_rates_hz", _message_rates(s.message_rates_hz, f"{prefix}.message_rates_hz"))
    set_("trusted_sources", trusted.validate(s.trusted_sources, f"{prefix}.trusted_sources"))
    check_ranges("gateway", s)                       # the AG_* ranges (gateway.params) before rules built on them
    needed = needed_rate_hz(s.state_timeout)         # the state's streams: 2 samples per state_timeout
    for names in (("LOCAL_POSITION_NED",), ("ATTITUDE", "ATTITUDE_QUATERNION")):
        given = [s.message_rates_hz[n] for n in names if n in s.message_rates_hz]
        if given and max(given) < needed:
            raise ConfigError(f"{prefix}.message_rates_hz.{names[0]}",
                              f"must be >= {needed:g} Hz ({SAMPLES_PER_STATE_TIMEOUT:g} samples per state_timeout "
                              f"{s.state_timeout:g} s), got {max(given):g}")
