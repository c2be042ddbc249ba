"""The autopilots' parameter tables: `Param`, the generic `ParamTable` (fixed order, validation on set;
the wire encoding is the subclass's) and PX4's `ParamStore` (`sim_vehicle.ardupilot.ArduPilotParams` is
ArduCopter's).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16 = mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32


@dataclass
class Param:
    """One autopilot parameter. `is_int` params are integers; `param_type` is their MAV_PARAM_TYPE
    (0: INT32 if `is_int`, else REAL32)."""

    name: str
    value: float | int
    is_int: bool
    minimum: float
    maximum: float
    read_only: bool = False
    description: str = ""
    param_type: int = 0

    @property
    def mav_type(self) -> int:
        """MAV_PARAM_TYPE as sent in PARAM_VALUE."""
        if self.param_type:
            return self.param_type
        return MAV_PARAM_TYPE_INT32 if self.is_int else MAV_PARAM_TYPE_REAL32


class ParamTable:
    """Parameters in a fixed order (PARAM_VALUE param_index), with validation on set.

    The wire encoding of integer parameters in the 4-byte float field is the subclass's: `decode` and
    `wire_bytes`. Values outside [minimum, maximum], non-finite ones and read-only parameters are refused
    (the value is then unchanged).
    """

    def __init__(self, specs: list[Param]) -> None:
        self._params: dict[str, Param] = {p.name: p for p in specs}
        self._order: list[str] = [p.name for p in specs]

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        """Parameter names in index order."""
        return list(self._order)

    def index_of(self, name: str) -> int:
        """param_index of `name` (KeyError if unknown)."""
        return self._order.index(name)

    def by_index(self, index: int) -> Param:
        """The parameter at param_index `index` (IndexError if out of range)."""
        if not 0 <= index < len(self._order):
            raise IndexError(index)
        return self._params[self._order[index]]

    def get(self, name: str) -> Param | None:
        """The parameter called `name`, or None."""
        return self._params.get(name)

    def value(self, name: str) -> float:
        """Current value of a known parameter."""
        return self._params[name].value

    def decode(self, p: Param, raw: bytes) -> float | int:
        """The value meant by the 4 raw bytes of PARAM_SET.param_value for `p`."""
        raise NotImplementedError

    def wire_bytes(self, p: Param) -> bytes:
        """The 4 bytes of PARAM_VALUE.param_value for `p`."""
        raise NotImplementedError

    def set_from_wire(self, name: str, raw: bytes) -> tuple[Param | None, str]:
        """Set `name` from the 4 raw bytes of PARAM_SET.param_value.

        Returns (param, error); param is None if unknown; error is "" when the value was stored, else why
        it was not (the value is then unchanged).
        """
        p = self._params.get(name)
        if p is None:
            return None, f"unknown parameter {name}"
        return p, self._store(p, self.decode(p, raw))

    def set_value(self, name: str, value: float) -> tuple[Param | None, str]:
        """Set `name` to the number `value` (integers rounded to the nearest), validated as on the wire."""
        p = self._params.get(name)
        if p is None:
            return None, f"unknown parameter {name}"
        if p.is_int and math.isfinite(value):
            value = int(round(value))
        return p, self._store(p, value)

    def _store(self, p: Param, value: float | int) -> str:
        if not math.isfinite(value):
            return f"{p.name}: value not finite"
        if p.read_only:
            return f"{p.name} is read-only"
        if not p.minimum <= value <= p.maximum:
            return f"{p.name}: {value:g} outside [{p.minimum:g}, {p.maximum:g}]"
        p.value = value
        return ""


class ParamStore(ParamTable):
    """PX4's parameters (INT32 params encoded bytewise in the float field, as PX4 does).

    Parameters that change the simulator's behaviour: MIS_TAKEOFF_ALT, COM_OF_LOSS_T, COM_DISARM_LAND,
    MPC_TKO_SPEED, MPC_LAND_SPEED, MPC_XY_CRUISE; stick input: COM_RC_IN_MODE (0 RC override only, 1
    MANUAL_CONTROL only, 2/3 both, 4 none), RC_MAP_THROTTLE, COM_RC_LOSS_T, NAV_RCL_ACT, MPC_THR_CURVE,
    MPC_MANTHR_MIN, MPC_THR_MAX, MPC_Z_VEL_MAX_UP/DN, MPC_HOLD_DZ, MPC_Z_MAN_EXPO, MPC_ACC_UP_MAX,
    MPC_ACC_DOWN_MAX; RTL: RTL_RETURN_ALT, RTL_DESCEND_ALT, RTL_CONE_ANG, RTL_MIN_DIST, NAV_ACC_RAD (also the
    mission acceptance radius). Defaults are PX4 1.14's. MPC_THR_HOVER is read-only: it reports the model's true
    hover thrust (u_hover / u_z_max). MAV_SYS_ID takes effect at the next start (as in PX4: reboot).
    The remaining INT32 ones exist because ground stations read them; they describe the simulator.
    """

    def __init__(self, hover_thrust: float, sysid: int) -> None:
        super().__init__([
            Param("MPC_THR_HOVER", hover_thrust, False, 0.0, 1.0, True, "hover thrust, normalised"),
            Param("MIS_TAKEOFF_ALT", 2.5, False, 0.0, 1000.0, False, "takeoff height above home, m"),
            Param("COM_OF_LOSS_T", 0.5, False, 0.0, 60.0, False, "offboard setpoint loss timeout, s"),
            Param("COM_DISARM_LAND", 2.0, False, 0.0, 20.0, False, "auto-disarm delay after landing, s"),
            Param("MPC_TKO_SPEED", 1.5, False, 0.1, 5.0, False, "takeoff climb speed, m/s"),
            Param("MPC_LAND_SPEED", 0.7, False, 0.1, 5.0, False, "landing descent speed, m/s"),
            Param("MPC_XY_CRUISE", 5.0, False, 0.1, 20.0, False, "RTL horizontal speed, m/s"),
            Param("MAV_SYS_ID", sysid, True, 1, 250, False, "MAVLink system id (applies at restart)"),
            Param("MAV_COMP_ID", 1, True, 1, 1, True, "MAVLink component id of the autopilot"),
            Param("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, True, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_QUADROTOR,
                  True, "MAV_TYPE_QUADROTOR, as announced"),
            Param("COM_RC_IN_MODE", 3, True, 0, 4, False, "stick input: 0 RC, 1 MAVLink, 2/3 both, 4 none"),
            Param("RC_MAP_THROTTLE", 3, True, 1, 18, False, "RC channel of the throttle stick"),
            Param("COM_RC_LOSS_T", 0.5, False, 0.0, 35.0, False, "stick input loss timeout, s"),
            Param("NAV_DLL_ACT", 0, True, 0, 6, False, "data link loss action (0: disabled)"),
            Param("NAV_RCL_ACT", 2, True, 0, 6, False, "stick loss action: 1 Hold, 2 Return, 3 Land"),
            Param("MPC_THR_CURVE", 0, True, 0, 1, False, "stabilized thrust curve: 0 hover at mid, 1 linear"),
            Param("MPC_MANTHR_MIN", 0.08, False, 0.0, 1.0, False, "minimum stabilized thrust, normalised"),
            Param("MPC_THR_MAX", 1.0, False, 0.0, 1.0, False, "maximum thrust, normalised"),
            Param("MPC_Z_VEL_MAX_UP", 3.0, False, 0.5, 8.0, False, "stick climb rate at full up, m/s"),
            Param("MPC_Z_VEL_MAX_DN", 1.5, False, 0.5, 4.0, False, "stick descent rate at full down, m/s"),
            Param("MPC_HOLD_DZ", 0.1, False, 0.0, 1.0, False, "throttle stick deadzone, normalised"),
            Param("MPC_Z_MAN_EXPO", 0.6, False, 0.0, 1.0, False, "throttle stick expo"),
            Param("MPC_ACC_UP_MAX", 4.0, False, 2.0, 15.0, False, "stick climb acceleration limit, m/s^2"),
            Param("MPC_ACC_DOWN_MAX", 3.0, False, 2.0, 15.0, False, "stick descent acceleration limit, m/s^2"),
            Param("RTL_RETURN_ALT", 60.0, False, 0.0, 1000.0, False, "RTL return height above home, m"),
            Param("RTL_DESCEND_ALT", 30.0, False, 0.0, 500.0, False, "RTL height before landing, m"),
            Param("RTL_CONE_ANG", 45, True, 0, 90, False, "RTL cone half angle, deg (0: no cone)"),
            Param("RTL_MIN_DIST", 10.0, False, 0.5, 100.0, False, "RTL: cone applies within this distance, m"),
            Param("NAV_ACC_RAD", 10.0, False, 0.05, 200.0, False, "waypoint acceptance radius, m"),
            Param("COM_OBL_RC_ACT", 5, True, 0, 7, True, "offboard loss action: 5 Hold (what the sim does)"),
        ])

    def decode(self, p: Param, raw: bytes) -> float | int:
        """INT32 bytewise (the integer's bytes in the float's place), REAL32 as the float."""
        return struct.unpack("<i", raw)[0] if p.is_int else struct.unpack("<f", raw)[0]

    def wire_bytes(self, p: Param) -> bytes:
        """The 4 bytes of PARAM_VALUE.param_value for `p` (INT32 bytewise)."""
        return struct.pack("<i", int(p.value)) if p.is_int else struct.pack("<f", float(p.value))
