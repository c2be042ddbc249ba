"""The simulator numbers its frames: consecutive frames from the autopilot component carry consecutive
MAVLink sequence numbers (mod 256), through more than one wrap, so a client's link-loss figure is true
(every frame was sent with seq 0 before: MAVProxy and mavloss reported 99.6 % loss)."""

from __future__ import annotations

import socket
import time

import pytest

from support import ManagedProcess, python_module

from pymavlink.dialects.v20 import ardupilotmega as mavlink

FRAMES = 600          # about 2 s of telemetry; more than two wraps of the 8-bit counter


@pytest.mark.io
def test_consecutive_frames_have_consecutive_sequence_numbers(tmp_path) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(1.0)
    port = sock.getsockname()[1]
    dec = mavlink.MAVLink(None)
    seqs: list[int] = []
    with sock, ManagedProcess(python_module("sim_vehicle.cli", "--connect", f"udpout:127.0.0.1:{port}"),
                              tmp_path / "sim"):
        deadline = time.monotonic() + 30.0
        while len(seqs) < FRAMES:
            assert time.monotonic() < deadline, f"only {len(seqs)} frames in 30 s"
            try:
                data = sock.recv(65536)
            except socket.timeout:
                continue
            for msg in dec.parse_buffer(data) or []:
                if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
                    seqs.append(msg.get_seq())
    steps = [(b - a) % 256 for a, b in zip(seqs, seqs[1:])]
    assert steps == [1] * (len(seqs) - 1), f"gaps or repeats at {[i for i, s in enumerate(steps) if s != 1][:10]}"
    assert len(set(seqs)) == 256
