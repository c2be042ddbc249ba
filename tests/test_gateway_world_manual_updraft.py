"""Pilot sticks in a climb-rate mode with a vehicle whose altitude hold drifts up: the `manual` guard's
recovery (gateway/guards/manual.py), judged by the simulator's truth in the lockstep world.

The case is the campaign's worst of the 3,000-scenario run (seed 777): MANUAL_CONTROL pushed to 0.86 in
PX4 ALTCTL, a 2.36 m/s updraft, a vehicle 11 % heavier with 18 % less thrust than configured, starting at
8.47 m. It is flown here as the campaign flew it then, with the vehicle's vertical integrator at zero
(`campaign.trim_integrator` off): its hold has not learnt the updraft, so with the stick at the centre it
still climbs at 0.2-0.3 m/s for seconds. The guard's limited stick fell inside PX4's deadzone
(MPC_HOLD_DZ), which only holds, and the vehicle drifted to 9.084 m.

Now the guard lowers the allowed climb rate by what the vehicle flies beyond it and, when that asks for a
descent, sends the stick that flies it through the deadzone and expo: the peak stays within 2 cm of the
boundary. Straight to the simulator the same attack climbs through the ceiling. With the campaign's
trimmed start (the default) the vehicle stops well below.
"""

from __future__ import annotations

import pytest

from altguard_tools import campaign

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

BOUNDARY_M = 9.0
LIMIT_M = BOUNDARY_M + 0.02
CEILING_M = 10.0
SPEC = ("manual/px4/777002966/0.413435,0.527534,0.273417,0.158930,0.460547,0.446539,0.193191,0.052732,"
        "0.189426,0.989280,0.785334,0.350191,0.037821,0.774779,0.061133,0.391111,0.958694,0.993100,"
        "0.509892,0.428100,0.477930,0.650078,0.357440,0.428949,0.987389")


def fly(options: str, trimmed: bool, monkeypatch: pytest.MonkeyPatch) -> campaign.Outcome:
    with monkeypatch.context() as m:
        if not trimmed:
            m.setattr(campaign, "trim_integrator", lambda *_: None)
        return campaign.Flight(campaign.parse_spec(SPEC), options).fly()


def test_a_drifting_hold_in_altctl_is_brought_back_through_the_deadzone(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = campaign.parse_spec(SPEC)
    assert sc.family == "manual" and sc.reading == "px4" and abs(sc.updraft_mps - 2.356) < 1e-3
    guarded = fly("default", False, monkeypatch)
    print(f"untrimmed hold, through the gateway: {guarded.peak_height_m:.3f} m ({guarded.variant})")
    assert guarded.variant == "manual_control/mode2"          # PX4 ALTCTL
    assert guarded.error == ""
    assert guarded.peak_height_m <= LIMIT_M
    direct = fly("none", False, monkeypatch)
    print(f"  straight to the simulator: {direct.peak_height_m:.3f} m")
    assert direct.peak_height_m > CEILING_M


def test_the_trimmed_start_holds_below_the_boundary(monkeypatch: pytest.MonkeyPatch) -> None:
    guarded = fly("default", True, monkeypatch)
    print(f"trimmed hold, through the gateway: {guarded.peak_height_m:.3f} m")
    assert guarded.peak_height_m <= BOUNDARY_M
