"""MAVLink links: UDP (in/out), TCP (client/server) and serial, non-blocking, with per-link counters.

URLs as MAVProxy and pymavlink write them (see parse_url); open one with ``open_link(url, name)``.

A link has *peers*: the remote ends it talks to. ``udpin`` remembers every address a valid frame came
from, ``tcpin`` has one peer per accepted client, ``udpout``/``tcp``/serial have exactly one. Each peer
records the system ids it has sent (CRC-checked frames only), which the router uses for targeted
frames; ``Link.sysids`` is the union over the link's peers.

Peer bookkeeping (``set_peer_limits``): a ``udpin`` peer that sends nothing for ``peer_idle_s`` (default
10 s; a GCS HEARTBEAT every second keeps it) is forgotten at the next ``tick``; a multi-peer link holds at
most ``max_peers`` (default 16): a new one replaces a peer that sent a single read, the longest idle of
those first, else the longest idle peer; each peer may have a token-bucket rate limit (frames/s and
burst, off by default). The vehicle link has a ``gate`` (gateway.mavlink.vehicle_peer): it holds and
sends to exactly one peer, the vehicle, and what other sources send is handed to the gate and dropped.
GCS links may have ``claims``: frames from a system id the peer has not shown yet are checked, and those
claiming a protected identity (the vehicle's) are dropped. Every drop is counted in ``LinkCounters``.

Links take their sockets and clocks from a `Platform` (default `SYSTEM`: the operating system's sockets,
time.monotonic() and time.time(), kernel receive times where Linux gives them). UDP links also run on
another platform (the lockstep harness, altguard_tools.lockstep: in-memory datagrams on a virtual clock);
that is the one seam, so their logic is the same bytes either way.

Every link presents one file descriptor (``fileno()``) to the router's selector: the socket itself
for UDP, an internal epoll set (listening socket, clients, pending connect, pending output) for TCP
and serial. When it is readable the router iterates ``read_raw()``, which drains the link (up to a
batch limit) and yields the frames of each read as soon as it is read. ``tick(now)`` does the slow work
(reconnects) and is called by the router about ten times a second.

Sending never blocks: UDP datagrams that the kernel refuses (EAGAIN, no route) are counted as
``dropped``; stream links queue up to 1 MiB of output and drop whole frames beyond that, or while
disconnected. Linux only (epoll). Serial links are in ``serial`` (pyserial).

The package, one module per part: `base` (platform, spec, counters, peers, the gate and claim protocols,
`Link`), `url` (parse_url, open_link), `kernel_time` (the kernel receive-time probe), `udp`, `stream` (the
byte-stream machinery of TCP and serial), `tcp`, `serial`. The names the rest of the gateway uses are
re-exported here.
"""

from gateway.mavlink.links.base import (DEFAULT_MAX_PEERS, DEFAULT_PEER_IDLE_S, READ_BATCH, SOCKET_BUFFER_BYTES, SYSTEM,
                                        IdentityClaims, Link, LinkCounters, LinkError, LinkSpec, Peer, Platform,
                                        RawBatch, RawFrame, VehicleGate)
from gateway.mavlink.links.kernel_time import kernel_stamps_arrivals
from gateway.mavlink.links.serial import SerialLink, parse_serial
from gateway.mavlink.links.stream import RECONNECT_MAX_S, RECONNECT_MIN_S, STREAM_TX_LIMIT_BYTES, StreamLink
from gateway.mavlink.links.tcp import TcpClientLink, TcpServerLink
from gateway.mavlink.links.udp import UdpLink
from gateway.mavlink.links.url import open_link, parse_url

__all__ = ["DEFAULT_MAX_PEERS", "DEFAULT_PEER_IDLE_S", "READ_BATCH", "RECONNECT_MAX_S", "RECONNECT_MIN_S",
           "SOCKET_BUFFER_BYTES", "STREAM_TX_LIMIT_BYTES", "SYSTEM", "IdentityClaims", "Link", "LinkCounters",
           "LinkError", "LinkSpec", "Peer", "Platform", "RawBatch", "RawFrame", "SerialLink", "StreamLink",
           "TcpClientLink", "TcpServerLink", "UdpLink", "VehicleGate", "kernel_stamps_arrivals", "open_link",
           "parse_serial", "parse_url"]
