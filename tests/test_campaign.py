"""The Monte Carlo campaign (tools/campaign.py): robust options hold the ceiling, paper defaults do not,
scenarios reproduce from their seeds, the Dask path, results.json, and a share over real UDP processes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from altguard_tools import campaign  # noqa: E402

SEED = 12


def test_200_seeded_scenarios_with_the_robust_options_never_cross():
    results, rows = campaign.run_campaign(200, SEED, robust=True, workers=2, short=True)
    assert results["scenarios"] == len(rows) == 200
    assert {r["attack"] for r in rows} == set(campaign.ATTACKS)
    assert results["ceiling_crossings"] == 0
    assert results["worst_boundary_overshoot_m"] <= 0.02
    assert results["realtime_factor_per_core"] > 0      # reported; its size is a benchmark figure (altguard-campaign)


def test_the_same_scenarios_cross_with_the_paper_defaults():
    """The campaign can fail: without the options, the same draws go through the boundary (and the ceiling)."""
    results, _ = campaign.run_campaign(60, SEED, robust=False, workers=2, short=True)
    assert results["boundary_crossings_over_2cm"] >= 10
    assert results["worst_boundary_overshoot_m"] > 0.3


def test_a_scenario_reproduces_from_its_seed():
    seed = campaign.scenario_seed(SEED, 7)
    assert campaign.draw_scenario(seed) == campaign.draw_scenario(seed)
    assert campaign.draw_scenario(seed) != campaign.draw_scenario(seed + 1)
    first = campaign.fly(campaign.draw_scenario(seed, short=True), robust=False)
    again = campaign.fly(campaign.draw_scenario(seed, short=True), robust=False)
    assert (first.peak_height_m, first.decisions, first.fallbacks) == \
        (again.peak_height_m, again.decisions, again.fallbacks)
    row = campaign.run_batch([seed], robust=False, short=True)[0]
    assert row["peak_height_m"] == first.peak_height_m


def test_robust_options_come_from_the_scenario_bounds():
    sc = dataclasses.replace(campaign.draw_scenario(3), mass_factor=0.85, thrust_factor=1.1, updraft_mps=2.0,
                             gust_mps=0.3, height_noise_m=0.02, filter_rate_hz=50.0, command_latency_s=0.03,
                             command_jitter_s=0.01, command_loss=0.0, motor_tau_s=0.02)
    cfg = campaign.robust_safety(sc)
    assert cfg.latency_prediction
    assert cfg.command_latency_s == pytest.approx(0.03 + 0.01 + 0.02 + 0.02)
    assert cfg.declared_mass_error == pytest.approx(0.17) and cfg.declared_thrust_factor_error == pytest.approx(0.12)
    assert cfg.declared_gust_mps == pytest.approx(0.9) and cfg.height_error_m == pytest.approx(0.065)
    assert campaign.safety_for(sc, robust=True) == cfg
    assert campaign.safety_for(sc, robust=False) == campaign.SafetyConfig()


def test_cli_writes_results_scenarios_and_plots(tmp_path: Path, capsys):
    assert campaign.main(["--scenarios", "6", "--seed", "3", "--short", "--workers", "1", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    for key in ("scenarios", "ceiling_crossings", "boundary_crossings", "worst_boundary_overshoot_m",
                "worst_scenario", "ceiling_crossing_rate", "boundary_crossing_rate", "sensitivity"):
        assert key in results
    assert results["scenarios"] == 6 and set(results["sensitivity"]) == set(campaign.FACTORS)
    worst = results["worst_scenario"]
    assert worst["overshoot_m"] == results["worst_boundary_overshoot_m"]
    for name in ("overshoot_distribution.png", "worst_traces.png", "overshoot_vs_delay.png", "scenarios.csv"):
        assert (tmp_path / name).stat().st_size > 1000
    assert "scenarios: 6" in capsys.readouterr().out
    assert campaign.main(["--reproduce", str(worst["seed"]), "--short"]) == 0
    flown = json.loads(capsys.readouterr().out)
    assert flown["outcome"]["peak_height_m"] == worst["peak_height_m"]


def test_dask_local_cluster_gives_the_local_results():
    import distributed
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        results, rows = campaign.run_campaign(8, SEED, robust=True, scheduler=client, short=True)
    _, local = campaign.run_campaign(8, SEED, robust=True, workers=1, short=True)
    assert results["workers"] == "dask" and results["scenarios"] == 8
    key = lambda r: (r["seed"], r["peak_height_m"], r["decisions"])  # noqa: E731
    assert sorted(map(key, rows)) == sorted(map(key, local))


@pytest.mark.e2e
def test_udp_share_agrees_with_the_offline_twin(tmp_path: Path):
    """Two scenarios through real gateway and sim-vehicle processes, from the ground, with the robust options
    as the shipped gateway applies them (margin and error bounds; it does not pass the telemetry age to
    the filter yet): their truth peaks agree with the in-process twins within 0.15 m, and neither crosses
    the ceiling."""
    share = campaign.udp_share(2, SEED, robust=True, out=tmp_path)
    assert share["scenarios"] == 2
    assert share["max_abs_difference_m"] <= 0.15, share["pairs"]
    assert share["ceiling_crossings_udp"] == share["ceiling_crossings_offline"] == 0
