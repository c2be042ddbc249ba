"""Trusted local sources: denied readings let through from one named source (config `gateway.trusted_sources`).

The policy table denies every external estimate and sensor reading (they can fake the height). Indoors the
vehicle needs one: a motion-capture bridge or a VIO node on the companion computer sends ODOMETRY or
VISION_POSITION_ESTIMATE. Each entry of the list names one message and the source it is accepted from:

    gateway:
      trusted_sources:
        - {message: ODOMETRY, link: gcs1, address: 127.0.0.1}     # the VIO node on this computer
        - {message: DISTANCE_SENSOR, link: gcs, address: "127.0.0.1:14650", sysid: 1, compid: 158}

    message   a message name the policy table denies and lists as trustable (`policy.TRUSTABLE_MESSAGES`:
              external position/velocity, range/baro/IMU, optical flow, airspeed, landing target, 3D
              obstacles, traffic and battery reports). Setpoints and commands the guards judge, messages
              that pass anyway, and the other denied rows (side doors, keys, home, simulation input) are
              refused with the reason.
    link      the GCS link's name as the gateway names it: `gcs` with one GCS link, `gcs0`, `gcs1`, ... in
              the order given with several.
    address   the peer's IP address, optionally with its UDP/TCP port: `127.0.0.1`, `127.0.0.1:14650`,
              `[::1]:14650` (a literal address, not a host name).
    sysid, compid   the MAVLink source system / component of the frame (0..255).

Every given field must match (a frame of that message from any other link, address or id stays denied,
counted and announced like before). `link` or `address` is required: a system or component id alone is
no restriction, since any client can put any id in its frames. Nothing else changes: every other message
from the trusted source is judged as before, and the list is configuration only (no AG_* parameter, so
no PARAM_SET and no overrides file can change it). The gateway announces the list at start (log and
STATUSTEXT; the STATUSTEXT again every minute) and counts the frames it let through on the status line
(`TrustedSources.status`).
"""

from __future__ import annotations

import ipaddress
import re
from collections import Counter
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Iterable, Mapping, Sequence

from gateway.guards import policy
from gateway.safety.config import ConfigError

FIELDS = ("message", "link", "address", "sysid", "compid")
_ADDRESS = re.compile(r"^(?:\[(?P<v6>[^\]]+)\]|(?P<host>[^:]+))(?::(?P<port>\d{1,5}))?$|^(?P<bare6>[0-9a-fA-F:]+)$")
IpAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


@dataclass(frozen=True, slots=True)
class TrustedSource:
    """One entry: `message` passes from frames matching every restriction given (None: not restricted)."""

    message: str
    link: str | None = None
    host: IpAddress | None = None
    port: int | None = None
    sysid: int | None = None
    compid: int | None = None

    def matches(self, link_name: str, address: object, sysid: int, compid: int) -> bool:
        """True if a frame from link `link_name`, peer `address` ((host, port, ...) of a socket; anything
        else never matches an address restriction) and source (sysid, compid) is from this source."""
        if self.link is not None and link_name != self.link:
            return False
        if self.sysid is not None and sysid != self.sysid:
            return False
        if self.compid is not None and compid != self.compid:
            return False
        if self.host is not None:
            if not isinstance(address, tuple) or len(address) < 2:
                return False
            try:
                host = ipaddress.ip_address(str(address[0]).split("%", 1)[0])
            except ValueError:
                return False
            if isinstance(host, ipaddress.IPv6Address) and host.ipv4_mapped is not None:
                host = host.ipv4_mapped
            if host != self.host or (self.port is not None and address[1] != self.port):
                return False
        return True

    def describe(self) -> str:
        """'ODOMETRY from link gcs1, 127.0.0.1:14650, sysid 1' (for the log and STATUSTEXT)."""
        where = []
        if self.link is not None:
            where.append(f"link {self.link}")
        if self.host is not None:
            host = f"[{self.host}]" if self.host.version == 6 and self.port is not None else str(self.host)
            where.append(host if self.port is None else f"{host}:{self.port}")
        where += [f"{k} {v}" for k, v in (("sysid", self.sysid), ("compid", self.compid)) if v is not None]
        return f"{self.message} from {', '.join(where)}"


def parse(entry: Any, key: str) -> TrustedSource:
    """One entry of the list (a mapping, see the module docstring); ConfigError naming `key` (and the field)."""
    if not isinstance(entry, Mapping):
        raise ConfigError(key, f"must be a mapping with message and link and/or address, got {entry!r}")
    for name in entry:
        if name not in FIELDS:
            raise ConfigError(f"{key}.{name}", f"unknown field (known: {', '.join(FIELDS)})")
    message = entry.get("message")
    if not isinstance(message, str):
        raise ConfigError(f"{key}.message", f"must be a MAVLink message name, got {message!r}")
    _check_message(message, f"{key}.message")
    if entry.get("link") is None and entry.get("address") is None:
        raise ConfigError(key, "needs link and/or address: a sysid or compid alone is no restriction "
                               "(any client can send any id)")
    link = entry.get("link")
    if link is not None and (not isinstance(link, str) or not link):
        raise ConfigError(f"{key}.link", f"must be a GCS link name (gcs, gcs0, gcs1, ...), got {link!r}")
    host, port = (None, None) if entry.get("address") is None else _address(entry["address"], f"{key}.address")
    ids = {}
    for name in ("sysid", "compid"):
        v = entry.get(name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255):
            raise ConfigError(f"{key}.{name}", f"must be a whole number 0..255, got {v!r}")
        ids[name] = v
    return TrustedSource(message, link, host, port, ids["sysid"], ids["compid"])


def _check_message(message: str, key: str) -> None:
    if message not in policy.DIALECT_MESSAGES:
        raise ConfigError(key, f"unknown MAVLink message {message!r}")
    rule = policy.MESSAGES.get(message, policy.NOT_LISTED)
    if rule.policy is policy.Policy.GUARD:
        raise ConfigError(key, f"{message} is judged by the {rule.guard} guard, not denied: it cannot be trusted")
    if rule.policy is policy.Policy.PASS:
        raise ConfigError(key, f"{message} is not denied (it passes already): nothing to trust")
    if message not in policy.TRUSTABLE_MESSAGES:
        raise ConfigError(key, f"{message} cannot be trusted ({rule.why}); only sensor readings and "
                               "estimates can")


def _address(value: Any, key: str) -> tuple[IpAddress, int | None]:
    m = _ADDRESS.match(value) if isinstance(value, str) else None
    try:
        if m is None:
            raise ValueError
        host = ipaddress.ip_address(m.group("v6") or m.group("host") or m.group("bare6"))
        port = int(m.group("port")) if m.group("port") else None
        if port is not None and not 1 <= port <= 65535:
            raise ValueError
    except ValueError:
        raise ConfigError(key, f"must be an IP address with an optional port (127.0.0.1, 127.0.0.1:14650, "
                               f"[::1]:14650), got {value!r}") from None
    return host, port


def validate(value: Any, key: str = "gateway.trusted_sources") -> tuple[Mapping[str, Any], ...]:
    """The config value checked (every entry parsed) and normalised to read-only mappings, as given."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(key, f"must be a list of {{message, link, address, sysid, compid}}, got {value!r}")
    for i, entry in enumerate(value):
        parse(entry, f"{key}[{i}]")
    return tuple(MappingProxyType(dict(entry)) for entry in value)


class TrustedSources:
    """The configured entries by message id, and what they let through (`passed`: message name -> frames)."""

    def __init__(self, entries: Iterable[Mapping[str, Any]], key: str = "gateway.trusted_sources",
                 gcs_links: Sequence[str] | None = None) -> None:
        """`gcs_links`: the names of the gateway's GCS links (None: not checked); an entry naming another
        link raises ConfigError naming its key."""
        self.sources = tuple(parse(e, f"{key}[{i}]") for i, e in enumerate(entries))
        if gcs_links is not None:
            for i, s in enumerate(self.sources):
                if s.link is not None and s.link not in gcs_links:
                    raise ConfigError(f"{key}[{i}].link", f"unknown link {s.link!r}: the GCS links are "
                                                          f"{', '.join(gcs_links) or 'none'}")
        self.by_msgid: dict[int, tuple[TrustedSource, ...]] = {}
        for s in self.sources:
            msgid = policy.DIALECT_MESSAGES[s.message]
            self.by_msgid[msgid] = self.by_msgid.get(msgid, ()) + (s,)
        self.passed: Counter[str] = Counter()

    def admits(self, msgid: int, link_name: str, address: object, sysid: int, compid: int) -> bool:
        """True (and counted) if a frame of `msgid` from this source is trusted."""
        sources = self.by_msgid.get(msgid)
        if sources is None or not any(s.matches(link_name, address, sysid, compid) for s in sources):
            return False
        self.passed[sources[0].message] += 1
        return True

    def start_notices(self) -> list[str]:
        """What to announce at start: one line per entry."""
        return [f"trusted source: {s.describe()} passes (policy: deny)" for s in self.sources]

    def status(self) -> str:
        """For the status line: 'trusted ODOMETRY 120' ('' without entries)."""
        if not self.sources:
            return ""
        names = dict.fromkeys(s.message for s in self.sources)
        return "trusted " + " ".join(f"{n} {self.passed[n]}" for n in names)
