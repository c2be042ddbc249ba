"""The logic of tools/bench_router.py without a socket or a process: its frames (checked against pymavlink's
parser), the time_boot_ms stamps, the CPU bookkeeping, the medians and ratios, the issue-19 targets and the
report, the mavlink-router configuration and the choice of forwarders. No timing is asserted."""

import math
import os
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from altguard_tools import bench_router as b

NAN = float("nan")


def decode(data: bytes):
    parser = mav.MAVLink(None)
    msgs = parser.parse_buffer(data)
    assert msgs and len(msgs) == 1, data.hex()
    return msgs[0]


# ------------------------------------------------------------------------------------------ frames
@pytest.mark.parametrize("stamp, i, kind", [(12_340, 2, "ATTITUDE"), (12_345, 3, "LOCAL_POSITION_NED"),
                                            (7_000, None, "ATTITUDE"), (7_001, None, "LOCAL_POSITION_NED")])
def test_telemetry_frames_decode_in_pymavlink_and_carry_their_stamp(stamp, i, kind):
    f = b.telemetry(stamp, i, 1_234)
    m = decode(f)                                   # CRC and CRC_EXTRA as pymavlink checks them
    assert m.get_type() == kind and m.time_boot_ms == stamp and m.get_seq() == 1_234 & 0xFF
    assert (m.get_srcSystem(), m.get_srcComponent()) == (b.VEHICLE_SYSID, b.VEHICLE_COMPID)
    assert b.parse_telemetry(f) == b.frame_key(stamp, 1_234)
    assert b.is_peer_frame(f, to_gcs=True) and not b.is_peer_frame(f, to_gcs=False)


@pytest.mark.parametrize("rate", [1000, 2000])
def test_frames_sharing_a_ms_are_told_apart_by_their_frame_number(rate):
    """The stamps follow real time (several frames a ms at 1 and 2 kHz); (stamp, seq byte) still names
    each frame of a run, and a frame 256 numbers later in the same ms would be the first clash."""
    seqs = b.SeqCounter()
    num, start = seqs.take(3_000), 50_000
    period = int(1e9 / rate)
    stamps = [start + i * period // 1_000_000 for i in range(3_000)]
    assert stamps[-1] - stamps[0] == (3_000 - 1) * 1000 // rate          # real time: 1 ms per ms of schedule
    assert len(set(stamps)) == 3_000 * 1000 // rate                       # frames share a ms at 2 kHz
    keys = [b.parse_telemetry(b.telemetry(st, i, num + i)) for i, st in enumerate(stamps)]
    assert keys == [b.frame_key(st, num + i) for i, st in enumerate(stamps)] and len(set(keys)) == 3_000
    assert b.frame_key(7, 3) != b.frame_key(7, 4) != b.frame_key(8, 3)
    assert b.frame_key(7, 3) == b.frame_key(7, 3 + 256)


def test_boot_clock_is_ms_since_the_vehicle_started_and_runs_start_on_a_whole_ms():
    seqs = b.SeqCounter(start=1_000)
    assert 1_000 <= seqs.boot_ms() < 1_000 + 60_000
    start = seqs.start_ms(100)
    assert start > seqs.boot_ms()                                         # ahead: the frames are prepared first
    t0 = seqs.wait_for(start)
    assert seqs.boot_ms(t0) == start and seqs.boot_ms() >= start
    late = seqs.boot_ms() - 5                                             # preparing overran: start at once
    t1 = seqs.wait_for(late)
    assert seqs.boot_ms(t1) >= late + 5


def test_attitude_target_round_trip_and_other_frames_are_not_probes():
    f = b.attitude_target(4_242)
    m = decode(f)
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.time_boot_ms == 4_242 and m.thrust == b.THRUST
    assert b.parse_attitude_target(f) == (4_242, b.THRUST)
    assert b.is_peer_frame(f, to_gcs=False) and not b.is_peer_frame(f, to_gcs=True)
    assert b.parse_telemetry(f) is None
    hb = b.vehicle_heartbeat(3)
    assert decode(hb).get_type() == "HEARTBEAT" and b.is_vehicle_heartbeat(hb) and b.parse_telemetry(hb) is None
    # the gateway's own frames (component 191 of the vehicle's system) are not frames it delivered
    own = b.frame(b.MSG_ATTITUDE, bytes(28), b.VEHICLE_SYSID, 191, 0)
    assert not b.is_peer_frame(own, to_gcs=True) and b.parse_telemetry(own) is None
    assert not b.is_peer_frame(b"\xfe" + own[1:], to_gcs=True)          # MAVLink 1 magic: not ours


def test_saturation_mix_has_a_heartbeat_every_hundred_frames():
    frames = b.saturation_frames(5_000, 1_000, 300, 40_000)
    kinds = [decode(f).get_type() for f in frames]
    assert [i for i, k in enumerate(kinds) if k == "HEARTBEAT"] == [99, 199, 299]
    assert {b.parse_telemetry(f) for f in frames} - {None} == \
        {b.frame_key(5_000 + i // 40, 1_000 + i) for i in range(300) if i % 100 != 99}
    assert [decode(f).time_boot_ms for f in frames if decode(f).get_type() != "HEARTBEAT"][-1] == 5_000 + 298 // 40
    assert b.saturation_stamp(5_000, 1_000, 0) == 5_000 + 1_000 * 1000 // b.UNPACED_POOL_PER_S


@pytest.mark.parametrize("rate", [50, 100, 1000, 2000, 40_000])
def test_probe_numbers_advance_at_least_at_real_time(rate):
    step = b.stamp_step(rate)
    assert step >= 1 and step * rate >= 1000                             # ms of stamp per s of schedule
    assert b.stamp_step(100) == 10 and b.stamp_step(1000) == 1 and b.stamp_step(2000) == 1


def test_seq_counter_never_reuses_a_number():
    seqs = b.SeqCounter()
    first = seqs.take(10 * 300)
    second = seqs.take(5)
    assert second > first + 10 * 300


def test_percentile():
    vals = sorted(range(1000, 101_000, 1000))          # ns
    assert b.percentile(vals, 0.5) == 51.0 and b.percentile(vals, 0.99) == 100.0
    assert b.percentile([5000], 0.99) == 5.0


# ------------------------------------------------------------------------------------------ CPU
def test_parse_stat_reads_after_the_command_name():
    fields = ["S", "1", "4242", "4242"] + ["0"] * 7 + ["150", "50"] + ["0"] * 30
    sid, cpu = b.parse_stat("4242 (odd) name (x)) " + " ".join(fields))
    assert sid == 4242 and cpu == pytest.approx(200 / b._CLK_TCK)


def test_process_cpu_clock_of_this_process_and_of_none():
    t0 = b.process_cpu_s(os.getpid())
    x = 0
    for i in range(200_000):
        x += i
    t1 = b.process_cpu_s(os.getpid())
    assert t0 is not None and t1 is not None and t1 >= t0 > 0
    assert b.session_cpu_s(os.getsid(0)) is None or b.session_cpu_s(os.getsid(0)) >= 0
    gone = 2 ** 22 + 12_345                            # above pid_max's default: no such process
    assert b.process_cpu_s(gone) is None and b.session_cpu_s(gone) is None


def test_cpu_per_frame_and_share_of_a_core():
    x = b.Latency(80.0, 200.0, 1000, 1000, 0.0, forwarded=1001, cpu_s=0.05, wall_s=1.25)
    assert x.cpu_us_per_frame == pytest.approx(0.05e6 / 1001) and x.cpu_pct == pytest.approx(4.0)
    assert math.isnan(b.Latency(NAN, NAN, 10, 0, 1.0).cpu_us_per_frame)           # nothing delivered, no process
    assert math.isnan(b.Throughput(40_000, 40_000.0, 0.0, 1.0).cpu_us_per_frame)
    assert b.Throughput(40_000, 40_000.0, 40_000.0, 0.0, 60_000, 0.6).cpu_us_per_frame == pytest.approx(10.0)


# -------------------------------------------------------------------------- summary and targets
def lat(p50, cpu_us, p99=None, direction="v->g", unchanged=0):
    n = 1000
    return b.Latency(p50, p99 if p99 is not None else 2 * p50, n, n, 0.0, unchanged=unchanged,
                     forwarded=n, cpu_s=cpu_us * n / 1e6, wall_s=1.0)


def results(per_rep: dict[str, list[tuple[float, float, float]]]) -> dict[str, b.Result]:
    """name -> per repeat (telemetry p50, telemetry CPU us/frame, judged p50): every key of a full run."""
    out = {}
    for name, reps in per_rep.items():
        r = b.Result()
        for p50, cpu, judged in reps:
            for rate in b.RATES:
                r.latency.setdefault(f"v->g {rate}", []).append(lat(p50, cpu))
            for rate in b.GUARDED_RATES:
                r.latency.setdefault(f"g->v {rate}", []).append(lat(judged, cpu, unchanged=1000))
            r.throughput.setdefault("40000", []).append(b.Throughput(40_000, 40_000.0, 40_000.0, 0.0, 60_000, 0.6))
        out[name] = r
    return out


def summary_of(res):
    fws = [b.Forwarder(name, f"{name} note") for name in res]
    return b.summarize(fws, res, b.RATES, (40_000,), {name: None for name in res})


def test_ratios_are_medians_of_the_per_repeat_ratios():
    # copy drifts (load), the gateway drifts with it: the per-repeat ratio is 1.0 each time, the ratio of the
    # medians would be 100 / 80 = 1.25
    res = results({"copy": [(80, 40, 80), (100, 40, 100), (200, 40, 200)],
                   "mavlink-router": [(60, 10, 60), (60, 20, 60), (60, 20, 60)],
                   "gateway": [(200, 30, 110), (100, 60, 120), (80, 40, 260)]})
    res["gateway"].idle_pct = [4.0, 1.0, 2.0]
    s = summary_of(res)
    assert s["forwarders"]["gateway"]["idle_pct"] == 2.0 and math.isnan(s["forwarders"]["copy"]["idle_pct"])
    g = s["forwarders"]["gateway"]["latency"]["v->g 1000"]
    assert g["p50_us"] == 100 and g["p50_x_copy"] == pytest.approx(1.0)
    assert g["cpu_us_per_frame"] == pytest.approx(40.0)
    assert g["cpu_x_copy"] == pytest.approx(1.0)                   # 0.75, 1.5, 1.0
    assert g["cpu_x_mavlink_router"] == pytest.approx(3.0)         # 3.0, 3.0, 2.0
    assert g["cpu_pct"] == pytest.approx(4.0)
    j = s["forwarders"]["gateway"]["latency"]["g->v 1000"]
    assert j["p50_minus_copy_us"] == pytest.approx(30.0)           # +30, +20, +60
    assert s["forwarders"]["copy"]["latency"]["v->g 1000"]["p50_x_copy"] == 1.0
    assert "g->v 2000" not in s["forwarders"]["gateway"]["latency"]
    t = s["targets"]["gateway"]
    assert set(s["targets"]) == {"gateway"}
    assert t["telemetry CPU/frame at 1 kHz <= 1.5 x mavlink-router"]["met"] is False
    assert t["telemetry CPU/frame at 2 kHz <= copy"]["met"] is True
    assert t["telemetry p50 at 1 kHz <= 1.1 x copy"]["met"] is True
    assert t["judged SET_ATTITUDE_TARGET p50 at 1 kHz <= copy + 30 us"]["met"] is True
    assert t["v->g p99 at 2000 Hz <= 1 ms"]["met"] is True
    assert t["40k msg/s telemetry mix, loss < 0.1 %"]["met"] is True
    assert t["guarded frames judged and passed unchanged (thrust 0.5)"]["met"] is True
    assert s["forwarders"]["gateway"]["saturation"]["40000"]["cpu_us_per_frame"] == pytest.approx(10.0)


def test_without_mavlink_router_its_targets_are_not_judged():
    res = results({"copy": [(80, 40, 80)], "gateway-python": [(90, 100, 2000)]})
    s = summary_of(res)
    t = s["targets"]["gateway-python"]
    assert t["telemetry CPU/frame at 1 kHz <= 1.5 x mavlink-router"]["met"] is None
    assert t["telemetry CPU/frame at 1 kHz <= copy"]["met"] is False
    assert t["g->v p99 at 1000 Hz <= 1 ms"]["met"] is False
    text = b.report(s, b.RATES, (40_000,), {"repeats": 1, "started": "now", "cpus": 2, "load_start": "0",
                                           "load_end": "0", "duration_s": 1.0, "elapsed_s": 1.0,
                                           "skipped": ["mavlink-router skipped: no mavlink-routerd"]})
    assert "### Router CPU per telemetry frame" in text and "| copy | 40.0 | 4.0 | - | 1.00 |" in text
    assert "| telemetry CPU/frame at 1 kHz <= 1.5 x mavlink-router | - (n/a) |" in text
    assert "| judged SET_ATTITUDE_TARGET p50 at 1 kHz <= copy + 30 us | +1,920 us (**NO**) |" in text
    assert "- skipped: mavlink-router skipped: no mavlink-routerd" in text
    doc = b.jsonable(s)
    assert doc["targets"]["gateway-python"]["telemetry CPU/frame at 1 kHz <= 1.5 x mavlink-router"]["measured"] is None


# ------------------------------------------------------------------------------- forwarders
def test_mavlink_router_configuration(tmp_path):
    conf = b.mavlink_router_conf(14_001, 14_002)
    assert "TcpServerPort=0" in conf
    assert "[UdpEndpoint vehicle]\nMode=Server\nAddress=127.0.0.1\nPort=14001\n" in conf
    assert "[UdpEndpoint gcs]\nMode=Normal\nAddress=127.0.0.1\nPort=14002\n" in conf
    fw = b.MavlinkRouter("/opt/mavlink-routerd")
    argv = fw.argv(14_001, 14_002, tmp_path)
    assert argv == ["/opt/mavlink-routerd", "-c", str(tmp_path / "mavlink-router.conf"),
                    "-d", str(tmp_path / "mavlink-router.d")]
    assert (tmp_path / "mavlink-router.conf").read_text() == conf and (tmp_path / "mavlink-router.d").is_dir()
    assert fw.gcs_out and fw.ports is None


def test_finding_mavlink_routerd(tmp_path, monkeypatch):
    exe = tmp_path / "mavlink-routerd"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    plain = tmp_path / "not-executable"
    plain.write_text("")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv(b.MAVLINK_ROUTERD_ENV, raising=False)
    assert b.find_mavlink_routerd(None) is None
    assert b.find_mavlink_routerd(str(exe)) == str(exe)
    assert b.find_mavlink_routerd(str(plain)) is None
    monkeypatch.setenv(b.MAVLINK_ROUTERD_ENV, str(exe))
    assert b.find_mavlink_routerd(None) == str(exe)
    monkeypatch.setenv(b.MAVLINK_ROUTERD_ENV, "")
    monkeypatch.setenv("PATH", str(tmp_path))
    assert b.find_mavlink_routerd(None) == str(exe)


def test_forwarders_skipped_with_a_line_and_gateways_with_their_data_plane(capsys):
    probes = []

    def probe(root: Path, dataplane):
        probes.append(dataplane)
        return (str(root / "gateway"), "not importable (No module named 'gateway.mavlink._dataplane')", 0,
                "altguard gateway 0.1.0")

    skipped: list[str] = []
    fws = b.make_forwarders(["copy", "mavlink-router", "gateway", "gateway-python", "gateway-compiled"],
                            mavlink_routerd=None, probe=probe, skipped=skipped)
    assert [f.name for f in fws] == ["copy", "gateway", "gateway-python"]
    assert probes == [None, "python", "compiled"]
    assert len(skipped) == 2 and skipped[0].startswith("mavlink-router skipped: no mavlink-routerd")
    assert skipped[1].startswith("gateway-compiled skipped: the compiled data plane is not available")
    err = capsys.readouterr().err
    assert "bench: mavlink-router skipped" in err and "bench: gateway-compiled skipped" in err
    gw = {f.name: f for f in fws}
    assert gw["gateway"].env == {"ALTGUARD_DATAPLANE": None}                   # auto: unset in the child
    assert gw["gateway-python"].env == {"ALTGUARD_DATAPLANE": "python"}
    assert "altguard gateway 0.1.0" in gw["gateway-python"].note
    with_router = b.make_forwarders(["mavlink-router"], mavlink_routerd="/x/mavlink-routerd", probe=probe)
    assert isinstance(with_router[0], b.MavlinkRouter) and with_router[0].binary == "/x/mavlink-routerd"
    with pytest.raises(SystemExit, match="unknown forwarder"):
        b.make_forwarders(["nonesuch"], probe=probe)


def test_a_base_gateway_runs_from_the_base_root_in_the_same_run(tmp_path):
    probes = []

    def probe(root: Path, dataplane):
        probes.append((root, dataplane))
        return (str(root / "gateway"), "importable", 0, "altguard gateway 0.1.0 (data plane compiled)")

    base = tmp_path / "base"
    fws = b.make_forwarders(["gateway-compiled@base", "gateway-compiled"], probe=probe, base_root=base)
    assert [f.name for f in fws] == ["gateway-compiled@base", "gateway-compiled"]
    assert probes == [(base, "compiled"), (b.REPO, "compiled")]
    assert fws[0].root == base and fws[1].root == b.REPO and fws[0].env == {"ALTGUARD_DATAPLANE": "compiled"}
    assert fws[0].ports is None and fws[1].ports is not None        # another tree: its ports are probed
    assert b.gateway_kind("gateway-compiled@base") == "gateway-compiled" and b.gateway_kind("copy") is None
    with pytest.raises(SystemExit, match="unknown forwarder"):
        b.make_forwarders(["gateway@base"], probe=probe)            # no --base-root


def test_compiled_data_plane_is_benched_only_when_it_imports_and_the_gateway_starts():
    assert b.compiled_unavailable(("/g", "importable", 0, "altguard gateway 0.1.0")) is None   # names none
    assert "exits 2" in b.compiled_unavailable(("/g", "importable", 2, "error: ALTGUARD_DATAPLANE"))
    assert "not importable" in b.compiled_unavailable(("/g", "not importable (x)", 0, ""))
    assert b.compiled_unavailable(("/g", "importable", 0, "altguard gateway 0.1.0 (data plane compiled)")) is None
    assert "says" in b.compiled_unavailable(("/g", "importable", 0, "altguard gateway 0.1.0 (data plane python)"))
    assert "says" in b.compiled_unavailable(("/g", "importable", 0, "gateway (data plane error:\nALTGUARD_DATAPLANE)"))


def _mode_change(kind: str, main: float = 4.0, sub: float = 3.0, target=(1, 1)) -> bytes:
    m = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    m.robust_parsing = True
    if kind == "long":
        msg = mav.MAVLink_command_long_message(target[0], target[1], mav.MAV_CMD_DO_SET_MODE, 0, 1.0, main, sub,
                                               0, 0, 0, 0)
    elif kind == "int":
        msg = mav.MAVLink_command_int_message(target[0], target[1], 0, mav.MAV_CMD_DO_SET_MODE, 0, 0, 1.0, main,
                                              sub, 0, 0, 0, 0)
    else:
        msg = mav.MAVLink_set_mode_message(target[0], 1, (int(main) << 16) | (int(sub) << 24))
    return msg.pack(m)


@pytest.mark.parametrize("kind", ["long", "int", "set_mode"])
def test_fake_vehicle_follows_hold_requests_as_px4_does(kind):
    mode = b.FakeVehicleMode()
    assert decode(mode.heartbeat()).custom_mode == b.PX4_OFFBOARD
    # not a hold: another mode, another system, another component, other messages: ignored
    for other in (_mode_change(kind, 6.0, 0.0), _mode_change(kind, target=(2, 1)), b.attitude_target(5),
                  b.telemetry(7), b"\x00garbage"):
        assert mode.handle(other) is None
    if kind != "set_mode":
        assert mode.handle(_mode_change(kind, target=(1, 2))) is None
    assert mode.custom_mode == b.PX4_OFFBOARD
    ack = mode.handle(_mode_change(kind))
    assert mode.custom_mode == b.PX4_AUTO_LOITER == (4 << 16) | (3 << 24)
    if kind == "set_mode":
        assert ack is None                       # SET_MODE has no ack
    else:
        a = decode(ack)
        assert a.get_type() == "COMMAND_ACK" and a.command == mav.MAV_CMD_DO_SET_MODE
        assert a.result == mav.MAV_RESULT_ACCEPTED and (a.target_system, a.target_component) == (1, 191)
        assert (a.get_srcSystem(), a.get_srcComponent()) == (1, 1)
    hb = decode(mode.heartbeat())
    assert hb.custom_mode == b.PX4_AUTO_LOITER and hb.base_mode == b.BASE_MODE and hb.autopilot == mav.MAV_AUTOPILOT_PX4
    mode.offboard()                              # the next guarded run's client re-enters OFFBOARD
    assert decode(mode.heartbeat()).custom_mode == b.PX4_OFFBOARD


def test_fake_vehicle_answers_timesync_as_px4_does():
    """tc1 = its boot clock (the newest telemetry stamp it sent, plus the time since) in ns, ts1 echoed; only
    requests (tc1 0), and only once it has a clock (sent a stamped frame)."""
    mode = b.FakeVehicleMode()
    m = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    request = mav.MAVLink_timesync_message(0, 123_456_789).pack(m)
    assert mode.handle(request) is None                  # no telemetry sent yet: no clock
    mode.sent(50_000)
    answer = decode(mode.handle(request))
    assert answer.get_type() == "TIMESYNC" and answer.ts1 == 123_456_789
    assert 50_000 * 1_000_000 <= answer.tc1 < 50_060 * 1_000_000
    assert (answer.get_srcSystem(), answer.get_srcComponent()) == (1, 1)
    assert mode.handle(mav.MAVLink_timesync_message(7, 123_456_789).pack(m)) is None   # an answer, not a request
