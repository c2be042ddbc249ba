"""The mode machine of the simulated autopilot (`ModeMachine`, a component of
`sim_vehicle.autopilot.Autopilot`): the reported mode (HEARTBEAT fields), arming, DO_SET_MODE, the land
detector and its consequences, the offboard loss timeout, and the per-step advance that runs the
navigator's phases (`sim_vehicle.navigator`). PX4 semantics; the ArduCopter flavour overrides the hooks.
"""

from __future__ import annotations


from .base import (
    LANDED_DWELL_S, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING, Mode,
    STICK_THRUST_MODES, STICK_MODES, HOLDING_MODES, CommandResult, ACCEPTED, MODE_FLAG_CUSTOM,
    MODE_FLAG_AUTO, MODE_FLAG_GUIDED, MODE_FLAG_STABILIZE, MODE_FLAG_MANUAL_INPUT, MODE_FLAG_ARMED,
    MAV_STATE_STANDBY, MAV_STATE_ACTIVE, AutopilotCore,
)
from .mission import STEP_LAND

# the modes the per-step code compares with, as module globals: `Mode.X` goes through the enum
# metaclass's attribute lookup (~0.2 us each, on every physics step)
_HOLD = Mode.HOLD
_LAND = Mode.LAND
_MISSION = Mode.MISSION
_OFFBOARD = Mode.OFFBOARD
_RTL = Mode.RTL
_TAKEOFF = Mode.TAKEOFF


class ModeMachine(AutopilotCore):
    """Modes, arming and the per-step mode logic (module docstring)."""

    @property
    def mode_name(self) -> str:
        """Name of the mode the vehicle reports (truth log, status line)."""
        return self.mode.name

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the reported mode."""
        return self.mode.custom_mode

    @property
    def base_mode(self) -> int:
        """HEARTBEAT.base_mode (MAV_MODE_FLAG bits), as PX4 fills it."""
        base = MODE_FLAG_CUSTOM | MODE_FLAG_STABILIZE | MODE_FLAG_GUIDED
        if self.mode.value[0] in (4, 6):
            base |= MODE_FLAG_AUTO
        if self.mode in STICK_MODES:
            base |= MODE_FLAG_MANUAL_INPUT
        if self.armed:
            base |= MODE_FLAG_ARMED
        return base

    @property
    def system_status(self) -> int:
        """HEARTBEAT.system_status (MAV_STATE): ACTIVE when armed, else STANDBY."""
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def decode_custom_mode(self, custom_mode: int) -> tuple[int, int]:
        """SET_MODE.custom_mode as the (param2, param3) of MAV_CMD_DO_SET_MODE: PX4 (main, sub)."""
        return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF

    @property
    def landed(self) -> bool:
        """Land detector: on the ground for at least LANDED_DWELL_S."""
        return self._ground_since is not None and self.time_s - self._ground_since >= LANDED_DWELL_S

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.model.on_ground:
            return LANDED_ON_GROUND
        if self.armed and self.mode is Mode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.armed and self.mode is Mode.LAND:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def arm(self, force: bool = False) -> CommandResult:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM param1 = 1). Refused unless landed, or with `force`."""
        if self.armed:
            return ACCEPTED
        if not force and not self.model.on_ground:
            return self._refuse("Arming denied: vehicle not landed")
        self.armed = True
        self._airborne_since_arm = not self.model.on_ground
        if self.mode in HOLDING_MODES or self.mode in STICK_MODES:
            self._enter_hold_reference()
        self._say(6, "Armed")
        return ACCEPTED

    def disarm(self, force: bool = False) -> CommandResult:
        """Disarm (param1 = 0). Refused in the air unless `force` (then the motors stop: it falls)."""
        if not self.armed:
            return ACCEPTED
        if not force and not self.model.on_ground:
            return self._refuse("Disarming denied: vehicle not landed")
        self._do_disarm("Disarmed")
        return ACCEPTED

    def set_mode(self, main: int, sub: int) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with a PX4 custom mode (param2 main, param3 sub)."""
        mode = Mode.from_px4(main, sub)
        if mode is None:
            return self._refuse(f"Mode change denied: mode {main}/{sub} not supported")
        if mode is self.mode:
            return ACCEPTED
        if mode is Mode.OFFBOARD:
            if not self.offboard_stream_live():
                return self._refuse("Offboard denied: no setpoint stream")
            self._enter_offboard()
            return ACCEPTED
        if mode is Mode.TAKEOFF:
            return self.takeoff(float("nan"))
        if mode is Mode.LAND:
            return self.land()
        if mode is Mode.RTL:
            return self.return_to_launch()
        if mode is Mode.MISSION:
            return self.start_mission()
        if mode in STICK_THRUST_MODES and not self.sticks.live(self.time_s, self._stick_timeout_s()):
            return self._refuse(f"Mode change to {mode.name} denied: no manual control input")
        self._switch(mode)
        self._enter_hold_reference()
        return ACCEPTED

    def _switch(self, mode: Mode) -> None:
        self.mode = mode
        self._cancel_move()
        self._goto_xy = None
        if mode is not Mode.MISSION:
            self._mission_step = None

    def _enter_hold_reference(self) -> None:
        self._cancel_move()
        s = self.model.state_tuple
        self._pos_ref = [s[0], s[1], s[2]]
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = s[8]

    def _do_disarm(self, text: str) -> None:
        self._cancel_move()
        self.armed = False
        self._airborne_since_arm = False
        self._say(6, text)

    def _update_mode_machine(self) -> None:
        model = self.model                         # time_s and on_ground without the properties (every step)
        t = model.time_s
        if model.on_ground:
            if self._ground_since is None:
                self._ground_since = t
        else:
            self._ground_since = None
            if self.armed:
                self._airborne_since_arm = True
        self._check_setpoint_timeout(t)
        if self.sticks.throttle is not None:       # `_check_stick_loss` has nothing to do without a stick
            self._check_stick_loss(t)
        if not self.armed:
            return
        if self._ground_since is not None and self._check_landed(t):   # (it returns False in the air)
            return
        if self._move is not None:
            self._advance_move()
        if self._goto_xy is not None:
            self._advance_goto()
        if self.mode is _TAKEOFF:
            self._advance_takeoff()
        elif self.mode is _LAND:
            self._land_step()
        elif self.mode is _RTL:
            self._advance_rtl()
        elif self.mode is _MISSION:
            self._advance_mission()

    @property
    def _landing(self) -> bool:
        """True in a mode phase that ends on the ground (disarm when landed)."""
        return (self.mode in (_LAND, _RTL)
                or (self.mode is _MISSION and self._mission_step is not None
                    and self._mission_step.kind == STEP_LAND))

    def _check_setpoint_timeout(self, t: float) -> None:
        """PX4: offboard setpoints older than COM_OF_LOSS_T switch OFFBOARD to HOLD (never with keep-last)."""
        if self.setpoint_latch == "keep-last":
            return
        if self.mode is _OFFBOARD and t - self._last_setpoint_time > float(self.params.value("COM_OF_LOSS_T")):
            self._say(4, "Offboard setpoints lost: switching to Hold")
            self._switch(_HOLD)
            self._enter_hold_reference()

    def _check_landed(self, t: float) -> bool:
        """Armed: the land detector's consequences. True if nothing else may run this step (landed after
        a flight). PX4: disarm at once in LAND/RTL, else after COM_DISARM_LAND."""
        if not (self.landed and self._airborne_since_arm):
            return False
        if self._landing:
            self._do_disarm("Landed: disarmed")
            self._switch(Mode.HOLD)
            self._enter_hold_reference()
        elif t - self._ground_since >= LANDED_DWELL_S + float(self.params.value("COM_DISARM_LAND")):
            self._do_disarm("Landed: auto-disarmed")
        return True
