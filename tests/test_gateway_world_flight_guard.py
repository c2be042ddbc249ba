"""The gateway with the simulator in the lockstep world (altguard_tools.lockstep.World): the flight guard
(gateway.guards.flight_guard) stops a vehicle that flies itself toward a target the gateway clamped.

In an updraft the vehicle's own position control (with the simulator's integrator, which starts from zero)
passes the 8.5 m clamp and the 9 m boundary: the guard sees it in the telemetry and takes the vertical
channel, judged by the simulator's truth:

* PX4 in its hold mode (AUTO.LOITER), told by DO_CHANGE_ALTITUDE to climb to 20 m (clamped to 8.5 m), in a
  3 m/s updraft: the guard streams its velocity setpoint, switches the vehicle to OFFBOARD and the peak stays
  within 2 cm of the boundary; with `flight_guard: false` the same flight passes the boundary; straight to
  the simulator it climbs above the ceiling.
* ArduPilot (GUID_OPTIONS 8) flying a mission above the ceiling in AUTO in a 1.7 m/s updraft: the guard
  switches it to GUIDED; the same three flights.
* ArduPilot in GUIDED after DO_REPOSITION to 20 m (a position target the vehicle flies itself) in a 3 m/s
  updraft: no mode change is needed; while the guard holds the channel a client's position targets are
  dropped (a STATUSTEXT says so), and the vehicle stays within 2 cm of the boundary.

Heights are the simulator's ground truth (`world.peak_m`); the client is altguard_tools.client (245/190).
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from gateway_world import config

from altguard_tools.campaign import HOME, SIM_CONFIG, place_vehicle
from altguard_tools.client import Client, mavlink
from altguard_tools.lockstep import World
from sim_vehicle.world import WorldConfig

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

BOUNDARY_M = 9.0
CEILING_M = 10.0
LIMIT_M = BOUNDARY_M + 0.02
OFF = "safety: {flight_guard: false}"
AP_AUTO, AP_GUIDED = 3, 4


def sim(updraft_mps: float, mass_factor: float = 1.0):
    params = SIM_CONFIG.params.replace(mass_kg=SIM_CONFIG.params.mass_kg * mass_factor)
    return dataclasses.replace(SIM_CONFIG, params=params, world=WorldConfig(updraft_mps=updraft_mps))


def start(w: World, height_m: float, ardupilot: bool) -> Client:
    place_vehicle(w.vehicle.ap, height_m, ardupilot)
    c = w.client()
    c.wait_for_vehicle(5.0)
    c.hold_for(0.8)
    return c


def change_altitude(gateway: str | None, updraft: float = 3.0) -> tuple[float, list[str], World]:
    """PX4 at 8.3 m in AUTO.LOITER, DO_CHANGE_ALTITUDE to 20 m, 8 s: (peak, STATUSTEXTs, world)."""
    with World(gateway=config(gateway) if gateway is not None else None, sim=sim(updraft, 1.18)) as w:
        c = start(w, 8.3, ardupilot=False)
        t0 = c.now()
        c.command(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, HOME[2] + 20.0, 0)
        c.hold_for(8.0)
        return w.peak_m, c.texts_since(t0), w


def test_a_hold_climbing_in_an_updraft_is_taken_to_offboard_and_stays_under_the_boundary() -> None:
    peak, texts, w = change_altitude("")
    print(f"PX4 hold, change altitude, 3 m/s updraft: through the gateway {peak:.3f} m")
    assert peak <= LIMIT_M
    assert any("flight guard" in t and "taking vertical control" in t for t in texts), texts
    assert w.app.flight_guard.takeovers >= 1
    unguarded, _, _ = change_altitude(OFF)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M
    direct, _, _ = change_altitude(None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M


def mission(gateway: str | None) -> tuple[float, set[int], list[str]]:
    """ArduPilot (GUID_OPTIONS 8) at 6.9 m in LOITER, a mission to 20 m flown in AUTO, 1.74 m/s updraft, 8 s:
    (peak, the modes the vehicle reported, STATUSTEXTs)."""
    cfg = config(gateway) if gateway is not None else None
    with World(gateway=cfg, sim=sim(1.74, 1.04), autopilot="ardupilot", params=("GUID_OPTIONS=8",)) as w:
        c = start(w, 6.93, ardupilot=True)
        lat, lon = HOME[0], HOME[1]
        items = [(16, lat, lon, 0.0), (16, lat, lon, 6.93), (16, lat + 8.0 / 111_320.0, lon, 20.0),
                 (16, lat, lon, 20.0)]
        assert c.upload_mission(items) == mavlink.MAV_MISSION_ACCEPTED
        t0 = c.now()
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, AP_AUTO) == mavlink.MAV_RESULT_ACCEPTED
        modes: set[int] = set()
        c.hold_for(8.0, lambda: modes.add(w.vehicle.ap.custom_mode))
        return w.peak_m, modes, c.texts_since(t0)


def test_an_ardupilot_mission_climbing_in_an_updraft_is_taken_to_guided_and_stays_under_the_boundary() -> None:
    peak, modes, texts = mission("")
    print(f"ArduPilot AUTO mission, 1.74 m/s updraft: through the gateway {peak:.3f} m, modes {sorted(modes)}")
    assert peak <= LIMIT_M
    assert AP_GUIDED in modes and any("taking vertical control" in t for t in texts), texts
    unguarded, modes, _ = mission(OFF)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M and AP_GUIDED not in modes
    direct, _, _ = mission(None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M


def reposition(gateway: str | None) -> tuple[float, list[str]]:
    """ArduPilot in GUIDED at 8.2 m, DO_REPOSITION (COMMAND_INT, relative) to 20 m, then the client streams
    position targets at 20 m for 6 s, 3 m/s updraft: (peak, STATUSTEXTs)."""
    cfg = config(gateway) if gateway is not None else None
    with World(gateway=cfg, sim=sim(3.0), autopilot="ardupilot", params=("GUID_OPTIONS=8",)) as w:
        c = start(w, 8.2, ardupilot=True)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        t0 = c.now()
        c.mav.command_int_send(1, 1, 6, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
                               round(HOME[0] * 1e7), round(HOME[1] * 1e7), 20.0)
        c.hold_for(2.0)
        c.hold_for(6.0, c.stream(lambda: c.position_target(0.0, 0.0, -20.0, type_mask=2552, frame=1), 0.05))
        return w.peak_m, c.texts_since(t0)


def test_a_guided_position_target_in_an_updraft_is_stopped_and_client_targets_wait() -> None:
    peak, texts = reposition("")
    print(f"ArduPilot GUIDED reposition, 3 m/s updraft: through the gateway {peak:.3f} m")
    assert peak <= LIMIT_M
    assert any("taking vertical control" in t for t in texts), texts
    assert any("flight guard has the vertical channel" in t for t in texts), texts
    unguarded, _ = reposition(OFF)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M
    direct, _ = reposition(None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M
