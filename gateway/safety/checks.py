"""The configuration's error and the checks every section shares: `ConfigError` (naming the key and the
reason), `section_fields` (a YAML section into a dataclass's keyword arguments, unknown keys refused) and
`number` (a finite number, optionally bounded). Imports nothing of the gateway: every layer's settings
(the filter's, the links', signing's, the logs', the app's) use it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any


class ConfigError(ValueError):
    """An invalid configuration value. `str(e)` is `"{key}: {reason}"`, e.g. `"safety.beta: ..."`."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


def section_fields(cls: type, name: str, data: Mapping[str, Any] | None) -> dict[str, Any]:
    """The keyword arguments of dataclass `cls` from the parsed YAML section `name` (None, an empty section:
    none); ConfigError naming the section if it is not a mapping, or `name.key` for a key `cls` lacks."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(name, f"must be a mapping, not {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise ConfigError(f"{name}.{key}", f"unknown key (known: {', '.join(sorted(known))})")
    return dict(data)


def number(value: Any, key: str, *, positive: bool = False, lo: float | None = None,
           hi: float | None = None) -> float:
    """`value` as a float: a finite number (not a bool), > 0 if `positive`, within [lo, hi] where given;
    ConfigError naming `key` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(key, f"must be finite, got {value!r}")
    if positive and v <= 0.0:
        raise ConfigError(key, f"must be > 0, got {value!r}")
    if lo is not None and v < lo:
        raise ConfigError(key, f"must be >= {lo:g}, got {value!r}")
    if hi is not None and v > hi:
        raise ConfigError(key, f"must be <= {hi:g}, got {value!r}")
    return v
