"""The router's two data planes are one behaviour (gateway.mavlink.dataplane): the same frame streams through the
pure-Python router and the compiled one give the same bytes to every peer, the same counters and the same
verdicts (tools/diff_dataplane.py, here bounded; the tool runs it at 1e6 frames). And the selection:
ALTGUARD_DATAPLANE, the fallback when the module is missing, what `gateway --version` says.

The compiled tests are skipped only where the module cannot be built (no C compiler, ALTGUARD_PURE=1, not
Linux); with a compiler and no module they fail: the install (`make install`, `pip install -e .`) builds it."""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
import sysconfig

import pytest

from altguard_tools import diff_dataplane
from gateway.mavlink import dataplane, frames
from gateway.mavlink.frames import MESSAGES


def _buildable() -> bool:
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return sys.platform.startswith("linux") and os.environ.get("ALTGUARD_PURE") != "1" and shutil.which(cc) is not None


@pytest.fixture
def compiled():
    module = dataplane.compiled_module()
    if module is None:
        if _buildable():
            pytest.fail("a C compiler is here but gateway/mavlink/_dataplane.c is not built: run the install again")
        pytest.skip("the compiled data plane cannot be built here")
    return module


@pytest.mark.io
def test_both_planes_route_the_streams_identically(compiled, monkeypatch):
    monkeypatch.setenv(dataplane.ENV_VAR, "auto")
    r = diff_dataplane.compare(frames_total=12_000, seed=3)
    assert r["equal"], "\n".join(r["differences"])
    # the compiled plane really served the floods: a datagram it hands to Python (a HEARTBEAT) leaves the rest
    # of its read to it, not to the Python path (which took about half of the frames before)
    assert r["served"] > r["vehicle_frames_in"] * 3 / 4
    # and the GCS side: the setpoints and the frames without hooks (about half of the GCS frames; not the fuzz's,
    # nor a hooked frame with others in one datagram: those are the Python path's)
    # (about a third: how many share a datagram with a hooked frame follows the sender's timing; 1085 of 3268 seen)
    assert r["gcs_served"] > r["gcs_frames_in"] / 4
    assert r["log_entries"] > 50                          # and the hooks saw what they must
    assert r["trips"] > 20                                # and positions left the slot's quiet box


def test_crc_and_table_come_from_the_dialect(compiled):
    rng = random.Random(1)
    for _ in range(50):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
        extra = rng.randrange(256)
        assert compiled.crc(data, extra) == frames.x25_crc(data, extra)

    class _R:
        _latest = {30: None}
        _hooks_up = {0: ()}

    table = dataplane.CompiledPlane.table(_R())    # type: ignore[arg-type]
    for msgid, info in MESSAGES.items():
        if msgid <= 0xFFFF:
            rec = table[4 * msgid:4 * msgid + 4]
            assert rec[0] == 1 and rec[1] == info.crc_extra
    assert table[4 * 0 + 2] == dataplane.PYTHON and table[4 * 30 + 2] == dataplane.KEEP
    assert table[4 * 30 + 3] == 0                  # slot number 0
    assert table[4 * 76 + 2] == dataplane.FORWARD and table[4 * 76 + 3] == MESSAGES[76].target_system_ofs + 1


def test_selection(monkeypatch):
    assert dataplane.selected({dataplane.ENV_VAR: "python"}) == "python"
    with pytest.raises(dataplane.DataPlaneError):
        dataplane.selected({dataplane.ENV_VAR: "fast"})
    monkeypatch.setattr(dataplane, "compiled_module", lambda: None)     # an install without a compiler
    assert dataplane.selected({}) == "python"
    assert dataplane.describe({}) == "python (compiled module not built)"
    with pytest.raises(dataplane.DataPlaneError, match="not built"):
        dataplane.selected({dataplane.ENV_VAR: "compiled"})


@pytest.mark.io
def test_version_says_which_plane(monkeypatch):
    env = dict(os.environ, **{dataplane.ENV_VAR: "python"})
    out = subprocess.run([sys.executable, "-m", "gateway.cli", "--version"], capture_output=True, text=True,
                         env=env, timeout=60)
    assert "(data plane python, safety kernel " in out.stdout


@pytest.mark.io
def test_a_signing_vehicle_link_stays_python(compiled, monkeypatch):
    from gateway.mavlink.links import open_link
    from gateway.mavlink.router import Router

    monkeypatch.setenv(dataplane.ENV_VAR, "compiled")
    links = [open_link("udpin:127.0.0.1:0", "vehicle"), open_link("udpin:127.0.0.1:0", "gcs")]
    try:
        router = Router(links[0], links[1:])
        router.set_admission(links[0], lambda frame, msgid: True)
        router.next_due()                 # made the pumps: the plane is chosen
        assert router.data_plane == "python (signed vehicle link)"
        router.close()
    finally:
        for link in links:
            link.close()


@pytest.mark.io
def test_a_signing_gcs_link_stays_python(compiled):
    from gateway.mavlink.links import open_link
    from gateway.mavlink.router import Router

    links = [open_link("udpin:127.0.0.1:0", "vehicle"), open_link("udpin:127.0.0.1:0", "gcs1"),
             open_link("udpin:127.0.0.1:0", "gcs2")]
    try:
        router = Router(links[0], links[1:])
        router.set_admission(links[1], lambda frame, msgid: True)
        links[2].set_peer_limits(rate_hz=500.0, burst=10.0)      # a rate limit the compiled plane keeps itself
        assert dataplane.CompiledPlane.gcs_servable(router, links[1]) == "signed GCS link"
        assert dataplane.CompiledPlane.gcs_servable(router, links[2]) is None
        router.close()
    finally:
        for link in links:
            link.close()


@pytest.mark.io
def test_the_compiled_plane_keeps_a_gcs_peers_rate_limit(compiled, monkeypatch):
    """A burst beyond a GCS peer's token bucket is dropped and counted (rate_limited) by the compiled plane as by
    the Python path (Link._over_rate): here 200 frames at once against a burst of 20 at 300 frames/s."""
    import socket
    import threading
    import time

    from gateway.mavlink import messages
    from gateway.mavlink.frames import build_frame
    from gateway.mavlink.links import open_link
    from gateway.mavlink.router import Router

    monkeypatch.setenv(dataplane.ENV_VAR, "compiled")
    links = [open_link("udpin:127.0.0.1:0", "vehicle"), open_link("udpin:127.0.0.1:0", "gcs")]
    gcs, vehicle = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    router = Router(links[0], links[1:])
    thread = threading.Thread(target=router.run, daemon=True)
    try:
        links[1].set_peer_limits(rate_hz=300.0, burst=20.0)
        for s in (gcs, vehicle):
            s.bind(("127.0.0.1", 0))
        vehicle.settimeout(5.0)
        thread.start()
        hb = diff_dataplane.heartbeat(1, 1, 12)
        vehicle.sendto(hb, links[0].local_address)
        gcs.sendto(diff_dataplane.gcs_marker(0), links[1].local_address)   # the GCS peer, then its burst
        deadline = time.monotonic() + 10
        while links[1].peer_count < 1 or links[0].peer_count < 1:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        frame = build_frame(messages.MSG_IDS["MANUAL_CONTROL"], bytes(30), *diff_dataplane.GCS, 1)
        for _ in range(200):
            gcs.sendto(frame, links[1].local_address)
        got = 0
        while links[1].counters.frames_in < 201 and time.monotonic() < deadline:
            time.sleep(0.01)
        router.stop()
        thread.join(10)
        vehicle.settimeout(0.2)
        try:
            while True:
                if vehicle.recv(65536) == frame:
                    got += 1
        except (TimeoutError, socket.timeout):
            pass
        c = links[1].counters
        assert router.plane is not None and router.plane.gcs_served >= got      # served by the compiled plane
        # the burst of 20 less the token the marker spent when it follows within 1/300 s (19 seen), plus the refill
        assert 19 <= got < 120 and c.rate_limited == 200 - got, (got, c.rate_limited)
    finally:
        router.stop()
        thread.join(10)
        router.close()
        for s in (gcs, vehicle):
            s.close()
        for link in links:
            link.close()


@pytest.mark.io
@pytest.mark.parametrize("plane", ["python", "compiled"])
def test_a_position_outside_the_slots_quiet_box_calls_on_trip(plane, monkeypatch, request):
    """`LatestFrame.trip` on both planes (the compiled one hands such a datagram to the Python path): z, vz
    below their minimum, not a number, or a lag (arrival less time_boot_ms) outside its bounds call
    `on_trip` after the slot took the frame; frames inside the box do not."""
    import socket
    import threading
    import time

    from gateway.mavlink import messages
    from gateway.mavlink.frames import build_frame
    from gateway.mavlink.links import open_link
    from gateway.mavlink.router import LatestFrame, Router

    if plane == "compiled":
        request.getfixturevalue("compiled")
    monkeypatch.setenv(dataplane.ENV_VAR, plane)
    if not time.monotonic() < 4e6:
        pytest.skip("time_boot_ms (uint32 ms, 1000 s ahead of it) cannot stand for the monotonic clock here")
    links = [open_link("udpin:127.0.0.1:0", "vehicle"), open_link("udpin:127.0.0.1:0", "gcs")]
    slot = LatestFrame()
    slot.sysid, slot.compid = 1, 1
    slot.trip = (-5.0, -1.0, -1010.0, -990.0)     # the stamps run 1000 s ahead of the arrival: lag -1000 s
    tripped: list[bytes | None] = []
    slot.on_trip = lambda: tripped.append(slot.frame)
    seen = threading.Event()
    router = Router(links[0], links[1:])
    router.add_latest(messages.LOCAL_POSITION_NED, slot)
    router.add_observer(messages.HEARTBEAT, lambda link, header, frame: seen.set(), from_vehicle=True)
    thread = threading.Thread(target=router.run, daemon=True)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        thread.start()
        dest = ("127.0.0.1", links[0].local_address[1])
        sock.sendto(build_frame(messages.HEARTBEAT, bytes([0, 0, 0, 0, 2, 12, 0x81, 3, 4]), 1, 1, 0), dest)
        assert seen.wait(10.0)
        info = MESSAGES[messages.LOCAL_POSITION_NED]

        def position(seq: int, boot_s: float, z: float, vz: float) -> bytes:
            import struct
            payload = struct.pack("<Iffffff", int(boot_s * 1000.0) & 0xFFFFFFFF, 0.0, 0.0, z, 0.0, 0.0, vz)
            assert len(payload) == info.max_len
            return build_frame(messages.LOCAL_POSITION_NED, payload, 1, 1, seq)

        now = time.monotonic() + 1000.0
        cases = [(now, -4.0, 0.5, False), (now, -6.0, 0.5, True), (now, -4.0, -2.0, True),
                 (now, float("nan"), 0.5, True), (now - 100.0, -4.0, 0.5, True), (now + 100.0, -4.0, 0.5, True),
                 (now, -5.0, -1.0, False), (now - 3.0, 3.0, 20.0, False)]
        sent = [position(i + 1, *case[:3]) for i, case in enumerate(cases)]
        for data in sent:
            sock.sendto(data, dest)
        deadline = time.monotonic() + 10.0
        while slot.count < len(sent) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert slot.count == len(sent)
        assert tripped == [data for data, case in zip(sent, cases) if case[3]]
        if plane == "compiled":
            # It serves positions inside the box and hands the others over. Which datagrams it reads depends on
            # when they arrive (the Python path reads those that come during its turn), so an inside one is sent
            # until one was served; a trip after it ends the plane's run, which counts what it served.
            assert router.data_plane == "compiled"
            inside_sent = sum(1 for case in cases if not case[3])
            seq = len(sent)
            while router.plane.served == 0 and time.monotonic() < deadline:
                for z, vz in ((-4.0, 0.5), (-4.0, -2.0)):
                    seq += 1
                    count, trips = slot.count, len(tripped)
                    sock.sendto(position(seq, time.monotonic() + 1000.0, z, vz), dest)
                    while slot.count == count and time.monotonic() < deadline:
                        time.sleep(0.001)
                inside_sent += 1
                while len(tripped) == trips and time.monotonic() < deadline:
                    time.sleep(0.001)
            assert 0 < router.plane.served <= inside_sent
        router.stop()
        thread.join(10)
    finally:
        router.stop()
        thread.join(10)
        router.close()
        sock.close()
        for link in links:
            link.close()
