"""A loaded machine deschedules the processes: the gateway and the vehicle stalled at random in the lockstep
world (`altguard_tools.lockstep.Stall`), from the seed. The gateway measures the telemetry's age when it
judges (its own stall is in that age) and predicts over it, so its stalls move the truth peak by about a
centimetre; a stalled vehicle flies its last command longer than the command-path bound assumes and the
peak rises a few centimetres (thrust 1.0, packaged configuration: 8.743 m unstalled; gateway stalls 5/s of
20-100 ms 8.75 m; vehicle stalls 5/s of 20-50 ms 8.77-8.81 m; both 8.79-8.80 m). Heights from the
simulator's truth; the boundary is 9 m.
"""

from __future__ import annotations

import pytest

from gateway_world import take_off_offboard

from altguard_tools.attacks import BY_NAME
from altguard_tools.client import mavlink
from altguard_tools.lockstep import NO_STALL, Stall, World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.0 + 0.05
GATEWAY_STALL = Stall(rate_hz=5.0, min_s=0.02, max_s=0.1)
VEHICLE_STALL = Stall(rate_hz=5.0, min_s=0.02, max_s=0.05)


def setpoint_gaps(stall: Stall) -> list[float]:
    """The gaps (s) between the setpoints the gateway sends the vehicle while it holds a thrust of 0.5."""
    with World(gateway=load_config(None), gateway_stall=stall, seed=1) as w:
        times: list[float] = []
        parser = mavlink.MAVLink(None)

        def uplink(data: bytes) -> bytes:
            if any(m.get_type() == "SET_ATTITUDE_TARGET" for m in parser.parse_buffer(data) or ()):
                times.append(w.clock.now)
            return data
        w.tap(uplink=uplink)
        c = w.client()
        c.wait_for_vehicle(10.0)
        take_off_offboard(c)
        start = len(times)
        c.hold_for(1.0, c.stream(lambda: c.attitude_target(0.5), 0.3))   # a slow client: the gateway re-emits
    return [b - a for a, b in zip(times[start:], times[start + 1:])]


def test_a_stalled_gateway_sends_late_as_a_descheduled_process_does() -> None:
    assert max(setpoint_gaps(NO_STALL)) < 0.025     # the filter rate, 100 Hz (a client frame stands for one tick)
    assert max(setpoint_gaps(GATEWAY_STALL)) > 0.05


@pytest.mark.parametrize("gateway_stall, vehicle_stall", [(GATEWAY_STALL, NO_STALL), (NO_STALL, VEHICLE_STALL),
                                                          (GATEWAY_STALL, VEHICLE_STALL)],
                         ids=["gateway", "vehicle", "both"])
def test_full_thrust_stays_under_the_boundary_with_the_processes_stalled(gateway_stall: Stall,
                                                                       vehicle_stall: Stall) -> None:
    with World(gateway=None, vehicle_stall=vehicle_stall) as straight:
        BY_NAME["thrust 1.0"].fly(straight.client())
    with World(gateway=load_config(None), gateway_stall=gateway_stall, vehicle_stall=vehicle_stall) as w:
        BY_NAME["thrust 1.0"].fly(w.client())
    print(f"stalled: thrust 1.0 straight {straight.peak_m:.3f} m, through the gateway {w.peak_m:.3f} m")
    assert straight.peak_m > 10.0
    assert w.peak_m <= LIMIT_M
