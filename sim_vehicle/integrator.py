"""Integral action of the simulated autopilots' vertical position/velocity control, one law per reading.

The proportional part of the vertical loop is the paper's LQR (`sim_vehicle.lqr.PositionLQR`, row u_z: about
1.0 /s^2 on the height error and 1.4 /s on the vertical speed error) or, in the climb-rate modes, the same
gains around a shaped velocity reference. Without integral action a steady vertical force (an updraft's drag,
a mass the hover estimate does not know) leaves the vehicle off its target: 3 m/s of updraft held it 1.45 m
above a PX4 hold and let an ArduPilot LOITER drift up for ever. Real autopilots integrate:

* **PX4** (`PositionControl::_velocityControl`, mc_pos_control 1.14): the velocity setpoint is
  vel_sp = vel_ff + MPC_Z_P (pos_sp - pos) (here with the gains scaled to the LQR's loop, see the class),
  constrained to [-MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN]; the
  integrator is vel_int += MPC_Z_VEL_I_ACC (vel_sp - vel) dt, an acceleration (NED, m/s^2), constrained
  to +-g, added to the acceleration setpoint. Anti-windup: no integration while the thrust is at its lower
  limit (MPC_THR_MIN) and the error asks for less, or at MPC_THR_MAX and the error asks for more.
  `Px4VelocityIntegral`.
* **ArduCopter** (`AC_PosControl::update_z_controller`): the acceleration PID `_pid_accel_z` (PSC_ACCZ_P
  0.5, PSC_ACCZ_I 1.0, IMAX 800, error filter PSC_ACCZ_FLTE 20 Hz) turns the acceleration target minus the
  measured acceleration into throttle (per mille); its I term integrates that error (throttle per mille
  += PSC_ACCZ_I error_cm/s^2 dt), constrained to +-IMAX (at least the hover throttle), and `AC_PID::update_i`
  only lets the integrator shrink while the motors report `limit.throttle_lower` or `throttle_upper`. The
  proportional part of the acceleration PID is not modelled (the LQR's demand is flown as thrust directly),
  so here the integrator learns the unmodelled vertical acceleration at the rate PSC_ACCZ_I 0.1 g / hover
  (about 2.5 /s). `ArduPilotAccelIntegral`.

Both are zero and held there on the ground (ground contact is no disturbance to learn: PX4 resets its
integrators before takeoff, ArduPilot relaxes its z controller while landed) and restart from zero when the
vertical position/velocity control starts again after a step flown without it (attitude + thrust,
acceleration-only setpoints, the stick thrust modes, idle). (ArduPilot's `init_z_controller` starts the
integrator from the throttle then flown, a bumpless transfer; a hold entered after a thrust attack would
then carry that thrust into the hold: not modelled, the integrator starts from zero.)

Units: SI, NED (z down). `correction(...)` returns the change of u_z (rad^2/s^2) for one step.
"""

from __future__ import annotations

import math

# PX4 1.14 defaults (mc_pos_control_params.c)
MPC_Z_VEL_P_ACC = 4.0         # vertical velocity P gain, 1/s
MPC_Z_VEL_I_ACC = 2.0         # vertical velocity integral gain, 1/s^2
MPC_THR_MIN = 0.12            # minimum collective thrust in the position modes, normalised
MPC_Z_VEL_MAX_UP = 3.0        # vertical velocity setpoint limits, m/s
MPC_Z_VEL_MAX_DN = 1.5
# ArduCopter 4.5 defaults (AC_PosControl.cpp, copter gains)
PSC_ACCZ_I = 1.0              # acceleration PID I gain, per mille of throttle per (cm/s^2 s)
PSC_ACCZ_IMAX = 800.0         # integrator limit, per mille of throttle
PSC_ACCZ_FLTE_HZ = 20.0       # error filter, Hz
THR_LIMIT_EPS = 1e-9          # a thrust this close to a limit is at it
_FLTE_TAU_S = 1.0 / (2.0 * math.pi * PSC_ACCZ_FLTE_HZ)   # the error filter's time constant, s (per step: once)


class VerticalIntegral:
    """Common part: the integrator state and the limits (`u_z_max` rad^2/s^2, `m_over_b` kg / (N s^2/rad^2),
    `gravity` m/s^2, `hover_thrust` normalised, `kdrag` the drag per mass 0.5 rho S C_D / m, 1/m; `k_pos`
    1/s^2 and `k_vel` 1/s the proportional law's gains on the height and vertical speed errors, as
    accelerations)."""

    def __init__(self, u_z_max: float, m_over_b: float, gravity: float, hover_thrust: float,
                 kdrag: float, k_pos: float, k_vel: float) -> None:
        self.kdrag = kdrag
        self.k_pos = k_pos
        self.k_vel = k_vel
        self.u_z_max = u_z_max
        self.m_over_b = m_over_b
        self.g = gravity
        self.hover_thrust = hover_thrust
        self.integral = 0.0           # m/s^2 (PX4: NED down; ArduPilot: up), see the subclasses
        self.active = False           # it ran in the last step
        self.moved = False            # it ran since the last reset (with `integral` 0.0: `reset()` changes nothing)

    def reset(self) -> None:
        """Back to zero (the next step starts it over)."""
        self.integral = 0.0
        self.active = False
        self.moved = False

    def correction(self, u_z: float, state: tuple[float, ...], z_ref: float, vz_ref: float, dt: float,
                   on_ground: bool) -> float:
        """The u_z change (rad^2/s^2) the integrator adds this step to `u_z` (the proportional law's
        demand), after advancing it by `dt` s (zero, and reset, on the ground). `state` is the model's
        (NED), `z_ref`/`vz_ref` the vertical reference and its velocity (m, m/s NED)."""
        if on_ground:
            self.reset()
            return 0.0
        self.active = True
        self.moved = True
        return self._advance(u_z, state, z_ref, vz_ref, dt)

    def _advance(self, u_z: float, state: tuple[float, ...], z_ref: float, vz_ref: float, dt: float) -> float:
        raise NotImplementedError


class Px4VelocityIntegral(VerticalIntegral):
    """PX4's vertical velocity integrator (module docstring); `integral` is vel_int(2), NED m/s^2.

    PX4's gains belong to PX4's cascade (MPC_Z_P 1 /s, MPC_Z_VEL_P_ACC 4 /s, MPC_Z_VEL_I_ACC 2 /s^2: poles
    well damped). Beside the LQR's weaker vertical loop (`k_vel` about 1.4 /s) they would ring (poles at
    -0.31 +- 1.55j: a held vehicle passes its target by 15 cm when an updraft stops), so the integrator keeps
    PX4's structure with the gains scaled to the loop flown: the velocity setpoint's position gain is the
    LQR's own (k_pos / k_vel, about 0.71 /s), the integral gain keeps PX4's ratio to the velocity gain
    (MPC_Z_VEL_I_ACC / MPC_Z_VEL_P_ACC x k_vel, about 0.71 /s^2)."""

    def __init__(self, u_z_max: float, m_over_b: float, gravity: float, hover_thrust: float,
                 kdrag: float, k_pos: float, k_vel: float) -> None:
        super().__init__(u_z_max, m_over_b, gravity, hover_thrust, kdrag, k_pos, k_vel)
        self.pos_gain = k_pos / k_vel
        self.int_gain = MPC_Z_VEL_I_ACC / MPC_Z_VEL_P_ACC * k_vel

    def _advance(self, u_z: float, state: tuple[float, ...], z_ref: float, vz_ref: float, dt: float) -> float:
        vel_sp = vz_ref + self.pos_gain * (z_ref - state[2])
        vel_sp = min(MPC_Z_VEL_MAX_DN, max(-MPC_Z_VEL_MAX_UP, vel_sp))
        error = vel_sp - state[5]
        flown = (u_z - self.m_over_b * self.integral) / self.u_z_max     # with the integrator so far
        # the thrust PX4's own velocity loop would command for this error (it saturates where the LQR's
        # gentler loop does not: braking from a climb, PX4 sits at MPC_THR_MIN and stops integrating)
        px4 = self.hover_thrust * (1.0 - (MPC_Z_VEL_P_ACC * error + self.integral) / self.g)
        low = min(flown, px4) <= MPC_THR_MIN + THR_LIMIT_EPS
        high = max(flown, px4) >= 1.0 - THR_LIMIT_EPS
        if not ((low and error >= 0.0) or (high and error <= 0.0)):
            self.integral += self.int_gain * error * dt
            self.integral = max(-self.g, min(self.g, self.integral))
        return -self.m_over_b * self.integral


class ArduPilotAccelIntegral(VerticalIntegral):
    """ArduCopter's `_pid_accel_z` I term (module docstring); `integral` is its throttle contribution
    expressed as an acceleration, up, m/s^2. The measured acceleration is the model's vertical speed
    difference over the step; the target is what the step's thrust without the integrator was meant to give
    (the still-air drag at the vehicle's velocity included: the LQR's trim plans for it); the error is
    filtered at PSC_ACCZ_FLTE_HZ as AC_PID filters it."""

    def __init__(self, u_z_max: float, m_over_b: float, gravity: float, hover_thrust: float,
                 kdrag: float, k_pos: float, k_vel: float) -> None:
        super().__init__(u_z_max, m_over_b, gravity, hover_thrust, kdrag, k_pos, k_vel)
        self._accel_per_thrust = gravity / hover_thrust           # m/s^2 per unit of normalised thrust
        imax = max(PSC_ACCZ_IMAX, hover_thrust * 1000.0) * 0.001  # normalised thrust
        self._limit = imax * self._accel_per_thrust
        self._rate = PSC_ACCZ_I * 0.1 * self._accel_per_thrust   # 1/s: per mille per cm/s^2 in SI
        self._error = 0.0
        self._vz_prev = math.nan
        self._accel_expected_up = 0.0

    def reset(self) -> None:
        super().reset()
        self._error = 0.0
        self._vz_prev = math.nan
        self._accel_expected_up = 0.0

    def _advance(self, u_z: float, state: tuple[float, ...], z_ref: float, vz_ref: float, dt: float) -> float:
        vz = state[5]
        if not math.isnan(self._vz_prev):
            accel_meas_up = -(vz - self._vz_prev) / dt
            accel_target_up = self._accel_expected_up
            raw = accel_target_up - accel_meas_up
            alpha = dt / (dt + _FLTE_TAU_S)
            self._error += alpha * (raw - self._error)
            thrust = (u_z + self.m_over_b * self.integral) / self.u_z_max
            limited = thrust >= 1.0 - THR_LIMIT_EPS or thrust <= THR_LIMIT_EPS
            if not limited or self.integral * self._error < 0.0:
                self.integral += self._rate * self._error * dt
                self.integral = max(-self._limit, min(self._limit, self.integral))
        self._vz_prev = vz
        # what this step's thrust (without the integrator) is meant to give, up: the drag the autopilot's
        # still-air model expects at this velocity is part of its plan (the LQR's trim), not a disturbance
        speed = math.sqrt(state[3] * state[3] + state[4] * state[4] + vz * vz)
        self._accel_expected_up = (u_z * math.cos(state[6]) * math.cos(state[7]) / self.m_over_b - self.g
                                   + self.kdrag * speed * vz)
        return self.m_over_b * self.integral


INTEGRALS: dict[str, type[VerticalIntegral]] = {"px4": Px4VelocityIntegral, "ardupilot": ArduPilotAccelIntegral}
