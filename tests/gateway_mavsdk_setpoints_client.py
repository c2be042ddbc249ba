"""A MAVSDK 4.x client for the gateway's setpoint/command/mission end-to-end tests, run as a subprocess (the
native library stays out of pytest's process). Prints one JSON line with what it saw.

    python tests/gateway_mavsdk_setpoints_client.py URL clamp    # fly: takeoff, position, velocity, mission, land
    python tests/gateway_mavsdk_setpoints_client.py URL deny     # no flight: refused param, goto, mission

`clamp` (a gateway with `commands: clamp`, `mission: clamp`): a faster landing (MPC_LAND_SPEED), then
`set_takeoff_altitude(20)` (the gateway clamps the PARAM_SET, so MAVSDK sees another value and reports an
error), arm, `takeoff()` (NaN altitude: the clamped MIS_TAKEOFF_ALT), HOLD; then four OFFBOARD stretches,
each ended by `offboard.stop()` (HOLD): down to 3 m, `set_position_ned` 12 m up, down to 3 m,
`set_velocity_ned` climbing at 3 m/s; a mission with a 30 m waypoint uploaded and downloaded back
(mission_raw; downloads are not guarded, so they show what the vehicle stored); `land()`, disarmed.
`deny` (a gateway with `commands: deny`, `mission: reject`): `set_takeoff_altitude(20)` (refused, the
vehicle keeps 2.5 m), `goto_location` 30 m up (DO_REPOSITION: DENIED), a 5 m mission (accepted), a 30 m
mission (refused), the mission downloaded back.
Heights are metres above home as MAVSDK reports them (the tests judge with the simulator's truth log).
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from typing import Any, Awaitable, Callable

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mission_raw import MissionItem
from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode

MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
HOME = (47.397742, 8.545594)          # the bundled simulator's home (config/bicopter.yaml)


class Client:
    def __init__(self, system: Any) -> None:
        self.action, self.offboard = ActionAsync(system), OffboardAsync(system)
        self.telemetry, self.param = TelemetryAsync(system), ParamAsync(system)
        self.mission = MissionRawAsync(system)
        self.height = math.nan
        self.vz = math.nan
        self.peak = -math.inf
        self.mode: Any = None
        self.texts: list[str] = []

    async def watch(self) -> list[asyncio.Future]:
        async def position() -> None:
            async for pv in self.telemetry.subscribe_position_velocity_ned():
                self.height, self.vz = -pv.position.down_m, pv.velocity.down_m_s
                self.peak = max(self.peak, self.height)

        async def mode() -> None:
            async for m in self.telemetry.subscribe_flight_mode():
                self.mode = m

        async def text() -> None:
            async for st in self.telemetry.subscribe_status_text():
                self.texts.append(st.text)

        return [asyncio.ensure_future(f()) for f in (position, mode, text)]

    async def until(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what} "
                                   f"(height {self.height:.2f}, mode {self.mode})")
            await asyncio.sleep(0.05)

    async def settle(self, height: float, timeout: float) -> None:
        """Wait until the height is within 0.2 m of `height` and nearly still."""
        await self.until(lambda: abs(self.height - height) < 0.2 and abs(self.vz) < 0.2, timeout,
                         f"height {height} m")

    async def stretch(self, start: Callable[[], Awaitable[None]], body: Callable[[], Awaitable[None]]) -> None:
        """One OFFBOARD stretch: first setpoint, offboard.start(), body, offboard.stop() (HOLD)."""
        await start()
        await self.offboard.start()
        await self.until(lambda: self.mode == FlightMode.OFFBOARD, 5.0, "OFFBOARD")
        await body()
        await self.offboard.stop()
        await self.until(lambda: self.mode == FlightMode.HOLD, 5.0, "HOLD")
        await asyncio.sleep(0.5)          # HOLD shows in the truth log between two stretches


async def attempt(coro: Awaitable[Any]) -> str:
    """'ok' or the error's text."""
    try:
        await coro
        return "ok"
    except Exception as e:   # MAVSDK raises one error class per plugin
        return f"{type(e).__name__}: {e}"


def waypoint(seq: int, height: float) -> MissionItem:
    return MissionItem(seq, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
                       0.0, 0.0, 0.0, math.nan, int(HOME[0] * 1e7) + 100 * seq, int(HOME[1] * 1e7), height, 0)


async def downloaded_heights(c: Client) -> list[float]:
    return [item.z for item in await c.mission.download_mission()]


async def fly_clamp(c: Client) -> dict[str, Any]:
    out: dict[str, Any] = {}
    await c.param.set_param_float("MPC_LAND_SPEED", 3.0)
    out["set_takeoff_altitude"] = await attempt(c.action.set_takeoff_altitude(20.0))
    out["MIS_TAKEOFF_ALT"] = await c.param.get_param_float("MIS_TAKEOFF_ALT")
    await c.action.arm()
    c.peak = -math.inf
    await c.action.takeoff()
    await c.until(lambda: c.mode == FlightMode.TAKEOFF, 5.0, "TAKEOFF")
    await c.until(lambda: c.mode == FlightMode.HOLD, 30.0, "HOLD after takeoff")
    await c.settle(out["MIS_TAKEOFF_ALT"], 10.0)
    out["takeoff"] = {"peak": c.peak, "final": c.height}

    async def go_to(height: float) -> None:
        await c.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -height, 0.0))

    await c.stretch(lambda: go_to(3.0), lambda: c.settle(3.0, 15.0))
    c.peak = -math.inf
    await c.stretch(lambda: go_to(12.0), lambda: asyncio.sleep(7.0))
    out["position"] = {"peak": c.peak, "final": c.height}
    await c.stretch(lambda: go_to(3.0), lambda: c.settle(3.0, 15.0))
    c.peak = -math.inf
    climb = VelocityNedYaw(0.0, 0.0, -3.0, 0.0)
    await c.stretch(lambda: c.offboard.set_velocity_ned(climb), lambda: asyncio.sleep(7.0))
    out["velocity"] = {"peak": c.peak, "final": c.height, "final_vz": c.vz}

    out["mission_upload"] = await attempt(c.mission.upload_mission([waypoint(0, 5.0), waypoint(1, 30.0)]))
    out["mission_heights"] = await downloaded_heights(c)
    out["land"] = await attempt(c.action.land())
    await c.until(lambda: c.height < 0.3, 20.0, "landed")
    return out


async def fly_deny(c: Client) -> dict[str, Any]:
    out: dict[str, Any] = {}
    out["set_takeoff_altitude"] = await attempt(c.action.set_takeoff_altitude(20.0))
    out["MIS_TAKEOFF_ALT"] = await c.param.get_param_float("MIS_TAKEOFF_ALT")
    position = await c.telemetry.position()
    out["goto"] = await attempt(c.action.goto_location(HOME[0], HOME[1], position.absolute_altitude_m + 30.0, 0.0))
    out["mission_low"] = await attempt(c.mission.upload_mission([waypoint(0, 5.0)]))
    out["mission_high"] = await attempt(c.mission.upload_mission([waypoint(0, 5.0), waypoint(1, 30.0)]))
    out["mission_heights"] = await downloaded_heights(c)
    return out


async def run(url: str, scenario: str) -> dict[str, Any]:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(url)
    system = await m.first_autopilot(timeout_s=20)
    if system is None:
        raise RuntimeError("no autopilot seen")
    c = Client(system)
    tasks = await c.watch()
    await c.until(lambda: math.isfinite(c.height) and c.mode is not None, 20.0, "telemetry")
    await asyncio.sleep(1.0)              # the gateway has read the vehicle's takeoff height by now
    try:
        out = await (fly_clamp(c) if scenario == "clamp" else fly_deny(c))
    finally:
        for t in tasks:
            t.cancel()
    out["statustexts"] = c.texts
    return out


if __name__ == "__main__":
    result = asyncio.run(asyncio.wait_for(run(sys.argv[1], sys.argv[2]), timeout=150.0))
    print(json.dumps(result), flush=True)
    sys.exit(0)
