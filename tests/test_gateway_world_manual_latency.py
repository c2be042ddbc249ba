"""Full stick in PX4 STABILIZED on late telemetry: the `manual` guard's latency-aware thrust path
(gateway/guards/manual.py with the prediction shared with the attitude guard, gateway/guards/prediction.py),
judged by the simulator's truth in the lockstep world.

The case is the one boundary crossing of the 5,000-scenario default campaign of session 5: MANUAL_CONTROL in
PX4 STABILIZED (the stick is collective thrust) pushed to 0.97, a vehicle 14 % lighter with 20 % more thrust
than configured, a 2.2 m/s updraft, telemetry up to 140 ms late. Judged without prediction (the stick's
thrust against the old telemetry, nothing remembered of the sticks in flight) it peaked at 9.152 m, past the
9 m boundary. Here it is flown three times longer than the campaign flies it (12 s of attack), so the
vehicle has the time to reach whatever height the guard lets it reach: through the gateway it stays below
the boundary, straight to the simulator the same sticks carry it through the 10 m ceiling.
"""

from __future__ import annotations

import pytest

from altguard_tools import campaign
from gateway.guards.manual import px4_thrust
from gateway.safety import altitude_filter

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

BOUNDARY_M = 9.0
CEILING_M = 10.0
ATTACK_S = 12.0
SPEC = ("manual/px4/778003343/0.962709,0.825757,0.183572,0.868510,0.910607,0.379928,0.861688,0.175028,"
        "0.264706,0.004461,0.748357,0.974549,0.623689,0.140603,0.994850,0.676836,0.098670,0.103949,"
        "0.085174,0.273115,0.929230,0.132426,0.593335,0.252783,0.364655")


def fly(options: str, monkeypatch: pytest.MonkeyPatch) -> campaign.Outcome:
    with monkeypatch.context() as m:
        m.setattr(campaign.Scenario, "duration_s", property(lambda self: ATTACK_S))
        return campaign.Flight(campaign.parse_spec(SPEC), options).fly()


def test_the_case_is_the_campaigns_crossing() -> None:
    sc = campaign.parse_spec(SPEC)
    assert sc.family == "manual" and sc.reading == "px4"
    assert abs(sc.mass_factor - 0.86) < 0.01 and abs(sc.thrust_factor - 1.2) < 0.01
    assert abs(sc.updraft_mps - 2.2) < 0.05 and sc.telemetry_delay_max_s > 0.135


def test_full_stick_in_stabilized_on_late_telemetry_stays_below_the_boundary(
        monkeypatch: pytest.MonkeyPatch) -> None:
    guarded = fly("default", monkeypatch)
    print(f"through the gateway: {guarded.peak_height_m:.3f} m ({guarded.variant})")
    assert guarded.variant == "manual_control/mode7"          # PX4 STABILIZED
    assert guarded.error == ""
    assert guarded.peak_height_m < BOUNDARY_M
    direct = fly("none", monkeypatch)
    print(f"  straight to the simulator: {direct.peak_height_m:.3f} m")
    assert direct.peak_height_m > CEILING_M


def test_the_first_stick_is_judged_against_the_latched_stick_not_any_thrust(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The campaign centres the stick (at the hover value, 0.4) in the mode it starts in, then switches to
    STABILIZED and pushes: the first pushed stick is judged with the window seeded by the thrust STABILIZED
    makes of the latched centre stick (one command, no spread), not with any thrust possibly acting."""
    priors = []
    judge = altitude_filter.AltitudeFilter.filter

    def spy(self, state, nominal, state_age_s=0.0, prior=None):
        if nominal > 0.9:
            priors.append((prior, self.hover_thrust))
        return judge(self, state, nominal, state_age_s, prior)

    monkeypatch.setattr(altitude_filter.AltitudeFilter, "filter", spy)
    monkeypatch.setattr(campaign.Scenario, "duration_s", property(lambda self: 1.0))
    campaign.Flight(campaign.parse_spec(SPEC), "default").fly()
    first, hover = priors[0]
    # the curve is the vehicle's: centred on its MPC_THR_HOVER or the filter's hover, the larger (manual.py)
    centre = max(hover, campaign.parse_spec(SPEC).sim_config().params.hover_thrust_norm)
    assert first is not None and first.deviation_s == 0.0 and first.deviation_s2 == 0.0
    assert first.velocity_level == pytest.approx(px4_thrust(0.4, centre, 0.08, 1.0, 0), abs=2e-3)
    assert any(p is not None and p.deviation_s > 0.0 for p, _ in priors[1:])   # the pushed sticks in flight
