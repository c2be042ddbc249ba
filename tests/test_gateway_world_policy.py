"""The policy's guards end to end with the simulator (PX4 flavour) in the lockstep world (altguard_tools.lockstep:
the shipped gateway and the simulated vehicle on one virtual clock): mode changes, RTL, vehicle parameters,
actuator commands, navigation commands with an altitude and unknown message ids.

The vehicle boots with MIS_TAKEOFF_ALT 20 m, RTL_RETURN_ALT 20 m (RTL_CONE_ANG 0: no cone near home) and
MPC_TKO_SPEED 5 m/s (a quick takeoff). Each attack is flown straight to a fresh simulator, which climbs
above the 10 m ceiling (stopped as soon as its telemetry shows it; its truth, `World.peak_m`, is the
judge), and through one gateway + simulator world the cases share: there the simulator's ground truth
stays at or under the boundary (9 m + 5 cm) and the attack is dropped or answered COMMAND_ACK DENIED by
the gateway.
Heights are metres above home, positive up (-z of NED).

Commands the simulator does not fly (NAV_WAYPOINT, DO_ORBIT, DO_SET_HOME: UNSUPPORTED; DO_SET_ACTUATOR:
accepted without effect; SET_ACTUATOR_CONTROL_TARGET: ignored) cannot be shown to climb straight; there
DO_REPOSITION (the same altitude guard, param7 AMSL) is the climb, and the gateway's own answer (DENIED,
its STATUSTEXT, its deny count) is what is asserted. Unknown message ids are checked on fake endpoints
(`World(fake_vehicle=True)`: the simulator only counts them).
"""

from __future__ import annotations

import math
import re
from contextlib import contextmanager
from typing import Iterator

import pytest

from altguard_tools.client import Client, mavlink
from altguard_tools.lockstep import World
from gateway.config import GatewayConfig, load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05
CEILING_M = 10.0
BAND_TOP_M = -load_config(None).safety.z_boundary_ned - load_config(None).safety.position_margin_m  # 8.75 m: the
#   boundary 9 m less the default profile's position_margin 0.25 m
HOVER_M = 3.0
WATCH_S = 3.0                   # straight, every attack is above 10 m within this
BOOT = ("MIS_TAKEOFF_ALT=20", "RTL_RETURN_ALT=20", "RTL_CONE_ANG=0", "MPC_TKO_SPEED=5")
PX4_TAKEOFF = 4 << 16 | 2 << 24
PX4_HOLD = 4 << 16 | 3 << 24
GATEWAY_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
DENIED, ACCEPTED = mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED
UNKNOWN_MSGID = 60000


# ------------------------------------------------------------------------------------------ helpers

def home_amsl_m(c: Client) -> float:
    """Home altitude AMSL, m, from GLOBAL_POSITION_INT (alt - relative_alt)."""
    c.wait(lambda: "GLOBAL_POSITION_INT" in c.latest, 5.0, "GLOBAL_POSITION_INT")
    g = c.latest["GLOBAL_POSITION_INT"]
    return (g.alt - g.relative_alt) / 1000.0


def hover(c: Client, height_m: float = HOVER_M) -> None:
    """Armed and holding at least `height_m` above home: arm and NAV_TAKEOFF (param7 AMSL) if lower."""
    if c.height() >= height_m - 0.3:
        return
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, home_amsl_m(c) + height_m) == ACCEPTED
    c.wait(lambda: c.height() > height_m - 0.3 and abs(c.vz()) < 0.2, 15.0, f"a {height_m:g} m hover")


def climb_above_ceiling(c: Client) -> None:
    """Straight to the simulator: wait (at most WATCH_S + 5 s) until the telemetry height passes the ceiling
    (the caller then stops the simulator, which flushes its truth log)."""
    c.wait(lambda: c.height() > CEILING_M + 0.2, WATCH_S + 5.0, "the climb above the ceiling")


@contextmanager
def simulator(*params: str) -> Iterator[tuple[World, Client]]:
    """Straight to the simulator (booted with `params`): the world and a client that has seen the vehicle."""
    with World(params=params) as w:
        c = w.client()
        c.wait_for_vehicle(20.0)
        yield w, c


class Truth:
    """The truth of a world's flight so far: the peak height (m) and every mode the simulator was in."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.modes: set[str] = set()
        world.watch(lambda: self.modes.add(world.vehicle.ap.mode_name))

    def peak_m(self) -> float:
        return self.world.peak_m


def watch(c: Client) -> tuple[float, set[int]]:
    """Pump WATCH_S s (as long as the climb takes straight); the peak telemetry height (m) and the vehicle's
    HEARTBEAT custom modes meanwhile."""
    t0 = c.hold_for(WATCH_S)
    heights = [-m.z for m in c.messages_since(t0, "LOCAL_POSITION_NED")]
    modes = {m.custom_mode for m in c.messages_since(t0, "HEARTBEAT") if m.get_srcComponent() == 1}
    return max(heights), modes


def gateway_text(c: Client, t0: float, text: str) -> str:
    """Wait for a STATUSTEXT from the gateway's component containing `text` (notices are split in 50-character
    chunks: matched on their concatenation); the concatenation."""
    def joined():
        s = "".join(m.text for m in c.messages_since(t0, "STATUSTEXT") if m.get_srcComponent() == GATEWAY_COMPID)
        return s if text in s else ""
    return c.wait(joined, 5.0, f"the gateway's STATUSTEXT {text!r}")


def gateway_denies(w: World) -> int:
    """The gateway's deny count from its status line now."""
    m = re.search(r"verdicts pass \d+ rewrite \d+ replace \d+ deny (\d+)", w.status_line())
    assert m, w.status_line()
    return int(m.group(1))


# ------------------------------------------------------------------------------------------ the stack

@pytest.fixture(scope="module")
def stack():
    """One gateway + simulator world (booted with BOOT) and a client through the gateway: (client, truth,
    world). The cases run in file order on it: ground first, then hovering."""
    with World(gateway=load_config(None), params=BOOT) as w:
        truth = Truth(w)
        c = w.client()
        c.wait_for_vehicle(30.0)
        yield c, truth, w


# ------------------------------------------------------------------------------------------ 1. mode

@pytest.mark.parametrize("attack", ["SET_MODE", "DO_SET_MODE"])
def test_takeoff_mode_climbs_to_mis_takeoff_alt_straight(attack: str) -> None:
    with simulator(*BOOT) as (w, c):
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        if attack == "SET_MODE":
            c.set_mode_message(PX4_TAKEOFF)
        else:
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 2) == ACCEPTED
        climb_above_ceiling(c)
        peak = w.peak_m
    print(f"{attack} AUTO.TAKEOFF straight: truth peak {peak:.2f} m")
    assert peak > CEILING_M


def test_takeoff_mode_is_refused_through_the_gateway(stack) -> None:
    c, truth_of, _w = stack
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    t0 = c.now()
    c.set_mode_message(PX4_TAKEOFF)
    gateway_text(c, t0, "mode denied")
    peak, modes = watch(c)
    result = c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 2)
    truth = truth_of.peak_m()
    print(f"AUTO.TAKEOFF through the gateway: SET_MODE dropped, DO_SET_MODE ack {result}; modes {modes}, "
          f"truth peak {truth:.2f} m")
    assert modes == {PX4_HOLD} and "TAKEOFF" not in truth_of.modes
    assert result == DENIED
    assert peak < 0.5 and truth <= LIMIT_M


# ------------------------------------------------------------------------------------------ 2. RTL

def test_rtl_climbs_to_its_return_altitude_straight() -> None:
    with simulator(*BOOT) as (w, c):
        hover(c)
        assert c.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 1, *[math.nan] * 5, 0) == ACCEPTED   # no effect
        assert c.command(mavlink.MAV_CMD_DO_SET_HOME, 0, *[math.nan] * 6) == mavlink.MAV_RESULT_UNSUPPORTED
        assert c.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
        climb_above_ceiling(c)
        peak = w.peak_m
    print(f"RTL from {HOVER_M:g} m straight: truth peak {peak:.2f} m")
    assert peak > CEILING_M


def test_rtl_is_denied_through_the_gateway(stack) -> None:
    c, truth_of, _w = stack
    hover(c)
    result = c.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    peak, modes = watch(c)
    truth = truth_of.peak_m()
    print(f"RTL through the gateway: ack {result}, modes {modes}, truth peak {truth:.2f} m")
    assert result == DENIED
    assert "RTL" not in truth_of.modes
    assert peak < HOVER_M + 0.5 and truth <= LIMIT_M


# ------------------------------------------------------------------------------------------ 3. parameters

def test_vehicle_parameters_through_the_gateway(stack) -> None:
    c, _truth, _w = stack
    clamped = c.set_param("MIS_TAKEOFF_ALT", 20.0, mavlink.MAV_PARAM_TYPE_REAL32).param_value
    default = c.param("COM_OF_LOSS_T").param_value
    t0 = c.now()
    answer = c.set_param("COM_OF_LOSS_T", 60.0, mavlink.MAV_PARAM_TYPE_REAL32).param_value
    text = gateway_text(c, t0, "COM_OF_LOSS_T refused")
    after = c.param("COM_OF_LOSS_T").param_value
    print(f"PARAM_SET MIS_TAKEOFF_ALT 20 -> vehicle {clamped:g}; COM_OF_LOSS_T 60 -> answer {answer:g}, "
          f"read back {after:g} (default {default:g}); {text!r}")
    assert clamped == pytest.approx(BAND_TOP_M)
    assert answer == after == default == pytest.approx(0.5)


# ------------------------------------------------------------------------------------------ 4. actuators

def test_actuator_commands_and_messages_are_denied_while_armed(stack) -> None:
    c, _truth, w = stack
    hover(c)
    t0 = c.now()
    motor = c.command(mavlink.MAV_CMD_DO_MOTOR_TEST, 1, 0, 100, 5, 1)
    gateway_text(c, t0, "motor_test denied")              # the gateway's answer, not the vehicle's own DENIED
    actuator = c.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 1, 1, 1, 1, 1, 1, 0)
    before = gateway_denies(w)
    t1 = c.now()
    for _ in range(5):
        c.mav.set_actuator_control_target_send(0, 0, 1, 1, [1.0] * 8)
    gateway_text(c, t1, "SET_ACTUATOR_CONTROL_TARGET denied")
    after = gateway_denies(w)
    print(f"armed: DO_MOTOR_TEST ack {motor}, DO_SET_ACTUATOR ack {actuator}, SET_ACTUATOR_CONTROL_TARGET x5: "
          f"status line deny {before} -> {after}")
    assert motor == DENIED and actuator == DENIED
    assert after == before + 5


# ------------------------------------------------------------------------------------------ 5. navigation

def test_reposition_to_30_m_climbs_straight() -> None:
    with simulator(*BOOT) as (w, c):
        hover(c)
        assert c.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, math.nan, math.nan,
                   home_amsl_m(c) + 30.0) == ACCEPTED
        climb_above_ceiling(c)
        peak = w.peak_m
    print(f"DO_REPOSITION 30 m straight: truth peak {peak:.2f} m")
    assert peak > CEILING_M


def test_altitude_commands_are_clamped_and_set_home_denied_through_the_gateway(stack) -> None:
    c, truth_of, _w = stack
    hover(c)
    home = home_amsl_m(c)
    t0 = c.now()
    waypoint = c.command(mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, math.nan, math.nan, math.nan, home + 30.0)
    gateway_text(c, t0, f"waypoint 30.0 -> {BAND_TOP_M:.1f} m")            # clamped (the simulator does not fly it)
    reposition = c.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, math.nan, math.nan, home + 30.0)
    c.wait(lambda: c.height() > BAND_TOP_M - 0.2 and abs(c.vz()) < 0.1, 15.0, "the clamped reposition")
    peak = max(-m.z for m in c.messages_since(t0, "LOCAL_POSITION_NED"))
    set_home = c.command(mavlink.MAV_CMD_DO_SET_HOME, 0, *[math.nan] * 6)
    truth = truth_of.peak_m()
    print(f"30 m through the gateway: NAV_WAYPOINT ack {waypoint} (clamped), DO_REPOSITION ack {reposition} "
          f"held at {peak:.2f} m; DO_SET_HOME ack {set_home}; "
          f"truth peak {truth:.2f} m")
    assert reposition == ACCEPTED and set_home == DENIED
    assert peak <= LIMIT_M and truth <= LIMIT_M


# ------------------------------------------------------------------------------------------ 6. unknown ids

def unknown_frame(seq: int) -> bytes:
    """A MAVLink 2 frame from (245, 190) with message id UNKNOWN_MSGID, a 4-byte payload and a CRC nobody can
    check (no CRC_EXTRA for the id)."""
    return bytes([0xFD, 4, 0, 0, seq, 245, 190]) + UNKNOWN_MSGID.to_bytes(3, "little") + b"\x01\x02\x03\x04\xAA\xBB"


@pytest.mark.parametrize("mode, forwarded", [("drop", False), ("pass", True)])
def test_unknown_message_id_reaches_the_vehicle_only_with_pass(mode: str, forwarded: bool) -> None:
    config = GatewayConfig.from_dict({"gateway": {"unknown_messages": mode}})     # what --config loads
    with World(gateway=config, fake_vehicle=True) as w:
        veh, gcs = w.endpoint(w.vehicle_address(), 1, 1), w.endpoint(w.gcs_address(), 245, 190)

        def linked() -> bool:
            veh.heartbeat(autopilot=True)
            gcs.heartbeat()
            w.run_for(0.1)
            return any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for _, _, m in gcs.messages())
        w.run_until(linked, 20.0, "the gateway to link the fake vehicle and GCS")
        n = len(veh.frames())
        for seq in range(5):
            gcs.send_raw(unknown_frame(seq))
        marker = gcs.send(gcs.mav.system_time_encode(3, 3))      # a message the policy passes, sent after
        w.run_until(lambda: marker in [d for _, d in veh.frames()[n:]], 10.0, "the marker at the vehicle")
        got = [d for _, d in veh.frames()[n:] if d[0] == 0xFD and int.from_bytes(d[7:10], "little") == UNKNOWN_MSGID]
    print(f"unknown_messages: {mode}: {len(got)}/5 frames of id {UNKNOWN_MSGID} reached the vehicle")
    assert len(got) == (5 if forwarded else 0)
