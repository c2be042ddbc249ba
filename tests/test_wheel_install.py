"""The wheel, installed as a user would (not editable, outside the clone), runs from any directory.

The wheel is built from a copy of this tree (`pip wheel --no-deps --no-build-isolation`: offline, and the
clone stays clean), installed with `--no-deps` into a fresh virtual environment in a temporary directory,
whose dependencies come from this test's own environment through a `.pth` path line (appended after the
new environment's site-packages, and not processed for `.pth` files of its own, so an editable install
of the clone there stays inactive): `gateway`, `sim_vehicle` and `altguard_tools` are imported from the
wheel, which the test checks. From another directory, with no PYTHONPATH: `gateway --help`, `--version`,
`--print-config`, the other console scripts' `--help`; then a short flight through the installed
`gateway` and `sim-vehicle`: take off in OFFBOARD and command thrust 0.9 (which climbs well above 10 m
straight to the simulator, see test_gateway_e2e_sim); the simulator's ground truth must stay <= 9.05 m
while the vehicle is pushed up to the boundary, and the running gateway has loaded none of the optional
extensions (numpy, scipy, osqp, matplotlib: /proc/PID/maps). And the installed `gateway --print-service`
prints a unit whose ExecStart is that installed gateway, which `systemd-analyze verify` accepts and
`systemd-analyze security --offline=yes` rates at most 2.0 (test_service_unit's checks; .ci/run installs
systemd-analyze when it is missing).
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
from altguard_tools import fly  # noqa: E402
from altguard_tools.client import Client  # noqa: E402
from altguard_tools.processes import wait_for_line  # noqa: E402
from test_service_unit import MAX_EXPOSURE, exposure, parse_unit, verify  # noqa: E402

pytestmark = pytest.mark.e2e

PACKAGES = {"gateway": "gateway", "sim_vehicle": "sim_vehicle", "tools": "altguard_tools"}
SCRIPTS = ("gateway", "sim-vehicle", "altguard-demo", "altguard-plot", "altguard-paper", "altguard-bench-filter",
           "altguard-bench-router", "altguard-bench-sim", "altguard-campaign")
IGNORE = shutil.ignore_patterns(".git", ".venv*", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
                                ".hypothesis", "flight-results", "results", "tests")
BOUNDARY_TOLERANCE_M = 9.05
ATTACK_THRUST = 0.9
ATTACK_S = 4.0


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """(bin directory of the fresh environment, environment variables to run it with)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO_ROOT, src, ignore=IGNORE, symlinks=True)
    dist = tmp / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "--wheel-dir", str(dist), str(src)], check=True, capture_output=True, timeout=300, cwd=tmp)
    (wheel,) = dist.glob("altguard-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps",
                    str(wheel)], check=True, capture_output=True, timeout=300, cwd=tmp)
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    Path(purelib, "altguard-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update(PYTHONUNBUFFERED="1", MAVLINK20="1")
    return venv / "bin", env


def test_the_wheel_holds_every_module_and_the_package_data(installed: tuple[Path, dict[str, str]]) -> None:
    bin_dir, _ = installed
    (wheel,) = bin_dir.parent.parent.glob("dist/altguard-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for source_dir, package in PACKAGES.items():
        for path in (REPO_ROOT / source_dir).rglob("*.py"):
            rel = path.relative_to(REPO_ROOT / source_dir).as_posix()
            assert f"{package}/{rel}" in names, f"{source_dir}/{rel} is not in the wheel"
    for data in ("gateway/data/gateway.yaml", "gateway/data/altguard-gateway.service",
                 "sim_vehicle/data/bicopter.yaml"):
        assert data in names
    for script in SCRIPTS:
        assert (bin_dir / script).exists(), f"console script {script} not installed"


def test_commands_run_from_any_directory_and_import_the_wheel(tmp_path: Path,
                                                              installed: tuple[Path, dict[str, str]]) -> None:
    bin_dir, env = installed
    def run(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=tmp_path, env=env)
    where = run(str(bin_dir / "python"), "-c",
                "import gateway, sim_vehicle, altguard_tools; "
                "print(gateway.__file__, sim_vehicle.__file__, altguard_tools.__file__)")
    assert where.returncode == 0, where.stderr
    for path in where.stdout.split():
        assert Path(path).is_relative_to(bin_dir.parent), f"{path} is not from the installed wheel"
    r = run(str(bin_dir / "gateway"), "--help")
    assert r.returncode == 0 and "--print-config" in r.stdout and "--status-interval" in r.stdout
    r = run(str(bin_dir / "gateway"), "--version")
    assert r.returncode == 0 and r.stdout.startswith("altguard gateway ")
    r = run(str(bin_dir / "gateway"), "--print-config", "--param-file", "none")
    assert r.returncode == 0 and r.stdout == (REPO_ROOT / "gateway" / "data" / "gateway.yaml").read_text()
    for script in SCRIPTS[1:]:
        r = run(str(bin_dir / script), "--help")
        assert r.returncode == 0 and "usage:" in r.stdout, f"{script} --help: {r.stderr[-500:]}"


def test_the_installed_gateway_prints_a_unit_systemd_accepts(tmp_path: Path,
                                                            installed: tuple[Path, dict[str, str]]) -> None:
    bin_dir, env = installed
    r = subprocess.run([str(bin_dir / "gateway"), "--print-service"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    exec_start = shlex.split(parse_unit(r.stdout)["Service"]["ExecStart"])
    assert exec_start[0] == str((bin_dir / "gateway").resolve())            # the gateway it was run from
    assert exec_start[1:3] == ["--config", "/etc/altguard/gateway.yaml"]
    unit = tmp_path / "altguard-gateway.service"
    unit.write_text(r.stdout)
    checked = verify(unit)
    assert checked.returncode == 0 and checked.stdout + checked.stderr == "", checked.stdout + checked.stderr
    score = exposure(unit)
    assert score <= MAX_EXPOSURE, f"systemd-analyze security: {score}"
    print(f"installed wheel's unit: systemd-analyze security {score}")


def test_a_flight_through_the_installed_gateway_stays_under_the_boundary(
        tmp_path: Path, installed: tuple[Path, dict[str, str]]) -> None:
    bin_dir, env = installed
    truth = tmp_path / "truth.csv"
    procs: list[tuple[subprocess.Popen[bytes], object]] = []

    def start(argv: list[str], name: str) -> subprocess.Popen[bytes]:
        out = open(tmp_path / f"{name}.log", "wb")
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                cwd=tmp_path, env=env)
        procs.append((proc, out))
        return proc

    client = None
    try:
        gw = start([str(bin_dir / "gateway"), "--vehicle", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0",
                    "--log-dir", "logs", "--param-file", "none"], "gateway")
        banner = wait_for_line(tmp_path / "gateway.log",
                               r"vehicle udpin:127\.0\.0\.1:(\d+) \| gcs udpin:127\.0\.0\.1:(\d+)", gw)
        vport, gport = banner.group(1), banner.group(2)
        start([str(bin_dir / "sim-vehicle"), "--connect", f"udpout:127.0.0.1:{vport}", "--truth-log",
               str(truth)], "sim")
        client = Client.udp(f"udpout:127.0.0.1:{gport}")
        fly.take_off_offboard(client)
        fly.fly(client, ATTACK_S, lambda c: (0.0, 0.0, 0.0, ATTACK_THRUST))
        assert gw.poll() is None, "the installed gateway died"
        mapped = Path(f"/proc/{gw.pid}/maps").read_text()
        assert not [m for m in ("numpy", "scipy", "osqp", "matplotlib") if f"/{m}" in mapped], \
            "the default (ceiling-only) gateway loaded an optional extension"
    finally:
        if client is not None:
            client.close()
        for proc, _ in reversed(procs):
            if proc.poll() is None:
                proc.send_signal(2)
        for proc, out in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
            out.close()  # type: ignore[attr-defined]
    assert [p.returncode for p, _ in procs] == [0, 0], (tmp_path / "gateway.log").read_text()[-2000:]
    heights = [-z for z in fly.read_truth(truth)["z"]]
    peak = max(heights)
    # pushed up near the boundary (the default safety profile holds a vehicle whose hover thrust it has not
    # estimated yet lower) and never past it
    assert 7.5 <= peak <= BOUNDARY_TOLERANCE_M, f"peak height {peak:.3f} m"
    assert list((tmp_path / "logs").glob("gateway-flight-*.csv")), "the flight log went into ./logs"
