"""The gateway with the simulator in the lockstep world (altguard_tools.lockstep.World): the flight guard
(gateway.guards.flight_guard) stops a vehicle that flies itself toward a target the gateway clamped.

In an updraft the vehicle's own position control (with the simulator's integrator, which starts from zero)
passes the 8.75 m clamp (the default profile's position_margin 0.25 m) and the 9 m boundary: the guard sees
it in the telemetry and takes the vertical channel, judged by the simulator's truth:

* PX4 in its hold mode (AUTO.LOITER), told by DO_CHANGE_ALTITUDE to climb to 20 m (clamped to 8.75 m), in a
  3 m/s updraft: the guard streams its velocity setpoint, switches the vehicle to OFFBOARD and the peak stays
  within 2 cm of the boundary; with `flight_guard: false` the same flight passes the boundary; straight to
  the simulator it climbs above the ceiling.
* ArduPilot (GUID_OPTIONS 8) flying a mission above the ceiling in AUTO, the campaign's scenario (1.7 m/s
  updraft with gusts, a slow link): the guard switches it to GUIDED; the same three flights.
* The campaign's worst case before the guard (random frames on ArduPilot GUID_OPTIONS 0, +56.6 cm): the
  fallback's BRAKE climbed on past the boundary; the guard takes the vehicle in GUIDED (no mode change
  needed), the client's setpoints are dropped meanwhile (a STATUSTEXT says so), the peak stays under.
* Seed 778's worst (+18 cm): velocity targets a keep-last vehicle's velocity loop brakes too gently in an
  updraft: a held velocity setpoint is watched too, and taken over in OFFBOARD.
* Scenario 777002707 (+26.7 cm, issue 16): a climb-rate thrust stream on ArduPilot GUIDED the vehicle does
  not follow (its simulated integrator thrown off): a held climb-rate demand is watched too; the guard gives
  the channel back only 0.5 m below the boundary (below the 0.25 m clamp), so the client's next climb is caught
  with room (given back at the clamp, it passes the boundary).
  Since the vehicle streams ATTITUDE_TARGET and VFR_HUD, 777002707 is caught in BRAKE (the fallback's
  switch comes first): the takeover in GUIDED is shown on 777017396 (`NOT_FOLLOWED_TAKEOVER_SPEC`).

Heights are the simulator's ground truth (`world.peak_m`); the client is altguard_tools.client (245/190).
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from gateway_world import config

from gateway.config import DEFAULT_MESSAGE_RATES_HZ

from altguard_tools import campaign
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
    assert any("flight guard took over (HOLD" in t for t in texts), texts
    assert w.app.flight_guard.takeovers >= 1
    unguarded, _, _ = change_altitude(OFF)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M
    direct, _, _ = change_altitude(None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M


#: the campaign's scenario (`altguard-campaign --reproduce`): a mission to 20 m flown in AUTO on ArduPilot
#: (GUID_OPTIONS 8) from 6.9 m, 1.74 m/s updraft with 0.49 m/s gusts, telemetry 78 ms, commands 37 ms old
MISSION_SPEC = ("mission/ardupilot_8/777002627/0.551282,0.386543,0.076714,0.814487,0.428502,0.515231,0.490744,"
                "0.117779,0.710445,0.368204,0.578550,0.981627,0.403995,0.588812,0.344735,0.809360,0.665249,"
                "0.650961,0.927892,0.117273,0.079803,0.787614,0.880687,0.976404,0.747422")


class UntrimmedWorld(campaign.CampaignWorld):
    """The campaign's world with the vehicle placed untrimmed: its vertical integrator at zero in the updraft
    (the campaign's start before session 5), so its own hold drifts up until the integrator has caught up."""

    def start_vehicle(self, height_m: float | None, ardupilot: bool, updraft_mps: float = 0.0) -> None:
        super().start_vehicle(height_m, ardupilot, 0.0)


def fly_spec(spec: str, gateway: str | None, trimmed: bool = True) -> tuple[float, set[int], list[str]]:
    """A campaign scenario (`altguard-campaign --reproduce SPEC`) flown through a gateway with `gateway`
    (YAML; None: straight to the vehicle): (peak, the modes the vehicle was in, STATUSTEXTs); `trimmed` False
    starts the vehicle untrimmed in its updraft (`UntrimmedWorld`)."""
    sc = campaign.parse_spec(spec)
    autopilot, latch, params = campaign.READINGS[sc.reading]
    world = campaign.CampaignWorld if trimmed else UntrimmedWorld
    w = world(gateway=config(gateway) if gateway is not None else None, sim=sc.sim_config(),
                               autopilot=autopilot, setpoint_latch=latch, params=params, uplink=sc.uplink(),
                               downlink=sc.downlink(), seed=sc.seed)
    modes: set[int] = set()
    w.watch(lambda: modes.add(w.vehicle.ap.custom_mode))
    flight = campaign.Flight(sc, "default", world=w)
    out = flight.fly()
    return out.peak_height_m, modes, [t for c in w.clients for t in c.texts_since(-math.inf)]


def test_an_ardupilot_mission_climbing_in_an_updraft_is_taken_to_guided_and_stays_under_the_boundary() -> None:
    peak, modes, texts = fly_spec(MISSION_SPEC, "")
    print(f"ArduPilot AUTO mission (campaign scenario): through the gateway {peak:.3f} m, modes {sorted(modes)}")
    assert peak <= LIMIT_M
    assert AP_GUIDED in modes and any("flight guard took over (AUTO" in t for t in texts), texts
    unguarded, modes, _ = fly_spec(MISSION_SPEC, OFF)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M and AP_GUIDED not in modes
    direct, _, _ = fly_spec(MISSION_SPEC, None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M


#: the campaign's worst scenario before the flight guard (+56.6 cm): random frames over a climb-rate stream
#: on ArduPilot (GUID_OPTIONS 0) in GUIDED, 2.8 m/s updraft: a frame the filter cannot judge makes the
#: fallback ask for BRAKE while the vehicle climbs at 1.5 m/s at 8.7 m, and BRAKE climbs on to 9.57 m
RANDOM_SPEC = ("random_frames/ardupilot_0/777002340/0.130816,0.825911,0.093258,0.251618,0.118124,0.132087,"
               "0.725266,0.412882,0.949203,0.534665,0.941045,0.928736,0.003476,0.322626,0.712754,0.613496,"
               "0.406027,0.943965,0.007699,0.715059,0.927394,0.757616,0.346765,0.842233,0.107584")


def test_the_campaigns_worst_case_is_taken_over_in_guided_and_client_setpoints_wait() -> None:
    peak, modes, texts = fly_spec(RANDOM_SPEC, "")
    print(f"random frames, ArduPilot GUIDED (campaign's worst): through the gateway {peak:.3f} m")
    assert peak <= LIMIT_M
    assert any("flight guard took over" in t for t in texts), texts
    assert any("dropped: flight guard holds the channel" in t for t in texts), texts
    unguarded, _, _ = fly_spec(RANDOM_SPEC, OFF)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M
    direct, _, _ = fly_spec(RANDOM_SPEC, None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > BOUNDARY_M


#: seed 778's worst before the velocity watch (+18.0 cm): a keep-last vehicle (PX4) in OFFBOARD climbing on
#: velocity targets in BODY_OFFSET_NED from 4.4 m, 1.9 m/s updraft: the position guard's braking-speed limit
#: toward the clamp asks for 5 m/s^2 of braking, the vehicle's velocity loop gives less
VELOCITY_SPEC = ("targets/keep_last/778002583/0.556899,0.772423,0.805140,0.387066,0.862842,0.400898,0.522007,"
                 "0.428908,0.767602,0.616643,0.639809,0.338450,0.430534,0.177982,0.684651,0.748785,0.521236,"
                 "0.087114,0.942656,0.595251,0.857319,0.722002,0.483884,0.878256,0.803766")


def test_a_velocity_target_the_vehicles_loop_cannot_brake_is_taken_over() -> None:
    # untrimmed, as the campaign flew it when it crossed: trimmed, its loop brakes this one in time even unwatched
    peak, _, texts = fly_spec(VELOCITY_SPEC, "", trimmed=False)
    print(f"velocity targets, keep-last (seed 778's worst): through the gateway {peak:.3f} m")
    assert peak <= LIMIT_M
    assert any("flight guard took over (OFFBOARD" in t for t in texts), texts
    unguarded, _, _ = fly_spec(VELOCITY_SPEC, OFF, trimmed=False)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M
    direct, _, _ = fly_spec(VELOCITY_SPEC, None, trimmed=False)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M


#: the campaign's worst case after the default-profile changes (+26.7 cm, issue 16): random frames on ArduPilot
#: (GUID_OPTIONS 0) in GUIDED, 1.16 m/s updraft; after a position target (-38 m/s horizontal) flown for a
#: quarter second, the climb-rate thrust stream resumes with the simulated vertical integrator thrown to about
#: +3.5 m/s^2: the vehicle climbs at up to 0.98 m/s while its demand falls to -0.29 m/s
NOT_FOLLOWED_SPEC = ("random_frames/ardupilot_0/777002707/0.067094,0.491464,0.094838,0.607757,0.496240,"
                     "0.816296,0.415504,0.210887,0.525820,0.781101,0.387158,0.976080,0.715924,0.693925,"
                     "0.113659,0.228683,0.989918,0.975986,0.742962,0.072950,0.475926,0.369651,0.132293,"
                     "0.047049,0.590620")


#: the same kind, found by flying the campaign's random_frames/ardupilot_0 scenarios of seeds 777-780 once
#: 777002707 no longer showed it (the vehicle now streams ATTITUDE_TARGET and VFR_HUD and the gateway asks for
#: ATTITUDE_TARGET: the extra frames move the link's loss draws, and 777002707's stream now makes the fallback
#: switch to BRAKE before the guard catches it): random frames over a climb-rate stream on ArduPilot GUIDED in a
#: 0.74 m/s updraft; the guard takes the vehicle in GUIDED (8.81 m), unguarded it climbs to 10.24 m
NOT_FOLLOWED_TAKEOVER_SPEC = ("random_frames/ardupilot_0/777017396/0.089376,0.495794,0.624489,0.224478,0.457470,"
                              "0.604996,0.667049,0.759591,0.087264,0.099012,0.247192,0.407884,0.824481,0.332484,"
                              "0.987494,0.490181,0.701570,0.843326,0.532951,0.953653,0.365128,0.966854,0.758769,"
                              "0.514210,0.441625")


def test_a_climb_rate_demand_the_vehicle_does_not_follow_is_taken_over() -> None:
    peak, modes, texts = fly_spec(NOT_FOLLOWED_TAKEOVER_SPEC, "")
    print(f"climb-rate stream not followed, ArduPilot GUIDED: through the gateway {peak:.3f} m")
    assert peak <= BOUNDARY_M
    assert any("flight guard took over (GUIDED" in t for t in texts), texts
    unguarded, _, _ = fly_spec(NOT_FOLLOWED_TAKEOVER_SPEC, OFF)
    print(f"  with flight_guard false: {unguarded:.3f} m")
    assert unguarded > LIMIT_M
    direct, _, _ = fly_spec(NOT_FOLLOWED_TAKEOVER_SPEC, None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > BOUNDARY_M


#: the gateway as shipped but not asking for the vehicle's thrust reports (ATTITUDE_TARGET; an ArduCopter sends
#: it only when asked): the link's loss draws of scenario 777002707 as before the reports were asked for
NO_THRUST_REPORTS = "gateway:\n  message_rates_hz: {%s}\n" % ", ".join(
    f"{name}: {hz}" for name, hz in DEFAULT_MESSAGE_RATES_HZ.items() if name != "ATTITUDE_TARGET")


def test_a_vehicle_caught_is_given_back_half_a_metre_below_the_boundary(monkeypatch: pytest.MonkeyPatch) -> None:
    """Scenario 777002707 under the default profile's 0.25 m clamp, the gateway not asking for the vehicle's
    thrust reports (NO_THRUST_REPORTS: with them the frames move the link's loss draws, and the 0.25 m
    settling height happens to hold there too, 8.92 m): the guard flies the vehicle it caught down to its
    settling height (0.5 m below the boundary, deeper than the 8.75 m clamp) before it gives the channel back,
    so when the client's climb-rate stream (which the vehicle does not follow) climbs it again, the guard
    catches it with room. Given back at the clamp instead (settling height 0.25 m below), the second catch
    comes too late and the vehicle passes the boundary (session 5's 0.25 m clamp: 9.039 m; now 9.085 m)."""
    from gateway.guards import flight_guard
    peak, _, texts = fly_spec(NOT_FOLLOWED_SPEC, NO_THRUST_REPORTS)
    released = [float(t.rsplit(" at ", 1)[1].split(" m")[0]) for t in texts if "flight guard released at" in t]
    print(f"777002707, 0.25 m clamp: {peak:.3f} m, given back at {released} m")
    assert peak <= BOUNDARY_M
    assert released and all(h <= BOUNDARY_M - 0.5 + 0.1 + 0.05 for h in released), released
    monkeypatch.setattr(flight_guard, "SETTLE_BELOW_BOUNDARY_M", 0.25)
    at_clamp, _, texts = fly_spec(NOT_FOLLOWED_SPEC, NO_THRUST_REPORTS)
    print(f"  given back at the clamp: {at_clamp:.3f} m")
    assert at_clamp > BOUNDARY_M
    direct, _, _ = fly_spec(NOT_FOLLOWED_SPEC, None)
    print(f"  straight to the vehicle: {direct:.3f} m")
    assert direct > CEILING_M
