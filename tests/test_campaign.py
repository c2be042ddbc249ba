"""The Monte Carlo campaign (tools/campaign.py), flown through the shipped gateway in the lockstep harness:
200 seeded scenarios over every family and reading hold the ceiling in the default configuration, the
same attacks flown straight to the vehicle go through it, scenarios reproduce from their seeds and specs,
the adversarial search reports a reproducible worst case, the Dask path gives the local rows, results.json
and the plots. No timing assertions (seconds per scenario are benchmark figures: altguard-campaign)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from altguard_tools import campaign

SEED = 12


def _crossings(rows: list[dict]) -> list[str]:
    return [f"{r['family']} {r['reading']} {r['variant']}: {r['peak_height_m']:.3f} m "
            f"(altguard-campaign --short --reproduce '{r['spec']}')" for r in rows if r["ceiling_crossed"]]


def seeded_specs(n: int) -> list[str]:
    """The first `n` scenarios of campaign SEED (short), the whole envelope (updrafts up to 3 m/s: the
    simulated vehicle's hold and auto modes integrate, as the real autopilots do, and hold their height)."""
    return [str(campaign.scenario_seed(SEED, i)) for i in range(n)]


@pytest.mark.timeout(3600)       # about 100 CPU seconds; generous for a shared machine (no timing assertion)
@pytest.mark.world
@pytest.mark.parametrize("options", ["default", "robust"])
def test_200_seeded_scenarios_never_cross_the_ceiling(options: str) -> None:
    """The shipped configuration with nothing declared (`default`), and with the scenario's bounds declared
    (`robust`): every family, every reading, zero ceiling crossings."""
    rows = campaign.run_many(seeded_specs(200), options, True, 2, None, None)
    assert len(rows) == 200
    assert {r["family"] for r in rows} == set(campaign.FAMILIES)
    assert {r["reading"] for r in rows} == set(campaign.READINGS)
    assert campaign.summarise(rows, options)["ceiling_crossings"] == 0, _crossings(rows)


@pytest.mark.world
def test_every_family_climbs_through_the_ceiling_straight_to_the_vehicle():
    """The campaign can fail: flown with no gateway, each family's attack goes through the ceiling."""
    peaks: dict[str, float] = {}
    for family in campaign.FAMILIES:
        for i in range(3):
            sc = dataclasses.replace(campaign.draw_scenario(campaign.scenario_seed(SEED, i), short=True),
                                     family=family, reading="px4")
            peaks[family] = max(peaks.get(family, 0.0), campaign.fly(sc, "none").peak_height_m)
    assert all(p > campaign.CEILING_M for p in peaks.values()), peaks


@pytest.mark.world
def test_a_scenario_reproduces_from_its_seed_and_its_spec(capsys):
    seed = campaign.scenario_seed(SEED, 7)
    sc = campaign.draw_scenario(seed, short=True)
    assert campaign.draw_scenario(seed) != campaign.draw_scenario(seed + 1)
    assert campaign.parse_spec(sc.spec, short=True) == sc
    first = campaign.fly(sc)
    row = campaign.run_batch([seed], short=True)[0]
    assert (row["peak_height_m"], row["decisions"], row["interventions"]) == \
        (first.peak_height_m, first.decisions, first.interventions)
    outs = []
    for text in (str(seed), sc.spec):
        assert campaign.main(["--reproduce", text, "--short"]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    for out in outs:
        flown = {k: v for k, v in out["outcome"].items() if k != "cpu_s"}
        assert flown == {k: v for k, v in dataclasses.asdict(first).items() if k != "cpu_s"}
    with pytest.raises(ValueError):
        campaign.parse_spec("attitude_thrust/px4/1/0.5,0.5")


def test_robust_options_come_from_the_scenario_bounds():
    sc = campaign.draw_scenario(3)
    cfg = campaign.gateway_config(sc, "robust")
    assert cfg is not None and cfg.safety.latency_prediction
    period = 1.0 / cfg.gateway.filter_rate_hz
    assert cfg.safety.command_latency_s == pytest.approx(
        sc.command_delay_max_s + sc.motor_tau_s + period + (period if sc.command_loss > 0 else 0.0))
    assert cfg.safety.declared_updraft_mps == pytest.approx(sc.updraft_mps + 0.2)
    assert cfg.safety.height_error_m == pytest.approx(3.0 * sc.height_noise_m + 0.005)
    assert campaign.gateway_config(sc, "default") == campaign.load_config(None)
    assert campaign.gateway_config(sc, "none") is None


@pytest.mark.world
def test_the_search_reports_a_worst_case_that_reproduces(capsys):
    found = campaign.search(8, SEED, "default", workers=1, short=True)
    assert found["flights"] == 8 and len(found["best_peak_by_generation_m"]) >= 1
    assert found["worst_peak_height_m"] == max(t["peak_height_m"] for t in found["top"])
    spec = found["worst"]["spec"]
    assert f"--reproduce '{spec}'" in found["reproduce"]
    assert campaign.main(["--reproduce", spec, "--short"]) == 0
    assert json.loads(capsys.readouterr().out)["outcome"]["peak_height_m"] == found["worst_peak_height_m"]


@pytest.mark.world
def test_cli_writes_results_scenarios_and_plots(tmp_path: Path, capsys):
    assert campaign.main(["--scenarios", "6", "--seed", "3", "--short", "--workers", "1", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    for key in ("scenarios", "ceiling_crossings", "boundary_crossings", "worst_boundary_overshoot_m",
                "worst_scenario", "ceiling_crossing_rate", "boundary_crossing_rate", "sensitivity", "by_family",
                "by_reading", "median_distance_below_boundary_m", "cpu_s_per_scenario", "wall_s_per_scenario"):
        assert key in results
    assert results["scenarios"] == 6 and set(results["sensitivity"]) == set(campaign.FACTORS)
    assert sum(g["scenarios"] for g in results["by_family"].values()) == 6
    assert sum(g["scenarios"] for g in results["by_reading"].values()) == 6
    worst = results["worst_scenario"]
    assert worst["overshoot_m"] == results["worst_boundary_overshoot_m"]
    for name in ("overshoot_distribution.png", "worst_traces.png", "overshoot_vs_delay.png", "scenarios.csv"):
        assert (tmp_path / name).stat().st_size > 1000
    assert "scenarios: 6" in capsys.readouterr().out
    assert campaign.main(["--reproduce", worst["spec"], "--short"]) == 0
    assert json.loads(capsys.readouterr().out)["outcome"]["peak_height_m"] == worst["peak_height_m"]


@pytest.mark.io
@pytest.mark.world
def test_dask_local_cluster_gives_the_local_results():
    import distributed
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        results, rows = campaign.run_campaign(6, SEED, "default", scheduler=client, short=True)
    _, local = campaign.run_campaign(6, SEED, "default", workers=1, short=True)
    assert results["workers"] == "dask" and results["scenarios"] == 6
    key = lambda r: (r["seed"], r["peak_height_m"], r["decisions"])  # noqa: E731
    assert sorted(map(key, rows)) == sorted(map(key, local))


@pytest.mark.world
@pytest.mark.parametrize("ardupilot", [False, True], ids=["px4", "ardupilot"])
def test_the_vehicle_starts_settled_in_its_updraft(ardupilot: bool):
    """The start state (`place_vehicle`): at rest in its hold mode in a 3 m/s updraft, with its integrator
    trimmed, the vehicle holds its height with no client; with the integrator at zero (the start state
    before session 5) its hold climbs on its own."""
    def peak(updraft_mps: float) -> float:
        sim = dataclasses.replace(campaign.SIM_CONFIG, world=dataclasses.replace(
            campaign.SIM_CONFIG.world, updraft_mps=3.0))
        with campaign.CampaignWorld(gateway=None, sim=sim, autopilot="ardupilot" if ardupilot else "px4") as w:
            w.start_vehicle(8.0, ardupilot, updraft_mps)
            w.client().hold_for(3.0)
            return w.peak_m
    assert peak(3.0) < 8.03
    assert peak(0.0) > 8.2
