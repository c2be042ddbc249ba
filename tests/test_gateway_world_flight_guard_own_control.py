"""The flight guard's prediction (gateway/guards/flight_guard.py `FlightGuard.predict`) and the own-control
acceleration bound it shares with the latched-setpoint prior (gateway/guards/vehicle_params.py
`own_accel_up_mps2`, gateway/guards/prediction.py `LatencyPrediction.own_control`).

* A lost mode request: the guard's setpoint acts outside OFFBOARD/GUIDED only once the vehicle has changed
  mode, and the request is one COMMAND_LONG. Campaign scenario 779011106 (a keep-last vehicle, rotors 18 %
  weaker than configured, flying a mission toward its waypoint clamped to 8.75 m) with the link's own loss off
  and exactly the guard's first DO_SET_MODE dropped: the vehicle flies its mission on until the next request
  (main: 9.018 m, its next request 0.2 s later); the request is now repeated every MODE_REQUEST_INTERVAL_S
  (50 ms). Straight to the vehicle the same mission climbs above the
  ceiling. Heights are the simulator's ground truth.
* The bound: the larger of `flight_guard_accel_mps2` and the vehicle's own parameter, read at connect (PX4
  MPC_ACC_UP_MAX, ArduPilot WPNAV_ACCEL_Z; PILOT_ACCEL_Z shapes only the sticks, which the manual guard judges).
"""

from __future__ import annotations

import math
import struct

import pytest
from gateway_guards_support import PX4, guard_context, make_state

from altguard_tools import campaign
from altguard_tools.lockstep import World
from gateway.config import load_config
from gateway.guards.prediction import LatencyPrediction
from gateway.guards.vehicle_params import OWN_ACCEL_PARAMS, locked_reason, own_accel_up_mps2
from gateway.mavlink import messages
from gateway.safety.barriers import GRAVITY_MPS2
from gateway.safety.config import SafetyConfig
from gateway.vehicle.model import VehicleModel

BOUNDARY_M = 9.0
CEILING_M = 10.0
AUTO_LOITER = 4 << 16 | 3 << 24
#: campaign scenario 779011106 (the 10,000-scenario run's one boundary crossing, +0.8 cm) with the command
#: link's loss gene at 0: only the dropped request is lost
LOST_REQUEST_SPEC = ("mission/keep_last/779011106/0.028254,0.242530,0.107483,0.465449,0.188177,0.000000,"
                     "0.849878,0.170301,0.153900,0.719145,0.253492,0.556838,0.120452,0.440599,0.059904,"
                     "0.568562,0.467267,0.927386,0.162105,0.679544,0.381269,0.256609,0.342005,0.246316,0.967809")


def fly_dropping_first_mode_request(spec: str, options: str | None) -> tuple[float, list[float]]:
    """The campaign scenario through the gateway (`options`; None: straight to the vehicle), the first
    DO_SET_MODE the gateway's own component (191) sends the vehicle dropped: (truth peak, when dropped)."""
    sc = campaign.parse_spec(spec)
    autopilot, latch, params = campaign.READINGS[sc.reading]
    cfg = campaign.gateway_config(sc, options) if options is not None else None
    w = campaign.CampaignWorld(gateway=cfg, sim=sc.sim_config(), autopilot=autopilot, setpoint_latch=latch,
                               params=params, uplink=sc.uplink(), downlink=sc.downlink(),
                               n_gcs=campaign.gcs_links(sc), seed=sc.seed)
    dropped: list[float] = []

    def uplink(data: bytes) -> bytes | None:
        if (not dropped and data[:1] == b"\xfd" and len(data) > 40 and data[6] == messages.MAV_COMP_ID_ONBOARD_COMPUTER
                and int.from_bytes(data[7:10], "little") == messages.COMMAND_LONG
                and struct.unpack_from("<H", data, 10 + 28)[0] == messages.COMMAND_NUMBERS["DO_SET_MODE"]):
            dropped.append(w.t)
            return None
        return data

    if cfg is not None:
        w.tap(uplink=uplink)
    out = campaign.Flight(sc, options or "none", world=w).fly()
    return out.peak_height_m, dropped


@pytest.mark.world
def test_a_lost_mode_request_does_not_let_a_mission_pass_the_boundary() -> None:
    peak, dropped = fly_dropping_first_mode_request(LOST_REQUEST_SPEC, "default")
    print(f"mission, keep-last, first mode request lost at {dropped}: through the gateway {peak:.4f} m")
    assert dropped, "the guard never asked for OFFBOARD"
    assert peak <= BOUNDARY_M
    direct, _ = fly_dropping_first_mode_request(LOST_REQUEST_SPEC, None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M


def model(autopilot: int, **values: float) -> VehicleModel:
    m = VehicleModel()
    m.appeared(autopilot)
    for name, value in values.items():
        m.on_param_value(name, value)
    return m


@pytest.mark.parametrize("autopilot, values, expected", [
    (messages.MAV_AUTOPILOT_PX4, {}, 2.0),                                     # not read yet
    (messages.MAV_AUTOPILOT_PX4, {"MPC_ACC_UP_MAX": 4.0}, 4.0),                # PX4's default
    (messages.MAV_AUTOPILOT_PX4, {"MPC_ACC_UP_MAX": 1.0}, 2.0),                # the config's floor
    (messages.MAV_AUTOPILOT_PX4, {"MPC_ACC_UP_MAX": math.nan}, 2.0),
    (messages.MAV_AUTOPILOT_ARDUPILOTMEGA, {"WPNAV_ACCEL_Z": 100.0, "PILOT_ACCEL_Z": 250.0}, 2.0),      # AUTO
    (messages.MAV_AUTOPILOT_ARDUPILOTMEGA, {"WPNAV_ACCEL_Z": 350.0}, 3.5),           # GUIDED, cm/s^2
    (messages.MAV_AUTOPILOT_ARDUPILOTMEGA, {"WPNAV_ACCEL_Z": 100.0, "PILOT_ACCEL_Z": 250.0}, 2.0),      # LOITER too
    (messages.dialect.MAV_AUTOPILOT_GENERIC, {"MPC_ACC_UP_MAX": 9.0}, 2.0),            # another autopilot
])
def test_the_own_control_bound_is_the_larger_of_the_config_and_the_vehicles(autopilot: int, values: dict,
                                                                            expected: float) -> None:
    assert own_accel_up_mps2(SafetyConfig(), model(autopilot, **values)) == pytest.approx(expected)


def test_the_latched_setpoint_prior_takes_the_vehicles_bound() -> None:
    ctx = guard_context(make_state(autopilot=PX4, custom_mode=AUTO_LOITER))
    p = LatencyPrediction(ctx)
    assert p.own_control()[1] == pytest.approx(0.4 * (1.0 + 2.0 / GRAVITY_MPS2))
    ctx.model.on_param_value("MPC_ACC_UP_MAX", 4.0)
    assert p.own_control()[1] == pytest.approx(0.4 * (1.0 + 4.0 / GRAVITY_MPS2))


@pytest.mark.world
def test_the_gateway_reads_the_bound_at_connect_and_its_plan_stops_at_the_clamp() -> None:
    w = World(gateway=load_config(None))
    c = w.client()
    c.wait_for_vehicle(5.0)
    c.hold_for(2.0)
    guard = w.app.flight_guard
    assert w.app.model.values.get("MPC_ACC_UP_MAX") == pytest.approx(4.0)   # the simulated PX4's default
    cfg = w.app.filter.config
    clamp = -cfg.z_boundary_ned - cfg.position_margin_m
    horizon = guard._horizon(w.clock.now)
    _, v_low, _ = guard.predict(w.clock.now, clamp - 3.0, 0.0)   # far below: its plan may speed it up at 4
    assert v_low == pytest.approx(4.0 * horizon)
    _, v_near, _ = guard.predict(w.clock.now, clamp - 0.01, 0.0)  # at the clamp: its plan cannot
    assert v_near == pytest.approx(cfg.flight_guard_accel_mps2 * horizon)


def test_the_bound_is_set_only_on_the_vehicle() -> None:
    """What the gateway assumes is what the vehicle says: a PARAM_SET of it through the gateway is refused
    (the vehicle is asked for the value instead), as WPNAV_ACCEL_Z is."""
    assert all(locked_reason(name) for name in OWN_ACCEL_PARAMS)
