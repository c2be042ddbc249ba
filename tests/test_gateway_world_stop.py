"""The gateway stopped while the vehicle is under its external control hands the vehicle over: the held
setpoint's neutral version, judged, and a request for the vehicle's hold mode (`Gateway.hand_over`, what
`gateway` does on SIGINT/SIGTERM). Without it (SIGKILL, or the gateway before it) the vehicle goes on
executing the last command, judged for a horizon of one filter period, until its own loss timer (PX4
COM_OF_LOSS_T, 0.5 s here), judged by nobody, then its HOLD: a climb the filter had just released coasts on
past the boundary.

This is how tests/test_gateway_e2e_params.py's thrust-0.9 flight once peaked at 7.0549 m against 7.05 m on
a loaded machine: the hover estimate converged late, the adapted filter released the climb, and the test
stopped the gateway mid-climb. In the lockstep world the same stop 4.6 s into that flight peaks at 7.076 m
without the hand-over, 6.392 m with it (the gateway running never lets it past 6.73 m).

The stop comes right after the gateway sent the vehicle a climbing thrust within 1.5 m of the boundary
(the packaged configuration: ceiling 10 m, boundary 9 m); heights from the simulator's truth.
"""

from __future__ import annotations

import pytest

from gateway_world import take_off_offboard, thrust_stream

from altguard_tools.client import mavlink
from altguard_tools.lockstep import World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

BOUNDARY_M = 9.0
LIMIT_M = BOUNDARY_M + 0.05
CLIMBING_THRUST = 0.6            # above the vehicle's hover thrust (0.4): the filter released a climb
NEAR_M = 1.5                     # within this of the boundary


def fly_and_stop(hand_over: bool) -> tuple[float, float, str]:
    """Thrust 0.9 until the gateway releases a climb near the boundary, then the gateway stops. Returns
    (truth peak, height at the stop, the vehicle's mode 0.2 s after the stop)."""
    with World(gateway=load_config(None)) as w:
        sent: list[float] = []       # the thrust of every SET_ATTITUDE_TARGET the gateway sent the vehicle
        parser = mavlink.MAVLink(None)

        def uplink(data: bytes) -> bytes:
            for m in parser.parse_buffer(data) or ():
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    sent.append(m.thrust)
            return data
        w.tap(uplink=uplink)
        c = w.client()
        c.wait_for_vehicle(10.0)
        take_off_offboard(c)
        ap = w.vehicle.ap
        c.wait(lambda: ap.height_m > BOUNDARY_M - NEAR_M and sent and sent[-1] >= CLIMBING_THRUST, 30.0,
               "a climb released near the boundary", thrust_stream(c, 0.9))
        stopped_at = ap.height_m
        w.stop_gateway(hand_over)
        c.close()
        w.run_for(0.2)
        mode = ap.mode_name
        w.run_for(5.0)
        return w.peak_m, stopped_at, mode


def test_a_stopped_gateway_hands_the_vehicle_over_to_its_hold_mode() -> None:
    killed, killed_at, killed_mode = fly_and_stop(hand_over=False)
    stopped, stopped_at, stopped_mode = fly_and_stop(hand_over=True)
    print(f"stopped at {stopped_at:.3f} m: peak {stopped:.3f} m with the hand-over ({stopped_mode} after 0.2 s), "
          f"{killed:.3f} m without ({killed_mode})")
    assert abs(killed_at - stopped_at) < 1e-9          # the same flight up to the stop
    assert killed > LIMIT_M, f"without the hand-over the climb peaks at {killed:.3f} m"
    assert killed_mode == "OFFBOARD"                   # on the last command until its loss timer
    assert stopped_mode == "HOLD"
    assert stopped <= LIMIT_M
