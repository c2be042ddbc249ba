"""PX4-like autopilot of the simulated bicopter: mode machine, setpoint handling, controller wiring.

No sockets and no MAVLink encoding here: `mavlink_io` decodes messages and calls the methods below; this
module decides what the vehicle does. Everything is in SI units and NED: positions in metres relative to
home (z down, so height = -z), velocities in m/s, accelerations in m/s^2, angles in radians, normalised
thrust 0..1 (as in SET_ATTITUDE_TARGET: u_z = T * u_z_max).

Time is the simulation clock (`model.time_s`), which the real-time loop keeps in step with the wall clock.

Modes (PX4 names and custom_mode numbers, `custom_mode = main << 16 | sub << 24`):
  MANUAL (1), STABILIZED (7), ACRO (5): the throttle stick is collective thrust, attitude level
  (`sim_vehicle.manual`); entering them needs live stick input (PX4's mode requirement).
  ALTCTL (2), POSCTL (3): the throttle stick is a climb rate, centre (or no stick ever) holds altitude;
  POSCTL also holds the horizontal position, ALTCTL levels. Stick input lost for COM_RC_LOSS_T in these
  modes runs NAV_RCL_ACT (1 Hold, 2 Return, 3 Land, anything else Land).
  OFFBOARD (6), AUTO (4) with sub 2 TAKEOFF, 3 LOITER (HOLD), 4 MISSION (`sim_vehicle.mission`), 5 RTL,
  6 LAND.

Controllers: the paper's full-state LQR (`PositionLQR`) for every position mode and for offboard
position/velocity setpoints (a velocity-only axis integrates its position reference, kept within
VELOCITY_REF_WINDOW_M of the vehicle; a vertical acceleration setpoint adds feed-forward on u_z); in
takeoff, reposition and change altitude the height reference follows a trapezoidal velocity profile
(`HeightMove`: accelerate, cruise, brake into the target) with velocity and acceleration feed-forward, so
the vehicle arrives without overshoot (horizontal targets are steps, as before); the
`AttitudeController` for offboard attitude + thrust, for body-rate setpoints (integrated into the attitude
reference) and for acceleration-only setpoints (turned into the thrust vector that gives them). The vertical
position/velocity paths (the LQR's and the climb-rate law) carry the reading's integral action
(`sim_vehicle.integrator`: PX4's velocity integrator, ArduCopter's acceleration-PID I term, each with its
anti-windup), so a steady updraft or a wrong hover estimate does not hold the vehicle off its target.

RTL (PX4 navigator rtl.cpp computeReturnAltitude, rtl_direct.cpp): climbs to the return height if below it
(RTL_RETURN_ALT above home, limited near home by the RTL_CONE_ANG cone inside RTL_MIN_DIST, 2x the distance
inside NAV_ACC_RAD, never a descent), flies home at MPC_XY_CRUISE, descends to RTL_DESCEND_ALT, lands.

Where it differs from PX4 (all visible only in flight behaviour, not in the protocol): HOLD returns to the
point where it was entered (PX4 brakes and holds where it stops); RTL_LAND_DELAY is not modelled (its
default 0: land at once); takeoff climbs at MPC_TKO_SPEED straight up from where it is (param5/6 lat/lon are ignored),
accelerating and braking at MOVE_ACCEL_Z_MPS2 (PX4: jerk-limited at MPC_ACC_UP_MAX);
yaw in SET_POSITION_TARGET_* is absolute in every frame; there is no preflight auto-disarm
(COM_DISARM_PRFLT), only the one after landing (COM_DISARM_LAND; at once in LAND/RTL).

External setpoints (PX4 v1.12+ `src/modules/mavlink/mavlink_receiver.cpp`, read, not copied; see also
`gateway.vehicle.vertical_channel`): SET_ATTITUDE_TARGET builds a fresh setpoint per frame
(`handle_message_set_attitude_target`): type_mask bit 32 takes the thrust from thrust_body[2] (checked
before bit 64), else the scalar thrust, else (thrust ignored) thrust 0; a frame with neither the attitude
nor the roll and pitch rates used is not taken (no setpoint, not a keep-alive). SET_POSITION_TARGET_*
(`handle_message_set_position_target_local_ned` / `_global_int`): NaN in every ignored field; an axis
with no position, velocity or acceleration makes the setpoint invalid and the position controller's
failsafe (`mc_pos_control` `failsafe`) flies zero velocity on every axis; a frame with no position,
velocity or acceleration at all (yaw only) publishes no `offboard_control_mode`, so it does not refresh
the COM_OF_LOSS_T timer. `setpoint_latch = "keep-last"` (`sim-vehicle --setpoint-latch keep-last`) is a
vehicle that differs: whatever a frame leaves unspecified keeps its last value (thrust ignored keeps the
thrust; a frame with no vertical part keeps the vertical setpoint, or the whole attitude setpoint), and
it never times out (no COM_OF_LOSS_T / GUID_TIMEOUT).

Composition (as RotorPy's simulation loop reads: vehicle, controller and world side by side, the loop
stepping each): the plant (`sim_vehicle.plant.Plant`: the model, stepped by the loop) is handed to the
autopilot, which reads its state and returns the virtual inputs of the step (`update()`); the world
(`sim_vehicle.world.SimWorld`: wind, link, noise) acts on the plant and the MAVLink face; `sim_vehicle.loop`
composes them. The autopilot itself is its components, each a module: the mode machine
(`sim_vehicle.modes`), offboard setpoints (`sim_vehicle.setpoints`), the navigator: takeoff, RTL, missions,
goto (`sim_vehicle.navigator`), stick input (`sim_vehicle.sticks`) and control (`sim_vehicle.control`,
with `sim_vehicle.lqr` and `sim_vehicle.integrator`); shared definitions in `sim_vehicle.base`, the
parameter tables in `sim_vehicle.params`.

The ArduCopter flavour (`sim_vehicle.ardupilot.ArduPilotAutopilot`) subclasses `Autopilot`: it reports its
own modes (`mode_name`, `custom_mode`, `base_mode`, `system_status`), brings its parameter table
(`_make_params`; `ParamTable` is the generic part) and overrides the mode-machine hooks
(`_check_setpoint_timeout`, `_check_landed`, `_takeoff_speed_mps`, `_land_speed_mps`, `_rtl_speed_mps`).
"""

from __future__ import annotations

import math

from .base import (
    LANDED_ON_GROUND, MAV_AUTOPILOT_PX4, SETPOINT_LATCHES, AutopilotCore, CommandResult, Home, Mode,
    SetpointRejected, euler_from_quaternion, quaternion_from_euler, wrap_pi,
)
from .control import Control
from .integrator import INTEGRALS
from .lqr import AttitudeController, PositionLQR
from .manual import Sticks
from .mission import MissionItem, MissionStep
from .model import SimConfig
from .modes import ModeMachine
from .navigator import HeightMove, Navigator
from .params import ParamStore, ParamTable
from .plant import Plant
from .setpoints import AttitudeSetpoint, OffboardSetpoints, TrajectorySetpoint
from .sticks import StickInput

__all__ = ["Autopilot", "AutopilotCore", "CommandResult", "Home", "LANDED_ON_GROUND", "Mode", "SETPOINT_LATCHES",
           "SetpointRejected", "euler_from_quaternion", "quaternion_from_euler", "wrap_pi"]


class Autopilot(ModeMachine, OffboardSetpoints, Navigator, StickInput, Control):
    """The simulated vehicle's autopilot: the PX4-like mode machine, setpoints, navigator, sticks and
    control (module docstring), reading the plant's model. `update()` runs one step of `dt` and returns the
    virtual inputs; `step()` also steps the plant (an autopilot flown on its own, as the tests do).

    Messages for the ground station (STATUSTEXT) are queued in `statustexts` as (severity, text);
    severity is MAV_SEVERITY (3 error, 4 warning, 6 info).

    Class attributes describe the protocol differences of a flavour (`sim_vehicle.ardupilot` is the other):
    `flavour` (its --autopilot name), `mav_autopilot` (HEARTBEAT.autopilot), `takeoff_param7_relative` (NAV_TAKEOFF param7 is a height above
    home instead of AMSL), `reposition_in_command_long` (DO_REPOSITION accepted in COMMAND_LONG, not only
    COMMAND_INT), `mission_item0_is_home` (mission item 0 is the home position, as ArduPilot stores it).
    """

    flavour = "px4"
    mav_autopilot = MAV_AUTOPILOT_PX4
    takeoff_param7_relative = False
    reposition_in_command_long = True
    mission_item0_is_home = False

    def __init__(self, config: SimConfig, sysid: int = 1, dt: float = 0.001, plant: Plant | None = None) -> None:
        self.config = config
        self.params_model = config.params
        self.dt = dt
        self.plant = plant if plant is not None else Plant(config.params)   # None: a plant of its own (tests)
        self.model = self.plant.model            # read (state, ground contact), stepped by the loop
        self.position_controller = PositionLQR(config.params)
        self.attitude_controller = AttitudeController(config.params)
        self.home = Home(config.home_lat_deg, config.home_lon_deg, config.home_alt_amsl_m)
        self.hover_thrust = config.params.u_hover / config.params.u_z_max
        self._m_over_b = config.params.mass_kg / config.params.thrust_factor
        self.params: ParamTable = self._make_params(self.hover_thrust, sysid)
        self.mode = Mode.HOLD
        self.armed = False
        self.statustexts: list[tuple[int, str]] = []
        self.setpoints_accepted = 0
        self.setpoints_rejected = 0
        self.last_reject_reason = ""
        self._airborne_since_arm = False
        self._ground_since: float | None = 0.0
        self._last_setpoint_time = -math.inf
        self.setpoint_latch = "autopilot"        # or "keep-last" (module docstring)
        self._attitude_sp: AttitudeSetpoint | None = None
        self._trajectory_sp: TrajectorySetpoint | None = None
        self._offboard_kind: str | None = None   # "attitude" | "trajectory": the last received kind
        self._pos_ref = [0.0, 0.0, 0.0]
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = 0.0
        self._acc_ref = [0.0, 0.0, 0.0]          # acceleration feed-forward of an AUTO move, NED m/s^2
        self._att_ref = [0.0, 0.0, 0.0]
        self._takeoff_target_z = 0.0
        self._move: HeightMove | None = None
        self.sticks = Sticks()
        self._u_z = 0.0                          # the collective u_z the last update() commanded
        self._vz_shaped = 0.0                    # climb-rate control: shaped NED vertical velocity, m/s
        self._climb_until = -math.inf            # climb-rate control ran up to this time (s)
        self._k_z = float(self.position_controller.K[0, 2])
        self._k_vz = float(self.position_controller.K[0, 5])
        p = config.params
        self._kdrag = 0.5 * p.air_density_kgpm3 * p.ref_area_m2 * p.drag_coefficient / p.mass_kg
        self.vertical_integral = INTEGRALS[self.flavour](p.u_z_max, self._m_over_b, p.gravity_mps2,
                                                         self.hover_thrust, self._kdrag,
                                                         -self._k_z / self._m_over_b, -self._k_vz / self._m_over_b)
        self._goto_xy: tuple[float, float] | None = None   # horizontal target the reference flies to
        self._goto_speed = 0.0
        self._rtl_phase = ""                     # climb, return, descend, loiter, land, hold
        self._rtl_loiter_until = 0.0
        self.mission_items: list[MissionItem] = []
        self.mission_current = 0
        self.mission_reached: list[int] = []     # seqs reached, for MISSION_ITEM_REACHED (taken by mavlink_io)
        self._mission_step: MissionStep | None = None
        self._mission_hold_until = math.inf
        self._mission_done = False

    def _make_params(self, hover_thrust: float, sysid: int) -> ParamTable:
        return ParamStore(hover_thrust, sysid)

    def update(self) -> tuple[float, float, float, float]:
        """Advance the mode machine and the controllers by one step of `dt` seconds: the virtual inputs
        (rad^2/s^2) for the plant's next step."""
        self._update_mode_machine()
        integral = self.vertical_integral
        integral.active = False
        u = self._control()
        self._u_z = u[0]                   # for `thrust_setpoint` (what the vehicle reports of its thrust)
        # reset() changes nothing unless the integrator ran since the last one (`moved`) or its value was set
        # from outside (e.g. trimmed before the first step): 0.0 exactly, not -0.0, is the reset value
        if not integral.active and (integral.moved or integral.integral != 0.0
                                    or math.copysign(1.0, integral.integral) < 0.0):
            integral.reset()               # flown without the vertical position/velocity control
        return u

    @property
    def thrust_setpoint(self) -> float:
        """The collective thrust (0..1) the last `update()` commanded, before the motors' lag and the plant's
        thrust factor: what the vehicle reports as its thrust (ATTITUDE_TARGET, VFR_HUD)."""
        return min(max(self._u_z / self.params_model.u_z_max, 0.0), 1.0)

    @property
    def flies_rates(self) -> bool:
        """The attitude loop follows body rates, not an attitude: ACRO, or OFFBOARD body rates without an
        attitude (PX4 then publishes no vehicle_attitude_setpoint, only vehicle_rates_setpoint)."""
        if self.mode is Mode.ACRO:
            return True
        sp = self._attitude_sp
        return (self.mode is Mode.OFFBOARD and self._offboard_kind == "attitude" and sp is not None
                and sp.rates_rad_s is not None)

    def step(self) -> None:
        """`update()`, then the plant's step with its inputs (the autopilot flown on its own)."""
        self.plant.step(self.update(), self.dt)
