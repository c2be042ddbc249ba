"""The gateway's status line: one line a person can read, printed every `--status-interval` s.

It is built from what the parts already count (links, filter, guards, runner, router, vehicle state, hover)
and never changes anything. `StatusLine.line(now)` is the full line (`gateway -v`), `StatusLine.short(now)`
the short one (the default: height, ceiling, state, filter, links, alarms); each gives the rates since the
previous call of either. `fork(now)` is another view with rates of its own (the status file's).
"""

from __future__ import annotations

import copy
from typing import Callable, Sequence

from gateway.guard_log import GuardReporter
from gateway.guards.runner import GuardRunner
from gateway.guards.thrust_report import ThrustReport
from gateway.mavlink.links import Link
from gateway.mavlink.router import Router
from gateway.safety import prediction
from gateway.vehicle.hover import HoverThrust
from gateway.vehicle.state import VehicleState


class StatusLine:
    """One line, in this order (docs/operator-guide.md explains every part):

        height 8.73 m, ceiling 10.0 m, boundary 9.0 m | state 14 ms old, OFFBOARD, armed |
        filter LIMITING: 1520 decisions, 340 limited, 0 fallbacks, 0 infeasible, 0 invalid, 120 re-sent |
        guards clamp 0 limit 0 deny 1 drop 0 | verdicts ... | vehicle in 102/s out 50/s 4.1/2.2 kB/s,
        malformed 0, lost 0, sent to no peer 0 | gcs ... | router guard errors 0, guard drops 0, unroutable 0,
        data plane compiled, safety kernel compiled | hover 0.400 config | (extra parts) | MONITOR-ONLY |
        FILTER DISABLED

    height: m above home (positive up) of the last position, against the ceiling and the boundary the
    filter keeps the vehicle under (`limits()`: (ceiling, boundary), m above home; read at every line).
    state: the age of the older of position and attitude (STALE with what is too old beyond
    state_timeout). filter: what it did since the previous line: idle (no thrust command judged), passing
    (judged, unchanged), LIMITING (some limited), FALLBACK (some replaced by the fail-safe); then the
    totals. Per link: frames per second in and out since the previous line, kB/s, and totals: malformed
    stretches, frames lost on the way out (send failures, full queues), and frames that had no peer to go
    to (a GCS link before any GCS connected: nothing was lost). Rates are over the time since the
    previous call of `line`.

    monitor_only, filter_enabled: read at every line (they change live with parameter sets). `extra`: more
    parts (callables returning one string each, e.g. the signing counters), appended in order.
    `alarm_sources`: callables returning an alarm text or '' (the relaxed state, a stopped log), listed by
    `alarms` with the state's own (see there).

    The short line: `height 8.73 m, ceiling 10.0 m (boundary 9.0 m) | state 14 ms, OFFBOARD, armed |
    filter LIMITING | vehicle 102/s, gcs 50/s | alarms none` (frames in per second per link).
    """

    def __init__(self, links: Sequence[Link], router: Router, state: VehicleState, thrust_report: ThrustReport,
                 reporter: GuardReporter, runner: GuardRunner, hover: HoverThrust,
                 monitor_only: Callable[[], bool], filter_enabled: Callable[[], bool], now: float,
                 limits: Callable[[], tuple[float, float]] | None = None) -> None:
        self.links = list(links)
        self.router = router
        self.state = state
        self.thrust_report = thrust_report
        self.reporter = reporter
        self.runner = runner
        self.hover = hover
        self.monitor_only = monitor_only
        self.filter_enabled = filter_enabled
        self.limits = limits
        self._t = now
        self._prev: dict[str, tuple[int, int, int, int]] = {}
        self._prev_filter = (0, 0, 0)
        self.extra: list[Callable[[], str]] = []
        self.alarm_sources: list[Callable[[], str]] = []
        self.activity = "idle"
        self.rates: dict[str, tuple[float, float, float, float]] = {}

    def fork(self, now: float) -> "StatusLine":
        """A view on the same parts (and the same `extra`, `alarm_sources` lists) with rates of its own."""
        twin = copy.copy(self)
        twin._t = now
        twin._prev = dict(self._prev)
        twin.rates = {}
        return twin

    def turn(self, now: float) -> None:
        """Take the rates since the previous turn: `activity` (idle, passing, LIMITING, FALLBACK: see the class
        docstring) and `rates` (link name -> frames in/s, out/s, bytes in/s, out/s)."""
        dt = max(now - self._t, 1e-6)
        self._t = now
        k = self.thrust_report.counters
        d_dec, d_int, d_fb = (now_ - before for now_, before in
                              zip((k.decisions, k.interventions, k.fallbacks), self._prev_filter))
        self._prev_filter = (k.decisions, k.interventions, k.fallbacks)
        self.activity = "idle" if not d_dec else "FALLBACK" if d_fb else "LIMITING" if d_int else "passing"
        for link in self.links:
            c = link.counters
            counts = (c.frames_in, c.frames_out, c.bytes_in, c.bytes_out)
            prev = self._prev.get(link.name, counts)
            self._prev[link.name] = counts
            self.rates[link.name] = tuple((n - p) / dt for n, p in zip(counts, prev))  # type: ignore[assignment]

    def alarms(self, now: float) -> list[str]:
        """What needs the operator's eye now: the state STALE, the vehicle link without its peer, frames lost
        on a link, MONITOR-ONLY, FILTER DISABLED, then `alarm_sources` (RELAXED ..., LOG STOPPED ...)."""
        st = self.state
        out = []
        if st.sysid is not None and not st.fresh(now):
            out.append("STALE")
        if self.links and not self.links[0].peer_count:
            out.append(f"{self.links[0].name} link down")
        out.extend(f"{link.name} lost {lost}" for link in self.links
                   if (lost := link.counters.dropped - link.counters.no_peer) > 0)
        if self.monitor_only():
            out.append("MONITOR-ONLY")
        if not self.filter_enabled():
            out.append("FILTER DISABLED")
        out.extend(text for source in self.alarm_sources if (text := source()))
        return out

    def short(self, now: float) -> str:
        """The short status line at `now` (monotonic s; see the class docstring)."""
        self.turn(now)
        return self.short_text(now)

    def short_text(self, now: float) -> str:
        """The short line with the rates of the last `turn`."""
        z = self.state.z_home
        height = "height unknown" if z is None else f"height {-z:.2f} m"
        if self.limits is not None:
            ceiling, boundary = self.limits()
            height += f", ceiling {ceiling:.1f} m (boundary {boundary:.1f} m)"
        st = self.state
        if st.sysid is None:
            state = "no vehicle yet"
        else:
            age = now - min(st.position_t, st.attitude_t)
            state = (f"state {age * 1000:.0f} ms" if st.fresh(now) else "state STALE") + (
                f", {'OFFBOARD' if st.external_control else 'not offboard'}, "
                f"{'armed' if st.armed else 'disarmed'}")
        links = ", ".join(f"{link.name} {self.rates.get(link.name, (0.0,))[0]:.0f}/s" for link in self.links)
        return " | ".join((height, state, f"filter {self.activity}", links,
                           f"alarms {', '.join(self.alarms(now)) or 'none'}"))

    def line(self, now: float) -> str:
        """The status line at `now` (monotonic s); rates are over the time since the previous call."""
        self.turn(now)
        parts = [self._height(), self._state(now), self._filter(), self.reporter.status(), self.runner.status()]
        for link in self.links:
            c = link.counters
            f_in, f_out, b_in, b_out = self.rates[link.name]
            parts.append(f"{link.name} in {f_in:.0f}/s out {f_out:.0f}/s {b_in / 1e3:.1f}/"
                         f"{b_out / 1e3:.1f} kB/s, malformed {c.malformed}, lost {c.dropped - c.no_peer}, "
                         f"sent to no peer {c.no_peer}"
                         + (f", full turns {c.full_turns}" if c.full_turns else "")
                         + (f", clock steps {c.clock_steps}, unstamped {c.unstamped}"
                            if c.clock_steps or c.unstamped else ""))
        r = self.router
        parts.append(f"router guard errors {r.guard_errors}, guard drops {r.guard_drops}, unroutable {r.unroutable}, "
                     f"data plane {r.data_plane}, safety kernel {prediction.PRIOR_IMPL}")
        est = self.hover.estimate
        parts.append(f"hover {self.hover.value:.3f} {self.hover.source}" + ("" if est is None else f" est {est:.3f}"))
        parts.extend(part() for part in self.extra)
        if self.monitor_only():
            parts.append("MONITOR-ONLY")
        if not self.filter_enabled():
            parts.append("FILTER DISABLED")
        return " | ".join(parts)

    def _height(self) -> str:
        z = self.state.z_home
        text = "height unknown" if z is None else f"height {-z:.2f} m"
        if self.limits is not None:
            ceiling, boundary = self.limits()
            text += f", ceiling {ceiling:.1f} m, boundary {boundary:.1f} m"
        return text

    def _state(self, now: float) -> str:
        st = self.state
        if st.sysid is None:
            return "no vehicle yet"
        age = now - min(st.position_t, st.attitude_t)
        fresh = f"{age * 1000:.0f} ms old" if st.fresh(now) else f"STALE ({st.stale_reason(now) or 'old'})"
        mode = "OFFBOARD" if st.external_control else "not offboard"
        return f"state {fresh}, {mode}, {'armed' if st.armed else 'disarmed'}"

    def _filter(self) -> str:
        k = self.thrust_report.counters
        return (f"filter {self.activity}: {k.decisions} decisions, {k.interventions} limited, {k.fallbacks} fallbacks, "
                f"{k.infeasible} infeasible, {k.rejected_invalid} invalid, {self.runner.held.sent} re-sent")
