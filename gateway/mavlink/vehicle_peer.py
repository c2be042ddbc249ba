"""One vehicle: the vehicle link's one vehicle peer, the identities no GCS may claim, and the `links:` settings.

Rules (issue 10, "one vehicle"; times are time.monotonic() s):

* The vehicle link holds and sends to exactly one peer, the vehicle: the address `links.vehicle_peer`
  names (udpin), the one peer a udpout, tcp or serial link has by nature, or else (udpin, tcpin) the first
  source whose frames include an autopilot HEARTBEAT (autopilot != MAV_AUTOPILOT_INVALID and a vehicle
  MAV_TYPE). Until then nothing is sent on the link, so nothing reaches a vehicle unjudged, and nothing read
  from it is routed or observed. A udpout vehicle link takes datagrams from the address it sends to only.
* Frames from any other source on the vehicle link are dropped and counted (`LinkCounters.foreign`); they
  are never routed nor observed (the vehicle state sees the vehicle peer only) and nothing is sent to their
  source. A STATUSTEXT names such a source (once per source, at most NOTICE_BURST per NOTICE_PERIOD_S).
* Re-acquisition: a new source becomes the vehicle peer only when the vehicle peer has been silent for more
  than `links.vehicle_switch_s` and the newcomer's autopilot HEARTBEAT comes from a system id the vehicle
  has shown (a reboot, a reconnect from a new port). The switch is announced. Never two vehicle peers at
  once; a configured address or a udpout/tcp/serial link never switches.
* GCS links: a frame whose source system is one the vehicle peer has shown in an autopilot HEARTBEAT is
  dropped and counted (`LinkCounters.claims`): any component of it, the gateway's own (sysid, 191) among
  them. Before the vehicle is known, frames claiming the gateway's own component as it is then (system
  OWN_SYSID_BEFORE_VEHICLE, component 191) are. The check costs nothing on the hot path: links make it only
  for a system id the GCS peer has not shown yet (gateway.mavlink.links).

A vehicle peer that takes over first by sending an autopilot HEARTBEAT before the real vehicle does is the
limit of the automatic choice: give `links.vehicle_peer` (or a udpout/serial vehicle link) where other
hosts can reach the vehicle port.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from gateway.mavlink import messages
from gateway.mavlink.frames import STX_V2, FrameHeader
from gateway.mavlink.links import (DEFAULT_MAX_PEERS, DEFAULT_PEER_IDLE_S, Link, LinkError, Peer, RawFrame, UdpLink,
                                   parse_url)
from gateway.safety.checks import ConfigError, section_fields

log = logging.getLogger("gateway.mavlink.vehicle_peer")

Notify = Callable[[str, int], object]
"""notify(text, severity): a STATUSTEXT to the GCSs (gateway.component.Component.statustext)."""

OWN_SYSID_BEFORE_VEHICLE = 1     # gateway.component's system id until the vehicle's is known
OWN_COMPID = messages.MAV_COMP_ID_ONBOARD_COMPUTER
NOTICE_PERIOD_S = 10.0           # at most NOTICE_BURST STATUSTEXTs per kind (foreign source, claim) per period
NOTICE_BURST = 3
_NOTICED_MAX = 64                # sources remembered as announced (then forgotten all at once)
_HB_TYPE = messages.field_offset(messages.HEARTBEAT, "type")
_HB_AUTOPILOT = messages.field_offset(messages.HEARTBEAT, "autopilot")


# ------------------------------------------------------------------------------------------ settings

@dataclass(frozen=True)
class LinkSettings:
    """The `links:` section of the configuration.

    vehicle, gcs: the link URLs (gateway.mavlink.links.parse_url) used when the command line gives no
        --vehicle / --gcs: one vehicle URL, a list of GCS URLs (None / empty: the command line's defaults).
    vehicle_peer: "HOST:PORT", the vehicle's address on a udpin vehicle link (its only peer from the start;
        nothing else is ever taken), or None: the first source with an autopilot HEARTBEAT.
    vehicle_switch_s: s, how long the vehicle peer must have been silent before a new source with an
        autopilot HEARTBEAT of the vehicle's system id replaces it.
    peer_idle_s: s, a udpin peer that sends nothing this long is forgotten (GCS links).
    max_peers: peers per multi-peer link (udpin, tcpin); a new one replaces the longest idle.
    rate_limit_hz: frames/s each GCS peer may send toward the vehicle (token bucket; 0: no limit);
        rate_burst: frames it may send at once. The defaults are 8 x a 250 Hz setpoint stream and a burst
        larger than any GCS's connection-time requests, so a real client never meets them.
    """

    vehicle: str | None = None
    gcs: tuple[str, ...] = ()
    vehicle_peer: str | None = None
    vehicle_switch_s: float = 5.0
    peer_idle_s: float = DEFAULT_PEER_IDLE_S
    max_peers: int = DEFAULT_MAX_PEERS
    rate_limit_hz: float = 2000.0
    rate_burst: int = 1000

    def __post_init__(self) -> None:
        def set_(name: str, v: object) -> None:                      # a frozen dataclass
            object.__setattr__(self, name, v)

        gcs = [self.gcs] if isinstance(self.gcs, str) else self.gcs
        if not isinstance(gcs, (list, tuple)):
            raise ConfigError("links.gcs", f"must be a list of link URLs, got {self.gcs!r}")
        set_("gcs", tuple(_url(u, f"links.gcs[{i}]") for i, u in enumerate(gcs)))
        if self.vehicle is not None:
            set_("vehicle", _url(self.vehicle, "links.vehicle"))
        if self.vehicle_peer is not None:
            set_("vehicle_peer", _host_port(self.vehicle_peer, "links.vehicle_peer"))
        set_("vehicle_switch_s", _float(self.vehicle_switch_s, "links.vehicle_switch_s", 2.0, 600.0,
                                        "a vehicle sends a HEARTBEAT every second"))
        set_("peer_idle_s", _float(self.peer_idle_s, "links.peer_idle_s", 2.0, 3600.0,
                                   "GCSs send a HEARTBEAT every second"))
        set_("max_peers", _int(self.max_peers, "links.max_peers", 1, 1024))
        rate = _float(self.rate_limit_hz, "links.rate_limit_hz", 0.0, 1e6, "")
        if 0.0 < rate < 300.0:
            raise ConfigError("links.rate_limit_hz", f"must be 0 (no limit) or >= 300 (a 250 Hz setpoint stream "
                                                     f"and its telemetry requests), got {self.rate_limit_hz!r}")
        set_("rate_limit_hz", rate)
        set_("rate_burst", _int(self.rate_burst, "links.rate_burst", 10, 1_000_000))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "LinkSettings":
        """Build from the YAML section; unknown keys and bad values raise ConfigError."""
        return cls(**section_fields(cls, "links", data))

    @property
    def vehicle_address(self) -> tuple[str, int] | None:
        """vehicle_peer as (host, port), or None."""
        if self.vehicle_peer is None:
            return None
        host, _, port = self.vehicle_peer.rpartition(":")
        return host.strip("[]"), int(port)


def _float(value: Any, key: str, lo: float, hi: float, why: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(key, f"must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(key, f"must be in [{lo:g}, {hi:g}]{f' ({why})' if why else ''}, got {value!r}")
    return float(value)


def _int(value: Any, key: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(key, f"must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(key, f"must be in [{lo}, {hi}], got {value!r}")
    return value


def _url(value: Any, key: str) -> str:
    """A link URL that parses (gateway.mavlink.links.parse_url), stripped; ConfigError otherwise."""
    if not isinstance(value, str):
        raise ConfigError(key, f"must be a link URL, got {value!r}")
    try:
        return parse_url(value).url
    except LinkError as e:
        raise ConfigError(key, str(e)) from None


def _host_port(value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(key, f"must be HOST:PORT, got {value!r}")
    host, sep, port = value.strip().rpartition(":")
    if not sep or not host.strip("[]") or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(key, f"must be HOST:PORT with a port 1..65535, got {value!r}")
    return value.strip()


# ------------------------------------------------------------------------------------------ heartbeats

def autopilot_heartbeat(frame: bytes) -> bool:
    """True if `frame` (a whole, CRC-checked frame) is a HEARTBEAT of a vehicle's autopilot
    (messages.is_vehicle_autopilot: the same test as the vehicle state's)."""
    if frame[0] == STX_V2:
        hl, msgid = 10, frame[7] | (frame[8] << 8) | (frame[9] << 16)
    else:
        hl, msgid = 6, frame[5]
    if msgid != messages.HEARTBEAT:
        return False
    plen = frame[1]
    mav_type = frame[hl + _HB_TYPE] if _HB_TYPE < plen else 0          # MAVLink 2 zero truncation
    autopilot = frame[hl + _HB_AUTOPILOT] if _HB_AUTOPILOT < plen else 0
    return messages.is_vehicle_autopilot(mav_type, autopilot)


def _autopilot_sysid(raws: list[RawFrame]) -> int | None:
    """The system id of the first autopilot HEARTBEAT among (frame, msgid, sysid, info) frames, or None."""
    for frame, msgid, sysid, info in raws:
        if msgid == messages.HEARTBEAT and info is not None and autopilot_heartbeat(frame):
            return int(sysid)
    return None


def _where(address: object) -> str:
    if isinstance(address, tuple) and len(address) >= 2:
        return f"{address[0]}:{address[1]}"
    return str(address)


# ------------------------------------------------------------------------------------------ the gate

class VehiclePeerGate:
    """Installs the rules of the module docstring on a router's links (`router.vehicle`, `router.gcs_links`)
    and observes the vehicle's HEARTBEATs on `router` (`add_observer`) to learn the vehicle's system ids.

    notify(text, severity): STATUSTEXT to the GCSs (None: logged only; settable later). Counters: the
    links' `foreign` and `claims`, and here `switches` (vehicle peer replaced).
    """

    def __init__(self, router: Any, settings: LinkSettings | None = None, notify: Notify | None = None) -> None:
        self.vehicle: Link = router.vehicle
        self.gcs_links: list[Link] = list(router.gcs_links)
        self.notify = notify
        self.settings = LinkSettings()
        self.sysids: set[int] = set()        # system ids the vehicle peer has sent autopilot HEARTBEATs from
        self.switches = 0
        self._noticed: dict[str, set[object]] = {"foreign": set(), "claim": set()}
        self._notice_t: dict[str, list[float]] = {"foreign": [], "claim": []}   # times of the recent ones
        self.vehicle.gate = self
        for g in self.gcs_links:
            g.claims = self
        router.add_observer(messages.HEARTBEAT, self._observe_heartbeat, from_vehicle=True)
        self.configure(settings or LinkSettings())

    def configure(self, settings: LinkSettings) -> None:
        """Apply the `links:` settings (at start; a vehicle_peer needs a udpin vehicle link: ConfigError)."""
        address = settings.vehicle_address
        if address is not None and address != self.settings.vehicle_address:
            if not isinstance(self.vehicle, UdpLink) or self.vehicle.spec.kind != "udpin":
                raise ConfigError("links.vehicle_peer", f"needs a udpin vehicle link, not {self.vehicle.spec.url}")
            try:
                self.vehicle.set_fixed_peer(*address)
            except Exception as e:        # LinkError (cannot resolve): one line naming the key
                raise ConfigError("links.vehicle_peer", str(e)) from None
        self.settings = settings
        self.vehicle.set_peer_limits(settings.peer_idle_s, settings.max_peers)
        for g in self.gcs_links:
            g.set_peer_limits(settings.peer_idle_s, settings.max_peers, settings.rate_limit_hz, settings.rate_burst)

    @property
    def peer(self) -> Peer | None:
        """The vehicle peer, or None while there is none."""
        peers = self.vehicle.peers
        return peers[0] if peers else None

    # -- the vehicle link (links.VehicleGate)
    def admit(self, link: Link, address: object, raws: list[RawFrame], now: float, current: Peer | None,
              locked: bool) -> bool:
        sysid = None if locked else _autopilot_sysid(raws)
        if sysid is not None:
            if current is None and (not self.sysids or sysid in self.sysids):
                self._take(sysid)
                self._say(f"vehicle is {_where(address)} (system {sysid})", messages.SEVERITY_NOTICE)
                return True
            if (current is not None and sysid in self.sysids
                    and now - current.last_rx > self.settings.vehicle_switch_s):
                self.switches += 1
                self._say(f"vehicle now {_where(address)}, was {_where(current.address)} "
                          f"(silent {now - current.last_rx:.0f} s)", messages.SEVERITY_WARNING)
                return True
        link.counters.foreign += len(raws)
        if current is not None:                   # before the vehicle is known its own first frames land here
            self._notice("foreign", address, now, f"vehicle port: dropped {_where(address)}, not the vehicle")
        return False

    def _take(self, sysid: int) -> None:
        if sysid not in self.sysids:
            self.sysids.add(sysid)
            for g in self.gcs_links:
                g.forget_sysid(sysid)

    def _observe_heartbeat(self, link: Link, header: FrameHeader, frame: bytes) -> None:
        if header.sysid not in self.sysids and autopilot_heartbeat(frame):
            self._take(header.sysid)
            log.info("vehicle: system %d", header.sysid)

    # -- GCS links (links.IdentityClaims)
    def is_claim(self, sysid: int, frame: bytes) -> bool:
        if self.sysids:
            return sysid in self.sysids
        compid = frame[6] if frame[0] == STX_V2 else frame[4]
        return sysid == OWN_SYSID_BEFORE_VEHICLE and compid == OWN_COMPID

    def on_claim(self, link: Link, peer: Peer, sysid: int, now: float) -> None:
        self._notice("claim", (peer.address, sysid), now, f"{link.name}: dropped {_where(peer.address)} claiming "
                     f"{'vehicle' if self.sysids else 'gateway'} system {sysid}")

    # -- reporting
    def _notice(self, kind: str, key: object, now: float, text: str) -> None:
        """Say `text` once per `key`, at most NOTICE_BURST times per NOTICE_PERIOD_S per kind (a flood of
        sources is not a flood of STATUSTEXTs)."""
        seen = self._noticed[kind]
        recent = self._notice_t[kind]
        recent[:] = [t for t in recent if now - t < NOTICE_PERIOD_S]
        if key in seen or len(recent) >= NOTICE_BURST:
            return
        if len(seen) >= _NOTICED_MAX:
            seen.clear()
        seen.add(key)
        recent.append(now)
        self._say(text, messages.SEVERITY_WARNING)

    def _say(self, text: str, severity: int) -> None:
        """To `notify` (the gateway's STATUSTEXT, which logs it too), else to the log."""
        if self.notify is not None:
            self.notify(text, severity)
        else:
            log.warning("%s", text)

    def status(self) -> str:
        """For the status line (gateway.status.StatusLine.extra): the vehicle peer (or none) and its switches;
        the frames dropped from other vehicle-port sources (foreign), claiming a protected identity (claims)
        and over a peer's rate (rate-limited); GCS peers forgotten idle (expired) and replaced (evicted)."""
        p = self.peer
        gcs = [g.counters for g in self.gcs_links]
        return (f"peers: vehicle {_where(p.address) if p else 'none'} (switches {self.switches}), "
                f"foreign {self.vehicle.counters.foreign}, claims {sum(c.claims for c in gcs)}, "
                f"rate-limited {sum(c.rate_limited for c in gcs)}, gcs peers "
                f"{sum(g.peer_count for g in self.gcs_links)} (expired {sum(c.peers_expired for c in gcs)}, "
                f"evicted {sum(c.peers_evicted for c in gcs)})")
