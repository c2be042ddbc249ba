"""Kernel receive time stamps (SO_TIMESTAMPNS, Linux): whether the kernel stamps datagrams when they arrive,
and reading the stamp out of a recvmsg's ancillary data."""

from __future__ import annotations

import socket
import struct
import time

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # Linux's value; Python does not export it
TIMESPEC = struct.Struct("@qq")                           # struct timespec: tv_sec, tv_nsec (the kernel's layout)
TIMESTAMP_SPACE = socket.CMSG_SPACE(TIMESPEC.size)
_PROBE_GAP_S = 0.002    # kernel_stamps_arrivals: the time between its two datagrams


def kernel_stamps_arrivals(timeout_s: float = 1.0) -> bool:
    """Whether the kernel stamps a datagram when it arrives (SO_TIMESTAMPNS), tried on a loopback socket.

    Linux turns receive timestamps on for the whole system only some time after the first socket asks
    for them (and off again some time after the last one stops: ask on the socket that needs them before
    probing); until then, and on kernels that never do, a datagram is stamped when it is read, which
    would make a backlog look fresh. Waits (up to `timeout_s`) until two datagrams sent `_PROBE_GAP_S`
    apart and read back to back are stamped that far apart (differences only: any wall-clock step cancels)."""
    try:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    except OSError:
        return False
    try:
        probe.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        probe.bind(("127.0.0.1", 0))
        probe.settimeout(timeout_s)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            probe.sendto(b"a", probe.getsockname())
            time.sleep(_PROBE_GAP_S)
            probe.sendto(b"b", probe.getsockname())
            first = stamp_of(probe.recvmsg(16, TIMESTAMP_SPACE)[1])
            second = stamp_of(probe.recvmsg(16, TIMESTAMP_SPACE)[1])
            if first is not None and second is not None and second - first >= _PROBE_GAP_S / 2:
                return True
    except OSError:
        return False
    finally:
        probe.close()
    return False


def stamp_of(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """The SO_TIMESTAMPNS receive time (s, CLOCK_REALTIME) in a recvmsg's ancillary data, else None."""
    for level, kind, raw in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= TIMESPEC.size:
            sec, nsec = TIMESPEC.unpack_from(raw)
            return float(sec + nsec * 1e-9)
    return None

