"""The start banner: one log line that says what this run of the gateway is, for the journal.

    altguard gateway 0.1.0: vehicle serial /dev/ttyAMA0,921600 | gcs udpout:192.168.1.10:14550 |
    ceiling 10.0 m, boundary 9.0 m above home | thrust semantics thrust, fallback brake, hover 0.4 |
    signing off (GCS frames not authenticated) | filtering | limits as in /etc/altguard/gateway.yaml

Everything in it is read from the configuration in force and the open links (a link asked for on port 0
is named with the port it was bound to); heights are metres above home. The signing part says "off" when the gateway neither verifies GCS frames nor holds a vehicle key,
the last part names the relaxed parameters (`ParamServer.relaxed_status`) when any limit is more
permissive than the config file's.
"""

from __future__ import annotations

from typing import Sequence

from gateway import __version__
from gateway.config import GatewayConfig
from gateway.mavlink.links import Link
from gateway.mavlink.signing import SigningSettings


def start_banner(config: GatewayConfig, links: Sequence[Link], relaxed: str, http: str | None = None) -> str:
    """The banner line (see the module docstring). links: vehicle first. relaxed: the relaxed state as the
    status line says it (`ParamServer.relaxed_status`, 'RELAXED ...'; '' when nothing is relaxed). http: the
    status server's URL, if one runs."""
    s, g = config.safety, config.gateway
    parts = [f"altguard gateway {__version__}: " + " | ".join(
        f"{link.name} {'serial ' if link.spec.kind == 'serial' else ''}{link.bound_url}" for link in links)]
    parts.append(f"ceiling {s.ceiling_height_m:.1f} m, boundary {-s.z_boundary_ned:.1f} m above home")
    hover = g.hover_thrust if isinstance(g.hover_thrust, str) else f"{g.hover_thrust:g}"
    parts.append(f"thrust semantics {g.thrust_semantics}, fallback {g.fallback}, hover {hover}")
    sig = config.signing
    if sig == SigningSettings():
        parts.append("signing off (GCS frames not authenticated)")
    else:
        keys = ", ".join(sorted({*sig.keys, *sig.passphrases})) or "none"
        parts.append(f"signing GCS {sig.gcs}, keys for {keys}")
    parts.append("MONITOR-ONLY (nothing is changed)" if g.monitor_only else
                 "filtering" if s.enabled else "FILTER DISABLED")
    parts.append(relaxed or f"limits as in {(config.floor or config).source}")
    if http is not None:
        parts.append(f"status page {http}")
    return " | ".join(parts)
