"""The router: one thread, one selector, every frame forwarded as the bytes that arrived.

Routing (mavlink-router's rules, with one vehicle link and any number of GCS links):

* A frame from the vehicle goes to every GCS link (every peer of each) and to the vehicle link's other
  peers, if it has several. With the vehicle peer gate (gateway.mavlink.vehicle_peer, installed by the
  gateway's command line) the vehicle link has exactly one peer, the vehicle: what other sources on it send
  is dropped in the link and never reaches the router, and nothing is sent to them.
* A frame from a GCS goes to the vehicle, to the other GCS links, and to the other peers of its own
  link (two GCSs on one ``udpin`` port see each other), never back to the peer that sent it.
* A frame whose message has a target_system field that is non-zero goes only to the peers where that
  system has been seen (CRC-checked frames from it). Broadcast (0) and messages without the field go
  everywhere as above. A target seen nowhere is dropped and counted in ``unroutable`` (mavlink-router
  does the same: every endpoint rejects it).
* mavlink-router also refuses to send a frame to an endpoint that has itself shown the frame's
  source sysid/compid (loop protection). We do not: two GCS clients with the same ids (pymavlink's
  default 255/0, say) must still see each other, and the gateway has no loops (it never sends a frame
  back to the peer it came from).

Hooks, looked up by msgid (one dict lookup per frame; frames of other ids pay nothing more):

* observers ``fn(link, header, frame)``, per direction, see a frame before it is forwarded;
* latest-frame slots (`add_latest`, vehicle link only) keep the last frame of a message id from the
  slot's source and its arrival time, with no call and no decoding: the cost of an observed telemetry
  message is two stores;
* an admission ``admit(frame, msgid) -> bool`` per link (`set_admission`: the signing gate of a GCS link with a
  key) sees each frame first; False drops it. A link without one pays a None test per frame;
* guards ``fn(link, header, frame) -> bytes | None`` (GCS -> vehicle) may replace the frame or drop it
  (None). The guarded bytes are what the vehicle gets *and* what the other GCSs get, so every GCS sees
  what the vehicle actually received. Several guards of one msgid run in the order added, each on the
  previous one's output.

Sinks (`add_sink`), like mavlink-router's log endpoint, are the one recording path: they change nothing
and are fed every frame the vehicle link carries, both ways, and every frame of the gateway's own, each with
its `Disposition`: every batch of frames read from the vehicle (`record_batch(raws, t)`, as the link yields
it, with the read time, Unix s: forwarded as they arrived), and `record_frame(frame, disposition, original)`
for a GCS frame forwarded to the vehicle as it arrived (FORWARDED) or as a guard rewrote it (REWRITTEN, with
the `original`), a GCS frame a guard kept from the vehicle (CONSUMED: dropped, or answered by the gateway
itself), and a frame of the gateway's own to the vehicle or to the GCSs (OWN; a frame sent to both is
recorded once). Traffic between GCSs only is not recorded. The tlog is one (gateway.mavlink.tlog).

Fair reading: a link's frames are handled at most FRAMES_PER_TURN per loop turn; the rest of a datagram
waits in the link's backlog (and further datagrams in its socket) for the next turn, after the other links
and the timers had theirs.

An exception in an observer is counted and logged (at most once per second); in a guard it also DROPS
the frame: a command that cannot be judged is not forwarded (fail safe). Timers (call_every) run in
the same thread, scheduled on the links' monotonic clock (`Link.platform`: time.monotonic() but in the
lockstep harness, which drives the loop by `turn()` on a virtual clock) without drift; a parked timer
(`Timer.park`: nothing to do) keeps its phase but neither runs nor wakes run()'s wait. With the compiled data
plane, a turn that has only the timers (and link ticks) to serve is taken from within the plane's wait
(`CompiledPlane.run`'s on_due), the same turn without the wait's return and set-up. run() calls
gc.freeze() (process-wide) so that full garbage collections do not pause the hot loop over every object
imported before it.

Data planes (gateway.mavlink.dataplane, ALTGUARD_DATAPLANE): this module with the links is the reference; where
the compiled module is built and the links allow it, `run()` lets it wait on the sockets and serve the vehicle
link's pass-through frames (no hook, no target, the slots) and the GCS links' frames (routed in C; a lone guard
called directly, other hooks through `_run_hooks`; a frame a guard changed through `_route_down`) with the same
results; every other frame comes through `_make_pump` as before (`data_plane` says which runs, and why Python if
it was not chosen).

send_to_vehicle / send_to_gcs must be called from the router thread (observers, guards, timers) or
through call_soon, which is thread-safe; stop() is safe from any thread and from a signal handler.
"""

from __future__ import annotations

import enum
import gc
import logging
import math
import os
import selectors
import threading
import time
from collections import deque
from typing import Callable, Protocol, Sequence

from gateway.mavlink import dataplane
from gateway.mavlink.frames import STX_V2, FrameHeader, MESSAGES, MsgInfo, parse_header
from gateway.mavlink.links import SOCKET_BUFFER_BYTES, Link, Peer, RawBatch, RawFrame

log = logging.getLogger("gateway.mavlink.router")

Observer = Callable[[Link, FrameHeader, bytes], None]
Guard = Callable[[Link, FrameHeader, bytes], "bytes | None"]
Hooks = tuple[tuple[Observer, ...], tuple[Guard, ...]]
"""The observers and the guards of one message id, in the order added."""


class LatestFrame:
    """The last frame of one message id from one vehicle component, and its arrival time; kept by the
    router for `Router.add_latest` without decoding it (the reader decodes when it needs the values).

    frame: the frame as it arrived (None: none yet). t: its arrival time (monotonic s: the link's
    `arrival_t`, the kernel's receive time where the link has it). sysid, compid: the only source taken
    (-1: none, so nothing is taken until the reader names its vehicle). count: frames taken so far (the
    stream's rate, for gateway.vehicle.streams).
    """

    __slots__ = ("frame", "t", "sysid", "compid", "count")

    def __init__(self) -> None:
        self.frame: bytes | None = None
        self.t = -math.inf
        self.sysid = -1
        self.compid = -1
        self.count = 0


class Disposition(enum.Enum):
    """What the router did with a frame it shows its sinks."""

    FORWARDED = "forwarded"     # routed as it arrived (from the vehicle; from a GCS to the vehicle)
    REWRITTEN = "rewritten"     # a GCS frame a guard changed, forwarded to the vehicle (the original comes too)
    CONSUMED = "consumed"       # a GCS frame kept from the vehicle (dropped by a guard, answered by the gateway)
    OWN = "own"                 # a frame of the gateway's own, to the vehicle or to the GCSs


class FrameSink(Protocol):
    """Something fed every frame the router records (see the module docstring); it must never block."""

    def record_batch(self, raws: Sequence[Sequence[object]], t: float | None = None) -> None:
        """Frames read from the vehicle link, `r[0] for r in raws`, read at `t` (Unix s): FORWARDED."""

    def record_frame(self, frame: bytes, disposition: Disposition, original: bytes | None = None) -> None:
        """One frame and what the router did with it; `original`: what arrived, for REWRITTEN."""


TICK_PERIOD_S = 0.1          # link housekeeping (reconnects), in the phase of the first timer of this period
MAX_SELECT_TIMEOUT_S = 0.1   # also bounds how late a stop Event set without stop() is noticed
#: Frames one link may have handled per loop turn; the rest of a big datagram waits for the next turn (and
#: further datagrams in the socket), so a flood or a giant datagram on one link delays the others' frames
#: and the timers (the filter's re-emission) by one budget at most: about 1-2 ms of guarded frames.
FRAMES_PER_TURN = 32


class Timer:
    """A periodic call of the router's (`Router.call_every`); `cancel()` removes it.

    `park()` keeps it from being called and from waking the loop (it has nothing to do: the held-setpoint
    re-judgement while nothing is held); its deadlines go on along its period as if it ran, so that
    `resume()` brings it back in its old phase: it is next called at the first deadline a running timer
    would not have passed yet (see `Router.call_every`). Both from the router thread only, either any number
    of times.
    """

    __slots__ = ("period", "fn", "due", "parked", "_router")

    def __init__(self, period: float, fn: Callable[[], None], due: float, router: "Router",
                 parked: bool = False) -> None:
        self.period = period
        self.fn = fn
        self.due = due
        self.parked = parked
        self._router = router

    def cancel(self) -> None:
        """Stop calling fn (router thread only). Cancelling twice is harmless."""
        timers = self._router._timers
        if self in timers:
            timers.remove(self)

    def park(self) -> None:
        """Do not call fn, nor wake the loop for it, until `resume()`."""
        self.parked = True

    def resume(self) -> None:
        """Call fn again at the timer's deadlines, the next one first (which may be due in this very turn)."""
        if self.parked:
            self.parked = False
            self._router._resumed(self)


class _RateLimitedLog:
    """Logs an error at most once per `interval` s, with the number of occurrences suppressed."""

    def __init__(self, interval: float = 1.0) -> None:
        self.interval = interval
        self._last = -1e9
        self._suppressed = 0

    def __call__(self, msg: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last >= self.interval:
            extra = f" ({self._suppressed} similar errors suppressed)" if self._suppressed else ""
            log.error(msg + extra, *args, exc_info=True)
            self._last = now
            self._suppressed = 0
        else:
            self._suppressed += 1


class Router:
    """Routes frames between one vehicle link and GCS links; see the module docstring.

    Counters: observer_errors, guard_errors (raised, or returned something that is not a frame),
    timer_errors, guard_drops (guard returned None or failed), unroutable (targeted to a system never
    seen), link_errors (unexpected exceptions while serving a link; routing goes on).
    """

    def __init__(self, vehicle: Link, gcs_links: list[Link]) -> None:
        self.vehicle = vehicle
        self._monotonic = vehicle.platform.monotonic     # the links' clocks (all links share one platform)
        self._wall = vehicle.platform.wall
        if any(g.platform is not vehicle.platform for g in gcs_links):
            raise ValueError("the router's links must share one platform")
        # the vehicle's telemetry ages from when it arrived, backlog or not; a tty has no receive times at all
        if not vehicle.stamp_arrivals() and vehicle.spec.kind != "serial":
            log.warning("%s: no kernel receive times; telemetry ages from when it is read (a backlog in the "
                        "socket looks fresher than it is)", vehicle.name)
        rcvbuf = getattr(vehicle, "rcvbuf_bytes", 0)
        if rcvbuf:       # what the kernel gave the vehicle link's socket (links.base.set_buffers)
            if rcvbuf < SOCKET_BUFFER_BYTES:
                log.warning("%s: socket receive buffer %d KiB (asked for %d KiB; capped by net.core.rmem_max): a "
                            "telemetry burst may be lost; raise it (docs/operator-guide.md, 'The socket receive "
                            "buffer')", vehicle.name, rcvbuf // 1024, SOCKET_BUFFER_BYTES // 1024)
            else:
                log.info("%s: socket receive buffer %d KiB", vehicle.name, rcvbuf // 1024)
        self.gcs_links = list(gcs_links)
        self.links = [vehicle, *self.gcs_links]
        self._observers_up: dict[int, list[Observer]] = {}     # from the vehicle
        self._observers_down: dict[int, list[Observer]] = {}   # from a GCS
        self._guards: dict[int, list[Guard]] = {}
        self._unknown_guard: Guard | None = None
        self._hooks_up: dict[int, Hooks] = {}
        self.hooks_version = 0          # bumped when an observer or a guard is added (the compiled plane's table)
        #: bumped when a timer is added or resumed: the compiled plane's wait (made for the old deadlines) ends
        self.timers_version = 0
        self._hooks_down: dict[int, Hooks] = {}
        self._timers: list[Timer] = []
        self._sinks: list[FrameSink] = []
        self._last_own: bytes | None = None                      # the last own frame recorded (sent to both sides)
        self._admissions: dict[int, Callable[[bytes, int], bool]] = {}
        self._own_signers: dict[int, Callable[[bytes], bytes]] = {}
        self._latest: dict[int, LatestFrame] = {}
        self._backlogged: dict[int, Callable[[], None]] = {}     # id(link) -> its pump, while it has a backlog
        self._soon: deque[Callable[[], None]] = deque()
        self._pumps: dict[int, Callable[[], None]] | None = None    # made by _start()
        self._routes: dict[int, Callable[[Peer, bytes, "MsgInfo | None", bytes], None]] = {}   # id(link) -> its route
        #: The data plane routing the vehicle's frames (gateway.mavlink.dataplane): "compiled", or "python"
        #: with the reason when the compiled one was selected but cannot serve these links; set by _start().
        self.data_plane = "python"
        self.plane: dataplane.CompiledPlane | None = None        # the compiled plane while run() runs
        self._tick_due = -math.inf
        self._woken_t: float | None = None      # when run()'s wait returned, for the turn it serves (None: turn())
        self._stopping = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.observer_errors = 0
        self.guard_errors = 0
        self.timer_errors = 0
        self.guard_drops = 0
        self.unroutable = 0
        self.link_errors = 0
        self._err_log = _RateLimitedLog()
        # destinations other than the source link itself
        self._dests: dict[int, tuple[Link, ...]] = {id(vehicle): tuple(self.gcs_links)}
        for g in self.gcs_links:
            self._dests[id(g)] = (vehicle, *(o for o in self.gcs_links if o is not g))

    # ------------------------------------------------------------------------------------- hooks
    def add_observer(self, msgid: int, fn: Observer, from_vehicle: bool) -> None:
        """Call fn(link, header, frame) for every frame of `msgid` from the vehicle (or from a GCS)."""
        table = self._observers_up if from_vehicle else self._observers_down
        table.setdefault(msgid, []).append(fn)
        if from_vehicle:
            self._rebuild_hooks()
        else:
            self._rebuild_down(msgid)

    def add_latest(self, msgid: int, slot: LatestFrame) -> None:
        """Keep the last vehicle frame of `msgid` from (slot.sysid, slot.compid) in `slot` (add before run())."""
        self._latest[msgid] = slot

    def add_sink(self, sink: FrameSink) -> None:
        """Feed `sink` every frame read from and sent to the vehicle link and every own frame, each with its
        disposition (module docstring; add before run())."""
        self._sinks.append(sink)

    def set_admission(self, link: Link, admit: Callable[[bytes, int], bool]) -> None:
        """Judge every frame read from `link` before anything else: `admit(frame, msgid)` False drops it (the
        signing gate, gateway.mavlink.signing.GcsGate.admit). Set before run()."""
        self._admissions[id(link)] = admit

    def set_own_signer(self, link: Link, sign: Callable[[bytes], bytes]) -> None:
        """The gateway's own frames for GCS link `link` (`send_to_gcs`) go out as `sign(frame)` (signing with
        the link's key); forwarded frames are never changed."""
        self._own_signers[id(link)] = sign

    def add_guard(self, msgid: int, fn: Guard) -> None:
        """Judge every GCS frame of `msgid` before it goes on: return the bytes to forward, or None."""
        self._guards.setdefault(msgid, []).append(fn)
        self._rebuild_down(msgid)

    def set_unknown_guard(self, fn: Guard) -> None:
        """Judge every GCS frame whose msgid the dialect does not know (return the bytes to forward, or None)."""
        self._unknown_guard = fn

    def _rebuild_down(self, msgid: int) -> None:
        """`_rebuild_hooks` for a change to the GCS side's hooks of `msgid` alone (the guards are added one
        by one, hundreds of them: a full rebuild each time would be quadratic); a new table, as a rebuild."""
        self.hooks_version += 1
        down = dict(self._hooks_down)
        down[msgid] = (tuple(self._observers_down.get(msgid, ())), tuple(self._guards.get(msgid, ())))
        self._hooks_down = down

    def _rebuild_hooks(self) -> None:
        self.hooks_version += 1
        self._hooks_up = {m: (tuple(fns), ()) for m, fns in self._observers_up.items()}
        down = set(self._observers_down) | set(self._guards)
        self._hooks_down = {m: (tuple(self._observers_down.get(m, ())), tuple(self._guards.get(m, ())))
                            for m in down}

    # -------------------------------------------------------------------------------------- sends
    def send_to_vehicle(self, frame: bytes) -> None:
        """Send a frame of the gateway's own to the vehicle link (router thread only)."""
        self._record_own(frame)
        self.vehicle.send(frame)

    def send_to_gcs(self, frame: bytes) -> None:
        """Send a frame of the gateway's own to every GCS link, every peer (router thread only); signed for a
        link with an own-frame signer (`set_own_signer`; recorded as made, unsigned)."""
        self._record_own(frame)
        for g in self.gcs_links:
            sign = self._own_signers.get(id(g))
            g.send(frame if sign is None else sign(frame))

    def _record_own(self, frame: bytes) -> None:
        if self._sinks and frame is not self._last_own:       # one frame sent to both sides: recorded once
            self._last_own = frame
            for sink in self._sinks:
                sink.record_frame(frame, Disposition.OWN)

    def _record_down(self, frame: bytes | None, original: bytes) -> None:
        """A GCS frame after the guards: `frame` forwarded to the vehicle (None: consumed)."""
        if frame is None:
            disposition, frame, original_or_none = Disposition.CONSUMED, original, None
        elif frame is original or frame == original:
            disposition, original_or_none = Disposition.FORWARDED, None
        else:
            disposition, original_or_none = Disposition.REWRITTEN, original
        for sink in self._sinks:
            sink.record_frame(frame, disposition, original_or_none)

    # ------------------------------------------------------------------------------------ timing
    def call_every(self, period_s: float, fn: Callable[[], None], parked: bool = False) -> Timer:
        """Run fn() every `period_s` seconds in the router thread, first after one period; return the timer
        (its `cancel()` stops it; `park()` and `resume()`: `Timer`). `parked`: made parked.

        Deadlines advance by exactly one period (no drift); periods missed while the thread was busy
        are skipped, not run in a burst. A parked timer's deadlines advance as a running timer's do, in every
        loop turn at or after them, without the call. The lockstep harness takes its turns at them (they
        do nothing else, and virtual turns are free: `next_due`); `run()` does not wake for them, and a
        parked timer resumed there counts the deadlines it slept through, but the current turn's, as
        passed: a running timer would have woken the loop for them, and done nothing (a wake-up for
        nothing is what parking saves). So a resumed timer is called at the deadlines a running one would
        be, either way.
        """
        if period_s <= 0:
            raise ValueError("period_s must be > 0")
        timer = Timer(period_s, fn, self._monotonic() + period_s, self, parked)
        self._timers.append(timer)
        self.timers_version += 1
        return timer

    def _resumed(self, timer: Timer) -> None:
        """`timer` was resumed in a turn: in run(), the deadlines it slept through without a wake-up are
        passed (`call_every`); in the harness's turns they were not (it turned at them)."""
        self.timers_version += 1
        if self._woken_t is not None and timer.due < self._woken_t:
            timer.due = self._advance(timer.due, timer.period, self._woken_t)

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run fn() in the router thread as soon as possible. Safe from any thread."""
        self._soon.append(fn)
        self._wake()

    def stop(self) -> None:
        """Make run() return. Safe from any thread and from a signal handler."""
        self._stopping = True
        self._wake()

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except (BlockingIOError, OSError):
            pass         # the pipe is full (a wake-up is pending already) or closed (router gone)

    # -------------------------------------------------------------------------------------- loop
    def run(self, stop: threading.Event | None = None) -> None:
        """Route until stop() is called (also before run) or `stop` is set. The links stay open. The compiled
        data plane waits and serves the vehicle's pass-through frames where it is selected and can
        (gateway.mavlink.dataplane; raises DataPlaneError for a bad ALTGUARD_DATAPLANE)."""
        pumps = self._start()
        module = dataplane.compiled_module() if self.data_plane == "compiled" else None
        if module is not None:
            self.plane = plane = dataplane.CompiledPlane(self, module, pumps, self._wake_r, self._drain_wake)
            gc.freeze()

            turned = False           # on_due took the turn, then ended the run (the loop's next is a new run)

            def on_due() -> float | None:
                """The time is up and the plane has nothing for the turn but the timers: the turn the loop would
                take (`_turn([])`) is taken here, without the run's return and the next run's setup; then the
                wait to the next deadline, as the loop would take it. None ends the run instead: before the
                turn (the loop then takes it), or after it when the loop's next run must be set up anew (the
                plane's tables or peers changed, a link has datagrams handed over, a stop, a call_soon)."""
                nonlocal turned
                if self._stopping or (stop is not None and stop.is_set()) or self._soon or not plane.quiet():
                    return None
                self._woken_t = self._monotonic()
                self._turn([])
                if self._stopping or (stop is not None and stop.is_set()) or self._soon or not plane.quiet():
                    turned = True
                    return None
                return self._wait_s()
            try:
                while not self._stopping and not (stop is not None and stop.is_set()):
                    served = plane.run(self._wait_s(), on_due)
                    if turned:
                        turned = False
                        if not served:
                            continue
                    self._woken_t = self._monotonic()
                    self._turn(served)
            finally:
                self.plane.release()            # what it kept of a read goes to the Python path
                self._stopping = False
                self._woken_t = None
            return
        sel = selectors.DefaultSelector()
        for link in self.links:
            sel.register(link.fileno(), selectors.EVENT_READ, pumps[id(link)])
        sel.register(self._wake_r, selectors.EVENT_READ, self._drain_wake)
        # Objects alive now (imported libraries, tables) go to the permanent generation: a full
        # collection would otherwise walk them all, a 15-20 ms pause in the gateway process.
        gc.freeze()
        try:
            while not self._stopping and not (stop is not None and stop.is_set()):
                ready = sel.select(self._wait_s())
                self._woken_t = self._monotonic()
                self._turn([key.data for key, _mask in ready])
        finally:
            sel.close()
            self._stopping = False
            self._woken_t = None     # a stop() that came before run() still stops it; run() again works

    def turn(self, ready: Sequence[Link]) -> None:
        """One loop turn without waiting, for a caller that knows which links have input (the lockstep
        harness, on a virtual platform): the same turn run() takes after its select() returned `ready`."""
        pumps = self._pumps if self._pumps is not None else self._start()
        self._turn([pumps[id(link)] for link in ready])

    @property
    def backlogged(self) -> bool:
        """True while a link has frames read but not yet handled (fair reading)."""
        return bool(self._backlogged)

    def next_due(self) -> float:
        """When the next timer or link tick is due (the platform's monotonic s; the lockstep harness), parked
        timers' deadlines included (`call_every`)."""
        if self._pumps is None:
            self._start()
        return self._next_due()

    def _wait_s(self) -> float:
        """How long the loop may wait for a datagram, s: until the next timer that wakes it, at most
        MAX_SELECT_TIMEOUT_S; 0 when one is overdue or a link is backlogged."""
        timeout = self._next_due(waking=True) - self._monotonic()
        if timeout > MAX_SELECT_TIMEOUT_S:
            return MAX_SELECT_TIMEOUT_S
        if timeout < 0 or self._backlogged:
            return 0.0
        return timeout

    def _start(self) -> dict[int, Callable[[], None]]:
        """The links' pumps, made once (after the hooks were added) with the first tick's deadline."""
        if self._pumps is None:
            self._pumps = {id(link): self._make_pump(link, link is self.vehicle) for link in self.links}
            self.data_plane = dataplane.selected()
            why = dataplane.CompiledPlane.unsupported(self) if self.data_plane == "compiled" else None
            if why is not None:
                self.data_plane = f"python ({why})"
            self._tick_due = self._monotonic() + TICK_PERIOD_S
            for t in self._timers:       # in the phase of a timer of their period (the gateway's housekeeping):
                if t.period == TICK_PERIOD_S:         # one wake-up of run() serves both
                    self._tick_due = t.due
                    break
        return self._pumps

    def _next_due(self, waking: bool = False) -> float:
        """The next deadline: of a timer or the link ticks (`waking`: run()'s wait, parked timers left out)."""
        due = self._tick_due
        for t in self._timers:
            if t.due < due and not (waking and t.parked):
                due = t.due
        return due

    def _turn(self, served: list[Callable[[], None]]) -> None:
        """Serve the ready links, then those with a backlog, the call_soon queue, the link ticks and the
        timers that are due."""
        for pump in served:
            self._serve(pump)
        for pump in tuple(self._backlogged.values()):
            if pump not in served:
                self._serve(pump)
        if self._soon:
            self._run_soon()
        now = self._monotonic()
        if now >= self._tick_due:
            self._tick_due = self._advance(self._tick_due, TICK_PERIOD_S, now)
            for link in self.links:
                link.tick(now)
        for t in tuple(self._timers):
            if now >= t.due:
                t.due = self._advance(t.due, t.period, now)
                if t.parked:
                    continue
                try:
                    t.fn()
                except Exception:
                    self.timer_errors += 1
                    self._err_log("router: timer %r raised", t.fn)

    def _serve(self, handler: Callable[[], None]) -> None:
        try:
            handler()
        except Exception:             # a bug or an unexpected OS error: keep routing
            self.link_errors += 1
            self._err_log("router: error while serving a link")

    @staticmethod
    def _advance(due: float, period: float, now: float) -> float:
        due += period
        if due <= now:                          # fell behind: skip the missed periods
            due += period * ((now - due) // period + 1)
        return due

    def _drain_wake(self) -> None:
        try:
            while os.read(self._wake_r, 4096):
                pass
        except BlockingIOError:
            pass

    def _run_soon(self) -> None:
        while self._soon:
            fn = self._soon.popleft()
            try:
                fn()
            except Exception:
                self.timer_errors += 1
                self._err_log("router: call_soon function %r raised", fn)

    def close(self) -> None:
        """Release the wake-up pipe (links are closed by their owner)."""
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    # ----------------------------------------------------------------------------------- hot path
    def _make_pump(self, link: Link, from_vehicle: bool) -> Callable[[], None]:
        """The readable-event handler of one link: read, hook, route. Everything hot is a local."""
        dests = self._dests[id(link)]
        multi = link.multi_peer
        read_raw = link.read_raw
        send_except = link.send_except
        dest_sends = tuple(d.send for d in dests)
        sinks = tuple(self._sinks) if from_vehicle else ()          # the vehicle's reads, as they arrive
        record_down = bool(self._sinks) and not from_vehicle        # a GCS frame toward the vehicle
        admit = self._admissions.get(id(link))
        latest = self._latest if from_vehicle else {}
        clock = self._wall
        router = self

        backlog: deque[RawBatch] = deque()      # frames read but not yet handled (fair reading)
        counters = link.counters
        backlogged = self._backlogged           # (the router's, one dict for its life)
        key = id(link)

        def pump() -> None:
            budget = FRAMES_PER_TURN
            while backlog and budget > 0:
                peer, raws = backlog.popleft()
                if len(raws) > budget:
                    backlog.appendleft((peer, raws[budget:]))
                    raws = raws[:budget]
                budget -= len(raws)
                handle(peer, raws)
            if budget > 0:
                batches = read_raw()
                try:
                    for peer, raws in batches:
                        for sink in sinks:
                            sink.record_batch(raws, clock())
                        if len(raws) > budget:
                            backlog.append((peer, raws[budget:]))
                            raws = raws[:budget]
                        budget -= len(raws)
                        handle(peer, raws)
                        if budget <= 0:
                            break
                finally:
                    batches.close()
            if budget <= 0:
                counters.full_turns += 1
            if backlog:
                backlogged[key] = pump
            elif backlogged:
                backlogged.pop(key, None)

        def handle(peer: Peer, raws: list[RawFrame]) -> None:
            hooks = router._hooks_up if from_vehicle else router._hooks_down
            link.current_peer = peer                  # for hooks that judge by the peer (gateway.guards.trusted)
            for frame, msgid, _sysid, info in raws:
                if admit is not None and not admit(frame, msgid):
                    continue
                original = frame
                if latest:
                    slot = latest.get(msgid)
                    if slot is not None and (
                            (frame[5] == slot.sysid and frame[6] == slot.compid) if frame[0] == STX_V2
                            else (frame[3] == slot.sysid and frame[4] == slot.compid)):
                        slot.frame = frame
                        slot.t = link.arrival_t
                        slot.count += 1
                if hooks:
                    h = hooks.get(msgid)
                    if h is not None:
                        out = router._run_hooks(link, frame, h)
                        if out is None:
                            if record_down:
                                router._record_down(None, original)
                            continue
                        frame = out
                        if frame[0] == STX_V2:
                            msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
                        else:
                            msgid = frame[5]
                        info = MESSAGES.get(msgid)
                route(peer, frame, info, original)

        def route(peer: Peer, frame: bytes, info: "MsgInfo | None", original: bytes) -> None:
            """A frame after its hooks: the unknown-message guard, targeted routing, the sinks, the sends (also
            `_route_down`'s, for the compiled data plane)."""
            if info is None and not from_vehicle and router._unknown_guard is not None:
                out = router._run_hooks(link, frame, ((), (router._unknown_guard,)))
                if out is None:
                    if record_down:
                        router._record_down(None, original)
                    return
                frame = out
            if info is not None:
                ofs = info.target_system_ofs
                if ofs >= 0:
                    if frame[0] == STX_V2:
                        target = frame[10 + ofs] if ofs < frame[1] else 0
                    else:
                        target = frame[6 + ofs] if ofs < frame[1] else 0
                    if target:
                        router._route_targeted(link, peer, dests, frame, target, original)
                        return
            if record_down:
                router._record_down(frame, original)
            for send in dest_sends:
                send(frame)
            if multi and link.peer_count > 1:
                send_except(frame, peer)

        self._routes[key] = route
        return pump

    def _route_targeted(self, link: Link, peer: Peer, dests: tuple[Link, ...], frame: bytes,
                        target: int, original: bytes) -> None:
        sent = False
        for d in dests:
            if target in d.sysids and d.send_to_system(frame, target):
                sent = True
                if d is self.vehicle and self._sinks:
                    self._record_down(frame, original)
        if link.multi_peer and target in link.sysids and link.send_to_system(frame, target, exclude=peer):
            sent = True
        if not sent:
            self.unroutable += 1

    def _route_down(self, link: Link, peer: Peer, frame: bytes, original: bytes) -> None:
        """The rest of `_make_pump`'s handle for a GCS frame after its hooks (its `route`), for the compiled data
        plane: a frame a hook changed, or a hook call that changed the peers or the hooks."""
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16) if frame[0] == STX_V2 else frame[5]
        self._routes[id(link)](peer, frame, MESSAGES.get(msgid), original)

    def _guard_failed(self, guard: Guard, msgid: int, exc: Exception) -> None:
        """`_run_hooks`'s steps for a lone guard that raised `exc` (the compiled plane called it): counted, logged,
        the frame dropped."""
        try:
            raise exc
        except Exception:
            self.guard_errors += 1
            self.guard_drops += 1
            self._err_log("router: guard %r failed on msgid %d; frame dropped", guard, msgid)

    def _guard_rewrote(self, link: Link, peer: Peer, guard: Guard, header: FrameHeader, out: object,
                       original: bytes) -> None:
        """`_run_hooks`'s and handle's steps for a lone guard that returned `out`, not the frame it was given (the
        compiled plane called it): a frame, routed (`_route_down`), or a guard error (the frame dropped)."""
        try:
            frame = bytes(out)               # type: ignore[call-overload]
            parse_header(frame)              # a guard returning a non-frame is a guard error
        except Exception:
            self.guard_errors += 1
            self.guard_drops += 1
            self._err_log("router: guard %r failed on msgid %d; frame dropped", guard, header.msgid)
            if self._sinks:
                self._record_down(None, original)
            return
        self._route_down(link, peer, frame, original)

    def _run_hooks(self, link: Link, frame: bytes, hooks: Hooks) -> bytes | None:
        observers, guards = hooks
        header = parse_header(frame)
        for fn in observers:
            try:
                fn(link, header, frame)
            except Exception:
                self.observer_errors += 1
                self._err_log("router: observer %r raised on msgid %d", fn, header.msgid)
        for guard in guards:
            try:
                out = guard(link, header, frame)
                if out is None:
                    self.guard_drops += 1
                    return None
                if out is not frame:
                    frame = bytes(out)
                    header = parse_header(frame)     # a guard returning a non-frame is a guard error
            except Exception:
                self.guard_errors += 1
                self.guard_drops += 1
                self._err_log("router: guard %r failed on msgid %d; frame dropped", guard, header.msgid)
                return None
        return frame
