"""The vehicle's state as seen in its telemetry, each value stamped with the time it was received.

Decodes only the few messages the filter needs, straight from the (zero-extended) payload bytes, and
only from the vehicle's autopilot component (the first component of the vehicle link whose HEARTBEAT
names a real autopilot, i.e. not MAV_AUTOPILOT_INVALID):

* LOCAL_POSITION_NED (32): x, y, z (NED, m, local origin), vx, vy, vz (m/s)
* ATTITUDE (30) / ATTITUDE_QUATERNION (31): roll, pitch, yaw (rad), whichever arrived last
* HEARTBEAT (0): armed, base and custom mode, autopilot, vehicle type
* HOME_POSITION (242): home in the local frame (z, m) and AMSL (m); heights are relative to home
* GLOBAL_POSITION_INT (33): AMSL and relative altitude (m)
* EXTENDED_SYS_STATE (245): landed state (on ground, in air, taking off, landing)

Times are the receiver's monotonic clock (s): for the frames the router keeps in `latest` (below) the
datagram's arrival time (the kernel's receive time where the link has it), else the `now` given to
`observe`. `fresh(now)` holds only while position/velocity and attitude are both younger than
`state_timeout`; `vertical_state(now)` is then the filter's input.

Lazy decoding: LOCAL_POSITION_NED, ATTITUDE and ATTITUDE_QUATERNION arrive at the telemetry rate and are
read far less often, so the router keeps only the last frame of each and its arrival time
(`latest`, `gateway.mavlink.router.LatestFrame`, filled for the vehicle's autopilot only); they are decoded
by the explicit update step, `update()`, which whoever is about to read the state calls (the guard runner
before judging, the observer at its tick). A reboot seen in their time_boot_ms is noticed there, and
counted in `appearances`. Reading the state (`position`, `fresh`, `vertical_state`, ...) has no side effect.

Payloads are decoded by the dialect's layouts (`gateway.mavlink.messages.reader`); constants are the
dialect's (pymavlink's enums).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.mavlink import frames, messages
from gateway.mavlink.router import LatestFrame
from gateway.safety.altitude_filter import VerticalState

MSG_HEARTBEAT = messages.HEARTBEAT
MSG_ATTITUDE = messages.ATTITUDE
MSG_ATTITUDE_QUATERNION = messages.ATTITUDE_QUATERNION
MSG_LOCAL_POSITION_NED = messages.LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT = messages.GLOBAL_POSITION_INT
MSG_HOME_POSITION = messages.HOME_POSITION
MSG_EXTENDED_SYS_STATE = messages.EXTENDED_SYS_STATE

#: Message ids this module decodes: the first three from the router's latest-frame slots (`latest`),
#: the others observed frame by frame (`observe`).
LATEST_MSGIDS = (MSG_LOCAL_POSITION_NED, MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION)
OBSERVED_MSGIDS = (MSG_HEARTBEAT, MSG_GLOBAL_POSITION_INT, MSG_HOME_POSITION, MSG_EXTENDED_SYS_STATE)

_D = messages.dialect
PX4_MAIN_MODE_OFFBOARD = 6                 # PX4's px4_custom_mode.h (not a MAVLink enum)
ARDUPILOT_COPTER_GUIDED = _D.COPTER_MODE_GUIDED
# the dialect's constants read on every frame and filter tick, as module globals (not module attributes)
_ARMED_FLAG = _D.MAV_MODE_FLAG_SAFETY_ARMED
_CUSTOM_FLAG = _D.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_ARDUPILOT = _D.MAV_AUTOPILOT_ARDUPILOTMEGA
_ON_GROUND = _D.MAV_LANDED_STATE_ON_GROUND
_LANDING = _D.MAV_LANDED_STATE_LANDING
#: HEARTBEAT types that are not vehicles (GCS, onboard controller, gimbal, ADSB, camera, ... : MAV_TYPE).
NON_VEHICLE_TYPES = frozenset(getattr(_D, f"MAV_TYPE_{name}") for name in (
    "GCS", "ONBOARD_CONTROLLER", "GIMBAL", "ADSB", "CAMERA", "CHARGING_STATION", "FLARM", "SERVO", "ODID",
    "DECAROTOR", "BATTERY", "PARACHUTE", "LOG", "OSD", "IMU", "GPS", "WINCH"))


def is_vehicle_autopilot(mav_type: int, autopilot: int) -> bool:
    """A HEARTBEAT's MAV_TYPE and MAV_AUTOPILOT name a vehicle's autopilot (the autopilot is not
    MAV_AUTOPILOT_INVALID and the type is none of NON_VEHICLE_TYPES); also how the vehicle link's one peer is
    chosen (gateway.mavlink.vehicle_peer)."""
    return autopilot != _D.MAV_AUTOPILOT_INVALID and mav_type not in NON_VEHICLE_TYPES


_HEARTBEAT = messages.reader(MSG_HEARTBEAT, "custom_mode", "type", "autopilot", "base_mode", "system_status")
_ATTITUDE = messages.reader(MSG_ATTITUDE, "time_boot_ms", "roll", "pitch", "yaw")
_ATTITUDE_Q = messages.reader(MSG_ATTITUDE_QUATERNION, "time_boot_ms", "q1", "q2", "q3", "q4")   # q1 = w
_LOCAL_POSITION = messages.reader(MSG_LOCAL_POSITION_NED, "time_boot_ms", "x", "y", "z", "vx", "vy", "vz")
_GLOBAL_POSITION = messages.reader(MSG_GLOBAL_POSITION_INT, "alt", "relative_alt")          # mm
_HOME_POSITION = messages.reader(MSG_HOME_POSITION, "altitude", "z")                         # mm AMSL, m NED
_EXTENDED_SYS_STATE = messages.reader(MSG_EXTENDED_SYS_STATE, "landed_state")


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """The vehicle autopilot's last HEARTBEAT."""

    custom_mode: int
    mav_type: int
    autopilot: int
    base_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & _ARMED_FLAG)

    @property
    def external_control(self) -> bool:
        """True in the mode where external setpoints are obeyed: PX4 OFFBOARD, ArduPilot GUIDED."""
        if not self.base_mode & _CUSTOM_FLAG:
            return False
        if self.autopilot == _ARDUPILOT:
            return self.custom_mode == ARDUPILOT_COPTER_GUIDED
        return (self.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: metres and m/s, NED, relative to the vehicle's local origin."""

    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float


@dataclass(frozen=True, slots=True)
class Attitude:
    """Euler angles, rad."""

    roll: float
    pitch: float
    yaw: float


class VehicleState:
    """What the gateway knows of the vehicle, fed by `observe(...)` with every frame from the vehicle link.

    state_timeout: s, freshness limit of position/velocity and attitude.
    landed_timeout: s; a landed state older than this is treated as unknown (then `airborne` is False, so
        an optional floor barrier never pushes a vehicle whose landed state is unknown upward). The default
        tolerates EXTENDED_SYS_STATE at PX4's default 1 Hz if the rate request is refused.
    reappear_gap: s; a vehicle HEARTBEAT after a silence this long counts as the vehicle reappearing.
    """

    def __init__(self, state_timeout: float = 0.2, landed_timeout: float = 2.5, reappear_gap: float = 3.0) -> None:
        self.state_timeout = state_timeout
        self.landed_timeout = landed_timeout
        self.reappear_gap = reappear_gap
        self.sysid: int | None = None
        self.compid: int | None = None
        self.heartbeat: Heartbeat | None = None
        self._armed = self._external_control = False    # of `heartbeat`, kept with it (read at every tick)
        self.heartbeat_t = -math.inf
        self.latest = {msgid: LatestFrame() for msgid in LATEST_MSGIDS}
        self._slots = tuple(self.latest.items())   # (msgid, slot): what `_refresh` walks at every update
        self._decoded: dict[int, bytes | None] = dict.fromkeys(LATEST_MSGIDS)   # the slot frame last decoded
        self._position: LocalPosition | None = None
        self._position_t = -math.inf
        self._position_boot_s = math.nan               # the vehicle's time_boot_ms of `position`, s
        self._attitude: Attitude | None = None
        self._attitude_t = -math.inf
        self._last_vs: tuple = (None, None, None, None, None)   # (position, attitude, home_z, landed, state made)
        self.home_z: float | None = None          # home in the local frame, NED z (m)
        self.home_amsl_m: float | None = None
        self.home_t = -math.inf
        self.amsl_m: float | None = None          # GLOBAL_POSITION_INT alt, m AMSL
        self.relative_alt_m: float | None = None  # GLOBAL_POSITION_INT relative_alt, m above home
        self.global_t = -math.inf
        self.landed_state: int | None = None
        self.landed_t = -math.inf
        self.last_telemetry_t = -math.inf         # any decoded frame from the autopilot
        self._boot_ms: int | None = None
        self.appearances = 0                      # times the vehicle appeared (first sight, reboot, change)

    # ------------------------------------------------------------------ input

    def observe(self, msgid: int, sysid: int, compid: int, payload: bytes, now: float) -> bool:
        """Take one frame's zero-extended payload (any of OBSERVED_MSGIDS and LATEST_MSGIDS). Return True
        when the vehicle (re)appeared (first HEARTBEAT, a HEARTBEAT after `reappear_gap` of silence, a new
        system id, or a reboot seen as time_boot_ms going backwards): the caller then (re)requests its
        telemetry rates."""
        if msgid == MSG_HEARTBEAT:
            return self._heartbeat(sysid, compid, payload, now)
        if sysid != self.sysid or compid != self.compid:
            return False
        self.last_telemetry_t = now
        if msgid in self.latest:
            self._refresh()                    # older slot frames must not overwrite this one later
            return self._take(msgid, payload, now)
        if msgid == MSG_HOME_POSITION:
            alt_mm, z = _HOME_POSITION(payload)
            self.home_z = z
            self.home_amsl_m = alt_mm / 1000.0
            self.home_t = now
        elif msgid == MSG_GLOBAL_POSITION_INT:
            alt_mm, rel_mm = _GLOBAL_POSITION(payload)
            self.amsl_m = alt_mm / 1000.0
            self.relative_alt_m = rel_mm / 1000.0
            self.global_t = now
        elif msgid == MSG_EXTENDED_SYS_STATE:
            self.landed_state = _EXTENDED_SYS_STATE(payload)[0]
            self.landed_t = now
        return False

    def _take(self, msgid: int, payload: bytes, t: float) -> bool:
        """Decode one LOCAL_POSITION_NED / ATTITUDE / ATTITUDE_QUATERNION payload that arrived at `t`;
        True if its time_boot_ms shows a reboot."""
        if msgid == MSG_LOCAL_POSITION_NED:
            boot_ms, x, y, z, vx, vy, vz = _LOCAL_POSITION(payload)
            self._position = LocalPosition(x, y, z, vx, vy, vz)
            self._position_t = t
            self._position_boot_s = boot_ms / 1000.0
        elif msgid == MSG_ATTITUDE:
            boot_ms, roll, pitch, yaw = _ATTITUDE(payload)
            self._attitude = Attitude(roll, pitch, yaw)
            self._attitude_t = t
        else:
            boot_ms, w, x, y, z = _ATTITUDE_Q(payload)
            self._attitude = Attitude(*quaternion_to_euler(w, x, y, z))
            self._attitude_t = t
        return self._boot_time(boot_ms)

    def _refresh(self) -> bool:
        """Decode the slot frames that arrived since they were last decoded, oldest first (so ATTITUDE and
        ATTITUDE_QUATERNION: whichever arrived last wins); True if one shows a reboot."""
        decoded = self._decoded
        fresh = None
        for msgid, slot in self._slots:
            frame = slot.frame
            if frame is not None and frame is not decoded[msgid]:
                fresh = fresh or []
                fresh.append((slot.t, msgid, frame))
        if fresh is None:                      # nothing arrived since the last update (most calls)
            return False
        if len(fresh) == 1:                    # one slot refreshed (the usual case): nothing to order
            t, msgid, frame = fresh[0]
            decoded[msgid] = frame
            self.last_telemetry_t = max(self.last_telemetry_t, t)
            return self._take(msgid, frames.frame_payload(frame), t)
        rebooted = False
        for t, msgid, frame in sorted(fresh):
            decoded[msgid] = frame
            self.last_telemetry_t = max(self.last_telemetry_t, t)
            rebooted = self._take(msgid, frames.frame_payload(frame), t) or rebooted
        return rebooted

    # The explicit update step: decode what the router kept in the slots since the last update; True if it
    # shows a reboot (counted in `appearances`: the vehicle reappeared, the observer re-requests its rates,
    # as for `observe`). `_refresh` itself (no call in between: the update runs at every filter tick).
    update = _refresh

    @property
    def position(self) -> LocalPosition | None:
        """The last LOCAL_POSITION_NED of the autopilot (NED m, m/s, local origin) as of the last `update`;
        None before one."""
        return self._position

    @property
    def position_t(self) -> float:
        """When `position` arrived (monotonic s; -inf before one)."""
        return self._position_t

    @property
    def position_boot_s(self) -> float:
        """The vehicle's own time stamp of `position` (time_boot_ms, s; NaN before one): its age on the
        gateway's clock is `gateway.vehicle.telemetry_age.TelemetryAge`'s business."""
        return self._position_boot_s

    @property
    def attitude(self) -> Attitude | None:
        """The last attitude of the autopilot (rad), from ATTITUDE or ATTITUDE_QUATERNION; None before one."""
        return self._attitude

    @property
    def attitude_t(self) -> float:
        """When `attitude` arrived (monotonic s; -inf before one)."""
        return self._attitude_t

    def _heartbeat(self, sysid: int, compid: int, payload: bytes, now: float) -> bool:
        custom_mode, mav_type, autopilot, base_mode, status = _HEARTBEAT(payload)
        if not is_vehicle_autopilot(mav_type, autopilot):
            return False
        if self.sysid is not None and (sysid, compid) != (self.sysid, self.compid):
            if now - self.heartbeat_t < self.reappear_gap:
                return False   # a second autopilot while ours is alive: ignore it
        appeared = (sysid, compid) != (self.sysid, self.compid) or now - self.heartbeat_t > self.reappear_gap
        if (sysid, compid) != (self.sysid, self.compid):
            self._forget()
        self.sysid, self.compid = sysid, compid
        for slot in self.latest.values():
            slot.sysid, slot.compid = sysid, compid
        self.heartbeat = hb = Heartbeat(custom_mode, mav_type, autopilot, base_mode, status)
        self._armed, self._external_control = hb.armed, hb.external_control
        self.heartbeat_t = now
        if appeared:
            self.appearances += 1
        return appeared

    def _boot_time(self, boot_ms: int) -> bool:
        rebooted = self._boot_ms is not None and boot_ms + 1000 < self._boot_ms
        self._boot_ms = boot_ms
        if rebooted:
            self.appearances += 1
        return rebooted

    def _forget(self) -> None:
        for slot in self.latest.values():
            slot.frame, slot.t = None, -math.inf
        self._decoded = dict.fromkeys(LATEST_MSGIDS)
        self._position = self._attitude = self.home_z = self.home_amsl_m = None
        self._position_t = self._attitude_t = self.home_t = self.global_t = self.landed_t = -math.inf
        self._position_boot_s = math.nan
        self.amsl_m = self.relative_alt_m = self.landed_state = self._boot_ms = None

    # ------------------------------------------------------------------ output

    def fresh(self, now: float) -> bool:
        """True while position/velocity and attitude are both younger than `state_timeout`."""
        return now - self._position_t < self.state_timeout and now - self._attitude_t < self.state_timeout

    def stale_reason(self, now: float) -> str:
        """Why the state is not fresh (for STATUSTEXT and the flight log); '' when it is."""
        if self.sysid is None:
            return "no vehicle"
        missing = [name for name, t in (("position", self.position_t), ("attitude", self.attitude_t))
                   if now - t >= self.state_timeout]
        return f"stale {'+'.join(missing)}" if missing else ""

    @property
    def z_home(self) -> float | None:
        """NED z (m) relative to home (local origin if home is not known yet); None before any position."""
        if self.position is None:
            return None
        return self.position.z - (self.home_z or 0.0)

    def vertical_state(self, now: float) -> VerticalState | None:
        """The filter's input if the state is fresh, else None."""
        # `fresh(now)` written out: read several times per filter tick
        if now - self._position_t < self.state_timeout and now - self._attitude_t < self.state_timeout:
            return self.last_vertical_state(now)
        return None

    def last_vertical_state(self, now: float) -> VerticalState | None:
        """The filter's input from the last values of any age; None before position and attitude arrived."""
        position, attitude = self._position, self._attitude
        if position is None or attitude is None:
            return None
        landed = self.landed_state if now - self.landed_t < self.landed_timeout else None
        home_z = self.home_z
        # the same inputs give the same (immutable) state: made once, not on every call (several a filter tick)
        last_position, last_attitude, last_home_z, last_landed, last = self._last_vs
        if (position is last_position and attitude is last_attitude and home_z == last_home_z
                and landed == last_landed and (home_z is None) == (last_home_z is None)):
            return last
        vs = VerticalState(
            z_m=position.z - (home_z or 0.0),
            vz_mps=position.vz,
            roll_rad=attitude.roll,
            pitch_rad=attitude.pitch,
            airborne=landed is not None and landed != _ON_GROUND,
            landing=landed == _LANDING,
        )
        self._last_vs = (position, attitude, home_z, landed, vs)
        return vs

    @property
    def armed(self) -> bool:
        """The vehicle's last HEARTBEAT says armed (False before one)."""
        return self._armed

    @property
    def external_control(self) -> bool:
        """The vehicle's last HEARTBEAT says OFFBOARD (PX4) or GUIDED (ArduPilot) (False before one)."""
        return self._external_control


def quaternion_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Hamilton quaternion (body to NED) to roll, pitch, yaw (rad, ZYX)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
