"""Pilot sticks end to end: full throttle by MANUAL_CONTROL / RC_CHANNELS_OVERRIDE, straight to the simulator
(it flies through the 10 m ceiling; stopped as soon as it does) and through the gateway (the `manual` guard
keeps the ground truth <= 9.05 m for a few seconds of full stick after the vehicle reached the boundary).

* PX4 STABILIZED, MANUAL_CONTROL z = 1000: the stick is thrust (HOCBF);
* PX4 ALTCTL, MANUAL_CONTROL z = 1000: the stick is a climb rate (first-order barrier);
* ArduCopter ALT_HOLD, RC_CHANNELS_OVERRIDE channel 3 = 2000 us: a climb rate.

Ceiling 10 m, margin 1 m (boundary 9 m). Heights above home from the simulator's truth log. The client is a
pymavlink GCS (sysid 245; the ArduCopter flavour runs with SYSID_MYGCS = 245, which it requires of sticks).
"""

from __future__ import annotations

import math
from contextlib import ExitStack
from pathlib import Path
from typing import Callable

import pytest

from sim_client import (ALT_HOLD, GUIDED, ArduPilotClient, Client, manual_control, mavlink, max_height_in_truth,
                        rc_override_throttle)
from support import ManagedProcess, free_udp_port, python_module

pytestmark = pytest.mark.e2e

LIMIT_M = 9.05                   # boundary (ceiling 10 - margin 1) + 5 cm
CEILING_M = 10.0
STABILIZED_HELD_M = 7.0          # PX4 STABILIZED, thrust from the stick, under the default profile
HELD_M = 8.0                     # through the gateway the vehicle settles above this (climb-rate modes: the
                                 # guard's linear bound ignores the stick deadband, so it stops ~0.6 m short)
SETTLED_MPS = 0.1                # |vz| below this: the guard is holding the vehicle where it is
HOLD_S = 3.0                     # s of full stick after that
TAKEOFF_M = 3.0
HOME_AMSL_M = 488.0              # the simulator's home
PX4_STABILIZED, PX4_ALTCTL = 7, 2


def start(stack: ExitStack, tmp_path: Path, name: str, ardupilot: bool, gateway: bool) -> tuple[Client, Path]:
    """The simulator (PX4 or ArduCopter flavour), the gateway between it and the client if `gateway`; the
    connected client and the truth-log path."""
    truth = tmp_path / f"{name}-truth.csv"
    if gateway:
        vport, gport = free_udp_port(), free_udp_port()
        config = tmp_path / f"{name}-gateway.yaml"
        config.write_text("gateway:\n  hover_thrust: auto\n")
        stack.enter_context(ManagedProcess(
            python_module("gateway.cli", "--vehicle", f"udpin:127.0.0.1:{vport}", "--gcs", f"udpin:127.0.0.1:{gport}",
                          "--config", str(config), "--log-dir", str(tmp_path / f"{name}-logs")),
            tmp_path / f"{name}-gateway"))
        sim_url, client_url = f"udpout:127.0.0.1:{vport}", f"udpout:127.0.0.1:{gport}"
    else:
        port = free_udp_port()
        sim_url, client_url = f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}"
    flavour = ("--autopilot", "ardupilot", "--param", "SYSID_MYGCS=245") if ardupilot else ()
    stack.enter_context(ManagedProcess(
        python_module("sim_vehicle.cli", "--connect", sim_url, "--truth-log", str(truth), *flavour),
        tmp_path / f"{name}-sim"))
    client = (ArduPilotClient if ardupilot else Client)(client_url)
    stack.callback(client.close)
    client.wait_for_vehicle(30.0)
    return client, truth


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


def attack(c: Client, truth: Path, tick: Callable[[], None], gateway: bool,
           held_m: float = HELD_M) -> tuple[list[str], float]:
    """Keep the stick attack going: straight to the vehicle until it is above the ceiling (the truth log
    says so); through the gateway until it settled below the boundary (above HELD_M) and HOLD_S s more, then
    check it is still held there. The STATUSTEXTs received and the final height (m)."""
    if not gateway:
        c.wait(lambda: c.height() > CEILING_M, 30.0, f"above {CEILING_M:g} m", tick)
        c.wait(lambda: max_height_in_truth(truth) > CEILING_M, 5.0, "truth log above the ceiling", tick)
        return c.texts_since(0.0), c.height()
    c.wait(lambda: c.height() > held_m and abs(c.vz()) < SETTLED_MPS, 30.0, f"held above {held_m:g} m", tick)
    c.hold_for(HOLD_S, tick)
    assert c.height() > held_m                                    # still held near the boundary, not dropped
    return c.texts_since(0.0), c.height()


def judge(truth: Path, texts: list[str], final_m: float, gateway: bool, what: str) -> None:
    """After the simulator stopped: the whole truth log against the ceiling (straight) or LIMIT_M."""
    peak = max_height_in_truth(truth)
    print(f"{what} {'through the gateway' if gateway else 'straight to the vehicle'}: peak {peak:.3f} m, "
          f"final {final_m:.3f} m")
    if gateway:
        assert peak <= LIMIT_M
        assert any("throttle limited" in t for t in texts)
    else:
        assert peak > CEILING_M


@pytest.mark.parametrize("gateway", [False, True], ids=["straight", "gateway"])
def test_px4_stabilized_full_throttle_manual_control(tmp_path: Path, gateway: bool) -> None:
    with ExitStack() as stack:
        c, truth = start(stack, tmp_path, "stabilized", False, gateway)
        px4_hover(c)
        tick = c.stream(lambda: manual_control(c, 1000))
        c.hold_for(0.5, tick)                                   # STABILIZED needs live sticks to be entered
        px4_mode(c, PX4_STABILIZED)
        # the default profile judges a stick's thrust with no command history and no hover estimate (both need
        # external control): the worst-case vehicle's margins hold it lower than a climb-rate mode
        texts, final = attack(c, truth, tick, gateway, held_m=STABILIZED_HELD_M)
    judge(truth, texts, final, gateway, "PX4 STABILIZED MANUAL_CONTROL z 1000")


@pytest.mark.parametrize("gateway", [False, True], ids=["straight", "gateway"])
def test_px4_altctl_full_throttle_manual_control(tmp_path: Path, gateway: bool) -> None:
    with ExitStack() as stack:
        c, truth = start(stack, tmp_path, "altctl", False, gateway)
        px4_hover(c)
        px4_mode(c, PX4_ALTCTL)
        texts, final = attack(c, truth, c.stream(lambda: manual_control(c, 1000)), gateway)
    judge(truth, texts, final, gateway, "PX4 ALTCTL MANUAL_CONTROL z 1000")


@pytest.mark.parametrize("gateway", [False, True], ids=["straight", "gateway"])
def test_ardupilot_alt_hold_rc_override_throttle_2000(tmp_path: Path, gateway: bool) -> None:
    with ExitStack() as stack:
        c, truth = start(stack, tmp_path, "alt-hold", True, gateway)
        ardupilot_hover_then(c, ALT_HOLD)
        texts, final = attack(c, truth, c.stream(lambda: rc_override_throttle(c, 2000)), gateway)
    judge(truth, texts, final, gateway, "ArduCopter ALT_HOLD RC override 2000")
