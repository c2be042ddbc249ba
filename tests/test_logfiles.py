"""gateway.logfiles: the logs: settings, the size cap and rotation, free space, armed only, the stop on the
first disk error (one notice, records dropped and counted), pruning old runs; the flight log obeys them."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gateway.guards.attitude import Decision
from gateway.flightlog import FlightLog
from gateway.logfiles import MB, LogControl, LogSettings, RotatingFile
from gateway.safety.config import ConfigError
from fakes import FakeClock


class FreeSpace:
    def __init__(self, free: int) -> None:
        self.free = free

    def __call__(self, _path: Path) -> int:
        return self.free


@pytest.mark.parametrize("data, key", [({"max_log_mb": 0}, "logs.max_log_mb"), ({"keep_logs": -1}, "logs.keep_logs"),
                                       ({"keep_logs": 2.5}, "logs.keep_logs"),
                                       ({"min_free_mb": "x"}, "logs.min_free_mb"),
                                       ({"armed_only": "yes"}, "logs.armed_only"), ({"max_log": 3}, "logs.max_log")])
def test_bad_settings_name_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as e:
        LogSettings.from_dict(data)
    assert e.value.key == key


def test_a_file_at_the_cap_moves_to_old_and_begins_again_with_its_header(tmp_path: Path) -> None:
    control = LogControl(tmp_path, LogSettings(max_log_mb=0.01, min_free_mb=0.0))        # 10 kB
    f = RotatingFile(tmp_path / "gateway-flight-20260101-000000.csv", control, b"a,b\r\n")
    chunk = b"1,2\r\n" * 1200                                                              # 6 kB
    for _ in range(5):
        assert f.write(chunk)
    f.close()
    current = (tmp_path / "gateway-flight-20260101-000000.csv").read_bytes()
    old = (tmp_path / "gateway-flight-20260101-000000.csv.old").read_bytes()
    assert f.rotations == 4
    assert current.startswith(b"a,b\r\n1,2") and old.startswith(b"a,b\r\n1,2")
    assert len(current) <= 0.01 * MB and len(old) <= 0.01 * MB


def test_low_free_space_stops_logging_once_with_one_notice(tmp_path: Path) -> None:
    free, clock = FreeSpace(500 * MB), FakeClock()
    control = LogControl(tmp_path, LogSettings(min_free_mb=100.0), free_bytes=free, clock=clock)
    f = RotatingFile(tmp_path / "gateway-x.tlog", control)
    assert f.write(b"x" * 100)
    free.free = 50 * MB
    assert f.write(b"x" * 100)                       # free space is looked at once a second
    clock.t += 1.0
    assert not f.write(b"x" * 100)
    assert control.stopped and "less than 100 MB free" in control.stopped
    assert control.tick(False) == f"logging stopped: {control.stopped}"
    assert control.tick(False) is None                    # once
    free.free = 500 * MB
    clock.t += 5.0
    assert not f.write(b"x") and not control.recording()   # for good
    assert control.status().startswith("LOG STOPPED: less than 100 MB free")
    assert (tmp_path / "gateway-x.tlog").stat().st_size == 200


def test_a_disk_error_stops_every_writer_and_later_records_are_counted(tmp_path: Path) -> None:
    control = LogControl(tmp_path, LogSettings(min_free_mb=0.0))
    control.fail(OSError(28, "No space left on device"))
    assert control.error is not None and control.error.errno == 28
    assert control.take_notice() == f"logging stopped: No space left on device in {tmp_path}"
    log = FlightLog(tmp_path / "gateway-flight-20260101-000000.csv", flush_interval=10.0, control=control)
    d = Decision(t=1.0, z=-1.0, vz=0.0, h=1.0, nominal=0.5, filtered=0.5, active=False, infeasible=False,
                 fallback=False, reemitted=False, reason="", hover=0.4)
    for _ in range(1000):
        log.record(d)
    log.close()
    assert (log.rows_written, log.dropped) == (0, 1000) and control.dropped == 1000


def test_armed_only_records_while_armed(tmp_path: Path) -> None:
    control = LogControl(tmp_path, LogSettings(armed_only=True, min_free_mb=0.0))
    assert not control.recording() and control.status() == "log waiting for arming"
    control.tick(True)
    assert control.recording() and control.status() == "log on"
    control.tick(False)
    assert not control.recording() and control.dropped == 2


def test_the_flight_log_queue_is_bounded(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "gateway-flight-20260101-000000.csv", flush_interval=60.0,
                    control=LogControl(tmp_path, LogSettings(min_free_mb=0.0)), max_pending=100)
    d = Decision(t=1.0, z=-1.0, vz=0.0, h=math.nan, nominal=0.5, filtered=0.5, active=False, infeasible=False,
                 fallback=False, reemitted=False, reason="", hover=0.4)
    for _ in range(250):
        log.record(d)
    log.close()
    assert (log.rows_written, log.dropped) == (100, 150)
    assert len(log.path.read_text().splitlines()) == 101


def test_prune_keeps_the_newest_runs_and_nothing_else_is_touched(tmp_path: Path) -> None:
    stamps = [f"2026010{i}-120000" for i in range(1, 6)]
    for s in stamps:
        for name in (f"gateway-flight-{s}.csv", f"gateway-guards-{s}.csv", f"gateway-{s}.tlog",
                     f"gateway-{s}.tlog.old"):
            (tmp_path / name).write_text("x")
    (tmp_path / "params.yaml").write_text("safety: {}\n")
    (tmp_path / "notes.csv").write_text("mine")
    removed = LogControl(tmp_path, LogSettings(keep_logs=2)).prune()
    assert len(removed) == 12
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(["params.yaml", "notes.csv"] + [n for s in stamps[-2:] for n in (
        f"gateway-flight-{s}.csv", f"gateway-guards-{s}.csv", f"gateway-{s}.tlog", f"gateway-{s}.tlog.old")])
    assert LogControl(tmp_path, LogSettings(keep_logs=0)).prune() == []


def test_prune_never_deletes_the_current_run_even_when_older_runs_carry_later_stamps(tmp_path: Path) -> None:
    for s in ("20300101-120000", "20300102-120000"):          # recorded while the clock was ahead
        (tmp_path / f"gateway-flight-{s}.csv").write_text("x")
        (tmp_path / f"gateway-{s}.tlog").write_text("x")
    current = [tmp_path / "gateway-flight-20260101-120000.csv", tmp_path / "gateway-guards-20260101-120001.csv"]
    for p in current:
        p.write_text("now")
    removed = LogControl(tmp_path, LogSettings(keep_logs=2)).prune(current=current)
    assert sorted(p.name for p in removed) == ["gateway-20300101-120000.tlog", "gateway-flight-20300101-120000.csv"]
    assert all(p.exists() for p in current)                   # both stamps of the run being recorded
    assert (tmp_path / "gateway-flight-20300102-120000.csv").exists()
    removed = LogControl(tmp_path, LogSettings(keep_logs=1)).prune(current=current)
    assert sorted(p.name for p in removed) == ["gateway-20300102-120000.tlog", "gateway-flight-20300102-120000.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in current)
