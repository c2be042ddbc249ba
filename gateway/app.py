"""The gateway application: wires the router, the vehicle, the guard pipeline, the own component and the logs.

Everything runs on the router's single I/O thread (observers, guards and timers are router callbacks);
only the flight log and the tlog write from threads of their own. Times are `time.monotonic()` seconds.

Data flow:
* vehicle -> state: HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE(_QUATERNION), HOME_POSITION,
  GLOBAL_POSITION_INT, EXTENDED_SYS_STATE are observed (the router forwards them untouched);
  on the vehicle's (re)appearance the gateway requests its telemetry rates (MAV_CMD_SET_MESSAGE_INTERVAL)
  and reads the vehicle parameters of its profile (gateway.vehicle.profile).
* GCS -> vehicle: every frame is classified by the policy table and judged by the guard runner
  (gateway.guards.runner, gateway.guards.policy); the held setpoint is re-judged at `filter_rate_hz`.
* Own component (gateway.component, gateway.params): HEARTBEAT at 1 Hz as (vehicle sysid, 191); the PARAM
  protocol for the gateway's settings: PARAM_REQUEST_LIST/READ and PARAM_SET addressed to (sysid, 191)
  are answered and NOT forwarded; with target component 0 (broadcast) they are answered AND forwarded
  (then judged like any other frame). An accepted set is applied live (`apply_config`) and persisted
  (`param_file`). MAVLink-FTP addressed to 191 is NAKed (and not forwarded).
* Thrust semantics: `thrust_semantics` from the config is an assumption that the vehicle overrides once
  it is known: a PX4 autopilot reads thrust as thrust; ArduPilot as a climb rate unless GUID_OPTIONS
  bit 3 is set (its PARAM_VALUE, also one echoing a GCS's PARAM_SET, switches it live). Filtering with the
  wrong meaning would let a vehicle through the ceiling, so the gateway follows the vehicle and, while
  the config disagrees, says so in a STATUSTEXT every `SEMANTICS_WARNING_PERIOD_S`. The online hover
  estimate is fed with every LOCAL_POSITION_NED and the thrust the vehicle was last sent (under
  `thrust_semantics: thrust` only: a climb-rate demand says nothing of it).
* Logs under `log_dir`: the flight CSV of thrust decisions (gateway.flightlog), the guards' event CSV
  (gateway.guards.events) and a `.tlog` of the vehicle link, both ways, plus the gateway's own frames to
  the GCSs and the GCS frames it kept from the vehicle (gateway.mavlink.tlog).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable, Sequence

from gateway.component import (MAV_COMP_ID_ONBOARD_COMPUTER, MSG_COMMAND_ACK, MSG_FILE_TRANSFER_PROTOCOL,
                               MSG_PARAM_VALUE, SEVERITY_CRITICAL, SEVERITY_INFO, SEVERITY_NOTICE, Component,
                               IntervalRequester, ParamReader, decode_command_ack, decode_param_value)
from gateway.config import MESSAGE_IDS, GatewayConfig
from gateway.flightlog import FlightLog
from gateway.guards.attitude import ThrustGuard
from gateway.guards.commands import CommandGuard
from gateway.guards.events import GuardReporter
from gateway.guards.intervals import IntervalGuard
from gateway.guards.manual import ManualGuard
from gateway.guards.mission import MissionGuard
from gateway.guards.mode import ModeGuard
from gateway.guards.position import PositionGuard
from gateway.guards.runner import GuardRunner, RunnerSettings
from gateway.guards.thrust_report import ThrustReport
from gateway.guards.vehicle_params import VehicleParamGuard
from gateway.mavlink import frames, messages
from gateway.mavlink.links import Link
from gateway.mavlink.router import Router
from gateway.mavlink.tlog import TlogWriter, tap_link
from gateway.params import HANDLED_MSGIDS as PARAM_MSGIDS, ParamServer, decode_set_value, request_target
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.climb_rate import VEHICLE_PARAMS as CLIMB_PARAMS, ClimbRateMap
from gateway.vehicle.hover import HoverThrust
from gateway.vehicle.profile import VehicleProfile, vehicle_param_names
from gateway.vehicle.state import (MAV_AUTOPILOT_PX4, MSG_LOCAL_POSITION_NED, OBSERVED_MSGIDS, VehicleState)

GUID_OPTIONS = "GUID_OPTIONS"
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
ESTIMATE_MIN_HEIGHT_M = 0.5        # no hover estimate closer to home height than this (ground contact/effect)
SEMANTICS_WARNING_PERIOD_S = 10.0
HOUSEKEEPING_PERIOD_S = 0.1


class Gateway:
    """One gateway instance on a router. `links` are the router's links (vehicle first) for the status line.

    log_dir: where the flight CSV and (unless `tlog` is False) the tlog go (None: no logs). param_file: the
    YAML file parameter sets from GCSs are persisted to (None: applied but not persisted); the caller
    loads it at start (`gateway.params.load_overrides`).
    """

    def __init__(self, config: GatewayConfig, router: Router, links: Sequence[Link],
                 log_dir: str | Path | None = None, clock: Callable[[], float] = time.monotonic,
                 param_file: str | Path | None = None, tlog: bool = True) -> None:
        s = config.gateway
        self.config = config
        self.router = router
        self.links = list(links)
        self.clock = clock
        self.monitor_only = s.monitor_only
        self.state = VehicleState(state_timeout=s.state_timeout)
        self.hover = HoverThrust(s.hover_thrust)
        self.filter = AltitudeFilter(config.safety, self.hover.value)
        self.profile = VehicleProfile()
        self._vehicle_speeds: dict[str, float] = {}      # WPNAV_SPEED_UP/DN (cm/s), WPNAV_ACCEL_Z (cm/s^2) read
        self.component = Component(router.send_to_gcs, router.send_to_vehicle, s.statustext_min_interval)
        self.intervals = IntervalRequester(self.component)
        self.vehicle_params = ParamReader(self.component)
        self.params = ParamServer(lambda: self.config, self.apply_config, param_file,
                                  compid=MAV_COMP_ID_ONBOARD_COMPUTER)
        self.flightlog: FlightLog | None = None
        self.tlog: TlogWriter | None = None
        if log_dir is not None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self.flightlog = FlightLog(Path(log_dir) / f"gateway-flight-{stamp}.csv")
            if tlog:
                self.tlog = TlogWriter(Path(log_dir) / f"gateway-{stamp}.tlog")
                tap_link(router.vehicle, self.tlog)
                self.component.record = self.tlog.record
        self.thrust_report = ThrustReport(self.component, self.state, self.flightlog, lambda: self.monitor_only,
                                          lambda: self.config.gateway.fallback,
                                          lambda: self.config.gateway.release_delay)
        self.counters = self.thrust_report.counters
        self.guard = ThrustGuard(self.filter, self.state, self.hover.value, s.thrust_semantics,
                                 self._climb_map(config), self.thrust_report.on_decision)
        self.reporter = GuardReporter(self.component.statustext, lambda: self.monitor_only, log_dir)
        self.runner = GuardRunner(router, self.state, self.reporter, self._runner_settings, router.send_to_gcs,
                                  self._send_own_to_vehicle, self._record_consumed,
                                  lambda: self.config.gateway.command_timeout, clock)
        self.commands = CommandGuard(self.filter, self.state, self.profile, lambda: self.config.gateway.commands,
                                     self.runner.denies)
        self.mission = MissionGuard(self.filter, self.state, lambda: self.config.gateway.mission,
                                    lambda: self.monitor_only)
        self.mode = ModeGuard(self.state, self.profile, self.commands, mission_judged=self.mission.mission_judged)
        self.rate_guard = IntervalGuard(lambda: self.config.gateway.message_rates_hz, self.profile, self.commands)
        self.position = PositionGuard(self.filter, self.state)
        self.vehicle_param = VehicleParamGuard(self.filter, self.state, lambda: self.config.gateway.commands)
        self.manual = ManualGuard(self.filter, self.state, self.profile)
        self._status_t = clock()
        self._status_prev: dict[str, tuple[int, int, int, int]] = {}
        self._filter_timer = None
        self.vehicle_semantics: str | None = None     # how the vehicle reads the thrust field, once known
        self._semantics_warned_t = -math.inf
        self._update_log_context()

        for msgid in OBSERVED_MSGIDS:
            router.add_observer(msgid, self._on_telemetry, from_vehicle=True)
        router.add_observer(MSG_COMMAND_ACK, self._on_command_ack, from_vehicle=True)
        router.add_observer(MSG_PARAM_VALUE, self._on_vehicle_param, from_vehicle=True)
        router.add_observer(messages.MISSION_ACK, lambda link, header, frame: self.mission.observe_vehicle_ack(
            header, frames.full_payload(frame, header)), from_vehicle=True)
        for msgid in PARAM_MSGIDS:                     # the own component first, then the runner's guards
            router.add_guard(msgid, self._guard_param_request)
        router.add_guard(MSG_FILE_TRANSFER_PROTOCOL, self._guard_ftp)
        self.runner.install([self.guard, self.position, self.commands, self.mission, self.mode,
                             self.vehicle_param, self.manual, self.rate_guard])
        self._schedule_filter(s.filter_rate_hz)
        router.call_every(1.0, self.component.heartbeat)
        router.call_every(HOUSEKEEPING_PERIOD_S, self._tick_housekeeping)

    def _runner_settings(self) -> RunnerSettings:
        g = self.config.gateway
        return RunnerSettings(self.config.safety.enabled, self.monitor_only, g.unknown_messages, g.actuators)

    def apply_config(self, config: GatewayConfig) -> None:
        """Apply a new configuration live (e.g. after a parameter set from a GCS); everything, including
        `filter_rate_hz`, takes effect at once."""
        s = config.gateway
        if config.safety.enabled != self.config.safety.enabled:
            self.component.statustext(f"altitude filter {'enabled' if config.safety.enabled else 'DISABLED'}",
                                      SEVERITY_NOTICE if config.safety.enabled else SEVERITY_CRITICAL)
        self.config = config
        self.filter.reconfigure(config.safety)
        self._say_all(self.hover.reconfigure(s.hover_thrust), SEVERITY_INFO)
        self._apply_hover()
        self._apply_semantics()
        self.guard.climb_map = self._climb_map(config)
        self.state.state_timeout = s.state_timeout
        self._schedule_filter(s.filter_rate_hz)
        self.component.statustext_min_interval = s.statustext_min_interval
        if s.monitor_only != self.monitor_only:
            self.monitor_only = s.monitor_only
            self.runner.held.clear()
            self.component.statustext(f"monitor-only {'on' if s.monitor_only else 'off'}", SEVERITY_NOTICE)
        self._update_log_context()

    def _schedule_filter(self, rate_hz: float) -> None:
        """Re-judge the held setpoint every 1 / rate_hz s (one timer: a new rate replaces the old one)."""
        period = 1.0 / rate_hz
        if self._filter_timer is not None:
            if self._filter_timer.period == period:
                return
            self._filter_timer.cancel()
        self._filter_timer = self.router.call_every(period, lambda: self.runner.tick(self.clock()))

    @property
    def semantics(self) -> str:
        """The meaning of SET_ATTITUDE_TARGET.thrust in force: the vehicle's once known, else the config's."""
        return self.vehicle_semantics or self.config.gateway.thrust_semantics

    def _apply_semantics(self) -> None:
        if self.guard.semantics != self.semantics:
            self.guard.semantics = self.semantics
            self.runner.held.clear()
            self._update_log_context()
        self._warn_semantics(self.clock(), force=True)

    def _warn_semantics(self, now: float, force: bool = False) -> None:
        """While the config's thrust_semantics disagrees with the vehicle, say so (at most every period)."""
        if self.vehicle_semantics is None or self.vehicle_semantics == self.config.gateway.thrust_semantics:
            return
        if force or now - self._semantics_warned_t >= SEMANTICS_WARNING_PERIOD_S:
            self._semantics_warned_t = now
            self.component.statustext(f"thrust_semantics {self.vehicle_semantics} per vehicle", SEVERITY_CRITICAL)

    def _climb_map(self, config: GatewayConfig) -> ClimbRateMap:
        g = config.gateway
        m = ClimbRateMap(g.climb_rate_up_mps, g.climb_rate_down_mps, g.climb_rate_accel_mps2)
        for name, value in self._vehicle_speeds.items():
            m = m.with_param(name, value)
        return m

    def _apply_hover(self) -> None:
        value = self.hover.value
        if value != self.guard.hover_thrust:
            self.filter.hover_thrust = value
            self.guard.hover_thrust = value
        self._update_log_context()

    def _update_log_context(self) -> None:
        if self.flightlog is not None:
            c = self.config.safety
            est = self.hover.estimate
            self.flightlog.context = (math.nan if est is None else est, c.ceiling_height_m,
                                      c.ceiling_height_m - c.margin_m, self.guard.semantics)

    def _say_all(self, texts: list[str], severity: int) -> None:
        for text in texts:
            self.component.statustext(text, severity)

    # ------------------------------------------------------------------ vehicle side

    def _on_telemetry(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        now = self.clock()
        appeared = self.state.observe(header.msgid, header.sysid, header.compid,
                                      frames.full_payload(frame, header), now)
        if appeared:
            self.component.sysid = self.state.sysid
            rates = {MESSAGE_IDS[name]: hz for name, hz in self.config.gateway.message_rates_hz.items()}
            target = (self.state.sysid or 1, self.state.compid or 1)
            self.intervals.start(*target, rates)
            self.intervals.tick(now)
            hb = self.state.heartbeat
            autopilot = hb.autopilot if hb else None
            self.profile.appeared(autopilot)
            self.vehicle_params.start(*target, vehicle_param_names(autopilot))
            self.vehicle_params.tick(now)
            self.vehicle_semantics = "thrust" if autopilot == MAV_AUTOPILOT_PX4 else None   # ArduPilot: GUID_OPTIONS
            self._apply_semantics()
            self._say_all(self.hover.start_notice(), SEVERITY_NOTICE)
        elif (header.msgid == MSG_LOCAL_POSITION_NED and self.guard.semantics == "thrust"
              and (header.sysid, header.compid) == (self.state.sysid, self.state.compid)):
            self._hover_sample(now)

    def _hover_sample(self, now: float) -> None:
        """Feed the hover estimator with the state just received and the thrust the vehicle was last sent
        (None unless it is fresh and the vehicle obeys external setpoints)."""
        vs = self.state.last_vertical_state(now)
        if vs is None:
            return
        thrust = self.thrust_report.sent_thrust
        if (not self.state.external_control
                or now - self.thrust_report.sent_thrust_t > self.config.gateway.command_timeout):
            thrust = None
        airborne = vs.airborne and -vs.z_m > ESTIMATE_MIN_HEIGHT_M
        texts = self.hover.on_sample(now, vs.vz_mps, vs.roll_rad, vs.pitch_rad, thrust, airborne)
        if texts:
            self._say_all(texts, SEVERITY_INFO)
            self._apply_hover()

    def _on_vehicle_param(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        if (header.sysid, header.compid) != (self.state.sysid, self.state.compid):
            return
        name, raw, ptype = decode_param_value(frames.full_payload(frame, header))
        value = decode_set_value(raw, ptype)
        self.vehicle_params.on_value(name, value)
        self.profile.on_param_value(name, value)
        if name in CLIMB_PARAMS:
            self._vehicle_speeds[name] = value
            self.guard.climb_map = self._climb_map(self.config)
        elif name == GUID_OPTIONS and math.isfinite(value):
            as_thrust = bool(int(value) & GUID_OPTIONS_THRUST_AS_THRUST)
            self.vehicle_semantics = "thrust" if as_thrust else "climb_rate"
            self._apply_semantics()
        texts = self.hover.on_param(name, value)
        if texts:
            self._say_all(texts, SEVERITY_INFO)
            self._apply_hover()

    def _on_command_ack(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        if header.sysid != self.state.sysid:
            return
        command, result, tsys, tcomp = decode_command_ack(frames.full_payload(frame, header))
        if tsys == self.component.sysid:
            self.intervals.on_ack(command, result, tsys, tcomp, self.clock())

    def _send_own_to_vehicle(self, msgid: int, payload: bytes) -> None:
        self.router.send_to_vehicle(self.component.frame(msgid, payload))

    # ------------------------------------------------------------------ own component

    def _guard_param_request(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        """PARAM_REQUEST_LIST/READ, PARAM_SET: answer those for the gateway's component; forward all but
        the ones addressed to it alone."""
        payload = frames.full_payload(frame, header)
        reply = self.params.handle(header.msgid, payload, self.state.sysid)
        for msgid, p in reply.messages:
            self.component.to_gcs(msgid, p)
        for severity, text in reply.statustexts:
            self.component.statustext(text, severity)
        tsys, tcomp = request_target(header.msgid, payload)
        if tcomp == MAV_COMP_ID_ONBOARD_COMPUTER and (self.state.sysid is None or tsys in (0, self.state.sysid)):
            self._record_consumed(frame)
            return None
        return frame

    def _record_consumed(self, frame: bytes) -> None:
        """A GCS frame the gateway answered itself and did not forward still goes in the tlog."""
        if self.tlog is not None:
            self.tlog.record(frame)

    def _guard_ftp(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        """MAVLink-FTP for the gateway's component: NAK, not forwarded."""
        if self.component.ftp_nak(frames.full_payload(frame, header), (header.sysid, header.compid)):
            self._record_consumed(frame)
            return None
        return frame

    def _tick_housekeeping(self) -> None:
        now = self.clock()
        self.intervals.tick(now)
        self.vehicle_params.tick(now)
        self._warn_semantics(now)
        self.thrust_report.tick(now)
        self.reporter.flush()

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
        parts.append(f"hover {self.hover.value:.3f} {self.hover.source}"
                     + ("" if est is None else f" est {est:.3f}"))
        if self.monitor_only:
            parts.append("MONITOR-ONLY")
        if not self.config.safety.enabled:
            parts.append("FILTER DISABLED")
        return " | ".join(parts)

    def close(self) -> None:
        """Flush and close the flight log, the guards' event log and the tlog."""
        self.reporter.close()
        if self.flightlog is not None:
            self.flightlog.close()
        if self.tlog is not None:
            self.tlog.close()
