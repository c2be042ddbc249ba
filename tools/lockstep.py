"""One lockstep world: the shipped gateway and the simulated vehicle in one process, on one virtual clock.

    world = World(gateway=load_config(None))            # through the gateway (None: straight to the vehicle)
    client = world.client()                             # an altguard_tools.client.Client on the GCS port
    client.wait_for_vehicle(5.0)
    ...                                                 # every wait steps the world
    world.peak_m                                        # the truth: the highest height above home so far

    World(gateway=cfg, fake_vehicle=True)                # no simulator: RawEndpoints (world.endpoint) speak
                                                        # for the vehicle at world.vehicle_address()

What runs is what the processes run:

* the gateway as `gateway.app.build` wires it for the command line (router, vehicle peer gate, policy,
  every guard, the held-setpoint service, observers, TIMESYNC, signing, the gateway's own component, logs),
  with its links opened from the same URLs (`udpin:127.0.0.1:14540` for the vehicle, `udpin:127.0.0.1:
  14550+i` for the GCSs) by `gateway.mavlink.links.open_link`, so the link code (peers, the vehicle gate,
  rate limits, kernel receive times) is the shipped one;
* the vehicle as `sim-vehicle` builds it (`sim_vehicle.loop.build_vehicle`: the autopilot flavour and
  setpoint latch, its parameters, its MAVLink face, the config's `world:` section: link delays inside the
  simulator, sensor noise, gusts), stepped by `sim_vehicle.loop.VehicleLoop` as `sim-vehicle` steps it;
* clients are `altguard_tools.client.Client`s, the same library the tests use over UDP.

What differs from the processes, and only this:

* **The clock.** One virtual clock (`VirtualClock`: monotonic seconds from `CLOCK_START_S`, the wall clock
  `WALL_EPOCH_S` later) drives everything in steps of the simulator's physics step (1 ms): each step is one
  physics step, then the vehicle sends what is due, the network delivers what has arrived, the vehicle reads
  its input, the gateway's router takes one loop turn (`Router.turn`: the links with input, backlogs,
  call_soon, link ticks, the timers that are due), and the network delivers again. So a reply is never
  faster than the step, the gateway's timers fire on the step at or after their deadline (a real process
  wakes within a fraction of a millisecond), and nothing is preempted: there is no scheduling jitter,
  and a process's CPU time does not exist (the vehicle's SYS_STATUS load reads 0).
* **The link.** UDP datagrams are in memory (`Network`, `VirtualSocket`): bound addresses, ports, datagram
  boundaries and kernel receive times (the step a datagram was delivered in, as SO_TIMESTAMPNS) as the
  operating system gives them; no buffer limits (nothing is dropped for a full socket). Between the vehicle
  and the gateway, both ways, the world's link model (`LinkModel`: latency, jitter, loss; duplication and
  reordering available, off by default), drawn from `seed`. The simulator's own `world:` link delays apply
  inside the simulator as they do in `sim-vehicle`.
* **Scheduling.** Nothing is preempted unless asked: `gateway_stall` / `vehicle_stall` (`Stall`, off by
  default) stall a process at random as a loaded machine deschedules it, from the seed.

Deterministic: the same arguments (and seed) give the same truth log and the same tlog bytes. The
gateway's log threads (flight CSV, tlog) write what the loop queued, in order; signing timestamps take the
virtual wall clock only where the gateway passes its clock (its own frames sign with the machine's wall
clock: a signed world is not bytewise deterministic).
"""

from __future__ import annotations

import itertools
import math
import random
import socket
import struct
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from altguard_tools.client import ArduPilotClient, Client, mavlink
from gateway.app import Gateway, build
from gateway.config import GatewayConfig, load_config
from gateway.mavlink.links import Link, Platform, UdpLink, open_link
from gateway.mavlink.router import Router
from gateway.params import load_overrides, read_overrides
from sim_vehicle.loop import STEP_S, VehicleLoop, build_vehicle
from sim_vehicle.mavlink_io import Machine, UdpEndpoint, parse_connect_url
from sim_vehicle.model import SimConfig, load_sim_config
from sim_vehicle.plant import Plant
from sim_vehicle.wire import FrameDecoder
from sim_vehicle.world import DelayLine

CLOCK_START_S = 1000.0          # the virtual monotonic clock at the start (a machine up for a while)
WALL_EPOCH_S = 1_767_225_600.0  # the virtual wall clock minus the monotonic one: 2026-01-01 00:00 UTC
HOST = "127.0.0.1"
VEHICLE_PORT = 14540            # the gateway's vehicle link (udpin), the simulator sends there (udpout)
GCS_PORT = 14550                # the gateway's first GCS link (udpin); straight to the vehicle: the client's
EPHEMERAL_PORTS = range(40000, 60000)
CLIENT_IDLE_S = 0.005           # what a client's wait round lets pass (the UDP clients sleep as long)
RECEIVED_BEFORE_S = 1e-6        # a client's stamp on what it reads, before now (less than a step)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")

Address = tuple[str, int]


def cli_config(config: str | Path | None = None, param_file: str | Path | None = None) -> GatewayConfig:
    """The configuration `gateway --config CONFIG --param-file PARAM_FILE` runs with (gateway.cli): the file
    (None: the packaged defaults) with the parameter file's overrides applied, the relaxing ones ignored
    (logged). Pass the same `param_file` to `World` for the sets to be persisted there."""
    cfg = load_config(config)
    if param_file is not None and read_overrides(Path(param_file)):
        cfg = load_overrides(param_file, cfg)
    return cfg


class VirtualClock:
    """Monotonic seconds (`now`), advanced only by the world; `wall()` is Unix seconds."""

    def __init__(self, start_s: float = CLOCK_START_S) -> None:
        self.now = start_s

    def monotonic(self) -> float:
        return self.now

    def wall(self) -> float:
        return self.now + WALL_EPOCH_S


@dataclass(frozen=True)
class LinkModel:
    """One direction of the network between the vehicle and the gateway: every datagram is lost with
    probability `loss`, else delivered after `latency_s` plus a jitter uniform in [0, `jitter_s`] (s), in
    the order sent unless `reorder`; with probability `duplicate` it is delivered twice."""

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: bool = False

    @property
    def ideal(self) -> bool:
        return not (self.latency_s or self.jitter_s or self.loss or self.duplicate)


IDEAL = LinkModel()


@dataclass(frozen=True)
class Stall:
    """A process descheduled by a loaded machine: stalls start at random, `rate_hz` a second on average, each
    lasting a time uniform in [`min_s`, `max_s`] (s). A stalled gateway takes no router turn (its timers, the
    held setpoint's re-emission, wait; what arrives waits in its sockets with its kernel receive time); a
    stalled vehicle steps its physics on the command it has (as `sim-vehicle` catches up after a stall,
    `MAX_STEPS_PER_WAKE` steps at a time) but reads and sends nothing until the stall ends."""

    rate_hz: float = 0.0
    min_s: float = 0.0
    max_s: float = 0.0


NO_STALL = Stall()



class VirtualSocket:
    """A UDP socket of the `Network`: the methods of socket.socket that the links, the simulator's endpoint
    and the clients use. Datagrams wait in `inbox` as (data, sender, arrival time) until read."""

    family = socket.AF_INET

    def __init__(self, network: "Network") -> None:
        self._net = network
        self.address: Address | None = None
        self.inbox: deque[tuple[bytes, Address, float]] = deque()
        self.stamps = False
        self.closed = False

    # -- socket.socket's calls
    def setsockopt(self, level: int, option: int, value: int) -> None:
        if level == socket.SOL_SOCKET and option == _SO_TIMESTAMPNS:
            self.stamps = bool(value)

    def getsockopt(self, level: int, option: int) -> int:
        return int(self.stamps) if (level, option) == (socket.SOL_SOCKET, _SO_TIMESTAMPNS) else 0

    def setblocking(self, _flag: bool) -> None:
        """Always non-blocking."""

    def bind(self, address: tuple) -> None:
        self._net.bind(self, (HOST if address[0] in ("0.0.0.0", "", "::") else address[0], int(address[1])))

    def getsockname(self) -> Address:
        if self.address is None:
            return ("0.0.0.0", 0)
        return self.address

    def fileno(self) -> int:
        return -1                         # no descriptor: the world knows when there is input

    def sendto(self, data: bytes, address: tuple) -> int:
        if self.address is None:
            self.bind(("0.0.0.0", 0))
        if type(address) is not tuple or type(address[1]) is not int or len(address) != 2:
            address = (address[0], int(address[1]))
        self._net.send(self, data if type(data) is bytes else bytes(data), address)
        return len(data)

    def recvfrom(self, _bufsize: int) -> tuple[bytes, Address]:
        data, sender, _t = self._pop()
        return data, sender

    def recvmsg(self, _bufsize: int, _ancbufsize: int = 0) -> tuple[bytes, list, int, Address]:
        data, sender, t = self._pop()
        if not self.stamps:
            return data, [], 0, sender
        return data, [self._net.timestamp(t)], 0, sender

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._net.unbind(self)

    # -- the world's
    @property
    def pending(self) -> bool:
        return bool(self.inbox)

    def _pop(self) -> tuple[bytes, Address, float]:
        if not self.inbox:
            raise BlockingIOError
        return self.inbox.popleft()


class Network:
    """In-memory UDP between the world's sockets, on `clock`. A datagram sent from a socket with a
    `LinkModel` (`impair`) goes through it; others arrive at the next delivery. A datagram to an address
    nobody has bound is lost (as with ICMP port unreachable, nothing is said)."""

    def __init__(self, clock: VirtualClock, rng: random.Random) -> None:
        self.clock = clock
        self._rng = rng
        self._bound: dict[Address, VirtualSocket] = {}
        self._lines: dict[Address, DelayLine] = {}
        self.lines_due = math.inf            # when the first datagram in a link model's line is due (inf: none)
        self._direct: list[tuple[VirtualSocket, Address, bytes]] = []
        self._taps: dict[Address, Callable[[bytes], bytes | None]] = {}
        self._next_port = itertools.cycle(EPHEMERAL_PORTS)   # reused once free, as the kernel does
        self.platform = Platform(self.socket, clock.monotonic, clock.wall, lambda: True)
        self.machine = Machine(socket=self.socket, monotonic=clock.monotonic, wall=clock.wall, cpu=lambda: 0.0)
        self.delivered = 0
        self.unreachable = 0
        self._stamp: tuple[float, tuple[int, int, bytes]] = (math.nan, (0, 0, b""))

    def timestamp(self, t: float) -> tuple[int, int, bytes]:
        """The SO_TIMESTAMPNS control message of a datagram delivered at `t` (monotonic s; the virtual wall
        clock's time then), made once per step (every datagram of a step has the same)."""
        last_t, cmsg = self._stamp
        if t != last_t:
            wall = t + WALL_EPOCH_S
            sec = math.floor(wall)
            cmsg = (socket.SOL_SOCKET, _SO_TIMESTAMPNS, _TIMESPEC.pack(sec, round((wall - sec) * 1e9)))
            self._stamp = (t, cmsg)
        return cmsg

    def socket(self, _family: int = socket.AF_INET, _type: int = socket.SOCK_DGRAM) -> VirtualSocket:
        return VirtualSocket(self)

    def bind(self, sock: VirtualSocket, address: Address) -> None:
        if address[1] == 0:
            if sum(1 for a in self._bound if a[0] == address[0]) >= len(EPHEMERAL_PORTS):
                raise OSError(98, "no free ephemeral port")
            address = (address[0], next(p for p in self._next_port if (address[0], p) not in self._bound))
        if address in self._bound:
            raise OSError(98, "Address already in use")
        sock.address = address
        self._bound[address] = sock

    def unbind(self, sock: VirtualSocket) -> None:
        if sock.address is not None and self._bound.get(sock.address) is sock:
            del self._bound[sock.address]

    def impair(self, sock: VirtualSocket, model: LinkModel) -> None:
        """Send what `sock` sends through `model` (bind it first)."""
        assert sock.address is not None, "bind the socket before impairing its link"
        if not model.ideal:
            self._lines[sock.address] = DelayLine(model.latency_s, model.jitter_s, model.loss, self._rng,
                                                  model.duplicate, model.reorder)

    def tap(self, sock: VirtualSocket, fn: Callable[[bytes], bytes | None] | None) -> None:
        """Pass what `sock` sends through `fn` first (a relay in the middle): it returns the datagram to
        send on (changed or not), or None (or b"") to drop it. None: no tap."""
        assert sock.address is not None, "bind the socket before tapping it"
        if fn is None:
            self._taps.pop(sock.address, None)
        else:
            self._taps[sock.address] = fn

    def send(self, sock: VirtualSocket, data: bytes, to: Address) -> None:
        assert sock.address is not None
        tap = self._taps.get(sock.address)
        if tap is not None:
            tapped = tap(data)
            if not tapped:
                return
            data = tapped
        line = self._lines.get(sock.address)
        if line is None:
            self._direct.append((sock, to, data))
        else:
            line.push(self.clock.now, (sock.address, to, data))
            due = line.next_due
            if due < self.lines_due:
                self.lines_due = due

    def deliver(self) -> None:
        """Put every datagram that has arrived by now into its socket."""
        now = self.clock.now
        if self._direct:
            batch, self._direct = self._direct, []
            bound = self._bound
            for sock, to, data in batch:                    # `_arrive`, written out (every datagram)
                dest = bound.get(to) or bound.get(("0.0.0.0", to[1]))
                if dest is None:
                    self.unreachable += 1
                    continue
                dest.inbox.append((data, sock.address, now))   # type: ignore[arg-type]
                self.delivered += 1
        if self.lines_due <= now:
            due = math.inf
            for line in self._lines.values():
                if line.next_due <= now:
                    for sender, to, data in line.pop_due(now):
                        self._arrive(sender, to, data, now)
                if line.next_due < due:
                    due = line.next_due
            self.lines_due = due

    def _arrive(self, sender: Address, to: Address, data: bytes, now: float) -> None:
        dest = self._bound.get(to) or self._bound.get(("0.0.0.0", to[1]))
        if dest is None:
            self.unreachable += 1
            return
        dest.inbox.append((data, sender, now))
        self.delivered += 1


class WorldPacer:
    """A client's time in the world: `idle()` steps the world `CLIENT_IDLE_S`. What the client reads is
    stamped `received_at()`: a hair (`RECEIVED_BEFORE_S`) before `now()`, since it arrived in a step at or
    before now. The world stands still between a client's calls, so without it a time `t0` taken after a
    read would equal the stamps of what was read, and `Client.messages_since(t0)` would count replies that
    came before t0 (over UDP the clock moves on between the two)."""

    def __init__(self, world: "World") -> None:
        self.world = world

    def now(self) -> float:
        return self.world.clock.now

    def received_at(self) -> float:
        return self.world.clock.now - RECEIVED_BEFORE_S

    def idle(self) -> None:
        self.world.run_for(CLIENT_IDLE_S)


class VirtualTransport:
    """A client's socket in the world: `udpout` to `peer` (reads the replies), or `udpin` on `address`
    (answers whoever spoke last)."""

    def __init__(self, sock: VirtualSocket, peer: Address | None) -> None:
        self.sock = sock
        self.peer = peer
        self.listening = peer is None

    def write(self, data: bytes) -> None:
        if self.peer is not None:
            self.sock.sendto(data, self.peer)

    def read(self) -> list[bytes]:
        out = []
        while self.sock.inbox:
            data, sender, _t = self.sock.inbox.popleft()
            if self.listening:
                self.peer = sender
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


class RawEndpoint:
    """A hand-driven MAVLink endpoint on a world's network (a fake vehicle or GCS, an attacker, a flood):
    frames packed with its ids (`mav`: sysid, compid; `mav.*_send` sends too) go to `peer`; every datagram it
    receives is kept with its arrival time (virtual monotonic s), read on demand (`frames`, `messages`),
    never dropped."""

    def __init__(self, world: "World", peer: Address, sysid: int, compid: int) -> None:
        self.world = world
        self.sock = world.raw_socket()
        self.peer = peer
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.received: list[tuple[float, bytes]] = []
        self._decoded: list[tuple[float, bytes, Any]] = []
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._fast = FrameDecoder()

    @property
    def address(self) -> Address:
        assert self.sock.address is not None
        return self.sock.address

    def pack(self, msg: Any, v1: bool = False) -> bytes:
        """`msg` encoded with this endpoint's ids and next sequence number (not sent)."""
        frame = msg.pack(self.mav, force_mavlink1=v1)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(frame)

    def send(self, msg: Any, v1: bool = False) -> bytes:
        frame = self.pack(msg, v1)
        self.sock.sendto(frame, self.peer)
        return frame

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    write = send_raw                                  # the file pymavlink's `mav.*_send` writes to

    def heartbeat(self, autopilot: bool = False, custom_mode: int = 6 << 16, armed: bool = True) -> bytes:
        """A GCS HEARTBEAT, or (`autopilot`) a PX4 quadrotor's, armed (or not) in `custom_mode` (OFFBOARD)."""
        if autopilot:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            return self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                       base, custom_mode, mavlink.MAV_STATE_ACTIVE))
        return self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def frames(self) -> list[tuple[float, bytes]]:
        """Every datagram received so far: (arrival time, data)."""
        inbox = self.sock.inbox
        while inbox:
            data, _sender, t = inbox.popleft()
            self.received.append((t, data))
        return self.received

    def messages(self, since: int = 0) -> list[tuple[float, bytes, Any]]:
        """Received datagrams from index `since` decoded by pymavlink (one frame per datagram), undecodable
        ones skipped: (arrival time, data, message)."""
        frames = self.frames()
        decoded = self._decoded
        for t, data in frames[len(decoded):]:
            try:
                msg = self._fast.decode(data) or self._parser.decode(bytearray(data))
            except Exception:
                msg = None
            decoded.append((t, data, msg))
        return [d for d in decoded[since:] if d[2] is not None]

    def close(self) -> None:
        self.sock.close()


@dataclass
class TruthPeak:
    """The highest height above home (m) the vehicle reached, and when (monotonic s); `reset()` starts over."""

    height_m: float = -math.inf
    t: float = math.nan

    def reset(self) -> None:
        self.height_m, self.t = -math.inf, math.nan


@dataclass
class World:
    """The lockstep world (module docstring). gateway: the gateway's configuration (None: the clients talk
    straight to the vehicle). sim: the simulator's configuration (default: the packaged bicopter); with
    `fake_vehicle` there is no simulator: the test's own `RawEndpoint`s speak for the vehicle at
    `vehicle_address()` and `peak_m` stays undefined. autopilot,
    setpoint_latch, params: as `sim-vehicle --autopilot/--setpoint-latch/--param`. uplink / downlink: the
    network between the gateway and the vehicle (commands / telemetry). n_gcs: the gateway's GCS links.
    log_dir: the gateway's logs (None: none; tlog as `gateway --no-tlog` when False). truth_path: the truth
    CSV (None: none; `truth_rate_hz` rows a second). param_file: the gateway's parameter file (None: sets
    are applied, not persisted). seed: the network's draws."""

    gateway: GatewayConfig | None = None
    sim: SimConfig | None = None
    autopilot: str = "px4"
    setpoint_latch: str = "autopilot"
    params: Sequence[str] = ()
    uplink: LinkModel = IDEAL
    downlink: LinkModel = IDEAL
    n_gcs: int = 1
    log_dir: Path | None = None
    tlog: bool = True
    truth_path: Path | None = None
    truth_rate_hz: float = 50.0
    param_file: Path | None = None
    seed: int = 0
    vehicle_signing_key: bytes | None = None
    fake_vehicle: bool = False
    gateway_stall: Stall = NO_STALL
    vehicle_stall: Stall = NO_STALL

    clock: VirtualClock = field(init=False)
    network: Network = field(init=False)
    vehicle: VehicleLoop | None = field(init=False, default=None)
    router: Router | None = field(init=False, default=None)
    app: Gateway | None = field(init=False, default=None)
    links: list[Link] = field(init=False, default_factory=list)
    peak: TruthPeak = field(init=False, default_factory=TruthPeak)
    clients: list[Client] = field(init=False, default_factory=list)
    watchers: list[Callable[[], None]] = field(init=False, default_factory=list)
    above_m: float = field(init=False, default=math.inf)   # `above_steps` counts the steps ended above this
    above_steps: int = field(init=False, default=0)        # height (m above home; truth)

    def __post_init__(self) -> None:
        self.clock = VirtualClock()
        self.network = Network(self.clock, random.Random(self.seed))
        self._stall_rng = random.Random(f"stall {self.seed}")       # its own draws: the network's stay as they were
        self._gateway_stalled_until = self._vehicle_stalled_until = -math.inf
        self._gateway_stopped = False
        through = self.gateway is not None
        if through:
            assert self.gateway is not None
            urls = [f"udpin:{HOST}:{VEHICLE_PORT}"] + [f"udpin:{HOST}:{GCS_PORT + i}" for i in range(self.n_gcs)]
            names = ["vehicle"] + (["gcs"] if self.n_gcs == 1 else [f"gcs{i}" for i in range(self.n_gcs)])
            self.links = [open_link(u, n, self.network.platform) for u, n in zip(urls, names)]
            self.router, self.app = build(self.gateway, self.links, log_dir=self.log_dir,
                                          param_file=self.param_file, tlog=self.tlog)
            self._link_socks = [(link, link.sock) for link in self.links if isinstance(link, UdpLink)]
            self.network.impair(self._link_socks[0][1], self.uplink)
        self._start = self.clock.now
        self._steps = 0
        self._router_due = self.router.next_due() if self.router is not None else math.inf
        if self.fake_vehicle:
            assert through, "a fake vehicle needs the gateway"
            return
        connect = f"udpout:{HOST}:{VEHICLE_PORT if through else GCS_PORT}"
        endpoint = UdpEndpoint(parse_connect_url(connect), self.network.machine)
        self._vehicle_sock: VirtualSocket = endpoint.sock
        if through:
            self.network.impair(self._vehicle_sock, self.downlink)
        self.vehicle = build_vehicle(self.sim or load_sim_config(None), endpoint, self.autopilot, 1,
                                     self.setpoint_latch, tuple(self.params), self.vehicle_signing_key,
                                     self.truth_path, self.truth_rate_hz)
        v = self.vehicle
        # no link inside the simulator, the plain plant, no truth log: `VehicleLoop.step` is the world's
        # `before_step` (in wind: `_blow`), the autopilot's update and the model's step, `send` the MAVLink
        # face's service, `input_pending` False (so `step` calls those itself: every physics step)
        self._plain = ((v.world is None or v.world.link is None)
                       and type(v.plant) is Plant and v.plant.model is v.ap.model and v.truth is None)
        self._blow = v.world.before_step if v.world is not None and v.world.windy else None

    # ---- clients
    def client(self, kind: type[Client] | None = None, gcs: int = 0, sysid: int | None = None,
               compid: int | None = None) -> Client:
        """A client (default: `Client` for PX4, `ArduPilotClient` for ArduPilot) on GCS link `gcs` of the
        gateway, or straight to the vehicle (it listens where the vehicle sends: one such client)."""
        kind = kind or (ArduPilotClient if self.autopilot == "ardupilot" else Client)
        sock = self.network.socket()
        if self.gateway is not None:
            sock.bind((HOST, 0))
            transport = VirtualTransport(sock, (HOST, GCS_PORT + gcs))
        else:
            sock.bind((HOST, GCS_PORT))
            transport = VirtualTransport(sock, None)
        ids = {k: v for k, v in (("sysid", sysid), ("compid", compid)) if v is not None}
        c = kind(transport, WorldPacer(self), **ids)
        self.clients.append(c)
        return c

    @contextmanager
    def before_gateway(self, kind: type[Client] | None = None) -> Iterator[Client]:
        """A client in the gateway's place on its vehicle port (where the vehicle sends), the gateway's vehicle
        link unbound meanwhile: the vehicle talks to the client alone, as to a GCS on that port before the
        gateway process started (use it first, before the gateway has heard the vehicle). On exit the client
        is closed and the gateway's link bound again."""
        assert self.gateway is not None, "a world without a gateway: use client()"
        link_sock = self._link_socks[0][1]
        self.network.unbind(link_sock)
        sock = self.network.socket()
        sock.bind((HOST, VEHICLE_PORT))
        c = (kind or (ArduPilotClient if self.autopilot == "ardupilot" else Client))(
            VirtualTransport(sock, None), WorldPacer(self))
        try:
            yield c
        finally:
            c.close()
            self.network.bind(link_sock, (HOST, VEHICLE_PORT))

    def tap(self, downlink: Callable[[bytes], bytes | None] | None = None,
            uplink: Callable[[bytes], bytes | None] | None = None) -> None:
        """A relay between the vehicle and the gateway: `downlink(data)` sees every datagram the vehicle sends
        the gateway, `uplink(data)` every one the gateway sends the vehicle, when it is sent (`clock.now`),
        before the link model; each returns the datagram to pass on (changed or not) or None to drop it."""
        assert self.gateway is not None, "a world without a gateway has no link to tap"
        self.network.tap(self._vehicle_sock, downlink)
        self.network.tap(self._link_socks[0][1], uplink)

    def inject_to_vehicle(self, data: bytes) -> None:
        """A datagram to the vehicle from where the gateway's vehicle link sends (so the vehicle takes it as
        from its peer), past the gateway, its taps and the link model: another link of the vehicle, or a
        relay in front of it, sending on its own."""
        assert self.gateway is not None
        link_sock = self._link_socks[0][1]
        self.network._direct.append((link_sock, self._vehicle_sock.address, bytes(data)))  # type: ignore[arg-type]

    def raw_socket(self) -> VirtualSocket:
        """A bound socket of this world's network, to send hand-made datagrams from (an attacker, a fuzzer)."""
        sock = self.network.socket()
        sock.bind((HOST, 0))
        return sock

    def gcs_address(self, gcs: int = 0) -> Address:
        """Where a client of GCS link `gcs` sends (straight to the vehicle: where the vehicle sends)."""
        return (HOST, GCS_PORT + gcs)

    def vehicle_address(self) -> Address:
        """The gateway's vehicle link (where the vehicle, or a fake one, sends)."""
        return (HOST, VEHICLE_PORT)

    def endpoint(self, peer: Address, sysid: int, compid: int) -> RawEndpoint:
        """A `RawEndpoint` with ids (sysid, compid) sending to `peer` (e.g. `vehicle_address()`)."""
        return RawEndpoint(self, peer, sysid, compid)

    def watch(self, fn: Callable[[], None]) -> None:
        """Call `fn()` after every step (e.g. to record the truth: `world.vehicle.ap`)."""
        self.watchers.append(fn)

    def stop_gateway(self, hand_over: bool = True) -> None:
        """The gateway process stops here, as `gateway` does on SIGTERM (`Gateway.hand_over`, then nothing more:
        its router takes no more turns, what the vehicle sends it is not read), or, with `hand_over` False,
        as on SIGKILL (nothing sent at all). The world goes on with the vehicle and the clients."""
        assert self.app is not None and not self._gateway_stopped, "no gateway to stop"
        if hand_over:
            self.app.hand_over()
        self._gateway_stopped = True

    # ---- time
    @property
    def t(self) -> float:
        """Seconds since the world started."""
        return self.clock.now - self._start

    def step(self) -> None:
        """One physics step and everything due with it (module docstring). What has nothing to do is
        skipped, not called: a delivery with nothing sent, a vehicle read with no input, a router turn
        with no input, backlog or timer due (a turn then would do nothing either)."""
        v = self.vehicle
        clock = self.clock
        if v is None:                                    # a fake vehicle: only the clock
            self._steps += 1
            now = clock.now = self._start + self._steps * STEP_S
        else:
            plain = self._plain
            ap = v.ap
            model = ap.model                             # ap.time_s and ap.height_m, without the properties
            if plain:                                    # `v.step()`, written out
                if self._blow is not None:
                    self._blow()
                u = ap.update()
                model.step_floats(u[0], u[1], u[2], u[3], ap.dt)
            else:
                v.step()
            now = clock.now = self._start + model.time_s
            h = -model.state_tuple[2]
            peak = self.peak
            if h > peak.height_m:
                peak.height_m, peak.t = h, now
            if h > self.above_m:
                self.above_steps += 1
            vehicle_runs = ((now >= self._vehicle_stalled_until and not self.vehicle_stall.rate_hz > 0.0)
                            or self._runs("_vehicle_stalled_until", self.vehicle_stall, now))   # no stall: no call
            if vehicle_runs:
                if plain:
                    v.vehicle.service()                  # `v.send()`
                else:
                    v.send()
        net = self.network
        if net._direct or net.lines_due <= now:
            net.deliver()
        if v is not None and vehicle_runs:
            if plain:
                if self._vehicle_sock.inbox:
                    v.vehicle.poll_input()               # `v.receive()`
            elif self._vehicle_sock.inbox or v.input_pending:
                v.receive()
        router = self.router
        if router is not None and not self._gateway_stopped and (
                (now >= self._gateway_stalled_until and not self.gateway_stall.rate_hz > 0.0)
                or self._runs("_gateway_stalled_until", self.gateway_stall, now)):
            ready = None
            for link, sock in self._link_socks:
                if sock.inbox:
                    ready = [link] if ready is None else [*ready, link]
            if ready is not None or self._router_due <= now or router._backlogged:   # (`backlogged`)
                router.turn(ready or ())
                self._router_due = router.next_due()     # timers change only in a turn
        if net._direct or net.lines_due <= now:
            net.deliver()
        for fn in self.watchers:
            fn()

    def _runs(self, until: str, stall: Stall, now: float) -> bool:
        """False while the process is stalled (`Stall`); a new stall may start at this step."""
        if now < getattr(self, until):
            return False
        if stall.rate_hz > 0.0 and self._stall_rng.random() < stall.rate_hz * STEP_S:
            setattr(self, until, now + self._stall_rng.uniform(stall.min_s, stall.max_s))
            return False
        return True

    def run_for(self, seconds: float) -> None:
        """Step the world for `seconds` (rounded up to whole steps)."""
        clock = self.clock
        end = clock.now + seconds - STEP_S / 2
        step = self.step
        while clock.now < end:
            step()

    def run_until(self, predicate: Callable[[], Any], timeout: float, what: str = "condition") -> Any:
        """Step until `predicate()` is truthy (returned); AssertionError after `timeout` virtual seconds."""
        end = self.clock.now + timeout
        while True:
            result = predicate()
            if result:
                return result
            if self.clock.now >= end:
                raise AssertionError(f"timed out after {timeout:g} s (virtual) waiting for {what}")
            self.step()

    @property
    def peak_m(self) -> float:
        """The highest height above home (m) so far (the truth, not the telemetry)."""
        return self.peak.height_m

    def status_line(self) -> str:
        return self.app.status_line() if self.app is not None else ""

    def close(self) -> None:
        """Close the clients, stop the gateway as `gateway` stops on SIGTERM (its hand-over, unless
        `stop_gateway` stopped it already; nothing flies after it) and close it (flushing its logs), its links
        and router, and the vehicle (once: closing again does nothing)."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        for c in self.clients:
            c.close()
        if self.app is not None:
            if not self._gateway_stopped:
                self.app.hand_over()
            self.app.close()
        for link in self.links:
            link.close()
        if self.router is not None:
            self.router.close()
        if self.vehicle is not None:
            self.vehicle.close()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
