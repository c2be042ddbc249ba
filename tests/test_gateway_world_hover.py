"""The online hover-thrust estimate in the lockstep world (altguard_tools.lockstep.World, PX4 reading).

The default profile trusts a converged estimate to 5 % (`SafetyConfig.adapted`), so the estimator must pair
the vehicle's motion only with a thrust the vehicle really flies. With two clients, one holding the vehicle
at 5 m by position targets and one streaming thrust 0.55 (above the simulated vehicle's hover thrust 0.40),
the vehicle's own position control sets its thrust whenever the position target is the setpoint held last:
pairing its motion with the other client's 0.55 gave estimates up to 35 % high (the unsafe direction: the
filter then believes thrust weaker than it is). The estimate takes no sample while another kind of setpoint
is held; straight after, with the thrust client alone, it converges near the truth.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway_world import attitude, config, take_off_offboard

from altguard_tools.lockstep import World

pytestmark = pytest.mark.world

TRUE_HOVER = 0.40          # the packaged bicopter (sim_vehicle/data/bicopter.yaml: MPC_THR_HOVER 0.4)


def test_no_hover_sample_while_another_clients_position_target_is_held(tmp_path: Path) -> None:
    with World(gateway=config(), n_gcs=2, log_dir=tmp_path) as w:
        assert w.app is not None
        estimator = w.app.hover.estimator
        a = w.client(gcs=0)
        a.wait_for_vehicle(10.0)
        take_off_offboard(a)
        hold = a.stream(lambda: a.position_target(0.0, 0.0, -5.0))
        a.wait(lambda: abs(a.height() - 5.0) < 0.2 and abs(a.vz()) < 0.1, 30.0, "the vehicle at 5 m", hold)
        b = w.client(gcs=1)
        push = b.stream(lambda: attitude(b, 0.0, 0.0, 0.0, 0.55))
        before = estimator.windows
        a.hold_for(8.0, lambda: (hold(), push()))
        mixed = estimator.windows - before
        alone_from = estimator.windows
        level = b.stream(lambda: attitude(b, 0.0, 0.0, 0.0, TRUE_HOVER))   # the thrust client alone, at hover
        b.hold_for(6.0, level)
        alone = estimator.windows - alone_from
        estimate = estimator.estimate
    print(f"windows accepted: {mixed} with both clients, {alone} with the thrust client alone; "
          f"estimate {estimate}")
    assert mixed == 0
    assert alone >= 1 and estimate is not None
    assert abs(estimate - TRUE_HOVER) <= 0.05 * TRUE_HOVER
