"""The navigator of the simulated autopilot (`Navigator`, a component of
`sim_vehicle.autopilot.Autopilot`): takeoff, land, hold, reposition, change altitude, RTL (PX4 rtl.cpp's
return height and phases), missions (`sim_vehicle.mission`) and the horizontal goto they fly, and the
AUTO height moves (`HeightMove`: a trapezoidal velocity profile with velocity and acceleration
feed-forward). It moves the references (`_pos_ref`, `_vel_ref`, `_acc_ref`) that `sim_vehicle.control`
flies; the rules are in `sim_vehicle.autopilot`'s module docstring.
"""

from __future__ import annotations

import math

from .base import (
    MOVE_ACCEL_Z_MPS2, MOVE_SPEED_UP_MPS, MOVE_SPEED_DOWN_MPS, ALT_ACCEPT_M, MAX_POSITION_M, FRAME_GLOBAL,
    FRAME_LOCAL_NED, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT, Mode,
    CommandResult, ACCEPTED, AutopilotCore,
)
from .mission import (CMD_NAV_TAKEOFF, MissionItem, MissionStep, STEP_LAND, STEP_SKIP, STEP_TAKEOFF,
                      resolve_step)

class HeightMove:
    """A vertical move of the height reference from `start_z` to `target_z` (NED, m) that stops exactly at
    the target: a trapezoidal velocity profile, accelerating from rest at `accel_mps2` up to `speed_mps`
    and braking at `accel_mps2` on the braking curve v = sqrt(2 a d) (d: distance left).

    `advance(dt)` steps it; `z`, `vz` and `az` are the reference and its velocity and acceleration
    feed-forwards (NED, down positive).
    """

    def __init__(self, start_z: float, target_z: float, speed_mps: float, accel_mps2: float) -> None:
        self.start_z = start_z
        self.target_z = target_z
        self.length = abs(target_z - start_z)
        self.sign = 1.0 if target_z >= start_z else -1.0
        self.speed = speed_mps
        self.accel_limit = accel_mps2
        self.s = 0.0                  # distance travelled, m
        self.v = 0.0                  # speed, m/s
        self.a = 0.0                  # acceleration in the last step, m/s^2
        self.done = self.length == 0.0

    def advance(self, dt: float) -> bool:
        """One step of `dt` s; True once the reference has arrived (at rest at the target)."""
        if self.done:
            self.a = 0.0
            return True
        left = self.length - self.s
        v_goal = min(self.speed, math.sqrt(2.0 * self.accel_limit * left))
        step = self.accel_limit * dt
        v_new = self.v + max(-step, min(step, v_goal - self.v))
        if self.s + v_new * dt >= self.length or (v_new <= step and left <= step * dt):
            self.s, self.v, self.a, self.done = self.length, 0.0, 0.0, True     # arrived (v_new ~ 0 here)
            return True
        self.a = (v_new - self.v) / dt
        self.v = v_new
        self.s += v_new * dt
        return False

    @property
    def z(self) -> float:
        return self.target_z if self.done else self.start_z + self.sign * self.s

    @property
    def vz(self) -> float:
        return self.sign * self.v

    @property
    def az(self) -> float:
        return self.sign * self.a



class Navigator(AutopilotCore):
    """Takeoff, landing, RTL, missions, goto and height moves (module docstring)."""

    def takeoff(self, alt_amsl_m: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF: climb to `alt_amsl_m` (NaN: MIS_TAKEOFF_ALT above home), then HOLD."""
        if not self.armed:
            return self._refuse("Takeoff denied: disarmed")
        if math.isnan(alt_amsl_m):
            height = float(self.params.value("MIS_TAKEOFF_ALT"))
        elif not math.isfinite(alt_amsl_m):
            return self._refuse("Takeoff denied: altitude not finite")
        else:
            height = alt_amsl_m - self.home.alt_amsl_m
        if not 0.0 < height <= 1000.0:
            return self._refuse(f"Takeoff denied: height {height:.1f} m above home out of range")
        s = self.model.state_tuple
        self._pos_ref = [s[0], s[1], min(s[2], 0.0)]
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = s[8]
        self._takeoff_target_z = -height
        self._switch(Mode.TAKEOFF)
        if self._pos_ref[2] > -height:
            self._start_height_move(-height, self._takeoff_speed_mps())
        self._say(6, f"Takeoff to {height:.1f} m")
        return ACCEPTED

    def land(self) -> CommandResult:
        """MAV_CMD_NAV_LAND / AUTO.LAND: descend at MPC_LAND_SPEED here, disarm on touchdown."""
        self._enter_hold_reference()
        self._switch(Mode.LAND)
        return ACCEPTED

    def return_to_launch(self) -> CommandResult:
        """AUTO.RTL: climb to `_rtl_return_height_m` if below it, fly home (`_rtl_speed_mps`), descend to
        `_rtl_descend_height_m`, wait `_rtl_loiter_s`, then land (or hold, if `_rtl_lands` says not)."""
        if not self.armed:
            return self._refuse("RTL denied: disarmed")
        self._enter_hold_reference()
        self._switch(Mode.RTL)
        target = self._rtl_return_height_m()
        if target > self.height_m + 0.05:
            self._start_height_move(-target, self._climb_speed_mps())
        self._rtl_phase = "climb"
        self._say(6, f"Return: at {max(target, self.height_m):.1f} m")
        return ACCEPTED

    def _rtl_return_height_m(self) -> float:
        """PX4 RTL::computeReturnAltitude (home is the destination): RTL_RETURN_ALT; with RTL_CONE_ANG > 0,
        inside NAV_ACC_RAD 2x the distance, inside RTL_MIN_DIST the cone, else at least 2 x NAV_ACC_RAD
        (capped at RTL_RETURN_ALT); never below the current height."""
        s = self.model.state_tuple
        dist = math.hypot(s[0], s[1])
        ret = float(self.params.value("RTL_RETURN_ALT"))
        cone = float(self.params.value("RTL_CONE_ANG"))
        acc = float(self.params.value("NAV_ACC_RAD"))
        height = ret
        if cone > 0:
            if dist <= acc:
                height = 2.0 * dist
            else:
                if dist <= float(self.params.value("RTL_MIN_DIST")):
                    height = min(dist / math.tan(math.radians(min(89.0, max(1.0, cone)))), height)
                height = min(max(height, 2.0 * acc), ret)
        return max(height, self.height_m)

    def _rtl_descend_height_m(self) -> float:
        """PX4: RTL_DESCEND_ALT above home (no climb if lower)."""
        return min(float(self.params.value("RTL_DESCEND_ALT")), self.height_m)

    def _rtl_loiter_s(self) -> float:
        """Wait at home before the final phase (PX4: RTL_LAND_DELAY, not modelled: 0)."""
        return 0.0

    def _rtl_lands(self) -> bool:
        """True if RTL ends with a landing (PX4: always)."""
        return True

    def _climb_speed_mps(self) -> float:
        """AUTO climb speed (PX4 MPC_Z_V_AUTO_UP)."""
        return MOVE_SPEED_UP_MPS

    def _descent_speed_mps(self) -> float:
        """AUTO descent speed (PX4 MPC_Z_V_AUTO_DN)."""
        return MOVE_SPEED_DOWN_MPS

    def hold(self) -> CommandResult:
        """AUTO.LOITER at the current position (MAV_CMD_NAV_LOITER_UNLIM, DO_SET_MODE HOLD)."""
        self._switch(Mode.HOLD)
        self._enter_hold_reference()
        return ACCEPTED

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, yaw_rad: float,
                   flags: int = 0) -> CommandResult:
        """MAV_CMD_DO_REPOSITION: HOLD at a new point; NaN fields keep the current value. `flags`
        (param2, MAV_DO_REPOSITION_FLAGS) are not used by PX4."""
        if not self.armed or self.model.on_ground:
            return self._refuse("Reposition denied: not flying")
        target = self._reposition_target(lat_deg, lon_deg, alt_amsl_m, yaw_rad)
        if isinstance(target, CommandResult):
            return target
        self._switch(Mode.HOLD)
        self._pos_ref = target
        self._vel_ref = [0.0, 0.0, 0.0]
        self._yaw_ref = self.model.state_tuple[8] if math.isnan(yaw_rad) else float(yaw_rad)
        self._start_height_move(target[2])
        return ACCEPTED

    def _reposition_target(self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
                           yaw_rad: float) -> list[float] | CommandResult:
        """A DO_REPOSITION's local NED target: NaN fields keep the current position, lat/lon and AMSL
        altitude are taken relative to home; a refusal for an infinite value or a target too far out."""
        if any(math.isinf(v) for v in (lat_deg, lon_deg, alt_amsl_m, yaw_rad)):
            return self._refuse("Reposition denied: value not finite")
        s = self.model.state_tuple
        target = [s[0], s[1], s[2]]
        if not (math.isnan(lat_deg) or math.isnan(lon_deg)):
            target[0], target[1] = self.home.to_local_xy(lat_deg, lon_deg)
        if not math.isnan(alt_amsl_m):
            target[2] = self.home.alt_amsl_m - alt_amsl_m
        if any(abs(v) > MAX_POSITION_M for v in target):
            return self._refuse("Reposition denied: target too far")
        return target

    def change_altitude(self, altitude_m: float, frame: int) -> CommandResult:
        """MAV_CMD_DO_CHANGE_ALTITUDE (frame 0/5 AMSL, 1/3/6 relative to home) while holding."""
        if self.mode not in (Mode.HOLD, Mode.POSCTL) or not self.armed or self.model.on_ground:
            return self._refuse("Change altitude denied: not holding in flight")
        if not math.isfinite(altitude_m):
            return self._refuse("Change altitude denied: value not finite")
        if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
            z = self.home.alt_amsl_m - altitude_m
        elif frame in (FRAME_LOCAL_NED, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            z = -altitude_m
        else:
            return self._refuse(f"Change altitude denied: frame {frame} not supported")
        if abs(z) > MAX_POSITION_M:
            return self._refuse("Change altitude denied: out of range")
        self._start_height_move(z)
        return ACCEPTED

    def guided_change_altitude(self, alt_amsl_m: float, rate_mps: float) -> CommandResult:
        """MAV_CMD_GUIDED_CHANGE_ALTITUDE (43001, ArduPilot's dialect): PX4 does not take it."""
        return CommandResult(False, "GUIDED_CHANGE_ALTITUDE not supported", unsupported=True)

    def _move_accel_z_mps2(self) -> float:
        return MOVE_ACCEL_Z_MPS2

    def _start_height_move(self, target_z: float, speed_mps: float | None = None) -> None:
        """Fly the height reference from the vehicle's height to `target_z` (NED) along a trapezoidal
        velocity profile (`HeightMove`), with velocity and acceleration feed-forward. Default speed:
        MOVE_SPEED_UP_MPS climbing, MOVE_SPEED_DOWN_MPS descending."""
        start_z = min(self.model.state_tuple[2], 0.0)
        if speed_mps is None:
            speed_mps = MOVE_SPEED_UP_MPS if target_z < start_z else MOVE_SPEED_DOWN_MPS
        self._move = HeightMove(start_z, target_z, speed_mps, self._move_accel_z_mps2())
        self._pos_ref[2] = start_z
        self._vel_ref[2] = 0.0
        self._acc_ref = [0.0, 0.0, 0.0]

    def _advance_move(self) -> None:
        move = self._move
        if move is None:
            return
        done = move.advance(self.dt)
        self._pos_ref[2] = move.z
        self._vel_ref[2] = move.vz
        self._acc_ref[2] = move.az
        if done:
            self._move = None

    def _cancel_move(self) -> None:
        self._move = None
        self._acc_ref = [0.0, 0.0, 0.0]

    def _land_step(self) -> None:
        """Descend the reference at the landing speed (LAND, and the last phase of RTL and NAV_LAND)."""
        speed = self._land_speed_mps()
        self._pos_ref[2] = min(self._pos_ref[2] + speed * self.dt, 1.0)
        self._vel_ref = [0.0, 0.0, speed]

    def _takeoff_speed_mps(self) -> float:
        return float(self.params.value("MPC_TKO_SPEED"))

    def _land_speed_mps(self) -> float:
        return float(self.params.value("MPC_LAND_SPEED"))

    def _rtl_speed_mps(self) -> float:
        return float(self.params.value("MPC_XY_CRUISE"))

    def _advance_takeoff(self) -> None:
        target = self._takeoff_target_z
        s = self.model.state_tuple
        if self._move is None and abs(s[2] - target) < 0.1 and abs(s[5]) < 0.3:
            self._pos_ref[2] = target
            self._vel_ref = [0.0, 0.0, 0.0]
            self._say(6, "Takeoff complete: holding")
            self._switch(self._hold_mode_after_takeoff())

    def _hold_mode_after_takeoff(self) -> Mode:
        return Mode.HOLD

    def _goto(self, x: float, y: float, z: float, speed_mps: float) -> None:
        """Fly the references to (x, y, z) NED: horizontally at `speed_mps`, vertically as a HeightMove."""
        self._goto_xy = (x, y)
        self._goto_speed = speed_mps
        if abs(z - self._pos_ref[2]) > 0.05 or self._move is not None:
            up = z < self.model.state_tuple[2]
            self._start_height_move(z, self._climb_speed_mps() if up else self._descent_speed_mps())

    def _advance_goto(self) -> None:
        if self._goto_xy is None:
            return
        dx, dy = self._goto_xy[0] - self._pos_ref[0], self._goto_xy[1] - self._pos_ref[1]
        dist = math.hypot(dx, dy)
        speed = self._goto_speed
        step = speed * self.dt
        if dist > step:
            ux, uy = dx / dist, dy / dist
            self._pos_ref[0] += ux * step
            self._pos_ref[1] += uy * step
            self._vel_ref[0], self._vel_ref[1] = ux * speed, uy * speed
        else:
            self._pos_ref[0], self._pos_ref[1] = self._goto_xy
            self._vel_ref[0] = self._vel_ref[1] = 0.0

    def _goto_arrived(self, radius_m: float) -> bool:
        """The references are at the goto target and the vehicle within `radius_m` of it horizontally
        and ALT_ACCEPT_M vertically."""
        if self._move is not None or self._goto_xy is None:
            return False
        if (self._pos_ref[0], self._pos_ref[1]) != self._goto_xy:
            return False
        s = self.model.state_tuple
        return (math.hypot(s[0] - self._goto_xy[0], s[1] - self._goto_xy[1]) <= radius_m
                and abs(s[2] - self._pos_ref[2]) <= ALT_ACCEPT_M)

    def _advance_rtl(self) -> None:
        phase = self._rtl_phase
        if phase == "climb" and self._move is None:
            self._rtl_phase = "return"
            self._goto(0.0, 0.0, self._pos_ref[2], self._rtl_speed_mps())
        elif phase == "return" and self._goto_arrived(0.3):
            self._rtl_phase = "descend"
            target = self._rtl_descend_height_m()
            if target < self.height_m - 0.05:
                self._start_height_move(-target, self._descent_speed_mps())
        elif phase == "descend" and self._move is None:
            self._rtl_phase = "loiter"
            self._rtl_loiter_until = self.time_s + self._rtl_loiter_s()
        elif phase == "loiter" and self.time_s >= self._rtl_loiter_until:
            self._rtl_phase = "land" if self._rtl_lands() else "hold"
        elif phase == "land":
            self._land_step()

    def set_mission(self, items: list[MissionItem]) -> None:
        """A new mission was uploaded: its first item becomes current (restarted if flying one)."""
        self.mission_items = items
        self.mission_current = self._first_mission_item()
        self._mission_done = False
        if self.mode is Mode.MISSION:
            self._begin_mission_item()

    def _first_mission_item(self) -> int:
        return 0

    def set_mission_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: fly `seq` next (at once in mission mode). False if out of range."""
        if not 0 <= seq < len(self.mission_items):
            return False
        self.mission_current = seq
        self._mission_done = False
        if self.mode is Mode.MISSION and self.armed:
            self._begin_mission_item()
        return True

    def start_mission(self, first: float = math.nan) -> CommandResult:
        """AUTO.MISSION (DO_SET_MODE, MAV_CMD_MISSION_START with param1 the first item if finite). From
        the ground (armed) PX4 takes off to MIS_TAKEOFF_ALT first unless the item is a NAV_TAKEOFF."""
        if not self.mission_items:
            return self._refuse("Mission denied: no mission uploaded")
        if not self.armed:
            return self._refuse("Mission denied: arm first (PX4 would wait armed in AUTO.MISSION)")
        if math.isfinite(first) and 0 <= int(first) < len(self.mission_items):
            self.mission_current = int(first)
        if self._mission_done:
            self.mission_current = self._first_mission_item()
            self._mission_done = False
        self._enter_hold_reference()
        self._switch(Mode.MISSION)
        if self.armed:
            self._begin_mission_item()
        return ACCEPTED

    def mission_start(self, first: float, last: float) -> CommandResult:
        """MAV_CMD_MISSION_START (param1 first item; param2 last, not used): PX4 commander switches to
        AUTO.MISSION (denied without a mission)."""
        return self.start_mission(first)

    def _mission_takeoff_height_m(self) -> float | None:
        """Height of the takeoff inserted before a mission started on the ground (PX4: MIS_TAKEOFF_ALT)."""
        return float(self.params.value("MIS_TAKEOFF_ALT"))

    def _mission_cruise_mps(self) -> float:
        return float(self.params.value("MPC_XY_CRUISE"))

    def _mission_radius_m(self) -> float:
        return float(self.params.value("NAV_ACC_RAD"))

    def _begin_mission_item(self) -> None:
        if self.mission_current >= len(self.mission_items):
            self._mission_step = None
            self._mission_done = True
            return
        item = self.mission_items[self.mission_current]
        s = self.model.state_tuple
        step = resolve_step(item, self.home, (s[0], s[1], s[2]), self._mission_cruise_mps())
        height = self._mission_takeoff_height_m()
        if self.model.on_ground and step.kind not in (STEP_TAKEOFF, STEP_SKIP) and height is not None:
            step = MissionStep(STEP_TAKEOFF, s[0], s[1], -height)
            self._say(6, f"Mission: takeoff to {height:.1f} m first")
        else:
            self._say(6, f"Mission: item {self.mission_current}")
        self._mission_step = step
        self._mission_hold_until = math.inf
        if step.kind != STEP_SKIP and step.kind != STEP_LAND:
            self._pos_ref[2] = min(self._pos_ref[2], 0.0)
            self._goto(step.x, step.y, min(step.z, 0.0), self._mission_cruise_mps())
            if step.kind == STEP_TAKEOFF and self._move is not None and step.z < self._move.start_z:
                self._start_height_move(step.z, self._takeoff_speed_mps())
        elif step.kind == STEP_LAND:
            self._goto(step.x, step.y, self._pos_ref[2], self._mission_cruise_mps())

    def _advance_mission(self) -> None:
        step = self._mission_step
        if step is None:
            if not self._mission_done and self.mission_items:
                self._begin_mission_item()
            return
        if step.kind == STEP_LAND:
            if self._goto_arrived(self._mission_radius_m()):
                self._land_step()
            return
        if self._mission_hold_until == math.inf:
            if step.kind == STEP_SKIP or self._goto_arrived(self._mission_radius_m()):
                inserted = step.kind == STEP_TAKEOFF and self.mission_items[self.mission_current].command != CMD_NAV_TAKEOFF
                if inserted:
                    self._begin_mission_item()
                    return
                self.mission_reached.append(self.mission_items[self.mission_current].seq)
                self._mission_hold_until = self.time_s + step.hold_s
            return
        if self.time_s >= self._mission_hold_until:
            self.mission_current += 1
            self._begin_mission_item()
