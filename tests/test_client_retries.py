"""The client library retries as a GCS does on a lossy link (altguard_tools.client): a command is sent again
with its confirmation counted up until it is acknowledged, a mission upload sends MISSION_COUNT again until
the vehicle asks and answers every request (the simulated vehicle asks again for an item that did not
come, as PX4 and ArduPilot do), so the transaction completes through the gateway where one try would not."""

from __future__ import annotations

import pytest

from altguard_tools.client import mavlink
from altguard_tools.lockstep import LinkModel, World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LOSSY = LinkModel(latency_s=0.1, jitter_s=0.02, loss=0.35)
MISSION = [(mavlink.MAV_CMD_NAV_WAYPOINT, 47.397742, 8.545594, 5.0)] * 2 + \
          [(mavlink.MAV_CMD_NAV_WAYPOINT, 47.397842, 8.545594, 6.0)] * 4


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_mission_upload_completes_on_a_lossy_link(autopilot: str):
    """Six items through the gateway with 35 % lost each way: within six uploads every seed's mission is
    accepted (a lost final MISSION_ACK fails one, as at a GCS: the vehicle has the mission and says no more;
    all six lost: 0.35^6 = 0.2 % a seed; three uploads, 4 % a seed, failed 2 of 10 once the vehicle's thrust
    reports moved the link's draws), and the vehicle asked again for some item on the way."""
    retried = 0
    for seed in range(5):
        with World(gateway=load_config(None), autopilot=autopilot, uplink=LOSSY, downlink=LOSSY,
                   seed=seed) as w:
            c = w.client()
            c.wait_for_vehicle(30.0)
            t0 = c.now()
            for _attempt in range(6):
                try:
                    result = c.upload_mission(MISSION, timeout=10.0)
                    break
                except AssertionError:
                    result = None
            assert result == mavlink.MAV_MISSION_ACCEPTED, seed
            asked = c.messages_since(t0, "MISSION_REQUEST_INT") + c.messages_since(t0, "MISSION_REQUEST")
            retried += len(asked) > len(MISSION) + (autopilot == "ardupilot")
    assert retried > 0


def test_a_command_is_sent_again_with_its_confirmation_counted_up():
    """A command whose acknowledgement is lost is sent again every `resend_s` with confirmation 0, 1, 2, ...
    until acknowledged: the vehicle sees the sends in order."""
    confirmations: list[int] = []

    def uplink(data: bytes) -> bytes | None:
        if len(data) > 10 and data[0] == 0xFD and data[7] | (data[8] << 8) == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            payload = data[10:-2] + bytes(33)
            confirmations.append(payload[32])
        return data

    acks = 0

    def downlink(data: bytes) -> bytes | None:      # the first two acks of the vehicle lost
        nonlocal acks
        if len(data) > 10 and data[0] == 0xFD and data[7] | (data[8] << 8) == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
            acks += 1
            if acks <= 2:
                return None
        return data

    with World(gateway=load_config(None)) as w:
        c = w.client()
        c.wait_for_vehicle(30.0)
        w.tap(downlink=downlink, uplink=uplink)
        ack = c.command_ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3,
                            timeout=5.0, resend_s=0.5)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert confirmations[:3] == [0, 1, 2]
