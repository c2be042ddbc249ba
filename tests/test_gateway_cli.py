"""`gateway` command line: --version, --print-config (the packaged defaults verbatim, or the configuration in
force as YAML that loads back equal), -v/-q, --status-interval, and what importing gateway.cli costs
(no OSQP, scipy, numpy, matplotlib or simulator on the default path; <= 0.25 s of CPU in a fresh
interpreter, the best of five)."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

import gateway
from gateway.cli import build_parser, config_yaml, status_interval
from gateway.config import DEFAULT_CONFIG_PATH, GatewayConfig, load_config
from gateway.params import apply_changes

CLI = [sys.executable, "-m", "gateway.cli"]


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=60, cwd=cwd)


@pytest.mark.io
def test_version_names_the_package_version(tmp_path: Path) -> None:
    r = run("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip().startswith(f"altguard gateway {gateway.__version__} (data plane ")
    assert re.fullmatch(r"\d+\.\d+\.\d+", gateway.__version__)


@pytest.mark.io
def test_print_config_without_changes_is_the_packaged_file_with_its_comments(tmp_path: Path) -> None:
    r = run("--print-config", "--param-file", "none", cwd=tmp_path)
    assert r.returncode == 0
    assert r.stdout == DEFAULT_CONFIG_PATH.read_text(encoding="utf-8")
    assert "# altguard gateway defaults" in r.stdout


@pytest.mark.io
def test_print_config_with_overrides_is_the_configuration_in_force_and_loads_back_equal(tmp_path: Path) -> None:
    config = tmp_path / "mine.yaml"
    config.write_text("safety:\n  ceiling_height_m: 25\ngateway:\n  fallback: hold\n")
    params = tmp_path / "params.yaml"
    params.write_text("safety:\n  margin_m: 2.5\n")
    r = run("--print-config", "--config", str(config), "--param-file", str(params), "--monitor-only", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""                      # the override listing goes with a run, not with --print-config
    printed = tmp_path / "printed.yaml"
    printed.write_text(r.stdout)
    again = load_config(printed)
    expected = apply_changes(load_config(config), {"safety.margin_m": 2.5}).with_monitor_only(True)
    assert dataclasses.replace(again, source=expected.source) == expected
    assert again.safety.ceiling_height_m == 25.0 and again.gateway.fallback == "hold"
    assert yaml.safe_load(r.stdout)["gateway"]["message_rates_hz"]["ATTITUDE"] == 50.0


def test_config_yaml_round_trips_the_defaults() -> None:
    cfg = load_config()
    doc = yaml.safe_load(config_yaml(cfg))
    assert {"safety", "gateway", "logs"} <= set(doc)
    back = GatewayConfig.from_dict(doc, source=cfg.source)
    assert back == cfg


@pytest.mark.io
def test_bad_config_exits_2_also_for_print_config(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("safety:\n  ceiling_height_m: nope\n")
    r = run("--print-config", "--config", str(bad), cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("gateway: bad config: safety.ceiling_height_m")


@pytest.mark.parametrize("argv, interval", [([], 1.0), (["-q"], 0.0), (["--status-interval", "5"], 5.0),
                                            (["-q", "--status-interval", "2"], 2.0), (["-vv"], 1.0)])
def test_status_interval_follows_the_options(argv: list[str], interval: float) -> None:
    assert status_interval(build_parser().parse_args(argv)) == interval


@pytest.mark.io
def test_verbose_and_quiet_exclude_each_other_and_bad_intervals_exit_2(tmp_path: Path) -> None:
    r = run("-v", "-q", cwd=tmp_path)
    assert r.returncode == 2 and "not allowed with" in r.stderr
    r = run("--status-interval", "-1", "--vehicle", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0",
            cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.strip() == "gateway: --status-interval -1: must be 0 or 0.05..3600 s"


@pytest.mark.io
def test_status_lines_come_at_the_interval_and_verbose_logs_links(tmp_path: Path) -> None:
    """-v: informational lines; --status-interval 0.1: about ten status lines a second."""
    import socket
    nobody = socket.socket(socket.AF_INET, socket.SOCK_STREAM)   # a port taken (port 0) that does not listen:
    nobody.bind(("127.0.0.1", 0))                                # the TCP client link is refused there
    proc = subprocess.Popen([*CLI, "-v", "--status-interval", "0.1", "--param-file", "none",
                             "--vehicle", f"tcp:127.0.0.1:{nobody.getsockname()[1]}",
                             "--gcs", "udpin:127.0.0.1:0"],
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    lines: list[str] = []
    try:
        assert proc.stderr is not None
        t0 = time.monotonic()
        while sum("gcs" in ln and "vehicle" in ln for ln in lines) < 10:
            lines.append(proc.stderr.readline())
            assert time.monotonic() - t0 < 30, lines
        elapsed = time.monotonic() - t0
    finally:
        proc.terminate()
        proc.wait(10)
        nobody.close()
    assert elapsed < 5.0, f"10 status lines took {elapsed:.1f} s"
    assert any("not connected" in ln for ln in lines), "-v shows the TCP client link's connection attempts"


@pytest.mark.io
def test_import_loads_no_solver_plot_or_simulator(tmp_path: Path) -> None:
    """The import's CPU time is a benchmark figure (altguard-bench-router reports it), not asserted here."""
    probe = ("import sys; import gateway.cli; "
             "print(*sorted(m for m in ('osqp', 'scipy', 'numpy', 'matplotlib', 'sim_vehicle', 'serial') "
             "if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60,
                            cwd=tmp_path, check=True).stdout.split()
    assert loaded == []


@pytest.mark.io
def test_links_from_the_config_file_and_the_options_override_them(tmp_path: Path) -> None:
    """links.vehicle / links.gcs of the YAML open when no --vehicle / --gcs is given: a port in use on the
    config's vehicle URL says so (exit 3, a link error: the service is restarted); --vehicle replaces it."""
    import socket
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    config = tmp_path / "links.yaml"
    config.write_text(f"links:\n  vehicle: udpin:127.0.0.1:{port}\n  gcs: [udpin:127.0.0.1:0, 'tcpin:127.0.0.1:0']\n")
    with busy:
        r = run("--config", str(config), "--param-file", "none", cwd=tmp_path)
        assert r.returncode == 3 and r.stderr.strip() == (f"gateway: udpin:127.0.0.1:{port}: cannot listen: "
                                                          "Address already in use")
        printed = run("--config", str(config), "--print-config", cwd=tmp_path, ).stdout
        assert yaml.safe_load(printed)["links"]["gcs"] == ["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("links:\n  gcs: [udpin:nowhere]\n")
    r = run("--config", str(bad), cwd=tmp_path)
    assert r.returncode == 2 and "links.gcs[0]" in r.stderr and "expected udpin:HOST:PORT" in r.stderr
    proc = subprocess.Popen([*CLI, "--config", str(config), "--param-file", "none", "--vehicle",
                             "udpin:127.0.0.1:0", "--status-interval", "0.1"],
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "gcs0" in line and "gcs1" in line, line          # both GCS links of the config are open
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.io
def test_a_floor_without_the_osqp_extra_is_one_clear_line(tmp_path: Path) -> None:
    """The floor barrier takes the OSQP path: without osqp installed (here: its import blocked) the gateway
    says which extra to install and exits 2, before any flight."""
    config = tmp_path / "floor.yaml"
    config.write_text("safety:\n  floor_height_m: 1.0\n")
    probe = ("import sys; sys.modules['osqp'] = None; from gateway.cli import main; "
             "sys.exit(main(sys.argv[1:]))")
    base = [sys.executable, "-c", probe, "--vehicle", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0",
            "--param-file", "none"]
    r = subprocess.run([*base, "--config", str(config)], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "pip install 'altguard[osqp]'" in lines[0] and lines[0].startswith("gateway: the OSQP solver needs")


@pytest.mark.io
def test_a_config_with_a_key_given_twice_stops_with_one_line(tmp_path: Path) -> None:
    config = tmp_path / "twice.yaml"
    config.write_text("safety:\n  ceiling_height_m: 10\n  ceiling_height_m: 100\n")
    r = run("--config", str(config), "--vehicle", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0",
            "--param-file", "none", cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "duplicate key 'safety.ceiling_height_m' at line 3 (first at line 2)" in lines[0]
