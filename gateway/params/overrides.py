"""The overrides file: AG_* values a PARAM_SET changed, persisted as YAML and applied over the config file at
the next start, except those that would relax it (the config file is the floor; see gateway.params)."""

from __future__ import annotations

import dataclasses
import errno
import logging
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import yaml

from gateway.params.table import _BY_KEY, config_value
from gateway.safety.checks import ConfigError
from gateway.textfile import parse_yaml, read_text_file

if TYPE_CHECKING:
    from gateway.config import GatewayConfig

log = logging.getLogger("gateway.params")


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
