"""The gateway application: wires the router, the vehicle side, the guard pipeline, the own component and
the logs. Wiring only: every behaviour lives in the module named next to it.

Everything runs on the router's single I/O thread (observers, guards and timers are router callbacks);
only the flight log and the tlog write from threads of their own. Times are `time.monotonic()` seconds.

* vehicle -> gateway: `gateway.observer` (state, rates, and the vehicle model: vehicle parameters, thrust
  semantics, hover thrust, climb map, clock); the router forwards these frames untouched.
* GCS -> vehicle: every frame is classified by the policy table and judged by the guard runner
  (`gateway.guards.runner`, `gateway.guards.policy`) with the guards of `gateway.guards.registry`; the
  runner reports the verdicts (the thrust decisions to `gateway.guards.thrust_report`) and hands what they
  ask of the vehicle to `_ask`; the held setpoint is re-judged at `filter_rate_hz` (a timer parked while
  nothing is held: it would wake the loop for nothing), and the flight guard watches at that rate, but not
  while no position in its quiet box can make it fire (`_plan_filter`: the timer parked until a position
  leaves the box).
* own component (`gateway.component`, `gateway.own_requests`, `gateway.params`): HEARTBEAT at 1 Hz as
  (vehicle sysid, 191), the PARAM protocol for the gateway's settings (applied live by `apply_config`,
  persisted to `param_file`), MAVLink-FTP NAKed.
* logs under `log_dir`: the flight CSV of thrust decisions (`gateway.flightlog`), the guards' event CSV
  (`gateway.guards.events`) and a `.tlog` of the vehicle link, both ways, plus the gateway's own frames to
  the GCSs, the GCS frames it kept from the vehicle and the client's original of every command it rewrote
  (`gateway.mavlink.tlog`, a router sink), so a replay shows what the filter did.
* `status_line()`: `gateway.status`.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Callable, Sequence

from gateway.component import (MAV_COMP_ID_ONBOARD_COMPUTER, SEVERITY_CRITICAL, SEVERITY_NOTICE, SEVERITY_WARNING,
                               Component)
from gateway.config import GatewayConfig
from gateway.flightlog import FlightLog
from gateway.logfiles import LogControl
from gateway.guards import policy
from gateway.guards.base import Request, RequestKind
from gateway.guards.context import GuardContext, GuardSettings
from gateway.guards.flight_guard import FlightGuard
from gateway.guard_log import GuardReporter
from gateway.guards.registry import build_guards
from gateway.guards.runner import GuardRunner, RunnerSettings
from gateway.guards.thrust_report import ThrustReport
from gateway.guards.trusted import TrustedSources
from gateway.mavlink import frames, messages, signing
from gateway.mavlink.links import Link
from gateway.mavlink.router import Router, Timer
from gateway.mavlink.tlog import TlogWriter
from gateway.mavlink.vehicle_peer import VehiclePeerGate
from gateway.observer import VehicleObserver
from gateway.own_requests import OwnRequests
from gateway.params import RELAXED_ANNOUNCE_PERIOD_S, ParamReply, ParamServer
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.status import StatusLine
from gateway.vehicle.hover import HoverThrust
from gateway.vehicle.model import VehicleModel
from gateway.vehicle.state import VehicleState

HOUSEKEEPING_PERIOD_S = 0.1
#: the attitude slots' quiet bound: a lag this much above the position box's (a time stamp gone back by the
#: state's reboot criterion, 1 s, less the box's and the link's spread)
REBOOT_LAG_S = 0.5
log = logging.getLogger("gateway.app")


class Gateway:
    """One gateway instance on a router. `links` are the router's links (vehicle first) for the status line.
    clock / wall: the monotonic and the wall clock (s; the router's platform's, see `build`).

    log_dir: where the flight CSV and (unless `tlog` is False) the tlog go (None: no logs). param_file: the
    YAML file parameter sets from GCSs are persisted to (None: applied but not persisted); the caller
    loads it at start (`gateway.params.load_overrides`).
    """

    def __init__(self, config: GatewayConfig, router: Router, links: Sequence[Link],
                 log_dir: str | Path | None = None, clock: Callable[[], float] = time.monotonic,
                 param_file: str | Path | None = None, tlog: bool = True,
                 wall: Callable[[], float] = time.time) -> None:
        s = config.gateway
        trusted = TrustedSources(s.trusted_sources, gcs_links=[link.name for link in links[1:]])
        self.config = config
        self.router = router
        self.clock = clock
        self.monitor_only = s.monitor_only
        self._runner_settings_cache: tuple[GatewayConfig, bool, RunnerSettings] | None = None
        self.state = VehicleState(state_timeout=s.state_timeout)
        self.hover = HoverThrust(s.hover_thrust)
        self.filter = AltitudeFilter(config.safety, self.hover.value)
        self.model = VehicleModel(s.thrust_semantics, self.hover.value)
        self.guard_context = GuardContext(self.filter, self.state, self.model, self._guard_settings(config))
        self.flightlog: FlightLog | None = None
        self.tlog: TlogWriter | None = None
        self.logs: LogControl | None = None
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(wall()))
        clock_offset = wall() - clock()
        if log_dir is not None:
            self.logs = LogControl(log_dir, config.logs)
            self.flightlog = FlightLog(Path(log_dir) / f"gateway-flight-{stamp}.csv", control=self.logs,
                                       clock_offset=clock_offset)
            if tlog:
                self.tlog = TlogWriter(Path(log_dir) / f"gateway-{stamp}.tlog", control=self.logs, wall=wall)
                router.add_sink(self.tlog)
        self.component = Component(router.send_to_gcs, self._send_to_vehicle, s.statustext_min_interval)
        self.signing = signing.setup(config.signing, router, policy.message_ids(policy.Policy.PASS),
                                     self._signing_notice, clock)
        if config.signing != signing.SigningSettings():
            for text in self.signing.start_notices():
                log.warning("signing: %s", text)
        self.params = ParamServer(lambda: self.config, self.apply_config, param_file,
                                  compid=MAV_COMP_ID_ONBOARD_COMPUTER)
        self.thrust_report = ThrustReport(self.component, self.state, self.flightlog, lambda: self.monitor_only,
                                          lambda: self.config.gateway.release_delay)
        self.counters = self.thrust_report.counters
        self.reporter = GuardReporter(self.component.statustext, lambda: self.monitor_only, log_dir, self.logs,
                                      clock_offset, stamp)
        if self.logs is not None:              # the oldest runs beyond logs.keep_logs, never this one
            self.logs.prune(current=[f.path for f in (self.flightlog, self.tlog, self.reporter)
                                     if f is not None and f.path is not None])
        self.guards = build_guards(self.guard_context)
        self.guard = self.guards.thrust
        self.runner = GuardRunner(router, self.state, self.reporter, self._runner_settings, router.send_to_gcs,
                                  self._send_own_to_vehicle, self._record_consumed,
                                  lambda: self.config.gateway.command_timeout, clock,
                                  ask=self._ask, on_decision=self.thrust_report.on_decision,
                                  before_judging=lambda: self.observer.update(),
                                  vehicle_signing=self.signing.vehicle, trusted=trusted)
        self.observer = VehicleObserver(router, lambda: self.config, self.state, self.model, self.hover,
                                        self.filter, self.runner.held, self.component, self.thrust_report,
                                        self.guards.vehicle_params(), clock, self._update_log_context)
        router.add_observer(messages.MISSION_ACK, self._on_mission_ack, from_vehicle=True)
        self.own_requests = OwnRequests(router, self.component, self.params, self.state, self._record_consumed)
        self.runner.install(self.guards.all, self.guards.setpoint_guards)
        self.flight_guard = FlightGuard(self.filter, self.state, self.model, self.guards.position, self.runner.held,
                                        self._send_own_to_vehicle, self.component.command_long,
                                        self.reporter.report, lambda: self.monitor_only,
                                        lambda: 1.0 / self.config.gateway.filter_rate_hz)
        self.runner.channel_taken = self.flight_guard.owns_channel
        self.status = StatusLine(links, router, self.state, self.thrust_report, self.reporter, self.runner,
                                 self.hover, lambda: self.monitor_only, lambda: self.config.safety.enabled, clock(),
                                 limits=self._limits)
        self.status.extra.append(self.observer.streams.status)
        self.status.extra.append(self.observer.clock_status)
        self.status.extra.append(self.observer.hover_status)
        self.status.extra.append(self.flight_guard.status)
        self.status.extra.append(self.signing.status)
        self.status.extra.append(self.params.status)
        self.status.alarm_sources.append(lambda: self.params.relaxed_status)
        if self.logs is not None:
            self.status.extra.append(self.logs.status)
            self.status.alarm_sources.append(lambda: "LOG STOPPED" if self.logs.stopped is not None else "")
        if self.runner.trusted.sources:
            self.status.extra.append(self.runner.trusted.status)
        self._filter_timer: Timer | None = None
        self._position_slot = self.state.latest[messages.LOCAL_POSITION_NED]
        self._other_slots = tuple(slot for slot in self.state.latest.values() if slot is not self._position_slot)
        for slot in self.state.latest.values():
            slot.on_trip = self._on_position_trip
        self._quiet_plan: tuple[object, int, object, float] | None = None   # what the armed box was planned on
        self._schedule_filter(s.filter_rate_hz)
        self.runner.held.on_holding = self._on_holding
        # after the observer's: an arming (or disarming) HEARTBEAT resumes (parks) the filter timer; what the
        # quiet box was planned on changes with a TIMESYNC answer, a home position, a vehicle parameter
        router.add_observer(messages.HEARTBEAT, self._on_vehicle_heartbeat, from_vehicle=True)
        for msgid in (messages.TIMESYNC, messages.HOME_POSITION):
            router.add_observer(msgid, self._end_quiet, from_vehicle=True)
        router.add_observer(messages.PARAM_VALUE, self._check_quiet, from_vehicle=True)
        self._update_log_context()
        router.call_every(1.0, self.component.heartbeat)
        router.call_every(HOUSEKEEPING_PERIOD_S, self._tick_housekeeping)
        router.call_every(RELAXED_ANNOUNCE_PERIOD_S, lambda: self._say(self.params.announcement()))
        self._say(self.params.start_reply())
        self._announce_trusted(log_it=True)
        if self.runner.trusted.sources:        # like the relaxed state: a GCS that connects later hears it too
            router.call_every(RELAXED_ANNOUNCE_PERIOD_S, lambda: self._announce_trusted(log_it=False))

    def _limits(self) -> tuple[float, float]:
        """(ceiling, boundary), m above home, as configured now (for the status line)."""
        c = self.config.safety
        return c.ceiling_height_m, -c.z_boundary_ned

    @staticmethod
    def _guard_settings(config: GatewayConfig) -> GuardSettings:
        g = config.gateway
        return GuardSettings(g.commands, g.mission, g.fallback, g.monitor_only, dict(g.message_rates_hz))

    def _ask(self, request: Request, now: float) -> None:
        """What a verdict asks of the vehicle: its hold mode (rate-limited, not in monitor-only mode:
        `ThrustReport.request_hold`), or its telemetry rates again once the frame went on."""
        if request.kind is RequestKind.HOLD:
            if not self.flight_guard.engaged:             # it has the vertical channel: no mode change
                self.thrust_report.request_hold(now)
        elif request.kind is RequestKind.RATES:
            self.observer.request_after(request.rates_hz)

    def _on_mission_ack(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        """A MISSION_ACK from the vehicle: the mission guard learns which upload the vehicle accepted."""
        self.guards.mission.observe_vehicle_ack(header, frames.full_payload(frame, header))

    def _runner_settings(self) -> RunnerSettings:
        """The runner's settings of the configuration now (made again only when the configuration or
        monitor-only changed: the runner reads them on every frame and filter tick)."""
        config, monitor_only = self.config, self.monitor_only
        cached = self._runner_settings_cache
        if cached is not None and cached[0] is config and cached[1] == monitor_only:
            return cached[2]
        g = config.gateway
        settings = RunnerSettings(config.safety.enabled, monitor_only, g.unknown_messages, g.actuators)
        self._runner_settings_cache = (config, monitor_only, settings)
        return settings

    def apply_config(self, config: GatewayConfig) -> None:
        """Apply a new configuration live (e.g. after a parameter set from a GCS); everything, including
        `filter_rate_hz`, takes effect at once."""
        s = config.gateway
        if config.safety.enabled != self.config.safety.enabled:
            self.component.statustext(f"altitude filter {'enabled' if config.safety.enabled else 'DISABLED'}",
                                      SEVERITY_NOTICE if config.safety.enabled else SEVERITY_CRITICAL)
        self.config = config
        self.guard_context.settings = self._guard_settings(config)
        self.filter.reconfigure(config.safety)
        self.observer.reconfigure(config)
        self.state.state_timeout = s.state_timeout
        self._schedule_filter(s.filter_rate_hz)
        self.component.statustext_min_interval = s.statustext_min_interval
        if s.monitor_only != self.monitor_only:
            self.monitor_only = s.monitor_only
            self.runner.held.clear()
            self.component.statustext(f"monitor-only {'on' if s.monitor_only else 'off'}", SEVERITY_NOTICE)
        self._update_log_context()

    def _schedule_filter(self, rate_hz: float) -> None:
        """Re-judge the held setpoint (and run the flight guard's watch) every 1 / rate_hz s (one timer: a new
        rate replaces the old one), parked while it has no work (`_filter_work`) or the watch is quiet
        (`_plan_filter`); a new configuration ends the quiet box (planned again at the next tick)."""
        period = 1.0 / rate_hz
        self._disarm_quiet()
        if self._filter_timer is not None:
            if self._filter_timer.period == period:
                self._on_holding(bool(self.runner.held.kind))
                return
            self._filter_timer.cancel()
        self._filter_timer = self.router.call_every(period, self._tick_filter, parked=not self._filter_work())

    def _tick_filter(self) -> None:
        """Every filter period: the held setpoint re-judged, then the flight guard's watch."""
        now = self.clock()
        self.runner.tick(now)
        if self.config.safety.flight_guard:
            if self.state.armed:
                self.observer.update()
            self.flight_guard.tick(now)
            self._plan_filter()                 # parked: nothing to do, or quiet until a position leaves the box

    def _plan_filter(self) -> None:
        """After a tick of the flight guard's watch (the state just updated): park the filter timer while it
        has no work; while nothing is held and the guard is not engaged, also while no position can make the
        look fire: the flight guard's quiet box (`FlightGuard.quiet_box`) is set on the LOCAL_POSITION_NED
        slot (`LatestFrame.trip`) and the timer parked, in its phase, until a position outside it arrives
        (`_on_position_trip`), or what the box was planned on changes (`_end_quiet`, `_check_quiet`): a
        position inside it could not make the look fire at any tick, so those ticks would have done nothing
        (the look's state update aside: the state is decoded, and the newest position taken as a clock
        sample, by whoever reads it next; a position that is new clock evidence leaves the box). The timer
        then resumes at the next tick a running one would have, where the look runs as at every tick."""
        timer = self._filter_timer
        if timer is None:
            return
        if not self._filter_work():             # it let go of the channel of a disarmed vehicle
            self._disarm_quiet()
            timer.park()
            return
        box = None if self.runner.held.kind or not self.state.armed else self.flight_guard.quiet_box()
        if box is None:
            self._disarm_quiet()
            timer.resume()
            return
        self._position_slot.trip = box
        # the attitude's slots: a time stamp gone back by a second (a reboot, noticed by the look's state
        # update) leaves theirs; their other fields are not looked at (only a NaN there leaves it)
        other = (-math.inf, -math.inf, -math.inf, box[3] + REBOOT_LAG_S)
        for slot in self._other_slots:
            slot.trip = other
        self._quiet_plan = (self.filter.config, self.state.appearances, self.config, self.flight_guard.own_accel_mps2())
        timer.park()

    def _disarm_quiet(self) -> None:
        self._position_slot.trip = None
        for slot in self._other_slots:
            slot.trip = None
        self._quiet_plan = None

    def _end_quiet(self, *_frame: object) -> None:
        """What the quiet box was planned on changed (a TIMESYNC answer: the clock evidence, the latency; a
        home position; a position outside it): the timer resumes, the next tick plans again."""
        if self._quiet_plan is not None or self._position_slot.trip is not None:
            self._disarm_quiet()
            if self._filter_timer is not None and self._filter_work():
                self._filter_timer.resume()

    def _on_position_trip(self) -> None:
        """A slot's frame left its quiet box (`LatestFrame.on_trip`)."""
        self._end_quiet()

    def _check_quiet(self, *_frame: object) -> None:
        """The quiet box ends when the filter's configuration (the adapted one: `VehicleObserver._apply_hover`),
        the gateway's, the vehicle (a reappearance) or the vehicle's own planning bound (its parameters:
        `FlightGuard.own_accel_mps2`) is not the one it was planned on."""
        plan = self._quiet_plan
        if plan is not None and (plan[0] is not self.filter.config or plan[1] != self.state.appearances
                                 or plan[2] is not self.config or plan[3] != self.flight_guard.own_accel_mps2()):
            self._end_quiet()

    def _filter_work(self) -> bool:
        """Whether the filter timer has work: a setpoint held (re-judged every period), or the flight guard's
        watch (every period while the vehicle is armed or the guard has the channel: its tick does nothing
        else, the timer then is parked until a HEARTBEAT says armed). Without either it would only wake the
        router's loop."""
        return bool(self.runner.held.kind) or (self.config.safety.flight_guard
                                               and (self.state.armed or self.flight_guard.engaged))

    def _on_vehicle_heartbeat(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        """A vehicle HEARTBEAT (after the observer took it): armed or not, the filter timer runs while it has
        work (and the watch is not quiet: the quiet box holds in any mode)."""
        self._check_quiet()
        if self._quiet_plan is not None and self._filter_work() and not self.runner.held.kind:
            return
        self._on_holding(bool(self.runner.held.kind))

    def _on_holding(self, holding: bool) -> None:
        """The held setpoint started (`holding`) or stopped being held: the filter timer runs while it has work
        (the quiet box ends: the next tick plans again)."""
        if self._filter_timer is not None:
            self._disarm_quiet()
            if holding or self._filter_work():
                self._filter_timer.resume()
            else:
                self._filter_timer.park()

    def _update_log_context(self) -> None:
        if self.flightlog is not None:
            c = self.config.safety
            est = self.hover.estimate
            self.flightlog.context = (math.nan if est is None else est, c.ceiling_height_m,
                                      c.ceiling_height_m - c.margin_m, self.model.semantics)

    def _send_own_to_vehicle(self, msgid: int, payload: bytes) -> None:
        self._send_to_vehicle(self.component.frame(msgid, payload))

    def _send_to_vehicle(self, frame: bytes) -> None:
        """Every frame the gateway makes for the vehicle: signed with the vehicle key when there is one."""
        self.router.send_to_vehicle(self.signing.vehicle.sign(frame))

    def _signing_notice(self, text: str) -> None:
        self.component.statustext(text, SEVERITY_CRITICAL)          # logged by the component

    def _announce_trusted(self, log_it: bool) -> None:
        """The trusted local sources (gateway.guards.trusted) as STATUSTEXT NOTICEs; logged (a warning: what
        the policy table denies passes) at start only, the repeats for GCSs that connect later are not."""
        for text in self.runner.trusted.start_notices():
            if log_it:
                log.warning("%s", text)
            self.component.statustext(text, SEVERITY_NOTICE, log_it=False)

    def _say(self, reply: ParamReply) -> None:
        """Send (and so log) the STATUSTEXTs of a parameter-server reply (the relaxed state, ignored overrides)."""
        for severity, text in reply.statustexts:
            self.component.statustext(text, severity)

    def _record_consumed(self, frame: bytes) -> None:
        """Nothing: the router's sink records every frame with its disposition, consumed ones too."""

    def _tick_housekeeping(self) -> None:
        now = self.clock()
        self.observer.tick(now)
        self._check_quiet()                     # the hover estimate may have adapted the filter's configuration
        self.thrust_report.tick(now)
        self.reporter.flush()
        notice = self.logs.tick(self.state.armed) if self.logs is not None else None
        if notice:
            self.component.statustext(notice, SEVERITY_WARNING)

    def status_line(self) -> str:
        """One line for people, all of it (see `gateway.status.StatusLine`), on the state as of now."""
        self.observer.update()
        return self.status.line(self.clock())

    def status_short(self) -> str:
        """The short status line (`gateway.status.StatusLine.short`), on the state as of now."""
        self.observer.update()
        return self.status.short(self.clock())

    def hand_over(self) -> None:
        """The gateway is stopping (call before `close`, the links still open): while the vehicle is under
        external control with a setpoint held, send that setpoint's neutral version, judged now, and ask the
        vehicle for its hold mode, so that it is not left executing the client's last command until its own
        loss timer, judged by nobody (a climb the filter had just released would coast on past the boundary)."""
        now = self.clock()
        self.observer.update()
        if self.runner.hand_over(now):
            self.thrust_report.request_hold(now, stopping=True)

    def close(self) -> None:
        """Flush and close the flight log, the guards' event log and the tlog."""
        self.reporter.close()
        if self.flightlog is not None:
            self.flightlog.close()
        if self.tlog is not None:
            self.tlog.close()


def build(config: GatewayConfig, links: Sequence[Link], log_dir: str | Path | None = None,
          param_file: str | Path | None = None, tlog: bool = True) -> tuple[Router, Gateway]:
    """The gateway as `gateway` runs it, on open links (vehicle first): the router, the one vehicle peer with
    its peer limits and identity claims (`gateway.mavlink.vehicle_peer`), and the gateway, all on the links'
    platform (its clocks). The command line and the lockstep harness (altguard_tools.lockstep) both build
    it here. Raises ConfigError (the links section), ImportError (an extra the configuration needs) or
    OSError (the logs); the links stay open either way, the router is closed."""
    router = Router(links[0], list(links[1:]))
    platform = links[0].platform
    try:
        peers = VehiclePeerGate(router, config.links)
        gateway = Gateway(config, router, links, log_dir=log_dir, clock=platform.monotonic, param_file=param_file,
                          tlog=tlog, wall=platform.wall)
    except BaseException:
        router.close()
        raise
    peers.notify = gateway.component.statustext
    gateway.status.extra.append(peers.status)
    return router, gateway
