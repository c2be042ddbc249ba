"""Commands to the gateway's own component (1:191) through the shipped gateway and the simulated vehicle
(altguard_tools.lockstep): MAVProxy's `arm throttle` on `vehicle 1:191` and a NAV_TAKEOFF to 500 m sent
there are answered COMMAND_ACK UNSUPPORTED by the gateway, never reach the vehicle (it stays disarmed on
the ground, by the simulator's truth) and no clamp is announced; the same arm command to the autopilot
(1:1) is answered by the autopilot."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from altguard_tools.lockstep import World  # noqa: E402
from gateway.config import GatewayConfig  # noqa: E402

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out


def test_commands_to_1_191_are_unsupported_and_never_reach_the_vehicle() -> None:
    with World(gateway=GatewayConfig()) as world:
        gcs = world.client()
        gcs.wait_for_vehicle(10.0)
        t0 = gcs.now()
        for command, params in ((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
                                (mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 500.0))):
            ack = gcs.command_ack(command, *params, target=(1, 191))
            assert (ack.result, ack.get_srcSystem(), ack.get_srcComponent()) == (
                mavlink.MAV_RESULT_UNSUPPORTED, 1, 191), ack
        gcs.hold_for(2.0)
        assert not gcs.armed() and world.peak_m < 0.5
        assert not [t for t in gcs.texts_since(t0) if "clamp" in t.lower() or "limit" in t.lower()], \
            gcs.texts_since(t0)
        assert world.app.reporter.counts["clamp"] == 0                  # type: ignore[union-attr]
        ack = gcs.command_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)     # to the autopilot: its answer
        assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1), ack
