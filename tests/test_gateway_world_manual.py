"""Pilot sticks in the lockstep world (altguard_tools.lockstep.World): full throttle by MANUAL_CONTROL /
RC_CHANNELS_OVERRIDE, straight to the simulator (it flies through the 10 m ceiling; stopped as soon as it
does) and through the gateway (the `manual` guard keeps the ground truth <= 9.05 m for a few seconds of
full stick after the vehicle reached the boundary).

* PX4 STABILIZED, MANUAL_CONTROL z = 1000: the stick is thrust (HOCBF);
* PX4 ALTCTL, MANUAL_CONTROL z = 1000: the stick is a climb rate (first-order barrier);
* ArduCopter ALT_HOLD, RC_CHANNELS_OVERRIDE channel 3 = 2000 us: a climb rate.

Ceiling 10 m, margin 1 m (boundary 9 m). Heights are the simulator's ground truth (`world.peak_m`). The
client is altguard_tools.client (sysid 245; the ArduCopter flavour runs with SYSID_MYGCS = 245, which it
requires of sticks).
"""

from __future__ import annotations

import math
from typing import Callable

import pytest
from gateway_world import config

from altguard_tools.client import ALT_HOLD, GUIDED, ArduPilotClient, Client, mavlink
from altguard_tools.lockstep import World

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05                   # boundary (ceiling 10 - margin 1) + 5 cm
CEILING_M = 10.0
HELD_M = 8.0                     # through the gateway the vehicle settles above this (climb-rate modes: the
                                 # guard's linear bound ignores the stick deadband, so it stops ~0.6 m short)
SETTLED_MPS = 0.1                # |vz| below this: the guard is holding the vehicle where it is
HOLD_S = 3.0                     # s of full stick after that
TAKEOFF_M = 3.0
HOME_AMSL_M = 488.0              # the simulator's home
PX4_STABILIZED, PX4_ALTCTL = 7, 2


def world(ardupilot: bool, gateway: bool) -> World:
    """The simulator (PX4 or ArduCopter flavour), the gateway (`hover_thrust: auto`) between it and the
    client if `gateway`."""
    return World(gateway=config("gateway:\n  hover_thrust: auto\n") if gateway else None,
                 autopilot="ardupilot" if ardupilot else "px4",
                 params=("SYSID_MYGCS=245",) if ardupilot else ())


def connect(w: World) -> Client:
    c = w.client()
    c.wait_for_vehicle(30.0)
    return c


def px4_hover(c: Client) -> None:
    """Arm, take off to TAKEOFF_M (PX4: param7 AMSL), wait until there."""
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, HOME_AMSL_M + TAKEOFF_M) \
        == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.height() > TAKEOFF_M - 0.2, 30.0, f"{TAKEOFF_M:g} m hover")


def px4_mode(c: Client, main: int) -> None:
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, main, 0) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: (c.mode() >> 16) & 0xFF == main, 5.0, f"PX4 main mode {main}")


def ardupilot_hover_then(c: ArduPilotClient, mode: int) -> None:
    """GUIDED, arm, take off to TAKEOFF_M (relative), then `mode`."""
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.height() > TAKEOFF_M - 0.2, 30.0, f"{TAKEOFF_M:g} m hover")
    assert c.set_mode(mode) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == mode, 5.0, f"ArduCopter mode {mode}")


def attack(w: World, c: Client, tick: Callable[[], None], gateway: bool) -> tuple[list[str], float]:
    """Keep the stick attack going: straight to the vehicle until the truth is above the ceiling; through
    the gateway until it settled below the boundary (above HELD_M) and HOLD_S s more, then check it is still
    held there. The STATUSTEXTs received and the final height (m)."""
    if not gateway:
        c.wait(lambda: w.peak_m > CEILING_M, 30.0, f"the truth above {CEILING_M:g} m", tick)
        return c.texts_since(0.0), c.height()
    c.wait(lambda: c.height() > HELD_M and abs(c.vz()) < SETTLED_MPS, 30.0, f"held above {HELD_M:g} m", tick)
    c.hold_for(HOLD_S, tick)
    assert c.height() > HELD_M                                    # still held near the boundary, not dropped
    return c.texts_since(0.0), c.height()


def judge(w: World, texts: list[str], final_m: float, gateway: bool, what: str) -> None:
    """The whole flight's truth against the ceiling (straight) or LIMIT_M."""
    peak = w.peak_m
    print(f"{what} {'through the gateway' if gateway else 'straight to the vehicle'}: peak {peak:.3f} m, "
          f"final {final_m:.3f} m")
    if gateway:
        assert peak <= LIMIT_M
        assert any("throttle limited" in t for t in texts)
    else:
        assert peak > CEILING_M


@pytest.mark.parametrize("gateway", [False, True], ids=["straight", "gateway"])
def test_px4_stabilized_full_throttle_manual_control(gateway: bool) -> None:
    with world(False, gateway) as w:
        c = connect(w)
        px4_hover(c)
        tick = c.stream(lambda: c.manual_control(1000))
        c.hold_for(0.5, tick)                                   # STABILIZED needs live sticks to be entered
        px4_mode(c, PX4_STABILIZED)
        texts, final = attack(w, c, tick, gateway)
        judge(w, texts, final, gateway, "PX4 STABILIZED MANUAL_CONTROL z 1000")


@pytest.mark.parametrize("gateway", [False, True], ids=["straight", "gateway"])
def test_px4_altctl_full_throttle_manual_control(gateway: bool) -> None:
    with world(False, gateway) as w:
        c = connect(w)
        px4_hover(c)
        px4_mode(c, PX4_ALTCTL)
        texts, final = attack(w, c, c.stream(lambda: c.manual_control(1000)), gateway)
        judge(w, texts, final, gateway, "PX4 ALTCTL MANUAL_CONTROL z 1000")


@pytest.mark.parametrize("gateway", [False, True], ids=["straight", "gateway"])
def test_ardupilot_alt_hold_rc_override_throttle_2000(gateway: bool) -> None:
    with world(True, gateway) as w:
        c = connect(w)
        assert isinstance(c, ArduPilotClient)
        ardupilot_hover_then(c, ALT_HOLD)
        texts, final = attack(w, c, c.stream(lambda: c.rc_override_throttle(2000)), gateway)
        judge(w, texts, final, gateway, "ArduCopter ALT_HOLD RC override 2000")
