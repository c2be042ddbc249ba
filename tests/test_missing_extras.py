"""Installed without their extras, the tools say which extra to install in one line and exit 2.

Each console script of pyproject.toml (what `pip install` writes) is run in a fresh interpreter in which
the extra's modules cannot be imported (an import blocker on sys.meta_path, as if they were not installed):
one line on stderr naming the module and `pip install 'altguard[EXTRA]'`, exit 2, no traceback. A missing
module of no extra is a broken install: its traceback is kept. A broken `--param-file` is one line too.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from altguard_tools import launch

REPO_ROOT = Path(__file__).resolve().parents[1]
SCRIPTS: dict[str, str] = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text(encoding="utf-8"))[
    "project"]["scripts"]

BLOCKER = """
import importlib.abc, sys
BLOCKED = set(sys.argv.pop(1).split(","))
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Blocker())
"""


def run_blocked(code: str, blocked: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", BLOCKER + code, blocked, *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


def run_script(script: str, blocked: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The console script `script` as pyproject.toml declares it, with `blocked` modules not importable."""
    module, _, func = SCRIPTS[script].partition(":")
    return run_blocked(f"import sys\nfrom {module} import {func}\nsys.argv[0] = {script!r}\nsys.exit({func}())",
                       blocked, *args, cwd=cwd)


def one_line(p: subprocess.CompletedProcess[str]) -> str:
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, (p.returncode, p.stderr)
    return lines[0]


@pytest.mark.io
@pytest.mark.parametrize("script, blocked, module, extra", [
    ("sim-vehicle", "numpy,scipy", "numpy", "sim"),
    ("sim-vehicle", "scipy", "scipy", "sim"),
    ("altguard-plot", "matplotlib", "matplotlib", "plot"),
    ("altguard-campaign", "numpy,scipy", "numpy", "sim"),
    ("altguard-bench-filter", "numpy,osqp,scipy", "numpy", "osqp"),
    ("altguard-bench-sim", "numpy,scipy", "numpy", "sim"),
    ("altguard-bench-lockstep", "numpy,scipy", "numpy", "sim"),
    ("altguard-demo", "numpy,scipy", "numpy", "sim"),
    ("altguard-demo", "matplotlib", "matplotlib", "plot"),
    ("altguard-paper", "numpy,scipy", "numpy", "sim"),
    ("altguard-paper", "matplotlib", "matplotlib", "plot"),
])
def test_a_tool_without_its_extra_says_which_to_install(tmp_path: Path, script: str, blocked: str, module: str,
                                                       extra: str) -> None:
    args = ("--out", str(tmp_path / "out")) if script == "altguard-paper" else ()
    line = one_line(run_script(script, blocked, *args, cwd=tmp_path))
    assert line == f"{script}: {module} is not installed: install the {extra!r} extra (pip install 'altguard[{extra}]')"
    assert not any(tmp_path.iterdir()), "nothing written before the check"


def test_every_tool_script_goes_through_a_launcher() -> None:
    assert SCRIPTS["sim-vehicle"] == "sim_vehicle.launch:main"
    for name, target in SCRIPTS.items():
        if name != "gateway":
            assert target.startswith(("altguard_tools.launch:", "sim_vehicle.launch:")), (name, target)


@pytest.mark.io
def test_bench_router_needs_no_extra() -> None:
    p = run_script("altguard-bench-router", "numpy,scipy,matplotlib,osqp,dask", "--help")
    assert p.returncode == 0 and "usage" in p.stdout, p.stderr


@pytest.mark.io
@pytest.mark.parametrize("how", ["-m altguard_tools.bench_fallback", "launch.bench_fallback"])
def test_bench_fallback_says_so_before_it_starts_a_simulator(tmp_path: Path, how: str) -> None:
    if how.startswith("-m"):
        code = "import runpy, sys\nsys.argv[0] = 'bench_fallback'\nrunpy.run_module('altguard_tools.bench_fallback', run_name='__main__')"
        prog = "bench_fallback"
    else:
        code = "import sys\nfrom altguard_tools.launch import bench_fallback\nsys.exit(bench_fallback())"
        prog = "bench_fallback"
    line = one_line(run_blocked(code, "numpy,scipy", "--out", str(tmp_path / "out")))
    assert line == f"{prog}: numpy is not installed: install the 'sim' extra (pip install 'altguard[sim]')"
    assert not (tmp_path / "out").exists()


@pytest.mark.io
def test_python_m_sim_vehicle_says_so_too() -> None:
    line = one_line(run_blocked("import runpy\nrunpy.run_module('sim_vehicle', run_name='__main__')", "numpy"))
    assert line.startswith("sim-vehicle: numpy is not installed") and "altguard[sim]" in line


def test_a_module_of_no_extra_keeps_its_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    def broken() -> int:
        import altguard_no_such_module  # type: ignore[import-not-found]  # noqa: F401
        return 0

    with pytest.raises(ModuleNotFoundError):
        launch.run("altguard-x", broken)
    assert capsys.readouterr().err == ""


def test_a_lazy_import_while_running_is_caught_too(capsys: pytest.CaptureFixture[str]) -> None:
    def scheduler() -> int:
        raise ModuleNotFoundError("No module named 'distributed'", name="distributed")

    assert launch.run("altguard-campaign", scheduler) == 2
    assert capsys.readouterr().err == ("altguard-campaign: distributed is not installed: install the 'campaign' "
                                       "extra (pip install 'altguard[campaign]')\n")


@pytest.mark.io
def test_the_installed_console_script_says_so(tmp_path: Path) -> None:
    """The script pip wrote (if it is this checkout's: an editable install refreshed since the launchers)."""
    exe = Path(sys.executable).parent / "altguard-plot"
    if not exe.exists() or "launch" not in exe.read_text(encoding="utf-8", errors="replace"):
        pytest.skip("no altguard-plot script written from this pyproject.toml (reinstall: pip install -e .)")
    code = f"import runpy, sys\nsys.argv = [{str(exe)!r}, {str(tmp_path)!r}]\nrunpy.run_path({str(exe)!r}, run_name='__main__')"
    line = one_line(run_blocked(code, "matplotlib"))
    assert line == "altguard-plot: matplotlib is not installed: install the 'plot' extra (pip install 'altguard[plot]')"


# ------------------------------------------------------------------------------------------ --param-file

@pytest.mark.io
def test_a_broken_param_file_is_one_line_naming_the_file_and_the_line(tmp_path: Path) -> None:
    p = tmp_path / "params.yaml"
    p.write_text("safety:\n  ceiling_height_m: 8.0\n  alpha: [1, 2\ngateway:\n  fallback: hold\n")
    r = subprocess.run([sys.executable, "-m", "gateway.cli", "--param-file", str(p), "--vehicle", "udpin:127.0.0.1:0",
                        "--gcs", "udpin:127.0.0.1:0"], capture_output=True, text=True, timeout=60)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"gateway: bad config: {p}: not valid YAML at line "), lines[0]
    p.write_text("safety:\n  ceiling_height_m: 8.0\n  ceiling_height_m: 9.0\n")
    r = subprocess.run([sys.executable, "-m", "gateway.cli", "--param-file", str(p), "--print-config"],
                       capture_output=True, text=True, timeout=60)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and str(p) in lines[0] and "line 3" in lines[0], r.stderr


@pytest.mark.io
@pytest.mark.parametrize("blocked, args, module, extra, tail", [
    ("matplotlib", (), "matplotlib", "plot", " or pass --no-plots"),
    ("dask,distributed", ("--scheduler", "tcp://127.0.0.1:1", "--no-plots"), "distributed", "campaign", ""),
])
def test_the_campaign_says_what_it_will_need_before_it_flies(tmp_path: Path, blocked: str, args: tuple[str, ...],
                                                            module: str, extra: str, tail: str) -> None:
    out = tmp_path / "out"
    line = one_line(run_script("altguard-campaign", blocked, "--scenarios", "2", "--out", str(out), *args))
    assert line == (f"altguard-campaign: {module} is not installed: install the {extra!r} extra "
                    f"(pip install 'altguard[{extra}]')" + tail)
    assert not out.exists()
