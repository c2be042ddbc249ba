"""The gateway as a MAVLink component (191) in the lockstep world (altguard_tools.lockstep.World): a GCS
reads its parameters, sets the ceiling to 8 m (applied live: the next climb at thrust 0.9 stays under the
new 7 m boundary, by the simulator's ground truth) and is refused an alpha that breaks beta^2 >= 4 alpha,
with the reason; the set is persisted to the parameter file, and a gateway started from it (as `gateway`
starts: `gateway.params.load_overrides`) has the 8 m ceiling. The same with MAVProxy and a real restart of
the `gateway` process: tests/test_gateway_e2e_params.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway_world import config, take_off_offboard, thrust_stream

from altguard_tools.client import mavlink
from altguard_tools.lockstep import World
from gateway.params import PARAMS, load_overrides

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

NEW_CEILING_M = 8.0
LIMIT_M = NEW_CEILING_M - 1.0 + 0.05
GATEWAY = (1, 191)
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def test_the_gateways_parameters_are_set_live_and_persist(tmp_path: Path) -> None:
    param_file = tmp_path / "params.yaml"
    gateway = config("gateway:\n  hover_thrust: auto\n")
    with World(gateway=gateway, param_file=param_file) as w:
        w.run_until(lambda: "hover 0.400 MPC_THR_HOVER" in w.status_line(), 30.0,
                    "the gateway to read MPC_THR_HOVER from the simulator")
        c = w.client()
        c.wait_for_vehicle(10.0)
        t0 = c.now()
        c.mav.param_request_list_send(*GATEWAY)
        c.wait(lambda: len({m.param_id for m in c.messages_since(t0, "PARAM_VALUE")
                            if m.get_srcComponent() == GATEWAY[1]}) == len(PARAMS), 8.0,
               f"the gateway's {len(PARAMS)} parameters")
        assert c.set_param("AG_CEIL_H", NEW_CEILING_M, REAL32, target=GATEWAY).param_value == NEW_CEILING_M
        t1 = c.now()
        assert c.set_param("AG_ALPHA", 40.0, REAL32, target=GATEWAY).param_value == 30.0     # refused
        c.wait(lambda: "beta^2 = 121 < 4 alpha = 160" in "".join(c.texts_since(t1)), 5.0, "the alpha refusal")
        assert any("AG_ALPHA 40 rejected" in t for t in c.texts_since(t1))
        assert c.param("AG_ALPHA", target=GATEWAY).param_value == 30.0

        take_off_offboard(c)
        c.hold_for(5.0, thrust_stream(c, 0.9))
        peak = w.peak_m
    print(f"after AG_CEIL_H {NEW_CEILING_M:g}: thrust 0.9 peak {peak:.3f} m (boundary {NEW_CEILING_M - 1:g} m)")
    assert 6.0 < peak <= LIMIT_M
    assert "ceiling_height_m: 8.0" in param_file.read_text()

    restarted = load_overrides(param_file, gateway)
    assert restarted.safety.ceiling_height_m == NEW_CEILING_M
    with World(gateway=restarted, param_file=param_file) as w:
        c = w.client()
        c.wait_for_vehicle(10.0)
        assert c.param("AG_CEIL_H", target=GATEWAY).param_value == NEW_CEILING_M
