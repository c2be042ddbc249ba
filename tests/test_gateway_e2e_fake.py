"""Gateway end to end with fake vehicle and GCS sockets: transparency, several GCSs, malformed frames,
stale state. Real `python -m gateway.cli` processes on free loopback ports."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gateway_e2e import FakeEndpoint, connect, last_status, mavlink, paced, gateway_process
from support import wait_until

pytestmark = pytest.mark.e2e

VEHICLE, GCS_A, GCS_B, GCS_C = (1, 1), (245, 190), (246, 190), (247, 190)


def test_transparent_both_ways_at_1khz_and_several_gcs_see_everything(tmp_path: Path) -> None:
    """Unguarded traffic, MAVLink 1 and 2, broadcast and targeted, 1 kHz each way for 5 s: every frame
    arrives byte-identical, in order, none lost; GCSs on one port and on a second port all get all telemetry
    and see each other's heartbeats."""
    proc, vport, (gport, gport2) = gateway_process(tmp_path, n_gcs=2)
    with proc, FakeEndpoint(vport, *VEHICLE) as veh, FakeEndpoint(gport, *GCS_A) as a, \
            FakeEndpoint(gport, *GCS_B) as b, FakeEndpoint(gport2, *GCS_C) as c:
        connect(veh, [a, b, c], proc)
        up: list[bytes] = []
        down: list[bytes] = []

        def vehicle_frame(i: int) -> None:
            if i % 10 == 3:     # targeted at GCS A
                msg = veh.mav.command_ack_encode(400, 0, 0, i, GCS_A[0], GCS_A[1])
            else:
                msg = veh.mav.named_value_int_encode(i, b"up", i)
            up.append(veh.send(msg, v1=(i % 7 == 0)))

        def gcs_frame(i: int) -> None:
            if i % 10 == 5:     # targeted at the vehicle
                msg = a.mav.param_request_read_encode(VEHICLE[0], VEHICLE[1], b"MPC_THR_HOVER", -1)
            else:
                msg = a.mav.system_time_encode(i, i)      # a message the policy passes
            down.append(a.send(msg, v1=(i % 7 == 0)))

        t = threading.Thread(target=paced, args=(1000, 5.0, gcs_frame))
        t.start()
        paced(1000, 5.0, vehicle_frame)
        t.join()

        def from_ids(ep: FakeEndpoint, ids: tuple[int, int], msgids: set[int]) -> list[bytes]:
            return [d for _, d, m in ep.messages() if (m.get_srcSystem(), m.get_srcComponent()) == ids
                    and m.get_msgId() in msgids]

        up_ids, down_ids = {mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK}, \
            {mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ}
        wait_until(lambda: len(from_ids(a, VEHICLE, up_ids)) >= len(up)
                   and len(from_ids(veh, GCS_A, down_ids)) >= len(down), 15, what="all frames")
        assert from_ids(a, VEHICLE, up_ids) == up                      # byte-identical, in order, no loss
        assert from_ids(veh, GCS_A, down_ids) == down
        broadcast_up = [f for i, f in enumerate(up) if i % 10 != 3]
        assert from_ids(b, VEHICLE, up_ids) == broadcast_up            # the targeted ACK only went to A
        assert from_ids(c, VEHICLE, up_ids) == broadcast_up
        down_broadcast = [f for i, f in enumerate(down) if i % 10 != 5]
        assert from_ids(b, GCS_A, down_ids) == down_broadcast          # GCSs see each other's traffic
        assert from_ids(c, GCS_A, down_ids) == down_broadcast
        hb = mavlink.MAVLINK_MSG_ID_HEARTBEAT
        for ep, others in ((a, (GCS_B, GCS_C)), (b, (GCS_A, GCS_C)), (c, (GCS_A, GCS_B))):
            for ids in others:
                assert from_ids(ep, ids, {hb}), f"{ep.mav.srcSystem} never saw the heartbeat of {ids}"
        # the gateway's own component announces itself with the vehicle's system id
        own = [m for _, _, m in a.messages() if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
        assert own and own[-1].get_srcSystem() == VEHICLE[0] and own[-1].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert proc.returncode == 0


def test_malformed_frames_at_both_ports_are_counted_and_traffic_goes_on(tmp_path: Path) -> None:
    proc, vport, (gport,) = gateway_process(tmp_path)
    with proc, FakeEndpoint(vport, *VEHICLE) as veh, FakeEndpoint(gport, *GCS_A) as gcs:
        connect(veh, [gcs], proc)
        good = veh.pack(veh.mav.named_value_int_encode(1, b"x", 1))
        bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
        for ep in (veh, gcs):
            ep.send_raw(b"\x00garbage that is not mavlink\x13\x37" * 3)   # garbage
            ep.send_raw(bad_crc)                                           # bad CRC
            ep.send_raw(good[:9])                                          # truncated
            ep.send_raw(b"\xfd\xff" + bytes(40))                           # absurd header
        n_veh = len(veh.frames())
        n_gcs = len(gcs.frames())
        marker_up = veh.send(veh.mav.named_value_int_encode(2, b"after", 2))
        marker_down = gcs.send(gcs.mav.system_time_encode(3, 3))
        wait_until(lambda: marker_up in [d for _, d in gcs.frames()[n_gcs:]]
                   and marker_down in [d for _, d in veh.frames()[n_veh:]], 10, what="traffic after garbage")
        wait_until(lambda: last_status(proc).get("vehicle", (0, 0))[0] >= 4
                   and last_status(proc).get("gcs", (0, 0))[0] >= 4, 10, what="malformed counted on both links")
        assert proc.returncode is None
    assert proc.returncode == 0


def test_stale_state_means_fallback_within_state_timeout_plus_50ms(tmp_path: Path) -> None:
    """The fake vehicle (armed, OFFBOARD, 2 m up) streams telemetry at 50 Hz and the GCS thrust 0.6 at 50 Hz:
    forwarded unchanged. Then the telemetry stops (heartbeats go on): the first frame the vehicle receives
    with the fallback thrust (<= hover 0.4) must arrive within state_timeout (0.2 s) + 50 ms of the last
    telemetry frame, and the GCS gets a STATUSTEXT. The paper's filter (`safety.profile: paper`): the default
    profile's prediction judges 0.6 at 2 m against the worst case of a vehicle that answers no TIMESYNC."""
    config = tmp_path / "paper.yaml"
    config.write_text("safety:\n  profile: paper\n")
    proc, vport, (gport,) = gateway_process(tmp_path, extra=("--config", str(config)))
    with proc, FakeEndpoint(vport, *VEHICLE) as veh, FakeEndpoint(gport, *GCS_A) as gcs:
        connect(veh, [gcs], proc)
        stop_telemetry = threading.Event()
        stop_all = threading.Event()
        last_telemetry = [0.0]

        boot = time.monotonic()

        def vehicle_loop() -> None:
            i = 0
            while not stop_all.is_set():
                if i % 50 == 0:
                    veh.heartbeat(autopilot=True)
                if not stop_telemetry.is_set():
                    boot_ms = int((time.monotonic() - boot) * 1000)   # a vehicle's clock: the default
                    veh.send(veh.mav.attitude_encode(boot_ms, 0.0, 0.0, 0.0, 0, 0, 0))   # profile bounds the
                    veh.send(veh.mav.local_position_ned_encode(boot_ms, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0))  # age by it
                    last_telemetry[0] = time.monotonic()
                i += 1
                time.sleep(0.02)

        def gcs_loop() -> None:
            while not stop_all.is_set():
                gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6))
                time.sleep(0.02)

        threads = [threading.Thread(target=vehicle_loop), threading.Thread(target=gcs_loop)]
        threads[0].start()
        try:
            # Commands start only once telemetry flows through the gateway (its state is fresh), else
            # the first ones rightly meet the no-state fallback.
            wait_until(lambda: any(m.get_type() == "LOCAL_POSITION_NED" for _, _, m in gcs.messages()), 15,
                       what="telemetry through the gateway")
            threads[1].start()

            def thrusts(since: int = 0) -> list[tuple[float, float]]:
                return [(t, m.thrust) for t, _, m in veh.messages(since) if m.get_type() == "SET_ATTITUDE_TARGET"]
            wait_until(lambda: len(thrusts()) > 40, 15, what="commands through the gateway")
            assert all(math.isclose(th, 0.6, rel_tol=1e-6) for _, th in thrusts())   # filter inactive
            mark = len(veh.frames())
            stop_telemetry.set()
            time.sleep(0.05)                     # let the last telemetry send complete
            t_last = last_telemetry[0]
            first = wait_until(lambda: next((t for t, th in thrusts(mark) if th < 0.59), None), 5,
                               what="the fallback thrust")
            latency = first - t_last
            fallback_values = [th for t, th in thrusts(mark) if t >= first]
            assert all(th <= 0.4 + 1e-6 for th in fallback_values)    # fallback: brake, at most hover
            print(f"stale-state fallback latency {latency * 1000:.1f} ms")
            assert 0.2 - 0.02 <= latency <= 0.25, f"fallback after {latency * 1000:.1f} ms"
            wait_until(lambda: any(m.get_type() == "STATUSTEXT" and "fallback" in m.text
                                   for _, _, m in gcs.messages()), 5, what="a fallback STATUSTEXT")
        finally:
            stop_all.set()
            for t in threads:
                if t.is_alive():
                    t.join()
    assert proc.returncode == 0


@pytest.mark.parametrize("args, words", [
    (("--vehicle", "bogus:1"), "bad link URL"),
    (("--gcs", "/dev/ttyNOPE_altguard"), "No such file"),
    (("--config", "/nonexistent/gateway.yaml"), "cannot read"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path: Path, args: tuple[str, ...], words: str) -> None:
    r = subprocess.run([sys.executable, "-m", "gateway.cli", "--vehicle", "udpin:127.0.0.1:0",
                        "--gcs", "udpin:127.0.0.1:0", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("gateway: ")


def test_port_in_use_exits_2_and_sigterm_exits_0_with_the_log_flushed(tmp_path: Path) -> None:
    proc, vport, (gport,) = gateway_process(tmp_path)
    with proc, FakeEndpoint(vport, *VEHICLE) as veh, FakeEndpoint(gport, *GCS_A) as gcs:
        connect(veh, [gcs], proc)
        second, _, _ = gateway_process(tmp_path, name="second")
        second.argv[second.argv.index("--vehicle") + 1] = f"udpin:127.0.0.1:{vport}"
        with second:
            wait_until(lambda: second.returncode is not None, 30, what="the second gateway to exit")
            assert second.returncode == 2
        assert "cannot listen" in second.stderr_text() and len(second.stderr_text().strip().splitlines()) == 1
        veh.send(veh.mav.local_position_ned_encode(1, 0, 0, -2, 0, 0, 0))
        veh.send(veh.mav.attitude_encode(1, 0, 0, 0, 0, 0, 0))
        gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
        wait_until(lambda: any(m.get_type() == "SET_ATTITUDE_TARGET" for _, _, m in veh.messages()), 10,
                   what="the command through")
        assert proc.proc is not None
        proc.proc.send_signal(signal.SIGTERM)
        wait_until(lambda: proc.returncode is not None, 10, what="the gateway to stop")
        assert proc.returncode == 0
    rows = (tmp_path / "gateway-logs").glob("gateway-flight-*.csv")
    text = next(rows).read_text().splitlines()
    assert len(text) >= 2 and text[0].startswith("t,z,vz,h,nominal,filtered")
