"""Setpoint recognition and rewriting: SET_ATTITUDE_TARGET (82) thrust through the altitude filter.

Wire layout of the payload (MAVLink 2, fields ordered by size; the dialect's layout,
`gateway.mavlink.messages.layout`, covers the first 39 bytes: pymavlink 2.4.50 does not know the extension,
whose float[3] is read at the end of the dialect's layout):

    time_boot_ms u32 @0 | q float[4] @4 (w, x, y, z) | body_roll_rate @20 | body_pitch_rate @24 |
    body_yaw_rate @28 | thrust float @32 | target_system u8 @36 | target_component u8 @37 |
    type_mask u8 @38 | thrust_body float[3] @39..51 (extension, body NED, normalised -1..1)

type_mask bits: 1/2/4 body rates ignored, 32 thrust_body used instead of thrust, 64 thrust ignored,
128 attitude ignored. With bit 32 the vertical content is `thrust_body[2]`, body NED, so the upward
normalised thrust is `-thrust_body[2]` (PX4 itself writes `thrust_body[2] = -thrust` for multicopters).

Rewriting changes one float in place in the zero-extended payload and keeps every other byte, including
extension bytes the gateway does not know; `gateway.mavlink.frames.repack` recomputes the CRC and re-truncates
trailing zeros. A command that cannot be judged (NaN/inf, thrust outside 0..1, a non-unit quaternion
while the attitude is used) is never forwarded as is: it is replaced by the fallback setpoint.

Frames that leave the vertical part unspecified (gateway.vehicle.vertical_channel: thrust ignored, bit 64,
with or without bit 32; attitude and roll/pitch rates both ignored): some autopilot keeps executing the
thrust it latched before (PX4 up to 1.9, ArduPilot, which drops the frame, keep-last firmware), another
reads zero thrust (PX4 1.12+) or thrust_body (PX4 with bit 32). Such a frame is rewritten to carry the
judged vertical command: the latched nominal (the held attitude setpoint's, else the neutral value) and
every thrust field some reading may take, filtered; bit 64 cleared, a missing attitude filled in (the
last valid one, else level at the current heading). Both thrust fields are written with the same value
whenever the frame is rewritten, and a frame whose thrust fields disagree is always rewritten: every
reading then gets the filtered value of the largest one (a scalar NaN or 1e38 next to a valid thrust_body
makes the frame invalid, since the scalar is read by PX4 without bit 32, by PX4 1.9 and ArduPilot).

Thrust values are normalised 0..1 (upward); heights in the log are metres above home. Under
`thrust_semantics: climb_rate` (ArduPilot GUIDED, see gateway.vehicle.climb_rate) the same field is a climb-rate
demand (0.5 holds altitude): it is limited by the first-order barrier instead of the HOCBF, its neutral
(fallback) value is 0.5 rather than the hover thrust, and a decision's `h` is the distance to the ceiling
boundary in metres. Under `thrust_semantics: both` (an ArduPilot vehicle whose GUID_OPTIONS bit 3 is not
confirmed yet) a value is kept safe under both readings: the lower of the two filtered values when either
limits the command toward the ceiling, else the higher; the neutral value is min(T_hover, 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from gateway.guards.base import HOLD as HOLD_REQUEST, Action, Guard, HeldView, Inbound, Verdict
from gateway.guards.context import GuardContext
from gateway.mavlink import messages
from gateway.safety.altitude_filter import FilterResult, VerticalState
from gateway.safety import robust_margin
from gateway.safety.braking import DEFAULT_LATENCY_S, BrakingFallback, ClimbRateBraking, ThrustBraking
from gateway.guards.prediction import AgeUnknown, LatencyPrediction
from gateway.vehicle import vertical_channel as vc
from gateway.vehicle.climb_rate import HOLD, ClimbRateMap

MSG_SET_ATTITUDE_TARGET = messages.SET_ATTITUDE_TARGET
SOLVER_BRAKING = "braking"    # FilterResult.solver of the braking fallback while the worst-case climb is stopped
SOLVER_BRAKED = "braked"      # ... once it has stopped
_BASE = messages.layout(MSG_SET_ATTITUDE_TARGET)
_THRUST_BODY = messages.type_struct("float", 3)   # the extension thrust_body[3], newer than the dialect
_FLOAT = messages.field_struct(MSG_SET_ATTITUDE_TARGET, "thrust")
_Q = messages.field_struct(MSG_SET_ATTITUDE_TARGET, "q")
BASE_LEN = _BASE.size    # payload bytes pymavlink 2.4.50 knows (and the only ones in MAVLink 1)
FULL_LEN = BASE_LEN + _THRUST_BODY.size           # with the thrust_body extension

MASK_BODY_RATES_IGNORED = vc.AT_RATES
MASK_THRUST_BODY = vc.AT_THRUST_BODY
MASK_THRUST_IGNORED = vc.AT_THRUST_IGNORED
MASK_ATTITUDE_IGNORED = vc.AT_ATTITUDE_IGNORED

THRUST_OFFSET = messages.field_offset(MSG_SET_ATTITUDE_TARGET, "thrust")
THRUST_BODY_OFFSET = BASE_LEN
THRUST_BODY_Z_OFFSET = BASE_LEN + 2 * _FLOAT.size
Q_OFFSET = messages.field_offset(MSG_SET_ATTITUDE_TARGET, "q")
TYPE_MASK_OFFSET = messages.field_offset(MSG_SET_ATTITUDE_TARGET, "type_mask")
QUATERNION_TOLERANCE = 1e-2      # | |q| - 1 | above this is a malformed attitude
THRUST_TOLERANCE = 1e-6          # thrust may exceed 0..1 by float rounding only



@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """A decoded SET_ATTITUDE_TARGET. `payload` is the original payload zero-extended to FULL_LEN (MAVLink
    2) or BASE_LEN (MAVLink 1); bytes beyond FULL_LEN (unknown future extensions) are kept."""

    payload: bytes
    time_boot_ms: int
    q: tuple[float, float, float, float]
    body_rates: tuple[float, float, float]
    thrust_field: float
    target_system: int
    target_component: int
    type_mask: int
    thrust_body: tuple[float, float, float]

    @property
    def thrust_ignored(self) -> bool:
        return bool(self.type_mask & MASK_THRUST_IGNORED)

    @property
    def attitude_ignored(self) -> bool:
        return bool(self.type_mask & MASK_ATTITUDE_IGNORED)

    @property
    def uses_thrust_body(self) -> bool:
        return bool(self.type_mask & MASK_THRUST_BODY)

    @property
    def thrust(self) -> float:
        """Commanded upward normalised thrust: `thrust`, or `-thrust_body[2]` with type_mask bit 32."""
        return -self.thrust_body[2] if self.uses_thrust_body else self.thrust_field

    def readings(self, fields: frozenset[str]) -> list[float]:
        """The upward thrust under each field in `fields` (vertical_channel.THRUST, THRUST_BODY)."""
        out = []
        if vc.THRUST in fields:
            out.append(self.thrust_field)
        if vc.THRUST_BODY in fields:
            out.append(-self.thrust_body[2])
        return out

    def problem(self, fields: frozenset[str] | None = None) -> str:
        """Why this command cannot be judged ('' if it can): non-finite values, thrust outside 0..1 in a
        field some reading takes (`fields`; default: the one `thrust` names, none when thrust is ignored),
        a non-unit quaternion while the attitude is used."""
        if not self.attitude_ignored and not is_unit_quaternion(self.q):
            return f"quaternion {'NaN/inf' if not all(map(math.isfinite, self.q)) else 'not unit'}"
        for bit, rate in zip((1, 2, 4), self.body_rates):
            if not self.type_mask & bit and not math.isfinite(rate):
                return "body rate NaN/inf"
        if fields is None:
            fields = frozenset() if self.thrust_ignored else frozenset(
                {vc.THRUST_BODY if self.uses_thrust_body else vc.THRUST})
        if vc.THRUST_BODY in fields and not all(math.isfinite(c) for c in self.thrust_body):
            return "thrust_body NaN/inf"
        for t in self.readings(fields):
            if not math.isfinite(t):
                return "thrust NaN/inf"
            if t < -THRUST_TOLERANCE or t > 1.0 + THRUST_TOLERANCE:
                return f"thrust {t:.3g} outside 0..1"
        return ""

    def with_thrust(self, thrust: float) -> bytes:
        """The payload carrying upward `thrust` (0..1) in every thrust field (the scalar, and thrust_body[2]
        when the extension is there), thrust-ignored bit cleared; every other byte kept."""
        buf = bytearray(self.payload)
        _FLOAT.pack_into(buf, THRUST_OFFSET, thrust)
        if len(buf) >= FULL_LEN:
            _FLOAT.pack_into(buf, THRUST_BODY_Z_OFFSET, -thrust)
        buf[TYPE_MASK_OFFSET] = self.type_mask & ~MASK_THRUST_IGNORED
        return bytes(buf)

    def carrying(self, thrust: float, q: tuple[float, float, float, float] | None) -> bytes:
        """`with_thrust`, and with attitude `q` filled in (attitude-ignored bit cleared) when given."""
        buf = bytearray(self.with_thrust(thrust))
        if q is not None:
            _Q.pack_into(buf, Q_OFFSET, *q)
            buf[TYPE_MASK_OFFSET] &= ~MASK_ATTITUDE_IGNORED
        return bytes(buf)

    def replaced(self, q: tuple[float, float, float, float], thrust: float) -> bytes:
        """A clean payload for the fallback: attitude `q`, body rates ignored, scalar `thrust`, same time and
        target; extension bytes dropped (they belong to the command that is being replaced)."""
        mask = (self.type_mask | MASK_BODY_RATES_IGNORED) & ~(MASK_THRUST_BODY | MASK_THRUST_IGNORED
                                                               | MASK_ATTITUDE_IGNORED)
        return _BASE.pack(self.time_boot_ms, *q, 0.0, 0.0, 0.0, thrust, self.target_system,
                          self.target_component, mask)


def decode_attitude_target(payload: bytes, version: int = 2) -> AttitudeTarget:
    """Decode a SET_ATTITUDE_TARGET payload as it arrived (MAVLink 2 zero-truncation allowed)."""
    size = FULL_LEN if version == 2 else BASE_LEN
    full = payload + bytes(size - len(payload)) if len(payload) < size else bytes(payload)
    boot, qw, qx, qy, qz, rr, pr, yr, thrust, tsys, tcomp, mask = _BASE.unpack_from(full)
    tb = _THRUST_BODY.unpack_from(full, BASE_LEN) if len(full) >= FULL_LEN else (0.0, 0.0, 0.0)
    return AttitudeTarget(full, boot, (qw, qx, qy, qz), (rr, pr, yr), thrust, tsys, tcomp, mask, tb)


def is_unit_quaternion(q: tuple[float, float, float, float]) -> bool:
    """All components finite and the norm within QUATERNION_TOLERANCE of 1 (a NaN or inf component makes
    the norm NaN or inf, which fails the comparison)."""
    w, x, y, z = q
    return abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) <= QUATERNION_TOLERANCE


def level_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a level attitude with heading `yaw` (rad)."""
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))


@dataclass(frozen=True, slots=True)
class Decision:
    """One judgement of a thrust command. Heights/z in metres (z NED relative to home), thrust 0..1.

    filtered: the thrust sent (or, in monitor-only mode, that would have been sent).
    active: the filter changed the command; fallback: the fail-safe replaced it; reason: why (or '').
    reemitted: made by the held-setpoint service (gateway.guards.held) rather than for an arriving command.
    hover: the hover thrust the guard used (normalised).
    braking: the braking fallback (`fallback: brake`, thrust reading) is still stopping the worst-case climb:
    the hold request waits until it has stopped, since the vehicle's own hold brakes more gently (PX4's
    AUTO.LOITER at MPC_ACC_DOWN_MAX, 3 m/s^2 by default, jerk-limited; thrust_min brakes at about g).
    """

    t: float
    z: float
    vz: float
    h: float
    nominal: float
    filtered: float
    active: bool
    infeasible: bool
    fallback: bool
    reason: str
    reemitted: bool = False
    hover: float = math.nan
    braking: bool = False


class ThrustGuard(Guard):
    """The `attitude` guard: judges SET_ATTITUDE_TARGET against the vehicle state and rewrites it.

    Fallback (no fresh state, or a command that cannot be judged), in both `hover` and `hold` modes:
    * fresh state, invalid command: hover thrust limited by the barrier (`filter(state, T_hover)`), attitude
      of the command if it is valid, else of the last valid command, else level at the current heading;
    * no fresh state: the barrier cannot be evaluated, so `min(nominal, T_hover)` (T_hover if the nominal is
      unusable): never more vertical energy than hover, attitude kept as above;
    * no fresh state under `fallback: brake` (`fallback_mode()`): `min(nominal, braking thrust)`, the thrust
      (or climb-rate demand) that stops the worst-case climb from the last known state below the boundary,
      down to thrust_min (gateway.safety.braking; flagged infeasible when none can); as above without a
      usable last state.
    (`hold` and `brake` additionally ask the vehicle for its hold mode: the verdict's HOLD request, which the
    runner hands to gateway.guards.thrust_report.)
    With the model's `semantics` "climb_rate" the neutral value is 0.5 (hold altitude) instead of T_hover, and
    the barrier is the first-order one of `climb_map.limit`; "both" keeps both readings safe.
    A frame that leaves the thrust unspecified is judged as the command it makes the vehicle execute
    (`as_command`, see the module docstring).
    Every verdict carries its decision (`Verdict.decision`: the filter's counters, flight log and notices).
    The hover thrust, the thrust semantics, the climb-rate map, the telemetry's age and the measured
    command latency are the vehicle model's (`ctx.model`, kept by the observer); the fallback mode is the
    live settings' (`ctx.settings.fallback`).
    """

    name = "attitude"
    msgids = (MSG_SET_ATTITUDE_TARGET,)
    holds_setpoints = True

    vehicle_params = ("MPC_THR_HOVER", "MOT_THST_HOVER", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "WPNAV_ACCEL_Z",
                      "GUID_OPTIONS")

    def __init__(self, ctx: GuardContext) -> None:
        self.ctx = ctx
        self.filter = ctx.filter
        self.state = ctx.state
        self.model = ctx.model
        self._last_valid_q: tuple[float, float, float, float] | None = None
        self._held: HeldView | None = None
        self._brake_thrust = BrakingFallback()                      # one per reading: commands in its units
        self._brake_climb = BrakingFallback()
        self.prediction = LatencyPrediction(ctx)                    # state age, latency, thrust sent (shared)
        self._decoded: tuple[bytes, int, AttitudeTarget] | None = None   # the last payload decoded (judge)
        self._checked: tuple | None = None       # (command, flavours, fields, problem, readings) last judged

    @property
    def hover_thrust(self) -> float:
        return self.model.hover_thrust

    @property
    def semantics(self) -> str:
        return self.model.semantics

    @property
    def climb_map(self) -> ClimbRateMap:
        return self.model.climb_map

    def fallback_mode(self) -> str:
        return self.ctx.settings.fallback

    def bind(self, held: HeldView) -> None:
        """Read the attitude setpoint the vehicle executes from the held-setpoint service."""
        self._held = held

    def _latched(self) -> Inbound | None:
        return self._held.latched(self) if self._held is not None else None

    def judge(self, frame: Inbound) -> Verdict:
        """The Guard interface: decide; the verdict carries the decision, the hold request of a fallback
        under `fallback: hold | brake`, and the command the vehicle now executes (the frame, or the frame
        carrying the latched vertical command when it left it unspecified)."""
        payload_in, version = frame.payload, frame.header.version
        last = self._decoded                       # the held setpoint is re-judged with the same payload
        if last is not None and last[1] == version and (last[0] is payload_in or last[0] == payload_in):
            sp = last[2]
        else:
            sp = decode_attitude_target(payload_in, version)
            self._decoded = (payload_in, version, sp)
        cmd, payload, decision = self.decide_command(sp, frame.now, frame.reemitted)
        self._remember(decision)
        hold = frame if cmd is sp else Inbound(frame.header, cmd.payload, frame.now, frame.reemitted)
        vertical = (decision.filtered,)
        asks = (HOLD_REQUEST,) if decision.fallback and self.fallback_mode() in ("hold", "brake") else ()
        # Verdict.pass_ / Verdict.rewrite, then .with_(decision, asks), in one construction
        if payload is None:
            return Verdict(Action.PASS, None, "", None, (), None, hold, vertical, decision, asks)
        return Verdict(Action.REWRITE, payload, "", None, (), None, hold, vertical, decision, asks)

    def silent(self, frame: Inbound, now: float) -> Inbound:
        """What to keep sending once the client went silent: level at the current heading, neutral thrust."""
        sp = decode_attitude_target(frame.payload, frame.header.version)
        yaw = self.state.attitude.yaw if self.state.attitude is not None else 0.0
        return replace(frame, payload=sp.replaced(level_quaternion(yaw), self.neutral), now=now)

    @property
    def neutral(self) -> float:
        """The thrust field that neither climbs nor descends: T_hover, 0.5 under climb_rate semantics, the
        lower of the two under both."""
        if self.semantics == "climb_rate":
            return HOLD
        if self.semantics == "both":
            return min(HOLD, self.hover_thrust)
        return self.hover_thrust

    def _flavours(self) -> tuple[vc.Flavour, ...]:
        hb = self.state.heartbeat
        return vc.flavours_for(hb.autopilot if hb is not None else None)

    def _remember(self, decision: "Decision") -> None:
        """The thrust the vehicle was sent, for the latency-aware prediction: outside external control (as the
        last HEARTBEAT says) it is what the vehicle latches, flown once it enters OFFBOARD / GUIDED, and until
        then the vehicle's own control acts (gateway.guards.prediction)."""
        self.prediction.record(decision.t, decision.filtered, self.state.external_control)

    def _limit(self, vs: VerticalState, nominal: float, now: float) -> FilterResult:
        """The barrier applied to `nominal` at `vs` at `now` (ValueError on non-finite input); under `both`
        semantics the more restrictive of the two readings (see the module docstring)."""
        semantics = self.model.semantics
        if semantics != "both":
            return self._limit_as(semantics, vs, nominal, now)
        a = self._limit_as("thrust", vs, nominal, now)
        b = self._limit_as("climb_rate", vs, nominal, now)
        low, high = (a, b) if a.value <= b.value else (b, a)
        return low if low.value < nominal else high

    def _limit_as(self, semantics: str, vs: VerticalState, nominal: float, now: float) -> FilterResult:
        """The barrier under one reading of the field (the thrust reading latency-aware with
        `latency_prediction`: gateway.guards.prediction).

        ArduPilot boosts a thrust demand by 1 / (cos(roll) cos(pitch)) (its angle boost), so its vertical
        part stays T whatever the tilt: the filter then judges it as a level vehicle's. Judging it with the
        tilt would under-estimate the climb.
        """
        if semantics != "climb_rate":
            hb = self.state.heartbeat
            if hb is not None and hb.autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA:
                vs = VerticalState(vs.z_m, vs.vz_mps, 0.0, 0.0, vs.airborne, vs.landing, vs.accel_extra_mps2)
            return self.filter.filter(vs, nominal, *self.prediction.horizon(now, self.state.external_control))
        c = self.climb_map.limit(self.filter, self.prediction.climb_rate_judged(vs, now, self.climb_map), nominal)
        return FilterResult(c.value, nominal, c.active, c.infeasible, c.distance_m, None, 0.0, 0.0, "first_order")

    def _latched_nominal(self) -> float:
        """The nominal thrust field of the held attitude setpoint (what the vehicle may keep executing), or
        the neutral value when none is held or it cannot be read."""
        frame = self._latched()
        if frame is None:
            return self.neutral
        sp = decode_attitude_target(frame.payload, frame.header.version)
        fields = vc.fields_read(self._flavours(), sp.type_mask)
        readings = sp.readings(fields)
        if not readings or sp.problem(fields):
            return self.neutral
        return max(readings)

    def as_command(self, sp: AttitudeTarget, flavours: tuple[vc.Flavour, ...]) -> AttitudeTarget:
        """`sp` when every reading (`flavours`) takes its vertical command from it; else `sp` carrying the
        latched nominal, raised to any thrust field some reading takes from it, in every thrust field (bit 64
        cleared), with an attitude when neither it nor the roll/pitch rates are used."""
        if not vc.attitude_unspecified(flavours, sp.type_mask):
            return sp
        fields = vc.fields_read(flavours, sp.type_mask)
        if sp.problem(fields):
            return sp                              # replaced by the fallback in decide_command
        nominal = max([self._latched_nominal(), *sp.readings(fields)])
        rates_used = not sp.type_mask & (vc.AT_ROLL_RATE | vc.AT_PITCH_RATE)
        q = self._fallback_q(sp) if sp.attitude_ignored and not rates_used else None
        return replace(sp, payload=sp.carrying(nominal, q), thrust_field=nominal,
                       type_mask=sp.type_mask & ~(MASK_THRUST_IGNORED | (MASK_ATTITUDE_IGNORED if q else 0)),
                       q=q or sp.q, thrust_body=(sp.thrust_body[0], sp.thrust_body[1], -nominal))

    def decide(self, sp: AttitudeTarget, now: float,
               reemitted: bool = False) -> tuple[bytes | None, Decision]:
        """Return (payload to send, or None to send the original unchanged; the decision)."""
        _, payload, decision = self.decide_command(sp, now, reemitted)
        return payload, decision

    def decide_command(self, sp: AttitudeTarget, now: float,
                       reemitted: bool = False) -> tuple[AttitudeTarget, bytes | None, Decision]:
        """Return (the command the vehicle is taken to execute, `as_command(sp)`; the payload to send, or
        None to send the original unchanged; the decision).

        The nominal is the largest thrust any reading takes from the command; when its thrust fields
        disagree, or the command is not `sp`, the payload is always rewritten.
        """
        flavours = self._flavours()
        cmd = self.as_command(sp, flavours)
        checked = self._checked                  # the held setpoint re-judged: the same command, same readings
        if checked is not None and checked[0] is cmd and checked[1] == flavours:
            fields, problem, cmd_readings = checked[2], checked[3], checked[4]
        else:
            fields = vc.fields_read(flavours, cmd.type_mask)
            problem = cmd.problem(fields)
            cmd_readings = cmd.readings(fields)
            self._checked = (cmd, flavours, fields, problem, cmd_readings)
        vs = self.state.vertical_state(now)
        if not problem and not cmd.attitude_ignored:
            self._last_valid_q = cmd.q
        if problem:
            nominal = math.nan
            value, result = self._fallback_thrust(vs, None, now)
            payload = sp.replaced(self._fallback_q(sp), value)
            return cmd, payload, self._decision(now, vs, nominal, value, result, True, f"invalid: {problem}",
                                                reemitted)
        readings = cmd_readings or [self._latched_nominal()]
        nominal = max(readings)
        must_write = cmd is not sp or min(readings) != nominal
        if vs is None:
            value, result = self._fallback_thrust(None, nominal, now)
            reason = self.state.stale_reason(now) or "stale state"
            payload = cmd.with_thrust(value) if must_write or value != nominal else None
            return cmd, payload, self._decision(now, vs, nominal, value, result, True, reason, reemitted)
        try:
            result = self._limit(vs, nominal, now)
        except ValueError as e:                  # non-finite telemetry, or its age unknown: cannot be judged
            value, _ = self._fallback_thrust(None, nominal)
            payload = cmd.with_thrust(value) if must_write or value != nominal else None
            reason = str(e) if isinstance(e, AgeUnknown) else "state not finite"
            return cmd, payload, self._decision(now, None, nominal, value, None, True, reason, reemitted)
        payload = cmd.with_thrust(result.value) if must_write or result.value != nominal else None
        return cmd, payload, self._decision(now, vs, nominal, result.value, result, False, "", reemitted)

    def _fallback_thrust(self, vs: VerticalState | None, nominal: float | None,
                         now: float = math.nan) -> tuple[float, FilterResult | None]:
        neutral = self.neutral
        if vs is not None:
            try:
                result = self._limit(vs, neutral, now)
                return result.value, result
            except ValueError:                   # non-finite telemetry: as if there were no state
                pass
        braked = self._braking_thrust(now) if self.fallback_mode() == "brake" else None
        if braked is not None:
            value = braked[0] if nominal is None else min(nominal, braked[0])
            return value, FilterResult(value, neutral if nominal is None else nominal, value != nominal, braked[1],
                                       math.nan, None, 0.0, 0.0, SOLVER_BRAKING if braked[2] else SOLVER_BRAKED)
        return (neutral if nominal is None else min(nominal, neutral)), None

    def _braking_thrust(self, now: float) -> tuple[float, bool, bool] | None:
        """`fallback: brake` without fresh state (gateway.safety.braking): (the thrust field that stops the
        worst-case climb from the last known state below the boundary, infeasible, still stopping it: under
        the thrust reading only, since under a climb-rate reading the vehicle's hold, ArduPilot BRAKE, brakes
        harder than a climb-rate demand can); under `both` semantics the lower of the two readings'. None
        without a usable last state (then the neutral value)."""
        last = self.state.last_vertical_state(now)
        if last is None:
            return None
        c = self.filter.config
        boundary = -c.z_boundary_ned                    # m above home: ceiling - margin
        latency = max(DEFAULT_LATENCY_S, c.command_latency_s,
                      self.model.command_latency_s() + c.actuator_lag_s)                     # A2: the slowest
        for brake in (self._brake_thrust, self._brake_climb):
            brake.latency_s = latency
        answers = []
        stopping = False
        try:
            if self.semantics != "climb_rate":
                b_ = c.declared_bounds
                model = ThrustBraking(boundary, self.hover_thrust, c.thrust_min, c.thrust_max,
                                      c.robust_delta_mps2 + robust_margin.air_delta(b_),
                                      gain_factor=robust_margin.thrust_effectiveness_ratio(
                                          b_.mass_error, b_.thrust_factor_error))
                b = self._brake_thrust.command(model, -last.z_m, -last.vz_mps, self.state.position_t, now)
                answers.append((b.value, b.infeasible))
                stopping = self.semantics == "thrust" and b.bound.climb_mps > 0.0
            if self.semantics != "thrust":
                m = self.climb_map
                model_c = ClimbRateBraking(boundary, m.up_mps, m.down_mps, m.accel_mps2)
                b = self._brake_climb.command(model_c, -last.z_m, -last.vz_mps, self.state.position_t, now)
                answers.append((m.thrust(b.value), b.infeasible))
        except ValueError:                       # non-finite last state or time: cannot bound the vehicle
            return None
        return min(v for v, _ in answers), any(infeasible for _, infeasible in answers), stopping

    def _fallback_q(self, sp: AttitudeTarget) -> tuple[float, float, float, float]:
        if not sp.attitude_ignored and is_unit_quaternion(sp.q):
            return sp.q
        if self._last_valid_q is not None:
            return self._last_valid_q
        yaw = self.state.attitude.yaw if self.state.attitude is not None else 0.0
        return level_quaternion(yaw)

    def _decision(self, now: float, vs: VerticalState | None, nominal: float, value: float,
                  result: FilterResult | None, fallback: bool, reason: str, reemitted: bool) -> Decision:
        last = vs if vs is not None else self.state.last_vertical_state(now)
        z = last.z_m if last is not None else math.nan
        vz = last.vz_mps if last is not None else math.nan
        h = result.h_ceiling if result is not None else math.nan
        if fallback:
            active = math.isnan(nominal) or value != nominal      # an invalid command is always replaced
        else:
            active = result is not None and result.active
        infeasible = result is not None and result.infeasible
        if not reason and infeasible:
            reason = "infeasible"
        elif not reason and active:
            reason = "ceiling" if value < nominal else "floor"
        return Decision(now, z, vz, h, nominal, value, active, infeasible, fallback, reason, reemitted,
                        self.hover_thrust, result is not None and result.solver == SOLVER_BRAKING)
