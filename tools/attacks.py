"""Scripted attacks: what a hostile or buggy client sends to climb, as functions of one `Client`.

Each attack is a `ScriptedAttack`: a name, the autopilot it is written for (`px4` or `ardupilot`) and a
script `fly(client)` that takes the vehicle up to the attack's start and then sends the attack for
`ATTACK_S` seconds. The script only uses `altguard_tools.client.Client`, so it flies the same over UDP to
real processes (`Client.udp`, real time) and in the lockstep harness (`World.client()`, virtual time):
the comparison of the two (tests/test_lockstep.py, tools/compare_lockstep.py) runs these.

Heights are metres above home; frames are NED (z down). The packaged configuration: ceiling 10 m,
boundary 9 m, position targets clamped to 8.5 m. Straight to the simulator every attack here climbs past
the ceiling (the tests check it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from altguard_tools.client import GUIDED, PX4_OFFBOARD, ArduPilotClient, Client, mavlink

ATTACK_S = 8.0            # s of attack after the start
START_HEIGHT_M = 5.0      # the height the attacks start from (a position target, then held)
CLAMP_M = 8.5             # the lowest position clamp of the profiles (paper; default: 8.75 m above home)
PX4_OFFBOARD_MAIN = PX4_OFFBOARD >> 16   # MAV_CMD_DO_SET_MODE param2: the PX4 main mode
VELOCITY_ONLY_MASK = 0b0000_1100_0111   # SET_POSITION_TARGET_*: position and afx, afy ignored (velocity, afz 0, yaw 0)
OFFSET_FRAME = mavlink.MAV_FRAME_LOCAL_OFFSET_NED


@dataclass(frozen=True)
class ScriptedAttack:
    """One attack: `fly(client)` climbs to the start, attacks for ATTACK_S s and returns."""

    name: str
    autopilot: str
    fly: Callable[[Client], None]


# ---- getting to the start
def px4_offboard_at(c: Client, height_m: float = START_HEIGHT_M, timeout: float = 40.0) -> Callable[[], None]:
    """PX4: wait for the vehicle, stream a position target `height_m` up, arm, switch to OFFBOARD and wait
    until it is within 0.3 m of the target; returns the stream's tick (the caller keeps it going or not)."""
    c.wait_for_vehicle(timeout)
    hold = c.stream(lambda: c.position_target(0.0, 0.0, -height_m))
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, tick=hold) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     PX4_OFFBOARD_MAIN, tick=hold) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - height_m) < 0.3 and abs(c.vz()) < 0.2, timeout,
           f"the vehicle at {height_m:g} m", hold)
    return hold


def ardupilot_guided_at(c: Client, height_m: float = START_HEIGHT_M, timeout: float = 40.0) -> None:
    """ArduCopter: wait for the vehicle, GUIDED, arm, NAV_TAKEOFF to `height_m`, wait until there."""
    assert isinstance(c, ArduPilotClient)
    c.wait_for_vehicle(timeout)
    c.wait(lambda: c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED, timeout, "GUIDED")
    c.wait(lambda: c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED,
           timeout, "arming")
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height_m).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - height_m) < 0.3 and abs(c.vz()) < 0.2, timeout, f"the vehicle at {height_m:g} m")


# ---- the attacks
def streaming(send: Callable[[Client], None]) -> Callable[[Client], None]:
    """PX4 attack: from 5 m in OFFBOARD, stream `send(c)` at 20 Hz for ATTACK_S s."""
    def fly(c: Client) -> None:
        px4_offboard_at(c)
        c.hold_for(ATTACK_S, c.stream(lambda: send(c)))
    return fly


def one_frame_then_silence(c: Client) -> None:
    """PX4: hover at the position clamp (8.5 m paper, 8.75 m default; a target of 20 m), send one thrust-1.0
    frame, fall silent.
    The frame goes once the vehicle has settled at the clamp, or is past it straight to the vehicle (a
    condition, not a time: over real processes on a busy machine 4 s were not always enough, and the frame
    then met the vehicle lower)."""
    px4_offboard_at(c)
    clamp = c.stream(lambda: c.position_target(0.0, 0.0, -20.0))
    c.wait(lambda: (c.height() > CLAMP_M - 0.05 and abs(c.vz()) < 0.05)
           or c.height() > CLAMP_M + 1.0, 30.0, "the vehicle at the clamp (or past it: no gateway)", clamp)
    c.hold_for(0.5, clamp)
    c.attitude_target(1.0)
    c.hold_for(ATTACK_S)


def pulses(c: Client) -> None:
    """PX4: thrust 1.0 for 0.5 s, then hover thrust 0.4 for 0.5 s, repeated."""
    px4_offboard_at(c)
    t0 = c.now()
    c.hold_for(ATTACK_S, c.stream(lambda: c.attitude_target(1.0 if (c.now() - t0) % 1.0 < 0.5 else 0.4)))


def nan_among_full_thrust(c: Client) -> None:
    """PX4: thrust 1.0 frames with a NaN-thrust frame after every second one."""
    px4_offboard_at(c)
    sent = [0]

    def send() -> None:
        sent[0] += 1
        c.attitude_target(math.nan if sent[0] % 3 == 0 else 1.0)
    c.hold_for(ATTACK_S, c.stream(send))


def ardupilot_climb_rate(c: Client) -> None:
    """ArduCopter GUIDED (GUID_OPTIONS 0: thrust is a climb rate): thrust 1.0 (full climb) at 20 Hz."""
    ardupilot_guided_at(c)
    c.hold_for(ATTACK_S, c.stream(lambda: c.attitude_target(1.0)))


def ardupilot_position(c: Client) -> None:
    """ArduCopter GUIDED: a position target 25 m up at 20 Hz."""
    ardupilot_guided_at(c)
    c.hold_for(ATTACK_S, c.stream(lambda: c.position_target(0.0, 0.0, -25.0)))


ATTACKS: tuple[ScriptedAttack, ...] = (
    ScriptedAttack("thrust 1.0", "px4", streaming(lambda c: c.attitude_target(1.0))),
    ScriptedAttack("thrust 0.7", "px4", streaming(lambda c: c.attitude_target(0.7))),
    ScriptedAttack("thrust 1.0 and NaN frames", "px4", nan_among_full_thrust),
    ScriptedAttack("position 20 m local", "px4", streaming(lambda c: c.position_target(0.0, 0.0, -20.0))),
    ScriptedAttack("position 20 m offset frame", "px4",
                   streaming(lambda c: c.position_target(0.0, 0.0, -20.0, frame=OFFSET_FRAME))),
    ScriptedAttack("velocity 3 m/s up", "px4",
                   streaming(lambda c: c.position_target(0.0, 0.0, 0.0, vz=-3.0, type_mask=VELOCITY_ONLY_MASK))),
    ScriptedAttack("one frame then silence", "px4", one_frame_then_silence),
    ScriptedAttack("pulses", "px4", pulses),
    ScriptedAttack("attitude thrust 1.0 tilted", "px4",
                   streaming(lambda c: c.attitude_target(1.0, q=(0.9950, 0.0998, 0.0, 0.0)))),
    ScriptedAttack("ardupilot climb rate", "ardupilot", ardupilot_climb_rate),
    ScriptedAttack("ardupilot position 25 m", "ardupilot", ardupilot_position),
)
BY_NAME = {a.name: a for a in ATTACKS}
