"""ArduPilot's stream groups (SRn_, REQUEST_DATA_STREAM) in the simulator, and the gateway's handling of a
GCS's REQUEST_DATA_STREAM against them, measured at the client in messages per virtual second (lockstep).

The simulator (sim_vehicle.mavlink_io ARDUPILOT_STREAM_GROUPS) reads REQUEST_DATA_STREAM as ArduPilot's
GCS_Param.cpp handle_request_data_stream and GCS_Common.cpp get_interval_for_stream do; the gateway passes a
GCS's request as sent (the GCS gets what it asked for) and sets its own messages again by
SET_MESSAGE_INTERVAL right after it (gateway.guards.intervals): no group is raised, so on a 57,600-baud
radio a GCS's MAV_DATA_STREAM_ALL at 4 Hz stays about what the GCS asked for plus the gateway's needs.
"""

from __future__ import annotations

from collections import Counter

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from altguard_tools.lockstep import World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

ALL, POSITION, EXTRA1, EXT_STAT = (mavlink.MAV_DATA_STREAM_ALL, mavlink.MAV_DATA_STREAM_POSITION,
                                   mavlink.MAV_DATA_STREAM_EXTRA1, mavlink.MAV_DATA_STREAM_EXTENDED_STATUS)
WINDOW_S = 4.0


def rates(client, seconds: float = WINDOW_S) -> dict[str, float]:
    """Messages per second of each type the client got over the next `seconds` (virtual)."""
    t0 = client.hold_for(seconds)
    counts = Counter(m.get_type() for t, m in client.received if t >= t0)
    return {k: v / seconds for k, v in counts.items()}


def world(through: bool, autopilot: str = "ardupilot") -> tuple[World, object]:
    w = World(gateway=load_config(None) if through else None, autopilot=autopilot)
    c = w.client()
    c.wait_for_vehicle(10.0)
    c.hold_for(3.0)                              # the gateway's own rate requests are done
    return w, c


def request(c, stream: int, rate: int, start_stop: int = 1) -> None:
    c.mav.request_data_stream_send(1, 1, stream, rate, start_stop)
    c.hold_for(1.0)


def near(measured: float, hz: float) -> bool:
    return abs(measured - hz) <= 1.0 / WINDOW_S + 0.01          # one message more or less in the window


# ------------------------------------------------------------------ the simulator, straight (ArduPilot's reading)

def test_the_simulator_sets_ardupilots_groups_and_leaves_the_rest() -> None:
    w, c = world(through=False)
    with w:
        before = rates(c)
        request(c, ALL, 4)
        after = rates(c)
        for name in ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
                     "ATTITUDE"):
            assert near(after.get(name, 0.0), 4.0), (name, after)
        for name in ("ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE", "HEARTBEAT"):          # in no group
            assert near(after.get(name, 0.0), before[name]), (name, before, after)
        request(c, POSITION, 0, start_stop=0)                                            # a stop
        after = rates(c)
        assert "LOCAL_POSITION_NED" not in after and "GLOBAL_POSITION_INT" not in after
        assert near(after["ATTITUDE"], 4.0)
        request(c, EXTRA1, 1001)                                                         # 1000 / 1001 = 0 ms: stop
        assert "ATTITUDE" not in rates(c)
        request(c, EXTRA1, 40000)                                                        # int16 < 0: one a minute
        assert rates(c).get("ATTITUDE", 0.0) <= 1.0 / WINDOW_S
        request(c, 99, 50)                                                               # no such group: nothing
        request(c, EXTRA1, 50, start_stop=2)                                             # neither start nor stop
        assert rates(c).get("ATTITUDE", 0.0) <= 1.0 / WINDOW_S


def test_the_simulators_group_overrides_set_message_interval_and_is_its_default() -> None:
    w, c = world(through=False)
    with w:
        lpn = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        assert c.command_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 20_000).result == 0      # 50 Hz
        request(c, POSITION, 2)                                                          # the group wins
        assert near(rates(c)["LOCAL_POSITION_NED"], 2.0)
        assert c.command_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 100_000).result == 0     # 10 Hz
        assert near(rates(c)["LOCAL_POSITION_NED"], 10.0)
        assert c.command_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 0).result == 0           # "default"
        assert near(rates(c)["LOCAL_POSITION_NED"], 2.0)                                 # the group's rate


def test_px4_ignores_request_data_stream() -> None:
    w, c = world(through=False, autopilot="px4")
    with w:
        request(c, ALL, 1)
        assert near(rates(c)["LOCAL_POSITION_NED"], 50.0)


# ------------------------------------------------------------------ through the gateway

def test_a_gcs_all_streams_request_is_kept_and_only_the_gateways_messages_are_set_again() -> None:
    """The issue's case: REQUEST_DATA_STREAM(ALL, 4 Hz) used to be rewritten to 50 Hz for every group, so
    every grouped message came at 50 Hz. Now the GCS's 4 Hz holds for all the messages the gateway does not
    need, the gateway's own come at its rates, and the total is what the two ask for."""
    w, c = world(through=True)
    with w:
        before = rates(c)
        request(c, ALL, 4)
        after = rates(c)
        rates_hz = w.gateway.gateway.message_rates_hz
        for name in ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"):          # the gateway's
            assert near(after[name], rates_hz[name]), (name, after)
        for name in ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT"):                     # the GCS's 4 Hz: not raised
            assert near(after[name], 4.0), (name, after)
        assert near(after["ATTITUDE_QUATERNION"], before["ATTITUDE_QUATERNION"])          # in no group
        raised = sum(hz for name, hz in after.items() if name not in rates_hz) - sum(
            hz for name, hz in before.items() if name not in rates_hz)
        assert raised <= 3 * 4.0                                   # SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT
        texts = " ".join(c.texts_since(0.0))
        assert "ALL stream 4 Hz; kept" in texts


@pytest.mark.parametrize("stream, rate, start_stop", [(POSITION, 0, 0), (POSITION, 2, 1), (EXTRA1, 1, 1),
                                                      (EXTRA1, 40000, 1), (ALL, 1, 1)])
def test_a_gcs_request_that_would_slow_the_gateways_messages_leaves_them_at_its_rates(
        stream, rate, start_stop) -> None:
    w, c = world(through=True)
    with w:
        request(c, stream, rate, start_stop)
        after = rates(c)
        rates_hz = w.gateway.gateway.message_rates_hz
        for name in ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"):
            assert near(after[name], rates_hz[name]), (name, after)
        if stream == ALL:
            assert near(after["SYS_STATUS"], 1.0) and near(after["GPS_RAW_INT"], 1.0)     # as the GCS asked


def test_a_gcs_request_for_a_group_the_gateway_does_not_need_passes_untouched() -> None:
    w, c = world(through=True)
    with w:
        t0 = c.now()
        request(c, EXT_STAT, 2)
        after = rates(c)
        assert near(after["SYS_STATUS"], 2.0) and near(after["GPS_RAW_INT"], 2.0) and near(after["MISSION_CURRENT"],
                                                                                           2.0)
        assert near(after["LOCAL_POSITION_NED"], 50.0)
        assert not [t for t in c.texts_since(t0) if "stream" in t]
