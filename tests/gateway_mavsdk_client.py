"""A MAVSDK 4.x client for the gateway e2e tests (run as a subprocess: the native library stays out of
pytest's process). Connects, arms, starts offboard attitude control at `thrust` (level), holds it for
`seconds`, prints one JSON line with the highest height MAVSDK saw and the STATUSTEXTs it received.

    python tests/gateway_mavsdk_client.py URL THRUST SECONDS
"""

from __future__ import annotations

import asyncio
import json
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def run(url: str, thrust: float, seconds: float) -> dict:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(url)
    system = await m.first_autopilot(timeout_s=20)
    if system is None:
        raise RuntimeError("no autopilot seen")
    action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
    peak = [0.0]
    texts: list[str] = []

    async def watch_position() -> None:
        async for pv in telemetry.subscribe_position_velocity_ned():
            peak[0] = max(peak[0], -pv.position.down_m)

    async def watch_text() -> None:
        async for st in telemetry.subscribe_status_text():
            texts.append(st.text)

    tasks = [asyncio.ensure_future(watch_position()), asyncio.ensure_future(watch_text())]
    await action.arm()
    await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, thrust))
    await offboard.start()
    await asyncio.sleep(seconds)
    await offboard.stop()
    for t in tasks:
        t.cancel()
    return {"peak_height": peak[0], "statustexts": texts}


if __name__ == "__main__":
    result = asyncio.run(run(sys.argv[1], float(sys.argv[2]), float(sys.argv[3])))
    print(json.dumps(result), flush=True)
    sys.exit(0)
