"""Smoke test of tools/bench_filter.py: a tiny run must time every case (the closed form, OSQP set up
lazily, the kernels, the braking fallback while stale, the command window's sweep in each build, one
judgement in the gateway) and write them as JSON. No timing is asserted."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.safety.prediction import PRIOR_IMPL

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.io
def test_bench_filter_smoke(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "bench_filter.py"), "--n", "200", "--repeats", "1",
                           "--json", str(out)], capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads(out.read_text())
    cases = {(r["case"], r["states"]) for r in rows}
    assert ("kernel: OSQP via the public update()/solve()", "random") in cases
    assert ("fallback: braking, 2000 Hz, allowance 200 ms", "stale") in cases
    assert len(cases) == len(rows)
    filter_rows = [r for r in rows if not r["case"].startswith(("window:", "judge:"))]
    assert len(filter_rows) == 2 * (7 + (2 if PRIOR_IMPL == "compiled" else 0)) + 6   # + the Python filter rows
    assert ("filter(): shipped profile, with prior" + (", compiled" if PRIOR_IMPL == "compiled" else ""),
            "flight") in cases
    windows = {r["case"] for r in rows if r["case"].startswith("window:")}
    python_windows = {f"window: prior, Python, horizon {ms} ms" for ms in (80, 280)}
    compiled_windows = {f"window: prior, compiled, horizon {ms} ms" for ms in (80, 280)}
    assert windows == python_windows | (compiled_windows if PRIOR_IMPL == "compiled" else set())
    assert sum(r["case"].startswith("judge: SET_ATTITUDE_TARGET") for r in rows) == 2
    assert all(0 < r["p50_us"] <= r["p99_us"] and r["decisions_per_s"] > 0 for r in rows)
