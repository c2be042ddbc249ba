"""tools/plot_flight.py on a synthetic gateway log directory (flight CSV, tlog, simulator truth log): the
PNGs exist, decode, are not blank; the tlog reader and the time alignment; a directory without logs."""

from __future__ import annotations

import csv
import math
import os
import struct
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from gateway.flightlog import COLUMNS  # noqa: E402
from gateway.mavlink.frames import build_frame  # noqa: E402
from gateway.mavlink.tlog import TlogWriter  # noqa: E402

from altguard_tools import plot_flight  # noqa: E402

T0 = 1_800_000_000.0          # Unix time of the synthetic flight's start
SIM_START_S = 12.0            # simulator time at T0 (its clock starts earlier)


def height(t: float) -> float:
    return 9.0 * (1.0 - math.exp(-t / 2.0))


def make_log_dir(tmp_path: Path) -> Path:
    log_dir = tmp_path / "flight-gateway"
    log_dir.mkdir()
    with TlogWriter(log_dir / "gateway-20260101-000000.tlog") as tlog:
        seq = 0
        for k in range(500):                                        # 10 s at 50 Hz
            t = k * 0.02
            hb = struct.pack("<IBBBBB", 6 << 16, 2, 12, 129, 4, 3)
            pos = struct.pack("<Iffffff", int((SIM_START_S + t) * 1000), 0, 0, -height(t), 0, 0, 0)
            sat = struct.pack("<I4f3ffBBB", 0, 1, 0, 0, 0, 0, 0, 0, 0.9, 1, 1, 7)
            frames = [build_frame(32, pos, 1, 1, seq), build_frame(82, sat, 245, 190, seq)]
            if k % 50 == 0:
                frames += [build_frame(0, hb, 1, 1, seq), build_frame(0, hb[:5] + b"\x03", 1, 191, seq)]
            if t > 3.0 and k % 2 == 0:
                frames.append(build_frame(82, sat, 1, 191, seq))        # re-emitted by the gateway
            tlog.record_many(frames, T0 + t + 0.002)
            seq = (seq + 1) & 0xFF
    with open(log_dir / "gateway-flight-20260101-000000.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for k in range(500):
            t = k * 0.02
            z = -height(t)
            active = t > 3.0
            fallback = t < 0.3
            ceiling = 10.0 if t < 6.0 else 8.0
            h = (z + ceiling) ** 2 - 1.0
            filtered = 0.4 if active else 0.9
            w.writerow([f"{T0 + t:.6f}", z, 0.0, h, 0.9, filtered, int(active or fallback), 0, int(fallback), 0,
                        "ceiling" if active else "", 0.4, 0.41 if t > 5 else math.nan, ceiling, ceiling - 1.0,
                        "thrust"])
    with open(log_dir / "gateway-guards-20260101-000000.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "source", "field", "action", "nominal", "sent", "reemitted", "reason"])
        w.writerow([T0 + 1.0, "NAV_TAKEOFF", "param7", "pass", 3, 3, 0, ""])
        w.writerow([T0 + 7.0, "SPT_LOCAL f1", "z", "clamp", -12, -8.5, 0, "ceiling"])
    with open(tmp_path / "flight-truth.csv", "w", newline="") as f:               # beside the log dir
        w = csv.writer(f)
        w.writerow(["t", "x", "y", "z"])
        for k in range(1000):
            t = k * 0.01
            w.writerow([SIM_START_S + t, 0, 0, -height(t)])
    return log_dir


@pytest.mark.slow
def test_plots_exist_decode_and_are_not_blank(tmp_path: Path) -> None:
    log_dir = make_log_dir(tmp_path)
    assert plot_flight.find_truth_log(log_dir) == tmp_path / "flight-truth.csv"
    flight, _tlog = plot_flight.pick_run(log_dir)
    assert plot_flight.read_guard_events(log_dir, flight) == {"clamp": [pytest.approx(T0 + 7.0)]}
    pngs = plot_flight.plot_log_dir(log_dir)
    assert [p.name for p in pngs] == ["flight.png", "link_rates.png"]
    for p in pngs:
        assert p.parent == log_dir / "plots" and p.stat().st_size > 30_000
        img = mpimg.imread(p)
        assert img.shape[0] > 500 and img.shape[1] > 800
        rgb = img[..., :3]
        assert float(np.std(rgb)) > 0.05                           # not a blank canvas
        assert (rgb.reshape(-1, 3).round(1) != 1.0).any(axis=1).mean() > 0.05   # plenty of non-white pixels


def test_tlog_reader_and_alignment(tmp_path: Path) -> None:
    log = plot_flight.read_tlog(next(make_log_dir(tmp_path).glob("*.tlog")))
    assert log.vehicle == (1, 1) and len(log.positions) == 500
    reemitted = sum(1 for k in range(500) if k * 0.02 > 3.0 and k % 2 == 0)
    assert log.msgid.count(82) == 500 + reemitted and log.src.count((1, 191)) == 10 + reemitted
    offset = min(t - boot / 1000.0 for t, boot, _z in log.positions)
    assert offset == pytest.approx(T0 - SIM_START_S + 0.002, abs=1e-3)


@pytest.mark.slow
def test_cli_writes_to_out_and_fails_cleanly_on_an_empty_directory(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    log_dir = make_log_dir(tmp_path)
    assert plot_flight.main([str(log_dir), "--out", str(tmp_path / "pngs")]) == 0
    assert sorted(p.name for p in (tmp_path / "pngs").iterdir()) == ["flight.png", "link_rates.png"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert plot_flight.main([str(empty)]) == 2
    assert "no gateway-flight" in capsys.readouterr().err


def test_stream_rate_rewrites_are_drawn_as_such_not_as_clamps(tmp_path: Path) -> None:
    log_dir = make_log_dir(tmp_path)
    with open(log_dir / "gateway-guards-20260101-000000.csv", "a", newline="") as f:
        w = csv.writer(f)
        w.writerow([T0 + 2.0, "REQUEST_DATA_STREAM", "req_message_rate", "clamp", 0, 50, 0, "POSITION carries ..."])
        w.writerow([T0 + 2.5, "SET_MESSAGE_INTERVAL", "param2", "clamp", -1, 20000, 0, "ATTITUDE: disable"])
        w.writerow([T0 + 2.6, "SET_MESSAGE_INTERVAL (INT)", "param2", "clamp", 0, 20000, 0, "ATTITUDE: default"])
        w.writerow([T0 + 3.0, "REQUEST_DATA_STREAM", "req_stream_id", "deny", 32, math.nan, 0, "would stop"])
        w.writerow([T0 + 4.0, "NAV_TAKEOFF", "param7", "clamp", 30, 8, 0, "ceiling"])
    flight, _tlog = plot_flight.pick_run(log_dir)
    events = plot_flight.read_guard_events(log_dir, flight)
    assert {k: len(v) for k, v in events.items()} == {"clamp": 2, "stream-rate rewrite": 3, "stream-rate deny": 1}
    fig = plot_flight.log_dir_figures(log_dir)["flight.png"]
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "setpoint/command guard: clamp (2)" in labels
    assert "stream-rate guard: rewrite (3)" in labels and "stream-rate guard: deny (1)" in labels
    plot_flight.plt.close(fig)
