"""The gateway with fake vehicle and GCS endpoints, in the lockstep world (altguard_tools.lockstep, no
simulator: `World(fake_vehicle=True)`): transparency, several GCSs, malformed frames, stale state. The
shipped gateway (`gateway.app.build`) on the world's in-memory UDP and virtual clock; the command line's
own behaviour (bad arguments, a port in use, SIGTERM) is tested on real processes in
tests/test_gateway_e2e_fake.py."""

from __future__ import annotations

import math
import re

import pytest

from altguard_tools.client import mavlink
from altguard_tools.lockstep import RawEndpoint, World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

VEHICLE, GCS_A, GCS_B, GCS_C = (1, 1), (245, 190), (246, 190), (247, 190)
STATUS_LINK = re.compile(r"(\w+) in (\d+)/s out (\d+)/s \S+ kB/s, malformed (\d+), lost (\d+)")


@pytest.fixture
def world(request):
    """The shipped gateway (default configuration, `n_gcs` GCS links: indirect parameter, default 1) with a
    fake vehicle, on the virtual clock."""
    with World(gateway=load_config(None), fake_vehicle=True, n_gcs=getattr(request, "param", 1)) as w:
        yield w


def connect(w: World, vehicle: RawEndpoint, gcss: list[RawEndpoint], timeout: float = 20.0) -> None:
    """Make the gateway know every endpoint: heartbeats until each GCS sees the vehicle's."""
    def linked() -> bool:
        vehicle.heartbeat(autopilot=True)
        for g in gcss:
            g.heartbeat()
        w.run_for(0.1)
        return all(any(m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE
                       for _, _, m in g.messages()) for g in gcss)
    w.run_until(linked, timeout, "the gateway to link the fake vehicle and GCSs")


def last_status(w: World) -> dict[str, tuple[int, int]]:
    """link name -> (malformed, lost) from the gateway's status line now."""
    return {m.group(1): (int(m.group(4)), int(m.group(5))) for m in STATUS_LINK.finditer(w.status_line())}


@pytest.mark.parametrize("world", [2], indirect=True)
def test_transparent_both_ways_at_1khz_and_several_gcs_see_everything(world: World) -> None:
    """Unguarded traffic, MAVLink 1 and 2, broadcast and targeted, 1 kHz each way for 5 s: every frame
    arrives byte-identical, in order, none lost; GCSs on one port and on a second port all get all telemetry
    and see each other's heartbeats."""
    w = world
    veh = w.endpoint(w.vehicle_address(), *VEHICLE)
    a, b = w.endpoint(w.gcs_address(0), *GCS_A), w.endpoint(w.gcs_address(0), *GCS_B)
    c = w.endpoint(w.gcs_address(1), *GCS_C)
    connect(w, veh, [a, b, c])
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

    for i in range(5000):                             # 1 kHz each way for 5 s: one frame each per 1 ms step
        gcs_frame(i)
        vehicle_frame(i)
        if i % 1000 == 0:
            for g in (a, b, c):
                g.heartbeat()
        w.step()

    def from_ids(ep: RawEndpoint, ids: tuple[int, int], msgids: set[int]) -> list[bytes]:
        return [d for _, d, m in ep.messages() if (m.get_srcSystem(), m.get_srcComponent()) == ids
                and m.get_msgId() in msgids]

    up_ids, down_ids = {mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK}, \
        {mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ}
    w.run_until(lambda: len(from_ids(a, VEHICLE, up_ids)) >= len(up)
                and len(from_ids(veh, GCS_A, down_ids)) >= len(down), 15, "all frames")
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


def test_malformed_frames_at_both_ports_are_counted_and_traffic_goes_on(world: World) -> None:
    w = world
    veh, gcs = w.endpoint(w.vehicle_address(), *VEHICLE), w.endpoint(w.gcs_address(), *GCS_A)
    connect(w, veh, [gcs])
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
    w.run_until(lambda: marker_up in [d for _, d in gcs.frames()[n_gcs:]]
                and marker_down in [d for _, d in veh.frames()[n_veh:]], 10, "traffic after garbage")
    w.run_until(lambda: last_status(w).get("vehicle", (0, 0))[0] >= 4
                and last_status(w).get("gcs", (0, 0))[0] >= 4, 10, "malformed counted on both links")


def test_stale_state_means_fallback_within_state_timeout_plus_50ms(world: World) -> None:
    """The fake vehicle (armed, OFFBOARD, 2 m up) streams telemetry at 50 Hz and the GCS thrust 0.6 at 50 Hz:
    forwarded unchanged. Then the telemetry stops (heartbeats go on): the first frame the vehicle receives
    with the fallback thrust (<= hover 0.4) must arrive within state_timeout (0.2 s) + 50 ms (virtual) of the
    last telemetry frame, and the GCS gets a STATUSTEXT."""
    w = world
    veh, gcs = w.endpoint(w.vehicle_address(), *VEHICLE), w.endpoint(w.gcs_address(), *GCS_A)
    connect(w, veh, [gcs])
    flow = {"telemetry": True, "commands": False, "i": 0}
    last_telemetry = [0.0]

    def every_20_ms() -> None:
        i = flow["i"]
        flow["i"] += 1
        if i % 50 == 0:
            veh.heartbeat(autopilot=True)
        if flow["telemetry"]:
            veh.send(veh.mav.attitude_encode(i, 0.0, 0.0, 0.0, 0, 0, 0))
            veh.send(veh.mav.local_position_ned_encode(i, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0))
            last_telemetry[0] = w.clock.now
        if flow["commands"]:
            gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6))

    def run_until(predicate, timeout: float, what: str):
        def check():
            result = predicate()
            if not result:
                every_20_ms()
                w.run_for(0.02)
            return result
        return w.run_until(check, timeout, what)

    # Commands start only once telemetry flows through the gateway (its state is fresh), else the first
    # ones rightly meet the no-state fallback.
    run_until(lambda: any(m.get_type() == "LOCAL_POSITION_NED" for _, _, m in gcs.messages()), 15,
              "telemetry through the gateway")
    flow["commands"] = True

    def thrusts(since: int = 0) -> list[tuple[float, float]]:
        return [(t, m.thrust) for t, _, m in veh.messages(since) if m.get_type() == "SET_ATTITUDE_TARGET"]
    run_until(lambda: len(thrusts()) > 40, 15, "commands through the gateway")
    assert all(math.isclose(th, 0.6, rel_tol=1e-6) for _, th in thrusts())   # filter inactive
    mark = len(veh.frames())
    flow["telemetry"] = False
    t_last = last_telemetry[0]
    first = run_until(lambda: next((t for t, th in thrusts(mark) if th < 0.59), None), 5, "the fallback thrust")
    latency = first - t_last
    fallback_values = [th for t, th in thrusts(mark) if t >= first]
    assert all(th <= 0.4 + 1e-6 for th in fallback_values)    # fallback: brake, at most hover
    print(f"stale-state fallback latency {latency * 1000:.1f} ms (virtual)")
    assert 0.2 - 0.02 <= latency <= 0.25, f"fallback after {latency * 1000:.1f} ms"
    run_until(lambda: any(m.get_type() == "STATUSTEXT" and "fallback" in m.text for _, _, m in gcs.messages()),
              5, "a fallback STATUSTEXT")
