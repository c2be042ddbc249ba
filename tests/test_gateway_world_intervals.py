"""The `intervals` guard with the simulator (PX4 flavour, which honours SET_MESSAGE_INTERVAL) in the lockstep
world (altguard_tools.lockstep.World): a GCS asking the vehicle to stop (-1) or slow (250 ms = 4 Hz)
LOCAL_POSITION_NED through the gateway still receives it at the gateway's rate (50 Hz); straight to the
simulator the same requests stop and slow the stream. After the stop attempt, a climb at thrust 0.9 through
the gateway stays under the boundary (9 m, + 5 cm) by the simulator's ground truth, with the gateway's state
fresh all along (no fallback decision in its flight log). Rates are counted over 1 s of the vehicle's clock
(time_boot_ms)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway_world import config, flight_rows

from altguard_tools.client import PX4_OFFBOARD, Client, mavlink
from altguard_tools.lockstep import World
from gateway.config import DEFAULT_MESSAGE_RATES_HZ

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
NEEDED_HZ = DEFAULT_MESSAGE_RATES_HZ["LOCAL_POSITION_NED"]
SLOW_US = 250_000.0            # 4 Hz
LIMIT_M = 9.05


def position_rate_hz(c: Client, tick=None) -> float:
    """LOCAL_POSITION_NED per second of vehicle time, over 1 s at the client."""
    t0 = c.hold_for(1.0, tick)
    boot_ms = [m.time_boot_ms for m in c.messages_since(t0, "LOCAL_POSITION_NED")]
    if len(boot_ms) < 2:
        return float(len(boot_ms))
    return (len(boot_ms) - 1) / ((boot_ms[-1] - boot_ms[0]) / 1000.0)


def since_last_position_s(c: Client) -> float:
    return c.now() - max((t for t, m in c.received if m.get_type() == "LOCAL_POSITION_NED"), default=0.0)


def test_stopping_or_slowing_the_position_stream_works_straight_to_the_simulator() -> None:
    with World(gateway=None) as w:
        c = w.client()
        c.wait_for_vehicle(20.0)
        assert position_rate_hz(c) >= 0.9 * NEEDED_HZ
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, -1.0) == mavlink.MAV_RESULT_ACCEPTED
        c.wait(lambda: since_last_position_s(c) > 1.0, 5.0, "LOCAL_POSITION_NED to stop")
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, SLOW_US) == mavlink.MAV_RESULT_ACCEPTED
        c.wait(lambda: since_last_position_s(c) < 0.5, 5.0, "LOCAL_POSITION_NED to restart")
        slow = position_rate_hz(c)
    print(f"straight to the simulator: stopped, then {slow:.1f} Hz")
    assert slow < 5.0


def test_the_gateway_keeps_the_position_stream_and_a_full_thrust_climb_stays_under_the_boundary(
        tmp_path: Path) -> None:
    with World(gateway=config(), log_dir=tmp_path) as w:
        c = w.client()
        c.wait_for_vehicle(30.0)
        t0 = c.now()
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, -1.0) == mavlink.MAV_RESULT_ACCEPTED
        c.wait(lambda: "LOCAL_POSITION_NED interval kept at 20 ms" in "".join(c.texts_since(t0)), 5.0,
               "the notice (a STATUSTEXT in 50-character chunks)")
        after_stop = position_rate_hz(c)
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, SLOW_US) == mavlink.MAV_RESULT_ACCEPTED
        after_slow = position_rate_hz(c)
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, -1.0) == mavlink.MAV_RESULT_ACCEPTED
        idle = c.stream(lambda: c.attitude_target(0.0))
        c.hold_for(0.3, idle)                                    # a setpoint stream before OFFBOARD
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, tick=idle) == mavlink.MAV_RESULT_ACCEPTED
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0, tick=idle) == mavlink.MAV_RESULT_ACCEPTED
        c.wait(lambda: c.mode() == PX4_OFFBOARD, 5.0, "OFFBOARD", idle)
        up = c.stream(lambda: c.attitude_target(0.9))
        c.wait(lambda: c.height() > 8.5, 20.0, "the climb to the boundary", up)
        climbing = position_rate_hz(c, up)
        peak = w.peak_m
    rows = flight_rows(tmp_path)
    fallbacks = sum(r["fallback"] == "1" for r in rows)
    print(f"through the gateway: {after_stop:.1f} Hz after -1, {after_slow:.1f} Hz after {SLOW_US / 1000:g} ms, "
          f"{climbing:.1f} Hz climbing; peak {peak:.3f} m; {fallbacks}/{len(rows)} fallback decisions")
    assert after_stop >= 0.9 * NEEDED_HZ and after_slow >= 0.9 * NEEDED_HZ and climbing >= 0.9 * NEEDED_HZ
    assert peak <= LIMIT_M
    assert rows and fallbacks == 0
