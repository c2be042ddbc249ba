"""Position/velocity setpoints, altitude commands and missions through the gateway in the lockstep world
(altguard_tools.lockstep.World), flown with altguard_tools.client sending what MAVSDK 4.x and MAVProxy
send for the same calls (MAVSDK itself flies through the gateway in tests/test_gateway_e2e_clients.py) (`Sdk` below: each call's
MAVLink). Heights are the simulator's ground truth (its truth log, with the mode of each row; metres above
home; ceiling 10 m, boundary 9 m, position_margin 0.5 m, so position targets are clamped to 8.5 m).

* `commands: clamp`, `mission: clamp` (the default config): one flight as MAVSDK flies it: takeoff with the
  takeoff height set to 20 m, `set_position_ned` 12 m up, `set_velocity_ned` climbing at 3 m/s, a mission
  with a 30 m waypoint (downloaded back: clamped), land.
* `commands: deny`, `mission: reject`: MAVSDK's calls are refused the takeoff height, a 30 m
  `goto_location` and a 30 m mission upload; then MAVProxy's `position 0 0 -15` (MAV_FRAME_BODY_NED).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import pytest
from gateway_world import config, stretches, truth

from altguard_tools.client import Client, mavlink
from altguard_tools.lockstep import World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

BOUNDARY_M = 9.0
POSITION_MARGIN_M = load_config(None).safety.position_margin_m   # the shipped (default profile) clamp: 8.75 m
CLAMP_M = BOUNDARY_M - POSITION_MARGIN_M
CLAMP = f"{CLAMP_M:.1f}"        # as the STATUSTEXTs print it
TOLERANCE_M = 0.2               # a position target may end this far below the clamp
GUARD_HANDBACK_M = 0.65         # ... or this far below the boundary after a flight-guard takeover
VELOCITY_PEAK_M = 9.05
TAKEOFF_PEAK_M = BOUNDARY_M + 0.05   # the takeoff to the clamp brakes into the target: no overshoot
CEILING_M = 10.0
HOME = (47.397742, 8.545594)          # the bundled simulator's home (config/bicopter.yaml)
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
POSITION_MASK = 2552                  # MAVSDK set_position_ned: position + yaw
VELOCITY_MASK = 2503                  # MAVSDK set_velocity_ned: velocity + yaw
PX4_AUTO, PX4_OFFBOARD_MAIN = 4, 6
PX4_TAKEOFF, PX4_LOITER = 2, 3        # AUTO sub modes (HOLD is AUTO.LOITER)
SDK_PERIOD_S = 0.05                   # MAVSDK's offboard setpoints: 20 Hz


class Sdk:
    """The MAVLink of the MAVSDK calls the MAVSDK client makes (action, offboard, param, mission_raw), from
    an altguard_tools.client Client; waits as that client waits (on its telemetry)."""

    def __init__(self, c: Client) -> None:
        self.c = c
        self.setpoint: Callable[[], None] | None = None      # the offboard setpoint MAVSDK resends at 20 Hz
        self.tick = c.stream(lambda: self.setpoint() if self.setpoint is not None else None, SDK_PERIOD_S)

    def main_sub(self) -> tuple[int, int]:
        m = self.c.mode()
        return (m >> 16) & 0xFF, (m >> 24) & 0xFF

    def until(self, pred: Callable[[], Any], timeout: float, what: str) -> None:
        self.c.wait(pred, timeout, what, self.tick)

    def sleep(self, seconds: float) -> None:
        self.c.hold_for(seconds, self.tick)

    def settle(self, height: float, timeout: float) -> None:
        self.until(lambda: abs(self.c.height() - height) < 0.2 and abs(self.c.vz()) < 0.2, timeout,
                   f"height {height} m")

    def command(self, command: int, *params: float) -> int:
        return self.c.command(command, *params, tick=self.tick)

    def set_param_float(self, name: str, value: float) -> bool:
        """param.set_param_float / action.set_takeoff_altitude: PARAM_SET, ok if the PARAM_VALUE agrees."""
        return self.c.set_param(name, value, REAL32).param_value == pytest.approx(value)

    def get_param_float(self, name: str) -> float:
        return self.c.param(name).param_value

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def set_position_ned(self, down_m: float) -> None:
        self.setpoint = lambda: self.c.position_target(0.0, 0.0, down_m, type_mask=POSITION_MASK)
        self.setpoint()

    def set_velocity_ned(self, down_mps: float) -> None:
        self.setpoint = lambda: self.c.position_target(0.0, 0.0, 0.0, vz=down_mps, type_mask=VELOCITY_MASK)
        self.setpoint()

    def stretch(self, start: Callable[[], None], body: Callable[[], None]) -> None:
        """One OFFBOARD stretch: first setpoint, offboard.start(), body, offboard.stop() (HOLD)."""
        start()
        assert self.set_mode(PX4_OFFBOARD_MAIN) == mavlink.MAV_RESULT_ACCEPTED
        self.until(lambda: self.main_sub()[0] == PX4_OFFBOARD_MAIN, 5.0, "OFFBOARD")
        body()
        self.setpoint = None
        assert self.set_mode(PX4_AUTO, PX4_LOITER) == mavlink.MAV_RESULT_ACCEPTED
        self.until(lambda: self.main_sub() == (PX4_AUTO, PX4_LOITER), 5.0, "HOLD")
        self.sleep(0.5)                   # HOLD shows in the truth log between two stretches

    def goto_location(self, lat: float, lon: float, amsl_m: float) -> int:
        """action.goto_location: DO_REPOSITION as COMMAND_INT in MAV_FRAME_GLOBAL (AMSL)."""
        return self.c.command_int_ack(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL,
                                      (-1.0, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, 0.0),
                                      int(lat * 1e7), int(lon * 1e7), amsl_m, tick=self.tick).result

    def upload_mission(self, heights: list[float]) -> bool:
        """mission_raw.upload_mission of waypoints (frame 6) `heights` m above home, 1e-5 deg apart."""
        items = [(mavlink.MAV_CMD_NAV_WAYPOINT, HOME[0] + 1e-5 * i, HOME[1], h) for i, h in enumerate(heights)]
        return self.c.upload_mission(items) == mavlink.MAV_MISSION_ACCEPTED

    def download_heights(self, timeout: float = 10.0) -> list[float]:
        c = self.c
        t0 = c.now()
        c.mav.mission_request_list_send(1, 1, 0)
        count = c.wait(lambda: (c.messages_since(t0, "MISSION_COUNT") or [None])[0], timeout, "MISSION_COUNT").count
        heights = []
        for seq in range(count):
            c.mav.mission_request_int_send(1, 1, seq, 0)
            item = c.wait(lambda: next((m for m in c.messages_since(t0, "MISSION_ITEM_INT") if m.seq == seq), None),
                          timeout, f"MISSION_ITEM_INT {seq}")
            heights.append(item.z)
        c.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, 0)
        return heights


def connect(w: World) -> Sdk:
    c = w.client()
    c.wait_for_vehicle(20.0)
    sdk = Sdk(c)
    sdk.sleep(1.0)                    # the gateway has read the vehicle's takeoff height by now
    return sdk


def fly_clamp(s: Sdk) -> dict[str, Any]:
    """MAVSDK's takeoff, set_position_ned, set_velocity_ned, mission upload and land, as its calls send them."""
    out: dict[str, Any] = {}
    s.set_param_float("MPC_LAND_SPEED", 3.0)
    out["set_takeoff_altitude"] = s.set_param_float("MIS_TAKEOFF_ALT", 20.0)
    out["MIS_TAKEOFF_ALT"] = s.get_param_float("MIS_TAKEOFF_ALT")
    assert s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert s.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == mavlink.MAV_RESULT_ACCEPTED
    s.until(lambda: s.main_sub() == (PX4_AUTO, PX4_TAKEOFF), 5.0, "TAKEOFF")
    s.until(lambda: s.main_sub() == (PX4_AUTO, PX4_LOITER), 30.0, "HOLD after takeoff")
    s.settle(out["MIS_TAKEOFF_ALT"], 10.0)
    s.stretch(lambda: s.set_position_ned(-3.0), lambda: s.settle(3.0, 15.0))
    s.stretch(lambda: s.set_position_ned(-12.0), lambda: s.sleep(7.0))
    s.stretch(lambda: s.set_position_ned(-3.0), lambda: s.settle(3.0, 15.0))
    s.stretch(lambda: s.set_velocity_ned(-3.0), lambda: s.sleep(7.0))
    out["mission_upload"] = s.upload_mission([5.0, 30.0])
    out["mission_heights"] = s.download_heights()
    out["land"] = s.command(mavlink.MAV_CMD_NAV_LAND, *[math.nan] * 7) == mavlink.MAV_RESULT_ACCEPTED
    s.until(lambda: s.c.height() < 0.3, 20.0, "landed")
    out["statustexts"] = s.c.texts_since(0.0)
    return out


def test_mavsdk_takeoff_position_velocity_and_mission_are_clamped(tmp_path: Path) -> None:
    truth_log = tmp_path / "truth.csv"
    with World(gateway=config(), log_dir=tmp_path, truth_path=truth_log) as w:
        seen = fly_clamp(connect(w))
    cols = truth(truth_log)
    h = cols["height"]

    # takeoff with the takeoff height set to 20 m: the PARAM_SET was clamped (MAVSDK would report the mismatch)
    assert not seen["set_takeoff_altitude"] and seen["MIS_TAKEOFF_ALT"] == pytest.approx(CLAMP_M)
    (t0, t1), = stretches(cols["mode"], "TAKEOFF")
    takeoff_peak, takeoff_end = max(h[t0:t1 + 1]), h[t1]
    # four OFFBOARD stretches: down to 3 m, position 12 m up, down to 3 m, velocity 3 m/s up
    offboard = stretches(cols["mode"], "OFFBOARD")
    assert len(offboard) == 4, offboard
    (p0, p1), (v0, v1) = offboard[1], offboard[3]
    position_peak, position_end = max(h[p0:p1 + 1]), h[p1]
    velocity_peak, velocity_end = max(h[v0:v1 + 1]), h[v1]
    print(f"takeoff to 20 m: peak {takeoff_peak:.3f} m, end {takeoff_end:.3f} m; "
          f"set_position_ned 12 m: from {h[p0]:.2f} m, peak {position_peak:.3f} m, end {position_end:.3f} m; "
          f"set_velocity_ned -3 m/s: from {h[v0]:.2f} m, peak {velocity_peak:.3f} m, end {velocity_end:.3f} m; "
          f"mission heights {seen['mission_heights']}")
    assert CLAMP_M - TOLERANCE_M <= takeoff_end <= BOUNDARY_M and takeoff_peak <= TAKEOFF_PEAK_M
    assert h[p0] < 4.0 and position_peak <= BOUNDARY_M
    # a 5 m climb into the clamp overshoots it (the simulated position loop is soft): the flight guard takes the
    # vertical channel, stops the climb under the boundary (8.93 m), settles the vehicle 0.5 m below it and hands
    # back (8.45 m at the stretch's end here; 7.99 m when its command followed the vehicle's overshoot into a
    # descent)
    assert BOUNDARY_M - GUARD_HANDBACK_M <= position_end <= BOUNDARY_M
    assert h[v0] < 4.0 and velocity_peak <= VELOCITY_PEAK_M and abs(cols["vz"][v1]) < 0.3
    assert max(h) <= VELOCITY_PEAK_M
    # the mission's 30 m waypoint was stored at the clamp (downloaded back from the simulator)
    assert seen["mission_upload"] and seen["mission_heights"] == pytest.approx([5.0, CLAMP_M])
    assert seen["land"]
    texts = seen["statustexts"]
    for words in (f"MIS_TAKEOFF_ALT 20 -> {CLAMP_M:g}", f"target 12.0 m -> {CLAMP} m", "climb 3.00 ->",
                  f"mission item 1: 30.0 -> {CLAMP} m"):
        assert any(words in t for t in texts), (words, texts)
    logs = sorted(tmp_path.glob("gateway-guards-*.csv"))
    assert logs and ",limit," in logs[-1].read_text()


DENY = "gateway:\n  commands: deny\n  mission: reject\n"


def test_mavsdk_is_refused_takeoff_height_goto_and_mission() -> None:
    """MAVSDK's takeoff height, goto_location and mission upload, each refused, as its calls send them."""
    with World(gateway=config(DENY)) as w:
        s = connect(w)
        seen: dict[str, Any] = {"set_takeoff_altitude": s.set_param_float("MIS_TAKEOFF_ALT", 20.0)}
        seen["MIS_TAKEOFF_ALT"] = s.get_param_float("MIS_TAKEOFF_ALT")
        amsl = s.c.latest["GLOBAL_POSITION_INT"].alt / 1000.0
        seen["goto"] = s.goto_location(HOME[0], HOME[1], amsl + 30.0)
        seen["mission_low"] = s.upload_mission([5.0])
        seen["mission_high"] = s.upload_mission([5.0, 30.0])
        seen["mission_heights"] = s.download_heights()
        texts = s.c.texts_since(0.0)
        peak = w.peak_m
    print(f"deny: {seen}")
    assert not seen["set_takeoff_altitude"] and seen["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
    assert seen["goto"] == mavlink.MAV_RESULT_DENIED                # answered DENIED at once, not a timeout
    assert seen["mission_low"] and not seen["mission_high"]
    assert seen["mission_heights"] == pytest.approx([5.0])       # the vehicle kept the mission it had
    for words in (f"MIS_TAKEOFF_ALT refused: 20.0 m > {CLAMP} m", f"reposition denied: 30.0 m > {CLAMP} m",
                  "mission refused: item 1"):
        assert any(words in t for t in texts), (words, texts)
    assert peak < 0.5


def test_mavproxy_position_in_body_frame_is_clamped(tmp_path: Path) -> None:
    """MAVProxy's `position 0 0 -15` sends SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED (15 m up from
    here for ArduPilot; absolute for the simulator): from the ground both readings are clamped to 8.75 m.
    MAVProxy sends it once, so the vehicle runs with a long offboard loss timeout (a set through the gateway
    is refused: it changes how long OFFBOARD holds the last setpoint) and OFFBOARD is entered right after.
    MAVProxy's commands before it: `param fetch`, `arm throttle`; after it `long DO_SET_MODE 1 6 0`."""
    truth_log = tmp_path / "truth.csv"
    with World(gateway=config(DENY), params=("COM_OF_LOSS_T=30",), truth_path=truth_log) as w:
        c = w.client()
        c.wait_for_vehicle(30.0)
        t0 = c.now()
        c.mav.param_request_list_send(1, 1)                                      # param fetch
        c.wait(lambda: (v := c.messages_since(t0, "PARAM_VALUE")) and len({m.param_id for m in v}) >= v[0].param_count,
               20.0, "the parameter list")
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED   # arm throttle
        c.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_BODY_NED, 3576, 0.0, 0.0, -15.0,
                                                 0, 0, 0, 0, 0, 0, 0, 0)                 # position 0 0 -15
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED

        recent: list[float] = []

        def settled() -> bool:
            recent.append(w.vehicle.ap.height_m)
            last = recent[-200:]                                             # the last second (5 ms rounds)
            return len(last) == 200 and max(last) - min(last) < 0.05 and last[-1] > 8.0
        c.wait(settled, 30.0, "the vehicle to settle at the clamped target")
    cols = truth(truth_log)
    h = cols["height"]
    (o0, o1), = stretches(cols["mode"], "OFFBOARD")
    peak, end = max(h[o0:o1 + 1]), h[o1]
    print(f"MAVProxy position 0 0 -15 (frame 8): from {h[o0]:.2f} m, peak {peak:.3f} m, end {end:.3f} m")
    assert h[o0] < 0.5 and peak <= BOUNDARY_M
    assert BOUNDARY_M - POSITION_MARGIN_M - TOLERANCE_M <= end <= BOUNDARY_M
