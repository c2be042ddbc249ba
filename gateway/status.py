"""The gateway's status line: one line a person can read, printed every `--status-interval` s.

It is built from what the parts already count (links, filter, guards, runner, router, vehicle state, hover)
and never changes anything; `StatusLine.line(now)` gives the rates since the previous call.
"""

from __future__ import annotations

from typing import Callable, Sequence

from gateway.guards.events import GuardReporter
from gateway.guards.runner import GuardRunner
from gateway.guards.thrust_report import ThrustReport
from gateway.mavlink.links import Link
from gateway.mavlink.router import Router
from gateway.vehicle.hover import HoverThrust
from gateway.vehicle.state import VehicleState


class StatusLine:
    """Per link, frame and byte rates in/out since the last call and the malformed and dropped totals; the
    filter counters (decisions, interventions, fallbacks, infeasible, invalid, re-emitted); the guards' and
    the runner's verdicts; the router's errors; the vehicle state (fresh or why not, mode, armed); the hover
    thrust in force; MONITOR-ONLY / FILTER DISABLED when so.

    monitor_only, filter_enabled: read at every line (they change live with parameter sets). `extra`: more
    parts (callables returning one string each, e.g. the signing counters), appended in order.
    """

    def __init__(self, links: Sequence[Link], router: Router, state: VehicleState, thrust_report: ThrustReport,
                 reporter: GuardReporter, runner: GuardRunner, hover: HoverThrust,
                 monitor_only: Callable[[], bool], filter_enabled: Callable[[], bool], now: float) -> None:
        self.links = list(links)
        self.router = router
        self.state = state
        self.thrust_report = thrust_report
        self.reporter = reporter
        self.runner = runner
        self.hover = hover
        self.monitor_only = monitor_only
        self.filter_enabled = filter_enabled
        self._t = now
        self._prev: dict[str, tuple[int, int, int, int]] = {}
        self.extra: list[Callable[[], str]] = []

    def line(self, now: float) -> str:
        """The status line at `now` (monotonic s); rates are over the time since the previous call."""
        dt = max(now - self._t, 1e-6)
        parts = []
        for link in self.links:
            c = link.counters
            counts = (c.frames_in, c.frames_out, c.bytes_in, c.bytes_out)
            f_in, f_out, b_in, b_out = (counts[i] - p for i, p in enumerate(self._prev.get(link.name, counts)))
            parts.append(f"{link.name} {f_in / dt:.0f}/{f_out / dt:.0f} fps {b_in / dt / 1e3:.1f}/{b_out / dt / 1e3:.1f}"
                         f" kB/s mal {c.malformed} drop {c.dropped}")
            self._prev[link.name] = counts
        self._t = now
        parts.append(self.thrust_report.status() + f" re {self.runner.held.sent}")
        parts.append(self.reporter.status())
        parts.append(self.runner.status())
        r = self.router
        parts.append(f"router guard-err {r.guard_errors} drops {r.guard_drops} unroutable {r.unroutable}")
        if self.state.sysid is None:
            parts.append("vehicle none")
        else:
            fresh = "fresh" if self.state.fresh(now) else (self.state.stale_reason(now) or "stale")
            mode = "OFFBOARD" if self.state.external_control else "not-offboard"
            parts.append(f"state {fresh} {mode} {'armed' if self.state.armed else 'disarmed'}")
        est = self.hover.estimate
        parts.append(f"hover {self.hover.value:.3f} {self.hover.source}" + ("" if est is None else f" est {est:.3f}"))
        parts.extend(part() for part in self.extra)
        if self.monitor_only():
            parts.append("MONITOR-ONLY")
        if not self.filter_enabled():
            parts.append("FILTER DISABLED")
        return " | ".join(parts)
