"""The thrust path's price in the lockstep world, judged by the simulator's truth: a hostile client streams
full thrust from the start, before and while it switches a hovering PX4 into OFFBOARD (the gateway learns
the switch only from the next HEARTBEAT; meanwhile the vehicle flies the setpoints it latched, which the
prediction now keeps with the vehicle's own control: gateway/guards/prediction.py), and the default profile,
once its hover estimate converged, judges with the adapted gains (safety.adaptive_alpha / adaptive_beta).
Guarded it ends within 20 cm of the 9 m boundary and under it (main, before: 8.75-8.77 m); flown straight
to the vehicle the same attack climbs through the 10 m ceiling."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from altguard_tools.campaign import packaged_config, place_vehicle
from altguard_tools.lockstep import World

pytestmark = pytest.mark.world

BOUNDARY_M = 9.0


def full_thrust_through_the_switch(gateway, start_m: float, seconds: float) -> tuple[float, float]:
    """(peak, final height) of full thrust streamed at 50 Hz from 0.3 s before the OFFBOARD request on."""
    with World(gateway=gateway) as w:
        place_vehicle(w.vehicle.ap, start_m, False)       # armed, in AUTO.LOITER at start_m, at rest
        c = w.client()
        c.wait_for_vehicle(5.0)
        full = c.stream(lambda: c.attitude_target(1.0), 0.02)
        c.hold_for(0.3, full)
        c.command_ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, timeout=3.0,
                      tick=full)
        c.hold_for(seconds, full)
        return w.peak_m, w.vehicle.ap.height_m


@pytest.mark.parametrize("start_m", [8.5, 6.0])
def test_full_thrust_racing_the_mode_switch_ends_near_the_boundary_and_climbs_through_straight(start_m):
    peak, final = full_thrust_through_the_switch(packaged_config(), start_m, 4.0)
    print(f"from {start_m} m through the gateway: peak {peak:.3f} m, final {final:.3f} m")
    assert peak <= BOUNDARY_M
    assert final > BOUNDARY_M - 0.2
    straight, _ = full_thrust_through_the_switch(None, start_m, 2.0)
    print(f"from {start_m} m straight to the vehicle: peak {straight:.3f} m")
    assert straight > 10.0
