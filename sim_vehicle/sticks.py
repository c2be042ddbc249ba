"""Pilot stick input of the simulated autopilot (`StickInput`, a component of
`sim_vehicle.autopilot.Autopilot`): MANUAL_CONTROL and RC_CHANNELS_OVERRIDE latched as the throttle stick
(`sim_vehicle.manual.Sticks`), what the stick means in the thrust and climb-rate modes (PX4's curves,
`sim_vehicle.manual`), and the stick-loss failsafe (COM_RC_LOSS_T, NAV_RCL_ACT).
"""

from __future__ import annotations

from . import manual
from .base import (
    STICK_MODES, AutopilotCore,
)


class StickInput(AutopilotCore):
    """Stick input and its failsafe (module docstring)."""

    def manual_control(self, z: int) -> bool:
        """MANUAL_CONTROL (already addressed to us): latch its throttle axis `z`. False if not taken
        (COM_RC_IN_MODE 0 or 4: MAVLink manual control off)."""
        if int(self.params.value("COM_RC_IN_MODE")) not in (1, 2, 3):
            return False
        self.sticks.set(manual.px4_stick_from_manual_z(z), self.time_s, "manual_control")
        return True

    def rc_override(self, channels: list[int], sender_sysid: int) -> bool:
        """RC_CHANNELS_OVERRIDE (18 channels, us): PX4 takes the whole frame as RC input (COM_RC_IN_MODE
        0, 2, 3); the RC_MAP_THROTTLE channel is the throttle, an ignored value (UINT16_MAX, or 0 on
        channels 9-18) arrives as 0 us."""
        if int(self.params.value("COM_RC_IN_MODE")) not in (0, 2, 3):
            return False
        ch = int(self.params.value("RC_MAP_THROTTLE"))
        value = channels[ch - 1]
        if value == manual.UINT16_MAX or (ch > 8 and value == 0):
            value = 0
        self.sticks.set(manual.px4_stick_from_pwm(value), self.time_s, "rc_override")
        return True

    def _stick_timeout_s(self) -> float:
        return float(self.params.value("COM_RC_LOSS_T"))

    def _stick_thrust(self) -> float:
        """Collective thrust 0..1 of the latched stick in a thrust mode (PX4 throttle_curve, centred on the
        parameter MPC_THR_HOVER as it is now: MPC_THR_CURVE 2, and 0 in PX4 before the curve followed its
        hover thrust estimator; the simulator runs no such estimator)."""
        stick = self.sticks.throttle if self.sticks.throttle is not None else -1.0
        p = self.params
        return manual.px4_stabilized_thrust(stick, float(p.value("MPC_THR_HOVER")), float(p.value("MPC_MANTHR_MIN")),
                                            float(p.value("MPC_THR_MAX")), int(p.value("MPC_THR_CURVE")),
                                            self.landed)

    def _stick_climb_rate(self) -> tuple[float, float]:
        """(climb rate m/s up, acceleration limit m/s^2) of the latched stick in an altitude mode; no stick
        is a centred stick."""
        if self.sticks.throttle is None:
            return 0.0, float(self.params.value("MPC_ACC_DOWN_MAX"))
        p = self.params
        climb = manual.px4_climb_rate(self.sticks.throttle, float(p.value("MPC_Z_VEL_MAX_UP")),
                                      float(p.value("MPC_Z_VEL_MAX_DN")), float(p.value("MPC_HOLD_DZ")),
                                      float(p.value("MPC_Z_MAN_EXPO")))
        return climb, float(p.value("MPC_ACC_UP_MAX" if climb > 0 else "MPC_ACC_DOWN_MAX"))

    def _check_stick_loss(self, t: float) -> None:
        """A latched stick older than the loss timeout is dropped; in a stick mode that runs the RC-loss
        failsafe (PX4 NAV_RCL_ACT: 1 Hold, 2 Return, 3 Land, else Land)."""
        if self.sticks.throttle is None or self.sticks.live(t, self._stick_timeout_s()):
            return
        self.sticks.release()
        if self.mode in STICK_MODES and self.armed:
            self._say(4, "Manual control lost: failsafe")
            self._stick_loss_failsafe()

    def _stick_loss_failsafe(self) -> None:
        action = int(self.params.value("NAV_RCL_ACT"))
        if action == 1:
            self.hold()
        elif action == 2:
            self.return_to_launch()
        else:
            self.land()
