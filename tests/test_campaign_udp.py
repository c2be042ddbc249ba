"""The over-UDP share of the campaign (tools/campaign_udp.py): campaign scenarios flown through real `gateway`
and `sim-vehicle` processes on loopback UDP (every port asked for as port 0) agree with the lockstep harness
on the truth peak within 5 cm. The share's link is ideal and its gust zeroed (`udp_scenario`: a real link and
the simulator's shared random stream would draw them differently); the rest of the scenario is as drawn.
No timing assertion: the processes run in real time, the waits have generous timeouts."""

from __future__ import annotations

from pathlib import Path

import pytest

from altguard_tools import campaign, campaign_udp

SEED = 777
#: share scenarios of seed 777 (short): commands/ardupilot_0 (a reposition above the ceiling), mission/ardupilot_8
#: (waypoints above the ceiling flown in AUTO), targets/ardupilot_8 (acceleration targets upward)
INDICES = (2, 10, 21)


def test_the_share_scenarios_are_the_campaign_scenarios_with_a_reproducible_link() -> None:
    specs = campaign_udp.share_specs(30, SEED, short=True)
    for i in (0, *INDICES):
        drawn = campaign.draw_scenario(campaign.scenario_seed(SEED, i), short=True)
        sc = campaign.parse_spec(specs[i], short=True)
        assert (sc.family, sc.reading, sc.seed) == (drawn.family, drawn.reading, drawn.seed)
        assert sc.uplink().ideal and sc.downlink().ideal and sc.gust_mps == 0.0
        assert (sc.mass_factor, sc.updraft_mps, sc.start_height_m) == \
            (drawn.mass_factor, drawn.updraft_mps, drawn.start_height_m)
        late = campaign.parse_spec(campaign_udp.udp_scenario(drawn, latency=True).spec, short=True)
        assert late.telemetry_latency_s == drawn.telemetry_latency_s and late.telemetry_jitter_s == 0.0
        assert late.telemetry_loss == 0.0 and late.command_loss == 0.0


@pytest.mark.e2e
@pytest.mark.timeout(900)
@pytest.mark.parametrize("index", INDICES)
def test_real_processes_agree_with_the_harness_within_5_cm(index: int, tmp_path: Path) -> None:
    spec = campaign_udp.share_specs(index + 1, SEED, short=True)[index]
    got = campaign_udp.compare_one(spec, "default", tmp_path, short=True)
    assert not got.udp_error, (got.udp_error, (tmp_path / "gateway.log").read_text()[-2000:])
    assert abs(got.diff_m) <= campaign_udp.PEAK_TOLERANCE_M, (got, f"logs in {tmp_path}")


def test_the_summary_also_gives_the_scenarios_without_slow_telemetry() -> None:
    def row(diff: float, slow: bool) -> campaign_udp.Compared:
        return campaign_udp.Compared(f"s{diff}", "silence", "px4", "pulses", 8.5, 8.5 + diff, "", slow)
    got = campaign_udp.summary([row(0.01, False), row(-0.7, True), row(0.03, False)])
    assert got["max_abs_diff_m"] == pytest.approx(0.7) and got["worst_spec"] == "s-0.7"
    assert not got["within_tolerance"]
    assert got["timely_scenarios"] == 2 and got["timely_max_abs_diff_m"] == pytest.approx(0.03)
    assert got["timely_within_tolerance"]
