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
* Own component (gateway.component, gateway.params): HEARTBEAT at 1 Hz as (vehicle sysid, 191); the PARAM
  protocol for the gateway's settings: PARAM_REQUEST_LIST/READ and PARAM_SET addressed to (sysid, 191)
  are answered and NOT forwarded; with target component 0 (broadcast) they are answered AND forwarded.
  An accepted set is applied live (`apply_config`) and persisted (`param_file`). MAVLink-FTP addressed
  to 191 is NAKed (and not forwarded).
* Vehicle parameters: on the vehicle's (re)appearance the gateway reads MPC_THR_HOVER (PX4) or
  MOT_THST_HOVER, WPNAV_SPEED_UP/DN, WPNAV_ACCEL_Z and GUID_OPTIONS (ArduPilot) with PARAM_REQUEST_READ, and observes
  every PARAM_VALUE from the autopilot: the hover thrust (gateway.vehicle.hover) with `hover_thrust: auto`, the
  climb-rate map (gateway.vehicle.climb_rate), and the vehicle's own reading of SET_ATTITUDE_TARGET.thrust.
* Thrust semantics: `thrust_semantics` from the config is an assumption that the vehicle overrides once
  it is known: a PX4 autopilot reads thrust as thrust; ArduPilot as a climb rate unless GUID_OPTIONS
  bit 3 is set (its PARAM_VALUE, also one echoing a GCS's PARAM_SET, switches it live). Filtering with the
  wrong meaning would let a vehicle through the ceiling, so the gateway follows the vehicle and, while
  the config disagrees, says so in a STATUSTEXT every `SEMANTICS_WARNING_PERIOD_S`. The online hover estimate is fed with every LOCAL_POSITION_NED and the thrust the
  vehicle was last sent (under `thrust_semantics: thrust` only: a climb-rate demand says nothing of it).
* Logs under `log_dir`: the flight CSV (gateway.flightlog) and a `.tlog` of the vehicle link, both ways,
  plus the gateway's own frames to the GCSs and the GCS frames it answered itself (gateway.mavlink.tlog).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from gateway.mavlink import frames
from gateway.altitude_guards import AltitudeGuards
from gateway.vehicle.climb_rate import VEHICLE_PARAMS as CLIMB_PARAMS, ClimbRateMap
from gateway.component import (MAV_CMD_DO_SET_MODE, MAV_COMP_ID_ONBOARD_COMPUTER, MSG_COMMAND_ACK,
                               MSG_FILE_TRANSFER_PROTOCOL, MSG_PARAM_VALUE, SEVERITY_CRITICAL, SEVERITY_INFO,
                               SEVERITY_NOTICE, SEVERITY_WARNING, Component, IntervalRequester, ParamReader,
                               decode_command_ack, decode_param_value, hold_mode_params)
from gateway.config import MESSAGE_IDS, GatewayConfig
from gateway.flightlog import FlightLog
from gateway.mavlink.links import Link
from gateway.guards.attitude import MSG_SET_ATTITUDE_TARGET, Decision, ThrustGuard, decode_attitude_target
from gateway.vehicle.hover import HOVER_PARAM_ARDUPILOT, HOVER_PARAM_PX4, HoverThrust
from gateway.params import HANDLED_MSGIDS as PARAM_MSGIDS, ParamServer, decode_set_value, request_target
from gateway.guards.held import Reemitter
from gateway.mavlink.router import Router
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.state import (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, MSG_LOCAL_POSITION_NED,
                           OBSERVED_MSGIDS, VehicleState)
from gateway.mavlink.tlog import TlogWriter, tap_link

HOLD_REQUEST_INTERVAL_S = 1.0
GUID_OPTIONS = "GUID_OPTIONS"
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
ESTIMATE_MIN_HEIGHT_M = 0.5        # no hover estimate closer to home height than this (ground contact/effect)
SEMANTICS_WARNING_PERIOD_S = 10.0


def vehicle_param_names(autopilot: int | None) -> tuple[str, ...]:
    """The vehicle parameters the gateway reads, by MAV_AUTOPILOT (None or other: both hover names)."""
    if autopilot == MAV_AUTOPILOT_PX4:
        return (HOVER_PARAM_PX4,)
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return (HOVER_PARAM_ARDUPILOT, *CLIMB_PARAMS, GUID_OPTIONS)
    return (HOVER_PARAM_PX4, HOVER_PARAM_ARDUPILOT)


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
        self._vehicle_speeds: dict[str, float] = {}      # WPNAV_SPEED_UP/DN (cm/s), WPNAV_ACCEL_Z (cm/s^2) read
        self.guard = ThrustGuard(self.filter, self.state, self.hover.value, s.thrust_semantics,
                                 self._climb_map(config))
        self.component = Component(router.send_to_gcs, router.send_to_vehicle, s.statustext_min_interval)
        self.reemitter = Reemitter(self.guard, self.state, s.command_timeout, s.filter_rate_hz,
                                   self._send_own_to_vehicle, self._on_decision)
        self.reemitter.enabled = not self.monitor_only
        self.intervals = IntervalRequester(self.component)
        self.vehicle_params = ParamReader(self.component)
        self.params = ParamServer(lambda: self.config, self.apply_config, param_file,
                                  compid=MAV_COMP_ID_ONBOARD_COMPUTER)
        self.counters = FilterCounters()
        self.flightlog: FlightLog | None = None
        self.tlog: TlogWriter | None = None
        if log_dir is not None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self.flightlog = FlightLog(Path(log_dir) / f"gateway-flight-{stamp}.csv")
            if tlog:
                self.tlog = TlogWriter(Path(log_dir) / f"gateway-{stamp}.tlog")
                tap_link(router.vehicle, self.tlog)
                self.component.record = self.tlog.record
        self._intervening = False
        self._last_active_t = -math.inf
        self._last_hold_request_t = -math.inf
        self._sent_thrust: float | None = None        # thrust field the vehicle was last sent (for the estimate)
        self._sent_thrust_t = -math.inf
        self._status_t = clock()
        self._status_prev: dict[str, tuple[int, int, int, int]] = {}
        self._filter_period = 0.0
        self._filter_periods: set[float] = set()
        self.vehicle_semantics: str | None = None     # how the vehicle reads the thrust field, once known
        self._semantics_warned_t = -math.inf
        self._update_log_context()

        for msgid in OBSERVED_MSGIDS:
            router.add_observer(msgid, self._on_telemetry, from_vehicle=True)
        router.add_observer(MSG_COMMAND_ACK, self._on_command_ack, from_vehicle=True)
        router.add_observer(MSG_PARAM_VALUE, self._on_vehicle_param, from_vehicle=True)
        router.add_guard(MSG_SET_ATTITUDE_TARGET, self._guard_attitude_target)
        for msgid in PARAM_MSGIDS:
            router.add_guard(msgid, self._guard_param_request)
        router.add_guard(MSG_FILE_TRANSFER_PROTOCOL, self._guard_ftp)
        self._schedule_filter(s.filter_rate_hz)
        router.call_every(1.0, self.component.heartbeat)
        router.call_every(0.1, self._tick_housekeeping)
        self.altitude_guards = AltitudeGuards(self, log_dir)   # position/velocity setpoints, commands, missions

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
        self.reemitter.command_timeout = s.command_timeout
        self._schedule_filter(s.filter_rate_hz)
        self.component.statustext_min_interval = s.statustext_min_interval
        if s.monitor_only != self.monitor_only:
            self.monitor_only = s.monitor_only
            self.reemitter.enabled = not s.monitor_only
            self.reemitter.clear()
            self.component.statustext(f"monitor-only {'on' if s.monitor_only else 'off'}", SEVERITY_NOTICE)
        self._update_log_context()

    def _schedule_filter(self, rate_hz: float) -> None:
        """Run the re-emitter every 1 / rate_hz s. The router's timers cannot be removed, so one timer per
        distinct period ever used is kept and only the current one does anything."""
        period = 1.0 / rate_hz
        self._filter_period = period
        self.reemitter.period = period
        if period not in self._filter_periods:
            self._filter_periods.add(period)
            self.router.call_every(period, lambda: self._tick_filter(period))

    @property
    def semantics(self) -> str:
        """The meaning of SET_ATTITUDE_TARGET.thrust in force: the vehicle's once known, else the config's."""
        return self.vehicle_semantics or self.config.gateway.thrust_semantics

    def _apply_semantics(self) -> None:
        if self.guard.semantics != self.semantics:
            self.guard.semantics = self.semantics
            self.reemitter.clear()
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
        thrust = self._sent_thrust
        if (not self.state.external_control or now - self._sent_thrust_t > self.config.gateway.command_timeout):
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
        self.counters.reemitted += 1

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

    # ------------------------------------------------------------------ GCS side

    def _guard_attitude_target(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        sp = decode_attitude_target(frames.payload(frame, header), header.version)
        if self.state.sysid is not None and sp.target_system not in (0, self.state.sysid):
            return frame                              # for another system: not ours to judge
        if not self.config.safety.enabled:            # filter switched off (AG_ENABLE 0): a plain router
            self.reemitter.clear()
            return frame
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
        sent = d.nominal if self.monitor_only else d.filtered
        if sent == sent:                              # not NaN
            self._sent_thrust, self._sent_thrust_t = sent, d.t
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

    def _tick_filter(self, period: float) -> None:
        if period == self._filter_period:
            self.reemitter.tick(self.clock())

    def _tick_housekeeping(self) -> None:
        now = self.clock()
        self.intervals.tick(now)
        self.vehicle_params.tick(now)
        self._warn_semantics(now)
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
        parts.append(self.altitude_guards.status())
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
        self.altitude_guards.close()
        if self.flightlog is not None:
            self.flightlog.close()
        if self.tlog is not None:
            self.tlog.close()
