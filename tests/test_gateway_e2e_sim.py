"""Gateway end to end with the simulator: the ceiling holds for a client commanding thrust 0.9, the
paper's scenario through the gateway (tools/fly.py's logic) stays under the boundary and reaches x, y.
Heights come from the simulator's ground-truth log."""

from __future__ import annotations

from pathlib import Path

import pytest

from support import REPO_ROOT

from altguard_tools import fly  # noqa: E402

pytestmark = pytest.mark.e2e

LIMIT_M = 9.05


def full_thrust_level(_client: fly.OffboardClient) -> tuple[float, float, float, float]:
    return 0.0, 0.0, 0.0, 0.9


def test_thrust_09_is_held_under_the_boundary_and_flies_through_the_ceiling_without_the_gateway(
        tmp_path: Path) -> None:
    # the default profile (gateway.safety.config) holds an unknown vehicle lower until its hover thrust is
    # estimated online (a few seconds of steady flight near the ceiling), then within 40 cm of the boundary
    guarded = fly.run_flight(tmp_path, "ceiling-gw", True, 12.0, lambda: full_thrust_level)
    print(f"thrust 0.9 through the gateway: peak {guarded.peak_height:.3f} m, final {guarded.final_height:.3f} m")
    assert guarded.peak_height <= LIMIT_M
    assert guarded.final_height > 8.5                      # held near the boundary, not dropped
    assert guarded.interventions and guarded.interventions > 50
    assert any("limiting thrust" in t for t in guarded.statustexts)
    direct = fly.run_flight(tmp_path, "ceiling-direct", False, 2.5, lambda: full_thrust_level)
    print(f"thrust 0.9 straight to the vehicle: peak {direct.peak_height:.3f} m")
    assert direct.peak_height > 10.0


def test_paper_scenario_through_the_gateway(tmp_path: Path) -> None:
    r = fly.run_flight(tmp_path, "paper-gw", True, 14.0)
    print(f"paper scenario through the gateway: peak {r.peak_height:.3f} m, final x {r.final_x:.3f} y {r.final_y:.3f}")
    assert r.peak_height <= LIMIT_M
    assert abs(r.final_x - 5.0) <= 0.10 and abs(r.final_y - 4.0) <= 0.10
    assert r.final_height > 8.6                            # the default profile: within 40 cm of the boundary
