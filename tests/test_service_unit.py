"""The systemd unit shipped with the package (gateway/data/altguard-gateway.service, `gateway --print-service`):
Type=notify with a watchdog, restarts on failure but not on a configuration error (exit 2), has its runtime,
log, state and configuration directories, stops with SIGTERM (a clean exit), and its ExecStart is a command
line the gateway accepts, naming the gateway executable that printed it. systemd itself finds nothing wrong
with it (`systemd-analyze verify`, which also rejects a directive this systemd does not know) and rates its
sandbox at most MAX_EXPOSURE (`systemd-analyze security --offline=yes`). .ci/run installs systemd-analyze
(Debian's `systemd` package) when it is missing; tests/test_wheel_install.py checks the unit printed by an
installed wheel the same way."""

from __future__ import annotations

import configparser
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.cli import EXIT_LINK, EXIT_USAGE, SERVICE_UNIT_PATH, build_parser
from gateway.service import gateway_command, home_warning, unit_text

MAX_EXPOSURE = 2.0
EXPOSURE = re.compile(r"Overall exposure level for \S+: (\d+\.\d+)")


def parse_unit(text: str) -> configparser.RawConfigParser:
    parser = configparser.RawConfigParser(strict=False)
    parser.optionxform = str                      # type: ignore[assignment,method-assign]
    parser.read_string(text.replace("\\\n", " "))
    return parser


def unit() -> configparser.RawConfigParser:
    return parse_unit(SERVICE_UNIT_PATH.read_text())


def verify(path: Path) -> subprocess.CompletedProcess[str]:
    """`systemd-analyze verify` of a unit file (exit 0 and no complaint wanted)."""
    return subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True, timeout=60)


def exposure(path: Path) -> float:
    """`systemd-analyze security --offline=yes`'s overall exposure of a unit file (0 best .. 10 worst)."""
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager", str(path)],
                       capture_output=True, text=True, timeout=60)
    m = EXPOSURE.search(r.stdout + r.stderr)
    assert m is not None, r.stdout + r.stderr
    return float(m.group(1))


@pytest.mark.io
def test_print_service_names_the_gateway_it_was_run_from(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "gateway.cli", "--print-service"], capture_output=True, text=True,
                       timeout=30, cwd=tmp_path)
    assert r.returncode == 0
    command = [str(Path(sys.executable).absolute()), "-m", "gateway.cli"]
    assert r.stdout == unit_text(command)
    exec_start = shlex.split(parse_unit(r.stdout)["Service"]["ExecStart"])
    assert exec_start[:3] == command and exec_start[3:5] == ["--config", "/etc/altguard/gateway.yaml"]


def test_a_console_script_is_named_by_its_resolved_path(tmp_path: Path) -> None:
    script = tmp_path / "venv" / "bin" / "gateway"
    script.parent.mkdir(parents=True)
    script.write_text("#!/bin/sh\n")
    script.chmod(0o755)
    link = tmp_path / "gateway"
    link.symlink_to(script)                                          # pipx / /usr/local/bin style
    assert gateway_command(str(link)) == [str(script.resolve())]
    assert gateway_command(str(tmp_path / "cli.py"))[1:] == ["-m", "gateway.cli"]
    assert home_warning(["/home/pi/.local/bin/gateway"]) is not None and "ProtectHome" in home_warning(
        ["/root/venv/bin/gateway"])                                  # type: ignore[operator]
    assert home_warning(["/opt/altguard/bin/gateway"]) is None


def test_the_unit_notifies_restarts_on_link_errors_only_and_has_its_directories() -> None:
    s = unit()["Service"]
    assert s["Type"] == "notify" and s["NotifyAccess"] == "main" and float(s["WatchdogSec"]) > 0
    assert s["Restart"] == "on-failure" and float(s["RestartSec"]) > 0
    assert (EXIT_USAGE, EXIT_LINK) == (2, 3)               # documented: configuration error 2, link error 3
    assert s["RestartPreventExitStatus"].split() == [str(EXIT_USAGE)]
    assert (s["RuntimeDirectory"], s["LogsDirectory"], s["StateDirectory"], s["ConfigurationDirectory"]) == (
        ("altguard",) * 4)
    assert s["KillSignal"] == "SIGTERM"
    assert unit()["Install"]["WantedBy"] == "multi-user.target"


def test_exec_start_is_a_command_line_the_gateway_accepts() -> None:
    argv = shlex.split(unit()["Service"]["ExecStart"])
    assert argv[0] == "/opt/altguard/bin/gateway"
    args = build_parser().parse_args(argv[1:])
    assert args.config == Path("/etc/altguard/gateway.yaml")               # ConfigurationDirectory
    assert args.log_dir == Path("/var/log/altguard")                     # LogsDirectory
    assert Path(args.param_file).parent == Path("/var/lib/altguard")       # StateDirectory
    assert args.status_interval == 10.0 and args.status_file is None       # $RUNTIME_DIRECTORY/status.json


@pytest.mark.io
def test_systemd_analyze_verifies_the_unit_and_rates_it_at_most_2(tmp_path: Path) -> None:
    path = tmp_path / "altguard-gateway.service"
    path.write_text(unit_text([str(Path(sys.executable).with_name("gateway"))]))
    r = verify(path)
    assert r.returncode == 0 and r.stdout + r.stderr == "", r.stdout + r.stderr
    score = exposure(path)
    assert score <= MAX_EXPOSURE, f"systemd-analyze security: {score}"
    print(f"systemd-analyze security: {score} (at most {MAX_EXPOSURE})")
