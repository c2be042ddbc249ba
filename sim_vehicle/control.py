"""The control of the simulated autopilot (`Control`, a component of `sim_vehicle.autopilot.Autopilot`):
the virtual inputs (u_z, u_phi, u_theta, u_psi, rad^2/s^2) for the step, by mode: the paper's full-state
LQR toward the navigator's references with acceleration feed-forward (position modes, offboard
position/velocity), the climb-rate law (altitude stick modes, ArduPilot's climb-rate thrust), the attitude
controller (offboard attitude + thrust, body rates, acceleration-only setpoints, the stick thrust modes),
with the vertical integrator of the reading (`sim_vehicle.integrator`) in the position/velocity paths.
"""

from __future__ import annotations

import math

from .base import (
    VELOCITY_REF_WINDOW_M, MIN_TILT_COS, ZERO_U, Mode, STICK_THRUST_MODES, STICK_CLIMB_MODES, wrap_pi,
    AutopilotCore,
)
from .setpoints import AttitudeSetpoint, TrajectorySetpoint

# the modes the per-step code compares with, as module globals: `Mode.X` goes through the enum
# metaclass's attribute lookup (~0.2 us each, on every physics step)
_OFFBOARD = Mode.OFFBOARD
_TAKEOFF = Mode.TAKEOFF
# the same sets as tuples: membership by identity, without Enum.__hash__ (a Python function) on every step
_STICK_THRUST = tuple(STICK_THRUST_MODES)
_STICK_CLIMB = tuple(STICK_CLIMB_MODES)


class Control(AutopilotCore):
    """The control laws by mode (module docstring)."""

    def _control(self) -> tuple[float, float, float, float]:
        if not self.armed:
            return ZERO_U
        if self.mode is _OFFBOARD:
            if self._offboard_kind == "attitude" and self._attitude_sp is not None:
                return self._attitude_control(self._attitude_sp)
            if self._trajectory_sp is not None:
                return self._trajectory_control(self._trajectory_sp)
        if self.mode in _STICK_THRUST:
            return self._stick_thrust_control()
        if self.mode in _STICK_CLIMB:
            return self._stick_climb_control()
        climbing = self._move is not None and self._move.sign < 0
        if self.model.on_ground and self.mode is not _TAKEOFF and not climbing:
            return ZERO_U               # idle on the ground (spun up, no lift)
        return self._position_control(self._acc_ref[2])

    def _stick_thrust_control(self) -> tuple[float, float, float, float]:
        """Thrust modes: level attitude, heading held, the stick's collective thrust."""
        thrust = self._stick_thrust()
        if self.model.on_ground and thrust <= self.hover_thrust:
            return ZERO_U
        return self._level_thrust_control(thrust)

    def _level_thrust_control(self, thrust: float) -> tuple[float, float, float, float]:
        return self.attitude_controller.control_floats(self.model.state_tuple, 0.0, 0.0, self._yaw_ref, thrust)

    def _stick_climb_control(self) -> tuple[float, float, float, float]:
        """Altitude modes: the stick's climb rate; POSCTL (LOITER) holds the horizontal position, ALTCTL
        (ALT_HOLD) levels."""
        climb, accel = self._stick_climb_rate()
        s = self.model.state_tuple
        if self.model.on_ground and climb <= 0.0:
            self._climb_until = -math.inf
            self._pos_ref[2] = min(s[2], 0.0)
            return ZERO_U
        u_z = self._climb_u_z(climb, accel)
        if self.mode is Mode.POSCTL:
            _, u_phi, u_theta, u_psi = self.position_controller.control_floats(
                s, [self._pos_ref[0], self._pos_ref[1], s[2]], self._yaw_ref, [0.0, 0.0, s[5]])
        else:
            _, u_phi, u_theta, u_psi = self.attitude_controller.control_floats(s, 0.0, 0.0, self._yaw_ref, 0.0)
        return u_z, u_phi, u_theta, u_psi

    def _climb_u_z(self, climb_mps: float, accel_mps2: float) -> float:
        """u_z flying climb rate `climb_mps` (up); (re)starting from the vehicle's height and speed."""
        model = self.model
        s = model.state_tuple
        t = model.time_s                          # (`time_s`, without the property)
        if t - self._climb_until > 1.5 * self.dt:
            self._pos_ref[2] = s[2]
            self._vz_shaped = s[5]
        self._climb_until = t
        return self._climb_rate_u_z(-climb_mps, accel_mps2)

    def _climb_rate_u_z(self, vz_target: float, accel_mps2: float) -> float:
        """u_z (rad^2/s^2) flying NED vertical velocity `vz_target` (m/s): the reference velocity slews at
        `accel_mps2`, the reference height integrates it (kept within VELOCITY_REF_WINDOW_M of the
        vehicle), the paper's LQR vertical gains close the loop around drag and acceleration
        feed-forward, divided by the tilt cosine."""
        s = self.model.state_tuple
        dt = self.dt
        step = accel_mps2 * dt
        dv = max(-step, min(step, vz_target - self._vz_shaped))
        self._vz_shaped += dv
        vz_ref = self._vz_shaped
        lo, hi = s[2] - VELOCITY_REF_WINDOW_M, s[2] + VELOCITY_REF_WINDOW_M
        self._pos_ref[2] = min(hi, max(lo, self._pos_ref[2] + vz_ref * dt))
        accel_up = self.params_model.gravity_mps2 - self._kdrag * abs(vz_ref) * vz_ref - dv / dt
        u = (self._m_over_b * accel_up - self._k_z * (s[2] - self._pos_ref[2]) - self._k_vz * (s[5] - vz_ref))
        u /= max(math.cos(s[6]) * math.cos(s[7]), MIN_TILT_COS)
        return u + self.vertical_integral.correction(u, s, self._pos_ref[2], vz_ref, dt, self.model.on_ground)

    def _position_control(self, accel_down_ff: float) -> tuple[float, float, float, float]:
        """The paper's LQR toward the position/velocity references, plus a vertical acceleration
        feed-forward (m/s^2, NED down) on u_z."""
        u_z, u_phi, u_theta, u_psi = self.position_controller.control_floats(
            self.model.state_tuple, self._pos_ref, self._yaw_ref, self._vel_ref)
        if accel_down_ff:
            u_z -= self._m_over_b * accel_down_ff
        u_z += self.vertical_integral.correction(u_z, self.model.state_tuple, self._pos_ref[2], self._vel_ref[2],
                                                 self.dt, self.model.on_ground)
        return u_z, u_phi, u_theta, u_psi

    def _attitude_reference(self, sp: AttitudeSetpoint) -> list[float]:
        """The attitude reference (roll, pitch, yaw, rad), advanced by the setpoint's body rates if any."""
        ref = self._att_ref
        if sp.rates_rad_s is not None:
            for i in range(3):
                ref[i] += sp.rates_rad_s[i] * self.dt
        return ref

    def _attitude_control(self, sp: AttitudeSetpoint) -> tuple[float, float, float, float]:
        ref = self._att_ref                        # `_attitude_reference(sp)`, inline (every physics step)
        rates = sp.rates_rad_s
        if rates is not None:
            dt = self.dt
            for i in range(3):
                ref[i] += rates[i] * dt
        controller = self.attitude_controller
        if controller.compiled is not None:       # `control_floats`, without its call (every physics step)
            return controller.compiled(self.model.state_tuple, ref[0], ref[1], ref[2], sp.thrust)
        return controller.control_floats(self.model.state_tuple, ref[0], ref[1], ref[2], sp.thrust)

    def _trajectory_control(self, sp: TrajectorySetpoint) -> tuple[float, float, float, float]:
        s = self.model.state_tuple
        pos_set, vel_set, acc = sp.controlled
        if sp.yaw_rate_rad_s is not None and sp.yaw_rad is None:
            self._yaw_ref = wrap_pi(self._yaw_ref + sp.yaw_rate_rad_s * self.dt)
        if not any(pos_set) and not any(vel_set):
            return self._acceleration_control(acc)
        for i in range(3):
            if vel_set[i]:
                self._vel_ref[i] = sp.velocity_mps[i]
                if not pos_set[i]:
                    lo, hi = s[i] - VELOCITY_REF_WINDOW_M, s[i] + VELOCITY_REF_WINDOW_M
                    self._pos_ref[i] = min(hi, max(lo, self._pos_ref[i] + sp.velocity_mps[i] * self.dt))
            else:
                self._vel_ref[i] = 0.0
        return self._position_control(acc[2])

    def _acceleration_control(self, accel_ned: tuple[float, ...]) -> tuple[float, float, float, float]:
        """Acceleration-only setpoint: the thrust vector that gives it, flown by the attitude controller."""
        p = self.params_model
        # Body z axis (down) must point along g e3 - a; expressed in the heading frame.
        tx, ty, tz = -accel_ned[0], -accel_ned[1], p.gravity_mps2 - accel_ned[2]
        c, si = math.cos(self._yaw_ref), math.sin(self._yaw_ref)
        tx, ty = c * tx + si * ty, -si * tx + c * ty
        tz = max(tz, 0.1)
        norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        roll = math.asin(max(-1.0, min(1.0, -ty / norm)))
        pitch = math.atan2(tx, tz)
        thrust = min(1.0, self._m_over_b * norm / p.u_z_max)
        return self.attitude_controller.control_floats(self.model.state_tuple, roll, pitch, self._yaw_ref, thrust)
