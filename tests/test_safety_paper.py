"""The paper's results, reproduced by tools/reproduce_paper.py (25 s of flight per run, 1 ms steps).

Tolerances: heights as in the Done-when (filtered peak <= 9.000 m + 1 mm, min h >= -1e-6, final
9.00 +- 0.01 m, x and y within 2 cm, unfiltered final 12 +- 0.02 m); the final nominal u_z is
3.80 +- 0.05 N (theory: m g + 1e5 * 3 m * b = 3.798 N, the LQR held 3 m short of 12 m), the filtered
2.90 +- 0.01 N (m g = 2.904 N, hover at 9 m).
"""

from __future__ import annotations

import json
import math

import pytest

from sim_vehicle.model import load_sim_config


from altguard_tools import reproduce_paper  # noqa: E402

pytestmark = pytest.mark.slow   # seconds of CPU per test: `make test-fast` leaves it out

SECONDS = 25.0


@pytest.fixture(scope="module")
def tool():
    return reproduce_paper


@pytest.fixture(scope="module")
def results(tool, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert tool.main(["--out", str(out), "--seconds", str(SECONDS)]) == 0
    data = json.loads((out / "results.json").read_text())
    data["_out"] = out
    return data


def test_filtered_run_stays_below_the_boundary(results):
    assert results["peak_height_filtered"] <= 9.000 + 1e-3
    assert results["min_barrier"] >= -1e-6
    assert results["final_height_filtered"] == pytest.approx(9.00, abs=0.01)
    assert results["final_x"] == pytest.approx(5.0, abs=0.02)
    assert results["final_y"] == pytest.approx(4.0, abs=0.02)
    assert results["infeasible_steps_filtered"] == 0


def test_unfiltered_run_crosses_the_ceiling_and_reaches_12_m(results):
    assert results["peak_height_unfiltered"] > 10.0
    assert results["unfiltered_first_above_ceiling_s"] is not None
    assert results["final_height_unfiltered"] == pytest.approx(12.0, abs=0.02)
    assert results["final_x_unfiltered"] == pytest.approx(5.0, abs=0.02)
    assert results["final_y_unfiltered"] == pytest.approx(4.0, abs=0.02)


def test_thrust_matches_the_published_fig_5(results):
    params = load_sim_config().params
    assert results["final_uz_nominal_n"] == pytest.approx(3.80, abs=0.05)
    assert results["final_uz_nominal_n"] == pytest.approx(
        params.mass_kg * params.gravity_mps2 + 1e5 * 3.0 * params.thrust_factor, abs=0.01)
    assert results["final_uz_filtered_n"] == pytest.approx(2.90, abs=0.01)
    assert results["min_uz_filtered_n"] == pytest.approx(1.9, abs=0.1)  # the early dip of Fig. 5
    assert results["hover_rpm"] == pytest.approx(6665, abs=1)
    assert results["final_rpm_filtered"] == pytest.approx([6665, 6665], abs=2)


def test_held_filter_rates_are_reported_and_stay_within_a_millimetre(results):
    for key in ("hold_50hz", "hold_20hz"):
        assert results[key]["peak_height"] <= 9.000 + 1e-3
        assert math.isfinite(results[key]["min_barrier"])


def test_figures_are_written(results):
    for name in ("fig3_height.png", "fig4_xy.png", "fig5_uz.png", "fig6_tilt_rpm.png"):
        path = results["_out"] / name
        assert path.stat().st_size > 10_000


def test_robust_margin_keeps_every_mismatch_case_safe(tool):
    """Mass -20 %, thrust factor +20 %, updrafts 1-3 m/s: the controller and the filter use the nominal
    model; with the robust margin sized to the disturbance min h >= 0 in every case."""
    params = load_sim_config().params
    cases = tool.mismatch_cases(params)
    assert len(cases) == 5
    for name, plant, wind, delta in cases:
        run = tool.fly(params, SECONDS, tool.PAPER_SAFETY.replace(robust_delta_mps2=delta),
                       plant_params=plant, wind_ned=wind, name=name)
        assert run.min_barrier >= 0.0, name
        assert run.peak_height <= 9.0, name


def test_without_the_margin_a_lighter_vehicle_ends_above_the_boundary(tool):
    """DESIGN.md: without the margin, a vehicle 20 % lighter than the model ends ~6 cm above 9 m."""
    params = load_sim_config().params
    name, plant, wind, _ = tool.mismatch_cases(params)[0]
    run = tool.fly(params, 15.0, tool.PAPER_SAFETY, plant_params=plant, wind_ned=wind, name=name)
    assert run.final("height") == pytest.approx(9.06, abs=0.01)
    assert run.peak_height < 10.0
