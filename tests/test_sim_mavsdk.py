"""End-to-end: MAVSDK 4.x (the native Python binding) flies `sim-vehicle` as it would fly PX4.

The simulator listens on a port it bound (asked for port 0, named in its first line) and MAVSDK sends to
it (udpout; no port chosen by the test for being free). MAVSDK connects, reads params (float and INT32),
arms, takes off (MIS_TAKEOFF_ALT), runs offboard with `set_attitude` then `set_position_ned`, reads position
and attitude, stops offboard (HOLD) and lands (disarms on touchdown).
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from support import ManagedProcess, python_module

from altguard_tools.processes import wait_for_line

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import Attitude, PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

pytestmark = pytest.mark.e2e


async def poll(read, predicate, timeout: float, what: str):
    """Await `read()` every 50 ms until `predicate(value)`; return the value, or fail after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = await read()
        if predicate(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what} (last: {value})")
        await asyncio.sleep(0.05)


async def fly(port: int) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "no autopilot found"
        action, offboard = ActionAsync(system), OffboardAsync(system)
        telemetry, param = TelemetryAsync(system), ParamAsync(system)

        hover = await param.get_param_float("MPC_THR_HOVER")
        assert 0.39 < hover < 0.41
        assert await param.get_param_int("MAV_SYS_ID") == 1
        await param.set_param_int("COM_RC_IN_MODE", 1)
        assert await param.get_param_int("COM_RC_IN_MODE") == 1
        takeoff_alt = await param.get_param_float("MIS_TAKEOFF_ALT")
        assert takeoff_alt == pytest.approx(2.5)

        await poll(telemetry.position, lambda p: math.isfinite(p.relative_altitude_m), 10.0, "GPS position")
        await action.arm()
        await poll(telemetry.armed, bool, 5.0, "armed")
        await action.takeoff()
        await poll(telemetry.flight_mode, lambda m: m in (FlightMode.TAKEOFF, FlightMode.HOLD), 5.0, "TAKEOFF")
        await poll(telemetry.position, lambda p: abs(p.relative_altitude_m - takeoff_alt) < 0.2, 30.0,
                   "takeoff altitude")
        await poll(telemetry.flight_mode, lambda m: m == FlightMode.HOLD, 20.0, "HOLD after takeoff")
        assert await telemetry.in_air()

        # offboard attitude + thrust: slightly above hover climbs
        start_alt = (await telemetry.position()).relative_altitude_m
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, hover + 0.05))
        await offboard.start()
        await poll(telemetry.flight_mode, lambda m: m == FlightMode.OFFBOARD, 5.0, "OFFBOARD")
        await poll(telemetry.position, lambda p: p.relative_altitude_m > start_alt + 0.5, 10.0, "climb")
        # a small roll command shows in the attitude telemetry
        await offboard.set_attitude(Attitude(5.0, 0.0, 0.0, hover))
        await poll(telemetry.attitude_euler, lambda a: abs(a.roll_deg - 5.0) < 1.0, 5.0, "roll 5 deg")

        # offboard position
        await offboard.set_position_ned(PositionNedYaw(1.5, -1.0, -4.0, 0.0))
        pv = await poll(telemetry.position_velocity_ned,
                        lambda v: math.dist((v.position.north_m, v.position.east_m, v.position.down_m),
                                            (1.5, -1.0, -4.0)) < 0.2, 30.0, "offboard position")
        assert abs(pv.velocity.down_m_s) < 0.5
        attitude = await telemetry.attitude_euler()
        assert abs(attitude.roll_deg) < 5.0 and abs(attitude.pitch_deg) < 5.0
        q = await telemetry.attitude_quaternion()          # ATTITUDE_QUATERNION agrees with ATTITUDE
        yaw_q = math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z)))
        assert abs((yaw_q - attitude.yaw_deg + 180.0) % 360.0 - 180.0) < 2.0
        position = await telemetry.position()
        assert position.relative_altitude_m == pytest.approx(4.0, abs=0.3)
        assert position.absolute_altitude_m == pytest.approx(488.0 + 4.0, abs=0.3)

        await offboard.stop()
        await poll(telemetry.flight_mode, lambda m: m == FlightMode.HOLD, 5.0, "HOLD after offboard stop")
        await action.land()
        await poll(telemetry.armed, lambda armed: not armed, 40.0, "disarmed after landing")
        await poll(telemetry.landed_state, lambda s: s == LandedState.ON_GROUND, 5.0, "ON_GROUND")  # 1 Hz stream


def test_mavsdk_arm_takeoff_offboard_attitude_and_position(tmp_path):
    with ManagedProcess(python_module("sim_vehicle.cli", "--connect", "udpin:127.0.0.1:0"),
                        tmp_path / "sim") as sim:
        assert sim.proc is not None
        port = int(wait_for_line(sim.stderr_path, r"on udpin:127\.0\.0\.1:(\d+)", sim.proc).group(1))
        asyncio.run(asyncio.wait_for(fly(port), timeout=150.0))
        assert sim.returncode is None
        assert sim.stop() == 0
    assert "Traceback" not in sim.stderr_text()
