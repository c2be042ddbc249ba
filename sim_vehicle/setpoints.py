"""Offboard setpoints of the simulated autopilot (`OffboardSetpoints`, a component of
`sim_vehicle.autopilot.Autopilot`): SET_ATTITUDE_TARGET and SET_POSITION_TARGET_* resolved into an
`AttitudeSetpoint` or a `TrajectorySetpoint` as PX4 reads them (the ArduCopter flavour overrides the
hooks), validated (`SetpointRejected`, counted), latched (`setpoint_latch`), and the OFFBOARD references
loaded from them. The rules are in `sim_vehicle.autopilot`'s module docstring ("External setpoints").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from .base import (
    STREAM_LIVE_S, MAX_POSITION_M, MAX_SPEED_MPS, MAX_ACCEL_MPS2, MAX_RATE_RAD_S, QUAT_NORM_TOLERANCE, PT_X,
    PT_Y, PT_Z, PT_VX, PT_VY, PT_VZ, PT_AX, PT_AY, PT_AZ, PT_FORCE, PT_YAW, PT_YAW_RATE, AT_ROLL_RATE,
    AT_PITCH_RATE, AT_YAW_RATE, AT_THRUST_BODY, AT_THRUST, AT_ATTITUDE, FRAME_GLOBAL, FRAME_LOCAL_NED,
    FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_LOCAL_OFFSET_NED,
    FRAME_BODY_NED, FRAME_BODY_OFFSET_NED, Mode, SetpointRejected, euler_from_quaternion, AutopilotCore,
)

_OFFBOARD = Mode.OFFBOARD   # a module global: `Mode.OFFBOARD` goes through the enum metaclass (~0.2 us)


@dataclass(frozen=True)
class AttitudeSetpoint:
    """Resolved offboard attitude setpoint: absolute references, rates to integrate, thrust 0..1."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_rad_s: tuple[float, float, float] | None   # body rates integrated into the references, if given
    thrust: float


@dataclass(frozen=True)
class TrajectorySetpoint:
    """Resolved offboard trajectory setpoint in local NED; NaN in an axis means "not controlled"."""

    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    accel_mps2: tuple[float, float, float]
    yaw_rad: float | None
    yaw_rate_rad_s: float | None

    @cached_property
    def controlled(self) -> tuple[tuple[bool, ...], tuple[bool, ...], tuple[float, ...]]:
        """Per axis: position set, velocity set; the acceleration with NaN as 0 (m/s^2). Worked out once."""
        return (tuple(not math.isnan(v) for v in self.position_m), tuple(not math.isnan(v) for v in self.velocity_mps),
                tuple(0.0 if math.isnan(a) else a for a in self.accel_mps2))


def _check(value: float, limit: float, what: str) -> float:
    if not math.isfinite(value):
        raise SetpointRejected(f"{what} not finite")
    if abs(value) > limit:
        raise SetpointRejected(f"{what} out of range ({value:g})")
    return float(value)


def _has_vertical(sp: TrajectorySetpoint) -> bool:
    """The setpoint says something about the vertical axis (z, vz or az)."""
    return not (math.isnan(sp.position_m[2]) and math.isnan(sp.velocity_mps[2]) and math.isnan(sp.accel_mps2[2]))


def _rot_yaw(yaw: float, v: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])



class OffboardSetpoints(AutopilotCore):
    """Offboard setpoint handling (module docstring)."""

    def offboard_stream_live(self) -> bool:
        """True if a valid offboard setpoint arrived within the last STREAM_LIVE_S."""
        return self.time_s - self._last_setpoint_time <= STREAM_LIVE_S

    def set_attitude_target(self, type_mask: int, q: tuple[float, float, float, float],
                            body_rates: tuple[float, float, float], thrust: float,
                            thrust_body_z: float | None = None) -> AttitudeSetpoint:
        """SET_ATTITUDE_TARGET. `q` is (w, x, y, z); `thrust_body_z` (normalised, NED, up is negative) is
        used instead of `thrust` when type_mask bit 32 is set and the field was present.

        Raises SetpointRejected (counted) for NaN/inf or out-of-range values; never integrated then.
        """
        try:
            sp = self._resolve_attitude(type_mask, q, body_rates, thrust, thrust_body_z)
        except SetpointRejected as exc:
            self._reject(exc)
            raise
        self._attitude_sp = sp
        if not self._accept("attitude") and self.mode is _OFFBOARD and sp.rates_rad_s is None:
            self._att_ref = [sp.roll_rad, sp.pitch_rad, sp.yaw_rad]
        return sp

    def _resolve_attitude(self, type_mask: int, q: tuple[float, float, float, float],
                          body_rates: tuple[float, float, float], thrust: float,
                          thrust_body_z: float | None) -> AttitudeSetpoint:
        self._reject_not_taken(type_mask)
        previous = self._attitude_sp
        keep_last = self.setpoint_latch == "keep-last"
        if type_mask & AT_THRUST_BODY and thrust_body_z is not None and not (keep_last and type_mask & AT_THRUST):
            thrust_value = -_check(thrust_body_z, 1.0, "thrust_body[2]")
        elif not type_mask & AT_THRUST:
            thrust_value = _check(thrust, 1.0, "thrust")
        elif keep_last:
            thrust_value = previous.thrust if previous else self.hover_thrust
        else:
            thrust_value = 0.0          # PX4 1.12+: a fresh setpoint, thrust_body left zero
        if not 0.0 <= thrust_value <= 1.0:
            raise SetpointRejected(f"thrust {thrust_value:g} outside 0..1")
        if type_mask & AT_ATTITUDE:
            s = self.model.state_tuple
            roll, pitch, yaw = ((previous.roll_rad, previous.pitch_rad, previous.yaw_rad) if previous
                                else (s[6], s[7], s[8]))
        else:
            lim = 1.0 + QUAT_NORM_TOLERANCE           # `_check` on each, in order (unrolled: every setpoint)
            w, x, y, z = q
            w = w if type(w) is float and -lim <= w <= lim else _check(w, lim, "quaternion")
            x = x if type(x) is float and -lim <= x <= lim else _check(x, lim, "quaternion")
            y = y if type(y) is float and -lim <= y <= lim else _check(y, lim, "quaternion")
            z = z if type(z) is float and -lim <= z <= lim else _check(z, lim, "quaternion")
            norm = math.sqrt(w * w + x * x + y * y + z * z)
            if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
                raise SetpointRejected(f"quaternion norm {norm:.3f} is not 1")
            roll, pitch, yaw = euler_from_quaternion(w / norm, x / norm, y / norm, z / norm)
        rates: tuple[float, float, float] | None = None
        if type_mask & AT_ATTITUDE:
            bits = (AT_ROLL_RATE, AT_PITCH_RATE, AT_YAW_RATE)
            given = [0.0 if type_mask & b else _check(r, MAX_RATE_RAD_S, "body rate")
                     for b, r in zip(bits, body_rates)]
            if any(not type_mask & b for b in bits):
                rates = (given[0], given[1], given[2])
        return AttitudeSetpoint(roll, pitch, yaw, rates, thrust_value)

    def _reject_not_taken(self, type_mask: int) -> None:
        """SetpointRejected when the autopilot does not take a SET_ATTITUDE_TARGET with `type_mask`."""
        why = self._attitude_not_taken(type_mask)
        if why:
            raise SetpointRejected(why)

    def _attitude_not_taken(self, type_mask: int) -> str:
        """Why the flavour ignores a SET_ATTITUDE_TARGET with `type_mask` ('' if it takes it). PX4 publishes
        nothing without the attitude or the roll and pitch rates."""
        if (self.setpoint_latch != "keep-last" and type_mask & AT_ATTITUDE
                and type_mask & (AT_ROLL_RATE | AT_PITCH_RATE)):
            return "neither attitude nor body rates used"
        return ""

    def set_position_target_local(self, frame: int, type_mask: int, position: tuple[float, float, float],
                                  velocity: tuple[float, float, float], accel: tuple[float, float, float],
                                  yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        """SET_POSITION_TARGET_LOCAL_NED. Frames: 1 LOCAL_NED; 7 LOCAL_OFFSET_NED (position relative to
        the vehicle); 8 BODY_NED (position absolute, velocity/acceleration rotated by the heading);
        9 BODY_OFFSET_NED (position offset, velocity and acceleration rotated by the heading).
        Raises SetpointRejected (counted)."""
        try:
            sp = self._resolve_local(frame, type_mask, position, velocity, accel, yaw, yaw_rate)
        except SetpointRejected as exc:
            self._reject(exc)
            raise
        return self._take_trajectory(sp, type_mask)

    def set_position_target_global(self, frame: int, type_mask: int, lat_int: int, lon_int: int, alt_m: float,
                                   velocity: tuple[float, float, float], accel: tuple[float, float, float],
                                   yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        """SET_POSITION_TARGET_GLOBAL_INT. lat/lon in degE7; alt AMSL (frames 0, 5) or relative to home
        (3, 6); terrain frames are refused. Velocity and acceleration are NED. Raises SetpointRejected."""
        try:
            if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
                z = self.home.alt_amsl_m - alt_m
            elif frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
                z = -alt_m
            else:
                raise SetpointRejected(f"frame {frame} not supported for global setpoints")
            if abs(lat_int) > 90e7 or abs(lon_int) > 180e7:
                raise SetpointRejected("lat/lon out of range")
            x, y = self.home.to_local_xy(lat_int * 1e-7, lon_int * 1e-7)
            sp = self._resolve_local(FRAME_LOCAL_NED, type_mask, (x, y, z), velocity, accel, yaw, yaw_rate)
        except SetpointRejected as exc:
            self._reject(exc)
            raise
        return self._take_trajectory(sp, type_mask)

    def _take_trajectory(self, sp: TrajectorySetpoint, type_mask: int) -> TrajectorySetpoint:
        """Take a resolved trajectory setpoint: as the flavour completes it (`_complete_trajectory`), or,
        keep-last, with the vertical part it leaves unspecified kept (an attitude setpoint kept whole)."""
        if self.setpoint_latch == "keep-last" and not _has_vertical(sp):
            if self._offboard_kind == "attitude" and self._attitude_sp is not None:
                self._accept("attitude")
                return sp
            previous = self._trajectory_sp
            if previous is not None:
                sp = TrajectorySetpoint(
                    (sp.position_m[0], sp.position_m[1], previous.position_m[2]),
                    (sp.velocity_mps[0], sp.velocity_mps[1], previous.velocity_mps[2]),
                    (sp.accel_mps2[0], sp.accel_mps2[1], previous.accel_mps2[2]), sp.yaw_rad, sp.yaw_rate_rad_s)
            self._accept_trajectory(sp)
            return sp
        sp, keep_alive = self._complete_trajectory(sp, type_mask)
        self._accept_trajectory(sp, keep_alive)
        return sp

    def _complete_trajectory(self, sp: TrajectorySetpoint, type_mask: int) -> tuple[TrajectorySetpoint, bool]:
        """PX4: an axis with no position, velocity or acceleration makes the setpoint invalid, and the
        position controller's failsafe flies zero velocity on every axis (yaw kept); a frame with none of
        them at all is no keep-alive. Returns (the setpoint flown, whether it refreshes COM_OF_LOSS_T)."""
        axes = [not (math.isnan(sp.position_m[i]) and math.isnan(sp.velocity_mps[i])
                     and math.isnan(sp.accel_mps2[i])) for i in range(3)]
        if all(axes):
            return sp, True
        nan = float("nan")
        failsafe = TrajectorySetpoint((nan, nan, nan), (0.0, 0.0, 0.0), (nan, nan, nan), sp.yaw_rad, sp.yaw_rate_rad_s)
        return failsafe, any(axes)

    def _resolve_local(self, frame: int, type_mask: int, position: tuple[float, float, float],
                       velocity: tuple[float, float, float], accel: tuple[float, float, float],
                       yaw: float, yaw_rate: float) -> TrajectorySetpoint:
        if frame not in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            raise SetpointRejected(f"frame {frame} not supported")
        if type_mask & PT_FORCE and (~type_mask & (PT_AX | PT_AY | PT_AZ)):
            raise SetpointRejected("force setpoints are not supported")
        nan = float("nan")
        pos = [nan if type_mask & b else _check(v, MAX_POSITION_M, "position")
               for b, v in zip((PT_X, PT_Y, PT_Z), position)]
        vel = [nan if type_mask & b else _check(v, MAX_SPEED_MPS, "velocity")
               for b, v in zip((PT_VX, PT_VY, PT_VZ), velocity)]
        acc = [nan if type_mask & b else _check(v, MAX_ACCEL_MPS2, "acceleration")
               for b, v in zip((PT_AX, PT_AY, PT_AZ), accel)]
        yaw_sp = None if type_mask & PT_YAW else _check(yaw, 4 * math.pi, "yaw")
        yaw_rate_sp = None if type_mask & PT_YAW_RATE else _check(yaw_rate, MAX_RATE_RAD_S, "yaw rate")
        if all(math.isnan(v) for v in pos + vel + acc) and yaw_sp is None and yaw_rate_sp is None:
            raise SetpointRejected("type_mask ignores every field")
        s = self.model.state_tuple
        heading = s[8]
        if frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            vel = list(_rot_yaw(heading, (vel[0], vel[1], vel[2])))
            acc = list(_rot_yaw(heading, (acc[0], acc[1], acc[2])))
        if frame == FRAME_BODY_OFFSET_NED:
            pos = list(_rot_yaw(heading, (pos[0], pos[1], pos[2])))
        if frame in (FRAME_LOCAL_OFFSET_NED, FRAME_BODY_OFFSET_NED):
            pos = [p + s[i] for i, p in enumerate(pos)]
        if any(abs(p) > MAX_POSITION_M for p in pos if not math.isnan(p)):
            raise SetpointRejected("position out of range")
        return TrajectorySetpoint((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]),
                                  (acc[0], acc[1], acc[2]), yaw_sp, yaw_rate_sp)

    def _accept_trajectory(self, sp: TrajectorySetpoint, keep_alive: bool = True) -> None:
        previous = self._trajectory_sp
        self._trajectory_sp = sp
        if not self._accept("trajectory", keep_alive) and self.mode is Mode.OFFBOARD:
            self._load_trajectory_reference(sp, previous)

    def _accept(self, kind: str, keep_alive: bool = True) -> bool:
        """Count a valid setpoint of `kind` (a keep-alive refreshes the loss timer); True if it switched an
        active OFFBOARD to that kind (the references were then reloaded from it)."""
        self.setpoints_accepted += 1
        if keep_alive:
            self._last_setpoint_time = self.time_s
        switched = kind != self._offboard_kind
        self._offboard_kind = kind
        if switched and self.mode is Mode.OFFBOARD:
            self._load_offboard_reference()
            return True
        return False

    def _reject(self, exc: SetpointRejected) -> None:
        self.setpoints_rejected += 1
        self.last_reject_reason = str(exc)

    def _enter_offboard(self) -> None:
        self._switch(Mode.OFFBOARD)
        self._load_offboard_reference()

    def _load_offboard_reference(self) -> None:
        s = self.model.state_tuple
        if self._offboard_kind == "attitude" and self._attitude_sp is not None:
            sp = self._attitude_sp
            self._att_ref = ([s[6], s[7], s[8]] if sp.rates_rad_s is not None
                             else [sp.roll_rad, sp.pitch_rad, sp.yaw_rad])
        elif self._trajectory_sp is not None:
            self._pos_ref = [s[0], s[1], s[2]]
            self._yaw_ref = s[8]
            self._load_trajectory_reference(self._trajectory_sp, None)

    def _load_trajectory_reference(self, sp: TrajectorySetpoint, previous: TrajectorySetpoint | None) -> None:
        s = self.model.state_tuple
        for i in range(3):
            if not math.isnan(sp.position_m[i]):
                self._pos_ref[i] = sp.position_m[i]
            elif not math.isnan(sp.velocity_mps[i]):
                was_velocity = (previous is not None and math.isnan(previous.position_m[i])
                                and not math.isnan(previous.velocity_mps[i]))
                if not was_velocity:         # velocity control starts from where the vehicle is
                    self._pos_ref[i] = s[i]
        if sp.yaw_rad is not None:
            self._yaw_ref = sp.yaw_rad
