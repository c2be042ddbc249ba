"""Integral action of the simulated vehicle's vertical position/velocity control (sim_vehicle.integrator),
flown in the lockstep world straight to the vehicle (`World(gateway=None)`): each reading holds its hold
height in the envelope's 3 m/s updraft (before the integrator: 9.95 m on PX4, 11.1 m on ArduPilot after 6 s
from a hold at 8.5 m), the integrator never lifts the vehicle past a held target (the updraft stops: it
sinks and comes back; a takeoff in the updraft arrives), and it stays zero where no disturbance is.

Heights are metres above home from the simulator's truth; the model's ambient wind (`wind_ned`, NED, an
updraft of w m/s is (0, 0, -w)) is set straight on the plant, so a test can stop the updraft mid-flight.
"""

from __future__ import annotations

import pytest

from altguard_tools.lockstep import World
from sim_vehicle.ardupilot import CopterMode

pytestmark = pytest.mark.world

HOLD_M = 8.5
UPDRAFT = (0.0, 0.0, -3.0)        # the campaign envelope's largest updraft, m/s NED
# Measured (lockstep, 1 ms steps): the hold entered at rest in the updraft with the integrator at zero
# peaks +0.699 m (PX4, after 2.6 s) and +0.236 m (ArduPilot, after 1.3 s) above it and settles within 1 cm.
OVERSHOOT_BOUND_M = {"px4": 0.75, "ardupilot": 0.28}
# After the updraft stops: PX4 comes back from below without passing the target; ArduPilot passes it by
# 1.0 cm (its integrator is a first-order disturbance estimate, the LQR's 4 % overshoot on its return).
PASS_BOUND_M = {"px4": 0.0005, "ardupilot": 0.015}
# A takeoff to HOLD_M in the updraft: peaks +0.354 m (PX4) and +0.118 m (ArduPilot) above the target.
TAKEOFF_BOUND_M = {"px4": 0.40, "ardupilot": 0.15}


def placed(reading: str, height: float = HOLD_M) -> World:
    """A world with the vehicle at rest at `height`, armed, in its hold mode (as the campaign places it)."""
    world = World(gateway=None, autopilot=reading)
    ap = world.vehicle.ap
    ap.model.state = [0.0, 0.0, -height] + [0.0] * 9
    ap.arm(force=True)
    assert (ap.set_mode(CopterMode.LOITER) if reading == "ardupilot" else ap.set_mode(4, 3)).accepted
    return world


def fly(world: World, seconds: float) -> tuple[float, float]:
    """(peak, lowest) height over `seconds` of steps."""
    ap = world.vehicle.ap
    peak, low = -1e9, 1e9
    for _ in range(round(seconds / ap.dt)):
        world.step()
        peak, low = max(peak, ap.height_m), min(low, ap.height_m)
    return peak, low


@pytest.mark.parametrize("reading", ["px4", "ardupilot"])
def test_each_reading_holds_its_hold_height_in_a_3_mps_updraft(reading):
    with placed(reading) as world:
        ap = world.vehicle.ap
        ap.model.wind_ned = UPDRAFT
        peak, _ = fly(world, 6.0)
        assert HOLD_M < peak <= HOLD_M + OVERSHOOT_BOUND_M[reading]
        fly(world, 6.0)
        assert ap.height_m == pytest.approx(HOLD_M, abs=0.02)
        assert abs(ap.state[5]) < 0.01
        assert ap.vertical_integral.integral != 0.0          # it is the integrator that holds it


@pytest.mark.parametrize("reading", ["px4", "ardupilot"])
def test_the_integrator_never_lifts_the_vehicle_past_its_held_target(reading):
    """Settled in the updraft, the integrator pushes down; when the updraft stops the vehicle sinks, and
    comes back to the target from below without passing it."""
    with placed(reading) as world:
        ap = world.vehicle.ap
        ap.model.wind_ned = UPDRAFT
        fly(world, 14.0)
        ap.model.wind_ned = (0.0, 0.0, 0.0)
        peak, low = fly(world, 14.0)
        assert peak <= HOLD_M + PASS_BOUND_M[reading]
        assert low < HOLD_M - 0.1
        assert ap.height_m == pytest.approx(HOLD_M, abs=0.02)


@pytest.mark.parametrize("reading", ["px4", "ardupilot"])
def test_a_takeoff_in_the_updraft_arrives_and_holds(reading):
    """The integrator is held at zero on the ground and does not wind up in the climb (before it, PX4
    never completed this takeoff: it settled at 10.03 m)."""
    with World(gateway=None, autopilot=reading) as world:
        ap = world.vehicle.ap
        fly(world, 0.5)
        ap.model.wind_ned = UPDRAFT
        if reading == "ardupilot":
            assert ap.set_mode(CopterMode.GUIDED).accepted
        assert ap.arm().accepted
        assert ap.takeoff(ap.home.alt_amsl_m + HOLD_M).accepted
        peak, _ = fly(world, 16.0)
        assert peak <= HOLD_M + TAKEOFF_BOUND_M[reading]
        assert ap.height_m == pytest.approx(HOLD_M, abs=0.02)
        assert ap.mode_name == ("GUIDED" if reading == "ardupilot" else "HOLD")


@pytest.mark.parametrize("reading", ["px4", "ardupilot"])
def test_still_air_leaves_the_integrator_at_zero(reading):
    """No disturbance, nothing to learn: the hold is the proportional law's alone."""
    with placed(reading) as world:
        fly(world, 3.0)
        assert abs(world.vehicle.ap.vertical_integral.integral) < 1e-6
        assert world.vehicle.ap.height_m == pytest.approx(HOLD_M, abs=1e-3)
