"""The gateway application: wires router, vehicle state, guard, re-emitter, own component and flight log.

Everything runs on the router's single I/O thread (observers, guards and timers are router callbacks);
only the flight log writes from a thread of its own. Times are `time.monotonic()` seconds.

Data flow:
* vehicle -> state: HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE(_QUATERNION), HOME_POSITION,
  GLOBAL_POSITION_INT, EXTENDED_SYS_STATE are observed (the router forwards them untouched);
  on the vehicle's (re)appearance the gateway requests its telemetry rates (MAV_CMD_SET_MESSAGE_INTERVAL).
* GCS -> vehicle: SET_ATTITUDE_TARGET addressed to the vehicle (or broadcast) is judged by the guard and
  forwarded rewritten (or unchanged); the re-emitter re-judges the held command at `filter_rate_hz`.
  Commands addressed to another system pass untouched.
* Notices (STATUSTEXT to the GCSs): the filter starting to limit thrust (edge) and stopping (after
  `release_delay` without intervention), every fallback reason and infeasibility (each at most once per
  `statustext_min_interval`). `hold` fallback: the vehicle is also asked for its hold mode (PX4
  AUTO.LOITER, ArduPilot BRAKE), at most once per second while in OFFBOARD/GUIDED.
* `monitor_only`: every frame goes out as it arrived; decisions are still logged, counted, announced
  (prefixed "monitor:"), and the re-emitter is off.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from gateway import frames
from gateway.component import (MAV_CMD_DO_SET_MODE, MSG_COMMAND_ACK, SEVERITY_CRITICAL, SEVERITY_INFO,
                               SEVERITY_NOTICE, SEVERITY_WARNING, Component, IntervalRequester,
                               decode_command_ack, hold_mode_params)
from gateway.config import MESSAGE_IDS, GatewayConfig
from gateway.flightlog import FlightLog
from gateway.links import Link
from gateway.guard import MSG_SET_ATTITUDE_TARGET, Decision, ThrustGuard, decode_attitude_target
from gateway.reemitter import Reemitter
from gateway.router import Router
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.state import OBSERVED_MSGIDS, VehicleState

HOLD_REQUEST_INTERVAL_S = 1.0


@dataclass
class FilterCounters:
    """Filter decisions since start. interventions: the filter changed a command; fallbacks: the fail-safe
    replaced one; rejected_invalid: the command itself could not be judged (a subset of fallbacks)."""

    decisions: int = 0
    interventions: int = 0
    fallbacks: int = 0
    infeasible: int = 0
    rejected_invalid: int = 0
    reemitted: int = 0


class Gateway:
    """One gateway instance on a router. `links` are the router's links (vehicle first) for the status line."""

    def __init__(self, config: GatewayConfig, router: Router, links: Sequence[Link],
                 log_dir: str | Path | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        s = config.gateway
        self.config = config
        self.router = router
        self.links = list(links)
        self.clock = clock
        self.monitor_only = s.monitor_only
        self.state = VehicleState(state_timeout=s.state_timeout)
        self.filter = AltitudeFilter(config.safety, s.hover_thrust)
        self.guard = ThrustGuard(self.filter, self.state, s.hover_thrust)
        self.component = Component(router.send_to_gcs, router.send_to_vehicle, s.statustext_min_interval)
        self.reemitter = Reemitter(self.guard, self.state, s.command_timeout, s.filter_rate_hz,
                                   self._send_own_to_vehicle, self._on_decision)
        self.reemitter.enabled = not self.monitor_only
        self.intervals = IntervalRequester(self.component)
        self.counters = FilterCounters()
        self.flightlog: FlightLog | None = None
        if log_dir is not None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self.flightlog = FlightLog(Path(log_dir) / f"gateway-flight-{stamp}.csv")
        self._intervening = False
        self._last_active_t = -math.inf
        self._last_hold_request_t = -math.inf
        self._status_t = clock()
        self._status_prev: dict[str, tuple[int, int, int, int]] = {}

        for msgid in OBSERVED_MSGIDS:
            router.add_observer(msgid, self._on_telemetry, from_vehicle=True)
        router.add_observer(MSG_COMMAND_ACK, self._on_command_ack, from_vehicle=True)
        router.add_guard(MSG_SET_ATTITUDE_TARGET, self._guard_attitude_target)
        router.call_every(1.0 / s.filter_rate_hz, self._tick_filter)
        router.call_every(1.0, self.component.heartbeat)
        router.call_every(0.1, self._tick_housekeeping)

    def apply_config(self, config: GatewayConfig) -> None:
        """Apply a new configuration live (e.g. after a parameter set from a GCS). Everything takes effect
        at once except `filter_rate_hz` (the re-emitter's timer period), which applies at the next start."""
        s = config.gateway
        self.config = config
        self.filter.reconfigure(config.safety)
        self.filter.hover_thrust = s.hover_thrust
        self.guard.hover_thrust = s.hover_thrust
        self.state.state_timeout = s.state_timeout
        self.reemitter.command_timeout = s.command_timeout
        self.component.statustext_min_interval = s.statustext_min_interval
        if s.monitor_only != self.monitor_only:
            self.monitor_only = s.monitor_only
            self.reemitter.enabled = not s.monitor_only
            self.reemitter.clear()
            self.component.statustext(f"monitor-only {'on' if s.monitor_only else 'off'}", SEVERITY_NOTICE)

    # ------------------------------------------------------------------ vehicle side

    def _on_telemetry(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        now = self.clock()
        appeared = self.state.observe(header.msgid, header.sysid, header.compid,
                                      frames.full_payload(frame, header), now)
        if appeared:
            self.component.sysid = self.state.sysid
            rates = {MESSAGE_IDS[name]: hz for name, hz in self.config.gateway.message_rates_hz.items()}
            self.intervals.start(self.state.sysid or 1, self.state.compid or 1, rates)
            self.intervals.tick(now)

    def _on_command_ack(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        if header.sysid != self.state.sysid:
            return
        command, result, tsys, tcomp = decode_command_ack(frames.full_payload(frame, header))
        if tsys == self.component.sysid:
            self.intervals.on_ack(command, result, tsys, tcomp, self.clock())

    def _send_own_to_vehicle(self, msgid: int, payload: bytes) -> None:
        self.router.send_to_vehicle(self.component.frame(msgid, payload))
        self.counters.reemitted += 1

    # ------------------------------------------------------------------ GCS side

    def _guard_attitude_target(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        sp = decode_attitude_target(frames.payload(frame, header), header.version)
        if self.state.sysid is not None and sp.target_system not in (0, self.state.sysid):
            return frame                              # for another system: not ours to judge
        now = self.clock()
        payload, decision = self.guard.judge(sp, now)
        if decision is None:                          # thrust ignored: nothing vertical
            self.reemitter.clear()
            return frame
        self._on_decision(decision)
        if self.monitor_only:
            return frame
        self.reemitter.hold(sp, decision.filtered, now)
        return frame if payload is None else frames.repack(frame, header, payload)

    # ------------------------------------------------------------------ decisions and notices

    def _on_decision(self, d: Decision) -> None:
        c = self.counters
        c.decisions += 1
        if d.fallback:
            c.fallbacks += 1
            if d.reason.startswith("invalid"):
                c.rejected_invalid += 1
        elif d.active:
            c.interventions += 1
        if d.infeasible:
            c.infeasible += 1
        if self.flightlog is not None:
            self.flightlog.record(d)
        prefix = "monitor: " if self.monitor_only else ""
        if d.fallback:
            kind = d.reason.split(":")[0]
            self.component.statustext(f"{prefix}fallback ({d.reason})", SEVERITY_WARNING, f"fallback {kind}", d.t)
            if self.config.gateway.fallback == "hold" and not self.monitor_only:
                self._request_hold(d.t)
        if d.infeasible:
            self.component.statustext(f"{prefix}ceiling infeasible, least violation", SEVERITY_CRITICAL,
                                      "infeasible", d.t)
        if d.active and not d.fallback:
            self._last_active_t = d.t
            if not self._intervening:
                self._intervening = True
                self.component.statustext(f"{prefix}limiting thrust ({d.reason})", SEVERITY_NOTICE, None, d.t)

    def _request_hold(self, now: float) -> None:
        hb = self.state.heartbeat
        if (hb is None or not self.state.external_control
                or now - self._last_hold_request_t < HOLD_REQUEST_INTERVAL_S):
            return
        self._last_hold_request_t = now
        self.component.command_long(self.state.sysid or 1, self.state.compid or 1, MAV_CMD_DO_SET_MODE,
                                    hold_mode_params(hb.autopilot))
        self.component.statustext("fallback: switching vehicle to HOLD", SEVERITY_WARNING, "hold", now)

    def _tick_filter(self) -> None:
        self.reemitter.tick(self.clock())

    def _tick_housekeeping(self) -> None:
        now = self.clock()
        self.intervals.tick(now)
        if self._intervening and now - self._last_active_t > self.config.gateway.release_delay:
            self._intervening = False
            prefix = "monitor: " if self.monitor_only else ""
            self.component.statustext(f"{prefix}stopped limiting thrust", SEVERITY_INFO, None, now)

    # ------------------------------------------------------------------ observability

    def status_line(self) -> str:
        """One line: per link, frame and byte rates in/out since the last call and the malformed and dropped
        totals; the filter counters (decisions, interventions, fallbacks, infeasible, invalid, re-emitted);
        the vehicle state (fresh or why not, mode, armed)."""
        now = self.clock()
        dt = max(now - self._status_t, 1e-6)
        parts = []
        for link in self.links:
            c = link.counters
            now_counts = (c.frames_in, c.frames_out, c.bytes_in, c.bytes_out)
            f_in, f_out, b_in, b_out = (now_counts[i] - p for i, p in
                                        enumerate(self._status_prev.get(link.name, now_counts)))
            parts.append(f"{link.name} {f_in / dt:.0f}/{f_out / dt:.0f} fps {b_in / dt / 1e3:.1f}/{b_out / dt / 1e3:.1f}"
                         f" kB/s mal {c.malformed} drop {c.dropped}")
            self._status_prev[link.name] = now_counts
        self._status_t = now
        k = self.counters
        parts.append(f"filter dec {k.decisions} int {k.interventions} fb {k.fallbacks} inf {k.infeasible}"
                     f" inv {k.rejected_invalid} re {k.reemitted}")
        if self.state.sysid is None:
            parts.append("vehicle none")
        else:
            fresh = "fresh" if self.state.fresh(now) else (self.state.stale_reason(now) or "stale")
            mode = "OFFBOARD" if self.state.external_control else "not-offboard"
            parts.append(f"state {fresh} {mode} {'armed' if self.state.armed else 'disarmed'}")
        if self.monitor_only:
            parts.append("MONITOR-ONLY")
        return " | ".join(parts)

    def close(self) -> None:
        """Flush and close the flight log."""
        if self.flightlog is not None:
            self.flightlog.close()
