"""gateway.config: the repository's gateway.yaml loads; bad files name the key and the reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.config import DEFAULT_CONFIG_PATH, GatewayConfig, GatewaySettings, load_config
from gateway.safety.config import ConfigError, SafetyConfig


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "gw.yaml"
    p.write_text(text)
    return p


def test_repository_config_loads_with_documented_defaults() -> None:
    cfg = load_config(DEFAULT_CONFIG_PATH)
    assert isinstance(cfg.safety, SafetyConfig)
    assert cfg.safety.ceiling_height_m == 10.0 and cfg.safety.margin_m == 1.0
    g = cfg.gateway
    assert (g.state_timeout, g.command_timeout, g.filter_rate_hz) == (0.2, 0.5, 100.0)
    assert g.fallback == "brake" and g.monitor_only is False and g.hover_thrust == 0.4
    assert g.message_rates_hz["LOCAL_POSITION_NED"] == 50.0 and g.message_rates_hz["ATTITUDE"] == 50.0
    assert load_config() == cfg


def test_empty_sections_take_defaults(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "gateway:\n  fallback: hold\n"))
    assert cfg.gateway.fallback == "hold" and cfg.safety == SafetyConfig.from_dict(None)   # the default profile
    assert GatewayConfig.from_dict(None).gateway == GatewaySettings()


@pytest.mark.parametrize("text, key, words", [
    ("gateway:\n  state_timeot: 0.2\n", "gateway.state_timeot", "unknown key"),
    ("gateway:\n  state_timeout: -1\n", "gateway.state_timeout", "> 0"),
    ("gateway:\n  state_timeout: fast\n", "gateway.state_timeout", "number"),
    ("gateway:\n  command_timeout: .nan\n", "gateway.command_timeout", "finite"),
    ("gateway:\n  filter_rate_hz: 0\n", "gateway.filter_rate_hz", ">= 1"),
    ("gateway:\n  fallback: land\n", "gateway.fallback", "hover, hold"),
    ("gateway:\n  monitor_only: 1\n", "gateway.monitor_only", "true or false"),
    ("gateway:\n  hover_thrust: 1.2\n", "gateway.hover_thrust", "< 1"),
    ("gateway:\n  hover_thrust: automatic\n", "gateway.hover_thrust", "or auto"),
    ("gateway:\n  hover_thrust: 0\n", "gateway.hover_thrust", "> 0"),
    ("gateway:\n  thrust_semantics: rate\n", "gateway.thrust_semantics", "thrust, climb_rate"),
    ("gateway:\n  climb_rate_up_mps: 0\n", "gateway.climb_rate_up_mps", "> 0"),
    ("gateway:\n  climb_rate_down_mps: fast\n", "gateway.climb_rate_down_mps", "number"),
    ("gateway:\n  message_rates_hz: {LOCAL_POSITION: 50}\n", "gateway.message_rates_hz.LOCAL_POSITION",
     "unknown message"),
    ("gateway:\n  message_rates_hz: {ATTITUDE: -5}\n", "gateway.message_rates_hz.ATTITUDE", ">= 0"),
    ("gateway: 3\n", "gateway", "mapping"),
    ("safty:\n  alpha: 3\n", "safty", "unknown section"),
    ("safety:\n  ceiling: 3\n", "safety.ceiling", ""),
])
def test_bad_values_name_the_key_and_the_reason(tmp_path: Path, text: str, key: str, words: str) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, text))
    assert e.value.key == key
    assert str(e.value).startswith(f"{key}: ")
    assert words in e.value.reason


def test_unreadable_and_unparsable_files_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError) as e:
        load_config(missing)
    assert e.value.key == str(missing) and "cannot read" in e.value.reason
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, "gateway: [1, 2\n"))
    assert "YAML" in e.value.reason and "line" in e.value.reason


def test_replace_validates_and_monitor_only_override() -> None:
    cfg = GatewayConfig()
    assert cfg.with_monitor_only(True).gateway.monitor_only is True
    with pytest.raises(ConfigError) as e:
        cfg.gateway.replace(filter_rate_hz=-3)
    assert e.value.key == "gateway.filter_rate_hz"
    assert cfg.gateway.replace(filter_rate_hz=50).filter_rate_hz == 50.0


def test_hover_auto_climb_rate_semantics_and_speeds(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "gateway:\n  hover_thrust: auto\n  thrust_semantics: climb_rate\n"
                                      "  climb_rate_up_mps: 3\n"))
    g = cfg.gateway
    assert g.hover_thrust == "auto" and g.thrust_semantics == "climb_rate"
    assert (g.climb_rate_up_mps, g.climb_rate_down_mps) == (3.0, 1.5)
    assert isinstance(g.climb_rate_up_mps, float)


def test_param_file_location_and_a_bad_overrides_file_stops_the_cli(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from gateway import cli
    assert cli.param_file_path("none", tmp_path) is None and cli.param_file_path("NONE", None) is None
    assert cli.param_file_path(str(tmp_path / "p.yaml"), tmp_path / "logs") == tmp_path / "p.yaml"
    assert cli.param_file_path(None, tmp_path / "logs") == tmp_path / "logs" / "params.yaml"
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    assert cli.param_file_path(None, None) == tmp_path / "xdg" / "altguard" / "params.yaml"
    bad = tmp_path / "bad.yaml"
    bad.write_text("safety:\n  beta: 200\n")      # tightening, but out of range: refused
    assert cli.main(["--vehicle", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0", "--param-file", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "safety.beta" in err and str(bad) in err


def test_a_key_given_twice_is_refused_naming_the_key_and_both_lines(tmp_path: Path) -> None:
    path = write(tmp_path, "safety:\n  ceiling_height_m: 10\n  margin_m: 1\n  ceiling_height_m: 100\n")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert e.value.key == str(path)
    assert e.value.reason == "duplicate key 'safety.ceiling_height_m' at line 4 (first at line 2)"
    with pytest.raises(ConfigError) as e:                      # a section given twice, too
        load_config(write(tmp_path, "gateway: {}\nsafety: {}\ngateway:\n  commands: deny\n"))
    assert e.value.reason == "duplicate key 'gateway' at line 3 (first at line 1)"
    cfg = load_config(write(tmp_path, "safety:\n  ceiling_height_m: 10\ngateway:\n  state_timeout: 0.5\n"))
    assert cfg.safety.ceiling_height_m == 10.0                 # the same name in two sections is not a repeat


def test_an_overrides_file_with_a_key_given_twice_is_refused(tmp_path: Path) -> None:
    from gateway.params import read_overrides
    path = tmp_path / "params.yaml"
    path.write_text("safety:\n  alpha: 30\n  alpha: 60\n")
    with pytest.raises(ConfigError) as e:
        read_overrides(path)
    assert str(e.value) == f"{path}: duplicate key 'safety.alpha' at line 3 (first at line 2)"


def test_parse_yaml_allows_merge_keys_and_aliases_and_keeps_errors_on_one_line() -> None:
    from gateway.textfile import parse_yaml
    data = parse_yaml("base: &b {a: 1, b: 2}\nx:\n  <<: *b\n  a: 3\ny: *b\n", "t.yaml")
    assert data == {"base": {"a": 1, "b": 2}, "x": {"a": 3, "b": 2}, "y": {"a": 1, "b": 2}}
    with pytest.raises(ConfigError) as e:
        parse_yaml("l:\n  - {k: 1, k: 2}\n", "t.yaml")
    assert e.value.reason == "duplicate key 'l[0].k' at line 2 (first at line 2)"
    with pytest.raises(ConfigError) as e:
        parse_yaml("a: [1, 2\n", "t.yaml")
    assert "\n" not in str(e.value) and e.value.reason.startswith("not valid YAML at line 2")
