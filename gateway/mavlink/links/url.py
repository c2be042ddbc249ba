"""Link URLs as MAVProxy and pymavlink write them (`parse_url`), and `open_link`, which makes the link."""

from __future__ import annotations

import re

from gateway.mavlink.links.base import SYSTEM, Link, LinkError, LinkSpec, Platform
from gateway.mavlink.links.serial import SerialLink, parse_serial
from gateway.mavlink.links.tcp import TcpClientLink, TcpServerLink
from gateway.mavlink.links.udp import UdpLink

_URL_FORMS = ("udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:BCAST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or "
              "DEVICE[,BAUD][,rtscts] / DEVICE:BAUD")
_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "udpbcast": "udpout", "tcp": "tcp",
            "tcpin": "tcpin"}


def parse_url(url: str) -> LinkSpec:
    """Parse a link URL. Raises LinkError with the reason.

    ``udpin:HOST:PORT`` listen (``udp:`` is an alias, as in pymavlink); ``udpout:HOST:PORT`` send to
    HOST:PORT and receive its replies (``udpbcast:`` is the same toward a broadcast address, as MAVProxy
    users write it); ``tcp:HOST:PORT`` connect (and reconnect); ``tcpin:HOST:PORT`` listen for TCP
    clients; a path is a serial device (``gateway.mavlink.links.serial.parse_serial``). ``scheme://`` is
    accepted too. PORT 0 (an ephemeral port) is allowed for the listening kinds.
    """
    text = url.strip()
    m = re.fullmatch(r"([A-Za-z]+):(?://)?(.*)", text)
    if m and m.group(1).lower() in _SCHEMES:
        kind = _SCHEMES[m.group(1).lower()]
        rest = m.group(2)
        host, sep, port_text = rest.rpartition(":")
        host = host.strip("[]")
        if not sep or not host or not port_text.isdigit():
            raise LinkError(f"bad link URL {url!r}: expected {kind}:HOST:PORT")
        port = int(port_text)
        if not (0 <= port <= 65535) or (port == 0 and kind in ("udpout", "tcp")):
            raise LinkError(f"bad link URL {url!r}: port {port} out of range")
        return LinkSpec(kind=kind, url=text, host=host, port=port)
    if text.startswith("/"):
        return parse_serial(text)
    raise LinkError(f"bad link URL {url!r}: expected {_URL_FORMS}")


def open_link(url: str | LinkSpec, name: str | None = None, platform: Platform | None = None) -> Link:
    """Create and open the link for a URL or spec (sockets bound, device opened). Raises LinkError. A
    platform other than SYSTEM (the default) has UDP links only."""
    platform = SYSTEM if platform is None else platform
    spec = url if isinstance(url, LinkSpec) else parse_url(url)
    name = name or spec.url
    if spec.kind in ("udpin", "udpout"):
        return UdpLink(spec, name, platform)
    if platform is not SYSTEM:
        raise LinkError(f"{spec.url}: only UDP links run on this platform")
    if spec.kind == "tcp":
        return TcpClientLink(spec, name)
    if spec.kind == "tcpin":
        return TcpServerLink(spec, name)
    return SerialLink(spec, name)


