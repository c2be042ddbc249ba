"""gateway.mavlink.tlog: MAVProxy-format telemetry log, written in batches, read back by pymavlink and mavlogdump."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mav1
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gateway.mavlink import signing
from gateway.mavlink.tlog import TlogWriter
from tests.support import wait_until

T0 = 1_700_000_000.25


def _sample_frames() -> list[tuple[str, bytes]]:
    """(type, frame) from pymavlink: MAVLink 1 and 2, truncated v2 payloads, a signed v2 frame."""
    v1 = mav1.MAVLink(None, srcSystem=1, srcComponent=1)
    v2 = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    out = [
        ("HEARTBEAT", mav1.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(v1)),
        ("ATTITUDE", mav1.MAVLink_attitude_message(1000, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0).pack(v1)),
        ("SET_ATTITUDE_TARGET",
         mav2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.55).pack(v2)),
        ("PARAM_REQUEST_LIST", mav2.MAVLink_param_request_list_message(1, 0).pack(v2)),
        ("STATUSTEXT", mav2.MAVLink_statustext_message(4, b"altguard: hello", 0, 0).pack(v2)),
    ]
    own = mav2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav2.MAVLink(None, 1, 191))
    out.append(("HEARTBEAT", signing.sign(own, b"k" * 32, 0, 1)))
    return out


def test_file_layout_is_big_endian_usec_then_raw_frame(tmp_path: Path) -> None:
    sample = _sample_frames()
    path = tmp_path / "logs" / "routed.tlog"
    with TlogWriter(path) as w:
        for i, (_name, f) in enumerate(sample):
            w.record(f, t=T0 + i)
    data = path.read_bytes()
    pos = 0
    for i, (_name, f) in enumerate(sample):
        (usec,) = struct.unpack_from(">Q", data, pos)
        assert usec == int((T0 + i) * 1e6)
        assert data[pos + 8:pos + 8 + len(f)] == f
        pos += 8 + len(f)
    assert pos == len(data) == w.bytes_written
    assert w.frames_written == len(sample) and w.dropped == 0


def test_pymavlink_reads_back_every_frame_with_its_time(tmp_path: Path) -> None:
    sample = _sample_frames()
    path = tmp_path / "routed.tlog"
    with TlogWriter(path) as w:
        for i, (_name, f) in enumerate(sample):
            w.record(f, t=T0 + i)
    log = mavutil.mavlink_connection(str(path))
    got = []
    while (m := log.recv_match()) is not None:
        got.append((m.get_type(), m.get_srcSystem(), m.get_srcComponent(), round(m._timestamp, 6)))
    assert [g[0] for g in got] == [name for name, _f in sample]
    assert [g[3] for g in got] == [round(T0 + i, 6) for i in range(len(sample))]
    assert got[0][1:3] == (1, 1) and got[2][1:3] == (255, 190) and got[-1][1:3] == (1, 191)


@pytest.mark.io
def test_mavlogdump_lists_mavlink1_and_mavlink2_frames(tmp_path: Path) -> None:
    sample = _sample_frames()
    path = tmp_path / "routed.tlog"
    with TlogWriter(path) as w:
        for i, (_name, f) in enumerate(sample):
            w.record(f, t=T0 + i)
    env = {**os.environ, "MAVLINK20": "1"}
    r = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--format", "json", str(path)],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    assert [row["meta"]["type"] for row in rows] == [name for name, _f in sample]
    assert [row["meta"]["timestamp"] for row in rows] == [T0 + i for i in range(len(sample))]
    assert rows[2]["data"]["thrust"] == struct.unpack("<f", struct.pack("<f", 0.55))[0]
    assert rows[4]["data"]["text"] == "altguard: hello"

    r = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", str(path)],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("HEARTBEAT {") == 2 and "SET_ATTITUDE_TARGET {" in r.stdout


def test_writer_thread_flushes_without_close(tmp_path: Path) -> None:
    path = tmp_path / "routed.tlog"
    w = TlogWriter(path, flush_interval=0.05)
    try:
        f = _sample_frames()[2][1]
        w.record(f)
        before = time.time()
        wait_until(lambda: path.stat().st_size == 8 + len(f), timeout=10.0, what="background flush")
        (usec,) = struct.unpack(">Q", path.read_bytes()[:8])
        assert abs(usec / 1e6 - before) < 10.0           # stamped with the wall clock by default
    finally:
        w.close()


def test_concurrent_records_all_written_in_order(tmp_path: Path) -> None:
    path = tmp_path / "routed.tlog"
    f = _sample_frames()[3][1]
    n = 20_000
    w = TlogWriter(path, flush_interval=0.001)

    def produce() -> None:
        for i in range(n):
            w.record(f, t=T0 + i * 1e-3)

    t = threading.Thread(target=produce)
    t.start()
    t.join(timeout=60)
    w.close()
    data = path.read_bytes()
    size = 8 + len(f)
    assert w.frames_written == n and len(data) == n * size
    stamps = [struct.unpack_from(">Q", data, i * size)[0] for i in range(n)]
    assert stamps == sorted(stamps) and stamps[-1] == int((T0 + (n - 1) * 1e-3) * 1e6)


def test_a_hundred_thousand_records_are_all_written(tmp_path: Path) -> None:
    """The cost of one record is a benchmark figure (altguard-bench-router reports it), not asserted here."""
    w = TlogWriter(tmp_path / "routed.tlog", flush_interval=10.0)
    f = _sample_frames()[2][1]
    for _ in range(100_000):
        w.record(f)
    w.close()
    assert w.frames_written == 100_000


def test_overflow_and_after_close_are_dropped_not_raised(tmp_path: Path) -> None:
    w = TlogWriter(tmp_path / "routed.tlog", flush_interval=10.0, max_pending=3)
    f = _sample_frames()[0][1]
    for _ in range(5):
        w.record(f)
    w.close()
    w.close()                                             # idempotent
    w.record(f)
    assert (w.frames_written, w.dropped) == (3, 3)


def test_disk_error_is_kept_and_counted(tmp_path: Path) -> None:
    class Broken:
        closed = False

        def write(self, data: bytes) -> int:
            raise OSError(28, "No space left on device")

        def flush(self) -> None:
            pass

        def close(self) -> None:
            self.closed = True

    w = TlogWriter(tmp_path / "routed.tlog", flush_interval=10.0)
    real = w._file
    w._file = Broken()
    f = _sample_frames()[0][1]
    w.record(f)
    w.flush()
    w.record(f)
    w.close()
    real.close()
    assert w.error is not None and w.error.errno == 28
    assert (w.frames_written, w.dropped) == (0, 2)


@pytest.mark.io
def test_router_feeds_its_vehicle_sink_both_ways_and_nothing_between_gcss(tmp_path: Path) -> None:
    """The tlog is a router sink: frames read from the vehicle, forwarded to it (untargeted and targeted)
    and the gateway's own frames to it are recorded; GCS-to-GCS-only traffic is not."""
    from tests.test_router import Harness, command_long, hb, system_time
    h = Harness(n_gcs=2)
    path = tmp_path / "sink.tlog"
    with TlogWriter(path) as w:
        h.router.add_sink(w)
        h.start()
        try:
            v = h.client(h.vehicle_link, 1)
            a = h.client(h.gcs_links[0], 200)
            b = h.client(h.gcs_links[1], 201)
            v.recv_until(hb(201))
            untargeted, targeted, own = system_time(200, 1), command_long(200, 1), system_time(250, 2)
            a.send(untargeted, targeted)
            v.recv_until(targeted)
            between_gcss = command_long(200, 201)             # targeted at the other GCS only
            a.send(between_gcss)
            b.recv_until(between_gcss)
            h.router.call_soon(lambda: h.router.send_to_vehicle(own))
            v.recv_until(own)
            telemetry = system_time(1, 3)
            v.send(telemetry)
            a.recv_until(telemetry)
        finally:
            h.close()
    log = mavutil.mavlink_connection(str(path))
    recorded = []
    while (m := log.recv_match()) is not None:
        recorded.append(bytes(m.get_msgbuf()))
    for frame in (hb(1), untargeted, targeted, own, telemetry):
        assert frame in recorded
    assert between_gcss not in recorded and hb(201) in recorded     # the heartbeat went to the vehicle too


@pytest.mark.io
def test_the_router_sink_sees_every_frame_with_its_disposition() -> None:
    """One recording path: the router's sink gets the vehicle's reads, GCS frames forwarded as they came or
    rewritten (with the original), GCS frames a guard kept (consumed), and own frames to either side, a frame
    sent to both recorded once."""
    from gateway.mavlink import frames as F
    from gateway.mavlink.router import Disposition
    from tests.test_router import Harness, hb, system_time

    class Sink:
        def __init__(self) -> None:
            self.seen: list[tuple[Disposition, bytes, bytes | None]] = []

        def record_batch(self, raws, t=None) -> None:
            self.seen.extend((Disposition.FORWARDED, r[0], None) for r in raws)

        def record_frame(self, frame: bytes, disposition: Disposition, original: bytes | None = None) -> None:
            self.seen.append((disposition, frame, original))

    rewritten_marker = system_time(250, 9)

    def guard(link, header, frame: bytes) -> bytes | None:        # SYSTEM_TIME: 7 dropped, 8 rewritten
        n = F.full_payload(frame, header)[8]
        if n == 7:
            return None
        return rewritten_marker if n == 8 else frame

    sink = Sink()
    h = Harness(n_gcs=1)
    h.router.add_sink(sink)
    h.router.add_guard(2, guard)
    h.start()
    try:
        v = h.client(h.vehicle_link, 1)
        a = h.client(h.gcs_links[0], 200)
        kept, consumed, changed = system_time(200, 1), system_time(200, 7), system_time(200, 8)
        a.send(kept, consumed, changed)
        v.recv_until(rewritten_marker)
        both = hb(250, 5)
        h.router.call_soon(lambda: (h.router.send_to_gcs(both), h.router.send_to_vehicle(both)))
        v.recv_until(both)
        telemetry = system_time(1, 3)
        v.send(telemetry)
        a.recv_until(telemetry)
    finally:
        h.close()
    seen = sink.seen
    assert (Disposition.FORWARDED, kept, None) in seen
    assert (Disposition.CONSUMED, consumed, None) in seen
    assert (Disposition.REWRITTEN, rewritten_marker, changed) in seen
    assert seen.count((Disposition.OWN, both, None)) == 1
    assert (Disposition.FORWARDED, telemetry, None) in seen and (Disposition.FORWARDED, hb(1), None) in seen
