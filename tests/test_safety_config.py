"""SafetyConfig: defaults equal config/gateway.yaml (the default profile; the paper profile is the dataclass's
own defaults), validation names the key and the reason."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from gateway.safety.config import DEFAULT_PROFILE, ConfigError, SafetyConfig

YAML = Path(__file__).resolve().parents[1] / "config" / "gateway.yaml"


def test_defaults_equal_the_yaml_section_and_the_paper():
    section = yaml.safe_load(YAML.read_text())["safety"]
    assert SafetyConfig.from_dict(section) == SafetyConfig.from_dict(None)
    assert section["profile"] == "default"
    # every key is in the file, the profile's ones as comments giving their values
    commented = yaml.safe_load("\n".join(line.split("# ", 1)[1] for line in YAML.read_text().splitlines()
                                         if line.startswith("  # ") and ": " in line and "[profile]" not in line))
    assert set(section) | set(commented) == {f.name for f in dataclasses.fields(SafetyConfig)}
    assert set(DEFAULT_PROFILE) <= set(commented) and not set(section) & set(commented)
    assert {k: commented[k] for k in DEFAULT_PROFILE} == DEFAULT_PROFILE
    assert SafetyConfig.from_dict({"profile": "paper"}) == SafetyConfig()
    c = SafetyConfig()
    assert (c.ceiling_height_m, c.margin_m, c.barrier, c.alpha, c.beta) == (10.0, 1.0, "quadratic", 30.0, 11.0)
    assert c.hocbf_roots == pytest.approx((5.0, 6.0))


def test_derived_ned_values():
    c = SafetyConfig(ceiling_height_m=10.0, margin_m=1.0, floor_height_m=2.0, floor_margin_m=0.5)
    assert c.z_ceiling_ned == -10.0
    assert c.z_boundary_ned == -9.0
    assert c.z_floor_ned == -2.0
    assert c.z_floor_boundary_ned == -2.5
    assert SafetyConfig().z_floor_ned is None and SafetyConfig().z_floor_boundary_ned is None


def test_empty_section_and_ints_are_accepted():
    assert SafetyConfig.from_dict(None) == SafetyConfig(profile="default", **DEFAULT_PROFILE)
    c = SafetyConfig.from_dict({"ceiling_height_m": 20, "alpha": 4, "beta": 4})
    assert isinstance(c.ceiling_height_m, float) and c.ceiling_height_m == 20.0
    assert c.hocbf_roots == pytest.approx((2.0, 2.0))


def test_frozen_and_replace_validates():
    c = SafetyConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.alpha = 1.0  # type: ignore[misc]
    assert c.replace(alpha=20.0).alpha == 20.0
    with pytest.raises(ConfigError) as info:
        c.replace(beta=1.0)
    assert info.value.key == "safety.beta"
    with pytest.raises(ConfigError) as info:
        c.replace(bogus=1)
    assert info.value.key == "safety.bogus"


@pytest.mark.parametrize(
    ("changes", "key", "fragment"),
    [
        ({"beta": 10.0}, "safety.beta", "4 alpha"),                  # 100 < 120
        ({"alpha": 0.0}, "safety.alpha", "> 0"),
        ({"alpha": -1.0}, "safety.alpha", "> 0"),
        ({"beta": -11.0}, "safety.beta", "> 0"),
        ({"margin_m": 0.0}, "safety.margin_m", "> 0"),
        ({"margin_m": -1.0}, "safety.margin_m", "> 0"),
        ({"margin_m": 10.0}, "safety.margin_m", "below ceiling"),
        ({"ceiling_height_m": 0.0}, "safety.ceiling_height_m", "> 0"),
        ({"floor_margin_m": 0.0}, "safety.floor_margin_m", "> 0"),
        ({"floor_height_m": 12.0}, "safety.floor_height_m", "below ceiling"),
        ({"floor_height_m": 8.6}, "safety.floor_height_m", "empty"),     # 9.1 > 9
        ({"floor_height_m": 8.0}, "safety.floor_height_m", "position_margin"),  # band 0.5 <= 1.0
        ({"thrust_min": 0.6, "thrust_max": 0.5}, "safety.thrust_min", "below thrust_max"),
        ({"thrust_min": 0.5, "thrust_max": 0.5}, "safety.thrust_min", "below thrust_max"),
        ({"thrust_max": 1.5}, "safety.thrust_max", "(0, 1]"),
        ({"thrust_min": -0.1}, "safety.thrust_min", "[0, 1)"),
        ({"brake_accel_mps2": 0.0}, "safety.brake_accel_mps2", "> 0"),
        ({"velocity_gamma": 0.0}, "safety.velocity_gamma", "> 0"),
        ({"robust_delta_mps2": -0.5}, "safety.robust_delta_mps2", ">= 0"),
        ({"position_margin_m": -0.5}, "safety.position_margin_m", ">= 0"),
        ({"barrier": "cubic"}, "safety.barrier", "quadratic, linear"),
        ({"barrier": 1}, "safety.barrier", "quadratic, linear"),
        ({"alpha": "30"}, "safety.alpha", "number"),
        ({"alpha": True}, "safety.alpha", "number"),
        ({"floor_height_m": "low"}, "safety.floor_height_m", "number"),
        ({"alpha": math.nan}, "safety.alpha", "finite"),
        ({"ceiling_height_m": math.inf}, "safety.ceiling_height_m", "finite"),
        ({"enabled": "yes"}, "safety.enabled", "true or false"),
        ({"braking_aware": 1}, "safety.braking_aware", "true or false"),
        ({"ceiling": 10.0}, "safety.ceiling", "unknown key"),
    ],
)
def test_invalid_values_name_the_key_and_the_reason(changes, key, fragment):
    with pytest.raises(ConfigError) as info:
        SafetyConfig.from_dict(changes)
    assert info.value.key == key
    assert fragment in info.value.reason
    assert str(info.value) == f"{key}: {info.value.reason}"
    assert isinstance(info.value, ValueError)


def test_prefix_is_used_in_keys_and_non_mapping_rejected():
    with pytest.raises(ConfigError) as info:
        SafetyConfig.from_dict({"beta": 1.0}, prefix="profiles.indoor")
    assert info.value.key == "profiles.indoor.beta"
    with pytest.raises(ConfigError) as info:
        SafetyConfig.from_dict([1, 2], prefix="safety")  # type: ignore[arg-type]
    assert info.value.key == "safety"


def test_direct_construction_is_validated_too():
    with pytest.raises(ConfigError, match="safety.alpha"):
        SafetyConfig(alpha=-1.0)


def test_valid_floor_configuration():
    c = SafetyConfig.from_dict({"floor_height_m": 2.0, "barrier": "linear", "braking_aware": True})
    assert c.floor_height_m == 2.0 and c.barrier == "linear" and c.braking_aware


def test_the_default_profile_adapts_to_faster_gains_and_the_paper_keeps_its_own() -> None:
    """Once the hover estimate converged the default profile judges with alpha 100, beta 20 (p1 = p2 = 10 1/s);
    before, with the paper's 30 / 11; the paper profile never changes them; the adapted pair is validated."""
    default = SafetyConfig.from_dict({})
    assert (default.alpha, default.beta) == (30.0, 11.0)
    adapted = default.adapted()
    assert (adapted.alpha, adapted.beta) == (100.0, 20.0) and adapted.hocbf_roots == (10.0, 10.0)
    paper = SafetyConfig.from_dict({"profile": "paper"})
    assert paper.adapted() is paper and (paper.alpha, paper.beta) == (30.0, 11.0)
    kept = SafetyConfig.from_dict({"adaptive_alpha": 0, "adaptive_beta": 0}).adapted()
    assert (kept.alpha, kept.beta) == (30.0, 11.0)
    with pytest.raises(ConfigError, match="safety.adaptive_beta"):
        SafetyConfig.from_dict({"adaptive_alpha": 200.0, "adaptive_beta": 20.0})
