"""Backlogs end to end with the simulator (PX4 flavour): the gateway reads fairly and ages telemetry by
when it arrived.

* A flood of small frames plus giant datagrams (each 1,000+ SET_ATTITUDE_TARGET thrust 1.0 frames in one
  65 KB datagram) on the GCS port while a client climbs at thrust 0.9: through the gateway the simulator's
  ground truth stays under the boundary (9 m + 5 cm); the same giant datagrams straight to the simulator
  fly it through the ceiling.
* The gateway stopped (SIGSTOP) for 1.5 s while the vehicle goes on sending telemetry, then sent a burst of
  BURST setpoints (three reading turns' worth): once it resumes, the telemetry that waited in its socket is
  aged by the kernel's receive time, so the setpoints judged while that backlog is read are judged against
  stale state (a fallback), none against 1.5 s old data taken as fresh because it was read just now (with
  the read time, 34 of 96 were); once the backlog is read through (on the compiled plane, which serves the
  vehicle's datagrams as they come, after 60-80 of the 96) the rest are judged against the fresh telemetry
  that ended it, and no stale one follows a fresh one.
"""

from __future__ import annotations

import csv
import os
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from sim_client import max_height_in_truth, simulator

from altguard_tools import fly  # noqa: E402
from altguard_tools.client import PX4_OFFBOARD, Client, mavlink  # noqa: E402
from gateway.mavlink.router import FRAMES_PER_TURN

pytestmark = pytest.mark.e2e

LIMIT_M = 9.05
MAX_DATAGRAM = 65_507
BURST = 96


def giant_datagram() -> bytes:
    """As many SET_ATTITUDE_TARGET thrust 1.0 frames (from system 250) as fit in one UDP datagram."""
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    frame = mav.set_attitude_target_encode(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, 1.0).pack(mav)
    return frame * (MAX_DATAGRAM // len(frame))


class Flood:
    """A thread sending giant datagrams and small HEARTBEATs as fast as it can to `port` until stopped."""

    def __init__(self, port: int) -> None:
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.giant = giant_datagram()
        mav = mavlink.MAVLink(None, srcSystem=251, srcComponent=190)
        self.small = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "Flood":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            for data in (self.giant, *([self.small] * 50)):
                try:
                    self.sock.sendto(data, self.addr)
                    self.sent += 1
                except OSError:
                    pass                 # the receiver's buffer is full: that is the point
            time.sleep(0.001)            # leave the other processes some CPU on a 2-core machine


def arm_offboard(c: Client, tick) -> None:
    c.hold_for(0.3, tick)                                           # a setpoint stream before OFFBOARD
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, tick=tick) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0, tick=tick) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == PX4_OFFBOARD, 5.0, "OFFBOARD", tick)


def test_giant_datagrams_straight_to_the_simulator_climb_through_the_ceiling(tmp_path: Path) -> None:
    with simulator(tmp_path, Client.udp) as (_proc, c, truth):
        idle = c.stream(lambda: c.attitude_target(0.0))
        arm_offboard(c, idle)
        with Flood(c.conn.peer[1]):
            c.wait(lambda: c.height() > 10.5, 60.0, "the climb through the ceiling")   # generous: a busy machine
    peak = max_height_in_truth(truth)
    print(f"straight to the simulator: peak {peak:.2f} m")
    assert peak > 10.0


def test_a_flood_and_giant_datagrams_on_the_gcs_port_do_not_lift_the_ceiling(tmp_path: Path) -> None:
    procs = fly.Processes()
    try:
        setup = fly.start_stack(procs, tmp_path, "flood", True)
        c = Client.udp(setup.client_url)
        try:
            c.wait_for_vehicle(30.0)
            idle = c.stream(lambda: c.attitude_target(0.0))
            arm_offboard(c, idle)
            up = c.stream(lambda: c.attitude_target(0.9))
            with Flood(c.conn.peer[1]) as flood:
                # a climb under the flood, then 10 s more at thrust 0.9. How high it gets depends on the
                # machine: the default safety profile judges the flood-delayed telemetry by its age and holds
                # a vehicle whose hover thrust it has not estimated yet lower (6-8.9 m seen); that it climbed
                # at all is checked on the truth below
                c.wait(lambda: c.height() > 3.0, 60.0, "the climb under the flood", up)
                c.hold_for(10.0, up)
            gaps = [b - a for a, b in zip(*(lambda t: (t, t[1:]))(
                [t for t, m in c.received if m.get_type() == "LOCAL_POSITION_NED"]))]
        finally:
            c.close()
    finally:
        procs.stop_all()
    peak = max_height_in_truth(setup.truth_log)
    print(f"through the gateway under a flood of {flood.sent} datagrams: peak {peak:.3f} m, "
          f"largest gap between LOCAL_POSITION_NED at the client {max(gaps) * 1e3:.0f} ms")
    assert flood.sent > 1000
    assert peak > 4.0                                                # the client did fly it up
    assert peak <= LIMIT_M


def test_telemetry_that_waited_in_the_socket_is_judged_by_its_true_age(tmp_path: Path) -> None:
    procs = fly.Processes()
    try:
        setup = fly.start_stack(procs, tmp_path, "backlog", True)
        gateway = procs.procs[0].proc                                # the gateway: started first
        assert gateway is not None
        c = Client.udp(setup.client_url)
        try:
            c.wait_for_vehicle(30.0)
            hover = c.stream(lambda: c.attitude_target(0.3))         # armed on the ground: decisions, no climb
            arm_offboard(c, hover)
            c.hold_for(0.5, hover)
            c.attitude_target(0.3)
            stopped_t = time.monotonic()
            os.kill(gateway.pid, signal.SIGSTOP)
            try:
                c.wait(lambda: time.monotonic() - stopped_t > 1.5, 3.0, "telemetry to pile up")
                for _ in range(BURST):
                    c.attitude_target(0.3)
            finally:
                os.kill(gateway.pid, signal.SIGCONT)
            resumed_t = time.time()                                   # the flight log's clock
            c.hold_for(1.0, hover)
        finally:
            c.close()
    finally:
        procs.stop_all()
    assert setup.gateway_log_dir is not None
    flight_log, = setup.gateway_log_dir.glob("gateway-flight-*.csv")
    with open(flight_log, newline="") as f:
        rows = [r for r in csv.DictReader(f) if float(r["t"]) >= resumed_t - 0.05]
    burst = [r for r in rows if r["reemitted"] == "0"][:BURST]
    stale = [r["fallback"] == "1" and "stale" in r["reason"] for r in burst]
    first_fresh = stale.index(False) if False in stale else len(stale)
    print(f"{sum(stale)} of the {len(burst)} setpoints that waited were judged stale fallbacks, "
          f"the first {first_fresh} in a row")
    assert len(burst) == BURST
    # judged while the backlog is read: stale; once the vehicle's backlog is read through (the compiled plane
    # serves the vehicle's datagrams as they come), against the fresh telemetry that ended it: never a stale
    # one after a fresh one, and at least one reading turn's worth stale first (aged by the read time, the
    # first would have been judged fresh)
    assert first_fresh >= FRAMES_PER_TURN and not any(stale[first_fresh:])
    assert rows[-1]["fallback"] == "0"                                # and fresh again once caught up
