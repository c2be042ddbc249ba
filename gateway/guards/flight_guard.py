"""The flight guard: the vehicle flying itself toward the boundary is stopped by the gateway.

The filter judges what the gateway sends (thrust, climb rates, velocities, accelerations). Where the vehicle
flies its own position control toward a target the gateway only clamped (a mission in AUTO, a takeoff, a
reposition or an altitude change in its hold mode, a position target in OFFBOARD/GUIDED, its hold, brake,
land or return modes), no command of the gateway's acts on the vertical channel: a vehicle whose position
loop is soft, climbing fast into the clamped target (`position_margin_m` below the boundary) or pushed by an
updraft its integrator has not learned yet, passes the clamp, and the boundary. The flight guard watches for
that at the filter rate (`tick`) and, when the telemetry says the vehicle will pass the boundary, takes the
vertical channel (`safety.flight_guard`, on in the default profile, off in the paper's).

**Self-flown.** Armed and airborne, in any mode but the pilot's stick modes (PX4 MANUAL, ALTCTL, POSCTL,
ACRO, STABILIZED; ArduPilot STABILIZE, ACRO, ALT_HOLD, SPORT, POSHOLD: the manual guard judges the sticks
there) and but OFFBOARD/GUIDED while the held-setpoint service holds a setpoint the filter judges as the
vehicle flies it (thrust, climb rate, acceleration: `gateway.guards.held`). A held velocity setpoint is
watched too: its limit (the braking speed toward the clamp) assumes the vehicle decelerates at
`brake_accel_mps2`, which a soft velocity loop does not do in an updraft. So is a thrust field ArduPilot
reads as a climb-rate demand (`_climb_rate_held`): its barrier assumes the vehicle follows the demand.

**Predicted.** From the vehicle's height h and climb rate v (up), the telemetry's age predicted forward
over the horizon H = position age (`VehicleModel.position_age`) + the command path (the larger of
`command_latency_s` and the measured one-way latency + `actuator_lag_s`) + one filter period, assuming an
upward acceleration of `flight_guard_accel_mps2` meanwhile: h_H = h + v H + a H^2 / 2, v_H = v + a H; where
the vehicle's own planning bound is larger (`vehicle_params.own_accel_up_mps2`: PX4 MPC_ACC_UP_MAX, ArduPilot
WPNAV_ACCEL_Z, read at connect), its plan may speed it up at that bound too, but
no higher than the position clamp and no faster than its braking curve into it (every target it flies to
was clamped there). The vehicle's own control is assumed to stop a climb no faster than
`flight_guard_decel_mps2`: it engages when h_H + v_H^2 / (2 decel) + `height_error_m` passes the boundary
(ceiling - margin). One function (`predict`) holds it.

**Quiet while nothing can fire.** The prediction is one function (`prediction`), nondecreasing in h, v and
(climbing) the horizon; while the guard is not engaged and nothing is held, `quiet_box` gives a box of
positions (height, climb rate, lag of the arrival behind the vehicle's time stamp) around the newest one none
of which can pass the boundary while it is fresh, and gateway.app parks the filter timer until a position
outside it arrives (the router's latest-frame slot trips: `LatestFrame.trip`) or what the box was computed
from changes (configuration, TIMESYNC answers, home, the vehicle): the ticks skipped are ones where the look
would not have fired, so the decisions are those of the look at every tick.

**Taking the vertical channel.** A velocity setpoint (SET_POSITION_TARGET_LOCAL_NED, LOCAL_NED, velocity
only, yaw kept) in the gateway's own name, judged by the position guard (`PositionGuard`: its climb limit
toward the clamp), sent every filter period and held by the held-setpoint service. Its vertical part asks
for the first-order barrier `velocity_gamma` (settle - h) toward the settling height (SETTLE_BELOW_BOUNDARY_M
below the boundary, or the clamp if that is deeper: a climb below it, a descent above it) and, while the
vehicle is predicted still climbing (v_H > 0), at most the deceleration that stops the climb before the
boundary from the vehicle's velocity loop, modelled as a gain `flight_guard_velocity_gain` (1/s) on the
velocity error: vz_up = v_H - a_req / gain with a_req = v_H^2 / (2 (boundary - h_H)); at most
MAX_DESCENT_MPS down. The position guard limits a climb as well (toward the clamp: the first-order barrier
and the braking speed), so the vehicle goes on to the settling height under its velocity control instead
of stopping where it was caught (the command does not follow a vehicle that overshot into a descent: its
velocity is not asked for again once it no longer climbs). The settling height is below a clamp nearer
the boundary (the default profile's 0.25 m) on purpose: a client that climbs again at once after the
release (a vehicle that does not follow its climb-rate demand, campaign scenario 777002707) is caught again
with room to stop. Outside OFFBOARD/GUIDED the vehicle is asked for that mode (MAV_CMD_DO_SET_MODE: PX4
OFFBOARD, ArduPilot GUIDED) every MODE_REQUEST_INTERVAL_S (50 ms: a lost request leaves the vehicle
flying itself until the next) while the stream flows, as real autopilots need
it: PX4's mavlink_receiver publishes offboard_control_mode for every SET_POSITION_TARGET_LOCAL_NED in any
mode (the trajectory setpoint only in OFFBOARD), and commander enters OFFBOARD only with that signal alive;
ArduCopter's ModeGuided::init starts velocity control at zero velocity and its handler flies the velocity
target.
While engaged, client setpoints (thrust, position, velocity targets: the setpoint guards' frames) are
dropped with a STATUSTEXT, and the fallback's hold request waits: the flight guard owns the channel.

**Released** once the vehicle has been at most RELEASE_ABOVE_SETTLE_M above the settling height and climbing
at most RELEASE_CLIMB_MPS for RELEASE_S: client setpoints pass again; the guard's setpoint stays held, becomes zero
velocity when nothing replaces it within `command_timeout` and the vehicle is asked for its hold mode (the
held-setpoint service), where the flight guard watches again. Leaving OFFBOARD/GUIDED (a GCS's mode change)
also ends it. Every takeover is a STATUSTEXT, a counted guard event in the event log and on the status
line. Monitor-only: the takeover is only reported.
"""

from __future__ import annotations

import math
from typing import Callable

from gateway.guards.base import Inbound
from gateway.guards.events import GuardEvent
from gateway.guards.held import HeldSetpoint
from gateway.guards.readings import ARDUPILOT_STICK_MODES, PX4_STICK_MODES
from gateway.guards.vehicle_params import own_accel_up_mps2
from gateway.guards.position import (MASK_ACCEL, MASK_OFFSET, MASK_POSITION, MASK_VZ, MASK_YAW, MASK_YAW_RATE,
                                     PositionGuard)
from gateway.mavlink import frames, messages
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.model import VehicleModel
from gateway.vehicle.state import ARDUPILOT_COPTER_GUIDED, PX4_MAIN_MODE_OFFBOARD, VehicleState

MSG_SPT_LOCAL = messages.SET_POSITION_TARGET_LOCAL_NED
DO_SET_MODE = messages.COMMAND_NUMBERS["DO_SET_MODE"]
VELOCITY_ONLY_MASK = MASK_POSITION | MASK_ACCEL | MASK_YAW | MASK_YAW_RATE
OWN_COMPID = messages.MAV_COMP_ID_ONBOARD_COMPUTER
#: the mode request is repeated this often while the vehicle is not in OFFBOARD/GUIDED: one COMMAND_LONG a
#: lossy link may lose, and until the next the vehicle flies itself on (campaign scenario 779011106: one lost
#: request, repeated 0.2 s later, let a keep-last vehicle's mission pass the boundary by 0.8 cm; held in the
#: prediction's horizon instead, the 50 ms cost 9.5 cm of the mission family's price)
MODE_REQUEST_INTERVAL_S = 0.05
MAX_DESCENT_MPS = 3.0
RELEASE_S = 1.0
RELEASE_ABOVE_SETTLE_M = 0.1
#: the guard flies the vehicle to at least this far below the boundary (or the clamp, if deeper) before it
#: gives the channel back: room to catch a client that climbs again at once
SETTLE_BELOW_BOUNDARY_M = 0.5
RELEASE_CLIMB_MPS = 0.2
PX4_OFFBOARD, ARDUPILOT_GUIDED = PX4_MAIN_MODE_OFFBOARD, ARDUPILOT_COPTER_GUIDED
PX4_MODE_NAMES = {(6, 0): "OFFBOARD", (4, 2): "TAKEOFF", (4, 3): "HOLD", (4, 4): "MISSION", (4, 5): "RTL",
                  (4, 6): "LAND"}
ARDUPILOT_MODE_NAMES = {3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 17: "BRAKE", 21: "SMART_RTL"}
_LOCAL = messages.layout(MSG_SPT_LOCAL)
_MASK = messages.field_struct(MSG_SPT_LOCAL, "type_mask")


#: the quiet box's margins around the newest position (`FlightGuard.quiet_box`), at the first of the scales
#: whose box is quiet (a wide box is left less often; a narrow one still spares the look while far below)
BOX_HEIGHT_M, BOX_CLIMB_MPS, BOX_LAG_S = 2.0, 2.0, 0.2
BOX_SCALES = (1.0, 0.5, 0.25, 0.1, 0.03)
BOX_ROUNDING_M = 1e-6        # below the boundary by this much at least: the box's bound is not rounded past it


def prediction(cfg: object, h: float, v: float, horizon: float, own_accel_mps2: float = 0.0,
               braked: bool = True) -> tuple[float, float, float]:
    """The look's prediction (module docstring, "Predicted"): from height `h` (m above home) and climb rate
    `v` (m/s, up) over `horizon` s, (h_H, v_H, stop height), with the vehicle's own planning bound
    `own_accel_mps2` (m/s^2; none where it is not above flight_guard_accel_mps2): its plan takes it no higher
    than the position clamp and, `braked`, no faster than its braking curve into it. The one formula of the
    look (`FlightGuard.predict`) and of its quiet box (`FlightGuard.quiet_box`), which calls it with
    `braked` False: without the braking cap the stop height is an upper bound of the look's that is
    nondecreasing in h, in v, in own_accel_mps2 and, for v >= 0, in the horizon (for flight_guard_accel_mps2
    >= 0 and flight_guard_decel_mps2 > 0; with the cap it is not: a lower height leaves more room to speed
    up; tests/test_flight_guard_watch.py checks both)."""
    a = cfg.flight_guard_accel_mps2                                     # type: ignore[attr-defined]
    v_h = v + a * horizon
    h_h = h + v * horizon + 0.5 * a * horizon * horizon
    if own_accel_mps2 > a:
        clamp = -cfg.z_boundary_ned - cfg.position_margin_m               # type: ignore[attr-defined]
        h_own = min(h + v * horizon + 0.5 * own_accel_mps2 * horizon * horizon, max(clamp, h))
        v_own = v + own_accel_mps2 * horizon
        if braked:
            v_own = min(v_own, math.sqrt(2.0 * own_accel_mps2 * max(clamp - h_own, 0.0)))
        h_h, v_h = max(h_h, h_own), max(v_h, v_own)
    stop = h_h + max(v_h, 0.0) ** 2 / (2.0 * cfg.flight_guard_decel_mps2) + cfg.height_error_m  # type: ignore[attr-defined]
    return h_h, v_h, stop


class FlightGuard:
    """The flight guard (module docstring). send_own(msgid, payload): to the vehicle as the gateway's
    component; command_long(sysid, compid, command, params): likewise; report(event): the guards' reporter;
    monitor_only(): read live."""

    def __init__(self, filter_: AltitudeFilter, state: VehicleState, model: VehicleModel, position: PositionGuard,
                 held: HeldSetpoint, send_own: Callable[[int, bytes], None],
                 command_long: Callable[[int, int, int, tuple[float, ...]], None],
                 report: Callable[[GuardEvent], None], monitor_only: Callable[[], bool],
                 filter_period_s: Callable[[], float]) -> None:
        self.filter = filter_
        self.state = state
        self.model = model
        self.position = position
        self.held = held
        self.send_own = send_own
        self.command_long = command_long
        self.report = report
        self.monitor_only = monitor_only
        self.filter_period_s = filter_period_s
        self.engaged = False
        self.takeovers = 0
        self.frames_sent = 0
        self._was_external = False
        self._mode_request_t = -math.inf
        self._settled_since = math.inf
        self._reported_t = -math.inf

    # ------------------------------------------------------------------ what the runner asks

    def owns_channel(self) -> str:
        """Why client setpoints are dropped now ('' when they are not)."""
        return "flight guard holds the channel" if self.engaged else ""

    def status(self) -> str:
        return f"flight guard {'ENGAGED ' if self.engaged else ''}takeovers {self.takeovers}"

    # ------------------------------------------------------------------ the tick

    def tick(self, now: float) -> None:
        """Watch and, when needed, take or keep the vertical channel (call at the filter rate)."""
        cfg = self.filter.config
        hb = self.state.heartbeat
        if not (cfg.enabled and cfg.flight_guard) or hb is None or not hb.armed:
            self._disengage()
            return
        vs = self.state.vertical_state(now)
        if vs is None or not vs.airborne:
            if self.engaged:
                self._send(now, 0.0)              # no fresh state: the position guard lets no climb through
            return
        external = self.state.external_control
        if self.engaged and self._was_external and not external:
            self._disengage()                     # a GCS changed the mode: watched again from here
        mode = ""
        if not self.engaged:
            mode = self._self_flown(hb)
            if not mode:                          # the filter or the pilot has the channel (the usual tick):
                return                            # nothing to watch, so no prediction made
        h, v = -vs.z_m, -vs.vz_mps
        boundary = -cfg.z_boundary_ned
        h_h, v_h, stop = self.predict(now, h, v)
        if not self.engaged:
            if stop <= boundary:
                return
            if self.monitor_only():                   # reported (once per RELEASE_S), nothing sent
                if now - self._reported_t >= RELEASE_S:
                    self._reported_t = now
                    self._engage(now, mode, h, v, stop, boundary)
                    self.engaged = False
                return
            self._engage(now, mode, h, v, stop, boundary)
        settle = boundary - max(cfg.position_margin_m, SETTLE_BELOW_BOUNDARY_M)
        if h <= settle + RELEASE_ABOVE_SETTLE_M and v <= RELEASE_CLIMB_MPS and stop <= boundary:
            self._settled_since = min(self._settled_since, now)
            if now - self._settled_since >= RELEASE_S:
                self._release(now, h)
                return
        else:
            self._settled_since = math.inf
        toward = cfg.velocity_gamma * (settle - h)      # the first-order barrier toward the settling height
        if v_h > 0.0:                                   # still climbing when the command acts: stop it
            room = max(boundary - h_h - cfg.height_error_m, 0.05)
            toward = min(toward, v_h - v_h * v_h / (2.0 * room) / cfg.flight_guard_velocity_gain)
        climb = max(-MAX_DESCENT_MPS, toward)
        self._send(now, climb)
        self._was_external = self._was_external or external
        if not external and now - self._mode_request_t >= MODE_REQUEST_INTERVAL_S:
            self._mode_request_t = now
            self.command_long(self.state.sysid or 1, self.state.compid or 1, DO_SET_MODE, self._mode_params(hb))

    # ------------------------------------------------------------------ the prediction

    def predict(self, now: float, h: float, v: float) -> tuple[float, float, float]:
        """(h_H, v_H, stop): the height and climb rate (m, m/s up) predicted when a command sent now acts,
        and the height the vehicle stops at once it does (module docstring, **Predicted**; `prediction`),
        from height h and climb rate v (m, m/s up).

        Over the horizon the vehicle may accelerate up by `flight_guard_accel_mps2` (a vehicle off its plan:
        a soft loop, an updraft); and by its own planning bound where that is larger (`own_accel_mps2`:
        PX4's MPC_ACC_UP_MAX, default 4 m/s^2), but that plan flies to a target at most at the position
        clamp (the gateway clamped every target) and brakes into it at the same bound, so the planned part
        takes the vehicle no higher than the clamp and no faster than sqrt(2 a (clamp - h_H)) there."""
        return prediction(self.filter.config, h, v, self._horizon(now), self.own_accel_mps2())

    def own_accel_mps2(self) -> float:
        """The vehicle's own planning bound in force (`vehicle_params.own_accel_up_mps2`, m/s^2)."""
        return own_accel_up_mps2(self.filter.config, self.model)

    # ------------------------------------------------------------------ pieces

    def _horizon(self, now: float) -> float:
        return self._horizon_of(self.model.position_age(self.state, now))

    def _horizon_of(self, age: float | None) -> float:
        """The horizon (s) of a position `age` s old (None: not known, taken as `state_timeout`)."""
        cfg = self.filter.config
        if age is None:
            age = self.state.state_timeout
        latency = max(cfg.command_latency_s, self.model.command_latency_s() + cfg.actuator_lag_s)
        return age + latency + self.filter_period_s()

    # ------------------------------------------------------------------ the quiet box (gateway.app's watch)

    def quiet_box(self) -> tuple[float, float, float, float] | None:
        """While the guard is not engaged: a box of LOCAL_POSITION_NED values (`LatestFrame.trip`: z_min,
        vz_min, lag_min, lag_max, with lag its arrival less its time_boot_ms, s) that holds the newest
        position (as of the last `VehicleState.update`), such that no position in it can make the look fire,
        at any time while it is fresh, whatever the held setpoint or the time: the look's stop height's upper
        bound (`prediction`, not braked) at the box's highest, fastest-climbing, oldest corner and the longest
        horizon a fresh position in it can have is below the boundary. It holds for the configuration, the
        clock evidence (`VehicleModel.age`), the home position and the vehicle's own planning bound
        (`own_accel_mps2`: its parameters) as they are now; the caller plans again when one of
        them changes. lag_min is the smallest lag seen (`TelemetryAge`'s upper offset bound): a faster
        frame is new clock evidence, which would make the age of later ones larger. None: no such box
        (engaged, no position, the newest not taken as clock evidence yet, near the boundary): the look is
        needed at every filter period."""
        cfg = self.filter.config
        state = self.state
        pos = state.position
        stamp, arrival = state.position_boot_s, state.position_t
        if self.engaged or pos is None or not (math.isfinite(stamp) and math.isfinite(arrival)):
            return None
        if not (cfg.flight_guard_accel_mps2 >= 0.0 and cfg.flight_guard_decel_mps2 > 0.0):
            return None                             # outside what `prediction` is monotone for
        upper = self.model.age.offset_bounds()[1]
        lag0 = arrival - stamp
        if (upper is None or not lag0 >= upper           # the newest position is not clock evidence yet
                or not (math.isfinite(pos.z) and math.isfinite(pos.vz))):
            return None
        home = state.home_z or 0.0
        h0, v0 = -(pos.z - home), max(-pos.vz, 0.0)
        boundary = -cfg.z_boundary_ned - BOX_ROUNDING_M
        st = state.state_timeout
        own = self.own_accel_mps2()
        for scale in BOX_SCALES:
            h_max, v_max, lag_max = h0 + BOX_HEIGHT_M * scale, v0 + BOX_CLIMB_MPS * scale, lag0 + BOX_LAG_S * scale
            # a fresh position of lag <= lag_max is at most lag_max + state_timeout s old on the vehicle's clock
            horizon = self._horizon_of(self.model.age.age_bound_s(0.0, lag_max + st, st))
            if prediction(cfg, h_max, v_max, horizon, own, braked=False)[2] <= boundary:
                return (home - h_max, -v_max, upper, lag_max)
        return None

    def _self_flown(self, hb: object) -> str:
        """The mode's name when the vehicle flies itself there ('' when the gateway's filter or the pilot
        has the vertical channel)."""
        mode = hb.custom_mode                                                  # type: ignore[attr-defined]
        if self.model.is_ardupilot:
            if mode in ARDUPILOT_STICK_MODES or (mode == ARDUPILOT_GUIDED and self._judged_held()
                                                 and not self._climb_rate_held()):
                return ""
            return ARDUPILOT_MODE_NAMES.get(mode, f"mode {mode}")
        main, sub = (mode >> 16) & 0xFF, (mode >> 24) & 0xFF
        if main in PX4_STICK_MODES or (main == PX4_OFFBOARD and self._judged_held()):
            return ""
        return PX4_MODE_NAMES.get((main, sub), f"mode {main}.{sub}")

    def _judged_held(self) -> bool:
        """The held setpoint is one the filter judges as the vehicle flies it (thrust, climb rate,
        acceleration); a velocity setpoint is flown by the vehicle's own velocity loop, so the guard watches
        it as well (the velocity limit assumes a braking the loop may not give)."""
        frame = self.held.latched(self.position)
        if frame is None:
            return bool(self.held.kind)
        mask = _MASK.unpack_from(frame.payload, MASK_OFFSET)[0]
        return bool(mask & MASK_VZ)

    def _climb_rate_held(self) -> bool:
        """A thrust field held in GUIDED that the vehicle reads as a climb-rate demand (issue 16): watched as
        well, since its limit (`ClimbRateMap`) assumes the vehicle follows the demand within WPNAV_ACCEL_Z,
        which one whose vertical integrator was thrown off does not (it climbed at 0.98 m/s while its demand
        fell to -0.29 m/s); one that follows it is not predicted past the boundary."""
        return self.model.semantics == "climb_rate" and self.held.kind == "attitude"

    def _mode_params(self, hb: object) -> tuple[float, ...]:
        if self.model.is_ardupilot:
            return (1.0, float(ARDUPILOT_GUIDED), 0.0)
        return (1.0, float(PX4_OFFBOARD), 0.0)

    def _frame(self, now: float, climb_mps: float) -> Inbound:
        payload = _LOCAL.pack(0, 0.0, 0.0, 0.0, 0.0, 0.0, -climb_mps, 0.0, 0.0, 0.0, 0.0, 0.0,
                              VELOCITY_ONLY_MASK, self.state.sysid or 1, self.state.compid or 1,
                              messages.dialect.MAV_FRAME_LOCAL_NED)
        header = frames.FrameHeader(2, len(payload), 0, 0, self.state.sysid or 1, OWN_COMPID, MSG_SPT_LOCAL, False)
        return Inbound(header, payload, now)

    def _send(self, now: float, climb_mps: float) -> None:
        """Judge the velocity setpoint by the position guard, send it, hold it."""
        frame = self._frame(now, climb_mps)
        verdict = self.position.judge(frame)
        if not verdict.forwards:
            return
        self.send_own(MSG_SPT_LOCAL, verdict.sent_payload(frame.payload))
        self.frames_sent += 1
        self.held.hold(self.position, verdict, now)

    def _engage(self, now: float, mode: str, h: float, v: float, stop: float, boundary: float) -> None:
        self.engaged = True
        self.takeovers += 1
        self._was_external = False
        self._mode_request_t = -math.inf
        self._settled_since = math.inf
        self.report(GuardEvent(now, "flight guard", "vz", "takeover", -v, math.nan,
                               f"{mode} at {h:.2f} m, {v:.2f} m/s up: stops at {stop:.2f} > {boundary:.2f} m",
                               f"flight guard took over ({mode} {h:.1f} m)"))

    def _release(self, now: float, h: float) -> None:
        self.engaged = False
        self._settled_since = math.inf
        self.report(GuardEvent(now, "flight guard", "vz", "release", math.nan, math.nan, "",
                               f"flight guard released at {h:.1f} m"))

    def _disengage(self) -> None:
        self.engaged = False
        self._settled_since = math.inf

