"""Smoke test of tools/bench_router.py: a tiny run (socket copy and gateway, 0.2 s per run, saturation at 40k
msg/s only) must produce well-formed results, and the gateway must have forwarded the guarded
SET_ATTITUDE_TARGET frames after judging them (thrust 0.5 arriving unchanged). No timing is asserted."""

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.io
def test_bench_router_smoke(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "bench_router.py"), "--quick",
                           "--only", "copy,gateway", "--duration", "0.2", "--json", str(out)],
                          capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| gateway | g->v |" in proc.stdout and "### Saturation" in proc.stdout
    doc = json.loads(out.read_text())
    fws = doc["summary"]["forwarders"]
    assert set(fws) == {"copy", "gateway"}
    for name, f in fws.items():
        for key in ("v->g 100", "v->g 1000", "g->v 100", "g->v 1000"):
            x = f["latency"][key]
            assert x["received"] > 0, (name, key)
            assert 0 < x["p50_us"] <= x["p99_us"], (name, key)
            assert 0.0 <= x["loss"] <= 1.0
            assert x["p50_x_copy"] is not None and math.isfinite(x["p50_x_copy"])
        sat = f["saturation"]["40000"]
        assert sat["delivered"] > 0 and 0.0 <= sat["loss"] <= 1.0
    assert fws["copy"]["latency"]["v->g 1000"]["p50_x_copy"] == 1.0
    for name, f in fws.items():              # router CPU per telemetry frame, at 1 and 2 kHz
        for key in ("v->g 1000", "v->g 2000"):
            x = f["latency"][key]
            assert x["forwarded"] > 0 and x["cpu_us_per_frame"] > 0 and x["cpu_pct"] > 0, (name, key)
        assert "g->v 2000" not in f["latency"]
    assert fws["gateway"]["latency"]["v->g 1000"]["cpu_x_copy"] > 0
    assert "### Router CPU per telemetry frame" in proc.stdout
    targets = doc["summary"]["targets"]["gateway"]
    assert targets["telemetry CPU/frame at 1 kHz <= 1.5 x mavlink-router"]["met"] is None   # not in this run
    assert isinstance(targets["telemetry CPU/frame at 2 kHz <= copy"]["met"], bool)
    for key in ("g->v 100", "g->v 1000"):
        g = fws["gateway"]["latency"][key]
        # judged and forwarded: the thrust decoded at the vehicle side is the 0.5 that was sent, or limited (the
        # frame numbers double as time_boot_ms, which the default safety profile reads as the vehicle's clock
        # and so judges some frames at a worst-case telemetry age)
        assert g["unchanged"] > 0, g
        assert g["unchanged"] + g["rewritten"] == g["received"]
    counters = fws["gateway"]["gateway_counters"]
    if counters is not None:          # the gateway's status line, when its format is the expected one
        assert counters["decisions"] >= fws["gateway"]["latency"]["g->v 1000"]["unchanged"]
    assert doc["per_repeat"]["gateway"]["latency"]["g->v 1000"][0]["sent"] > 0
    costs = doc["meta"]["gateway_costs"]                 # reported, not judged
    assert costs["import_cli_cpu_s"] > 0 and costs["tlog_record_cpu_us"] > 0
    assert "Gateway CPU costs: `import gateway.cli`" in proc.stdout


MAVLINK_ROUTERD = os.environ.get("ALTGUARD_BENCH_MAVLINK_ROUTERD") or shutil.which("mavlink-routerd")


@pytest.mark.io
@pytest.mark.skipif(not MAVLINK_ROUTERD or not os.access(MAVLINK_ROUTERD, os.X_OK),
                    reason="no mavlink-routerd (built by hand; ALTGUARD_BENCH_MAVLINK_ROUTERD=PATH)")
def test_bench_router_with_mavlink_router(tmp_path):
    """mavlink-routerd (given as the bench is given it) forwards both ways and has its CPU per frame."""
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "bench_router.py"), "--quick", "--no-saturation",
                           "--only", "copy,mavlink-router", "--duration", "0.2", "--json", str(out),
                           "--mavlink-routerd", MAVLINK_ROUTERD],
                          capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    fws = json.loads(out.read_text())["summary"]["forwarders"]
    mr = fws["mavlink-router"]["latency"]
    for key in ("v->g 100", "v->g 1000", "v->g 2000", "g->v 100", "g->v 1000"):
        assert mr[key]["received"] > 0 and mr[key]["forwarded"] > 0, key
    assert mr["g->v 1000"]["unchanged"] > 0 and mr["g->v 1000"]["rewritten"] == 0      # passed untouched
    assert mr["v->g 1000"]["cpu_us_per_frame"] > 0
    assert fws["copy"]["latency"]["v->g 1000"]["cpu_x_mavlink_router"] > 0

