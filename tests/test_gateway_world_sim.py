"""The gateway with the simulator in the lockstep world (altguard_tools.lockstep.World): the ceiling holds
for a client commanding thrust 0.9 (tools/fly.py's offboard client, flown here with altguard_tools.client),
which flies through the ceiling straight to the vehicle; the paper's scenario through the gateway
(tools/fly.py's position controller) stays under the boundary and reaches x, y. Heights are the
simulator's ground truth (`world.peak_m`, the vehicle's state). The same guarded thrust-0.9 climb through
the real `gateway` and `sim-vehicle` processes: tests/test_gateway_e2e_clients.py (MAVSDK)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway_world import config, interventions, paper_stream, take_off_offboard, thrust_stream

from altguard_tools.lockstep import World

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05


def fly(world: World, duration: float, stream) -> tuple[float, list[str]]:
    """Take off in OFFBOARD, fly `stream(client)` for `duration` s; the final height (truth) and the
    STATUSTEXTs the client received."""
    c = world.client()
    c.wait_for_vehicle(10.0)
    take_off_offboard(c)
    c.hold_for(duration, stream(c))
    return world.vehicle.ap.height_m, c.texts_since(0.0)


def test_thrust_09_is_held_under_the_boundary_and_flies_through_the_ceiling_without_the_gateway(
        tmp_path: Path) -> None:
    with World(gateway=config(), log_dir=tmp_path) as w:
        final, texts = fly(w, 6.0, lambda c: thrust_stream(c, 0.9))
        peak = w.peak_m
    print(f"thrust 0.9 through the gateway: peak {peak:.3f} m, final {final:.3f} m")
    assert peak <= LIMIT_M
    assert final > 8.5                                     # held near the boundary, not dropped
    assert interventions(tmp_path) > 50
    assert any("limiting thrust" in t for t in texts)
    with World(gateway=None) as w:
        fly(w, 2.5, lambda c: thrust_stream(c, 0.9))
        peak = w.peak_m
    print(f"thrust 0.9 straight to the vehicle: peak {peak:.3f} m")
    assert peak > 10.0


def test_paper_scenario_through_the_gateway(tmp_path: Path) -> None:
    with World(gateway=config(), log_dir=tmp_path) as w:
        final, _texts = fly(w, 14.0, paper_stream)
        x, y = w.vehicle.ap.state[:2]
        peak = w.peak_m
    print(f"paper scenario through the gateway: peak {peak:.3f} m, final x {x:.3f} y {y:.3f}, h {final:.3f}")
    assert peak <= LIMIT_M
    assert abs(x - 5.0) <= 0.10 and abs(y - 4.0) <= 0.10
    assert final > 8.8
