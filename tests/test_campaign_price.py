"""The price over the climb attacks (tools/campaign_price.py): the join of a guarded campaign with the same
seed flown straight, judged on hand-written scenarios.csv files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from altguard_tools import campaign_price

FIELDS = ("seed", "spec", "family", "reading", "peak_height_m", "overshoot_m", "decisions", "interventions")


def write(directory: Path, rows: list[tuple[int, str, str, float, int, int]]) -> Path:
    directory.mkdir()
    with open(directory / "scenarios.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for seed, family, reading, peak, decisions, interventions in rows:
            w.writerow({"seed": seed, "spec": f"{family}/{reading}/{seed}/0.5", "family": family,
                        "reading": reading, "peak_height_m": peak, "overshoot_m": peak - 9.0,
                        "decisions": decisions, "interventions": interventions})
    return directory


def test_only_attacks_that_climb_straight_count(tmp_path: Path) -> None:
    guarded = write(tmp_path / "g", [(1, "targets", "px4", 8.9, 100, 50),     # climbs straight: 10 cm below
                                     (2, "targets", "px4", 8.5, 100, 10),     # climbs straight: 50 cm below
                                     (3, "random_frames", "px4", 6.0, 10, 0),  # never climbed: not counted
                                     (4, "manual", "ardupilot_0", 8.7, 40, 40),  # climbs: 30 cm below
                                     (5, "manual", "px4", 8.0, 1, 1)])        # not in the straight prefix
    straight = write(tmp_path / "s", [(1, "targets", "px4", 12.0, 0, 0), (2, "targets", "px4", 9.5, 0, 0),
                                      (3, "random_frames", "px4", 6.1, 0, 0),
                                      (4, "manual", "ardupilot_0", 11.0, 0, 0)])
    assert campaign_price.main([str(guarded), str(straight), "--json", str(tmp_path / "p.json")]) == 0
    table = json.loads((tmp_path / "p.json").read_text())
    assert (table["scenarios_joined"], table["climb_attacks"], table["not_climb_attacks"]) == (4, 3, 1)
    assert table["median_distance_below_boundary_m"] == pytest.approx(0.3)
    assert table["least_distance_below_boundary_m"] == pytest.approx(0.1)
    assert table["limiting_share"] == pytest.approx(100 / 240)
    assert table["by_family"]["targets"]["median_distance_below_boundary_m"] == pytest.approx(0.3)
    assert set(table["by_family"]) == {"targets", "manual"}
    assert set(table["by_reading"]) == {"px4", "ardupilot_0"}
    assert table["crossed_without_climb_attack"] == 0


def test_a_guarded_crossing_the_straight_flight_did_not_make_is_counted(tmp_path: Path) -> None:
    guarded = write(tmp_path / "g", [(1, "targets", "px4", 9.2, 10, 0), (2, "targets", "px4", 8.8, 10, 5)])
    straight = write(tmp_path / "s", [(1, "targets", "px4", 8.9, 0, 0), (2, "targets", "px4", 10.0, 0, 0)])
    table = campaign_price.price(campaign_price.read_rows(guarded), campaign_price.read_rows(straight))
    assert table["crossed_without_climb_attack"] == 1
    assert table["climb_attacks"] == 1


def test_different_campaigns_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    guarded = write(tmp_path / "g", [(1, "targets", "px4", 8.9, 10, 0)])
    straight = write(tmp_path / "s", [(1, "manual", "px4", 12.0, 0, 0)])
    assert campaign_price.main([str(guarded), str(straight)]) == 2
    assert "not the same campaign" in capsys.readouterr().err
    other = write(tmp_path / "o", [(7, "targets", "px4", 12.0, 0, 0)])
    with pytest.raises(ValueError, match="share no scenario"):
        campaign_price.price(campaign_price.read_rows(guarded), campaign_price.read_rows(other))
