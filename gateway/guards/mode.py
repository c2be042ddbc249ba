"""The `mode` guard: mode changes, judged against the altitude the target mode will fly to.

A mode change moves no setpoint the gateway can clamp, but the mode flies to heights of its own: PX4
AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT, AUTO.RTL to RTL_RETURN_ALT, AUTO.MISSION to its mission items;
ArduCopter RTL to RTL_ALT, AUTO to its mission. So the guard resolves the target mode of SET_MODE (11) and
of the commands the policy gives it (DO_SET_MODE, NAV_RETURN_TO_LAUNCH, MISSION_START,
DO_SET_MISSION_CURRENT, DO_PAUSE_CONTINUE, DO_LAND_START) and asks what that mode flies to (`MODE_TARGETS`):

* "hold": the mode holds or descends from the current height, or obeys setpoints and sticks the other
  guards judge (OFFBOARD/GUIDED, manual and altitude modes): passes;
* a height parameter (`gateway.vehicle.profile.HEIGHT_PARAMS`): passes when the vehicle's value (from its
  own PARAM_VALUE) lies in the band (the safe band shrunk by position_margin); refused while unknown or
  outside, with the reason, so a vehicle that booted with an unsafe value is denied the mode;
* "mission": passes only while the vehicle's mission is one the gateway judged (`mission_judged()`);
* anything else (a mode the table does not know): refused.

A refused command is answered COMMAND_ACK DENIED (`gateway.guards.commands.deny_command`); a refused SET_MODE message
(which has no ack) is dropped with a STATUSTEXT. Mode numbers: PX4 `custom_mode = main << 16 | sub << 24`;
ArduCopter's custom_mode is its mode number. base_mode bit 0 (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) must be set
for custom_mode to mean anything; a base_mode-only change (no custom mode) is refused as not judged.
"""

from __future__ import annotations

import math
from gateway.guards.base import Guard, Inbound, Verdict
from gateway.guards.commands import CMD, Command, deny_command
from gateway.guards.context import GuardContext
from gateway.guards.events import GuardEvent
from gateway.guards.mission import MissionGuard
from gateway.guards.readings import height_band
from gateway.mavlink import messages

HOLD = "hold"
MISSION = "mission"
MODE_FLAG_CUSTOM = messages.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

#: PX4 (main, sub) -> what the mode flies to (sub 0: every sub mode of that main mode not listed).
PX4_MODE_TARGETS: dict[tuple[int, int], str] = {
    (1, 0): HOLD,                # MANUAL (throttle judged by the manual guard)
    (2, 0): HOLD,                # ALTCTL
    (3, 0): HOLD,                # POSCTL
    (5, 0): HOLD,                # ACRO
    (6, 0): HOLD,                # OFFBOARD (setpoints judged)
    (7, 0): HOLD,                # STABILIZED
    (4, 2): "MIS_TAKEOFF_ALT",   # AUTO.TAKEOFF
    (4, 3): HOLD,                # AUTO.LOITER
    (4, 4): MISSION,             # AUTO.MISSION
    (4, 5): "RTL_RETURN_ALT",    # AUTO.RTL
    (4, 6): HOLD,                # AUTO.LAND
    (4, 9): HOLD,                # AUTO.PRECLAND
}
#: ArduCopter mode number -> what it flies to.
ARDUPILOT_MODE_TARGETS: dict[int, str] = {
    0: HOLD,     # STABILIZE
    1: HOLD,     # ACRO
    2: HOLD,     # ALT_HOLD
    3: MISSION,  # AUTO
    4: HOLD,     # GUIDED
    5: HOLD,     # LOITER
    6: "RTL_ALT",  # RTL
    7: HOLD,     # CIRCLE (holds its height)
    9: HOLD,     # LAND
    16: HOLD,    # POSHOLD
    17: HOLD,    # BRAKE
    20: HOLD,    # GUIDED_NOGPS (attitude targets judged)
    21: HOLD,    # SMART_RTL (retraces the judged path)
    27: MISSION,  # AUTO_RTL (the mission's landing sequence)
}
PX4_AUTO, PX4_MISSION, PX4_RTL = 4, 4, 5


class ModeGuard(Guard):
    """The `mode` guard (see the module docstring). mission: the mission guard, which says whether the
    vehicle flies a mission the gateway judged."""

    name = "mode"
    msgids = (messages.SET_MODE,)
    commands = ("DO_SET_MODE", "NAV_RETURN_TO_LAUNCH", "MISSION_START", "DO_SET_MISSION_CURRENT",
                "DO_PAUSE_CONTINUE", "DO_LAND_START", "DO_RETURN_PATH_START")
    vehicle_params = ("RTL_RETURN_ALT", "RTL_DESCEND_ALT", "RTL_ALT", "RTL_ALT_FINAL")

    def __init__(self, ctx: GuardContext, mission: MissionGuard) -> None:
        self.ctx = ctx
        self.state = ctx.state
        self.model = ctx.model
        self.mission = mission

    # ------------------------------------------------------------------ entry points

    def judge(self, frame: Inbound) -> Verdict:
        """SET_MODE (message 11): no ack exists, so a refusal is a drop with a STATUSTEXT."""
        m = messages.unpack(frame.msgid, frame.payload)
        reason = self._refusal(m["base_mode"], m["custom_mode"])
        if not reason:
            return Verdict.pass_()
        return Verdict.deny(reason, GuardEvent(frame.now, "SET_MODE", "mode", "deny", float(m["custom_mode"]),
                                               math.nan, reason, f"mode denied: {reason}"))

    def judge_command(self, cmd: Command, frame: Inbound) -> Verdict:
        """The mode commands (`commands`, COMMAND_LONG / COMMAND_INT)."""
        p = cmd.params
        c = cmd.command
        if c == CMD["DO_SET_MODE"]:
            if not all(math.isfinite(v) for v in p[:3]):
                return deny_command(cmd, frame.now, "mode", math.nan, "mode not finite", self.state)
            reason = self._refusal(int(p[0]), self._custom_mode(p))
        elif c == CMD["NAV_RETURN_TO_LAUNCH"]:
            reason = self._target_refusal("RTL_ALT" if self.model.is_ardupilot else "RTL_RETURN_ALT", "RTL")
        elif c == CMD["DO_PAUSE_CONTINUE"] and p[0] == 0.0:
            reason = ""                                  # pause: hold where it is
        else:                                            # MISSION_START, DO_SET_MISSION_CURRENT, continue, ...
            reason = self._target_refusal(MISSION, cmd.short)
        if not reason:
            return Verdict.pass_()
        return deny_command(cmd, frame.now, "mode", math.nan, reason, self.state)

    # ------------------------------------------------------------------ judging

    def _custom_mode(self, p: tuple[float, ...]) -> int:
        """DO_SET_MODE's custom mode: ArduPilot param2 is the mode number; PX4 param2 main, param3 sub."""
        if self.model.is_ardupilot:
            return int(p[1])
        return (int(p[1]) & 0xFF) << 16 | (int(p[2]) & 0xFF) << 24

    def _refusal(self, base_mode: int, custom_mode: int) -> str:
        """Why switching to (base_mode, custom_mode) is refused ('' if it is not)."""
        if not base_mode & MODE_FLAG_CUSTOM:
            return "base mode only, not judged"
        if self.state.heartbeat is None:
            return "vehicle autopilot unknown"
        if self.model.is_ardupilot:
            target = ARDUPILOT_MODE_TARGETS.get(custom_mode, "")
            label = f"mode {custom_mode}"
        else:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            target = PX4_MODE_TARGETS.get((main, sub)) or PX4_MODE_TARGETS.get((main, 0), "")
            label = f"mode {main}.{sub}"
        if not target:
            return f"{label} not judged"
        return self._target_refusal(target, label)

    def _target_refusal(self, target: str, label: str) -> str:
        if target == HOLD:
            return ""
        if target == MISSION:
            return "" if self.mission.mission_judged() else f"{label}: mission not judged"
        height = self.model.height_m(target)
        if height is None:
            return f"{label}: {target} unknown"
        lo, hi = height_band(self.ctx.filter.config)
        if target == "RTL_ALT" and height == 0.0:
            return ""                                    # ArduPilot RTL_ALT 0: return at the current height
        if not lo <= height <= hi:
            return f"{label}: {target} {height:.1f} m > {hi:.1f} m" if height > hi else \
                f"{label}: {target} {height:.1f} m < {lo:.1f} m"
        return ""
