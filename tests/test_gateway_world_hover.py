"""The online hover-thrust estimate in the lockstep world (altguard_tools.lockstep.World, PX4 reading).

The default profile trusts a converged estimate to 5 % (`SafetyConfig.adapted`), so the estimator must pair
the vehicle's motion only with a thrust the vehicle really flies. With two clients, one holding the vehicle
at 5 m by position targets and one streaming thrust 0.55 (above the simulated vehicle's hover thrust 0.40),
the vehicle's own position control sets its thrust whenever the position target is the setpoint held last:
pairing its motion with the other client's 0.55 gave estimates up to 35 % high (the unsafe direction: the
filter then believes thrust weaker than it is). The estimate takes no sample while another kind of setpoint
is held; straight after, with the thrust client alone, it converges near the truth. That holds for the
thrust sent (a vehicle that reports no thrust of its own); with the vehicle's reported thrust
(ATTITUDE_TARGET, gateway.observer) the estimator pairs what acts, whoever set it, and stays near the truth
throughout.

Further: the estimate converges from the vehicle's reported thrust with no client thrust at all (a take-off
and a hold), on both autopilots, and a reported thrust that is not finite is ignored and counted.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from gateway_world import attitude, config, take_off_offboard

from altguard_tools.client import mavlink
from altguard_tools.lockstep import World
from sim_vehicle.model import load_sim_config

pytestmark = pytest.mark.world

TRUE_HOVER = 0.40          # the packaged bicopter (sim_vehicle/data/bicopter.yaml: MPC_THR_HOVER 0.4)


NO_REPORTS = "gateway:\n  message_rates_hz: {LOCAL_POSITION_NED: 50, ATTITUDE: 50, HEARTBEAT: 1}\n"
HOME_AMSL_M = 488.0        # the packaged home (sim_vehicle/data/bicopter.yaml)


def silent_sim():
    """The packaged simulator without ATTITUDE_TARGET (a vehicle that reports no thrust of its own)."""
    base = load_sim_config(None)
    return dataclasses.replace(base, telemetry_rates_hz={**base.telemetry_rates_hz, "ATTITUDE_TARGET": 0.0})


def lighter_sim(mass_factor: float = 0.85):
    """The packaged simulator, its vehicle `mass_factor` times the mass (its true hover lower than 0.40)."""
    base = load_sim_config(None)
    return dataclasses.replace(base, params=base.params.replace(mass_kg=base.params.mass_kg * mass_factor))


@pytest.mark.parametrize("reported", [False, True], ids=["sent", "reported"])
def test_no_hover_sample_while_another_clients_position_target_is_held(tmp_path: Path, reported: bool) -> None:
    with World(gateway=config("" if reported else NO_REPORTS), sim=None if reported else silent_sim(), n_gcs=2,
               log_dir=tmp_path) as w:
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
        mixed_estimate = estimator.estimate
        alone_from = estimator.windows
        level = b.stream(lambda: attitude(b, 0.0, 0.0, 0.0, TRUE_HOVER))   # the thrust client alone, at hover
        b.hold_for(6.0, level)
        alone = estimator.windows - alone_from
        estimate = estimator.estimate
    print(f"windows accepted: {mixed} with both clients, {alone} with the thrust client alone; "
          f"estimate {estimate}")
    if reported:                             # what acts is paired, whoever set it: any window is right
        assert mixed == 0 or abs(mixed_estimate - TRUE_HOVER) <= 0.05 * TRUE_HOVER
    else:
        assert mixed == 0
    assert alone >= 1 and estimate is not None
    assert abs(estimate - TRUE_HOVER) <= 0.05 * TRUE_HOVER


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_estimate_converges_from_the_reported_thrust_in_a_hold(autopilot: str) -> None:
    """No client thrust at all: a take-off and the vehicle's own hold. The estimate converges to the true
    hover of a vehicle 15 % lighter than its configured 0.40 (PX4 HOLD after its take-off; ArduCopter
    GUIDED), and the filter adapts (the default profile's adapted gains)."""
    sim = lighter_sim()
    true_hover = sim.params.hover_thrust_norm
    ardupilot = autopilot == "ardupilot"
    with World(gateway=config(), sim=sim, autopilot=autopilot,
               params=("SYSID_MYGCS=245",) if ardupilot else ()) as w:
        assert w.app is not None
        estimator = w.app.hover.estimator
        c = w.client()
        c.wait_for_vehicle(10.0)
        if ardupilot:
            assert c.set_mode(4) == mavlink.MAV_RESULT_ACCEPTED                   # GUIDED
            assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
            assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0).result == mavlink.MAV_RESULT_ACCEPTED
        else:
            assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
            assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, HOME_AMSL_M + 5.0) \
                == mavlink.MAV_RESULT_ACCEPTED
        c.wait(lambda: c.height() > 4.8, 30.0, "5 m")
        c.wait(lambda: estimator.converged, 10.0, "the hover estimate")
        estimate = estimator.estimate
        adapted = w.app.filter.config == w.app.config.safety.adapted()
        hover = w.app.filter.hover_thrust
    assert estimate is not None and abs(estimate - true_hover) <= 0.03 * true_hover
    assert adapted and hover == estimate


def test_reported_thrust_not_finite_is_ignored_and_counted() -> None:
    """A vehicle (a fake one, speaking for the simulator) that reports NaN thrust: the reports are counted
    as refused and the estimate learns nothing from them; finite reports beside them are taken."""
    with World(gateway=config(), fake_vehicle=True) as w:
        assert w.app is not None
        observer = w.app.observer
        estimator = w.app.hover.estimator
        v = w.endpoint(w.vehicle_address(), 1, 1)
        v.heartbeat(autopilot=True)
        w.run_for(0.2)
        for k in range(21):
            v.send(v.mav.attitude_target_encode(1000 + 50 * k, 0, [1, 0, 0, 0], 0, 0, 0,
                                                math.nan if k % 2 else 0.4))
            w.run_for(0.05)
        refused = observer.reports_refused
        last = observer._report_last
        status = w.app.status_line()
    assert refused == 10 and "10 thrust reports refused" in status
    assert last is not None and last[1] == pytest.approx(0.4)
    assert estimator.estimate is None


@pytest.mark.parametrize("stale", [False, True], ids=["advancing", "stale"])
def test_a_reported_thrust_whose_stamp_stops_is_not_paired(stale: bool) -> None:
    """PX4 flying body rates (ACRO, OFFBOARD rates) publishes no attitude setpoint: ATTITUDE_TARGET re-sends
    the last one with its old stamp and thrust, which says nothing of the thrust flown. A fake PX4 hovering
    at 5 m that reports thrust 0.4 with a stamp that stops: no report is paired (the estimator falls back
    to the thrust sent, none here); with an advancing stamp the same reports converge the estimate to 0.4."""
    with World(gateway=config(), fake_vehicle=True) as w:
        assert w.app is not None
        observer, estimator = w.app.observer, w.app.hover.estimator
        v = w.endpoint(w.vehicle_address(), 1, 1)
        for k in range(200):                               # 4 s at 50 Hz
            ms = 1000 + 20 * k
            if k % 50 == 0:
                v.heartbeat(autopilot=True, custom_mode=5 << 16 if stale else 4 << 16 | 3 << 24)
            v.send(v.mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))
            v.send(v.mav.local_position_ned_encode(ms, 0.0, 0.0, -5.0, 0.0, 0.0, 0.0))
            v.send(v.mav.attitude_encode(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            if k % 2 == 0:
                v.send(v.mav.attitude_target_encode(1000 if stale else ms, 0, [1, 0, 0, 0], 0, 0, 0, 0.4))
            w.run_for(0.02)
        source, estimate = observer._hover_source, estimator.estimate
    if stale:
        assert source != "reported" and estimate is None
    else:
        assert source == "reported" and estimate == pytest.approx(0.4, rel=1e-3)
