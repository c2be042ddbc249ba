"""Position/velocity setpoints, altitude commands and missions through the gateway, end to end: simulator +
gateway processes, MAVSDK 4.x in a subprocess (tests/gateway_mavsdk_setpoints_client.py), MAVProxy headless.
Heights come from the simulator's ground-truth log (metres above home; ceiling 10 m, boundary 9 m,
position_margin 0.5 m, so position targets are clamped to 8.5 m).

* `commands: clamp`, `mission: clamp` (the default config): one MAVSDK flight: takeoff with the takeoff
  height set to 20 m, `set_position_ned` 12 m up, `set_velocity_ned` climbing at 3 m/s, a mission with a
  30 m waypoint (downloaded back: clamped), land.
* `commands: deny`, `mission: reject`: MAVSDK is refused the takeoff height, a 30 m `goto_location` and a
  30 m mission upload; then MAVProxy flies `position 0 0 -15` (MAV_FRAME_BODY_NED) on the same stack.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

from gateway_e2e import HeadlessMavproxy
from support import REPO_ROOT, wait_until

from altguard_tools import fly  # noqa: E402

pytestmark = pytest.mark.e2e

BOUNDARY_M = 9.0
POSITION_MARGIN_M = 0.5
TOLERANCE_M = 0.15              # a position target may end this far below the clamped 8.5 m
VELOCITY_PEAK_M = 9.05
TAKEOFF_PEAK_M = BOUNDARY_M + 0.05   # the takeoff to the clamped 8.5 m brakes into the target: no overshoot
CEILING_M = 10.0
CLIENT = REPO_ROOT / "tests" / "gateway_mavsdk_setpoints_client.py"


@pytest.fixture(scope="module")
def clamp_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, fly.Setup]]:
    out = tmp_path_factory.mktemp("setpoints-clamp")
    procs = fly.Processes()
    try:
        setup = fly.start_stack(procs, out, "clamp", True)
        yield int(setup.client_url.rsplit(":", 1)[1]), setup
    finally:
        procs.stop_all()


@pytest.fixture(scope="module")
def deny_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, fly.Setup, Path]]:
    out = tmp_path_factory.mktemp("setpoints-deny")
    config = out / "gateway.yaml"
    config.write_text("gateway:\n  commands: deny\n  mission: reject\n")
    procs = fly.Processes()
    try:
        # MAVProxy's `position` is one frame: the vehicle's offboard loss timeout is 30 s from its start (a set
        # through the gateway is refused: it changes how long OFFBOARD holds the last setpoint)
        setup = fly.start_stack(procs, out, "deny", True, ("--config", str(config)),
                                ("--param", "COM_OF_LOSS_T=30"))
        yield int(setup.client_url.rsplit(":", 1)[1]), setup, out
    finally:
        procs.stop_all()


def run_client(port: int, scenario: str) -> dict:
    result = subprocess.run([sys.executable, str(CLIENT), f"udpout://127.0.0.1:{port}", scenario],
                            capture_output=True, text=True, timeout=170, cwd=REPO_ROOT)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def truth(setup: fly.Setup) -> dict[str, list]:
    """The truth log once flushed (the simulator writes it once a second), with a `height` column."""
    time.sleep(1.5)
    cols = fly.read_truth(setup.truth_log)
    with open(setup.truth_log) as f:
        header = f.readline().strip().split(",")
        modes = [line.split(",")[header.index("mode")] for line in f]
    cols["mode"] = modes[:len(cols["z"])]
    cols["height"] = [-z for z in cols["z"]]
    return cols


def stretches(cols: dict[str, list], mode: str) -> list[tuple[int, int]]:
    """(first, last) row indexes of each contiguous run of `mode`."""
    runs, start = [], None
    for i, m in enumerate(cols["mode"]):
        if m == mode and start is None:
            start = i
        elif m != mode and start is not None:
            runs.append((start, i - 1))
            start = None
    if start is not None:
        runs.append((start, len(cols["mode"]) - 1))
    return runs


def test_mavsdk_takeoff_position_velocity_and_mission_are_clamped(clamp_stack: tuple[int, fly.Setup]) -> None:
    port, setup = clamp_stack
    seen = run_client(port, "clamp")
    cols = truth(setup)
    h = cols["height"]

    # takeoff with the takeoff height set to 20 m: the PARAM_SET was clamped (MAVSDK reports the mismatch)
    assert seen["set_takeoff_altitude"] != "ok" and seen["MIS_TAKEOFF_ALT"] == pytest.approx(8.5)
    (t0, t1), = stretches(cols, "TAKEOFF")
    takeoff_peak, takeoff_end = max(h[t0:t1 + 1]), h[t1]
    # four OFFBOARD stretches: down to 3 m, position 12 m up, down to 3 m, velocity 3 m/s up
    offboard = stretches(cols, "OFFBOARD")
    assert len(offboard) == 4, offboard
    (p0, p1), (v0, v1) = offboard[1], offboard[3]
    position_peak, position_end = max(h[p0:p1 + 1]), h[p1]
    velocity_peak, velocity_end = max(h[v0:v1 + 1]), h[v1]
    print(f"takeoff to 20 m: peak {takeoff_peak:.3f} m, end {takeoff_end:.3f} m; "
          f"set_position_ned 12 m: from {h[p0]:.2f} m, peak {position_peak:.3f} m, end {position_end:.3f} m; "
          f"set_velocity_ned -3 m/s: from {h[v0]:.2f} m, peak {velocity_peak:.3f} m, end {velocity_end:.3f} m; "
          f"mission heights {seen['mission_heights']}")
    assert 8.5 - TOLERANCE_M <= takeoff_end <= BOUNDARY_M and takeoff_peak <= TAKEOFF_PEAK_M
    assert h[p0] < 4.0 and position_peak <= BOUNDARY_M
    assert BOUNDARY_M - POSITION_MARGIN_M - TOLERANCE_M <= position_end <= BOUNDARY_M
    assert h[v0] < 4.0 and velocity_peak <= VELOCITY_PEAK_M and abs(cols["vz"][v1]) < 0.3
    # the mission's 30 m waypoint was stored at 8.5 m (downloaded back from the simulator)
    assert seen["mission_upload"] == "ok" and seen["mission_heights"] == pytest.approx([5.0, 8.5])
    assert seen["land"] == "ok"
    texts = seen["statustexts"]
    for words in ("MIS_TAKEOFF_ALT 20 -> 8.5", "target 12.0 m -> 8.5 m", "climb 3.00 ->",
                  "mission item 1: 30.0 -> 8.5 m"):
        assert any(words in t for t in texts), (words, texts)
    logs = sorted(Path(setup.gateway_log_dir).glob("gateway-guards-*.csv"))
    assert logs and ",limit," in logs[-1].read_text()


def test_mavsdk_is_refused_takeoff_height_goto_and_mission(deny_stack: tuple[int, fly.Setup, Path]) -> None:
    port, _setup, _out = deny_stack
    seen = run_client(port, "deny")
    print(f"deny: {seen}")
    assert seen["set_takeoff_altitude"] != "ok" and seen["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
    assert "COMMAND_DENIED" in seen["goto"]                      # answered DENIED at once, not a timeout
    assert seen["mission_low"] == "ok" and seen["mission_high"] != "ok"
    assert seen["mission_heights"] == pytest.approx([5.0])       # the vehicle kept the mission it had
    texts = seen["statustexts"]
    for words in ("MIS_TAKEOFF_ALT refused: 20.0 m > 8.5 m", "reposition denied: 30.0 m > 8.5 m", "mission refused: item 1"):
        assert any(words in t for t in texts), (words, texts)


def test_mavproxy_position_in_body_frame_is_clamped(deny_stack: tuple[int, fly.Setup, Path]) -> None:
    """`position 0 0 -15` sends SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED (15 m up from here for
    ArduPilot; absolute for the simulator): from the ground both readings are clamped to 8.5 m. MAVProxy
    sends it once, so the vehicle runs with a long offboard loss timeout and OFFBOARD is entered right after."""
    port, setup, out = deny_stack
    mp = HeadlessMavproxy(f"udpout:127.0.0.1:{port}", out)
    try:
        wait_until(lambda: mp.saw("online system 1"), 30, what="MAVProxy to see the vehicle")
        mark = mp.send("param fetch")
        wait_until(lambda: any(re.search(r"Received \d+ parameters", ln) for ln in mp.lines[mark:]), 20,
                   what="the parameter list")
        mark = mp.send("arm throttle")
        wait_until(lambda: mp.saw("COMPONENT_ARM_DISARM: ACCEPTED", mark), 20, what="the arm ACK")
        mp.send("position 0 0 -15")
        mark = mp.send("long DO_SET_MODE 1 6 0")
        wait_until(lambda: mp.saw("DO_SET_MODE: ACCEPTED", mark), 10, what="OFFBOARD")

        def settled() -> bool:
            cols = fly.read_truth(setup.truth_log)
            recent = cols["z"][-50:]                                  # the last second
            return len(recent) == 50 and max(-z for z in recent) - min(-z for z in recent) < 0.05 \
                and -recent[-1] > 8.0
        wait_until(settled, 30, interval=0.5, what="the vehicle to settle at the clamped target")
    finally:
        mp.stop()
        print("\n".join(mp.lines[-15:]))
    cols = truth(setup)
    h = cols["height"]
    (o0, o1), = stretches(cols, "OFFBOARD")
    peak, end = max(h[o0:o1 + 1]), h[o1]
    print(f"MAVProxy position 0 0 -15 (frame 8): from {h[o0]:.2f} m, peak {peak:.3f} m, end {end:.3f} m")
    assert h[o0] < 0.5 and peak <= BOUNDARY_M
    assert BOUNDARY_M - POSITION_MARGIN_M - TOLERANCE_M <= end <= BOUNDARY_M
