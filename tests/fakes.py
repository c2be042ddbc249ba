"""Fakes for unit tests that wire gateway parts without sockets: a router, a link and a clock.

`FakeRouter` is the router surface the app, the guards and the signing gates use: it records every hook
(observers, guards, latest-frame slots, timers, admissions, own signers, vehicle sinks) and plays frames
through them like `gateway.mavlink.router.Router` does, in the calling thread, with no socket. `FakeLink`
is a link with real `LinkCounters` that records what is sent to it. `FakeClock` is a monotonic clock in
seconds that a test sets (`t`) or moves on (`advance`).
"""

from __future__ import annotations

import os
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.mavlink import frames  # noqa: E402
from gateway.mavlink.links import LinkCounters  # noqa: E402
from gateway.mavlink.router import Disposition  # noqa: E402

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1


class FakeClock:
    """A monotonic clock (s) that moves only when the test sets `t` or calls `advance`."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        """Move on by `dt` s; return the new time."""
        self.t += dt
        return self.t


class FakeLink:
    """A link as the router's hooks see it: a name, real counters, and the frames sent to it (`sent`)."""

    def __init__(self, name: str = "gcs") -> None:
        self.name = name
        self.counters = LinkCounters()
        self.sent: list[bytes] = []

    def read_raw(self):  # noqa: ANN201  (the Link interface, as the tlog tap wraps it)
        return iter(())

    def send(self, frame: bytes) -> None:
        self.sent.append(frame)

    def send_to_system(self, frame: bytes, sysid: int, exclude: object = None) -> bool:
        self.sent.append(frame)
        return True


class FakeTimer:
    """What `FakeRouter.call_every` returns: `cancel` removes the timer; `park` / `resume` set `parked` (a
    parked timer still runs in `FakeRouter.tick`, as a timer with nothing to do: the tests see its calls)."""

    def __init__(self, router: "FakeRouter", period: float, fn: Callable[[], None], parked: bool = False) -> None:
        self.router, self.period, self.fn, self.parked = router, period, fn, parked

    def park(self) -> None:
        self.parked = True

    def resume(self) -> None:
        self.parked = False

    def cancel(self) -> None:
        self.router.timers.remove((self.period, self.fn))


class FakeRouter:
    """Records the hooks the app, guards and gates install; plays frames through them like the router.

    `vehicle` is the vehicle link and `gcs_links` the GCS links (default: one named "gcs", also `link`).
    Vehicle frames (`vehicle_frame` for a pymavlink message from system 1/1 with its own sequence numbers,
    `from_vehicle` for raw bytes) go to the vehicle sinks, the latest-frame slots (arrival time from
    `clock`) and the observers; GCS frames (`gcs_frame`, or `gcs` for a (header, frame) pair) go through
    the guards, each guard's output into the next, None when one drops it. What the hooks send is kept
    in `to_vehicle` and `to_gcs`; `tick(period)` runs the timers of that period.
    """

    def __init__(self, vehicle: FakeLink | None = None, *gcs: FakeLink) -> None:
        self.vehicle = FakeLink("vehicle") if vehicle is None else vehicle
        self.gcs_links = list(gcs) or [FakeLink("gcs")]
        self.link = self.gcs_links[0]
        self.observers: dict[int, list[Callable]] = {}
        self.guards: dict[int, list[Callable]] = {}
        self.timers: list[tuple[float, Callable[[], None]]] = []
        self.admissions: dict[int, object] = {}
        self.signers: dict[int, object] = {}
        self.sinks: list = []
        self.latest: dict = {}
        self.to_vehicle: list[bytes] = []
        self.to_gcs: list[bytes] = []
        self.guard_errors = self.guard_drops = self.unroutable = 0
        self.data_plane = "python"
        self.clock: Callable[[], float] = lambda: 0.0   # arrival time of the frames kept in latest-frame slots
        self._vehicle_mav = mavlink.MAVLink(None, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.soon: list[Callable[[], None]] = []

    # ------------------------------------------------------------------ hooks (the Router's surface)

    def add_observer(self, msgid: int, fn: Callable, from_vehicle: bool) -> None:
        assert from_vehicle
        self.observers.setdefault(msgid, []).append(fn)

    def add_latest(self, msgid: int, slot) -> None:
        self.latest[msgid] = slot

    def add_guard(self, msgid: int, fn: Callable) -> None:
        self.guards.setdefault(msgid, []).append(fn)

    def set_unknown_guard(self, fn: Callable) -> None:
        self.unknown_guard = fn

    def add_sink(self, sink) -> None:
        self.sinks.append(sink)

    def set_admission(self, link: FakeLink, admit) -> None:
        self.admissions[id(link)] = admit

    def set_own_signer(self, link: FakeLink, sign) -> None:
        self.signers[id(link)] = sign

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run after the GCS frame being played has gone on (`gcs`), as the router's next turn."""
        self.soon.append(fn)

    def call_every(self, period: float, fn: Callable[[], None], parked: bool = False) -> FakeTimer:
        self.timers.append((period, fn))
        return FakeTimer(self, period, fn, parked)

    def _record(self, frame: bytes, disposition: Disposition, original: bytes | None = None) -> None:
        for sink in self.sinks:
            sink.record_frame(frame, disposition, original)

    def send_to_vehicle(self, frame: bytes) -> None:
        if not (self.to_gcs and self.to_gcs[-1] is frame):          # one own frame to both sides: recorded once
            self._record(frame, Disposition.OWN)
        self.vehicle.send(frame)
        self.to_vehicle.append(frame)

    def send_to_gcs(self, frame: bytes) -> None:
        self._record(frame, Disposition.OWN)
        self.to_gcs.append(frame)

    # ------------------------------------------------------------------ playing frames

    def vehicle_frame(self, msg: mavlink.MAVLink_message) -> None:
        """Pack `msg` as the vehicle (1/1, next sequence number) and play it from the vehicle."""
        frame = msg.pack(self._vehicle_mav)
        self._vehicle_mav.seq = (self._vehicle_mav.seq + 1) % 256
        self.from_vehicle(frame)

    def from_vehicle(self, frame: bytes) -> None:
        for sink in self.sinks:
            sink.record_batch([(frame,)])
        header = frames.parse_header(frame)
        slot = self.latest.get(header.msgid)
        if slot is not None and (header.sysid, header.compid) == (slot.sysid, slot.compid):
            slot.frame, slot.t = frame, self.clock()
            slot.count += 1
        for fn in self.observers.get(header.msgid, []):
            fn(self.vehicle, header, frame)

    def gcs(self, header_frame: tuple[frames.FrameHeader, bytes]) -> bytes | None:
        """The frame the guards let through (rewritten or the same bytes), None when one drops it."""
        header, frame = header_frame
        original = frame
        out: bytes | None = frame
        for fn in self.guards.get(header.msgid, []):
            out = fn(self.link, header, frame)
            if out is None:
                break
            frame, header = out, frames.parse_header(out)
        if out is None:
            self._record(original, Disposition.CONSUMED)
        elif out == original:
            self._record(out, Disposition.FORWARDED)
        else:
            self._record(out, Disposition.REWRITTEN, original)
        while self.soon:                 # what the guards left for call_soon runs after the frame went on
            self.soon.pop(0)()
        return out

    def gcs_frame(self, frame: bytes) -> bytes | None:
        """`gcs` for raw bytes."""
        return self.gcs((frames.parse_header(frame), frame))

    def tick(self, period: float) -> None:
        for p, fn in self.timers:
            if p == period:
                fn()
