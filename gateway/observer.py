"""The vehicle side of the gateway: what it learns from the vehicle's frames, and what follows from it.

It sits at the app level (it wires the vehicle layer to the guards' held setpoint and the thrust report);
it is the one writer of the vehicle model (`gateway.vehicle.model.VehicleModel`) the guards read.

Router observers on the vehicle link (the router forwards these frames untouched):

* telemetry feeds `VehicleState`: HEARTBEAT, HOME_POSITION, GLOBAL_POSITION_INT and EXTENDED_SYS_STATE
  frame by frame (`OBSERVED_MSGIDS`), LOCAL_POSITION_NED and ATTITUDE(_QUATERNION) through the router's
  latest-frame slots (`LATEST_MSGIDS`: stored, decoded when read); on the vehicle's (re)appearance the gateway requests its telemetry rates (MAV_CMD_SET_MESSAGE_INTERVAL) and reads the
  vehicle parameters the guards declare (`gateway.vehicle.profile.vehicle_param_names`);
* PARAM_VALUE from the vehicle's autopilot feeds the vehicle model (its parameters), the climb-rate map (WPNAV_SPEED_UP/DN,
  WPNAV_ACCEL_Z), the hover thrust (MPC_THR_HOVER / MOT_THST_HOVER) and the thrust semantics;
* the requested streams' arrivals (frame by frame, or counted in the latest-frame slots at each tick) are
  watched (`gateway.vehicle.streams`): one that slowed is requested again, with a notice; one that never
  came since the request (ArduPilot before its EKF origin) is requested again too, said once (INFO);
  `request_after` asks again for rates a passed GCS REQUEST_DATA_STREAM resets (gateway.guards.intervals);
* the telemetry's age: the newest position's time stamp against its arrival, and the answers to the
  gateway's TIMESYNC requests (one a second), bracket the vehicle's clock (`gateway.vehicle.telemetry_age`,
  `gateway.vehicle.timesync`, kept in `VehicleModel.age`: `position_age(state, now)` bounds how old the
  position is, for the latency-aware filter);
* COMMAND_ACK answers the gateway's own interval requests.

`update()` is the explicit update step the guard runner calls before judging (and the tick calls): the
state decodes its latest-frame slots (`VehicleState.update`) and the newest position becomes a clock
sample, so the first command after the vehicle appears is judged on it.

Thrust semantics: `thrust_semantics` from the config is an assumption the vehicle overrides once it is
known: a PX4 autopilot reads SET_ATTITUDE_TARGET.thrust as thrust; ArduPilot as a climb rate unless
GUID_OPTIONS bit 3 is set (its PARAM_VALUE, also one echoing a GCS's PARAM_SET, switches it live; until
the first one, frames are judged under both readings). A change takes effect for frames after the
vehicle's PARAM_VALUE; the held setpoint then becomes neutral (`HeldSetpoint.neutralize`).
Filtering with the wrong meaning would let a vehicle through the ceiling, so the gateway follows the
vehicle, and says so once (INFO) when the vehicle's reading is not the config's or changes; it does not
repeat it (an ArduPilot configured as shipped reads climb rates: that is no fault).

Hover thrust: the online estimate is fed, at every housekeeping tick, with the newest LOCAL_POSITION_NED
(if one arrived since the last tick) and the thrust that acts, from one of two sources:

* **reported** (with `safety.latency_prediction`, the default profile): the thrust the vehicle reports it
  commands, ATTITUDE_TARGET.thrust (PX4 ATTITUDE_TARGET.hpp: |vehicle_attitude_setpoint.thrust_body|, stamped
  with the setpoint; ArduCopter send_attitude_target: the attitude controller's throttle_in, stamped when
  sent; requested with the other rates, `message_rates_hz`). Both stamps and the position's are the
  vehicle's clock, so the pairing delay is only the motors' (0 .. `actuator_lag_s` + one report period,
  `REPORT_HOLD_S`), in any mode and whoever flies the vehicle: its own hold, AUTO, position control, the
  sticks, a client's thrust. A report is used only while it cannot lie: finite and within 0..1 (else
  ignored, counted in `reports_refused`, and the window restarts), its stamp advancing and no older than
  `REPORT_STALE_S` against the position's (PX4 in a rate mode re-sends the last attitude setpoint with its
  old stamp), and within `REPORT_USABLE` (saturated: near full thrust the mixer may give less than the
  setpoint, which would bias the estimate high, the unsafe side; near idle the motors' minimum may give
  more). VFR_HUD.throttle is not used: an integer percent (ArduCopter truncates get_throttle() * 100:
  1 % of thrust is 2.5 % of a 0.4 hover), filtered, unstamped. ArduCopter's throttle_in is before the angle
  boost, so a tilted vehicle reports less than acts: the estimate comes out low, the conservative side.
* **sent**, while no fresh report comes (a vehicle that does not send ATTITUDE_TARGET, or the paper's
  profile): the thrust the vehicle was last sent (under `thrust_semantics: thrust` only: a climb-rate
  demand says nothing of it), paired over the path delay as before.

A change of source restarts the estimator's window (its times are the vehicle's clock for reports, the
gateway's monotonic clock (s) for the thrust sent); the estimate itself and its bounds stay.
"""

from __future__ import annotations

import itertools
import logging
import math
import struct
from typing import Callable, Mapping

from gateway.component import (SEVERITY_INFO, SEVERITY_NOTICE, Component, IntervalRequester,
                               ParamReader, decode_command_ack, decode_param_value)
from gateway.config import MESSAGE_IDS, GatewayConfig
from gateway.guards.attitude import ThrustGuard
from gateway.guards.held import HeldSetpoint
from gateway.guards.thrust_report import ThrustReport
from gateway.mavlink import frames, messages
from gateway.mavlink.links import Link
from gateway.mavlink.router import Router
from gateway.mavlink.param_value import decode_set_value
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.climb_rate import VEHICLE_PARAMS as CLIMB_PARAMS, ClimbRateMap
from gateway.vehicle.hover import HoverThrust
from gateway.vehicle.model import VehicleModel
from gateway.vehicle.profile import vehicle_param_names
from gateway.vehicle.state import OBSERVED_MSGIDS, VehicleState
from gateway.vehicle.streams import StreamWatch
from gateway.vehicle.timesync import TimesyncProbe

_MESSAGE_NAMES = {msgid: name for name, msgid in MESSAGE_IDS.items()}

GUID_OPTIONS = "GUID_OPTIONS"
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
ESTIMATE_MIN_HEIGHT_M = 0.5        # no hover estimate closer to home height than this (ground contact/effect)
REPORT_STALE_S = 0.2               # a reported thrust older than this against the position (vehicle clock): none
REPORT_HOLD_S = 0.05               # a report's value is held until the next (20 Hz): added to the pairing delay
REPORT_USABLE = (0.05, 0.9)        # reported thrusts outside: saturated or idle, the window restarts
_AT_STAMP = struct.Struct("<I")    # ATTITUDE_TARGET.time_boot_ms (offset 0)
_AT_THRUST = struct.Struct("<f")   # ATTITUDE_TARGET.thrust (offset 32: after q[4] and the three rates)
_AT_THRUST_OFFSET = 32
TIMESYNC_PERIOD_S = 1.0
log = logging.getLogger("gateway.observer")


class VehicleObserver:
    """Feeds the gateway's model of the vehicle from the vehicle link; see the module docstring.

    config: returns the configuration in force. vehicle_params: the vehicle parameters to read (the guards'
    union, `GuardSet.vehicle_params`). on_context: called when the hover value, the ceiling or the thrust
    semantics may have changed (the flight log's context line).
    """

    def __init__(self, router: Router, config: Callable[[], GatewayConfig], state: VehicleState,
                 model: VehicleModel, hover: HoverThrust, filter: AltitudeFilter, held: HeldSetpoint,
                 component: Component, thrust_report: ThrustReport, vehicle_params: frozenset[str],
                 clock: Callable[[], float], on_context: Callable[[], None]) -> None:
        self.config = config
        self.state = state
        self.model = model
        self.hover = hover
        self.filter = filter
        self.held = held
        self.needed_params = vehicle_params
        self.component = component
        self.thrust_report = thrust_report
        self.clock = clock
        self.on_context = on_context
        self.intervals = IntervalRequester(component)
        self.vehicle_params = ParamReader(component)
        self.vehicle_semantics: str | None = None     # how the vehicle reads the thrust field, once known
        self._vehicle_speeds: dict[str, float] = {}   # WPNAV_SPEED_UP/DN (cm/s), WPNAV_ACCEL_Z (cm/s^2) read
        self._said_semantics: str | None = None       # the vehicle's thrust reading last said (STATUSTEXT)
        self._appearances = state.appearances
        self._sampled_t = -math.inf                   # arrival time of the position last fed to the estimator
        self._hover_sampled_t = -math.inf             # when the estimator was last fed (s, gateway clock)
        self._hover_fed_t = -math.inf                 # send time of the last thrust handed to the estimator
        self._hover_source = ""                       # "reported" | "sent": whose thrust the estimator pairs
        self._reports: list[tuple[float, float]] = [] # (vehicle stamp s, thrust) reported since the last sample
        self._report_last: tuple[float, float] | None = None   # the newest report taken
        self._report_broken = False                   # a report refused or unusable since the last sample
        self.reports_refused = 0                      # reported thrusts ignored: non-finite, out of 0..1, stamp back
        self.streams = StreamWatch()                  # the requested streams' arrivals: re-request when slow
        self.timesync = TimesyncProbe(model.age)      # the vehicle's clock against the gateway's
        self._aged_t = -math.inf                      # arrival time of the position last fed to telemetry_age
        self._timesync_t = -math.inf                  # when the last TIMESYNC request went out
        self._slot_counts = dict.fromkeys(state.latest, 0)
        self._said_waiting: set[int] = set()          # streams said to be waiting since the last appearance
        self._router = router
        for msgid in OBSERVED_MSGIDS:
            router.add_observer(msgid, self._on_telemetry, from_vehicle=True)
        for msgid, slot in state.latest.items():
            router.add_latest(msgid, slot)
        router.add_observer(messages.COMMAND_ACK, self._on_command_ack, from_vehicle=True)
        router.add_observer(messages.TIMESYNC, self._on_timesync, from_vehicle=True)
        router.add_observer(messages.PARAM_VALUE, self._on_param_value, from_vehicle=True)
        router.add_observer(messages.MSG_IDS["ATTITUDE_TARGET"], self._on_attitude_target, from_vehicle=True)
        self._apply_model(config())

    # ------------------------------------------------------------------ configuration

    def reconfigure(self, config: GatewayConfig) -> None:
        """Apply a new configuration's hover thrust, climb-rate settings and thrust semantics."""
        self._say_all(self.hover.reconfigure(config.gateway.hover_thrust), SEVERITY_INFO)
        self._apply_hover()
        self._apply_semantics()
        self._apply_model(config)

    def _apply_model(self, config: GatewayConfig) -> None:
        """The model's climb-rate map and filter period from `config`."""
        self.model.climb_map = self.climb_map(config)
        self.model.filter_period_s = 1.0 / config.gateway.filter_rate_hz

    @property
    def semantics(self) -> str:
        """The meaning of SET_ATTITUDE_TARGET.thrust in force: the vehicle's once known, else the config's."""
        return self.vehicle_semantics or self.config().gateway.thrust_semantics

    def climb_map(self, config: GatewayConfig) -> ClimbRateMap:
        """The config's climb-rate map with the vehicle's own speed limits applied where it reported them."""
        g = config.gateway
        m = ClimbRateMap(g.climb_rate_up_mps, g.climb_rate_down_mps, g.climb_rate_accel_mps2)
        for name, value in self._vehicle_speeds.items():
            m = m.with_param(name, value)
        return m

    def tick(self, now: float) -> None:
        """Housekeeping: notice a reboot in the telemetry kept since the last tick, feed the hover estimator,
        repeat unanswered interval and parameter requests."""
        self.update()
        self._check_appeared(now)
        if self.state.position_t > self._sampled_t:
            self._sampled_t = self.state.position_t
            self._hover_sample(self._sampled_t)
        self._watch_streams(now)
        self._track_clock(now)
        self.intervals.tick(now)
        self.vehicle_params.tick(now)

    def update(self) -> None:
        """The explicit update step (see the module docstring): the state's slots decoded, the newest
        position taken as a clock sample."""
        self.state.update()
        self._observe_newest_position()

    def clock_status(self) -> str:
        """For the status line: how the telemetry's age is known (TIMESYNC answered, with the best round
        trip, or the vehicle's time stamps only)."""
        age = self.model.age
        if age.measured and age.best_rtt_s is not None:
            return f"vehicle clock by TIMESYNC, rtt {age.best_rtt_s * 1000:.1f} ms"
        return "vehicle clock by time stamps only"

    def hover_status(self) -> str:
        """For the status line: whose thrust the hover estimate pairs ("reported": the vehicle's
        ATTITUDE_TARGET; "sent": the gateway's; none yet), and the thrust reports refused so far."""
        text = f"hover from {self._hover_source or 'nothing yet'}"
        return text + (f", {self.reports_refused} thrust reports refused" if self.reports_refused else "")

    def _track_clock(self, now: float) -> None:
        """Feed the newest position's (stamp, arrival) to `telemetry_age`; a TIMESYNC request every
        TIMESYNC_PERIOD_S once the vehicle is known."""
        self._observe_newest_position()
        if self.state.sysid is not None and now - self._timesync_t >= TIMESYNC_PERIOD_S:
            self._timesync_t = now
            self.component.send_vehicle(self.component.frame(messages.TIMESYNC, self.timesync.request(now)))

    def _observe_newest_position(self) -> None:
        """The newest position's (own time stamp, arrival) to `telemetry_age`, once."""
        if self.state.position_t > self._aged_t:
            self._aged_t = self.state.position_t
            self.model.age.observe_sample(self.state.position_boot_s, self._aged_t)

    def _on_timesync(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        if (header.sysid, header.compid) == (self.state.sysid, self.state.compid):
            self.timesync.answer(frames.full_payload(frame, header), self.clock())

    def _apply_semantics(self) -> None:
        if self.model.semantics != self.semantics:
            self.model.semantics = self.semantics
            self.held.neutralize(self.clock())     # the held value's meaning changed: neutral until the next frame
            self.on_context()
        self._say_semantics()

    def _say_semantics(self) -> None:
        """Say the vehicle's reading of the thrust field once (INFO): when first known and not the config's,
        and whenever it changes from the one said (a GCS set GUID_OPTIONS). The gateway follows the vehicle,
        so this is a fact, not an alarm; a vehicle's reappearance with the same reading is not news."""
        known = self.vehicle_semantics
        if known in (None, "both") or known == self._said_semantics:
            return                                 # "both": not known yet, every reading judged
        if self._said_semantics is None and known == self.config().gateway.thrust_semantics:
            return                                 # as configured: nothing to say
        self._said_semantics = known              # (the text fills the 50 characters: no room for the config's)
        self.component.statustext(f"thrust_semantics {known} per vehicle", SEVERITY_INFO)

    def _apply_hover(self) -> None:
        """The hover thrust in force; with `safety.adaptive` and a converged online estimate, the estimate and
        the adapted safety configuration (`SafetyConfig.adapted`) for the thrust the filter models, while
        acceleration setpoints stay judged with the configuration as it is (`AltitudeFilter.reconfigure`:
        the vehicle flies them on its own hover thrust, its updraft not absorbed), else the configuration
        as it is."""
        safety = self.config().safety
        value = self.hover.value
        est = self.hover.estimator
        if safety.adaptive and est.converged and est.estimate is not None:
            value, safety = est.estimate, safety.adapted()
        if safety != self.filter.config:
            self.filter.reconfigure(safety, accel_config=self.config().safety)   # accelerations: as declared
        if value != self.model.hover_thrust or value != self.filter.hover_thrust:
            self.filter.hover_thrust = value
            self.model.hover_thrust = value
        self.on_context()

    def _say_all(self, texts: list[str], severity: int) -> None:
        for text in texts:
            self.component.statustext(text, severity)

    # ------------------------------------------------------------------ observers

    def request_after(self, rates_hz: Mapping[int, float]) -> None:
        """Ask the vehicle for `rates_hz` (msgid -> Hz) again once the frame being judged has gone on to it
        (a GCS's REQUEST_DATA_STREAM resets them on ArduPilot: `gateway.guards.intervals`); nothing before
        the vehicle is known (its appearance requests every rate)."""
        def send() -> None:
            if self.state.sysid is not None:
                self.intervals.request(rates_hz)
                self.intervals.tick(self.clock())
        self._router.call_soon(send)

    def _on_telemetry(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        now = self.clock()
        self.state.observe(header.msgid, header.sysid, header.compid, frames.full_payload(frame, header), now)
        self._check_appeared(now)
        if (header.sysid, header.compid) == (self.state.sysid, self.state.compid):
            self.streams.arrived(header.msgid, now)

    def _watch_streams(self, now: float) -> None:
        """Count the slot frames that arrived since the last tick; once the rate requests are done, request
        the streams that slowed again (gateway.vehicle.streams), with a notice."""
        for msgid, slot in self.state.latest.items():
            if slot.count != self._slot_counts[msgid]:
                self.streams.arrived(msgid, slot.t, slot.count - self._slot_counts[msgid])
                self._slot_counts[msgid] = slot.count
        if not self.intervals.done:
            return
        slow = self.streams.slow(now)
        due = self.streams.due(now)
        if not due:
            return
        self.intervals.start(self.state.sysid or 1, self.state.compid or 1, due)
        self.intervals.tick(now)
        waiting = self.streams.waiting
        slowed = ", ".join(f"{_MESSAGE_NAMES[m]} {slow[m]:.1f} Hz" for m in due if m not in waiting)
        if slowed:                                 # it flowed, then slowed: a fault
            self.component.statustext(f"slow telemetry ({slowed}): requested again", SEVERITY_NOTICE, "streams",
                                      now)
        for m in sorted(due.keys() & waiting - self._said_waiting):
            self._said_waiting.add(m)              # none yet since the request: the vehicle's state, said once
            self.component.statustext(f"no {_MESSAGE_NAMES[m]} yet (asked {due[m]:g} Hz)", SEVERITY_INFO)

    def _check_appeared(self, now: float) -> None:
        """If the vehicle (re)appeared since the last check (first sight, a new system, a reboot):
        request its telemetry rates and read its parameters."""
        if self.state.appearances == self._appearances:
            return
        self._appearances = self.state.appearances
        self.component.sysid = self.state.sysid
        rates = {MESSAGE_IDS[name]: hz for name, hz in self.config().gateway.message_rates_hz.items()}
        target = (self.state.sysid or 1, self.state.compid or 1)
        self.intervals.start(*target, rates)
        self.intervals.tick(now)
        self.streams.start({m: hz for m, hz in rates.items() if m in self.state.latest or m in OBSERVED_MSGIDS}, now)
        self._said_waiting = set()
        hb = self.state.heartbeat
        autopilot = hb.autopilot if hb else None
        self.model.appeared(autopilot)
        self.vehicle_params.start(*target, vehicle_param_names(autopilot, self.needed_params))
        self.vehicle_params.tick(now)
        # PX4 reads thrust; ArduPilot per GUID_OPTIONS bit 3, judged under both readings until its PARAM_VALUE
        self.vehicle_semantics = ("thrust" if autopilot == messages.MAV_AUTOPILOT_PX4
                                  else "both" if autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA else None)
        self._apply_semantics()
        self._say_all(self.hover.start_notice(), SEVERITY_NOTICE)

    def _on_attitude_target(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        """The vehicle's ATTITUDE_TARGET: its thrust, by its own time stamp, for the hover estimate (module
        docstring). A value not finite or outside 0..1, or a stamp going back, is refused (counted) and breaks
        the history; a repeated stamp adds nothing (its freshness is judged at the sample)."""
        if (header.sysid, header.compid) != (self.state.sysid, self.state.compid):
            return
        payload = frames.full_payload(frame, header)
        stamp = _AT_STAMP.unpack_from(payload, 0)[0] / 1000.0
        thrust = _AT_THRUST.unpack_from(payload, _AT_THRUST_OFFSET)[0]
        last = self._report_last
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0) or (last is not None and stamp < last[0]):
            self.reports_refused += 1
            if self.reports_refused == 1:          # then counted on the status line (`hover_status`)
                log.warning("vehicle ATTITUDE_TARGET refused for the hover estimate: thrust %r, stamp %.3f s",
                            thrust, stamp)
            self._report_broken = True
            self._reports.clear()
            self._report_last = None
            return
        if last is not None and stamp == last[0]:
            return
        self._report_last = (stamp, thrust)
        self._reports.append((stamp, thrust))
        if len(self._reports) > 256:               # nobody samples (no position): keep the newest only
            del self._reports[:-64]

    def _hover_sample(self, now: float) -> None:
        """Feed the hover estimator with the state just received: the vehicle's reported thrust when it is
        fresh (`_reported_sample`), else the thrust it was last sent (`_sent_sample`)."""
        if self.config().safety.latency_prediction and self._reported_sample(now):
            return
        self._reports.clear()
        if self.model.semantics == "thrust":
            self._source("sent")
            self._sent_sample(now)

    def _source(self, source: str) -> None:
        """Pair with `source`'s thrust from now on: a change restarts the estimator's window (another clock)."""
        if source != self._hover_source:
            self._hover_source = source
            self.hover.estimator.restart()
            self._hover_fed_t = -math.inf

    def _reported_sample(self, now: float) -> bool:
        """The newest position paired with the thrust the vehicle reports (module docstring), by the vehicle's
        clock; False (nothing fed) while no report is fresh against the position's stamp."""
        last = self._report_last
        stamp = self.state.position_boot_s
        if last is None or not math.isfinite(stamp) or not stamp - REPORT_STALE_S <= last[0] <= stamp + REPORT_STALE_S:
            return False
        vs = self.state.last_vertical_state(now)
        if vs is None:
            return True
        self._source("reported")
        estimator = self.hover.estimator
        if self._report_broken:
            self._report_broken = False
            estimator.restart()
        lo, hi = REPORT_USABLE
        thrust: float | None = last[1]
        for t_rep, value in self._reports:
            if not lo <= value <= hi:
                thrust = None                      # saturated or idle in this stretch: the window restarts
            estimator.sent(t_rep, value)
        self._reports.clear()
        if thrust is not None and not lo <= thrust <= hi:
            thrust = None
        if thrust is None:
            estimator.restart()
        airborne = vs.airborne and -vs.z_m > ESTIMATE_MIN_HEIGHT_M
        delay = (0.0, self.config().safety.actuator_lag_s + REPORT_HOLD_S)
        self._estimate(stamp, vs.vz_mps, vs.roll_rad, vs.pitch_rad, thrust, airborne, delay, last[0])
        return True

    def _estimate(self, t: float, vz: float, roll: float, pitch: float, thrust: float | None, airborne: bool,
                  delay: tuple[float, float] | None, thrust_t: float) -> None:
        """One sample to the estimator; every accepted window puts the new estimate in force; it is said
        (STATUSTEXT) only when it moved by more than hover.ANNOUNCE_REL."""
        windows = self.hover.estimator.windows
        texts = self.hover.on_sample(t, vz, roll, pitch, thrust, airborne, delay, thrust_t)
        self._say_all(texts, SEVERITY_INFO)
        if texts or self.hover.estimator.windows != windows:   # every accepted window, said or not
            self._apply_hover()

    def _sent_sample(self, now: float) -> None:
        """Feed the hover estimator with the state just received and the thrust the vehicle was last sent
        (None unless it is fresh, the vehicle obeys external setpoints and the setpoint it executes is that
        thrust, held since the previous sample: with another client's position targets held last or in
        between, the vehicle's own control sets its thrust and the last thrust sent says nothing of it;
        nothing is held in monitor-only mode)."""
        vs = self.state.last_vertical_state(now)
        if vs is None:
            return
        thrust = self.thrust_report.sent_thrust
        if (not self.state.external_control or self.held.kind not in ("", ThrustGuard.name)
                or self.held.kind_changed_t > self._hover_sampled_t
                or now - self.thrust_report.sent_thrust_t > self.config().gateway.command_timeout):
            thrust = None
        self._hover_sampled_t = now
        if thrust is not None:                     # every thrust sent since the last sample (aligned pairing)
            history = self.thrust_report.sent_history     # in time order: walk back to the last one fed only
            fed_t = self._hover_fed_t
            n = 0
            for t_sent, _value in reversed(history):
                if t_sent <= fed_t:
                    break
                n += 1
            if n:
                sent = self.hover.estimator.sent
                for t_sent, value in itertools.islice(history, len(history) - n, None):
                    sent(t_sent, value)
            self._hover_fed_t = self.thrust_report.sent_thrust_t
        airborne = vs.airborne and -vs.z_m > ESTIMATE_MIN_HEIGHT_M
        self._estimate(now, vs.vz_mps, vs.roll_rad, vs.pitch_rad, thrust, airborne, self._path_delay(now),
                       self.thrust_report.sent_thrust_t)

    def _path_delay(self, arrival: float) -> tuple[float, float] | None:
        """Bounds (s) on the time from a thrust's sending to its effect on the position that arrived at
        `arrival`: the position's age (its own time stamp against the vehicle clock's offset bracket,
        `VehicleModel.age`) plus 0 .. the command path's latency bound (the configured `command_latency_s`
        or the measured one plus `actuator_lag_s`, whichever is larger, as the thrust guard's prediction
        takes it); None while the offset is not bracketed from both sides (no TIMESYNC answer yet) or without
        `safety.latency_prediction` (the paper's profile: the estimator pairs as it always did)."""
        c = self.config().safety
        lo, hi = self.model.age.offset_bounds()
        stamp = self.state.position_boot_s
        if not c.latency_prediction or lo is None or hi is None or not math.isfinite(stamp):
            return None
        latency = max(c.command_latency_s, self.model.command_latency_s() + c.actuator_lag_s)
        return max(0.0, arrival - stamp - hi), max(0.0, arrival - stamp - lo) + latency

    def _on_param_value(self, link: Link, header: frames.FrameHeader, frame: bytes) -> None:
        if (header.sysid, header.compid) != (self.state.sysid, self.state.compid):
            return
        name, raw, ptype = decode_param_value(frames.full_payload(frame, header))
        value = decode_set_value(raw, ptype)
        self.vehicle_params.on_value(name, value)
        self.model.on_param_value(name, value)
        if name in CLIMB_PARAMS:
            self._vehicle_speeds[name] = value
            self.model.climb_map = self.climb_map(self.config())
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
