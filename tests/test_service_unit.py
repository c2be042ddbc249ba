"""The systemd unit shipped with the package (gateway/data/altguard-gateway.service, `gateway --print-service`):
restarts on failure, has its runtime, log and state directories, stops with SIGTERM (a clean exit), and its
ExecStart is a command line the gateway accepts, writing where the unit's directories are; systemd itself
finds nothing wrong with it (systemd-analyze verify, the command pointed at this environment's gateway)."""

from __future__ import annotations

import configparser
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.cli import SERVICE_UNIT_PATH, build_parser


def unit() -> configparser.RawConfigParser:
    parser = configparser.RawConfigParser(strict=False)
    parser.optionxform = str                      # type: ignore[assignment,method-assign]
    parser.read_string(SERVICE_UNIT_PATH.read_text().replace("\\\n", " "))
    return parser


def test_print_service_prints_the_packaged_unit(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "gateway.cli", "--print-service"], capture_output=True, text=True,
                       timeout=30, cwd=tmp_path)
    assert r.returncode == 0 and r.stdout == SERVICE_UNIT_PATH.read_text()


def test_the_unit_restarts_on_failure_and_has_its_directories() -> None:
    s = unit()["Service"]
    assert s["Restart"] == "on-failure" and float(s["RestartSec"]) > 0
    assert (s["RuntimeDirectory"], s["LogsDirectory"], s["StateDirectory"]) == ("altguard",) * 3
    assert s["KillSignal"] == "SIGTERM" and s["Type"] == "simple"
    assert unit()["Install"]["WantedBy"] == "multi-user.target"


def test_exec_start_is_a_command_line_the_gateway_accepts() -> None:
    argv = shlex.split(unit()["Service"]["ExecStart"])
    assert Path(argv[0]).name == "gateway"
    args = build_parser().parse_args(argv[1:])
    assert args.log_dir == Path("/var/log/altguard")                     # LogsDirectory
    assert Path(args.param_file).parent == Path("/var/lib/altguard")       # StateDirectory
    assert args.status_interval == 10.0 and args.gcs and args.vehicle


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verifies_the_unit(tmp_path: Path) -> None:
    gateway = Path(sys.executable).with_name("gateway")
    text = SERVICE_UNIT_PATH.read_text()
    argv0 = shlex.split(unit()["Service"]["ExecStart"])[0]
    path = tmp_path / "altguard-gateway.service"
    path.write_text(text.replace(argv0, str(gateway)))
    r = subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
