"""The simulator process the simulator tests fly, and readings of what it says.

The client is the tools' one (`altguard_tools.client.Client` / `ArduPilotClient`, over UDP on real time
here): it keeps the latest message of each type and every message received, and waits on conditions,
never on fixed sleeps.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from support import ManagedProcess, python_module

from altguard_tools.client import Client
from altguard_tools.processes import wait_for_line


@contextmanager
def simulator(tmp: Path, client_class: Callable[[str], Client] = Client.udp,
              *sim_args: str) -> Iterator[tuple[ManagedProcess, Client, Path]]:
    """`sim-vehicle` (with `sim_args`) on a loopback port it binds (port 0, read from its first line), its
    ground truth logged to tmp/truth.csv, and a client made by `client_class(url)` (`Client.udp`,
    `ArduPilotClient.udp`) connected: yields (process, client, truth path)."""
    truth = tmp / "truth.csv"
    proc = ManagedProcess(python_module("sim_vehicle.cli", "--connect", "udpin:127.0.0.1:0", *sim_args,
                                        "--truth-log", str(truth)), tmp / "sim")
    with proc:
        assert proc.proc is not None
        port = wait_for_line(proc.stderr_path, r"on udpin:127\.0\.0\.1:(\d+)", proc.proc).group(1)
        client = client_class(f"udpout:127.0.0.1:{port}")
        try:
            client.wait_for_vehicle(20.0)
            yield proc, client, truth
        finally:
            client.close()


def c_cast_int(value: float) -> int:
    """An integer parameter's value from its C-cast PARAM_VALUE float (exact for |v| < 2**24)."""
    assert value == int(value), value
    return int(value)


def raw_int32(value: float) -> int:
    """The INT32 in a float's bytes (a bytewise-encoded value), for contrast with the C cast."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


def max_height_in_truth(truth: Path) -> float:
    """Highest height above home (m, -z) in a truth log so far."""
    import csv
    with open(truth, encoding="ascii") as f:
        return max((-float(row["z"]) for row in csv.DictReader(f)), default=0.0)
