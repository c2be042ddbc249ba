"""Position, velocity and acceleration setpoints: SET_POSITION_TARGET_LOCAL_NED (84), _GLOBAL_INT (86).

Wire layout of both payloads (53 bytes, MAVLink wire order; identical but for x/y):

    time_boot_ms u32 @0 | x, y float @4, @8 (86: lat_int, lon_int i32, degE7) | z float @12 (86: alt, m) |
    vx, vy, vz @16..24 | afx, afy, afz @28..36 | yaw @40 | yaw_rate @44 | type_mask u16 @48 |
    target_system @50 | target_component @51 | coordinate_frame @52

type_mask bits (set = ignored): 1/2/4 position, 8/16/32 velocity, 64/128/256 acceleration, 512 afx..afz
are a force, 1024 yaw, 2048 yaw rate. Only the vertical parts are judged, and only when used: `z`/`alt`
is clamped into the safe band shrunk by `position_margin`; `vz` toward a boundary is limited to the
first-order barrier and the braking speed (`AltitudeFilter.limit_vertical_velocity`), with the boundaries
moved in by `position_margin` too, since a vehicle's velocity loop lags like its position loop (the
simulator's position reference runs up to 0.5 m ahead of the vehicle under velocity control); `afz` goes through
the HOCBF with acceleration input (`filter_acceleration`). A message with several of them gets each
limited. The changed floats are written back in place in the frame they came in (the payload's other
bytes, including unknown extensions, are kept; `frames.repack` redoes the CRC).

Frames (what each autopilot does, from PX4 1.14 `mavlink_receiver.cpp`, ArduCopter 4.x `GCS_Mavlink.cpp`
and the bundled simulator's `autopilot.py`), and the reading(s) the gateway enforces (see
`gateway.guards.readings`: a value is kept safe under every listed reading):

* 84 frame 1 LOCAL_NED: z in the local frame (PX4, simulator: z - home_z is the height; ArduPilot: z is
  relative to home). Clamped without fresh state (home does not move).
* 84 frame 7 LOCAL_OFFSET_NED, 9 BODY_OFFSET_NED: z is an offset from the vehicle's current z (ArduPilot,
  simulator; yaw rotation leaves z alone; PX4 refuses both frames). Needs fresh state.
* 84 frame 8 BODY_NED: PX4 1.12+ ignores positions in this frame (earlier PX4 took them as local NED);
  ArduPilot reads them as an offset from the vehicle (MAVProxy's `position` command relies on that); the
  simulator reads them as absolute local NED with a PX4 heartbeat and as an offset with an ArduPilot one.
  A PX4 vehicle (HEARTBEAT autopilot PX4) gets z clamped as absolute (as frame 1: no offset reader has
  that heartbeat); any other vehicle so that both the absolute and the offset reading are in the band
  (fresh state needed): from the ground both give the band top, higher up the offset reading binds (at
  2 m, 15 m up becomes 6.5 m up: 8.5 m for ArduPilot, 6.5 m for an absolute reader). Above home the
  offset reading alone implies the absolute one, so for ArduPilot the pair costs nothing. Velocity and
  acceleration: ArduPilot and the simulator rotate by yaw only (vertical part unchanged); PX4 rotates by
  the full attitude (only when all three components are used), so there the vertical NED part is
  `-sin(pitch) vx + sin(roll) cos(pitch) vy + cos(roll) cos(pitch) vz`: both readings are kept within the
  limits.
* 86 frames 0, 5 (AMSL): height = alt - home AMSL (HOME_POSITION, else GLOBAL_POSITION_INT); frames 3, 6:
  alt is the height above home. Terrain frames 10, 11: refused (the gateway knows no terrain).
  Velocity and acceleration are NED.

Fail safe. A setpoint stream cannot be answered DENIED, so a setpoint the gateway cannot judge (NaN/inf
in a used field, a force setpoint, a terrain or unknown frame, a relative frame without fresh state,
home AMSL unknown for an AMSL target, no value safe under every reading) is dropped and said with a
STATUSTEXT: the vehicle keeps its last setpoint, which the gateway judged, and falls back to its own hold
mode if the stream stays unusable (PX4 COM_OF_LOSS_T). NaN in an ignored field is fine. Without fresh
state, velocities and accelerations may not point up (vz >= 0, afz >= 0, NED): never more vertical energy
than a hover, as for thrust; absolute positions are still clamped.

Frames with no vertical part (z, vz and afz all ignored: yaw only, x/y acceleration only, x/y velocity
only, ...) leave the vertical command unspecified for some reading (gateway.vehicle.vertical_channel:
PX4 1.12+ brakes or drops it, PX4 1.10 may keep flying the last attitude setpoint, ArduPilot stops,
keep-last firmware keeps the last vertical command). Such a frame is rewritten to carry a vertical
velocity: the held velocity setpoint's vz when one is held (the vehicle may keep it), else 0, limited as
any vz; for an ArduPilot (or unknown) vehicle, which ignores a velocity group with any bit set, the
ignored vx/vy are set to 0 as well (ArduPilot would have stopped on the original frame anyway).

Re-emission. A held velocity (or acceleration) setpoint is re-judged at `filter_rate_hz` as the vehicle
approaches the boundary and kept flowing (gateway.guards.held) while the vehicle is in OFFBOARD/GUIDED;
once the client is silent for `command_timeout` it becomes zero velocity (`silent`). Setpoints with a
position part in a relative frame are not re-emitted (the vehicle would re-read the offset from where it
is now); the position target bounds the motion there, as an absolute height target does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from gateway.guards.base import Guard, HeldView, Inbound, Verdict
from gateway.guards.context import GuardContext
from gateway.guards.events import GuardEvent
from gateway.guards.readings import (AMSL_FRAMES, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED, FRAME_LOCAL_NED,
                                     FRAME_LOCAL_OFFSET_NED, RELATIVE_FRAMES, TERRAIN_FRAMES, Reading,
                                     allowed_interval, clamp, home_amsl, is_ardupilot, is_px4, position_band, put_float)
from gateway.mavlink import messages
from gateway.safety.altitude_filter import AltitudeFilter, VerticalState
from gateway.safety.config import SafetyConfig
from gateway.vehicle import vertical_channel as vc

MSG_SET_POSITION_TARGET_LOCAL_NED = messages.SET_POSITION_TARGET_LOCAL_NED
MSG_SET_POSITION_TARGET_GLOBAL_INT = messages.SET_POSITION_TARGET_GLOBAL_INT
_LOCAL = messages.layout(MSG_SET_POSITION_TARGET_LOCAL_NED)
_GLOBAL = messages.layout(MSG_SET_POSITION_TARGET_GLOBAL_INT)
_MASK = messages.field_struct(MSG_SET_POSITION_TARGET_LOCAL_NED, "type_mask")
PAYLOAD_LEN = _LOCAL.size

MASK_X, MASK_Y, MASK_Z = 1, 2, 4
MASK_VX, MASK_VY, MASK_VZ = 8, 16, 32
MASK_AX, MASK_AY, MASK_AZ = 64, 128, 256
MASK_FORCE = 512
MASK_YAW, MASK_YAW_RATE = 1024, 2048
MASK_POSITION = MASK_X | MASK_Y | MASK_Z
MASK_VELOCITY = MASK_VX | MASK_VY | MASK_VZ
MASK_ACCEL = MASK_AX | MASK_AY | MASK_AZ

Z_OFFSET, VX_OFFSET, VY_OFFSET, VZ_OFFSET, AFZ_OFFSET = (messages.field_offset(MSG_SET_POSITION_TARGET_LOCAL_NED, n)
                                                      for n in ("z", "vx", "vy", "vz", "afz"))
MASK_OFFSET = messages.field_offset(MSG_SET_POSITION_TARGET_LOCAL_NED, "type_mask")
assert _GLOBAL.size == PAYLOAD_LEN and MASK_OFFSET == messages.field_offset(MSG_SET_POSITION_TARGET_GLOBAL_INT,
                                                                            "type_mask")
assert (Z_OFFSET, VZ_OFFSET, AFZ_OFFSET) == tuple(messages.field_offset(MSG_SET_POSITION_TARGET_GLOBAL_INT, n)
                                                  for n in ("alt", "vz", "afz"))
LOCAL_FRAMES = frozenset({FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED})
GLOBAL_FRAMES = AMSL_FRAMES | RELATIVE_FRAMES
MIN_TILT_COS = 0.2           # cos(roll) cos(pitch) below this: a body-frame vertical cannot be judged
BIG_SPEED = 1e6              # m/s, beyond any setpoint: used to read the velocity limits
BIG_ACCEL = 100.0            # m/s^2, beyond what the vehicle can do: used to read the acceleration limits



@dataclass(frozen=True, slots=True)
class PositionTarget:
    """A decoded SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT. `payload` is the original payload zero-extended
    to 53 bytes (longer ones kept whole). x, y: m (84) or degE7 (86); z: m (84 NED, 86 altitude up)."""

    msgid: int
    payload: bytes
    x: float
    y: float
    z: float
    v: tuple[float, float, float]
    a: tuple[float, float, float]
    yaw: float
    yaw_rate: float
    type_mask: int
    target_system: int
    target_component: int
    frame: int

    @property
    def is_global(self) -> bool:
        return self.msgid == MSG_SET_POSITION_TARGET_GLOBAL_INT

    def used(self, bits: int) -> bool:
        """True if none of `bits` is set in type_mask (all those fields are used)."""
        return not self.type_mask & bits

    @property
    def uses_position(self) -> bool:
        return (self.type_mask & MASK_POSITION) != MASK_POSITION

    @property
    def relative_position(self) -> bool:
        """The position part (if used) is read relative to the vehicle by some autopilot."""
        return not self.is_global and self.frame != FRAME_LOCAL_NED

    @property
    def source(self) -> str:
        return f"{'SPT_GLOBAL' if self.is_global else 'SPT_LOCAL'} f{self.frame}"

    def problem(self) -> str:
        """Why this setpoint cannot be judged ('' if it can)."""
        if self.is_global:
            if self.frame in TERRAIN_FRAMES:
                return "terrain frame, terrain unknown"
            if self.frame not in GLOBAL_FRAMES:
                return f"frame {self.frame} unsupported"
        elif self.frame not in LOCAL_FRAMES:
            return f"frame {self.frame} unsupported"
        fields_ = ([] if self.is_global else [(MASK_X, self.x), (MASK_Y, self.y)]) + [
            (MASK_Z, self.z), (MASK_VX, self.v[0]), (MASK_VY, self.v[1]), (MASK_VZ, self.v[2]),
            (MASK_AX, self.a[0]), (MASK_AY, self.a[1]), (MASK_AZ, self.a[2]), (MASK_YAW, self.yaw),
            (MASK_YAW_RATE, self.yaw_rate)]
        if any(self.used(bit) and not math.isfinite(value) for bit, value in fields_):
            return "NaN/inf in a used field"
        if self.type_mask & MASK_FORCE and (self.type_mask & MASK_ACCEL) != MASK_ACCEL:
            return "force setpoint"
        return ""


def decode_position_target(msgid: int, payload: bytes) -> PositionTarget:
    """Decode an 84 or 86 payload as it arrived (MAVLink 2 zero truncation allowed)."""
    full = payload + bytes(PAYLOAD_LEN - len(payload)) if len(payload) < PAYLOAD_LEN else bytes(payload)
    layout = _GLOBAL if msgid == MSG_SET_POSITION_TARGET_GLOBAL_INT else _LOCAL
    (_boot, x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate, mask, tsys, tcomp,
     frame) = layout.unpack_from(full)
    return PositionTarget(msgid, full, x, y, z, (vx, vy, vz), (ax, ay, az), yaw, yaw_rate, mask, tsys, tcomp,
                          frame)


@dataclass(slots=True)
class Judgement:
    """The outcome for one setpoint: payload to send (None: the original), or drop; the events; the vz and
    afz fields sent (nan when not used)."""

    payload: bytes | None = None
    drop: bool = False
    events: list[GuardEvent] = field(default_factory=list)
    vz: float = math.nan
    afz: float = math.nan


class PositionGuard(Guard):
    """The `position` guard: judges 84/86 setpoints against the vehicle state (see the module docstring).
    A velocity/acceleration setpoint it lets through is held (`gateway.guards.held`) and re-judged: a
    `SetpointGuard`."""

    name = "position"
    msgids = (MSG_SET_POSITION_TARGET_LOCAL_NED, MSG_SET_POSITION_TARGET_GLOBAL_INT)
    holds_setpoints = True

    def __init__(self, ctx: GuardContext) -> None:
        self.filter = ctx.filter
        self.state = ctx.state
        self._velocity_source: SafetyConfig | None = None
        self._shrunk_filter = ctx.filter
        self._held: HeldView | None = None

    def bind(self, held: HeldView) -> None:
        """Read the position-kind setpoint the vehicle executes from the held-setpoint service."""
        self._held = held

    def _latched(self) -> Inbound | None:
        return self._held.latched(self) if self._held is not None else None

    def judge(self, frame: Inbound) -> Verdict:
        """The Guard interface: decide (on the frame as the vehicle must execute it, `as_command`), and
        hold a velocity/acceleration setpoint that went through."""
        sp = decode_position_target(frame.msgid, frame.payload)
        cmd = self.as_command(sp)
        j = self.decide(cmd, frame.now, frame.reemitted)
        events = tuple(e for e in j.events if not (frame.reemitted and e.field == "z"))
        if j.drop:
            return Verdict.deny(j.events[0].reason if j.events else "dropped", *events)
        holdable = (cmd.used(MASK_VZ) or cmd.used(MASK_AZ)) and not (cmd.uses_position and cmd.relative_position)
        hold = (frame if cmd is sp else Inbound(frame.header, cmd.payload, frame.now, frame.reemitted)) if holdable else None
        vertical = (j.vz, j.afz)
        payload = j.payload if j.payload is not None else (None if cmd is sp else cmd.payload)
        if payload is None:
            return Verdict.pass_(*events, hold=hold, vertical=vertical)
        return Verdict.rewrite(payload, *events, hold=hold, vertical=vertical)

    def as_command(self, sp: PositionTarget) -> PositionTarget:
        """`sp` when every reading takes a vertical command from it; else `sp` carrying the vertical
        velocity the vehicle may keep (see the module docstring)."""
        hb = self.state.heartbeat
        flavours = vc.flavours_for(hb.autopilot if hb is not None else None)
        if not vc.position_unspecified(flavours, sp.type_mask) or sp.problem():
            return sp
        vz = self._latched_vz()
        mask = sp.type_mask & ~MASK_VZ
        payload = put_float(sp.payload, VZ_OFFSET, vz)
        v = [sp.v[0], sp.v[1], vz]
        if vc.Flavour.ARDUPILOT in flavours:          # ArduPilot ignores a velocity group with any bit set
            for i, (bit, offset) in enumerate(((MASK_VX, VX_OFFSET), (MASK_VY, VY_OFFSET))):
                if mask & bit:
                    mask &= ~bit
                    payload = put_float(payload, offset, 0.0)
                    v[i] = 0.0
        return replace(sp, payload=_with_mask(payload, mask), type_mask=mask, v=(v[0], v[1], v[2]))

    def _latched_vz(self) -> float:
        """The held velocity setpoint's NED vz (m/s), or 0 when none is held."""
        frame = self._latched()
        if frame is None:
            return 0.0
        held = decode_position_target(frame.msgid, frame.payload)
        return held.v[2] if held.used(MASK_VZ) and math.isfinite(held.v[2]) else 0.0

    def silent(self, frame: Inbound, now: float) -> Inbound:
        """What to keep sending once the client went silent: zero velocity (yaw kept, yaw rate dropped)."""
        sp = decode_position_target(frame.msgid, frame.payload)
        mask = MASK_POSITION | MASK_ACCEL | MASK_YAW_RATE | (sp.type_mask & MASK_YAW)
        payload = sp.payload
        for offset in (VX_OFFSET, VY_OFFSET, VZ_OFFSET):
            payload = put_float(payload, offset, 0.0)
        return replace(frame, payload=_with_mask(payload, mask), now=now)

    # ------------------------------------------------------------------ judging

    def decide(self, sp: PositionTarget, now: float, reemitted: bool = False) -> Judgement:
        """Limit the vertical parts of `sp` at time `now` (see the module docstring)."""
        j = Judgement()
        problem = sp.problem()
        if problem:
            return self._drop(j, sp, now, problem, reemitted)
        vs = self.state.vertical_state(now)
        payload = sp.payload
        if sp.used(MASK_Z):
            readings = self._position_readings(sp, vs, now)
            if isinstance(readings, str):
                return self._drop(j, sp, now, readings, reemitted)
            interval = allowed_interval(readings, *position_band(self.filter.config))
            if interval is None:
                return self._drop(j, sp, now, "frame readings disagree", reemitted)
            z = clamp(sp.z, interval)
            r = readings[0]
            if z != sp.z:
                payload = put_float(payload, Z_OFFSET, z)
                notice = (f"target {_height(r, sp.z):.1f} m -> {_height(r, z):.1f} m ({sp.source[4:]})")
                j.events.append(GuardEvent(now, sp.source, "z", "clamp", sp.z, z, "ceiling"
                                           if _height(r, z) < _height(r, sp.z) else "floor", notice, reemitted))
            else:
                j.events.append(GuardEvent(now, sp.source, "z", "pass", sp.z, z, "", "", reemitted))
        for bit, index, offset, name in ((MASK_VZ, 0, VZ_OFFSET, "vz"), (MASK_AZ, 1, AFZ_OFFSET, "afz")):
            if not sp.used(bit):
                continue
            vector, all_bits = (sp.v, MASK_VELOCITY) if index == 0 else (sp.a, MASK_ACCEL)
            readings_v = [Reading(0.0, 1.0)]
            if sp.frame == FRAME_BODY_NED and not sp.is_global and sp.used(all_bits) and vs is not None:
                r33 = math.cos(vs.roll_rad) * math.cos(vs.pitch_rad)
                if r33 < MIN_TILT_COS:
                    return self._drop(j, sp, now, "body frame while tilted", reemitted)
                horizontal = (-math.sin(vs.pitch_rad) * vector[0]
                              + math.sin(vs.roll_rad) * math.cos(vs.pitch_rad) * vector[1])
                readings_v.append(Reading(horizontal, r33))
            bounds = self._velocity_bounds(vs) if index == 0 else self._accel_bounds(vs)
            interval = allowed_interval(readings_v, *bounds)
            if interval is None:
                return self._drop(j, sp, now, f"frame readings disagree on {name}", reemitted)
            nominal = vector[2]
            value = clamp(nominal, interval)
            if index == 0:
                j.vz = value
            else:
                j.afz = value
            if value != nominal:
                payload = put_float(payload, offset, value)
                why = "no fresh state" if vs is None else ("ceiling" if value > nominal else "floor")
                unit = "m/s" if index == 0 else "m/s2"
                what = "climb" if index == 0 else "accel up"
                notice = f"{what} {-nominal:.2f} -> {-value:.2f} {unit} ({why})"
                j.events.append(GuardEvent(now, sp.source, name, "limit", nominal, value, why, notice, reemitted))
            else:
                j.events.append(GuardEvent(now, sp.source, name, "pass", nominal, value, "", "", reemitted))
        if payload is not sp.payload:
            j.payload = payload
        return j

    def _position_readings(self, sp: PositionTarget, vs: VerticalState | None,
                           now: float) -> list[Reading] | str:
        """How the vehicle may read the z/alt field (as NED z relative to home), or why it cannot be known."""
        if sp.is_global:
            if sp.frame in AMSL_FRAMES:
                home = home_amsl(self.state)
                if home is None:
                    return "home altitude unknown"
                return [Reading(home, -1.0)]
            return [Reading(0.0, -1.0)]
        absolute = Reading(0.0 if is_ardupilot(self.state) else -(self.state.home_z or 0.0), 1.0)
        if sp.frame == FRAME_LOCAL_NED or (sp.frame == FRAME_BODY_NED and is_px4(self.state)):
            return [absolute]
        if vs is None:
            return f"no fresh state for frame {sp.frame} ({self.state.stale_reason(now) or 'stale'})"
        offset = Reading(vs.z_m, 1.0)
        if sp.frame in (FRAME_LOCAL_OFFSET_NED, FRAME_BODY_OFFSET_NED):
            return [offset]
        return [absolute, offset]

    def _velocity_filter(self) -> AltitudeFilter:
        """An altitude filter whose boundaries are moved in by position_margin (rebuilt when the shared
        filter is reconfigured); the shared one if that band would be invalid."""
        cfg = self.filter.config
        if cfg is not self._velocity_source:
            self._velocity_source = cfg
            try:
                shrunk = cfg.replace(margin_m=cfg.margin_m + cfg.position_margin_m,
                                     floor_margin_m=cfg.floor_margin_m + cfg.position_margin_m)
                self._shrunk_filter = AltitudeFilter(shrunk, self.filter.hover_thrust)
            except ValueError:                 # ConfigError: the shrunk band does not exist
                self._shrunk_filter = self.filter
        return self._shrunk_filter

    def _velocity_bounds(self, vs: VerticalState | None) -> tuple[float, float]:
        """NED vz bounds (m/s): the first-order barrier and braking limits toward the boundaries moved in by
        position_margin, or no climb without fresh state."""
        if vs is not None:
            try:
                f = self._velocity_filter()
                lo = f.limit_vertical_velocity(vs, -BIG_SPEED)
                hi = f.limit_vertical_velocity(vs, BIG_SPEED)
                return lo, (math.inf if hi >= BIG_SPEED else hi)
            except ValueError:                 # non-finite telemetry: as without state
                pass
        return 0.0, math.inf

    def _accel_bounds(self, vs: VerticalState | None) -> tuple[float, float]:
        """NED afz bounds (m/s^2) from the HOCBF with acceleration input (within what the thrust limits
        allow), or no upward acceleration without fresh state."""
        if vs is not None:
            try:
                return (self.filter.filter_acceleration(vs, -BIG_ACCEL).value,
                        self.filter.filter_acceleration(vs, BIG_ACCEL).value)
            except ValueError:
                pass
        return 0.0, math.inf

    def _drop(self, j: Judgement, sp: PositionTarget, now: float, reason: str, reemitted: bool) -> Judgement:
        j.drop = True
        j.payload = None
        j.events = [GuardEvent(now, sp.source, "setpoint", "drop", sp.z, math.nan, reason,
                               f"dropped: {reason.split(' (')[0]}", reemitted)]
        return j


def _with_mask(payload: bytes, mask: int) -> bytes:
    buf = bytearray(payload)
    _MASK.pack_into(buf, MASK_OFFSET, mask)
    return bytes(buf)


def _height(r: Reading, value: float) -> float:
    """Height above home (m) of a field value under reading r."""
    return -(r.offset + r.gain * value)
