"""The gateway's model of the vehicle: what it knows of it beyond the telemetry, in one object.

`VehicleState` (gateway.vehicle.state) is what the telemetry says now; `VehicleModel` is what the gateway
has learnt about the vehicle and assumes when it judges a command:

* `autopilot` (MAV_AUTOPILOT of its HEARTBEAT) and `values`, the vehicle parameters read from it (units as the
  autopilot stores them: PX4 metres, ArduPilot centimetres; the accessors convert to metres above home).
  Only the vehicle's own PARAM_VALUE changes them (one that answers a GCS's PARAM_SET included), never the
  set itself; a new appearance of the vehicle (reboot, new vehicle) forgets them;
* `semantics`: how the vehicle reads SET_ATTITUDE_TARGET.thrust ("thrust", "climb_rate", or "both" while
  an ArduPilot's GUID_OPTIONS is not known);
* `hover_thrust`: the normalised thrust that holds it level (gateway.vehicle.hover decides which source);
* `climb_map`: ArduPilot's climb-rate reading of the thrust field (gateway.vehicle.climb_rate);
* `age`: the vehicle's clock against the gateway's (gateway.vehicle.telemetry_age), hence the age of its
  position (`position_age`) and the measured command latency (`command_latency_s`).

The app-level observer (`gateway.observer`) is the only writer; the guards read it. Times are the gateway's
monotonic seconds.
"""

from __future__ import annotations

import math

from gateway.mavlink import messages
from gateway.vehicle.climb_rate import ClimbRateMap
from gateway.vehicle.hover import CONSERVATIVE_HOVER_THRUST
from gateway.vehicle.profile import HEIGHT_PARAMS
from gateway.vehicle.state import VehicleState
from gateway.vehicle.telemetry_age import TelemetryAge


class VehicleModel:
    """See the module docstring. filter_period_s: the held setpoint's re-judging period (s), part of the
    command path's latency."""

    def __init__(self, semantics: str = "thrust", hover_thrust: float = CONSERVATIVE_HOVER_THRUST,
                 climb_map: ClimbRateMap | None = None, filter_period_s: float = 0.01) -> None:
        self.autopilot: int | None = None
        self.values: dict[str, float] = {}
        self.semantics = semantics
        self.hover_thrust = hover_thrust
        self.climb_map = climb_map or ClimbRateMap()
        self.age = TelemetryAge()
        self.filter_period_s = filter_period_s

    # ------------------------------------------------------------------ updates (the observer's)

    def appeared(self, autopilot: int | None) -> None:
        """The vehicle (re)appeared: forget its parameters."""
        self.autopilot = autopilot
        self.values.clear()

    def on_param_value(self, name: str, value: float) -> None:
        """A PARAM_VALUE from the vehicle's autopilot (value decoded by its type)."""
        self.values[name] = value

    # ------------------------------------------------------------------ reading

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def is_px4(self) -> bool:
        return self.autopilot == messages.MAV_AUTOPILOT_PX4

    def height_m(self, name: str) -> float | None:
        """Height parameter `name` in metres above home, None while unknown or not finite."""
        value = self.values.get(name)
        if value is None or not math.isfinite(value):
            return None
        return value * HEIGHT_PARAMS[name]

    def takeoff_height_m(self) -> float | None:
        """The height a takeoff without an explicit altitude climbs to (m above home), None while unknown."""
        return self.height_m("PILOT_TKOFF_ALT" if self.is_ardupilot else "MIS_TAKEOFF_ALT")

    def position_age(self, state: VehicleState, now: float) -> float | None:
        """A bound on the age of the vehicle's position at `now` (s; None: no evidence yet):
        `TelemetryAge.age_bound_s` of its own time stamp, with `state_timeout` as the bound on the link
        latency while TIMESYNC is unanswered."""
        return self.age.age_bound_s(state.position_boot_s, now, state.state_timeout)

    def command_latency_s(self) -> float:
        """A measured bound on the command path's latency, s: half the best TIMESYNC round trip (one way)
        plus one filter period (a command is held that long); 0 until TIMESYNC is answered."""
        rtt = self.age.best_rtt_s
        if rtt is None:
            return 0.0
        return 0.5 * rtt + self.filter_period_s


def hold_mode_params(autopilot: int | None) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for the autopilot's position-hold mode: PX4 AUTO.LOITER (main 4, sub 3),
    ArduPilot BRAKE (17)."""
    if autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return (1.0, 17.0, 0.0)
    return (1.0, 4.0, 3.0)
