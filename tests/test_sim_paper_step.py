"""The paper's step scenario offline (no MAVLink, no safety filter): the full-state LQR from rest at the
origin to x = 5 m, y = 4 m, height 12 m (z_ref = -12), 20 s at 1 ms steps."""

from __future__ import annotations

import numpy as np
import pytest

from sim_vehicle.lqr import PositionLQR
from sim_vehicle.model import BicopterModel, load_sim_config

REF = (5.0, 4.0, -12.0)


@pytest.mark.slow
def test_paper_step_reaches_the_target_within_2_cm_by_20_s(record_property) -> None:
    params = load_sim_config().params
    controller = PositionLQR(params)
    model = BicopterModel(params)            # at rest on the ground at home
    assert model.on_ground
    peak = np.array([-np.inf, -np.inf, -np.inf])
    for _ in range(20000):
        model.step_floats(*controller.control_floats(model.state_tuple, REF))
        x, y, z = model.state_tuple[0:3]
        peak = np.maximum(peak, (x, y, -z))
    assert abs(model.time_s - 20.0) < 1e-9
    x, y, z = model.state_tuple[0:3]
    errors = (x - REF[0], y - REF[1], -z - 12.0)
    overshoot = np.maximum(peak - (REF[0], REF[1], 12.0), 0.0)   # beyond the target, 0 if never passed
    print(f"paper step at t = 20 s: errors x {errors[0] * 100:+.2f} cm, y {errors[1] * 100:+.2f} cm, "
          f"height {errors[2] * 100:+.2f} cm; overshoot x {overshoot[0] * 100:.2f} cm, "
          f"y {overshoot[1] * 100:.2f} cm, height {overshoot[2] * 100:.2f} cm")
    record_property("overshoot_height_m", float(overshoot[2]))
    record_property("overshoot_x_m", float(overshoot[0]))
    assert max(abs(e) for e in errors) < 0.02
    assert overshoot[2] < 0.5                # a slight overshoot, as in the paper's Fig. 3
